"""``headfit animate``: render expression or keyframe animations to frames or a movie."""

HELP = "render expression or keyframe animations to frames or a movie"


def _size(text):
    import argparse

    try:
        parts = [int(x) for x in text.lower().split("x")]
    except ValueError:
        raise argparse.ArgumentTypeError(f"not a size: {text!r} (use 512 or 640x480)") from None
    if len(parts) == 1:
        parts = parts * 2
    if len(parts) != 2 or min(parts) < 16 or max(parts) > 4096:
        raise argparse.ArgumentTypeError(f"size out of range: {text!r} (16 … 4096)")
    return tuple(parts)


def register(sub):
    p = sub.add_parser("animate", help=HELP, description=(
        "Render an expression (neutral → expression → neutral) or a keyframe file (JSON, see "
        "prototype.keyframes) of OUT/head.glb on the CPU to PNG frames (a folder), an .mp4 "
        "(H.264, plays in browsers; encoded by imageio-ffmpeg's bundled ffmpeg) or a .gif (Pillow)."))
    p.add_argument("out", metavar="OUT", help="an output folder with head.glb, or a .glb file")
    g = p.add_mutually_exclusive_group(required=True)
    g.add_argument("--expression", metavar="NAME",
                   help="an expression to play neutral → it → neutral: happiness, sadness, surprise, "
                        "fear, anger, disgust")
    g.add_argument("--keyframes", metavar="FILE", help="keyframe JSON file (see prototype.keyframes)")
    p.add_argument("-o", "--output", required=True, metavar="FRAMES_DIR|movie.mp4|movie.gif",
                   help="where to write: a folder (PNG frames), a .mp4 (H.264) or a .gif")
    p.add_argument("--fps", type=float, default=24.0, help="frames per second, in (0, 240] (default 24)")
    p.add_argument("--size", type=_size, default=(512, 512),
                   help="WIDTH[xHEIGHT] in pixels, 16 … 4096 (default 512; an .mp4 is padded to even sizes)")
    p.add_argument("--seconds", type=float, default=None,
                   help="length in seconds, in (0, 600] (default: 2 s for an expression, the last key for keyframes)")
    p.add_argument("--view", default="front", help="front, three_quarter, profile or a yaw in degrees")
    return p


def run(args) -> int:
    from adapt.export.animate import animate, check_output, load_head
    from headfit.errors import HeadfitError
    from adapt.export.viewer import find_glb

    if args.fps <= 0 or args.fps > 240:
        raise HeadfitError(f"--fps must be in (0, 240], got {args.fps}")
    if args.seconds is not None and not (0 < args.seconds <= 600):
        raise HeadfitError(f"--seconds must be in (0, 600], got {args.seconds}")
    view = args.view
    try:
        view = float(view)
    except ValueError:
        pass
    # the output rule before the rendering: nothing a user owns is replaced
    check_output(args.output, inputs=[find_glb(args.out), args.keyframes])
    head = load_head(args.out)
    info = animate(head, args.output, expression=args.expression, keyframes=args.keyframes,
                   fps=args.fps, size=args.size, seconds=args.seconds, view=view)
    note = ""
    if info.get("frame_size") and tuple(info["frame_size"]) != tuple(args.size):
        note = " ({}x{}: H.264 needs even sizes)".format(*info["frame_size"])
    print(f"headfit animate: {info['frames']} frames ({info['kind']}) -> {info['path']}{note}")
    return 0
