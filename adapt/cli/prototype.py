"""``headfit prototype``: inspect, render or rebuild the prototype head."""

HELP = "inspect, render or rebuild the prototype head"


def register(sub):
    p = sub.add_parser("prototype", help=HELP, description=HELP[0].upper() + HELP[1:] + ".")
    g = p.add_mutually_exclusive_group(required=True)
    g.add_argument("--json", action="store_true", help="print the prototype as one JSON object")
    g.add_argument("--render", metavar="DIR", help="write neutral views, the six expressions and an AU sheet")
    g.add_argument("--rebuild", action="store_true", help="regenerate the default prototype's assets")
    p.add_argument("--byo", metavar="SPEC", help="use a bring-your-own prototype spec (prototype/README_BYO.md)")
    p.add_argument("--size", type=int, default=400, help="rendered image height in pixels (default 400)")
    return p


def _load(args):
    from headfit.errors import HeadfitError

    if args.byo:
        from prototype.byo import load_byo

        return load_byo(args.byo)
    try:
        from prototype import load_default
    except ImportError:
        raise HeadfitError("the default prototype is not available yet (prototype.load_default missing); "
                           "use --byo SPEC") from None
    proto = load_default()
    if proto.rig is None:
        from prototype.byo import landmark_positions
        from prototype.rig_placement import rig_from_landmarks

        proto.rig = rig_from_landmarks(proto.vertices, proto.faces, landmark_positions(proto), proto.masks)
    return proto


def _summary(proto) -> dict:
    from prototype import facs
    from prototype.byo import landmark_positions

    bound = proto.rig.bind(proto.vertices, proto.faces)
    lm = landmark_positions(proto)
    return {
        "name": proto.name,
        "units": "mm",
        "vertices": int(len(proto.vertices)),
        "triangles": int(len(proto.faces)),
        "landmarks": {k: [round(float(x), 4) for x in p] for k, p in lm.items()},
        "muscles": bound.muscle_summary(),
        "controls": proto.rig.controls,
        "expressions": list(facs.EXPRESSIONS),
        "action_units": {au: {"name": facs.AU_NAMES.get(au, ""), "controls": w}
                         for au, w in facs.ACTION_UNITS.items()},
        "parts": sorted(getattr(proto, "parts", {}) or {}),
    }


def _meshes(proto, bound, weights):
    from adapt.head import Head

    # the same scene every other picture uses: textured skin, textured eyeballs, teeth, socket
    head = Head.from_prototype(proto)
    return head.meshes_for_render(bound.deform(weights), bound.part_transforms(weights))


def render_sheets(proto, out_dir, size: int = 400) -> list:
    """Write the PNGs of ``--render`` into ``out_dir`` (already existing); returns the names."""
    import numpy as np

    from prototype import facs
    from prototype.byo import landmark_positions
    from prototype.render import contact_sheet, orbit_camera, render, save_png

    bound = proto.rig.bind(proto.vertices, proto.faces)
    lm = landmark_positions(proto)
    u = float(np.linalg.norm(lm["ibug46"] - lm["ibug37"]))
    near = np.linalg.norm(proto.vertices - lm["ibug31"], axis=1) < 1.1 * u
    wh = (int(size * 0.86), size)

    def shot(weights, view="front"):
        cam = orbit_camera(proto.vertices[near], view, margin=0.8)
        return render(_meshes(proto, bound, weights), camera=cam, size=wh)

    written = []
    for view in ("front", "three_quarter", "profile"):
        name = f"neutral_{view}.png"
        save_png(out_dir / name, shot({}, view))
        written.append(name)
    imgs = []
    for e in facs.UNIVERSAL:
        img = shot(facs.controls_for(e))
        save_png(out_dir / f"{e}.png", img)
        written.append(f"{e}.png")
        imgs.append(img)
    save_png(out_dir / "expressions.png", contact_sheet(imgs, list(facs.UNIVERSAL), cols=3))
    written.append("expressions.png")
    aus = list(facs.ACTION_UNITS)
    small = (wh[0] // 2, wh[1] // 2)
    au_imgs = []
    for au in aus:
        cam = orbit_camera(proto.vertices[near], "front", margin=0.8)
        au_imgs.append(render(_meshes(proto, bound, facs.controls_for({au: 1.0})), camera=cam, size=small))
    labels = [f"{a} {facs.AU_NAMES.get(a, '')}"[:20] for a in aus]
    save_png(out_dir / "action_units.png", contact_sheet(au_imgs, labels, cols=6))
    written.append("action_units.png")
    return written


def run(args) -> int:
    import json
    import sys
    from pathlib import Path

    from headfit.errors import HeadfitError

    if args.rebuild:
        try:
            from prototype import build
        except ImportError:
            raise HeadfitError("prototype.build is not available yet") from None
        main = getattr(build, "main", None)
        if main is None:
            raise HeadfitError("prototype.build has no main()")
        return int(main([]) or 0)  # its own defaults, not our command line
    proto = _load(args)
    if args.json:
        sys.stdout.write(json.dumps(_summary(proto)) + "\n")
        return 0
    from headfit.atomic import check_output_dir, output_dir

    out = Path(args.render)
    check_output_dir(out, inputs=[args.byo], kind="prototype-render")  # and its parent must exist
    with output_dir(out, inputs=[args.byo], kind="prototype-render") as tmp:
        names = render_sheets(proto, Path(tmp), args.size)
    print(f"wrote {len(names)} images to {out}")
    return 0
