"""First-hit ray queries against one triangle mesh, straight through embreex.

Every ray cast in headfit (the local fit's radial rays, the paper's cylindrical landmark image,
the self-intersection check, the renderer's pixels) is a first-hit query. trimesh's Embree
wrapper answers them too, but recomputes each hit point in Python from the triangle's plane and
rebuilds nothing we could reuse; asking Embree for its own ``tfar`` and barycentric ``(u, v)``
halves the cost of a query, and one :class:`RayScene` can serve many queries.

Embree works in single precision. The mesh is re-centred on its bounding-box centre before it
is handed over (a head in millimetres then keeps ~1e-5 mm resolution), and
:meth:`RayScene.refine` recomputes hits in double precision where exactness matters.

Examples
--------
>>> import numpy as np, trimesh
>>> from headfit.rays import RayScene
>>> s = trimesh.creation.icosphere(2, radius=10.0)
>>> scene = RayScene(s.vertices, s.faces)
>>> tri, t, bary = scene.first([[0, 0, 50.0]], [[0, 0, -1.0]])
>>> round(float(t[0]), 1), bool(tri[0] >= 0)
(40.0, True)
"""

from __future__ import annotations

import numpy as np

from headfit.memo import LRU, content_key

_DEVICE = None


def _device():
    """One Embree device per process: creating one per scene starts a thread pool each time."""
    global _DEVICE
    if _DEVICE is None:
        from embreex import rtcore  # lazy: Embree starts only when a first scene is built

        _DEVICE = rtcore.EmbreeDevice()
    return _DEVICE


_ROWS = LRU(4)


def _rows(faces):
    """``faces`` as a 1-D object array of ``(a, b, c)`` tuples of Python ints.

    embreex reads triangle ``i`` as ``indices[i][0]``, ``[i][1]``, ``[i][2]``: on a 2-D array
    each ``indices[i]`` makes a row view, on this array it is a tuple already made (making them
    all at once from the columns costs less than the views).
    """
    f = np.asarray(faces, np.int64)
    return np.fromiter(zip(*f.T.tolist()), dtype=object, count=len(f))


def _index_rows(faces):
    """:func:`_rows` kept per topology (:class:`headfit.memo.LRU`)."""
    return _ROWS.get(content_key(np.asarray(faces, np.int64)), lambda: _rows(faces))


class RayScene:
    """An Embree scene of one triangle mesh, built once and queried many times.

    Parameters
    ----------
    vertices : (N, 3) array
    faces : (M, 3) int array
    robust : bool
        Embree's robust (watertight-leaning) traversal: slower, fewer rays slipping through the
        crack between two triangles.
    shared_faces : bool
        ``faces`` is a topology many scenes are built on (the prototype's: every adapted skin,
        every rendered expression): what embreex reads the indices from is then made once and
        kept, and building the scene costs a third less again.
    rows : object array, optional
        ``rows`` of a scene with ``shared_faces`` on the same faces (a pose of it): those index
        rows, without looking them up again.
    """

    def __init__(self, vertices, faces, robust: bool = False, shared_faces: bool = False, rows=None):
        # lazy: Embree loads only when a scene is built (importing this module stays cheap)
        from embreex import rtcore_scene
        from embreex.mesh_construction import TriangleMesh

        self.vertices = np.asarray(vertices, float)
        self.faces = np.asarray(faces, np.int64)
        lo, hi = self.vertices.min(0), self.vertices.max(0)
        self.centre = (lo + hi) / 2 if len(self.vertices) else np.zeros(3)
        self.scene = rtcore_scene.EmbreeScene(_device(), robust=robust)
        # embreex copies the arrays into Embree element by element through Python indexing:
        # an object array of Python floats spares it numpy's boxing of every coordinate, rows
        # of Python ints (:func:`_rows`) a row view per triangle; the values are the float32 /
        # int32 ones either way
        v32 = np.ascontiguousarray(self.vertices - self.centre, np.float32)
        if rows is None and shared_faces:
            rows = _index_rows(self.faces)
        self.rows = rows  # kept only when shared (a scan's own rows would be memory held)
        TriangleMesh(scene=self.scene, vertices=v32.astype(object), indices=_rows(self.faces) if rows is None else rows)

    def first(self, origins, directions, max_dist=None, barycentric: bool = True):
        """First hit of each ray.

        Parameters
        ----------
        origins, directions : (K, 3) arrays
            Directions need not be unit; ``t`` is in units of their length.
        max_dist : float or (K,) array, optional
            Hits beyond this ``t`` are ignored (a segment query).
        barycentric : bool
            False: ``bary`` is None (callers that use only ``tri`` and ``t`` skip building it).

        Returns
        -------
        tri : (K,) int64
            Hit triangle, -1 for a miss.
        t : (K,) float
            Ray parameter of the hit (``inf`` for a miss).
        bary : (K, 3) float
            Barycentric coordinates of the hit in ``tri`` (Embree's single precision).
        """
        o = np.asarray(origins, float).reshape(-1, 3)
        d = np.asarray(directions, float).reshape(-1, 3)
        k = len(o)
        if k == 0 or not len(self.faces):
            return np.full(k, -1, np.int64), np.full(k, np.inf), np.zeros((k, 3)) if barycentric else None
        o32 = np.ascontiguousarray(o - self.centre, np.float32)
        d32 = np.ascontiguousarray(d, np.float32)
        if max_dist is None:
            r = self.scene.run(o32, d32, output=1)
        else:
            dist = np.ascontiguousarray(np.broadcast_to(np.asarray(max_dist, float), (k,)), np.float32)
            r = self.scene.run(o32, d32, dists=dist, output=1)
        tri = r["primID"].astype(np.int64)
        hit = tri >= 0
        t = np.where(hit, r["tfar"].astype(float), np.inf)
        if not barycentric:
            return tri, t, None
        bary = np.empty((k, 3))
        u, v = r["u"].astype(float), r["v"].astype(float)
        bary[:, 0] = 1 - u - v
        bary[:, 1] = u
        bary[:, 2] = v
        bary[~hit] = 0.0
        return tri, t, bary

    def first_raw(self, origins, directions):
        """:meth:`first` without the double-precision bookkeeping, for many rays (a renderer's
        pixels): Embree's own single-precision answer.

        Parameters
        ----------
        origins : (K, 3) or (3,) array
            Ray origins, or one point all rays start from (a camera).
        directions : (K, 3) array
            Used as float32.

        Returns
        -------
        tri : (K,) int32
            Hit triangle, -1 for a miss.
        u, v : (K,) float32
            Barycentric coordinates of the hit: ``(1 − u − v, u, v)`` (undefined for misses).
        """
        d32 = np.ascontiguousarray(np.asarray(directions).reshape(-1, 3), np.float32)
        k = len(d32)
        if k == 0 or not len(self.faces):
            return np.full(k, -1, np.int32), np.zeros(k, np.float32), np.zeros(k, np.float32)
        o = np.asarray(origins, float)
        if o.ndim == 1:  # shift in double precision once, then one float32 fill
            o32 = np.empty((k, 3), np.float32)
            o32[:] = (o - self.centre).astype(np.float32)
        else:
            o32 = np.ascontiguousarray(o.reshape(-1, 3) - self.centre, np.float32)
        r = self.scene.run(o32, d32, output=1)
        return r["primID"], r["u"], r["v"]

    def hits(self, origins, directions):
        """First hit of each ray as ``(tri, points)``: the hit point recomputed in double
        precision on the hit triangle (:meth:`refine`); NaN rows and -1 for misses."""
        o = np.asarray(origins, float).reshape(-1, 3)
        d = np.asarray(directions, float).reshape(-1, 3)
        tri, t, _ = self.first(o, d, barycentric=False)
        pts = np.full((len(o), 3), np.nan)
        k = tri >= 0
        if k.any():
            tk, _ = self.refine(o[k], d[k], tri[k])
            tk = np.where(np.isfinite(tk), tk, t[k])
            pts[k] = o[k] + tk[:, None] * d[k]
        return tri, pts

    def refine(self, origins, directions, tri):
        """Double-precision ray parameter and barycentrics of given hits (ray–plane intersection
        with each hit triangle; rows with ``tri < 0`` give ``inf`` and zeros)."""
        o = np.asarray(origins, float).reshape(-1, 3)
        d = np.asarray(directions, float).reshape(-1, 3)
        tri = np.asarray(tri, np.int64)
        t = np.full(len(o), np.inf)
        bary = np.zeros((len(o), 3))
        k = tri >= 0
        if not k.any():
            return t, bary
        p = self.vertices[self.faces[tri[k]]]
        e1, e2 = p[:, 1] - p[:, 0], p[:, 2] - p[:, 0]
        n = np.cross(e1, e2)
        den = np.einsum("ij,ij->i", d[k], n)
        ok = np.abs(den) > 1e-300
        tk = np.einsum("ij,ij->i", p[:, 0] - o[k], n) / np.where(ok, den, 1.0)
        x = o[k] + tk[:, None] * d[k] - p[:, 0]
        # barycentrics of the plane point (least squares in the triangle's own 2D basis)
        g11, g12, g22 = (e1 * e1).sum(1), (e1 * e2).sum(1), (e2 * e2).sum(1)
        r1, r2 = (x * e1).sum(1), (x * e2).sum(1)
        det = g11 * g22 - g12 * g12
        det = np.where(np.abs(det) > 0, det, 1.0)
        b1 = (g22 * r1 - g12 * r2) / det
        b2 = (g11 * r2 - g12 * r1) / det
        t[k] = np.where(ok, tk, np.inf)
        bary[k] = np.column_stack([1 - b1 - b2, b1, b2])
        return t, bary
