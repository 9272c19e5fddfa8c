"""Laplacian deformation (Wan & Jin eqs 8-12)."""

import numpy as np
import trimesh

from headfit import laplacian as lp


def sphere(sub=3, r=50.0):
    s = trimesh.creation.icosphere(sub, radius=r)
    return np.asarray(s.vertices, float), np.asarray(s.faces, np.int64)


def test_eqs8_10_laplacian_rows():
    V, F = sphere(2)
    L = lp.uniform_laplacian(F, len(V))
    A = lp.adjacency(F, len(V))
    d = np.asarray(A.sum(1)).ravel()
    assert set(np.unique(A.data)) == {1.0}
    np.testing.assert_allclose(np.asarray(L.sum(1)).ravel(), 0, atol=1e-12)  # L·1 = 0
    # eq 8 directly for one vertex
    i = 7
    nb = A[i].indices
    np.testing.assert_allclose((L @ V)[i], V[i] - V[nb].mean(0), atol=1e-12)
    assert d[i] == len(nb)
    # rank n − 1 on a connected mesh (smallest singular value ~0, the next not)
    sv = np.linalg.svd(L.toarray(), compute_uv=False)
    assert sv[-1] < 1e-10 and sv[-2] > 1e-3


def test_deform_keeps_rest_without_constraints_and_translates_rigidly():
    V, F = sphere(2)
    out = lp.deform(V, F, np.zeros(len(V), bool), V)
    np.testing.assert_allclose(out, V)
    c = np.zeros(len(V), bool)
    c[::7] = True
    out = lp.deform(V, F, c, V + [3.0, -2.0, 1.0])
    np.testing.assert_allclose(out, V + [3.0, -2.0, 1.0], atol=1e-5)


def test_eq12_soft_constraints_smooth_blend():
    V, F = sphere(3)
    c = V[:, 2] > 0  # front half constrained to a bulge, back half free
    goal = V + [0.0, 0.0, 5.0]  # the front half pulled forward 5 mm
    out = lp.deform(V, F, c, goal, weight=10.0)
    assert np.abs(out[c] - goal[c]).max() < 1.0  # constraints nearly met
    # no step: neighbouring vertices' displacements differ little everywhere
    D = out - V
    e = trimesh.Trimesh(V, F, process=False).edges_unique
    jump = np.linalg.norm(D[e[:, 0]] - D[e[:, 1]], axis=1)
    border = c[e[:, 0]] != c[e[:, 1]]
    assert jump.max() < 1.0 and jump[border].max() < 0.5, (jump.max(), jump[border].max())
    # the free half moved smoothly, not left behind at rest
    border = (~c) & (V[:, 2] > -5)
    assert np.linalg.norm(D[border], axis=1).min() > 2.5


def test_factorisation_is_cached():
    V, F = sphere(2)
    c = V[:, 0] > 0
    lp.deform(V, F, c, V + 1)
    n = len(lp._FACT.items)
    lp.deform(V + 5, F, c, V + 2)  # same topology and constraint set: no new factorisation
    assert len(lp._FACT.items) == n


def test_resolve_region_is_the_global_block_solve():
    """Re-solving a patch with the rest held: exact when the patch is everything, and close to
    the global solution when a margin of rings surrounds the changed constraints."""
    V, F = sphere(3)
    n = len(V)
    rng = np.random.default_rng(3)
    c = V[:, 2] > -10  # the "fitted" cap
    goals = V + rng.normal(0, 0.5, (n, 3))
    kw = dict(weight=10.0, rest_weight=0.02)
    first = lp.deform(V, F, c, goals, **kw)
    # drop the constraints of a small patch (a fold being relaxed)
    patch = np.linalg.norm(V - V[np.argmax(V[:, 2])], axis=1) < 12
    c2 = c & ~patch
    exact = lp.deform(V, F, c2, goals, **kw)
    everything = lp.resolve_region(first, np.ones(n, bool), V, F, c2, goals, **kw)
    np.testing.assert_allclose(everything, exact, atol=1e-9)
    A = lp.adjacency(F, n)
    region = patch.copy()
    for _ in range(8):
        region = region | (A @ region.astype(float) > 0)
    local = lp.resolve_region(first, region, V, F, c2, goals, **kw)
    change = np.abs(exact - first).max()
    assert change > 0.1  # the patch really moved
    assert np.abs(local - exact).max() < 1e-6 * change  # inside the fitted cap a change stays local
    np.testing.assert_array_equal(local[~region], first[~region])  # the rest held


def test_ordered_factor_matches_superlu_and_reuses_its_ordering():
    import scipy.sparse as sp

    m = trimesh.creation.icosphere(3)
    n = len(m.vertices)
    key, (_, LtL) = lp.cached_laplacian(m.faces, n)
    rng = np.random.default_rng(3)
    b = rng.normal(size=n)
    for seed in (0, 1):  # two constraint sets: one pattern, one cached ordering
        c = np.random.default_rng(seed).random(n) < 0.5
        A = (LtL + sp.diags(np.where(c, 100.0, 4e-4) + 1e-8)).tocsc()
        x = lp.factor_spd_ordered(A, ("test-order", key))(b)
        np.testing.assert_allclose(A @ x, b, atol=1e-8)
        np.testing.assert_allclose(x, lp._factor_spd(A)(b), rtol=1e-9, atol=1e-9)
    assert ("test-order", key) in lp._ORDER.items
