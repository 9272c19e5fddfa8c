"""``headfit export``: re-export an adapted head (glb, obj, ply)."""

HELP = "re-export an adapted head (glb, obj, ply)"


def register(sub):
    p = sub.add_parser("export", help=HELP, description=(
        "Re-export the head of OUT (read from OUT/head.glb, which holds the rest skin, UVs, "
        "texture, parts, landmarks and the rig) as glb (rebuilt from the rig: morph targets, "
        "jaw, eyes, clips), obj (+ mtl + texture png) or ply (vertex colours); optionally posed "
        "with --expression."))
    p.add_argument("out", metavar="OUT", help="an output folder with head.glb, or a .glb file")
    p.add_argument("--format", choices=["glb", "obj", "ply"], default="glb",
                   help="glb (rig, morphs, clips; metres), obj (+ mtl + texture png; mm) or ply (vertex colours; mm)")
    p.add_argument("-o", "--output", metavar="PATH", help="output file (default OUT/head_export.<format>)")
    p.add_argument("--expression", metavar="NAME", help="pose the mesh (obj/ply) with this expression")
    p.add_argument("--no-morphs", action="store_true", help="glb: no morph targets")
    p.add_argument("--no-animations", action="store_true", help="glb: no clips")
    p.add_argument("--dense", action="store_true", help="glb: dense (not sparse) morph accessors")
    return p


def run(args) -> int:
    from pathlib import Path

    from adapt.export.animate import load_head
    from headfit.atomic import check_output_file
    from headfit.errors import HeadfitError
    from adapt.export.viewer import find_glb

    src = find_glb(args.out)
    out = Path(args.output) if args.output else src.parent / f"head_export.{args.format}"
    if out.suffix.lower() != f".{args.format}":
        raise HeadfitError(f"--format {args.format} writes a .{args.format} file", path=out)
    # an OBJ brings its .mtl and texture .png beside it: none may replace a user's file
    siblings = ([out.with_suffix(".mtl"), out.with_name(f"{out.stem}_texture.jpg")]
                if args.format == "obj" else [])
    for path in [out] + siblings:
        check_output_file(path, inputs=[src])
    head = load_head(src)
    if args.format == "glb":
        if args.expression:
            raise HeadfitError("--expression poses obj/ply only (the glb carries the rig and clips)")
        info = export_glb(head, out, morphs=not args.no_morphs, animations=not args.no_animations,
                                 sparse=not args.dense)
    else:
        info = export_mesh(head, out, fmt=args.format, expression=args.expression)
    print(f"headfit export: {info}")
    return 0


def export_glb(head, out, morphs=True, animations=True, sparse=True) -> str:
    """Rebuild the glb from the head's rig (or without rig data when it has none)."""
    from adapt.export.gltf import write_glb

    if head.rig is None:
        morphs = animations = False
    s = write_glb(head, out, morphs=morphs, animations=animations, sparse=sparse)
    sk = s["meshes"]["skin"]
    return f"{out}: {sk['vertices']} vertices, {sk['targets']} morph targets, {len(s['animations'])} clips"


def posed_head(head, expression=None):
    """A copy of ``head`` with the skin and parts in ``expression`` (unchanged when None)."""
    import dataclasses

    if not expression:
        return head
    from prototype.facs import controls_for

    bound = head.bound_rig()
    w = controls_for(expression, controls=head.rig.controls)
    T = bound.part_transforms(w)
    parts = {}
    for name, p in head.parts.items():
        parts[name] = dataclasses.replace(p, vertices=p.posed(T))
    posed = dataclasses.replace(head, vertices=bound.deform(w), parts=parts)
    return posed


def export_mesh(head, out, fmt="obj", expression=None) -> str:
    """Skin + parts as OBJ (the adapt command's writer: + .mtl + texture PNG) or PLY (vertex
    colours), head frame in mm, optionally posed."""
    from pathlib import Path

    import numpy as np


    head = posed_head(head, expression)
    out = Path(out)
    if fmt == "obj":
        from adapt.export.outputs import write_obj

        files = write_obj(head, out.parent, stem=out.stem)
        return f"{out}: {', '.join(files[1:])} beside it (mm, head frame)"
    from adapt.scan.rangeio import write_mesh_ply

    vs, fs, cs, off = [], [], [], 0
    for m in head.meshes_for_render():
        n = len(m["vertices"])
        if m.get("texture") is not None:
            tex = np.asarray(m["texture"])
            h, w_ = tex.shape[:2]
            x = np.clip((m["uv"][:, 0] * w_).astype(int), 0, w_ - 1)
            y = np.clip(((1 - m["uv"][:, 1]) * h).astype(int), 0, h - 1)
            col = tex[y, x]
        else:
            col = np.tile(np.asarray(m.get("color", (0.9, 0.9, 0.9)), float)[:3], (n, 1))
        vs.append(m["vertices"])
        fs.append(np.asarray(m["faces"]) + off)
        cs.append(np.asarray(col, float)[:, :3])
        off += n
    write_mesh_ply(out, np.concatenate(vs), np.concatenate(fs), colors=np.concatenate(cs))
    return f"{out}: {off} vertices (mm, head frame)"
