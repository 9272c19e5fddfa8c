"""``headfit adapt``: adapt the prototype head to one scan folder."""

import argparse

HELP = "adapt the prototype head to one scan folder"


def register(sub):
    p = sub.add_parser("adapt", help=HELP, description=HELP[0].upper() + HELP[1:] + ".")
    p.add_argument("scan", metavar="SCAN_DIR", help="scan folder (range + reflectance + landmarks.json)")
    p.add_argument("-o", "--output", required=True, metavar="OUT",
                   help="output folder: head.glb, head.obj, rig.json, landmarks3d.json, report.json, preview.png")
    p.add_argument("--prototype", default=None, metavar="P", help="prototype folder (default: the built-in head)")
    p.add_argument("--landmarks", dest="landmarks_file", default=None, metavar="FILE",
                   help="landmark file (default: SCAN_DIR/landmarks.json): 2D clicks (.json, iBUG .pts) or 3D "
                        "points in the scan's units (.json of [x, y, z], MeshLab .pp, 68x3 .npy/.txt in iBUG order)")
    p.add_argument("--auto-landmarks", action="store_true",
                   help="suggest the landmarks automatically (needs the 'auto' extra); with clicks "
                        "(the scan's landmarks.json or --landmarks) the clicks win and the detector "
                        "supplies the rest, carried onto the clicks")
    p.add_argument("--method", default=None, choices=["paper", "similarity", "rbf"],
                   help="global adaptation: paper (Zhang eqs 4-17), similarity (robust LSQ) or rbf "
                        "(similarity + RBF pre-warp); default: rbf")
    p.add_argument("--texture-size", type=int, default=None, metavar="N",
                   help="texture atlas side in texels: a power of two from 256 to 8192 (default 2048)")
    p.add_argument("--colour-correct", action="store_true",
                   help="correct the scan colour's exposure and white balance from the sclera (eyes open "
                        "and seen) or the skin, for dim sensors; off by default, reported in report.json")
    p.add_argument("--normal-map", action=argparse.BooleanOptionalAction, default=True,
                   help="bake the scan mesh's relief (creases, folds, wrinkles) into head_normal.png, the "
                        "glb's normalTexture and the MTL (default: on); reported in report.json")
    p.add_argument("--lod", default="0", metavar="N",
                   help="the skin's level of detail in head.glb and head.obj: 0 the prototype's own skin "
                        "(default), 1 each triangle split into 4, 2 into 16; the rig is carried over exactly")
    p.add_argument("--no-preview", action="store_true", help="skip preview.png (faster)")
    p.add_argument("--json", action="store_true", help="print the report as JSON")
    return p


def run(args) -> int:
    import json
    from pathlib import Path

    from headfit.errors import HeadfitError
    from adapt.pipeline import adapt_scan

    if not Path(args.scan).is_dir():
        raise HeadfitError("scan folder not found", path=args.scan)
    from headfit.atomic import check_output_dir
    from adapt.export.outputs import KIND
    from adapt.export.texture import check_texture_size

    if args.texture_size is not None:
        check_texture_size(args.texture_size)  # before any work: a typo costs no wait
    from adapt.fit.lod import check_lod

    lod = check_lod(args.lod)  # likewise: one line, exit 2

    # the command line's output rule: also no missing parent folder (a typo makes no folders)
    check_output_dir(args.output, inputs=[args.scan, args.landmarks_file, args.prototype], kind=KIND)
    from headfit.collector import collector_paused

    try:
        with collector_paused():  # this process is ours: see headfit.collector
            rep = adapt_scan(args.scan, args.output, prototype=args.prototype, landmarks_file=args.landmarks_file,
                             auto_landmarks=args.auto_landmarks, method=args.method, preview=not args.no_preview,
                             texture_size=args.texture_size, colour_correct=args.colour_correct,
                             normal_map=args.normal_map, lod=lod)
    finally:
        if args.auto_landmarks:
            from landmarks import auto

            auto.close()  # before the interpreter exits: MediaPipe's own clean-up then fails noisily
    if args.json:
        print(json.dumps(rep, indent=2, default=str))
        return 0
    t = rep.get("timings", {})
    c = rep.get("counts", {})
    print(f"{args.scan} -> {args.output}  (method {rep['method']}, {t.get('total', 0):.2f} s)")
    print(f"  vertices: {c.get('fitted', 0)} fitted, {c.get('blended', 0)} blended, {c.get('relaxed', 0)} relaxed; "
          f"flipped triangles {c.get('flipped', 0)}")
    lr = rep.get("landmark_residual_mean_mm")
    fr = rep.get("fit_residual_mm", {})
    print(f"  landmark residual mean {lr:.2f} mm; fit residual median {fr.get('median', 0):.3f} mm")
    for w in rep.get("warnings", []):
        print(f"  warning: {w}")
    look = ([Path(args.output) / "preview.png"] if not args.no_preview else []) + [Path(args.output) / "head.glb"]
    print(f"  open {' or '.join(str(p) for p in look)}")
    return 0
