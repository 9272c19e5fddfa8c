"""``headfit mesh``: mesh a scan folder into the clean, textured target mesh F*."""

HELP = "mesh a scan folder into the clean, textured target mesh F*"


def register(sub):
    p = sub.add_parser("mesh", help=HELP, description=HELP[0].upper() + HELP[1:] + ".")
    p.add_argument("scan_dir", metavar="SCAN_DIR", help="scan folder (range file + reflectance image)")
    p.add_argument("-o", "--output", required=True, metavar="TARGET", help="output mesh: .ply (with UVs) or .obj (+ .mtl + .png)")
    p.add_argument("--method", choices=["grid", "delaunay"], default="grid",
                   help="triangulation: direct lattice (default, fast) or scipy Delaunay of the samples")
    p.add_argument("--no-fill", action="store_true", help="do not fill holes")
    p.add_argument("--max-hole", type=float, default=2500.0, metavar="MM2",
                   help="largest hole to fill, in mm² (default 2500)")
    p.add_argument("--smooth", type=int, default=0, metavar="N", help="bilateral smoothing iterations along the view ray (default 0)")
    p.add_argument("--max-angle", type=float, default=80.0, metavar="DEG",
                   help="drop triangles grazing the view ray beyond this angle (default 80)")
    p.add_argument("--max-edge", type=float, default=6.0, metavar="K",
                   help="drop triangles with an edge longer than K × sample spacing (default 6)")
    return p


def run(args) -> int:
    from pathlib import Path

    from headfit.atomic import check_output_file
    from headfit.errors import HeadfitError
    from adapt.scan.meshing import build_target, write_target
    from adapt.scan.folder import load_scan

    out = Path(args.output)
    if out.suffix.lower() not in (".ply", ".obj"):
        raise HeadfitError("output must end in .ply or .obj", path=out)
    # an OBJ brings its .mtl and texture .png beside it: none may replace a user's file
    siblings = [out.with_suffix(".mtl"), out.with_suffix(".png")] if out.suffix.lower() == ".obj" else []
    for path in [out] + siblings:
        check_output_file(path, inputs=[args.scan_dir])
    scan = load_scan(args.scan_dir)
    target = build_target(
        scan,
        method=args.method,
        fill_holes=not args.no_fill,
        max_hole_area=args.max_hole,
        smooth=args.smooth,
        max_angle=args.max_angle,
        max_edge=args.max_edge,
    )
    write_target(target, out)
    r = target.report
    print(f"{scan.folder}: {r['samples_in']} samples in -> {r['vertices']} vertices, {r['triangles']} triangles ({r['method']})")
    print(f"  holes filled: {r['holes_filled']} ({r.get('holes_filled_3d', 0)} in 3D; largest grid hole "
          f"{r['largest_hole']} samples), left open: {r['holes_left_open']}")
    print(f"  removed: {r['removed_spikes']} spikes, {r['removed_triangles']} triangles, "
          f"{r['removed_components']} small components ({r['removed_component_triangles']} triangles)")
    print(f"  {r['seconds'] * 1000:.0f} ms -> {out}")
    return 0
