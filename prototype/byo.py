"""Bring your own prototype: an artist's head mesh + landmark vertices → a rigged prototype.

The spec is a small JSON file (format in ``prototype/README_BYO.md``)::

    {"format": "headfit-byo-prototype", "version": 1,
     "name": "ict", "mesh": "generic_neutral_mesh.obj", "units": "cm",
     "keep_vertices": 11248,
     "landmark_vertices": [1225, 1888, ...]}          # 68 vertex indices in iBUG order

``mesh`` is an OBJ (vertex order kept, polygons fanned into triangles) or PLY, relative to the
spec file. ``landmark_vertices`` is either a list of 68 indices in iBUG order or a dict
``name → index`` (``ibug01`` … plus the paper's six when known). ``keep_vertices`` (optional)
keeps only the first K vertices and the faces among them (drop eyeballs, teeth … that the skin
does not own). ``masks`` (optional): ``name → list of vertex indices``. ``rig`` (optional): a rig
JSON file to use instead of placing one automatically; otherwise the rig comes from
:func:`prototype.rig_placement.rig_from_landmarks` — the same code that rigs the default head.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from headfit.errors import HeadfitError, read_json
from headfit.units import mm_per_unit
from prototype.model import Prototype
from prototype.rig import Rig
from prototype.rig_placement import rig_from_landmarks

FORMAT = "headfit-byo-prototype"
VERSION = 1


def read_mesh(path):
    """(vertices, faces) of an OBJ (vertex order kept, polygons fanned) or PLY file."""
    p = Path(path)
    if not p.exists():
        raise HeadfitError("mesh file not found", path=p)
    if p.suffix.lower() == ".obj":
        verts, faces = [], []
        try:
            with open(p, encoding="utf-8", errors="replace") as fh:
                for line in fh:
                    if line.startswith("v "):
                        verts.append([float(x) for x in line.split()[1:4]])
                    elif line.startswith("f "):
                        idx = [int(t.split("/")[0]) for t in line.split()[1:]]
                        idx = [i - 1 if i > 0 else len(verts) + i for i in idx]
                        faces += [[idx[0], idx[k], idx[k + 1]] for k in range(1, len(idx) - 1)]
        except ValueError as e:
            raise HeadfitError(f"malformed OBJ: {e}", path=p) from None
        v, f = np.asarray(verts, float).reshape(-1, 3), np.asarray(faces, np.int64).reshape(-1, 3)
    elif p.suffix.lower() == ".ply":
        import trimesh  # lazy: trimesh is heavy and only PLY files need it

        try:
            m = trimesh.load(p, process=False, force="mesh")
        except Exception as e:  # noqa: BLE001 - any reader failure is a bad file
            raise HeadfitError(f"cannot read PLY: {e}", path=p) from None
        v, f = np.asarray(m.vertices, float), np.asarray(m.faces, np.int64)
    else:
        raise HeadfitError("mesh must be .obj or .ply", path=p)
    if len(v) == 0 or len(f) == 0:
        raise HeadfitError("mesh has no vertices or no faces", path=p)
    if f.min() < 0 or f.max() >= len(v):
        raise HeadfitError("face refers to a vertex that does not exist", path=p)
    return v, f


def _landmark_tri(vertices, faces, index: dict):
    """name → (triangle, barycentric) with the landmark at a corner of one of its triangles."""
    first = {}
    for t, tri in enumerate(faces):
        for c, vi in enumerate(tri):
            first.setdefault(int(vi), (t, c))
    out = {}
    for name, vi in index.items():
        if vi not in first:
            raise HeadfitError(f"landmark {name} is vertex {vi}, which no kept face uses")
        t, c = first[vi]
        b = [0.0, 0.0, 0.0]
        b[c] = 1.0
        out[name] = (t, tuple(b))
    return out


def load_byo(spec_path):
    """Load a bring-your-own prototype spec into a rigged ``Prototype`` (units converted to mm)."""
    sp = Path(spec_path)
    spec = read_json(sp, "prototype spec")
    if not isinstance(spec, dict) or spec.get("format") != FORMAT:
        raise HeadfitError(f"not a {FORMAT} spec (missing \"format\": \"{FORMAT}\")", path=sp)
    if int(spec.get("version", 0)) > VERSION:
        raise HeadfitError(f"spec version {spec['version']} is newer than supported {VERSION}", path=sp)
    units = spec.get("units", "mm")
    scale = mm_per_unit(units, where=sp)
    if "mesh" not in spec or "landmark_vertices" not in spec:
        raise HeadfitError("spec needs 'mesh' and 'landmark_vertices'", path=sp)
    v, f = read_mesh(sp.parent / spec["mesh"])
    keep = spec.get("keep_vertices")
    if keep is not None:
        keep = int(keep)
        v = v[:keep]
        f = f[(f < keep).all(1)]
    v = v * scale
    lv = spec["landmark_vertices"]
    if isinstance(lv, list):
        if len(lv) != 68:
            raise HeadfitError(f"landmark_vertices has {len(lv)} entries, expected 68 (iBUG order)", path=sp)
        index = {f"ibug{i + 1:02d}": int(j) for i, j in enumerate(lv)}
    elif isinstance(lv, dict):
        index = {str(k): int(j) for k, j in lv.items()}
    else:
        raise HeadfitError("landmark_vertices must be a list of 68 indices or a dict", path=sp)
    bad = [k for k, j in index.items() if not 0 <= j < len(v)]
    if bad:
        raise HeadfitError(f"landmark vertex out of range for {bad[0]}", path=sp)
    # the paper's six follow from the iBUG points when not given
    for six, ib in (("right_eye_outer", "ibug37"), ("right_eye_inner", "ibug40"),
                    ("left_eye_inner", "ibug43"), ("left_eye_outer", "ibug46"), ("upper_lip_top", "ibug52")):
        if ib in index:
            index.setdefault(six, index[ib])
    masks = {}
    for name, idx in (spec.get("masks") or {}).items():
        m = np.zeros(len(v), bool)
        m[np.asarray(idx, np.int64)] = True
        masks[name] = m
    try:
        landmark_tri = _landmark_tri(v, f, index)
    except HeadfitError as e:
        raise HeadfitError(e.message, path=sp) from None
    lm = {k: v[j] for k, j in index.items()}
    if spec.get("rig"):
        rp = sp.parent / spec["rig"]
        try:
            rig = Rig.from_json(json.loads(rp.read_text(encoding="utf-8")), path=rp)
        except (OSError, json.JSONDecodeError) as e:
            raise HeadfitError(f"cannot read rig: {e}", path=rp) from None
    else:
        rig = rig_from_landmarks(v, f, lm, masks or None)
    return Prototype(name=str(spec.get("name", sp.stem)), vertices=v, faces=f, uv=None, masks=masks,
                     landmark_tri=landmark_tri, parts={}, rig=rig, texture=None, units="mm")


def landmark_positions(proto, vertices=None) -> dict:
    """name → (3,) position of each landmark on ``vertices`` (default: the prototype's skin)."""
    if hasattr(proto, "landmarks") and callable(proto.landmarks):
        try:
            return proto.landmarks(vertices)
        except TypeError:
            pass
    v = proto.vertices if vertices is None else np.asarray(vertices, float)
    f = proto.faces
    return {k: np.asarray(b) @ v[f[t]] for k, (t, b) in proto.landmark_tri.items()}
