"""Local shape adaptation (Zhang, Sim & Tan, section 4.3): cylindrical projection + ray casting.

Every skin vertex of the globally aligned prototype is projected onto a cylinder about the
vertical axis through the head; a ray from that point on the cylinder, radially back towards the
axis, is intersected with the target F* (Embree, :mod:`headfit.rays`). The hit is ``x_adapted``
(eq 19) with barycentric ``β`` in the hit triangle, and the scan texture coordinates follow
(eq 20). We take ``β`` from the 3D hit point inside the hit triangle; the paper takes it from
the 2D cylindrical projection (eq 18) — the two agree up to the projection's curvature across
one triangle, and the 3D one puts ``x_adapted`` exactly on the surface the ray meets.

What the paper leaves open:

* **Misses and rejected hits** (outside the scan's coverage, unfilled holes, back faces, hits
  farther than ``max_distance`` from the aligned prototype such as hair or shoulders, hits
  whose surface faces away from the prototype's normal) and **interior** vertices (inner lips,
  eyelid rims, nostrils) keep the aligned prototype's shape: eq-12 Laplacian deformation
  (:mod:`headfit.laplacian`) with the fitted vertices as soft constraints blends them in, so
  there is no step at the border of coverage.
* **Fold-overs** where radial rays converge (sides of the nose, under the chin): triangles
  whose normal turns against the aligned prototype's are found, the constraints of their
  vertices and one ring around are dropped, and the Laplacian is solved again (a few rounds).
* Mouth slit and eyelids: a radial ray keeps a vertex's height and angle on the cylinder, so
  upper and lower lids/lips cannot cross over each other in the projection; their interior rims
  are never pinned to the scan, so the slits stay open.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
import scipy.sparse as sp
from scipy.sparse.csgraph import connected_components

from adapt.fit.folds import flipped_triangles
from headfit.triangles import unit_face_normals
from adapt.fit.intersect import TargetIntersector
from headfit import laplacian
from headfit.memo import LRU, content_key
from headfit.rays import RayScene
from headfit.triangles import barycentric, row_norms, vertex_normals


@dataclass
class LocalFit:
    """Result of local adaptation (all arrays per prototype skin vertex, adaptation frame).

    Attributes
    ----------
    vertices : (N, 3)       adapted skin
    fitted : (N,) bool      constrained to a ray hit in the final solve
    hit : (N, 3)            ray hit ``x_adapted`` (NaN where none was accepted)
    tri : (N,) int          hit triangle of F* (−1 where none was accepted)
    bary : (N, 3)           eq-19 barycentric coordinates in ``tri``
    scan_uv : (N, 2)        eq-20 texture coordinates (NaN where not fitted)
    counts : dict           fitted, blended, relaxed, missed, rejected_*, interior, flipped
    """

    vertices: np.ndarray
    fitted: np.ndarray
    hit: np.ndarray
    tri: np.ndarray
    bary: np.ndarray
    scan_uv: np.ndarray
    counts: dict = field(default_factory=dict)
    residual: np.ndarray | None = None  # |vertex − hit| for fitted vertices


def cylinder_rays(points, axis_point=(0, 0, 0), axis_dir=(0, 1, 0), radius: float | None = None):
    """Rays from each point's projection on the cylinder radially back towards the axis.

    Returns
    -------
    origins, directions : (N, 3)
        Origins on the cylinder of ``radius`` (default: 1.5 × the largest radius, so every
        ray starts outside the head), unit directions towards the axis.
    ok : (N,) bool
        False for points on the axis (no radial direction).
    """
    p = np.asarray(points, float)
    o = np.asarray(axis_point, float)
    a = np.asarray(axis_dir, float)
    a = a / np.linalg.norm(a)
    rel = p - o
    foot = o + np.outer(rel @ a, a)
    r = p - foot
    rn = row_norms(r)
    ok = rn > 1e-9
    rho = np.where(ok[:, None], r / np.where(ok, rn, 1)[:, None], 0)
    if radius is None:
        radius = 1.5 * float(rn.max()) + 1.0
    return foot + radius * rho, -rho, ok


def _foot(p, axis_point, axis_dir):
    a = np.asarray(axis_dir, float)
    a = a / np.linalg.norm(a)
    o = np.asarray(axis_point, float)
    return o + np.outer((p - o) @ a, a)


def cylindrical_uv(points, axis_point=(0, 0, 0), axis_dir=(0, 1, 0)):
    """(angle, height) of points on the cylinder about the axis (the 2D plane of eq 18)."""
    p = np.asarray(points, float) - np.asarray(axis_point, float)
    a = np.asarray(axis_dir, float)
    a = a / np.linalg.norm(a)
    # a basis perpendicular to the axis: z' (face forward) and x'
    ref = np.array([0.0, 0.0, 1.0]) if abs(a[2]) < 0.9 else np.array([1.0, 0.0, 0.0])
    e1 = ref - (ref @ a) * a
    e1 /= np.linalg.norm(e1)
    e2 = np.cross(a, e1)
    return np.column_stack([np.arctan2(p @ e2, p @ e1), p @ a])


def _patch_shifts(mask, displacement, exclude, faces, rings: int = 2, ring_of=None) -> np.ndarray:
    """For the vertices in ``mask``: the mean ``displacement`` of the vertices within ``rings``
    rings around each connected patch of ``mask`` (``exclude``: vertices not to average).
    ``ring_of``: a :class:`_Rings` of ``faces`` already built. Returns (mask.sum(), 3)."""
    idx = np.flatnonzero(mask)
    out = np.zeros((len(idx), 3))
    if not len(idx):
        return out
    f = faces[mask[faces].all(1)]
    pos = -np.ones(len(mask), np.int64)
    pos[idx] = np.arange(len(idx))
    e = np.concatenate([f[:, [0, 1]], f[:, [1, 2]], f[:, [2, 0]]])
    A = sp.coo_matrix((np.ones(len(e)), (pos[e[:, 0]], pos[e[:, 1]])), shape=(len(idx), len(idx)))
    _, lab = connected_components(A, directed=False)
    ring_of = ring_of or _Rings(faces, len(mask))
    for k in range(lab.max() + 1):
        comp = np.zeros(len(mask), bool)
        comp[idx[lab == k]] = True
        ring = ring_of.grow(comp, rings) & ~comp & ~exclude
        if ring.any():
            out[lab == k] = displacement[ring].mean(0)
    return out


_ADJACENCY = LRU(4)


class _Rings:
    """Rings of vertices around masks on one mesh: the vertex adjacency
    (:func:`headfit.laplacian.adjacency`) built once, then one sparse product per ring: the local
    fit grows masks many times, and gathering over every triangle each time would cost more
    than the solves it guards.

    Examples
    --------
    >>> r = _Rings(np.array([[0, 1, 2], [2, 3, 4]]), 6)
    >>> r.grow(np.array([1, 0, 0, 0, 0, 0], bool), 1).astype(int).tolist()
    [1, 1, 1, 0, 0, 0]
    """

    def __init__(self, faces, n: int):
        f = np.asarray(faces, np.int64)
        # one per topology (every head of a prototype), like the edges of self_intersecting
        self.adj = _ADJACENCY.get(content_key(f, np.array([n])), lambda: laplacian.adjacency(f, n))

    def spread(self, mask) -> np.ndarray:
        """Vertices sharing a triangle with a vertex in ``mask`` (its neighbours: ``mask``'s
        own vertices only where they neighbour each other)."""
        return (self.adj @ np.asarray(mask, np.float64)) > 0

    def grow(self, mask, k: int) -> np.ndarray:
        """``mask`` and ``k`` rings around it."""
        mask = np.asarray(mask, bool)
        for _ in range(k):
            mask = mask | self.spread(mask)
        return mask


def _edges(f, n) -> np.ndarray:
    """Unique undirected edges (K, 2) of a triangle list, smaller index first (one 1D unique
    of ``a·n + b`` keys rather than a row-wise unique)."""
    e = np.sort(np.concatenate([f[:, [0, 1]], f[:, [1, 2]], f[:, [2, 0]]]), axis=1)
    key = np.unique(e[:, 0] * np.int64(max(n, 1)) + e[:, 1])
    return np.column_stack([key // max(n, 1), key % max(n, 1)])


_EDGES = LRU(4)


def self_intersecting(V, faces, tol: float = 1e-6, rounds: int = 16) -> np.ndarray:
    """Vertices of triangles that pass through other (non-adjacent) triangles of the same mesh.

    Two triangles intersect (non-coplanarly) exactly when an edge of one crosses the other, so
    every edge is cast as a segment against the mesh (Embree) and hits strictly inside it on a
    triangle that shares no vertex with the edge are kept. Returns an (N,) bool mask of the
    crossing edges' ends and the crossed triangles' corners.
    """
    V = np.asarray(V, float)
    f = np.asarray(faces, np.int64)
    bad = np.zeros(len(V), bool)
    if not len(f):
        return bad
    e = _EDGES.get(content_key(f, np.array([len(V)])), lambda: _edges(f, len(V)))  # one per topology
    o = V[e[:, 0]]
    d = V[e[:, 1]] - o
    ln = row_norms(d)
    ok = ln > 0
    e, o, d, ln = e[ok], o[ok], d[ok] / ln[ok, None], ln[ok]
    scene = RayScene(V, f, shared_faces=True)
    # Segments start just past their first vertex (the triangles around it touch the segment
    # there) and stop just before the last; a hit on a triangle sharing a vertex with the edge
    # (grazing along it) is stepped over and the segment cast on from there.
    lo, hi = tol * ln + 1e-9, ln * (1 - tol) - 1e-9
    start = lo.copy()
    live = np.flatnonzero(hi > lo)
    for _ in range(rounds):
        if not len(live):
            break
        tri, t, _ = scene.first(o[live] + start[live, None] * d[live], d[live], max_dist=hi[live] - start[live],
                                barycentric=False)
        hit = tri >= 0
        live, tri, t = live[hit], tri[hit], t[hit]
        if not len(live):
            break
        ft = f[tri]
        ee = e[live]
        shares = (ft == ee[:, :1]).any(1) | (ft == ee[:, 1:]).any(1)
        k = ~shares
        bad[ee[k].ravel()] = True
        bad[ft[k].ravel()] = True
        # go on past this hit (a segment can cross several triangles)
        start[live] = start[live] + t + np.maximum(1e-6 * ln[live], 1e-9)
        live = live[start[live] < hi[live]]
    return bad


#: Rings around a patch whose constraints changed that are re-solved with it (the rest held);
#: a change is felt a few rings into the fitted region, whose constraints hold it there (a
#: wider margin left the accuracy, folds and self-intersections as they were, with larger
#: region factorisations).
LOCAL_MARGIN = 5
#: Above this fraction of the skin the changed patch is re-solved globally instead.
LOCAL_MAX_FRACTION = 0.5


def adapt_local(aligned, faces, target: TargetIntersector, axis=((0, 0, 0), (0, 1, 0)),
                interior=None, free=None, max_distance: float = 25.0, normal_min: float = 0.2,
                weight: float = 10.0, relax_iterations: int = 8, feather: int = 3,
                rest_weight: float = 0.02, ref_normals=None, occlusion_tol: float | None = 0.01,
                fold_cos: float = 0.15, bridges=None, anchors=None, untangle_iterations: int = 3) -> LocalFit:
    """Fit the aligned prototype skin to F* (eqs 18–20) and blend what cannot be fitted.

    Parameters
    ----------
    aligned : (N, 3)
        The globally aligned prototype skin (adaptation frame).
    faces : (M, 3)
        Prototype skin triangles.
    target : TargetIntersector
        F* in the same frame (with its texture coordinates for eq 20).
    axis : (point, direction)
        The cylinder axis.
    interior : (N,) bool, optional
        Vertices never fitted (inner lips, eyelid rims, nostrils, backs of ears).
    free : (N,) bool, optional
        More vertices never fitted (e.g. the scalp when the scan shows hair).
    max_distance : float
        Hits farther than this (mm) from the aligned vertex are rejected.
    normal_min : float
        Minimum cosine between the prototype normal and the hit surface's normal.
    weight : float
        Soft-constraint weight of eq 12.
    relax_iterations : int
        Rounds of fold-over relaxation.
    feather : int
        Rings over which constraint weights ramp up inside the border of the fitted region.
    rest_weight : float
        Weak pull of unfitted vertices to the aligned prototype (:func:`headfit.laplacian.deform`).
    ref_normals : (M, 3), optional
        Triangle normals a fold is judged against (default: the aligned prototype's).
    fold_cos : float
        A triangle counts as folding (and is relaxed) when its normal turns to within this
        cosine of perpendicular to its reference, so near-flips are caught too; ``counts
        ["flipped"]`` reports the true flips (cosine ≤ 0) left at the end.
    anchors : (index (K,), goals (K, 3)), optional
        Vertices held at given positions whatever their rays hit: the corners of the clicked
        landmarks' triangles, so the adapted landmarks stay on the clicks.
    bridges : (K, 2) int, optional
        Vertex pairs across slits (mouth, eyes) coupled in the Laplacian so the two sides of a
        slit move together and cannot cross.
    untangle_iterations : int
        Rounds of freeing the constraints around self-intersections (0 disables the check).
    occlusion_tol : float or None
        A vertex whose ray first meets the aligned prototype itself farther than this (mm) from
        the vertex (an occluder in front, or a grazing ray that slips past a silhouette) has no
        one-to-one cylindrical projection and is not fitted; None disables the test.
    """
    V0 = np.asarray(aligned, float)
    faces = np.asarray(faces, np.int64)
    n = len(V0)
    interior = np.zeros(n, bool) if interior is None else np.asarray(interior, bool)
    never = interior | (np.zeros(n, bool) if free is None else np.asarray(free, bool))
    rays = _cast_rays(V0, faces, target, axis, never, occlusion_tol)
    counts = {"vertices": n, "interior": int(interior.sum()), "occluded": int(rays.occluded.sum()),
              "missed": int(rays.missed.sum())}
    accept = _accepted_hits(V0, faces, target, rays, max_distance, normal_min, counts)
    tri, hit = rays.tri, rays.hit
    tri[~accept] = -1
    hit[~accept] = np.nan
    bary, scan_uv = _surface_coordinates(target, tri, hit, accept)

    # Blend (eq 12) and relax fold-overs.
    ref = unit_face_normals(V0, faces) if ref_normals is None else np.asarray(ref_normals, float)
    blend = _Blend(V0, faces, accept, hit, weight, feather, rest_weight, bridges)
    if anchors is not None and len(anchors[0]):
        counts["anchored"] = blend.anchor(anchors)
    V = blend.solve()
    flipped0 = int(flipped_triangles(V, faces, ref).sum())
    V = blend.relax_folds(V, ref, relax_iterations, fold_cos)
    V, crossed = blend.untangle(V, ref, untangle_iterations, fold_cos)
    still = int(flipped_triangles(V, faces, ref).sum())
    if crossed:
        counts.update(self_intersecting_before_relax=crossed[0], self_intersecting=crossed[-1])
    # "fitted" = held to a ray hit on F* (anchors without a hit are not on the scan)
    on_scan = blend.constrained & accept
    counts.update(fitted=int(on_scan.sum()), relaxed=int((accept & ~blend.constrained).sum()),
                  pinned=int(blend.pinned.sum()), blended=int(n - on_scan.sum()),
                  flipped_before_relax=flipped0,
                  flipped=still)
    scan_uv[~on_scan] = np.nan
    res = np.linalg.norm(V[on_scan] - hit[on_scan], axis=1)
    return LocalFit(vertices=V, fitted=on_scan, hit=hit, tri=tri, bary=bary, scan_uv=scan_uv,
                    counts=counts, residual=res)


@dataclass
class _Rays:
    """The radial rays of the skin vertices and what they met on F* (before the hits are judged)."""

    origins: np.ndarray
    dirs: np.ndarray
    tri: np.ndarray       # (N,) hit triangle, −1 for none
    hit: np.ndarray       # (N, 3) hit point, NaN for none
    occluded: np.ndarray  # (N,) bool: hidden from the cylinder by the prototype itself
    missed: np.ndarray    # (N,) bool: cast, but met nothing on this side of the axis


def _cast_rays(V0, faces, target, axis, never, occlusion_tol) -> _Rays:
    """Eq 18–19's rays: from each vertex's point on the cylinder radially towards the axis,
    cast at F* for the vertices that are neither ``never`` fitted nor occluded."""
    n = len(V0)
    origins, dirs, ok = cylinder_rays(V0, *axis)
    cast = ~never & ok
    # Vertices hidden from the cylinder by the prototype itself (under the upper lip's
    # overhang, behind the alae) have no one-to-one projection: their ray would land on the
    # occluding part of F*. They are blended instead of fitted.
    occluded = np.zeros(n, bool)
    if occlusion_tol is not None and cast.any():
        own = TargetIntersector(V0, faces, shared_faces=True)
        o_tri, o_loc = own.first_hits(origins[cast], dirs[cast], reach=V0[cast], tol=occlusion_tol)
        # visible iff the ray's first hit on the prototype is the vertex itself: a hit before
        # it is an occluder, a hit behind it means the ray grazed past (a silhouette vertex)
        occ = (o_tri < 0) | ~(np.linalg.norm(np.nan_to_num(o_loc - V0[cast], nan=np.inf), axis=1) <= occlusion_tol)
        occluded[np.flatnonzero(cast)[occ]] = True
        cast &= ~occluded
    tri = np.full(n, -1, np.int64)
    hit = np.full((n, 3), np.nan)
    t_idx, t_loc = target.first_hits(origins[cast], dirs[cast])
    tri[cast], hit[cast] = t_idx, t_loc
    # A ray ends at the axis: what lies beyond belongs to the other side of the head.
    R = np.einsum("ij,ij->i", np.where(tri[:, None] >= 0, hit - origins, 0), dirs)
    beyond = (tri >= 0) & (R > np.linalg.norm(origins - _foot(origins, *axis), axis=1))
    tri[beyond] = -1
    hit[beyond] = np.nan
    return _Rays(origins, dirs, tri, hit, occluded, cast & ~(tri >= 0))


def _accepted_hits(V0, faces, target, rays: _Rays, max_distance, normal_min, counts) -> np.ndarray:
    """(N,) bool: the hits kept — front faces of F* only, within ``max_distance`` of the
    aligned vertex, on a surface facing like the prototype's; the rejections counted."""
    n = len(V0)
    tri, hit, dirs = rays.tri, rays.hit, rays.dirs
    got = tri >= 0
    # Front faces only: F*'s normals point towards the scanner, i.e. against the inward rays.
    tn = np.zeros((n, 3))
    tn[got] = target.normals[tri[got]]
    facing = np.einsum("ij,ij->i", tn, -dirs)
    if got.any() and np.median(facing[got]) < 0:  # F* oriented the other way round
        tn, facing = -tn, -facing
    back = got & (facing <= 0)
    dist = np.linalg.norm(np.where(got[:, None], hit - V0, 0), axis=1)
    far = got & ~back & (dist > max_distance)
    pn = vertex_normals(V0, faces)
    turned = got & ~back & ~far & (np.einsum("ij,ij->i", pn, tn) < normal_min)
    counts.update(rejected_backface=int(back.sum()), rejected_far=int(far.sum()),
                  rejected_normal=int(turned.sum()))
    return got & ~back & ~far & ~turned


def _surface_coordinates(target, tri, hit, accept):
    """Eq 19's barycentric ``β`` of the accepted hits (the hits snapped onto their triangles in
    place) and eq 20's scan texture coordinates. Returns ``(bary, scan_uv)``."""
    n = len(tri)
    bary = np.full((n, 3), np.nan)
    if accept.any():
        tv = target.vertices[target.faces[tri[accept]]]
        bary[accept] = barycentric(hit[accept], tv)  # eq 19
        hit[accept] = np.einsum("ij,ijk->ik", bary[accept], tv)
    scan_uv = np.full((n, 2), np.nan)
    if target.uv is not None and accept.any():
        scan_uv[accept] = np.einsum("ij,ijk->ik", bary[accept], target.uv[target.faces[tri[accept]]])  # eq 20
    return bary, scan_uv


class _Blend:
    """Eq 12's blending of the fitted vertices into the aligned prototype, with the state the
    fold relaxation and the untangling change between solves: which vertices are constrained
    to their hits, which are pinned (held fold-free at the aligned prototype, moved along
    with their surroundings) and the last solve (re-solved only where it changed)."""

    def __init__(self, V0, faces, accept, hit, weight, feather, rest_weight, bridges):
        self.V0, self.faces, self.n = V0, faces, len(V0)
        self.weight, self.feather, self.rest_weight, self.bridges = weight, feather, rest_weight, bridges
        self.accept = accept
        self.constrained = accept.copy()
        self.goals = np.where(accept[:, None], hit, V0)
        self.rings = _Rings(faces, self.n)
        self.grow = self.rings.grow
        self.pinned = np.zeros(self.n, bool)  # free vertices held at the aligned prototype (fold-free)
        self.pin_goal = V0.copy()  # ... moved along with their surroundings (see relax_folds)
        self.last = {}

    def anchor(self, anchors) -> int:
        """Hold ``(indices, goals)`` at their goals whatever their rays hit; returns how many."""
        ai = np.asarray(anchors[0], np.int64)
        self.goals[ai] = np.asarray(anchors[1], float)
        self.constrained[ai] = True
        return int(len(np.unique(ai)))

    def weights(self, c):
        """Constraint weights, feathered over a few rings inside the border of what was fitted
        so that noisy grazing hits at the edge of the scan cannot raise a ridge."""
        w = np.full(self.n, float(self.weight))
        out = ~c
        for k in range(1, self.feather + 1):
            ring = c & self.rings.spread(out) & ~out
            w[ring] = self.weight * k / (self.feather + 1)
            out = out | ring
        return w

    def solve(self):
        """The skin under the current constraints (eq 12)."""
        c = self.constrained | self.pinned
        g = np.where(self.pinned[:, None], self.pin_goal, self.goals)
        w = self.weights(c)
        last = self.last
        if last:
            # Only the constraints of a patch changed since the last solve: re-solve that patch
            # and a margin of rings around it, the rest held (headfit.laplacian.resolve_region);
            # the whole system again only when the change is not local.
            changed = (c != last["c"]) | (w != last["w"]) | (np.abs(g - last["g"]).max(1) > 0)
            region = self.grow(changed, LOCAL_MARGIN)
            if region.sum() <= LOCAL_MAX_FRACTION * self.n:
                out = laplacian.resolve_region(last["V"], region, self.V0, self.faces, c, g, weight=w,
                                               rest_weight=self.rest_weight, extra_edges=self.bridges)
                last.update(c=c, g=g, w=w, V=out)
                return out
        out = laplacian.deform(self.V0, self.faces, c, g, weight=w, rest_weight=self.rest_weight,
                               extra_edges=self.bridges)
        last.update(c=c, g=g, w=w, V=out)
        return out

    def _relax(self, V, ref, iterations, fold_cos, shift):
        """Rounds of freeing the constraints around folds (one ring more each round), then
        pinning the folds that freeing did not undo."""
        faces, grow, V0 = self.faces, self.grow, self.V0
        for it in range(iterations):
            bad = flipped_triangles(V, faces, ref, cos_min=fold_cos)
            if not bad.any():
                break
            drop = np.zeros(self.n, bool)
            drop[faces[bad].ravel()] = True
            # one ring more each round, so the relaxed patch has room to unfold (and reaches
            # the constraints that cause a fold among free vertices)
            region = grow(drop, min(it, 3) + 1)
            had = bool((self.constrained & region).any())
            self.constrained[region] = False
            if not (had and it < 3):
                # a fold that freeing the fit did not undo: hold that patch as aligned
                newly = grow(drop, 1) & ~self.pinned
                self.pinned[newly] = True
                # ... keeping the aligned prototype's shape but following the fit around it
                # by a translation: held where the prototype was, a patch lies as far from
                # the scan as the prototype did (10 mm at a mouth corner wider than the
                # prototype's). A translated patch cannot fold; its rim blends in (eq 12).
                self.pin_goal[newly] = V0[newly] + (
                    _patch_shifts(newly, V - V0, self.pinned, faces, ring_of=self.rings) if shift else 0.0)
            V = self.solve()
        return V

    def relax_folds(self, V, ref, iterations, fold_cos):
        """Fold-over relaxation; when a moved patch leaves a fold at its rim, once more from
        the start holding the patches where they were."""
        start_constraints = self.constrained.copy()
        V = self._relax(V, ref, iterations, fold_cos, shift=True)
        if self.pinned.any() and flipped_triangles(V, self.faces, ref).any():
            self.constrained[:] = start_constraints
            self.pinned[:] = False
            self.pin_goal[:] = self.V0
            self.last.clear()
            V = self._relax(self.solve(), ref, iterations, fold_cos, shift=False)
        return V

    def untangle(self, V, ref, iterations, fold_cos):
        """Self-intersections (lips or lids pushed through each other by constraints on both
        sides of a slit, skin folded under the chin without flipping): free the constraints
        around them, a wider patch each round (the aligned prototype there is untangled).
        Returns ``(V, crossing vertex counts per round)``."""
        crossed = []
        for it in range(iterations + 1 if iterations > 0 else 0):
            cross = self_intersecting(V, self.faces)
            crossed.append(int(cross.sum()))
            if it > 0:  # what untangling freed may fold: relaxed the same way
                bad = flipped_triangles(V, self.faces, ref, cos_min=fold_cos)
                cross[self.faces[bad].ravel()] = True
            if not cross.any() or it == iterations:
                break
            self.constrained &= ~self.grow(cross, it + 2)
            V = self.solve()
        return V, crossed
