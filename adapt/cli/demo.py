"""``headfit demo``: simulate a scan of a varied head, adapt the prototype to it, write the outputs."""

HELP = "simulate a scan of a varied head, adapt the prototype to it, write the outputs"


def register(sub):
    p = sub.add_parser("demo", help=HELP, description=HELP[0].upper() + HELP[1:] + ".")
    p.add_argument("-o", "--output", default="headfit-demo", metavar="OUT",
                   help="folder to write: OUT/scan (the simulated scan) and OUT/head (the adapted head); "
                        "default ./headfit-demo")
    p.add_argument("--seed", type=int, default=0, metavar="N", help="which random head to scan (default 0)")
    p.add_argument("--method", default=None, choices=["paper", "similarity", "rbf"],
                   help="global adaptation method (default: the pipeline's)")
    return p


def run(args) -> int:
    import time
    from pathlib import Path

    t0 = time.perf_counter()
    from adapt.demo import run_demo

    from headfit.atomic import check_output_dir
    from adapt.demo import KIND

    out = Path(args.output)
    check_output_dir(out, kind=KIND)  # the command line's rule: the parent folder must exist
    from headfit.collector import collector_paused

    with collector_paused():  # this process is ours: see headfit.collector
        rep = run_demo(out, seed=args.seed, method=args.method)
    c = rep.get("counts", {})
    print(f"simulated a scan of a varied head (seed {args.seed}) -> {out / 'scan'}")
    print(f"adapted the prototype (method {rep['method']}): {c.get('fitted', 0)} vertices fitted, "
          f"{c.get('blended', 0)} blended; landmark residual {rep.get('landmark_residual_mean_mm', 0):.2f} mm; "
          f"{time.perf_counter() - t0:.1f} s")
    head = out / "head"
    print("open:")
    print(f"  {head / 'preview.png'}   front, three-quarter, profile and two expressions")
    print(f"  {head / 'head.glb'}      the animatable head (any glTF viewer, or `headfit view {head}`)")
    print(f"  {head / 'report.json'}   timings, residuals, counts")
    return 0
