"""Local adaptation (Zhang eqs 18-20) on synthetic meshes: fitting, misses, far hits, fold-overs."""

import numpy as np
import pytest
import trimesh

from adapt.fit import local


def ellipsoid(sub=4, radii=(70.0, 90.0, 80.0)):
    s = trimesh.creation.icosphere(sub, radius=1.0)
    return np.asarray(s.vertices) * radii, np.asarray(s.faces, np.int64)


def front_patch(V, F, keep):
    """Sub-mesh of faces whose vertices all satisfy ``keep`` (a partial scan)."""
    fk = F[keep[F].all(1)]
    used = np.unique(fk)
    remap = -np.ones(len(V), np.int64)
    remap[used] = np.arange(len(used))
    return V[used], remap[fk]


def test_cylinder_rays_point_at_axis():
    p = np.array([[10.0, 5, 0], [0, -3, 20], [-7, 1, -7]])
    o, d, ok = local.cylinder_rays(p, radius=100)
    assert ok.all()
    np.testing.assert_allclose(np.linalg.norm(o[:, [0, 2]], axis=1), 100)
    np.testing.assert_allclose(o[:, 1], p[:, 1])  # height kept
    np.testing.assert_allclose(d[:, 1], 0)
    # ray passes through the point
    t = np.einsum("ij,ij->i", p - o, d)
    np.testing.assert_allclose(o + t[:, None] * d, p, atol=1e-9)


def test_identity_target_fits_exactly_with_uv():
    V, F = ellipsoid(3)
    uv = (V[:, :2] - V[:, :2].min(0)) / np.ptp(V[:, :2], 0)
    fit = local.adapt_local(V, F, local.TargetIntersector(V, F, uv))
    np.testing.assert_allclose(fit.vertices, V, atol=1e-6)
    # eq 20 at a vertex hit: its own texture coordinates
    ok = fit.fitted
    assert ok.mean() > 0.9
    np.testing.assert_allclose(fit.scan_uv[ok], uv[ok], atol=1e-5)
    np.testing.assert_allclose(fit.bary[ok].sum(1), 1, atol=1e-9)  # eq 19's β sums to 1


def test_partial_scan_with_hole_no_flip_no_seam():
    V, F = ellipsoid(4)
    T, TF = ellipsoid(4, radii=(75.0, 95.0, 88.0))
    bump = 6 * np.exp(-((T[:, 0] - 20) ** 2 + (T[:, 1] - 10) ** 2) / 300) * (T[:, 2] > 0)
    T = T + bump[:, None] * T / np.linalg.norm(T, axis=1, keepdims=True)
    # front band (a face scan: no crown, where a cylinder grazes the surface), with a hole
    keep = (T[:, 2] > 10) & (np.abs(T[:, 1]) < 60) & ~((np.abs(T[:, 0] + 20) < 12) & (np.abs(T[:, 1]) < 12))
    PV, PF = front_patch(T, TF, keep)
    fit = local.adapt_local(V, F, local.TargetIntersector(PV, PF))
    c = fit.counts
    assert c["flipped"] == 0
    assert c["fitted"] > 0.2 * len(V) and c["missed"] > 0.3 * len(V)
    assert c["fitted"] + c["blended"] == len(V)  # every vertex is one or the other
    # fitted vertices lie on the scan surface
    assert np.percentile(fit.residual, 95) < 0.5
    # vertices over the hole were not fitted, yet follow the surrounding displacement
    hole = (np.abs(V[:, 0] + 20) < 6) & (np.abs(V[:, 1]) < 6) & (V[:, 2] > 0)
    assert hole.any() and not fit.fitted[hole].any()
    r = np.linalg.norm(fit.vertices[hole][:, [0, 2]], axis=1) / np.linalg.norm(V[hole][:, [0, 2]], axis=1)
    assert r.min() > 1.04
    # no seam: displacement varies smoothly across edges, also at the coverage border
    D = fit.vertices - V
    e = trimesh.Trimesh(V, F, process=False).edges_unique
    jump = np.linalg.norm(D[e[:, 0]] - D[e[:, 1]], axis=1)
    border = fit.fitted[e[:, 0]] != fit.fitted[e[:, 1]]
    assert jump[border].max() < 1.5, jump[border].max()


def test_far_hits_and_interior_are_not_fitted():
    V, F = ellipsoid(3)
    big = trimesh.creation.cylinder(radius=110, height=40)  # "hair" standing off the head
    big.apply_transform(trimesh.transformations.rotation_matrix(np.pi / 2, [1, 0, 0]))
    big.apply_translation((0, 40, 0))
    T, TF = ellipsoid(3, radii=(72, 92, 82))
    scene = trimesh.util.concatenate([trimesh.Trimesh(T, TF, process=False), big])
    interior = np.zeros(len(V), bool)
    interior[:20] = True
    fit = local.adapt_local(V, F, local.TargetIntersector(scene.vertices, scene.faces), interior=interior,
                            max_distance=10.0)
    assert not fit.fitted[interior].any()
    assert fit.counts["interior"] == 20
    assert fit.counts["rejected_far"] > 0
    assert fit.counts["flipped"] == 0


def test_foldover_relaxed():
    """A thin spike on the target makes radial rays converge; relaxation removes every flip."""
    V, F = ellipsoid(4)
    T, TF = ellipsoid(4)
    d = np.exp(-((T[:, 0]) ** 2 + (T[:, 1] - 0) ** 2) / 40.0) * (T[:, 2] > 0)
    T = T.copy()
    T[:, 2] += 22 * d
    T[:, 1] -= 25 * d * np.sign(T[:, 1] + 1e-9) * 0.8  # squeeze sideways: folds in the projection
    fit = local.adapt_local(V, F, local.TargetIntersector(T, TF), max_distance=60.0)
    assert fit.counts["flipped"] == 0
    assert fit.counts["flipped_before_relax"] >= fit.counts["flipped"]


def test_barycentric_roundtrip():
    rng = np.random.default_rng(0)
    tris = rng.normal(size=(50, 3, 3))
    b = rng.dirichlet([1, 1, 1], size=50)
    p = np.einsum("ij,ijk->ik", b, tris)
    np.testing.assert_allclose(local.barycentric(p, tris), b, atol=1e-9)


@pytest.mark.parametrize("seed", [0, 1])
def test_scaled_copy_recovered(seed):
    """A target that is the aligned prototype itself (any resolution-preserving copy): exact."""
    rng = np.random.default_rng(seed)
    V, F = ellipsoid(3)
    V = V + rng.normal(scale=0.5, size=V.shape)
    fit = local.adapt_local(V, F, local.TargetIntersector(V, F))
    rel = np.abs(fit.vertices - V).max() / np.ptp(V)
    assert rel < 1e-6


def test_self_occluded_vertices_are_not_fitted():
    """Vertices hidden from the cylinder by the prototype itself (an overhang) are blended."""
    V, F = ellipsoid(3)
    flap = trimesh.creation.box(extents=(30, 6, 30))
    flap.apply_translation((0, 0, 100))  # a plate in front of the face, like an overhang
    PV = np.vstack([V, flap.vertices])
    PF = np.vstack([F, flap.faces + len(V)])
    # the target: the ellipsoid pushed out by 3 mm, and the same flap
    T = np.vstack([V * (1 + 3 / np.linalg.norm(V, axis=1, keepdims=True)), flap.vertices])
    fit = local.adapt_local(PV, PF, local.TargetIntersector(T, PF))
    shadow = (np.abs(V[:, 1]) < 2) & (np.abs(np.arctan2(V[:, 0], V[:, 2])) < 0.08) & (V[:, 2] > 0)
    assert shadow.any()
    assert fit.counts["occluded"] >= shadow.sum()
    assert not fit.fitted[:len(V)][shadow].any()
    # without the test (and without the later untangling, which would catch the crossing
    # of flap and face as a last resort), the shadowed vertices would be pulled onto the flap
    naive = local.adapt_local(PV, PF, local.TargetIntersector(T, PF), occlusion_tol=None, max_distance=60,
                              untangle_iterations=0)
    assert np.abs(naive.vertices[:len(V)][shadow] - V[shadow]).max() > 10
    assert np.abs(fit.vertices[:len(V)][shadow] - V[shadow]).max() < 5


def test_rays_through_vertices_do_not_slip():
    """Rays aimed exactly at F*'s vertices hit them (Embree alone may slip through the crack)."""
    V, F = ellipsoid(3)
    tgt = local.TargetIntersector(V, F)
    o, d, ok = local.cylinder_rays(V)
    o, d, V = o[ok], d[ok], V[ok]  # the poles lie on the axis: no radial ray
    tri, loc = tgt.first_hits(o, d)
    assert (tri >= 0).all()
    front = np.einsum("ij,ij->i", tgt.normals[tri], -d) > 0
    assert np.abs(loc[front] - V[front]).max() < 1e-9


def test_self_intersecting_detects_crossing_triangles():
    V, F = ellipsoid(3)
    assert not local.self_intersecting(V, F).any()
    tri = np.array([[0, 0, 0], [10, 0, 0], [0, 10, 0.0], [2, 2, -5], [2, 2, 5], [12, 2, 0.0]])
    bad = local.self_intersecting(tri, np.array([[0, 1, 2], [3, 4, 5]]))
    assert bad.all()


def sheets(step=2.0, gap=2.0):
    """Two parallel sheets (a closed 'mouth': upper at y = +gap/2, lower at −gap/2), normals +y."""
    xs, zs = np.arange(0, 41, step), np.arange(0, 21, step)
    X, Z = np.meshgrid(xs, zs)
    nx, nz = len(xs), len(zs)
    idx = np.arange(nx * nz).reshape(nz, nx)
    a, b, c, d = idx[:-1, :-1].ravel(), idx[:-1, 1:].ravel(), idx[1:, :-1].ravel(), idx[1:, 1:].ravel()
    f = np.concatenate([np.column_stack([a, c, b]), np.column_stack([b, c, d])])
    P = np.column_stack([X.ravel() - 20, np.zeros(X.size), Z.ravel() + 60])
    up, lo = P + [0, gap / 2, 0], P - [0, gap / 2, 0]
    return np.vstack([up, lo]), np.vstack([f, f + len(P)]), len(P)


def test_untangling_frees_constraints_that_push_one_sheet_through_the_other():
    V, F, n = sheets()
    far = local.TargetIntersector(np.array([[900, 900, 900], [901, 900, 900], [900, 901, 900.0]]),
                                  np.array([[0, 1, 2]]))
    # a smooth dimple pulls the middle of the upper sheet 4 mm down, through the lower one
    r2 = (V[:n, 0] ** 2 + (V[:n, 2] - 70) ** 2)
    sel = np.flatnonzero(r2 < 8.0 ** 2)
    goals = V[sel] - [0, 4.0, 0] * np.exp(-r2[sel] / 2 / 4.0 ** 2)[:, None]
    kw = dict(axis=((0, 0, 0), (0, 0, 1.0)), anchors=(sel, goals), occlusion_tol=None)
    tangled = local.adapt_local(V, F, far, untangle_iterations=0, **kw)
    assert local.self_intersecting(tangled.vertices, F).any()
    fit = local.adapt_local(V, F, far, **kw)
    assert fit.counts["self_intersecting_before_relax"] > 0
    assert fit.counts["self_intersecting"] == 0
    assert not local.self_intersecting(fit.vertices, F).any()
    assert fit.counts["flipped"] == 0


def test_held_patches_follow_their_surroundings_by_a_translation():
    """_patch_shifts: each connected held patch gets the mean displacement of the ring around it."""
    import trimesh

    s = trimesh.creation.icosphere(3, radius=50.0)
    V, F = np.asarray(s.vertices), np.asarray(s.faces)
    a = np.linalg.norm(V - V[np.argmax(V[:, 2])], axis=1) < 8   # patch at the north pole
    b = np.linalg.norm(V - V[np.argmin(V[:, 2])], axis=1) < 8   # and one at the south pole
    disp = np.where(V[:, 2:] > 0, [1.0, 2.0, 3.0], [-4.0, 0.0, 0.5])
    disp[a | b] = 99.0  # the patches' own displacement must not count
    sh = local._patch_shifts(a | b, disp, a | b, F)
    idx = np.flatnonzero(a | b)
    np.testing.assert_allclose(sh[a[idx]], np.tile([1.0, 2.0, 3.0], (a.sum(), 1)))
    np.testing.assert_allclose(sh[b[idx]], np.tile([-4.0, 0.0, 0.5], (b.sum(), 1)))
