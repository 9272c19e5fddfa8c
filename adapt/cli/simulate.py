"""``headfit simulate``: simulate a range scanner: mesh in, scan folder out."""

HELP = "simulate a range scanner: mesh in, scan folder out"


def register(sub):
    p = sub.add_parser("simulate", help=HELP, description=HELP[0].upper() + HELP[1:] + ".")
    p.add_argument("mesh", metavar="MESH", help="OBJ or PLY (textured or vertex-coloured gives a real reflectance)")
    p.add_argument("-o", "--output", required=True, metavar="SCAN_DIR", help="scan folder to write")
    p.add_argument("--preset", choices=["vivid700", "frgc"], default="vivid700",
                   help="scanner: vivid700 (200x200 range, 400x400 colour) or frgc (640x480 both)")
    p.add_argument("--pose", default=None, metavar="Y,P,R[,TX,TY,TZ]",
                   help="head pose: yaw, pitch, roll in degrees, optional translation in mm, e.g. 15,0,0 "
                        "(default frontal)")
    p.add_argument("--noise", type=float, default=None, metavar="MM", help="range noise along the ray (preset default)")
    p.add_argument("--seed", type=int, default=0, metavar="N",
                   help="random seed of the noise, dropouts and click jitter (default 0)")
    p.add_argument("--landmarks", default=None, metavar="FILE",
                   help="JSON of name -> vertex index (from 0, in MESH's own vertex order: an OBJ's v lines) "
                        "or [x, y, z]; writes landmarks.json (the visible ones, as clicks) and gt.json")
    p.add_argument("--units", choices=["mm", "cm", "m"], default="mm", help="units of the mesh (default mm)")
    p.add_argument("--jitter", type=float, default=0.0, metavar="PX", help="landmark click jitter, reflectance pixels")
    p.add_argument("--no-dropouts", action="store_true", help="no grazing, dark-region or blob dropouts")
    p.add_argument("--range-format", choices=["abs", "abs.gz", "exr", "depth.exr"], default="abs",
                   help="range file: abs (text .abs, default), abs.gz (gzipped), exr (XYZ image) "
                        "or depth.exr (depth image + pinhole in scan.json)")
    return p


def run(args) -> int:
    import json

    from headfit.atomic import check_output_dir
    from adapt.scan.simulate import simulate_scan

    # the command line's output rule: also no missing parent folder (a typo makes no folders)
    check_output_dir(args.output, inputs=[args.mesh, args.landmarks], kind="scan")

    out = simulate_scan(
        args.mesh,
        out_dir=args.output,
        preset=args.preset,
        pose=args.pose,
        noise=args.noise,
        seed=args.seed,
        landmarks=args.landmarks,
        units=args.units,
        click_jitter=args.jitter,
        dropouts=not args.no_dropouts,
        range_format=args.range_format,
    )
    print(f"{args.mesh} -> {out} ({args.preset})")
    if args.landmarks:
        gt = json.loads((out / "gt.json").read_text(encoding="utf-8"))
        hidden = gt.get("hidden", {})
        if hidden:
            names = ", ".join(f"{k} ({why})" for k, why in hidden.items())
            print(f"not visible at this pose, left out of landmarks.json: {names}")
        else:
            print(f"all {len(gt['visible'])} landmarks visible, clicked in landmarks.json")
    return 0
