"""Least-squares Laplacian deformation with soft positional constraints (Wan & Jin, eqs 8–12).

``E(V') = Σ_i |δ_i(V) − δ_i(V')|² + Σ_{i∈C} w² |v'_i − u_i|²`` (eq 12) with the uniform
Laplacian ``L = I − D⁻¹A`` (eqs 8–10). The normal equations
``(LᵀL + w² P) V' = LᵀL V + w² P U`` (``P`` = diagonal 0/1 selector of constrained vertices)
depend only on the topology and on *which* vertices are constrained, so their sparse LU factor
is cached under that key and re-used for every scan with the same constraint pattern (the three
coordinates share one factorisation).
"""

from __future__ import annotations

import numpy as np
import scipy.sparse as sp
import scipy.sparse.linalg as spla

from headfit.memo import LRU
from headfit.memo import content_key as _key


def adjacency(faces, n: int, extra_edges=None) -> sp.csr_matrix:
    """Eq 9: symmetric 0/1 vertex adjacency of a triangle mesh (plus ``extra_edges`` (K, 2))."""
    f = np.asarray(faces, np.int64)
    i = np.concatenate([f[:, 0], f[:, 1], f[:, 2], f[:, 1], f[:, 2], f[:, 0]])
    j = np.concatenate([f[:, 1], f[:, 2], f[:, 0], f[:, 0], f[:, 1], f[:, 2]])
    if extra_edges is not None and len(extra_edges):
        e = np.asarray(extra_edges, np.int64)
        i = np.concatenate([i, e[:, 0], e[:, 1]])
        j = np.concatenate([j, e[:, 1], e[:, 0]])
    A = sp.coo_matrix((np.ones(len(i)), (i, j)), shape=(n, n)).tocsr()
    A.data[:] = 1.0  # duplicate edges (shared by two faces) count once
    return A


def uniform_laplacian(faces, n: int, extra_edges=None) -> sp.csr_matrix:
    """Eq 10: ``L = I − D⁻¹A`` (an isolated vertex keeps its identity row, so it stays put).

    ``extra_edges`` bridge gaps the mesh leaves open (across the mouth slit and the eye
    openings), so both sides of a slit move together instead of crossing each other.
    """
    A = adjacency(faces, n, extra_edges)
    d = np.asarray(A.sum(1)).ravel()  # eq 8's degrees d_i
    inv = np.divide(1.0, d, out=np.zeros_like(d), where=d > 0)
    return (sp.identity(n, format="csr") - sp.diags(inv) @ A).tocsr()


def laplacian_coordinates(L, V) -> np.ndarray:
    """Eq 10: ``Δ = L V``."""
    return L @ np.asarray(V, float)


_LAPL = LRU(4)
#: Factors of LᵀL + diag per constraint pattern. A pattern recurs within one adaptation (the
#: local fit solves again from its first constraints after relaxing), never across scans: two
#: are kept. A factor is several megabytes, and memory a cache holds for no reuse is memory
#: the next scan's temporaries must take from fresh pages.
_FACT = LRU(2)


def splu_spd(A, ordering: str = "MMD_AT_PLUS_A"):
    """Sparse LU of the SPD system in SuperLU's symmetric mode (a fill-reducing ordering of
    ``A + Aᵀ``, pivots kept on the diagonal): the same solution, much faster to factor than
    the default column ordering, which matters for a scan whose constraint pattern is new."""
    return spla.splu(A, permc_spec=ordering, diag_pivot_thresh=0.0, options=dict(SymmetricMode=True))


def _factor_spd(A):
    """The solve of :func:`splu_spd`."""
    return splu_spd(A).solve


_ORDER = LRU(4)


def factor_spd_ordered(A, key):
    """:func:`_factor_spd` of ``A`` with its fill-reducing ordering cached under ``key``.

    ``LᵀL + diag`` has one sparsity pattern for every constraint set of a topology (the
    diagonal is always there), so the minimum-degree ordering SuperLU computes for it the
    first time is kept and later matrices are factored pre-permuted in their natural order:
    the same ordering and factor, a fifth less work for each new scan's first solve.
    """
    first = []

    def order():
        lu = splu_spd(A)
        first.append(lu)
        return np.argsort(lu.perm_c)

    perm = _ORDER.get(key, order)
    if first:  # factored while finding the ordering
        return first[0].solve
    lu = splu_spd(A[perm][:, perm].tocsc(), "NATURAL")

    def solve(b):
        x = np.empty_like(b)
        x[perm] = lu.solve(b[perm])
        return x

    return solve


def cached_laplacian(faces, n: int, extra_edges=None):
    """``(L, LᵀL)`` for a topology, cached."""
    ee = np.zeros((0, 2), np.int64) if extra_edges is None else np.asarray(extra_edges, np.int64)
    k = _key(np.asarray(faces, np.int64), np.array([n]), ee)

    def make():
        L = uniform_laplacian(faces, n, ee)
        return L, (L.T @ L).tocsc()

    return k, _LAPL.get(k, make)


def _weights(constrained, weight, rest_weight):
    """Eq 12's squared constraint weights ``w²`` per vertex and the diagonal they add to
    ``LᵀL`` (``w²`` on constrained vertices, ``rest_weight²`` elsewhere)."""
    n = len(constrained)
    w2 = np.broadcast_to(np.asarray(weight, float) ** 2, (n,))
    # A tiny pull to rest everywhere keeps components without any constraint non-singular.
    return w2, np.where(constrained, w2, float(rest_weight) ** 2) + 1e-8


def deform(V, faces, constrained, targets, weight: float = 10.0, rest=None, rest_weight: float = 0.0,
           extra_edges=None) -> np.ndarray:
    """Minimise eq 12: keep the Laplacian coordinates of ``rest`` while pulling constrained vertices.

    Parameters
    ----------
    V : (N, 3)
        The shape whose details are kept (``rest`` defaults to it): the aligned prototype.
    faces : (M, 3)
    constrained : (N,) bool
        Vertices with a positional constraint (the fitted ones).
    targets : (N, 3)
        Goal positions ``u_i`` (only rows of constrained vertices are read).
    weight : float or (N,) array
        ``w`` of the soft constraints (relative to the Laplacian's unit rows); per vertex to
        feather them, e.g. towards the border of the scan's coverage.

    rest_weight : float
        A weak pull of the *unconstrained* vertices towards ``rest``. Eq 12 alone extends the
        constraints' displacement gradient linearly into a large free region (the back of the
        head); this makes it decay instead, over ``~ 1/sqrt(rest_weight)`` rings.

    extra_edges : (K, 2) int, optional
        Edges added to the Laplacian's neighbourhoods (:func:`uniform_laplacian`).

    Returns
    -------
    (N, 3) array
        The deformed vertices.
    """
    V = np.asarray(V, float)
    n = len(V)
    c = np.asarray(constrained, bool)
    rest = V if rest is None else np.asarray(rest, float)
    lk, (L, LtL) = cached_laplacian(faces, n, extra_edges)
    if not c.any():
        return rest.copy()
    w2, diag = _weights(c, weight, rest_weight)
    key = (lk, _key(np.packbits(c), diag))
    solve = _FACT.get(key, lambda: factor_spd_ordered((LtL + sp.diags(diag)).tocsc(), lk))
    U = np.where(c[:, None], np.asarray(targets, float), 0.0)
    # Solve for the displacement from rest: better conditioned right-hand side, same system.
    rhs = w2[:, None] * np.where(c[:, None], U - rest, 0.0)
    D = solve(rhs)  # x, y and z in one call (SuperLU solves several right-hand sides at once)
    return rest + D


def resolve_region(current, region, V, faces, constrained, targets, weight: float = 10.0, rest=None,
                   rest_weight: float = 0.0, extra_edges=None) -> np.ndarray:
    """Re-solve eq 12 for the vertices in ``region`` only, every other vertex held at ``current``.

    The block of the global normal equations belonging to ``region``, with the rest of the
    solution moved to the right-hand side (one block Gauss–Seidel step). After a change of the
    constraints confined to a small patch (the local fit's fold-over relaxation), a region a few
    rings wider than the patch gives the global solution to within what those rings let through,
    for the price of factoring a system the size of the region instead of the whole mesh.

    Parameters
    ----------
    current : (N, 3)
        The solution so far (held outside ``region``).
    region : (N,) bool
        The vertices solved for.
    V, faces, constrained, targets, weight, rest, rest_weight, extra_edges
        As in :func:`deform` (the new constraints).

    Returns
    -------
    (N, 3) array
    """
    V = np.asarray(V, float)
    n = len(V)
    rest = V if rest is None else np.asarray(rest, float)
    c = np.asarray(constrained, bool)
    g = np.flatnonzero(region)
    out = np.array(current, float, copy=True)
    if not len(g):
        return out
    _, (L, LtL) = cached_laplacian(faces, n, extra_edges)
    w2, diag = _weights(c, weight, rest_weight)
    rows = LtL[:, g].T.tocsr()  # LᵀL is symmetric: its columns are its rows
    D = out - rest
    held = D.copy()
    held[g] = 0.0
    U = np.asarray(targets, float)
    rhs = w2[g, None] * np.where(c[g, None], U[g] - rest[g], 0.0) - rows @ held
    A = (rows[:, g] + sp.diags(diag[g])).tocsc()
    solve = _factor_spd(A)
    out[g] = rest[g] + solve(rhs)
    return out
