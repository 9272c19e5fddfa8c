"""Triangle-mesh geometry every stage shares: face and vertex normals, row norms, corners.

The one home of triangle geometry (as trimesh's ``triangles.py``): meshing, lifting, the local
fit, the muscle rig, the glTF writer and the renderer all take their normals from here. The
corners are gathered coordinate by coordinate (1-D gathers of contiguous columns), which numpy
does fastest; the arithmetic is the same as the row-wise ``np.cross`` / ``np.linalg.norm``
forms, term by term, so the results are the same values.

Examples
--------
>>> import numpy as np
>>> v = np.array([[0., 0, 0], [1, 0, 0], [0, 1, 0]]); f = np.array([[0, 1, 2]])
>>> face_normals(v, f)
array([[0., 0., 1.]])
>>> vertex_normals(v, f)[0]
array([0., 0., 1.])
"""

from __future__ import annotations

import numpy as np


def face_normals(vertices, faces) -> np.ndarray:
    """Unnormalised (area-weighted) triangle normals, (M, 3): ``np.cross`` of the two edges
    from the first corner, the same products and differences coordinate by coordinate."""
    return np.column_stack(corner_normals(*corner_columns(vertices, faces)))


def unit_face_normals(vertices, faces) -> np.ndarray:
    """Unit triangle normals, (M, 3); zero for degenerate triangles."""
    n = face_normals(vertices, faces)
    ln = np.sqrt(np.einsum("ij,ij->i", n, n))[:, None]
    return np.divide(n, ln, out=np.zeros_like(n), where=ln > 0)


def corner_columns(vertices, faces) -> list:
    """The triangles' corners coordinate by coordinate: ``p[j][k]`` is coordinate ``k`` of every
    triangle's corner ``j`` (row gathers such as ``vertices[faces]`` and reductions along their
    short axis cost several times more)."""
    vT = np.ascontiguousarray(np.asarray(vertices, float).T)
    f = np.asarray(faces, np.int64)
    return [[np.take(vT[k], f[:, j]) for k in range(3)] for j in range(3)]


def centroid_columns(p) -> list:
    """The triangles' centroids coordinate by coordinate from :func:`corner_columns` ``p``: the
    same sums as ``vertices[faces].mean(1)``."""
    return [(p[0][k] + p[1][k] + p[2][k]) / 3 for k in range(3)]


def corner_normals(p0, p1, p2) -> list:
    """:func:`face_normals` from the corners given coordinate by coordinate (``p0 = [x, y, z]``
    of every triangle's first corner, …): its three components, for callers that have the
    corners' columns already."""
    a = [p1[c] - p0[c] for c in range(3)]
    b = [p2[c] - p0[c] for c in range(3)]
    return [a[1] * b[2] - a[2] * b[1], a[2] * b[0] - a[0] * b[2], a[0] * b[1] - a[1] * b[0]]


def row_norms(a, keepdims: bool = False) -> np.ndarray:
    """``np.linalg.norm(a, axis=1)`` of an (n, 3) float array, the same values: the squares
    summed column by column in the same order (x² + y²) + z², without norm's slow reduction
    along the short axis."""
    a = np.asarray(a)
    if a.ndim != 2 or a.shape[1] != 3 or a.dtype.kind != "f":
        return np.linalg.norm(a, axis=1, keepdims=keepdims)
    x, y, z = a[:, 0], a[:, 1], a[:, 2]
    out = np.sqrt(x * x + y * y + z * z)
    return out[:, None] if keepdims else out


def vertex_normals(vertices, faces, fn=None) -> np.ndarray:
    """Area-weighted unit vertex normals (outward for a consistently oriented skin); ``fn``:
    :func:`face_normals` of the same mesh, when the caller has them."""
    v = np.asarray(vertices, float)
    f = np.asarray(faces, np.int64)
    fn = face_normals(v, f) if fn is None else fn
    vn = np.zeros_like(v)
    for k in range(3):
        vn += np.stack([np.bincount(f[:, k], fn[:, c], len(v)) for c in range(3)], axis=1)
    return vn / np.maximum(row_norms(vn, keepdims=True), 1e-300)


def outward_faces(vertices, faces) -> np.ndarray:
    """``faces`` wound so that their normals point away from the mesh's centroid on the whole:
    some scanners write their triangles the other way round (VTK's Fran), and which way a
    surface faces decides what a view may lift onto and which side the checks call outside.

    >>> import trimesh
    >>> s = trimesh.creation.icosphere(1)
    >>> bool((outward_faces(s.vertices, s.faces[:, ::-1]) == s.faces).all())
    True
    """
    v, f = np.asarray(vertices, float), np.asarray(faces, np.int64)
    out = np.einsum("ij,ij->", face_normals(v, f), v[f].mean(1) - v.mean(0))
    return f[:, ::-1].copy() if out < 0 else f


def barycentric(points, tri_vertices) -> np.ndarray:
    """Barycentric coordinates of (N, 3) points in (N, 3, 3) triangles (Zhang eq 19's ``β``;
    points off their triangle's plane are projected onto it)."""
    p = np.asarray(points, float)
    a, b, c = tri_vertices[:, 0], tri_vertices[:, 1], tri_vertices[:, 2]
    v0, v1, v2 = b - a, c - a, p - a
    d00 = (v0 * v0).sum(1)
    d01 = (v0 * v1).sum(1)
    d11 = (v1 * v1).sum(1)
    d20 = (v2 * v0).sum(1)
    d21 = (v2 * v1).sum(1)
    den = d00 * d11 - d01 * d01
    den = np.where(np.abs(den) < 1e-30, 1e-30, den)
    v = (d11 * d20 - d01 * d21) / den
    w = (d00 * d21 - d01 * d20) / den
    return np.column_stack([1 - v - w, v, w])


def closest_point(tri_vertices, points) -> np.ndarray:
    """(N, 3) closest point of each (N, 3, 3) triangle to each (N, 3) point.

    The point's foot on the triangle's plane when it falls inside, else the nearest point of
    the nearest edge or corner, told apart by the signs of the projections onto the edges
    (Voronoi regions of the corners and edges); a degenerate triangle gives its nearest corner.

    >>> t = np.array([[[0.0, 0, 0], [1, 0, 0], [0, 1, 0]]] * 3)
    >>> closest_point(t, [[0.2, 0.2, 5.0], [2.0, -1.0, 0.0], [1.0, 1.0, 0.0]]).round(12).tolist()
    [[0.2, 0.2, 0.0], [1.0, 0.0, 0.0], [0.5, 0.5, 0.0]]
    """
    T = np.asarray(tri_vertices, float)
    p = np.asarray(points, float)
    a, b, c = T[:, 0], T[:, 1], T[:, 2]
    ab, ac = b - a, c - a

    def dot(x, y):
        return np.einsum("ij,ij->i", x, y)

    d1, d2 = dot(ab, p - a), dot(ac, p - a)
    d3, d4 = dot(ab, p - b), dot(ac, p - b)
    d5, d6 = dot(ab, p - c), dot(ac, p - c)
    va, vb, vc = d3 * d6 - d5 * d4, d5 * d2 - d1 * d6, d1 * d4 - d3 * d2
    with np.errstate(divide="ignore", invalid="ignore"):
        den = va + vb + vc
        out = a + ab * (vb / den)[:, None] + ac * (vc / den)[:, None]  # inside: the foot on the plane
        # the regions, later ones winning (each test holds only where no earlier region of the
        # corner-first order does): edge BC, edge AC, corner C, edge AB, corner B, corner A
        w_bc = (d4 - d3) / ((d4 - d3) + (d5 - d6))
        regions = [
            ((va <= 0) & (d4 - d3 >= 0) & (d5 - d6 >= 0), b + (c - b) * w_bc[:, None]),
            ((vb <= 0) & (d2 >= 0) & (d6 <= 0), a + ac * (d2 / (d2 - d6))[:, None]),
            ((d6 >= 0) & (d5 <= d6), c),
            ((vc <= 0) & (d1 >= 0) & (d3 <= 0), a + ab * (d1 / (d1 - d3))[:, None]),
            ((d3 >= 0) & (d4 <= d3), b),
            ((d1 <= 0) & (d2 <= 0), a),
        ]
    for mask, q in regions:
        out[mask] = q[mask]
    bad = ~np.isfinite(out).all(axis=1)
    if bad.any():  # a degenerate triangle (no area): its nearest corner
        k = np.argmin(((T[bad] - p[bad, None]) ** 2).sum(axis=2), axis=1)
        out[bad] = T[bad][np.arange(bad.sum()), k]
    return out


def _unique_edges(half):
    """``(sorted unique edges, index of each half-edge's edge, count of each)`` of (K, 2) vertex
    pairs; one scalar key per pair (``np.unique(axis=0)`` sorts rows, ten times slower)."""
    lo, hi = np.minimum(half[:, 0], half[:, 1]), np.maximum(half[:, 0], half[:, 1])
    n = int(hi.max(initial=0)) + 1
    keys, inv, count = np.unique(lo * n + hi, return_inverse=True, return_counts=True)
    return np.column_stack([keys // n, keys % n]), inv.reshape(-1), count


def split_faces(faces, n_vertices: int):
    """The 1-to-4 split of a triangle mesh: one new vertex per edge, each triangle into four.

    Returns ``(edges, fine_faces)``: the (E, 2) sorted edges (new vertex ``n_vertices + e`` lies
    on edge ``e``) and the (4M, 3) faces, wound as the originals. Face ``t`` (a, b, c) becomes
    faces ``4t … 4t+3``: the corner triangles (a, ab, ca), (b, bc, ab), (c, ca, bc), then the
    middle one (ab, bc, ca); so the first corner of faces 4t, 4t+1, 4t+2 gives face ``t`` back.

    >>> import numpy as np
    >>> e, f = split_faces(np.array([[0, 1, 2]]), 3)
    >>> e.tolist(), f.tolist()
    ([[0, 1], [0, 2], [1, 2]], [[0, 3, 4], [1, 5, 3], [2, 4, 5], [3, 5, 4]])
    """
    f = np.asarray(faces, np.int64)
    half = np.concatenate([f[:, [0, 1]], f[:, [1, 2]], f[:, [2, 0]]])  # ab, bc, ca of every face
    edges, inv, _ = _unique_edges(half)
    m = len(f)
    ab, bc, ca = (n_vertices + inv.reshape(-1)[k * m:(k + 1) * m] for k in range(3))
    a, b, c = f[:, 0], f[:, 1], f[:, 2]
    fine = np.stack([np.column_stack(t) for t in ((a, ab, ca), (b, bc, ab), (c, ca, bc), (ab, bc, ca))], axis=1)
    return edges, fine.reshape(-1, 3)


def edge_faces(faces):
    """``(edges, count, opposite)`` of a triangle mesh: its (E, 2) sorted edges, how many faces
    share each, and the vertex opposite the edge in its first and last face (the same vertex
    for a border edge)."""
    f = np.asarray(faces, np.int64)
    half = np.concatenate([f[:, [0, 1]], f[:, [1, 2]], f[:, [2, 0]]])
    opp = np.concatenate([f[:, 2], f[:, 0], f[:, 1]])
    edges, inv, count = _unique_edges(half)
    order = np.argsort(inv, kind="stable")
    starts = np.concatenate([[0], np.cumsum(count)[:-1]])
    first, last = opp[order[starts]], opp[order[starts + count - 1]]
    return edges, count, np.column_stack([first, last])
