"""Global adaptation: each equation of Zhang et al. section 4.2 on synthetic landmark sets."""

import numpy as np
import pytest

from adapt.fit import global_align as ga
from adapt.fit import profile
from headfit.errors import HeadfitError

# A synthetic face in the head frame, cylinder axis = y axis. Eye centres at z = 80; the upper lip
# at the same depth so that c − m is vertical (then eq 17's s_y is exact for anisotropic scales).
FACE = {
    "right_eye_outer": np.array([-45.0, 0.0, 70.0]),
    "right_eye_inner": np.array([-15.0, 0.0, 90.0]),
    "left_eye_inner": np.array([15.0, 0.0, 90.0]),
    "left_eye_outer": np.array([45.0, 0.0, 70.0]),
    "upper_lip_top": np.array([0.0, -60.0, 80.0]),
    "hairline": np.array([0.0, 70.0, 55.0]),
}


def moved(lm, M, t=(0, 0, 0)):
    return {k: M @ v + np.asarray(t, float) for k, v in lm.items()}


def random_rotation(rng):
    from scipy.spatial.transform import Rotation

    return Rotation.random(random_state=rng).as_matrix()


def test_eye_centres():
    le, re, c = ga.eye_centres(FACE)
    np.testing.assert_allclose(le, [30, 0, 80])
    np.testing.assert_allclose(re, [-30, 0, 80])
    np.testing.assert_allclose(c, [0, 0, 80])


@pytest.mark.parametrize("a", [0.4, -0.4, 1.2, -1.2, 0.0])
def test_eq8_angle_y_both_signs(a):
    # the scan is the face rotated by R_y(-a); eq 8 must find the rotation a that undoes it
    lm = moved(FACE, ga.rot_y(-a))
    le, re, _ = ga.eye_centres(lm)
    r = ga.angle_y(le, re)
    assert r == pytest.approx(a, abs=1e-9)
    v = ga.rot_y(r) @ (le - re)
    assert abs(v[2]) < 1e-9 and v[0] > 0


@pytest.mark.parametrize("b", [0.3, -0.3, 0.9, -0.9])
@pytest.mark.parametrize("a", [0.5, -0.7])
def test_eqs9_10_angle_z_both_signs(a, b):
    # scan = (R_z(b) R_y(a))^-1 face: eqs 8-10 recover a then b
    Q = np.linalg.inv(ga.rot_z(b) @ ga.rot_y(a))
    le, re, _ = ga.eye_centres(moved(FACE, Q))
    ry = ga.angle_y(le, re)
    assert abs(ga.angle_z_magnitude(le, re)) == pytest.approx(abs(b), abs=1e-9)  # eq 9
    rz = ga.angle_z(le, re, ry)  # eq 10
    assert (ry, rz) == pytest.approx((a, b), abs=1e-9)
    v = ga.rot_z(rz) @ ga.rot_y(ry) @ (le - re)
    np.testing.assert_allclose(v / np.linalg.norm(v), [1, 0, 0], atol=1e-9)


@pytest.mark.parametrize("c", [0.25, -0.25, 1.0, -1.0])
def test_eq13_angle_x_both_signs(c):
    tilted = moved(FACE, ga.rot_x(c))
    _, _, pc = ga.eye_centres(FACE)
    _, _, qc = ga.eye_centres(tilted)
    r = ga.angle_x(pc, FACE["upper_lip_top"], qc, tilted["upper_lip_top"])
    assert r == pytest.approx(c, abs=1e-9)


@pytest.mark.parametrize("seed", range(5))
def test_eqs4_7_target_transform_no_tilt(seed):
    rng = np.random.default_rng(seed)
    a, b = rng.uniform(-1.2, 1.2, 2)
    Q = np.linalg.inv(ga.rot_z(b) @ ga.rot_y(a))
    t = rng.uniform(-500, 500, 3)
    scan = moved(FACE, Q, t)
    tt = ga.target_transform(scan)
    np.testing.assert_allclose(tt.R @ Q, np.eye(3), atol=1e-9)
    np.testing.assert_allclose(tt.C0, ga.eye_centres(scan)[2], atol=1e-9)  # eq 5
    pc = ga.eye_centres(scan)[2]
    np.testing.assert_allclose(tt.T, [0, pc[1], pc[2]], atol=1e-9)  # eqs 6-7
    out = moved(scan, np.eye(3))
    out = {k: ga.apply(tt.matrix, v) for k, v in out.items()}
    np.testing.assert_allclose(ga.eye_centres(out)[2], [0, pc[1], pc[2]], atol=1e-9)
    le, re, _ = ga.eye_centres(out)
    assert abs((le - re)[1]) < 1e-9 and abs((le - re)[2]) < 1e-9  # eye line ∥ x


@pytest.mark.parametrize("seed", range(5))
def test_any_pose_levelled(seed):
    """With levelling, an arbitrary rotation of the scan is undone exactly."""
    rng = np.random.default_rng(seed + 10)
    Q = random_rotation(rng)
    scan = moved(FACE, Q, rng.uniform(-900, 900, 3))
    _, _, pc = ga.eye_centres(FACE)
    tt = ga.target_transform(scan, depth=80.0, level_to=FACE["upper_lip_top"] - pc)
    np.testing.assert_allclose(tt.R @ Q, np.eye(3), atol=1e-9)
    out = {k: ga.apply(tt.matrix, v) for k, v in scan.items()}
    for k in FACE:
        np.testing.assert_allclose(out[k], FACE[k] + [0, tt.T[1], 0], atol=1e-6)


def test_eqs16_17_scales_of_uniformly_scaled_target():
    # uniform scale k about the cylinder axis: eq 16 gives s_x = 1 (equal angles), s_y = s_z = k
    k = 1.13
    s = ga.scale_factors(FACE, moved(FACE, k * np.eye(3)), 80.0, k * 80.0)
    assert s == pytest.approx((1.0, k, k), abs=1e-9)


@pytest.mark.parametrize("tilt,scales", [(0.2, (1.08, 0.93, 0.93)), (-0.2, (0.9, 1.1, 1.1)),
                                         (0.0, (1.08, 0.93, 1.15))])
def test_eqs11_17_recover_paper_model(tilt, scales):
    """Target = S R (x − C0) + T exactly as eq 11 (paper-literal depth): S and R recovered.

    Eq 13 measures the tilt after scaling, so it is exact when S is isotropic in the y-z plane
    (or there is no tilt) — the paper's estimate is an approximation otherwise.
    """
    S = np.diag(scales)
    R = ga.rot_x(tilt)
    _, _, c = ga.eye_centres(FACE)
    T = np.array([0.0, 12.0, c[2]])  # eqs 14-15: t_z = 0 keeps the prototype's own depth
    target = {k: S @ R @ (v - c) + T for k, v in FACE.items()}
    pt = ga.prototype_transform(FACE, target)
    np.testing.assert_allclose(np.diag(pt.S), np.diag(S), atol=1e-9)
    np.testing.assert_allclose(pt.R, R, atol=1e-9)
    np.testing.assert_allclose(pt.T, T, atol=1e-9)
    for k in FACE:
        np.testing.assert_allclose(ga.apply(pt.matrix, FACE[k]), target[k], atol=1e-9)


def test_align_paper_rigid_copy_any_pose():
    """A rigidly moved copy (arbitrary pose, mm) is aligned exactly by the paper method."""
    rng = np.random.default_rng(3)
    Q = random_rotation(rng)
    t = rng.uniform(-300, 300, 3)
    verts = np.array([[-80, -120, -100], [80, 150, 100.0]])  # bounding box centred on the axis
    scan = moved(FACE, Q, t)
    al = ga.align(FACE, scan, verts, method="paper")
    for k in FACE:
        np.testing.assert_allclose(al.prototype_in_frame(FACE[k][None])[0], al.scan_in_frame(scan[k][None])[0], atol=1e-6)
    # the scan → head transform maps the scan back onto the prototype frame
    for k in FACE:
        np.testing.assert_allclose(ga.apply(al.scan_to_head, scan[k]), FACE[k], atol=1e-6)


def test_align_units():
    """A scan in metres with mm_per_unit=1000 aligns like the mm scan."""
    scan_m = {k: v / 1000.0 for k, v in FACE.items()}
    verts = np.array([[-80, -120, -100], [80, 150, 100.0]])
    al = ga.align(FACE, scan_m, verts, method="paper", mm_per_unit=1000.0)
    for k in FACE:
        np.testing.assert_allclose(ga.apply(al.scan_to_head, scan_m[k]), FACE[k], atol=1e-6)


def test_robust_similarity_rejects_outliers():
    rng = np.random.default_rng(0)
    src = rng.normal(size=(40, 3)) * 40
    Q = random_rotation(rng)
    dst = 1.2 * src @ Q.T + [5, -3, 700]
    dst[[3, 17]] += [[30, 0, 0], [0, -25, 10]]  # two wrong clicks
    s, R, t, inl = ga.robust_similarity(src, dst)
    assert s == pytest.approx(1.2, rel=1e-9)
    np.testing.assert_allclose(R, Q, atol=1e-9)
    assert not inl[3] and not inl[17] and inl.sum() == 38


@pytest.mark.parametrize("method", ["similarity", "rbf"])
def test_align_similarity_methods_recover_copy(method):
    rng = np.random.default_rng(5)
    Q = random_rotation(rng)
    verts = np.array([[-80, -120, -100], [80, 150, 100.0]])
    scan = moved({k: 0.001 * 1.1 * v for k, v in FACE.items()}, Q, [0.1, 0.2, 0.3])  # metres
    al = ga.align(FACE, scan, verts, method=method, mm_per_unit=1000.0)
    assert al.params["scale"] == pytest.approx(1.1, rel=1e-9)
    for k in FACE:
        np.testing.assert_allclose(al.prototype_in_frame(FACE[k][None])[0], al.scan_in_frame(scan[k][None])[0], atol=1e-6)


def test_rbf_warp_interpolates_and_decays():
    src = np.array([[0, 0, 0], [30, 0, 0], [0, 30, 0.0]])
    dst = src + [[1, 0, 0], [0, 2, 0], [0, 0, -1.0]]
    w = ga.fit_rbf(src, dst, sigma=20, smoothing=1e-9)
    np.testing.assert_allclose(w(src), dst, atol=1e-5)
    far = np.array([[500.0, 500, 500]])
    np.testing.assert_allclose(w(far), far, atol=1e-9)


def test_rbf_levels_interpolate_and_ring_less():
    """Moving one point 8 mm beside a fixed one 11 mm away: a single Gaussian level drags a
    point 20 mm beyond the fixed one nearly as far the other way; coarse-to-fine levels, half
    as much. Both still take the points where they should go."""
    src = np.array([[0, 0, 0], [0, -11, 0], [-30, 40, 0], [30, 40, 0], [-30, -60, 0], [30, -60, 0.0]])
    dst = src.copy()
    dst[1, 1] += 8.0
    probe = np.array([[0.0, 20.0, 0.0]])
    one = ga.fit_rbf(src, dst, 25.0, 1e-3)
    chain = ga.fit_rbf_levels(src, dst, 25.0, 1e-3)
    assert np.abs(chain(src) - dst).max() < 0.05 and np.abs(one(src) - dst).max() < 0.05
    ring_one, ring_chain = -(one(probe) - probe)[0, 1], -(chain(probe) - probe)[0, 1]
    assert ring_one > 6.0 and 0 < ring_chain < 0.5 * ring_one
    floored = ga.fit_rbf_levels(src, dst, 25.0, 1e-3, min_width=20.0)
    assert [w.sigma for w in floored.warps] == [1.5 * 25.0, 20.0]


def test_rbf_width_follows_landmark_spacing():
    p_le, p_re, _ = ga.eye_centres(FACE)
    e = float(np.linalg.norm(p_le - p_re))
    six = np.array([FACE[k] for k in sorted(FACE)])
    # the six are far apart: the widest kernel, scaled with the head
    assert ga.rbf_width(six, FACE) == pytest.approx(ga.RBF_WIDTH_RANGE[1] * e)
    assert ga.rbf_width(2 * six, FACE, scale=2.0) == pytest.approx(2 * ga.RBF_WIDTH_RANGE[1] * e)
    # a dense grid 5 mm apart: 2 × spacing = 10 mm, below the floor of 0.3 × eye distance
    g = np.stack(np.meshgrid(*[np.arange(0, 40, 5.0)] * 2), -1).reshape(-1, 2)
    dense = np.column_stack([g, np.zeros(len(g))])
    assert ga.rbf_width(dense, FACE) == pytest.approx(ga.RBF_WIDTH_RANGE[0] * e)
    # in between: proportional to the spacing
    mid = dense * (0.18 * e / 5.0)
    assert ga.rbf_width(mid, FACE) == pytest.approx(ga.RBF_SPACING * 0.18 * e)
    al = ga.align(FACE, FACE, np.array([[-80, -120, -100], [80, 150, 100.0]]), method="rbf")
    assert al.params["rbf_sigma"] == pytest.approx(ga.RBF_WIDTH_RANGE[1] * e * al.params["scale"])


def test_degenerate_landmarks():
    verts = np.array([[-80, -120, -100], [80, 150, 100.0]])
    bad = dict(FACE)
    bad["left_eye_inner"] = bad["right_eye_inner"].copy()
    bad["left_eye_outer"] = bad["right_eye_outer"].copy()
    with pytest.raises(HeadfitError, match="coincide"):
        ga.align(FACE, bad, verts, method="paper")
    upside = dict(FACE)
    upside["upper_lip_top"] = np.array([0.0, 60.0, 80.0])
    with pytest.raises(HeadfitError, match="above the eyes"):
        ga.align(FACE, upside, verts, method="paper")
    missing = {k: v for k, v in FACE.items() if k != "hairline"}
    with pytest.raises(HeadfitError, match="hairline"):
        ga.align(FACE, missing, verts, method="paper")
    with pytest.raises(HeadfitError, match="unknown method"):
        ga.align(FACE, FACE, verts, method="magic")


# ------------------------------------------------------------------ midline profile picks
D = 60.0  # eye–lip height of the synthetic profiles (mm)


def _profile(points):
    """A piecewise-linear midline profile z(y) through (y, z) knots, sampled at 0.25 mm."""
    ys = np.arange(-45.0, 35.0, 0.25)
    ky, kz = np.array(points, float).T
    return ys, np.interp(ys, ky, kz)


def test_subnasale_is_the_corner_not_the_deepest_point():
    # nose tip at y = 30, underside back to the corner at y = 18, then a concave philtrum
    # whose deepest point (y = 8) lies 10 mm below the corner, then the lip top at y = 0
    ys, z = _profile([(-45, -20), (0, 0.0), (8, -3.0), (18, -2.0), (30, 16.0), (35, 14.0)])
    tip, lip = np.array([0, 30.0, 16.0]), np.array([0, 0.0, 0.0])
    p = profile.subnasale(ys, z, tip, lip, D)
    assert abs(p[1] - 18.0) <= 0.5
    s = (ys >= 0.02 * D) & (ys <= 30 - 0.05 * D)
    assert abs(ys[s][np.argmin(z[s])] - 8.0) <= 0.5  # what the deepest-point rule picked


def _lips(slit=False):
    # lip top at 0, stomion notch at -8, the lower lip's near-vertical front from -11 down to
    # its lower border at -18, where the profile turns back sharply into the sulcus
    knots = [(-45, -8.0), (-30, -10.0), (-24, -9.0), (-18, -0.5), (-11, 0.0), (-8, -2.0), (0, 0.0),
             (10, -2.0), (35, 10.0)]
    ys, z = _profile(knots)
    if slit:  # the rays of a mouth slit reach far back into the mouth
        z[(ys > -9.0) & (ys < -7.0)] = -60.0
    return ys, z


def test_labrale_inferius_is_the_lower_lip_corner():
    ys, z = _lips()
    p = profile.labrale_inferius(ys, z, np.array([0, 0.0, 0.0]), D)
    assert abs(p[1] + 18.0) <= 1.0  # the 3 mm smoothing moves an asymmetric corner a little
    # a mouth slit seen through gives the same point
    q = profile.labrale_inferius(*_lips(slit=True), np.array([0, 0.0, 0.0]), D)
    assert abs(q[1] - p[1]) <= 0.5


def test_labrale_inferius_refuses_a_lip_without_a_corner():
    # the profile recedes steadily below the lip top: no notch, no lower lip border
    ys, z = _profile([(-45, -25.0), (0, 0.0), (35, 10.0)])
    assert profile.labrale_inferius(ys, z, np.array([0, 0.0, 0.0]), D) is None


def test_profile_points_on_the_prototype():
    import prototype

    proto = prototype.load_default()
    lm = proto.landmarks()
    pp = profile.profile_points(proto.vertices, proto.faces, lm)
    assert set(pp) == set(profile.PROFILE_POINTS)
    # the prototype's slit is bridged: the lower border lies on its lower lip, by iBUG 58
    assert np.linalg.norm(pp["profile_labrale_inferius"] - lm["ibug58"]) < 4.0
    assert np.linalg.norm(pp["profile_subnasale"] - lm["ibug34"]) < 4.0


def test_profile_points_beside_a_long_hole():
    """A long hole on the midline drops only the picks next to it or inside it."""
    import prototype

    proto = prototype.load_default()
    lm = proto.landmarks()
    V, F = np.asarray(proto.vertices), np.asarray(proto.faces)
    full = profile.profile_points(V, F, lm)
    _, _, c, m, d = profile.eyes_and_lip(lm)
    centre = V[F].mean(1)

    def holed(lo, hi):  # triangles near the midline between heights m + lo·d and m + hi·d removed
        cut = (np.abs(centre[:, 0] - c[0]) < 6.0) & (centre[:, 1] > m[1] + lo * d) & (centre[:, 1] < m[1] + hi * d)
        return profile.profile_points(V, F[~cut], lm)

    under_nose = holed(0.05, 0.25)  # the columella and the subnasale corner gone
    assert "profile_subnasale" not in under_nose
    for name in ("profile_pogonion", "profile_labrale_inferius", "profile_pronasale"):
        np.testing.assert_allclose(under_nose[name], full[name])
    over_tip = holed(0.2, 0.75)  # the nose tip gone: no tip, and nothing found from it
    assert not {"profile_pronasale", "profile_nasion", "profile_subnasale"} & set(over_tip)
    np.testing.assert_allclose(over_tip["profile_pogonion"], full["profile_pogonion"])


def _similar(lm, s, seed=3):
    R = random_rotation(np.random.default_rng(seed))
    return {k: s * R @ v + np.array([4.0, -7.0, 12.0]) for k, v in lm.items()}


@pytest.mark.parametrize("method", ["similarity", "rbf"])
def test_a_hairline_that_agrees_counts_little_and_keeps_the_scale(method):
    target = _similar(FACE, 1.08)
    al = ga.align(FACE, target, np.array(list(FACE.values())), method=method)
    assert al.params["hairline"]["used"] == "clicked"
    assert al.params["scale"] == pytest.approx(1.08, rel=1e-9)


@pytest.mark.parametrize("shift_mm", [-25.0, 30.0, 60.0])  # a fringe, a receding hairline, a bald head
def test_a_hairline_far_from_the_facial_thirds_never_rescales_the_head(shift_mm):
    """The scale stays what the eyes and the lip say, whatever the hairline click does."""
    target = dict(FACE, hairline=FACE["hairline"] + [0.0, shift_mm, -0.3 * shift_mm])
    target = _similar(target, 0.95)
    for method in ("similarity", "rbf"):
        al = ga.align(FACE, target, np.array(list(FACE.values())), method=method)
        h = al.params["hairline"]
        assert h["used"] == "estimate" and h["distance_mm"] > 20, h
        assert al.params["scale"] == pytest.approx(0.95, rel=1e-9)
        assert abs(h["scale_with_click"] / h["scale_without"] - 1) > ga.HAIRLINE_MAX_SCALE_CHANGE
        assert "hairline" not in al.inliers and "hairline" not in al.params["outliers"]


def test_a_slightly_off_hairline_moves_the_scale_by_at_most_a_few_percent():
    rng = np.random.default_rng(0)
    for _ in range(50):
        target = dict(FACE, hairline=FACE["hairline"] + rng.normal(0, 6, 3))
        al = ga.align(FACE, _similar(target, 1.0), np.array(list(FACE.values())), method="similarity")
        assert abs(al.params["scale"] - 1.0) <= ga.HAIRLINE_MAX_SCALE_CHANGE + 1e-12
