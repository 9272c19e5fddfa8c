"""Shared helpers of the adaptation benchmarks.

* loading the third-party data in ``../shared/data`` (ICT-FaceKit, MeshMonk) with our own OBJ
  reader, which keeps the file's vertex order (indices are the ground truth);
* the peers' wrappers (MeshMonk rigid + pyramid, ``trimesh.registration.nricp_amberg``), each
  registering the *same* prototype skin onto the same target after the same landmark
  initialisation, so only the correspondence method differs;
* the metrics: landmark-transfer error, surface residual, mesh validity (flipped, degenerate
  and self-intersecting triangles).

The benchmarks are scripts (``python benchmarks/bench_*.py``); nothing here is imported by the
package. Nothing from ``../shared`` is ever written into the repository.
"""

from __future__ import annotations

import json
import os
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
RESULTS = ROOT / "benchmarks" / "results"


def shared_dir() -> Path:
    """``../shared/data`` (or ``$HEADFIT_SHARED/data``)."""
    base = Path(os.environ.get("HEADFIT_SHARED", ROOT.parent / "shared")).resolve()
    return base / "data"


def require_shared() -> Path:
    """The shared data folder, or exit with a one-line reason (benchmarks need it)."""
    d = shared_dir()
    if not d.is_dir():
        raise SystemExit(f"third-party data not present at {d}; nothing to benchmark")
    return d


# --------------------------------------------------------------------------------------------
# OBJ reading (vertex order kept)
# --------------------------------------------------------------------------------------------


@dataclass
class ObjMesh:
    vertices: np.ndarray            # (N, 3) float64, file order
    faces: np.ndarray               # (M, 3) int64, polygons fan-triangulated
    uv: np.ndarray | None = None    # (N, 2) per-vertex uv (first vt seen for the vertex)


def read_obj(path) -> ObjMesh:
    """Read an OBJ keeping vertex order; quads/polygons are fan-triangulated.

    trimesh splits vertices at UV seams (and so reorders them); here vertex ``i`` of the
    file is row ``i`` of ``vertices``, which is what the index-based ground truth needs.
    """
    v, vt, tris, tri_vt = [], [], [], []
    with open(path, "r", errors="replace") as f:
        for line in f:
            if line.startswith("v "):
                v.append(line.split()[1:4])
            elif line.startswith("vt "):
                vt.append(line.split()[1:3])
            elif line.startswith("f "):
                toks = line.split()[1:]
                vi = [int(t.split("/")[0]) for t in toks]
                ti = [int(t.split("/")[1]) if t.count("/") >= 1 and t.split("/")[1] else 0
                      for t in toks]
                for k in range(1, len(vi) - 1):
                    tris.append((vi[0], vi[k], vi[k + 1]))
                    tri_vt.append((ti[0], ti[k], ti[k + 1]))
    verts = np.asarray(v, float)
    faces = np.asarray(tris, np.int64)
    faces = np.where(faces < 0, faces + len(verts), faces - 1)
    uv = None
    if vt:
        vt = np.asarray(vt, float)
        tv = np.asarray(tri_vt, np.int64)
        uv = np.zeros((len(verts), 2))
        ok = tv > 0
        uv[faces[ok]] = vt[tv[ok] - 1]
    return ObjMesh(verts, faces, uv)


# --------------------------------------------------------------------------------------------
# ICT-FaceKit
# --------------------------------------------------------------------------------------------

ICT_HEAD_END = 11248      # vertices 0..11247: face + head and neck (the skin we scan)
ICT_FACE_END = 9409       # vertices 0..9408: the face


@dataclass
class ICTModel:
    neutral: np.ndarray            # (11248, 3) mm
    faces: np.ndarray              # triangles using only skin vertices
    uv: np.ndarray | None
    deltas: np.ndarray             # (K, 11248, 3) mm identity modes
    landmark_idx: np.ndarray       # (68,) iBUG order
    expressions: dict = field(default_factory=dict)   # name -> (11248, 3) mm offsets

    def identity(self, seed: int, n_modes: int | None = None, sigma: float = 1.0) -> np.ndarray:
        """``neutral + sum_k c_k deltas[k]`` with ``c_k ~ N(0, sigma^2)`` (seeded)."""
        k = len(self.deltas) if n_modes is None else n_modes
        c = np.random.default_rng(seed).normal(0.0, sigma, k)
        return self.neutral + np.tensordot(c, self.deltas[:k], axes=1)

    def landmarks(self, vertices) -> dict:
        """``ibugNN`` -> 3D point for the 68 landmark vertices."""
        return {f"ibug{i + 1:02d}": np.asarray(vertices[j], float)
                for i, j in enumerate(self.landmark_idx)}

    def au_shape(self, names) -> np.ndarray:
        """Sum of the named expression offsets (e.g. ``browInnerUp_L + browInnerUp_R``)."""
        return sum(self.expressions[n] for n in names)


def load_ict(data=None, expressions=True) -> ICTModel:
    """The ICT light model, skin part only, in millimetres (the files are in cm)."""
    d = Path(data or require_shared()) / "ict"
    m = read_obj(d / "generic_neutral_mesh.obj")
    keep = np.all(m.faces < ICT_HEAD_END, axis=1)
    faces = m.faces[keep]
    neutral = m.vertices[:ICT_HEAD_END] * 10.0
    deltas = np.load(d / "identities.npz")["deltas"][:, :ICT_HEAD_END].astype(np.float64) * 10.0
    idx = np.asarray(json.loads((d / "vertex_indices.json").read_text())["idx_to_landmark_verts"])
    ex = {}
    if expressions:
        z = np.load(d / "expressions.npz")
        ex = {k: z[k][:ICT_HEAD_END].astype(np.float64) * 10.0 for k in z.files}
    uv = m.uv[:ICT_HEAD_END] if m.uv is not None else None
    return ICTModel(neutral, faces, uv, deltas, idx, ex)


# ICT's FACS table (shared/README.md): AU -> ARKit-style shapes summed
ICT_FACS = {
    "AU1": ["browInnerUp_L", "browInnerUp_R"],
    "AU2": ["browOuterUp_L", "browOuterUp_R"],
    "AU4": ["browDown_L", "browDown_R"],
    "AU5": ["eyeWide_L", "eyeWide_R"],
    "AU6": ["cheekSquint_L", "cheekSquint_R"],
    "AU7": ["eyeSquint_L", "eyeSquint_R"],
    "AU9": ["noseSneer_L", "noseSneer_R"],
    "AU10": ["mouthShrugUpper"],
    "AU12": ["mouthSmile_L", "mouthSmile_R"],
    "AU14": ["mouthDimple_L", "mouthDimple_R"],
    "AU15": ["mouthFrown_L", "mouthFrown_R"],
    "AU16": ["mouthLowerDown_L", "mouthLowerDown_R"],
    "AU17": ["mouthShrugLower"],
    "AU18": ["mouthPucker"],
    "AU20": ["mouthStretch_L", "mouthStretch_R"],
    "AU22": ["mouthFunnel"],
    "AU24": ["mouthPress_L", "mouthPress_R"],
    "AU27": ["jawOpen"],
    "AU28": ["mouthRollLower", "mouthRollUpper"],
    "AU29": ["jawForward"],
    "AU45": ["eyeBlink_L", "eyeBlink_R"],
}


# --------------------------------------------------------------------------------------------
# MeshMonk data
# --------------------------------------------------------------------------------------------


@dataclass
class MeshMonkData:
    template: ObjMesh
    simpop: dict                   # "SIMPOP_01" -> ObjMesh (template topology)
    landmarks: dict                # semantic name -> vertex index
    ibug: dict                     # "ibugNN" -> vertex index
    demoface: ObjMesh | None


def load_meshmonk(data=None, n_simpop=10, demoface=True) -> MeshMonkData:
    d = Path(data or require_shared()) / "meshmonk"
    lm = json.loads((d / "landmarks.json").read_text())
    simpop = {f"SIMPOP_{i:02d}": read_obj(d / f"SIMPOP_{i:02d}.obj")
              for i in range(1, n_simpop + 1)}
    demo = read_obj(d / "DemoFace_10K.obj") if demoface else None
    return MeshMonkData(read_obj(d / "Template.obj"), simpop, lm["vertices"], lm["ibug"], demo)


# --------------------------------------------------------------------------------------------
# Landmark initialisation shared by every method
# --------------------------------------------------------------------------------------------


def similarity_from_points(src, dst, scale=True) -> np.ndarray:
    """Least-squares similarity (Umeyama 1991) mapping ``src`` onto ``dst``; 4x4 matrix."""
    src = np.asarray(src, float)
    dst = np.asarray(dst, float)
    ms, md = src.mean(0), dst.mean(0)
    a, b = src - ms, dst - md
    u, s, vt = np.linalg.svd(b.T @ a / len(src))
    d = np.ones(3)
    if np.linalg.det(u @ vt) < 0:
        d[2] = -1
    r = u @ np.diag(d) @ vt
    c = (s * d).sum() / (a ** 2).sum() * len(src) if scale else 1.0
    m = np.eye(4)
    m[:3, :3] = c * r
    m[:3, 3] = md - c * r @ ms
    return m


def apply(m, pts) -> np.ndarray:
    pts = np.asarray(pts, float)
    return pts @ m[:3, :3].T + m[:3, 3]


# --------------------------------------------------------------------------------------------
# Peers
# --------------------------------------------------------------------------------------------


def vertex_normals(vertices, faces) -> np.ndarray:
    fn = np.cross(vertices[faces[:, 1]] - vertices[faces[:, 0]],
                  vertices[faces[:, 2]] - vertices[faces[:, 0]])
    vn = np.zeros_like(vertices)
    for k in range(3):
        np.add.at(vn, faces[:, k], fn)
    n = np.linalg.norm(vn, axis=1, keepdims=True)
    return vn / np.where(n > 0, n, 1.0)


def _features(v, f):
    return np.hstack([v, vertex_normals(v, f)]).astype(np.float32)


def meshmonk_fit(src_v, src_f, dst_v, dst_f, rigid=True, src_flags=None, **pyramid_kwargs):
    """MeshMonk: rigid (optional) then ``pyramid_register`` of ``src`` onto ``dst``.

    Both meshes must already be in the same frame (the landmark initialisation). Returns
    ``(fitted_vertices, seconds)``; the time covers only MeshMonk's own calls.
    """
    import meshmonk

    meshmonk.set_log_level("silent")
    fv, ff = np.asarray(src_v, float), np.asarray(src_f, np.int32)
    tv, tf = np.asarray(dst_v, float), np.asarray(dst_f, np.int32)
    kw = dict(target_features=_features(tv, tf), floating_faces=ff, target_faces=tf)
    if src_flags is not None:
        kw["floating_flags"] = np.asarray(src_flags, np.float32)
    t0 = time.perf_counter()
    feat = _features(fv, ff)
    if rigid:
        feat = meshmonk.rigid_register(floating_features=feat, **kw).aligned_features
    res = meshmonk.pyramid_register(floating_features=np.ascontiguousarray(feat), **kw,
                                    **pyramid_kwargs)
    dt = time.perf_counter() - t0
    return np.asarray(res.aligned_vertices, float), dt


def nricp_fit(src_v, src_f, dst_v, dst_f, src_landmarks=None, dst_landmarks=None, steps=None):
    """``trimesh.registration.nricp_amberg`` of ``src`` onto ``dst`` (same frame).

    ``src_landmarks``: optional ``(K,)`` vertex indices of ``src`` and ``dst_landmarks``
    ``(K, 3)`` target points, used as Amberg's landmark term. Returns
    ``(fitted_vertices, seconds)``.
    """
    import trimesh
    from trimesh.registration import nricp_amberg

    src = trimesh.Trimesh(np.asarray(src_v, float), np.asarray(src_f), process=False)
    dst = trimesh.Trimesh(np.asarray(dst_v, float), np.asarray(dst_f), process=False)
    kw = {}
    if steps is not None:
        kw["steps"] = steps
    if src_landmarks is not None:
        # trimesh wants source landmarks as (triangle, barycentric) pairs
        vid = np.asarray(src_landmarks, int)
        tri = np.array([np.nonzero((src.faces == i).any(1))[0][0] for i in vid])
        bary = (src.faces[tri] == vid[:, None]).astype(float)
        kw["source_landmarks"] = (tri, bary)
        kw["target_positions"] = np.asarray(dst_landmarks, float)
    t0 = time.perf_counter()
    out = nricp_amberg(src, dst, **kw)
    dt = time.perf_counter() - t0
    return np.asarray(out, float), dt


# --------------------------------------------------------------------------------------------
# Metrics
# --------------------------------------------------------------------------------------------


def landmark_errors(pred: dict, gt: dict, names=None) -> dict:
    """Euclidean distance per landmark name present in both (or in ``names``)."""
    names = [n for n in (names or gt) if n in pred and n in gt]
    return {n: float(np.linalg.norm(np.asarray(pred[n]) - np.asarray(gt[n]))) for n in names}


def surface_distance(points, vertices, faces) -> np.ndarray:
    """Unsigned distance from each point to the closest point of the mesh."""
    import trimesh

    mesh = trimesh.Trimesh(np.asarray(vertices, float), np.asarray(faces), process=False)
    _, d, _ = trimesh.proximity.closest_point(mesh, np.asarray(points, float))
    return np.asarray(d, float)


def self_intersections(vertices, faces, tol=1e-6) -> int:
    """Number of (edge, triangle) crossings between non-adjacent parts of the mesh.

    Two triangles intersect (non-coplanarly) exactly when an edge of one crosses the
    other, so casting every edge as a segment against the mesh (Embree) and keeping hits
    strictly inside the segment on triangles that share no vertex with the edge counts
    the intersecting pairs (each crossing once per crossing edge).
    """
    import trimesh

    v = np.asarray(vertices, float)
    f = np.asarray(faces, np.int64)
    mesh = trimesh.Trimesh(v, f, process=False)
    edges = mesh.edges_unique
    o = v[edges[:, 0]]
    d = v[edges[:, 1]] - o
    length = np.linalg.norm(d, axis=1)
    ok = length > 0
    edges, o, d, length = edges[ok], o[ok], d[ok] / length[ok, None], length[ok]
    try:
        from trimesh.ray.ray_pyembree import RayMeshIntersector
        rmi = RayMeshIntersector(mesh)
    except Exception:  # pragma: no cover - embree missing
        rmi = mesh.ray
    tri, ray, loc = rmi.intersects_id(o, d, multiple_hits=True, return_locations=True)
    if len(tri) == 0:
        return 0
    t = np.einsum("ij,ij->i", loc - o[ray], d[ray])
    scale = length[ray]
    inside = (t > tol * scale + 1e-9) & (t < scale * (1 - tol) - 1e-9)
    e = edges[ray]
    ft = f[tri]
    shares = (ft == e[:, :1]).any(1) | (ft == e[:, 1:]).any(1)
    return int(np.count_nonzero(inside & ~shares))


def mesh_validity(vertices, faces, reference_vertices=None, area_eps=1e-10) -> dict:
    """Flipped triangles (normal reversed w.r.t. ``reference_vertices`` after the best
    similarity), degenerate triangles (area below ``area_eps`` relative to the mean) and
    self-intersections."""
    v = np.asarray(vertices, float)
    f = np.asarray(faces, np.int64)
    n = np.cross(v[f[:, 1]] - v[f[:, 0]], v[f[:, 2]] - v[f[:, 0]])
    area = 0.5 * np.linalg.norm(n, axis=1)
    degenerate = int(np.count_nonzero(area <= area_eps * max(area.mean(), 1e-300)))
    flipped = 0
    if reference_vertices is not None:
        r = np.asarray(reference_vertices, float)
        m = similarity_from_points(r, v)
        r = apply(m, r)
        nr = np.cross(r[f[:, 1]] - r[f[:, 0]], r[f[:, 2]] - r[f[:, 0]])
        flipped = int(np.count_nonzero(np.einsum("ij,ij->i", n, nr) < 0))
    return {"flipped": flipped, "degenerate": degenerate,
            "self_intersections": self_intersections(v, f)}


def crop_mesh(vertices, faces, keep):
    """Sub-mesh of the triangles whose three vertices are kept, compacted.

    Returns ``(vertices, faces, index)`` with ``index`` the original vertex of each new one.
    """
    keep = np.asarray(keep, bool)
    f = np.asarray(faces)[keep[np.asarray(faces)].all(1)]
    index = np.unique(f)
    remap = np.full(len(keep), -1, np.int64)
    remap[index] = np.arange(len(index))
    return np.asarray(vertices)[index], remap[f], index


def barycentric_points(vertices, faces, tri_bary: dict) -> dict:
    """Evaluate ``name -> (triangle, barycentric)`` surface points on ``vertices``."""
    out = {}
    for name, (t, b) in tri_bary.items():
        out[name] = np.asarray(b, float) @ np.asarray(vertices, float)[np.asarray(faces)[t]]
    return out


# --------------------------------------------------------------------------------------------
# Tables
# --------------------------------------------------------------------------------------------


def fmt_table(rows: list[dict], columns: list[str] | None = None) -> str:
    """A GitHub-markdown table of ``rows`` (floats to 2 decimals)."""
    if not rows:
        return "(no rows)\n"
    columns = columns or list(rows[0])

    def cell(x):
        if isinstance(x, float):
            return "nan" if not np.isfinite(x) else f"{x:.2f}"
        return str(x)

    body = [[cell(r.get(c, "")) for c in columns] for r in rows]
    w = [max(len(c), *(len(b[i]) for b in body)) for i, c in enumerate(columns)]
    line = lambda cells: "| " + " | ".join(s.ljust(w[i]) for i, s in enumerate(cells)) + " |"
    out = [line(columns), "|" + "|".join("-" * (x + 2) for x in w) + "|"]
    out += [line(b) for b in body]
    return "\n".join(out) + "\n"


def save_result(path, text: str) -> Path:
    """Write a result file (small text) atomically; a bare name goes to benchmarks/results/."""
    p = Path(path)
    if not p.parent.name:
        p = RESULTS / p
    p.parent.mkdir(parents=True, exist_ok=True)
    tmp = p.with_suffix(p.suffix + ".tmp")
    tmp.write_text(text)
    os.replace(tmp, p)
    return p
