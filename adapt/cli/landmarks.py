"""``headfit landmarks``: suggest, convert or check landmark files."""

HELP = "suggest, convert or check landmark files"


def register(sub):
    p = sub.add_parser("landmarks", help=HELP, description=HELP[0].upper() + HELP[1:] + ".")
    acts = p.add_subparsers(dest="action", metavar="ACTION", help="what to do (headfit landmarks ACTION -h)")
    scans = "scan folders, or folders of scan folders"
    s = acts.add_parser("suggest", help="detect landmarks automatically (needs the 'auto' extra)",
                        description="Detect the six landmarks (and iBUG-68 with --ibug) on each scan's "
                        "reflectance and write them into its landmarks.json.")
    s.add_argument("scans", nargs="+", metavar="SCAN_DIR", help=scans)
    s.add_argument("--force", action="store_true", help="overwrite the six landmarks of an existing landmarks.json")
    s.add_argument("--ibug", action="store_true", help="also write ibug01..ibug68")
    c = acts.add_parser("convert", help="convert an iBUG .pts file to landmarks.json (pixel convention fixed)")
    c.add_argument("file", metavar="FILE.pts", help="iBUG .pts file (1-based pixel centres)")
    c.add_argument("-o", "--output", required=True, metavar="landmarks.json", help="landmark file to write")
    c.add_argument("--image", help="image file name to record (default: the .pts file's image)")
    k = acts.add_parser("check", help="check landmarks.json of scans with the checks adapt runs",
                        description="Check each scan's landmarks.json as headfit adapt does: present, "
                        "inside the image, not on holes, lifted onto the scan, left and right the right way "
                        "round, an eye distance the scan's units explain. Exit 1 if any scan fails.")
    k.add_argument("scans", nargs="+", metavar="SCAN_DIR", help=scans)
    k.add_argument("--method", choices=["cylindrical", "texture"], default="cylindrical",
                   help="how 2D landmarks are lifted onto the scan (default: cylindrical, as adapt does)")
    k.add_argument("--snap-mm", type=float, default=3.0, help="snapping tolerance for landmarks on holes (mm)")
    w = acts.add_parser("swap", help="exchange the subject's right and left landmark names in a file")
    w.add_argument("file", metavar="landmarks.json", help="landmark file to rewrite in place")
    p.set_defaults(_parser=p)
    return p


def run(args) -> int:
    if not getattr(args, "action", None):
        args._parser.print_help()
        return 2
    return {"suggest": _suggest, "convert": _convert, "check": _check, "swap": _swap}[args.action](args)


def _convert(args) -> int:
    from landmarks.io import read_pts, write_landmarks

    lm = read_pts(args.file, image=args.image)
    lm.path = None
    kept = write_landmarks(args.output, lm)
    print(f"wrote {args.output}: {len(lm.points)} points on {lm.image} (iBUG 1-based pixel centres - 0.5)"
          + (f"; the previous file is kept as {kept}" if kept else ""))
    return 0


def _swap(args) -> int:
    from landmarks.checks import swap_left_right
    from landmarks.io import read_landmarks, write_landmarks

    lm = read_landmarks(args.file)
    kept = write_landmarks(args.file, swap_left_right(lm))
    print(f"swapped right/left names in {args.file}" + (f" (the previous file is kept as {kept})" if kept else ""))
    return 0


def _suggest(args) -> int:
    from headfit.errors import HeadfitError
    from adapt.scan.rangeio import read_image
    from landmarks import auto
    from landmarks.io import Landmarks, read_landmarks, write_landmarks
    from landmarks.names import IBUG68, PAPER_SIX
    from adapt.scan.discovery import expand_scan_dirs, reflectance_path

    auto.require()  # one line naming the missing module and the pinned install command
    failed = 0
    for d in expand_scan_dirs(args.scans):
        img_path = reflectance_path(d)
        try:
            s = auto.suggest(read_image(img_path))
        except HeadfitError as e:
            print(f"{d}: {e.message}")
            failed += 1
            continue
        f = d / "landmarks.json"
        lm = read_landmarks(f) if f.is_file() else Landmarks(image=img_path.name)
        names = list(PAPER_SIX) + (list(IBUG68) if args.ibug else [])
        kept = [n for n in names if n in lm.points and not args.force]
        for n in names:
            if n not in kept:
                lm.points[n] = s.points[n]
        backup = write_landmarks(f, lm)
        if backup:
            print(f"{f}: the previous file is kept as {backup.name}")
        low = ", ".join(f"{n} ({s.confidence[n]:.2f})" for n in s.low_confidence)
        print(f"{f}: {len(names) - len(kept)} suggested in {s.seconds * 1000:.0f} ms"
              + (f", kept {len(kept)} existing (--force to replace)" if kept else "")
              + (f"; check first: {low}" if low else ""))
    auto.close()
    return 1 if failed else 0


def _check(args) -> int:
    from headfit.errors import HeadfitError
    from adapt.scan.meshing import build_target
    from adapt.scan.folder import load_scan
    from landmarks.checks import check_lifted
    from landmarks.io import read_landmarks
    from landmarks.lift import lift_landmarks
    from adapt.scan.discovery import expand_scan_dirs

    bad = 0
    for d in expand_scan_dirs(args.scans):
        warns = []
        try:
            lm = read_landmarks(d / "landmarks.json")
            scan = load_scan(d)
            target = build_target(scan)
            pts, warns = lift_landmarks(target, lm, method=args.method, snap_mm=args.snap_mm)
            check_lifted(pts, target, lm, scan)  # what adapt checks before it adapts
        except HeadfitError as e:
            print(f"FAIL {e}")
            bad += 1
        else:
            print(f"ok   {d}: {len(pts)} landmarks lifted ({args.method})")
        for w in warns:  # after a failure too: a swap they point out may be its cause
            print(f"     warning: {w}")
    return 1 if bad else 0
