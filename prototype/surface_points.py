"""Points attached to the skin: a triangle, barycentric coordinates and a depth along the normal.

Every point of the muscle rig (attachments, insertions, pivots, eye centres) is a
:class:`SurfacePoint`, so it follows any deformation of the skin it was placed on (same
topology): :func:`evaluate_points` gives the positions on a skin, :func:`embed_points` attaches
3D points to a skin at their nearest surface point.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from headfit.triangles import barycentric, centroid_columns, closest_point, corner_columns, face_normals, vertex_normals


@dataclass
class SurfacePoint:
    """A point attached to the skin: triangle ``tri``, barycentric ``bary`` and ``depth``.

    ``depth`` is measured *into* the head along the interpolated vertex normal, in units of the
    rig's head scale (the distance between the outer eye corners), so the point follows any
    similarity of the skin exactly and any other deformation smoothly. ``offset`` is an optional
    tangential offset (same unit) along the triangle's first edge and normal × edge, used for
    points that are not straight under a skin point (eye centres, jaw pivots).
    """

    tri: int
    bary: tuple
    depth: float = 0.0
    offset: tuple = (0.0, 0.0)

    def to_json(self) -> dict:
        d = {"tri": int(self.tri), "bary": [float(b) for b in self.bary], "depth": float(self.depth)}
        if any(self.offset):
            d["offset"] = [float(o) for o in self.offset]
        return d

    @classmethod
    def from_json(cls, d) -> "SurfacePoint":
        return cls(int(d["tri"]), tuple(float(b) for b in d["bary"]), float(d.get("depth", 0.0)),
                   tuple(float(o) for o in d.get("offset", (0.0, 0.0))))


def evaluate_points(points, vertices, faces, scale: float, normals=None) -> np.ndarray:
    """Positions (K, 3) of :class:`SurfacePoint`\\ s on the skin ``vertices``.

    ``scale`` is the head scale the depths are expressed in; ``normals`` the vertex normals
    (computed when omitted).
    """
    if not points:
        return np.zeros((0, 3))
    v = np.asarray(vertices, float)
    f = np.asarray(faces, np.int64)
    vn = vertex_normals(v, f) if normals is None else normals
    tri = np.array([p.tri for p in points], np.int64)
    bary = np.array([p.bary for p in points], float)
    depth = np.array([p.depth for p in points], float)
    corners = f[tri]
    pos = np.einsum("kj,kji->ki", bary, v[corners])
    n = np.einsum("kj,kji->ki", bary, vn[corners])
    n /= np.maximum(np.linalg.norm(n, axis=1, keepdims=True), 1e-300)
    out = pos - (depth * scale)[:, None] * n
    off = np.array([p.offset for p in points], float)
    if off.any():
        t1, t2 = _tangents(v, corners, n)
        out += scale * (off[:, :1] * t1 + off[:, 1:] * t2)
    return out


def _tangents(v, corners, n):
    e = v[corners[:, 1]] - v[corners[:, 0]]
    t1 = e - np.einsum("ki,ki->k", e, n)[:, None] * n
    t1 /= np.maximum(np.linalg.norm(t1, axis=1, keepdims=True), 1e-300)
    return t1, np.cross(n, t1)


def _closest_surface_points(points, v, f):
    """Closest point on the triangle mesh ``(v, f)`` to each of a few ``points``: (closest, tri).

    The answer of ``trimesh.proximity.closest_point`` (including its tie-break between two
    faces sharing the closest point: the face whose normal looks most towards the point), but
    without building an R-tree of the whole skin to attach a handful of points. Candidates:
    the nearest vertex bounds the distance ``d``; any triangle with a point within ``d`` has
    its centroid within ``d + R`` (``R`` = the largest centroid-to-corner distance). A point
    exactly on a vertex may get another face around that vertex (the same surface point).
    """
    p = corner_columns(v, f)
    cen = centroid_columns(p)

    def sq(a, x):  # squared distances of the point columns ``a`` to ``x``
        return (a[0] - x[0]) ** 2 + (a[1] - x[1]) ** 2 + (a[2] - x[2]) ** 2

    R2 = 0.0  # the largest squared distance from a centroid to a corner of its triangle
    for j in range(3):
        R2 = max(R2, float(sq([p[j][k] - cen[k] for k in range(3)], (0.0, 0.0, 0.0)).max(initial=0.0)))
    R = float(np.sqrt(R2))
    used = v[np.flatnonzero(np.bincount(f.ravel(), minlength=len(v)))]  # = v[np.unique(f)]
    merge = 1e-8  # trimesh.tol.merge
    closest = np.empty((len(points), 3))
    tri = np.empty(len(points), np.int64)
    for k, x in enumerate(points):  # brute force: a few points against ~10k vertices is cheap
        d = np.sqrt(((used - x) ** 2).sum(1).min())
        c = np.flatnonzero(sq(cen, x) <= ((d + R) * (1 + 1e-9)) ** 2)
        tris = v[f[c]]
        q = closest_point(tris, np.broadcast_to(x, (len(c), 3)))
        vec = x - q
        dist = np.einsum("ij,ij->i", vec, vec)
        two = dist.argsort()[:2] if len(c) > 1 else np.array([0, 0])
        best = two[0]
        if np.ptp(dist[two]) < merge and np.all(np.abs(dist[two]) > merge):
            fn = face_normals(tris[two].reshape(-1, 3), np.arange(6).reshape(2, 3))
            fn /= np.maximum(np.linalg.norm(fn, axis=1, keepdims=True), 1e-300)
            dots = np.einsum("ij,ij->i", fn, x - q[two])
            best = two[np.argmax(dots / np.sqrt(dist[two]))]
        closest[k], tri[k] = q[best], c[best]
    return closest, tri


def embed_points(targets, vertices, faces, depths=None, scale: float = 1.0, mesh=None, normals=None):
    """Attach 3D ``targets`` to the skin at their nearest surface point.

    With ``depths`` (head units) the points lie straight under that skin point by
    ``depth × scale`` (the target only chooses the skin point); without, the depth and
    tangential offset are chosen so that the point reproduces the target exactly. ``mesh``: a
    cached ``trimesh.Trimesh`` of the same skin (its proximity index is reused); ``normals``:
    :func:`vertex_normals` of the skin, when the caller has them.
    """
    targets = np.atleast_2d(np.asarray(targets, float))
    if mesh is None:  # a one-off skin: no index of the whole surface for a few points
        v, f = np.asarray(vertices, float), np.asarray(faces, np.int64)
        closest, tri = _closest_surface_points(targets, v, f)
    else:  # a cached mesh (many calls on one skin): its proximity index pays off
        import trimesh  # lazy: trimesh is heavy (a second of import); only a cached mesh's index needs it

        v, f = np.asarray(mesh.vertices), np.asarray(mesh.faces)
        closest, _, tri = trimesh.proximity.closest_point(mesh, targets)
    bary = barycentric(closest, v[f[tri]])
    bary = np.clip(bary, 0.0, None)
    bary /= bary.sum(1, keepdims=True)
    if depths is not None:
        depths = np.broadcast_to(np.asarray(depths, float), (len(targets),))
        return [SurfacePoint(int(t), tuple(float(x) for x in b), float(d)) for t, b, d in zip(tri, bary, depths)]
    pts = [SurfacePoint(int(t), tuple(float(x) for x in b), 0.0) for t, b in zip(tri, bary)]
    vn = vertex_normals(v, f) if normals is None else normals
    corners = f[tri]
    n = np.einsum("kj,kji->ki", bary, vn[corners])
    n /= np.maximum(np.linalg.norm(n, axis=1, keepdims=True), 1e-300)
    t1, t2 = _tangents(v, corners, n)
    base = np.einsum("kj,kji->ki", bary, v[corners])
    rel = (targets - base) / scale
    for k, p in enumerate(pts):
        p.depth = float(-rel[k] @ n[k])
        p.offset = (float(rel[k] @ t1[k]), float(rel[k] @ t2[k]))
    return pts
