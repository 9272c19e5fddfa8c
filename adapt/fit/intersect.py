"""Rays against a mesh: F* (or any surface in the head frame) with its Embree scene.

Every stage of the fit casts rays through :class:`TargetIntersector`: the local fit's radial
rays (:mod:`adapt.fit.local`), the midline profile (:mod:`adapt.fit.profile`) and the mouth's
depth image (:mod:`adapt.fit.lips`).
"""

from __future__ import annotations

import functools

import numpy as np

from headfit.triangles import unit_face_normals
from headfit.rays import RayScene


class TargetIntersector:
    """F* with an Embree scene, built once per target."""

    def __init__(self, vertices, faces, uv=None, scene=None, to_scene=None, shared_faces: bool = False):
        """``scene``: an :class:`headfit.rays.RayScene` of the same triangles in other coordinates
        (F* in the scan frame, already built for lifting the landmarks), ``to_scene`` the 4×4
        similarity from ``vertices``' frame into it; rays are mapped instead of the mesh."""
        self.vertices = np.asarray(vertices, float)
        self.faces = np.asarray(faces, np.int64)
        self.uv = None if uv is None else np.asarray(uv, float)
        if scene is None:
            # robust traversal: radial rays aim straight at vertices, where cracks let them slip
            scene, to_scene = RayScene(self.vertices, self.faces, robust=True, shared_faces=shared_faces), None
        self.scene = scene
        self.to_scene = None if to_scene is None else np.asarray(to_scene, float)

    @functools.cached_property
    def normals(self) -> np.ndarray:
        """Unit face normals (computed on first use: the occlusion test of the prototype by
        itself never asks)."""
        return unit_face_normals(self.vertices, self.faces)

    @functools.cached_property
    def _jitter(self) -> float:
        """The sideways shift of re-cast rays: a micrometre per metre of the mesh's extent."""
        return 1e-6 * float(np.ptp(self.vertices, axis=0).max() or 1.0)

    def first_hits(self, origins, directions, jitter: bool = True, reach=None, tol: float = 0.0,
                   exact: bool = True):
        """(tri, location) of each ray's first hit; tri = −1 for a miss.

        Embree works in single precision and is not watertight: a ray through a vertex or
        along an edge of F* can slip through the crack. With ``jitter`` each ray that missed is
        cast twice more, shifted sideways by a few micrometres, and the nearest hit wins (given
        ``reach``, (K, 3) points the rays aim at, so are rays whose hit lies farther than ``tol``
        from their point: slipping through there finds what lies behind); the hit is then
        recomputed in double precision on the original ray (ray–plane intersection with the
        hit triangle), so eq 19's ``β`` does not inherit Embree's rounding. Only those rays are
        re-cast: a ray that hit F* (one layer seen from outside) or the vertex it aimed at did
        not slip through a crack in front of it.
        ``exact=False`` keeps Embree's single-precision hit (~1e-5 of the mesh's size: plenty
        for a depth image) and skips the recomputation.
        """
        o = np.ascontiguousarray(origins, float)
        d = np.ascontiguousarray(directions, float)
        n = len(o)
        tri = np.full(n, -1, np.int64)
        loc = np.full((n, 3), np.nan)
        if n == 0:
            return tri, loc
        os, ds, M = o, d, self.to_scene
        if M is not None:  # a point o + t·d maps to os + t·ds: t carries over
            os, ds = o @ M[:3, :3].T + M[:3, 3], d @ M[:3, :3].T
        tri, best, _ = self.scene.first(os, ds, barycentric=False)
        if jitter:
            redo = tri < 0
            if reach is not None:
                at = o + np.where(np.isfinite(best), best, 0.0)[:, None] * d
                redo |= ~(np.linalg.norm(at - np.asarray(reach, float), axis=1) <= tol)
            r = np.flatnonzero(redo)
            if len(r):
                eps = self._jitter
                dr = d[r]
                a = np.cross(dr, np.where(np.abs(dr[:, :1]) < 0.9, [[1.0, 0, 0]], [[0, 1.0, 0]]))
                a /= np.maximum(np.linalg.norm(a, axis=1, keepdims=True), 1e-12)
                for sh in (eps * a, eps * np.cross(dr, a)):
                    if M is not None:
                        sh = sh @ M[:3, :3].T
                    it, t, _ = self.scene.first(os[r] + sh, ds[r], barycentric=False)
                    better = t < best[r]
                    best[r[better]] = t[better]
                    tri[r[better]] = it[better]
        k = tri >= 0
        if k.any():
            t = best[k]
            if exact:
                t2, _ = self.scene.refine(os[k], ds[k], tri[k])
                t = np.where(np.isfinite(t2), t2, t)
            loc[k] = o[k] + t[:, None] * d[k]
        return tri, loc

