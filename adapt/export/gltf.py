"""glTF 2.0 (GLB) export of a rigged head: skin, parts, morph targets, jaw joint, eyes, clips.

Layout of the file (metres, +Y up, looking along +Z — the head frame scaled by 0.001):

* ``skin`` — the textured skin mesh at the scene root, skinned to two joints (``skull`` and
  ``jaw``; weights from the rig's jaw weights) and carrying morph targets:

  - one per rig control at weight 1 (every Waters muscle: exact, since a muscle evaluated from
    the rest pose is linear in its contraction; eyelid rotations are not linear and are
    sampled at weight 1),
  - one per FACS action unit of the prototype's table (``AU01`` …, zero-padded),
  - Apple ARKit's 52 blendshapes (:mod:`adapt.export.arkit`), named exactly as ARKit spells them.

  AU and ARKit targets are the *whole* skin deformation of their controls at weight 1,
  including the jaw's share, so a morph-only client (ARKit-driven engines, Blender shape keys)
  opens the mouth with ``jawOpen``. Target names are in ``mesh.extras.targetNames``.
  With ``head.normal_map`` (:mod:`adapt.export.normalmap`) the skin's material has a
  ``normalTexture`` (PNG, linear) and the primitive the ``TANGENT`` frame it was baked in.
* the parts that move carry targets of the same names (``RigExport.part_targets``): the lower
  teeth every AU/ARKit shape that moves the jaw, each eyeball its ``eyeLook*`` (the rotation
  baked) and gaze AUs, the mouth socket (skull-held, its floor following the jaw by
  ``Part.jaw_weight``) the jaw shapes and one target per jaw control.
* ``skull`` (joint, identity) → ``jaw`` (joint at the jaw pivot; ``teeth_lower`` and any part
  attached to the jaw are its children, so they follow it), ``eye_L``/``eye_R`` (nodes at the
  eye centres, rotate them for gaze), and the skull-fixed parts.
* Animations: the six universal expressions and a demo sequence, as morph weights of the
  control targets (and the socket's jaw-control targets) plus jaw/eye rotations and
  translations; ``arkit_demo``, ARKit weights by name alone on every mesh that has them.

**One convention, so nothing moves twice:** drive *either* the AU/ARKit targets by name on
every mesh (a face tracker, Blender shape keys; the joints stay at rest) *or* the per-control
targets with the joints (the clips, skinning users). A ``jawOpen`` weight together with a
rotated jaw joint opens the jaw twice.
* ``extras.headfit`` on the skin node: controls, muscles (``to_json``), the rig itself, the
  AU/ARKit/expression → control tables, per-target kind, and notes. ``asset.extras`` records
  the unit conversion.

Morph deltas that touch few vertices are written as sparse accessors.

This module lays the head out; the pieces it assembles live beside it: the targets, jaw weights
and pivots (:mod:`adapt.export.rig_targets`), the clips (:mod:`adapt.export.clips`), the target
arrays (:mod:`adapt.export.morphs`), the container (:mod:`adapt.export.glb`, read back by
:mod:`adapt.export.glb_read`) and the texture's PNG (:mod:`adapt.export.png`).
"""

from __future__ import annotations

import numpy as np

from adapt.export.clips import (ARKIT_DEMO_KEYS, FrameTable, clip_track, demo_key, demo_track, eye_samples,
                                expression_track, frame_arrays, jaw_samples, named_track)
from adapt.export.glb import ARRAY_BUFFER, ELEMENT_ARRAY_BUFFER, FLOAT, MM_TO_M, UBYTE, UINT, GlbBuilder, mat4
from adapt.export.glb_read import read_glb_summary, summarize
from adapt.export.morphs import NormalDeltas, first_duplicates, moved_rows_each, target_rows
from adapt.export import normalmap
from adapt.export.png import skin_jpeg, texture_png
from adapt.export.rig_targets import RigExport, at_level, part_centroid, rig_controls, rig_export
from headfit.atomic import MARK, write_bytes
from headfit.triangles import vertex_normals

# read_glb_summary is offered here too: what write_glb returns is its summary of the file.
__all__ = ["CLIP_EXPRESSIONS", "build_glb", "read_glb_summary", "write_glb"]

#: Expressions exported as clips: the six universal ones (Ekman), in the file's clip order.
CLIP_EXPRESSIONS = ["happiness", "anger", "fear", "surprise", "disgust", "sadness"]
_NODES = ("jaw", "eye_L", "eye_R")  # the rig's moving nodes
_QUAT_ID = np.array([0.0, 0.0, 0.0, 1.0])
_QUAT_TOL = 1e-08 + 1e-05 * np.abs(_QUAT_ID)  # np.isclose's default atol and rtol


def build_glb(head, morphs: bool = True, animations: bool = True, sparse: bool = True,
              eps: float = 1e-7, fps: float = 30.0, rx: RigExport | None = None,
              expressions: dict | None = None, normal_morphs: bool = True,
              texture_image: bytes | None = None, normal_image: bytes | None = None) -> bytes:
    """The GLB bytes of ``head`` (see the module docstring for the layout).

    ``expressions`` (name → control weights) replaces :data:`prototype.facs.EXPRESSIONS`;
    ``normal_morphs`` adds NORMAL deltas to the targets (viewers shade the deformed skin);
    ``texture_image``: :func:`adapt.export.png.skin_jpeg` of ``head.texture`` when the caller
    has it; ``normal_image``: the PNG of ``head.normal_map`` likewise.
    """
    return _build(head, morphs, animations, sparse, eps, fps, rx, expressions, normal_morphs, texture_image,
                  normal_image).glb()


def write_glb(head, path, morphs: bool = True, animations: bool = True, sparse: bool = True,
              **options) -> dict:
    """Write ``head`` as a binary glTF 2.0 file, atomically.

    Parameters
    ----------
    head : adapt.head.Head
    path : path-like
        Output ``.glb``.
    morphs : bool
        Write morph targets (per control, per AU, ARKit's 52).
    animations : bool
        Write the expression clips and the demo sequence.
    sparse : bool
        Store morph targets that touch few vertices as sparse accessors.
    **options
        The other keywords of :func:`build_glb`.

    Returns
    -------
    dict
        :func:`adapt.export.glb_read.read_glb_summary` of the written file.
    """
    b = _build(head, morphs=morphs, animations=animations, sparse=sparse, **options)
    data = b.glb()
    write_bytes(path, data)
    return summarize(b.g, b.bin.getbuffer())  # what parse_glb(data) would give back, unparsed


def _build(head, morphs: bool = True, animations: bool = True, sparse: bool = True,
           eps: float = 1e-7, fps: float = 30.0, rx: RigExport | None = None,
           expressions: dict | None = None, normal_morphs: bool = True,
           texture_image: bytes | None = None, normal_image: bytes | None = None) -> GlbBuilder:
    """:func:`build_glb` up to the GLB bytes: the filled :class:`adapt.export.glb.GlbBuilder`."""
    b = _new_document(head)
    bound, rx = _rig_export_for(head, morphs, animations, rx, expressions)
    skin_node, skinned, n_sparse = _skin(b, head, rx, sparse, eps, normal_morphs, texture_image, normal_image)
    holders, pivots_m, part_nodes = _skeleton(b, head, rx, skin_node, skinned, (sparse, eps, normal_morphs))
    if animations and bound is not None:
        _clips(b, head, bound, rx, fps, skin_node, holders, part_nodes)
    if animations and rx.names:
        meshes = [(skin_node, list(rx.names))] + [(part_nodes[n], [t for t, _, _ in rx.part_targets.get(n, [])])
                                                  for n in part_nodes]
        add_named_clip(b, "arkit_demo", *named_track(ARKIT_DEMO_KEYS, fps), meshes)
    b.g["nodes"][skin_node]["extras"] = {"headfit": _headfit_extras(head, bound, rx, pivots_m, n_sparse)}
    for key in [k for k, v in b.g.items() if isinstance(v, list) and not v]:
        del b.g[key]  # glTF forbids empty arrays
    return b


def _new_document(head) -> GlbBuilder:
    """An empty document whose ``asset.extras`` say who wrote it and the unit conversion."""
    b = GlbBuilder()
    b.g["asset"]["extras"] = {
        "written_by": MARK, "units": "metres", "source_units": head.units, "scale_from_source": MM_TO_M,
        "note": "positions are the head frame (mm) scaled by 0.001; +Y up, face looks along +Z",
    }
    b.g.update(images=[], samplers=[], textures=[], materials=[], meshes=[], nodes=[], skins=[],
               animations=[])
    return b


def _rig_export_for(head, morphs: bool, animations: bool, rx: RigExport | None, expressions):
    """``(bound rig, RigExport)`` of what the file will hold: no targets without ``morphs``, only
    the pivots without morphs and animations, the jaw pivot always."""
    bound = head.bound_rig() if head.rig is not None and (morphs or animations) else None
    if rx is None:
        rx = rig_export(head, bound) if (morphs or animations) else RigExport(
            deltas=np.zeros((0, len(head.vertices), 3)), jaw_weights=np.zeros(len(head.vertices)),
            pivots={k: c for k in _NODES if (c := part_centroid(head, k)) is not None})
    if expressions is not None:
        rx.expressions = {k: dict(v) for k, v in expressions.items()}
    if not morphs:
        rx.names, rx.kinds, rx.target_controls, rx.control_targets = [], [], [], {}
        rx.inbetween_targets, rx.cross_targets = {}, {}
        rx.deltas = np.zeros((0, len(head.vertices), 3))
    rx.pivots.setdefault("jaw", np.asarray(head.vertices, float).mean(0))
    return bound, rx


#: PBR roughness of the parts, by part name or attachment: the eyeballs are wet (the cornea's
#: and the tear film's highlight is small and sharp), enamel has a soft gloss, the tongue is
#: moist; anything else 0.5.
PART_ROUGHNESS = {"eye_L": 0.08, "eye_R": 0.08, "teeth_upper": 0.3, "teeth_lower": 0.3, "tongue": 0.4,
                  "mouth_socket": 0.6}


def _material(b: GlbBuilder, name, color=(0.8, 0.8, 0.8), tex=None, rough=0.6, data=None, encode=texture_png) -> int:
    """A PBR material, textured with ``tex``: its encoded bytes ``data`` when the caller has
    them (PNG or JPEG, told by their first bytes), else ``encode(tex)``."""
    g = b.g
    m = {"name": name, "pbrMetallicRoughness": {
        "baseColorFactor": [float(c) for c in (list(color)[:3] + [1.0])],
        "metallicFactor": 0.0, "roughnessFactor": rough}}
    if tex is not None:
        data = encode(tex) if data is None else data
        m["pbrMetallicRoughness"]["baseColorTexture"] = {"index": b.texture(data, f"{name}_texture")}
        m["pbrMetallicRoughness"]["baseColorFactor"] = [1.0, 1.0, 1.0, 1.0]
    g["materials"].append(m)
    return len(g["materials"]) - 1


def _primitive(b: GlbBuilder, v_m, faces, uv, mat, normals=True) -> dict:
    """A triangle primitive: positions (m), vertex normals, texture coordinates, indices."""
    attrs = {"POSITION": b.accessor(v_m, FLOAT, "VEC3", ARRAY_BUFFER, minmax=True)}
    if normals:
        nrm = vertex_normals(np.asarray(v_m, float), np.asarray(faces))
        attrs["NORMAL"] = b.accessor(nrm, FLOAT, "VEC3", ARRAY_BUFFER)
    if uv is not None and np.ndim(uv) == 2 and len(uv) == len(v_m):
        uv = np.asarray(uv, float)
        uvg = np.column_stack([uv[:, 0], 1.0 - uv[:, 1]])  # glTF's v points down the image
        attrs["TEXCOORD_0"] = b.accessor(uvg, FLOAT, "VEC2", ARRAY_BUFFER)
    idx = b.accessor(np.asarray(faces, np.int64).reshape(-1), UINT, "SCALAR", ELEMENT_ARRAY_BUFFER)
    return {"attributes": attrs, "indices": idx, "material": mat, "mode": 4}


def _normal_texture(b: GlbBuilder, mat: int, prim: dict, skin, nmap, data=None) -> None:
    """The skin's tangent-space normal map (:mod:`adapt.export.normalmap`): the material's
    ``normalTexture`` (PNG, linear) and the primitive's ``TANGENT``, the very frame the map was
    baked in (without it, the glTF 2.0 spec has clients make MikkTSpace tangents of their own);
    ``skin``: the written ``(vertices, faces, uv)``."""
    data = normalmap.normal_png(nmap) if data is None else data
    b.g["materials"][mat]["normalTexture"] = {"index": b.texture(data, "skin_normal")}
    v, f, uv = skin
    tang = normalmap.tangents(np.asarray(v, float), f, uv).astype(np.float32)
    prim["attributes"]["TANGENT"] = b.accessor(tang, FLOAT, "VEC4", ARRAY_BUFFER)


def _node(b: GlbBuilder, **kw) -> int:
    """A node with the given properties (None ones left out); returns its index."""
    b.g["nodes"].append({k: v for k, v in kw.items() if v is not None})
    return len(b.g["nodes"]) - 1


def _skin(b: GlbBuilder, head, rx: RigExport, sparse, eps, normal_morphs, image,
          normal_image=None) -> tuple[int, bool, int]:
    """The skin mesh and its node: textured, with the morph targets and the jaw's skinning.

    Returns ``(skin node, skinned, number of sparse targets)``. With ``head.lod`` the skin is the
    finer level's, its targets and jaw weights mapped by the level's operator (:func:`at_level`).
    """
    rest, faces, uv, lod = skin_arrays(head)
    if lod is not None:
        rx = at_level(rx, lod)
    has_uv = uv is not None and np.ndim(uv) == 2 and len(uv) == len(rest)
    skin_mat = _material(b, "skin", (0.82, 0.66, 0.58), head.texture if has_uv else None, data=image, encode=skin_jpeg)
    prim = _primitive(b, rest * MM_TO_M, faces, uv, skin_mat)
    nmap = getattr(head, "normal_map", None)
    if has_uv and nmap is not None:
        _normal_texture(b, skin_mat, prim, (rest, faces, uv), nmap, normal_image)
    n_sparse = 0
    if rx.names:
        prim["targets"], n_sparse = _morph_targets(b, rest, faces, rx.target_deltas, sparse, eps, normal_morphs)
    skinned = _jaw_skinning(b, prim, rx.jaw_weights)
    mesh = {"name": "skin", "primitives": [prim]}
    if rx.names:
        mesh["weights"] = [0.0] * len(rx.names)
        mesh["extras"] = {"targetNames": list(rx.names)}
    b.g["meshes"].append(mesh)
    return _node(b, name="skin", mesh=0), skinned, n_sparse


def skin_arrays(head):
    """``(vertices mm, faces, uv, lod)`` of the skin as written: ``head.lod``'s finer level
    (:class:`adapt.fit.lod.SkinLod`) when it has one, else the head's own skin (lod None)."""
    lod = getattr(head, "lod", None)
    if lod is None:
        return np.asarray(head.vertices, float), head.faces, head.uv, None
    return np.asarray(lod.positions(head.vertices), float), lod.faces, lod.uv, lod


def _morph_targets(b: GlbBuilder, rest, faces, deltas, sparse, eps, normal_morphs) -> tuple[list, int]:
    """A mesh's morph targets from its per-target ``deltas`` (mm): POSITION and, with
    ``normal_morphs``, NORMAL deltas in metres; and how many are sparse."""
    D = [np.asarray(d, float) for d in deltas]
    K, n = len(D), len(rest)
    sums, moved, k, v, vals = moved_rows_each(D, n)
    # All targets' rows at once (a row that does not move is zero in every output).
    pos = target_rows(k, v, vals * MM_TO_M, eps * MM_TO_M, K)
    # A target equal to an earlier one bit for bit (an AU that is one control, the eye
    # looks that move no skin) points to that one's accessors: glTF lets targets share them
    first = first_duplicates(D, moved, sums)
    uniq = np.flatnonzero(first == np.arange(K))
    where = np.zeros(K, np.int64)
    where[uniq] = np.arange(len(uniq))
    # normal deltas, so viewers shade the deformed skin (a jaw drop, a puffed cheek)
    nrm = None
    if normal_morphs:
        nrm = target_rows(*NormalDeltas(rest, faces).many(D, moved, uniq), 1e-4, len(uniq))
    # accessors in file order: POSITION then NORMAL of each distinct target
    accs = b.morph_many([r for j, k in enumerate(uniq) for r in ((pos[k], nrm[j]) if nrm is not None else (pos[k],))],
                        n, sparse)
    step = 1 if nrm is None else 2
    targets, n_sparse = [], 0
    for k in range(K):
        j = step * where[first[k]]
        a, was_sparse = accs[j]
        n_sparse += was_sparse
        targets.append({"POSITION": a})
        if nrm is not None:
            targets[-1]["NORMAL"] = accs[j + 1][0]
    return targets, n_sparse


def _jaw_skinning(b: GlbBuilder, prim: dict, jaw_weights) -> bool:
    """JOINTS_0/WEIGHTS_0 of the skin (joint 0 the skull, 1 the jaw) when any vertex follows the
    jaw; returns whether it does."""
    jw = np.clip(np.asarray(jaw_weights, float), 0, 1)
    skinned = bool(jw.max(initial=0) > 0)
    if skinned:
        joints = np.zeros((len(jw), 4), np.uint8)
        joints[:, 1] = jw > 0  # a joint with zero weight must be index 0 (validator)
        wts = np.zeros((len(jw), 4), np.float32)
        wts[:, 1] = jw.astype(np.float32)
        wts[:, 0] = 1.0 - wts[:, 1]
        prim["attributes"]["JOINTS_0"] = b.accessor(joints, UBYTE, "VEC4", ARRAY_BUFFER)
        prim["attributes"]["WEIGHTS_0"] = b.accessor(wts, FLOAT, "VEC4", ARRAY_BUFFER)
    return skinned


def _skeleton(b: GlbBuilder, head, rx: RigExport, skin_node: int, skinned: bool, morph_opts) -> tuple[dict, dict, dict]:
    """skull → jaw and the eyes, the parts under the node they follow, the skin's joints, the
    scene. Returns ``(node of each holder, pivots in metres, node of each part)``."""
    g = b.g
    skull = _node(b, name="skull", children=[])
    pivots_m = {k: np.asarray(p, float) * MM_TO_M for k, p in rx.pivots.items()}
    jaw = _node(b, name="jaw", translation=[float(x) for x in pivots_m["jaw"]], children=[])
    g["nodes"][skull]["children"].append(jaw)
    holders = {"skull": skull, "jaw": jaw}
    for eye in ("eye_L", "eye_R"):
        if eye in pivots_m:
            holders[eye] = _node(b, name=eye, translation=[float(x) for x in pivots_m[eye]], children=[])
            g["nodes"][skull]["children"].append(holders[eye])
    part_nodes = {name: _part(b, name, p, holders, pivots_m, rx.part_targets.get(name, []), morph_opts)
                  for name, p in head.parts.items()}
    for nd in g["nodes"]:
        if nd.get("children") == []:
            del nd["children"]
    if skinned:
        ibm = np.stack([np.eye(4), np.eye(4)])
        ibm[1, :3, 3] = -pivots_m["jaw"]
        acc = b.accessor(np.stack([np.asarray(mat4(m), np.float32) for m in ibm]), FLOAT, "MAT4")
        g["skins"].append({"name": "head_rig", "joints": [skull, jaw], "skeleton": skull,
                           "inverseBindMatrices": acc})
        g["nodes"][skin_node]["skin"] = 0
    g["scenes"] = [{"name": head.name, "nodes": [skin_node, skull]}]
    g["scene"] = 0
    return holders, pivots_m, part_nodes


def _part(b: GlbBuilder, name, p, holders: dict, pivots_m: dict, targets=(), morph_opts=(True, 1e-7, True)):
    """A part's mesh, as a child of the node it is attached to (relative to that node's pivot),
    with its own morph targets (:attr:`adapt.export.rig_targets.RigExport.part_targets`: the
    ARKit, AU and, for the socket, jaw-control targets that move it) named in ``extras``."""
    g = b.g
    attach = p.attach if p.attach in holders else "skull"
    origin = pivots_m.get(attach, np.zeros(3)) if attach != "skull" else np.zeros(3)
    tex = getattr(p, "texture", None)
    mat = _material(b, name, p.color or (0.9, 0.9, 0.9), tex if p.uv is not None else None,
                    rough=PART_ROUGHNESS.get(name, PART_ROUGHNESS.get(attach, 0.5)))
    pv = np.asarray(p.vertices, float) * MM_TO_M - origin
    uv = np.asarray(p.uv, float) if (p.uv is not None and tex is not None) else None
    prim = _primitive(b, pv, p.faces, uv, mat)
    mesh = {"name": name, "primitives": [prim]}
    if targets:
        sparse, eps, normal_morphs = morph_opts
        prim["targets"], _ = _morph_targets(b, np.asarray(p.vertices, float), p.faces, [d for _, _, d in targets],
                                            sparse, eps, normal_morphs)
        mesh["weights"] = [0.0] * len(targets)
        mesh["extras"] = {"targetNames": [t for t, _, _ in targets]}
    g["meshes"].append(mesh)
    child = _node(b, name=name if name not in holders else f"{name}_mesh", mesh=len(g["meshes"]) - 1)
    if p.jaw_weight is not None:  # read back by adapt.export.animate
        g["nodes"][child]["extras"] = {"headfit": {"jaw_weight": [round(float(w), 6) for w in p.jaw_weight]}}
    g["nodes"][holders[attach]]["children"].append(child)
    return child


def _clips(b: GlbBuilder, head, bound, rx: RigExport, fps, skin_node: int, holders: dict, part_nodes: dict):
    """The expression clips and the demo sequence."""
    # The tracks depend only on the expression table and fps: made once per process.
    clips = [(e, *clip_track(("expression", tuple(rx.expressions[e].items()), fps),
                             lambda e=e: expression_track(rx.expressions[e], fps=fps)))
             for e in CLIP_EXPRESSIONS if e in rx.expressions]
    if rx.expressions:
        clips.append(("demo", *clip_track(("demo", demo_key(), fps), lambda: demo_track(fps))))
    cache = {}
    nodes = {k: holders[k] for k in _NODES if k in holders}
    for name, times, table in clips:
        _add_clip(b, bound, rx, name, times, table.frames, skin_node, nodes, cache, table, part_nodes)


def _add_clip(b: GlbBuilder, bound, rx: RigExport, name, times, frames, skin_node, nodes, cache=None, table=None,
              part_nodes=None):
    """One animation: the skin's morph weights, the moving nodes' translations and rotations, and
    the weights of the parts no node carries (the mouth socket's jaw-control targets)."""
    g = b.g
    table = FrameTable(frames) if table is None else table
    mws, keys, taus, qs = frame_arrays(bound, rx, frames, cache, table)
    t_acc = b.accessor(np.asarray(times, np.float32), FLOAT, "SCALAR", minmax=True)
    samplers, channels = [], []
    if rx.names:
        samplers.append({"input": t_acc, "output": b.accessor(mws.reshape(-1), FLOAT, "SCALAR"),
                         "interpolation": "LINEAR"})
        channels.append({"sampler": 0, "target": {"node": skin_node, "path": "weights"}})
    for pname, node in (part_nodes or {}).items():
        targets = rx.part_targets.get(pname, [])
        ctl = [(j, table.cols[t]) for j, (t, kind, _) in enumerate(targets) if kind == "control" and t in table.cols]
        if not ctl:
            continue
        pw = np.zeros((len(frames), len(targets)))
        pw[:, [j for j, _ in ctl]] = table.W[:, [c for _, c in ctl]]
        samplers.append({"input": t_acc, "output": b.accessor(pw.reshape(-1).astype(np.float32), FLOAT, "SCALAR"),
                         "interpolation": "LINEAR"})
        channels.append({"sampler": len(samplers) - 1, "target": {"node": node, "path": "weights"}})
    # per node: every frame's quaternion np.isclose to the identity (finite (0, 0, 0, 1): the
    # test reduces to |q − id| <= atol + rtol |id|), all nodes at once
    still = (np.abs(qs - _QUAT_ID) <= _QUAT_TOL).all(axis=(0, 2)) if len(mws) else None
    for key, nd in nodes.items():
        if key not in keys or not len(mws):
            continue
        j = keys.index(key)
        if still[j]:
            continue
        tr = taus[:, j]
        q = qs[:, j].copy()
        q *= np.sign(q[:, 3:4] + 1e-12)  # keep quaternions in one hemisphere for LINEAR slerp
        for path, arr in (("translation", tr), ("rotation", q)):
            samplers.append({"input": t_acc, "output": b.accessor(arr, FLOAT, None),
                             "interpolation": "LINEAR"})
            channels.append({"sampler": len(samplers) - 1, "target": {"node": nd, "path": path}})
    if channels:
        g["animations"].append({"name": name, "samplers": samplers, "channels": channels})


def add_named_clip(b: GlbBuilder, name, times, frames, meshes):
    """An animation of morph weights by target name alone (ARKit weights from a face tracker):
    ``frames`` ``[{target name: weight}]`` at ``times``, a weights channel for each of ``meshes``
    ``[(node, its target names)]`` that has one of the names. No joint and no node is keyed: the
    file's ARKit and AU targets carry the parts themselves (:mod:`adapt.export.rig_targets`,
    ``part_targets``). Returns the animation's index, or None when no mesh has any name."""
    t_acc = None
    samplers, channels = [], []
    for node, names in meshes:
        col = {n: j for j, n in enumerate(names)}
        hit = sorted({n for f in frames for n in f if n in col})
        if not hit:
            continue
        w = np.zeros((len(frames), len(names)), np.float32)
        for i, f in enumerate(frames):
            for n in hit:
                w[i, col[n]] = f.get(n, 0.0)
        if t_acc is None:
            t_acc = b.accessor(np.asarray(times, np.float32), FLOAT, "SCALAR", minmax=True)
        samplers.append({"input": t_acc, "output": b.accessor(w.reshape(-1), FLOAT, "SCALAR"), "interpolation": "LINEAR"})
        channels.append({"sampler": len(samplers) - 1, "target": {"node": node, "path": "weights"}})
    if not channels:
        return None
    b.g["animations"].append({"name": name, "samplers": samplers, "channels": channels})
    return len(b.g["animations"]) - 1


def _headfit_extras(head, bound, rx: RigExport, pivots_m: dict, n_sparse: int) -> dict:
    """``extras.headfit`` of the skin node: the rig and its tables, for clients and re-export."""
    rig = head.rig
    lod = getattr(head, "lod", None)
    masks = (head.masks or {}) if lod is None else lod.masks
    rest = np.asarray(head.vertices if lod is None else lod.vertices, float)
    # plain values already but for what rigs put in their JSON: numpy values there are
    # converted while the glb's JSON is encoded (json_default), not by a copy of the tree
    return {
        "controls": rig_controls(head),
        "muscles": [m.to_json() for m in getattr(rig, "muscles", [])] if rig is not None else [],
        "rig": rig.to_json() if rig is not None and hasattr(rig, "to_json") else None,
        "target_kinds": dict(zip(rx.names, rx.kinds)),
        "target_controls": dict(zip(rx.names, rx.target_controls)),
        "control_targets": rx.control_targets,
        "inbetween_targets": rx.inbetween_targets,
        "cross_targets": [[c, m, i] for i, (c, m) in rx.cross_targets.items()],
        "jaw_controls": rx.jaw_controls, "eye_controls": rx.eye_controls,
        "jaw_rotations": jaw_samples(bound, rx) if bound is not None else [],
        "eye_rotations": eye_samples(bound, rx) if bound is not None else [],
        "pivots_m": {k: [float(x) for x in v] for k, v in pivots_m.items()},
        "nonlinear_controls_mm": rx.nonlinear,
        "action_units": rx.action_units, "expressions": rx.expressions,
        "arkit": rx.arkit,
        "jaw": ("skin is skinned to joints skull/jaw (jaw weights from the rig); AU/ARKit targets "
                "include the jaw's skin motion at weight 1 for morph-only clients; clips drive "
                "the per-control targets + the jaw joint — do not use both at once"),
        "sparse_targets": n_sparse,
        # for re-export from the glb alone (headfit export/animate): landmarks and small masks
        "landmarks": {k: [float(x) for x in np.asarray(p, float)] for k, p in (head.landmarks or {}).items()},
        "masks": {k: np.flatnonzero(m).tolist() for k, m in masks.items()
                  if 0 < np.count_nonzero(m) < 0.2 * len(rest)},
        **({} if lod is None else {"lod": {"level": lod.level, "coarse_vertices": len(lod.coarse),
                                           "note": "the rig's vertex indices and triangles are the coarse skin's: "
                                                   "fine vertices 0..coarse_vertices-1; fine face 4^level t + j "
                                                   "lies in coarse face t; targets and jaw weights are S times "
                                                   "the coarse ones (adapt.fit.lod)"}}),
    }
