"""``headfit animate``: render expression, keyframe or performance (ARKit take) animations to
frames or a movie."""

HELP = "render an expression, keyframes or a face tracker's take (CSV, video) to frames or a movie"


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
        "Render an expression (neutral → expression → neutral), a keyframe file (JSON, see "
        "prototype.keyframes) or a performance of OUT/head.glb on the CPU to PNG frames (a folder), "
        "an .mp4 (H.264, plays in browsers; encoded by imageio-ffmpeg's bundled ffmpeg) or a .gif "
        "(Pillow). A performance is a face tracker's ARKit curves: a CSV (Live Link Face takes, or a "
        "'time' column in seconds and ARKit-named columns) or a video (MediaPipe's blendshape scores, "
        "the 'auto' extra); it is played on the glb's own ARKit targets, as a morph-only client plays "
        "them, and its per-frame weights are written beside the output as OUTPUT_STEM.json."))
    p.add_argument("out", metavar="OUT", help="an output folder with head.glb, or a .glb file")
    g = p.add_mutually_exclusive_group(required=True)
    g.add_argument("--expression", metavar="NAME",
                   help="an expression to play neutral → it → neutral: happiness, sadness, surprise, "
                        "fear, anger, disgust")
    g.add_argument("--keyframes", metavar="FILE", help="keyframe JSON file (see prototype.keyframes)")
    g.add_argument("--from-csv", metavar="TAKE.csv", help="ARKit curves: a Live Link Face CSV take or time + ARKit columns")
    g.add_argument("--from-video", metavar="CLIP", help="a video of a face: MediaPipe's per-frame blendshape scores")
    p.add_argument("--smooth", type=float, default=None, metavar="SECONDS",
                   help="zero-phase smoothing of a take's curves, in seconds (default 0 for CSV, 0.05 for video)")
    p.add_argument("--add-clip", action="store_true",
                   help="also write the take into OUT's head.glb as an animation named after its file")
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
    if args.from_csv or args.from_video:
        return _performance(args)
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


def _performance(args) -> int:
    """``--from-csv`` / ``--from-video``: the take on the glb's own ARKit targets."""
    from pathlib import Path

    from adapt.export import performance as perf
    from adapt.export.animate import check_output, head_from_glb, write_frames
    from adapt.export.glb_read import read_glb
    from adapt.export.viewer import find_glb
    from headfit import atomic
    from headfit.errors import HeadfitError

    source = Path(args.from_csv or args.from_video)
    if not source.is_file():
        raise HeadfitError("file not found", path=source)
    smooth = args.smooth if args.smooth is not None else (0.0 if args.from_csv else 0.05)
    if not 0 <= smooth <= 2:
        raise HeadfitError(f"--smooth must be in [0, 2] seconds, got {smooth}")
    glb = find_glb(args.out)
    output = Path(args.output)
    json_path = output.with_suffix(".json") if output.suffix else output.with_name(output.name + ".json")
    # the output rule before the work: nothing a user owns is replaced
    check_output(output, inputs=[glb, source])
    atomic.check_output_file(json_path, inputs=[glb, source])
    take = perf.read_arkit_csv(source) if args.from_csv else perf.take_from_video(source, fps=args.fps)
    take = take.smoothed(smooth)
    times, frames = take.frames(args.fps)
    if args.seconds is not None:
        keep = times <= args.seconds + 1e-9
        times, frames = times[keep], [f for f, k in zip(frames, keep) if k]
    if len(times) > 600 * args.fps:
        raise HeadfitError(f"the take is {times[-1]:.0f} s long: give --seconds (at most 600)", path=source)
    parsed = read_glb(glb)  # once: the head and its targets
    head = head_from_glb(glb, parsed)
    targets = perf.glb_targets(*parsed)
    view = args.view
    try:
        view = float(view)
    except ValueError:
        pass
    info = write_frames(perf.render_take(head, targets, frames, size=args.size, view=view), output, fps=args.fps)
    atomic.write_json(json_path, perf.take_json(take, times, frames, args.fps))
    clip = ""
    if args.add_clip:
        n = perf.add_take_to_glb(glb, source.stem, times, frames)
        clip = f"; clip {source.stem!r} in {glb} ({n} meshes)"
    print(f"headfit animate: {info['frames']} frames of {source.name} ({len(take.weights)} ARKit curves) -> "
          f"{info['path']}, weights -> {json_path}{clip}")
    return 0

