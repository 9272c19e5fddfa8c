"""``headfit simulate``: simulate a range scanner: mesh in, scan folder out."""

HELP = "simulate a range scanner: mesh in, scan folder out"


def register(sub):
    p = sub.add_parser("simulate", help=HELP, description=HELP[0].upper() + HELP[1:] + ".")
    p.add_argument("mesh", metavar="MESH", help="OBJ or PLY (textured or vertex-coloured gives a real reflectance)")
    p.add_argument("-o", "--output", required=True, metavar="SCAN_DIR", help="scan folder to write")
    p.add_argument("--preset", choices=["vivid700", "frgc"], default="vivid700",
                   help="scanner: vivid700 (200x200 range, 400x400 colour) or frgc (640x480 both)")
    p.add_argument("--pose", default=None, metavar="Y,P,R[,TX,TY,TZ]",
                   help="head pose: yaw, pitch, roll in degrees, optional translation in mm")
    p.add_argument("--noise", type=float, default=None, metavar="MM", help="range noise along the ray (preset default)")
    p.add_argument("--seed", type=int, default=0, metavar="N")
    p.add_argument("--landmarks", default=None, metavar="FILE",
                   help="JSON of name -> vertex index or [x, y, z]; writes landmarks.json and gt.json")
    p.add_argument("--units", choices=["mm", "cm", "m"], default="mm", help="units of the mesh (default mm)")
    p.add_argument("--jitter", type=float, default=0.0, metavar="PX", help="landmark click jitter, reflectance pixels")
    p.add_argument("--no-dropouts", action="store_true", help="no grazing, dark-region or blob dropouts")
    p.add_argument("--range-format", choices=["abs", "abs.gz", "exr", "depth.exr"], default="abs")
    return p


def run(args) -> int:
    from adapt.simulate import simulate_scan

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
    return 0
