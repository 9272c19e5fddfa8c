"""Dense correspondence refinement: the aligned prototype registered onto F* before the ray cast.

The global stage places the prototype by a handful of points; the cylindrical ray cast of
section 4.3 then moves every vertex straight onto F* along its ray, so whatever the global stage
left misplaced *along* the surface (a lip line a few millimetres low, a nose narrower than the
scan's) stays misplaced on the surface. This step deforms the aligned prototype smoothly until
its shape lies on the scan's shape — the nose onto the nose, the lips onto the lips — and only
then lets the ray cast place it exactly (issue 16).

It is a non-rigid ICP of our own, with a stiffness that decreases stage by stage::

    E(D) = Σ_i w_i |v_i + d_i − c_i|² + α² Σ_(i,j) |d_i − d_j|² + β² Σ_l |B_l (V + D) − q_l|²

``V`` the aligned skin, ``D`` the displacement, the middle sum over the skin's edges (slits
bridged, so the lips move as one): the membrane energy of the displacement field, not of the
shape, so the prototype's own relief (lip rims, nostril wings) is carried along while the field
is stiff. (The bending energy ``|L D|²`` of the Laplacian, eq 10, was tried too: on the
independent scanner's ICT heads it was no better, and its factorisation costs twice as much.)
``c_i`` are correspondences found in both directions each
iteration — every prototype vertex's nearest point on F*'s tangent plane ("push") and every F*
vertex's nearest prototype vertex ("pull", what draws a feature onto the scan's feature), each
kept only when near, facing the same way (normal compatibility) and not on F*'s open border.
``B_l`` are the landmarks' barycentric rows and ``q_l`` the clicks, so the clicks hold. The
three coordinates share one sparse factorisation per iteration.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
import scipy.sparse as sp
import scipy.sparse.linalg as spla
from scipy.spatial import cKDTree

from adapt.fit.folds import flipped_triangles
from adapt.scan.holes import boundary_loops
from headfit.laplacian import adjacency, factor_spd_ordered
from headfit.memo import content_key
from headfit.triangles import row_norms, unit_face_normals, vertex_normals

#: Stiffness α² per stage, from a displacement field that may only tilt, stretch and bend over
#: the whole face to one that follows the nose and the lips. The last stage stays stiff enough
#: to keep the prototype's own small relief; the ray cast that follows places the surface.
STIFFNESS = (10.0, 3.0, 1.0)
ITERATIONS = 1
#: Largest accepted correspondence distance per stage, in eye distances (so it is scale-free).
REACH = (0.20, 0.10, 0.07)
NORMAL_MIN = 0.5
LANDMARK_WEIGHT = 10.0
#: Times a stage is solved again with the correspondences around a fold dropped.
FOLD_RETRIES = 3
#: A triangle counts as folding when its normal has turned to within this cosine of
#: perpendicular to the aligned prototype's: the ray cast that follows turns such a triangle
#: over where the local fit's relaxation cannot undo it.
FOLD_COS = 0.3


@dataclass
class Refinement:
    """The refined skin and what the refinement did.

    ``vertices`` (N, 3) in the adaptation frame; ``counts``: correspondences kept in the last
    iteration (``push``, ``pull``), and how far vertices moved (``moved_mean``, ``moved_max``,
    mm of the frame).
    """

    vertices: np.ndarray
    counts: dict = field(default_factory=dict)


def membrane(faces, n: int, bridges=None) -> sp.csc_matrix:
    """The graph Laplacian ``D − A`` of the skin (slits bridged): ``Dᵀ K D`` sums the squared
    differences of the displacement along every edge, the membrane energy of the field."""
    A = adjacency(faces, n, bridges)
    return (sp.diags(np.asarray(A.sum(1)).ravel()) - A).tocsc()


def border_vertices(faces, n: int) -> np.ndarray:
    """(n,) bool: vertices on an open border (:func:`adapt.scan.holes.boundary_loops`)."""
    out = np.zeros(n, bool)
    loops = boundary_loops(faces)
    if loops:
        out[np.concatenate(loops)] = True
    return out


class _Target:
    """F* as refinement needs it: a KD-tree of its vertices, their normals, its border."""

    def __init__(self, vertices, faces):
        self.vertices = np.asarray(vertices, float)
        faces = np.asarray(faces, np.int64)
        used = np.zeros(len(self.vertices), bool)
        used[faces.ravel()] = True
        self.normals = vertex_normals(self.vertices, faces)
        self.usable = used & ~border_vertices(faces, len(self.vertices))
        # every vertex in the tree, so a point nearest the border finds the border and is
        # rejected, rather than finding an interior vertex farther off
        self.index = np.flatnonzero(used)
        self.tree = cKDTree(self.vertices[self.index])


def _push(V, N, target: _Target, active, reach):
    """Each active prototype vertex's foot on the tangent plane of its nearest F* vertex."""
    i = np.flatnonzero(active)
    dist, k = target.tree.query(V[i], distance_upper_bound=reach)
    ok = np.isfinite(dist)
    i, k = i[ok], target.index[k[ok]]
    i, k = i[target.usable[k]], k[target.usable[k]]
    q, nq = target.vertices[k], target.normals[k]
    ok = np.einsum("ij,ij->i", N[i], nq) >= NORMAL_MIN
    i, q, nq = i[ok], q[ok], nq[ok]
    foot = V[i] - np.einsum("ij,ij->i", V[i] - q, nq)[:, None] * nq
    return i, foot


def _pull(V, N, target: _Target, active, reach):
    """For each F* vertex near the prototype (not on F*'s border), its nearest prototype vertex
    and the point, where that vertex is active."""
    k = target.index[target.usable[target.index]]
    k = k[:: max(1, len(k) // (2 * len(V)))]  # a scan denser than the skin: every few of its vertices
    # every prototype vertex in the tree: a pull nearest an inactive one is dropped, not moved on
    dist, j = cKDTree(V).query(target.vertices[k], distance_upper_bound=reach)
    ok = np.isfinite(dist)  # a miss has d = inf and an index past the end
    k, j = k[ok], j[ok]
    ok = active[j] & (np.einsum("ij,ij->i", N[j], target.normals[k]) >= NORMAL_MIN)
    return j[ok], target.vertices[k[ok]]


def _correspondences(V, faces, target, active, reach):
    """``(weights (N,), goals (N, 3))``: push and pull averaged per vertex, each direction
    weighted as one (pull samples are normalised by how many land on the vertex)."""
    n = len(V)
    N = vertex_normals(V, faces)
    i, foot = _push(V, N, target, active, reach)
    j, q = _pull(V, N, target, active, reach)
    w = np.zeros(n)
    goal = np.zeros((n, 3))
    w[i] += 1.0
    goal[i] += foot
    pulls = np.bincount(j, minlength=n).astype(float)
    has = pulls > 0
    mean_pull = np.zeros((n, 3))
    for c in range(3):
        mean_pull[:, c] = np.bincount(j, q[:, c], minlength=n)
    mean_pull[has] /= pulls[has, None]
    w[has] += 1.0
    goal[has] += mean_pull[has]
    goal[w > 0] /= w[w > 0, None]
    return w, goal, {"push": int(len(i)), "pull": int(has.sum())}


def landmark_rows(faces, n: int, landmark_tri: dict, names) -> sp.csr_matrix:
    """(K, n) rows evaluating the named landmarks (triangle + barycentric) on a skin."""
    rows, cols, vals = [], [], []
    f = np.asarray(faces, np.int64)
    for r, name in enumerate(names):
        tri, bary = landmark_tri[name]
        rows += [r] * 3
        cols += list(f[tri])
        vals += list(np.asarray(bary, float))
    return sp.csr_matrix((vals, (rows, cols)), shape=(len(names), n))


def _harmonic_fill(K, region):
    """A function ``D ↦ D`` with its rows in ``region`` replaced by the harmonic extension of
    the rest (the membrane's minimiser with the region's surroundings fixed): smooth, without
    shear. The region's system is factored once."""
    r = np.flatnonzero(region)
    rest = np.flatnonzero(~region)
    if not len(r):
        return lambda D: D
    Kr = K[r]
    lu = spla.splu((Kr[:, r] + sp.identity(len(r), format="csc") * 1e-9).tocsc())
    K_rest = Kr[:, rest]

    def fill(D):
        out = D.copy()
        out[r] = lu.solve(np.ascontiguousarray(-(K_rest @ D[rest])))
        return out

    return fill


def refine(aligned, faces, target_vertices, target_faces, eye_distance: float, *, never=None,
           bridges=None, landmarks=None, stiffness=STIFFNESS, reach=REACH,
           iterations: int = ITERATIONS, landmark_weight: float = LANDMARK_WEIGHT, filled=None) -> Refinement:
    """Register the aligned prototype skin onto F* by a smooth displacement field.

    Parameters
    ----------
    aligned : (N, 3)
        The globally aligned prototype skin (adaptation frame).
    faces : (M, 3)
        Its triangles.
    target_vertices, target_faces
        F* in the same frame.
    eye_distance : float
        The head's eye-centre distance in the frame: the correspondence reach scales with it.
    never : (N,) bool, optional
        Vertices that take no correspondence (inner lips, lid rims, nostrils, hair-covered
        scalp): they follow their neighbours.
    filled : (N,) bool, optional
        Vertices whose displacement is the harmonic extension of their surroundings' after
        every stage (the lids and their rims: thin, folded structures that any shear turns over).
    bridges : (K, 2) int, optional
        Vertex pairs across slits, coupled in the Laplacian.
    landmarks : (rows (K, N) sparse, goals (K, 3)), optional
        Landmarks held on their clicks (see :func:`landmark_rows`).
    stiffness, reach : sequences of equal length
        α² and the reach (eye distances) of each stage.

    Returns
    -------
    Refinement

    Examples
    --------
    A scan that is the prototype itself gives the prototype back:

    >>> import trimesh
    >>> s = trimesh.creation.icosphere(3, radius=30.0)
    >>> r = refine(s.vertices, s.faces, s.vertices, s.faces, 60.0)
    >>> float(abs(r.vertices - s.vertices).max()) < 1e-6
    True
    """
    V0 = np.asarray(aligned, float)
    faces = np.asarray(faces, np.int64)
    n = len(V0)
    active = np.ones(n, bool) if never is None else ~np.asarray(never, bool)
    target = _Target(target_vertices, target_faces)
    K = membrane(faces, n, bridges)
    # W + α²K + extra keeps one sparsity pattern for a skin: its fill-reducing ordering is reused
    pattern = ("refine", content_key(faces, np.asarray([] if bridges is None else bridges, np.int64).reshape(-1, 2)))
    B, q = (None, None) if landmarks is None else landmarks
    extra = sp.csc_matrix((n, n))
    rhs_extra = np.zeros((n, 3))
    if B is not None and B.shape[0]:
        b2 = float(landmark_weight) ** 2
        extra = (b2 * (B.T @ B)).tocsc()
        rhs_extra = b2 * (B.T @ (np.asarray(q, float) - B @ V0))
    D = np.zeros_like(V0)
    counts = {}
    ref = unit_face_normals(V0, faces)
    ring = adjacency(faces, n, bridges)
    freed = np.zeros(n, bool)
    fill = _harmonic_fill(K, np.zeros(n, bool) if filled is None else np.asarray(filled, bool))
    for alpha2, r in zip(stiffness, reach):
        for _ in range(iterations):
            V = V0 + D
            w, goal, counts = _correspondences(V, faces, target, active & ~freed, r * eye_distance)
            # a correspondence that turns triangles over (a surface inside the scan's mouth or
            # nostril, say) is dropped around the fold and the stage solved again
            for _retry in range(FOLD_RETRIES + 1):
                A = (sp.diags(w + 1e-8) + alpha2 * K + extra).tocsc()
                solve = factor_spd_ordered(A, pattern)
                rhs = w[:, None] * (goal - V0) * (w[:, None] > 0) + rhs_extra
                D_new = np.column_stack([solve(np.ascontiguousarray(rhs[:, c])) for c in range(3)])
                folded = np.zeros(n, bool)
                folded[faces[flipped_triangles(V0 + D_new, faces, ref, cos_min=FOLD_COS)].ravel()] = True
                if not folded.any():
                    break
                grown = folded | (ring @ folded.astype(float) > 0)
                freed |= grown
                if not (w[grown] > 0).any():
                    break  # no correspondence left to drop there: the same system again
                w = np.where(grown, 0.0, w)
            D = fill(D_new)
    moved = row_norms(D)
    counts.update(moved_mean=float(moved.mean()) if n else 0.0, moved_max=float(moved.max()) if n else 0.0,
                  fold_freed=int(freed.sum()))
    return Refinement(vertices=V0 + D, counts=counts)
