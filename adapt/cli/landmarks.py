"""``headfit landmarks``: suggest, convert or check landmark files."""

HELP = "suggest, convert or check landmark files"


def register(sub):
    p = sub.add_parser("landmarks", help=HELP, description=HELP[0].upper() + HELP[1:] + ".")
    acts = p.add_subparsers(dest="action", metavar="ACTION", help="what to do (headfit landmarks ACTION -h)")
    scans = "scan folders, or folders of scan folders"
    s = acts.add_parser("suggest", help="detect landmarks automatically (needs the 'auto' extra)",
                        description="Detect the six landmarks (and iBUG-68 with --ibug) on each scan's "
                        "reflectance and write them into its landmarks.json; on a plain image (PNG, JPEG, "
                        "PPM, TIFF...) write IMAGE_STEM.landmarks.json beside it (or -o FILE for one image). "
                        "Grey and low-contrast photos are normalised first; in a photo of several people "
                        "the largest face is used. Exit 2 if a face is not found in an image.")
    s.add_argument("scans", nargs="+", metavar="SCAN_DIR|IMAGE", help=scans + ", or image files")
    s.add_argument("-o", "--output", metavar="FILE", help="landmark file to write (one image only)")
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
    from pathlib import Path

    from headfit.errors import HeadfitError
    from landmarks import auto
    from landmarks.io import Landmarks, read_landmarks
    from adapt.scan import views
    from adapt.scan.discovery import expand_scan_dirs, reflectance_path

    images = [Path(p) for p in args.scans if _is_image(p)]
    scan_args = [p for p in args.scans if not _is_image(p)]
    if args.output and (len(images) != 1 or scan_args):
        raise HeadfitError("-o names the landmark file of one image: give exactly one image with it")
    outs = [_image_output(img, args.output) for img in images]  # refusals before any detection
    paths = [o.resolve() for o, _ in outs]
    for i, o in enumerate(paths):
        if o in paths[:i]:
            raise HeadfitError(f"two images would write the same landmark file ({images[paths.index(o)]}, "
                               f"{images[i]}): suggest on them one at a time with -o", path=outs[i][0])
    auto.require()  # one line naming the missing module and the pinned install command
    scan_dirs = expand_scan_dirs(scan_args) if scan_args else []
    failed = 0
    missed = _suggest_images(images, outs, args) if images else 0
    for d in scan_dirs:
        if views.clicked_on_view(d):  # a mesh scan: on its rendered front view, as it is clicked
            failed += not _suggest_on_view(d, args)
            continue
        img_path = reflectance_path(d)
        s = _detected(auto.suggest, img_path, d)
        if s is None:
            failed += 1
            continue
        f = d / "landmarks.json"
        _write_suggestion(f, read_landmarks(f) if f.is_file() else Landmarks(image=img_path.name), s, args)
    auto.close()
    return 2 if missed else 1 if failed else 0


#: What ``suggest`` takes for a plain image rather than a scan folder (by suffix).
_IMAGE_SUFFIXES = (".png", ".jpg", ".jpeg", ".ppm", ".pgm", ".pnm", ".bmp", ".tif", ".tiff", ".exr", ".webp")


def _is_image(arg) -> bool:
    from pathlib import Path

    p = Path(arg)
    return p.suffix.lower() in _IMAGE_SUFFIXES and not p.is_dir()


def _image_output(image, output):
    """The landmark file for a plain image, checked before any work: ``-o`` or
    ``<stem>.landmarks.json`` beside it; returns ``(path, existing Landmarks or None)``. An
    existing landmark file of the same image is edited (its points kept unless --force, the
    earlier version backed up, as for scans); anything else there is never replaced unless
    headfit wrote it (the output rule)."""
    from pathlib import Path

    from headfit.atomic import check_output_file
    from headfit.errors import HeadfitError
    from landmarks.io import read_landmarks

    img = Path(image)
    if not img.is_file():
        raise HeadfitError("image not found", path=img)
    out = Path(output) if output else img.with_name(f"{img.stem}.landmarks.json")
    if out.suffix.lower() != ".json":
        raise HeadfitError("landmark files are JSON: name it FILE.json", path=out)
    name = _image_name(img, out)
    if out.is_file():
        try:
            old = read_landmarks(out)
        except HeadfitError:
            old = None  # not a landmark file: the output rule below decides
        if old is not None:
            if old.image != name:
                raise HeadfitError(f"holds the landmarks of {old.image}, not of {name}: choose another file",
                                   path=out)
            return out, old
    check_output_file(out, inputs=[img])
    return out, None


def _image_name(img, out) -> str:
    """The image's name relative to the landmark file's folder (what the file records)."""
    import os
    from pathlib import Path

    from headfit.errors import HeadfitError

    rel = Path(os.path.relpath(img.resolve(), out.resolve().parent))
    if ".." in rel.parts:
        raise HeadfitError(f"a landmark file names its image relative to its own folder: write it in "
                           f"{img.resolve().parent} or a folder above it", path=out)
    return rel.as_posix()


def _suggest_images(images, outs, args) -> int:
    """Suggest on each plain image and write its landmark file; the number missed (one line each)."""
    from landmarks import auto
    from landmarks.io import Landmarks

    missed = 0
    for img, (out, old) in zip(images, outs):
        s = _detected(auto.suggest_photo, img, img)
        if s is None:
            missed += 1
            continue
        name = _image_name(img, out)
        _write_suggestion(out, old if old is not None else Landmarks(image=name), s, args, f" on {name}")
    return missed


def _suggest_on_view(folder, args) -> bool:
    """Suggestions on a mesh scan's rendered front view into its landmarks.json; False after one
    line when the detector finds no face there."""
    from adapt.scan import views
    from adapt.scan.folder import load_scan
    from headfit.errors import HeadfitError
    from landmarks import auto
    from landmarks.io import Landmarks, read_landmarks

    scan = load_scan(folder)
    view = views.mesh_view(scan.mesh, scan.meta, where=scan.files.get("range"))
    try:
        s = auto.suggest(view.image)
    except HeadfitError as e:
        print(f"{folder}: {e.message} (the mesh's rendered front view)")
        return False
    f = folder / "landmarks.json"
    lm = read_landmarks(f) if f.is_file() else Landmarks(image=views.VIEW_IMAGE)
    lm.image = views.VIEW_IMAGE
    lm.extra["view"] = {"yaw": view.yaw, "size": list(view.size)}
    _write_suggestion(f, lm, s, args, " on the rendered front view" + (" (shaded: no colour)" if view.shaded else ""))
    return True


def _detected(detect, image_path, label):
    """``detect(image)``, or None after one line naming ``label`` (no face, unreadable image)."""
    from adapt.scan.rangeio import read_image
    from headfit.errors import HeadfitError

    try:
        return detect(read_image(image_path))
    except HeadfitError as e:
        print(f"{label}: {e.message}")
        return None


def _write_suggestion(path, lm, s, args, on="") -> None:
    """Put suggestion ``s`` into ``lm`` (points there kept unless --force), write it, say so."""
    from landmarks.io import write_landmarks
    from landmarks.names import IBUG68, PAPER_SIX

    names = list(PAPER_SIX) + (list(IBUG68) if args.ibug else [])
    kept = [n for n in names if n in lm.points and not args.force]
    for n in names:
        if n not in kept:
            lm.points[n] = s.points[n]
    backup = write_landmarks(path, lm)
    if backup:
        print(f"{path}: the previous file is kept as {backup.name}")
    low = ", ".join(f"{n} ({s.confidence[n]:.2f})" for n in s.low_confidence)
    print(f"{path}: {len(names) - len(kept)} suggested{on} in {s.seconds * 1000:.0f} ms"
          + (f", kept {len(kept)} existing (--force to replace)" if kept else "")
          + (f" ({'; '.join(s.notes)})" if getattr(s, "notes", None) else "")
          + (f"; check first: {low}" if low else ""))


def _check(args) -> int:
    from headfit.errors import HeadfitError
    from adapt.scan.meshing import build_target
    from adapt.scan.folder import load_scan
    from adapt.points import read_points
    from adapt.scan import views
    from landmarks.checks import check_lifted
    from landmarks.io import Landmarks, read_landmark_file
    from landmarks.lift import lift_landmarks
    from landmarks.names import REQUIRED, required_from_ibug
    from adapt.scan.discovery import expand_scan_dirs

    bad = 0
    for d in expand_scan_dirs(args.scans):
        warns = []
        try:
            f = d / "landmarks.json"
            lm = read_landmark_file(f)
            scan = load_scan(d)
            target = build_target(scan)
            if isinstance(lm, Landmarks) and lm.image != views.VIEW_IMAGE:  # clicks on the reflectance
                lm.points, _ = required_from_ibug(lm.points, REQUIRED)
                pts, warns = lift_landmarks(target, lm, method=args.method, snap_mm=args.snap_mm)
            else:  # 3D points, or clicks on a mesh scan's view: as adapt reads them
                pts, lm = read_points(scan, target, f, warnings=warns)
            check_lifted(pts, target, lm, scan)  # what adapt checks before it adapts
        except HeadfitError as e:
            print(f"FAIL {e}")
            bad += 1
        else:
            print(f"ok   {d}: {len(pts)} landmarks lifted ({args.method})")
        for w in warns:  # after a failure too: a swap they point out may be its cause
            print(f"     warning: {w}")
    return 1 if bad else 0
