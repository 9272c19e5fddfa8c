"""``headfit view``: view an adapted head in the browser."""

HELP = "view an adapted head in the browser"


def register(sub):
    p = sub.add_parser("view", help=HELP, description=(
        "Serve OUT/head.glb on a local page (127.0.0.1 only, per-session token in the URL, "
        "three.js bundled — no network): the head lit and textured, sliders for muscles, "
        "FACS AUs and ARKit shapes, expression buttons, the animation clips and a turntable."))
    p.add_argument("out", metavar="OUT", help="an output folder with head.glb, or a .glb file")
    p.add_argument("--port", type=int, default=0, help="port on 127.0.0.1 (default: any free port)")
    p.add_argument("--no-browser", action="store_true", help="only print the URL")
    return p


def run(args) -> int:
    from adapt.export.viewer import serve

    serve(args.out, port=args.port, open_browser=not args.no_browser)
    return 0
