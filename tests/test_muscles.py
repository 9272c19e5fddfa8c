"""Waters' muscle equations (Tanguy Eqs. 1-5) against hand-computed values."""

import numpy as np
import pytest

from headfit.triangles import row_norms
from prototype import muscles as M
from prototype import surface_points as S


def test_linear_muscle_hand_values():
    # V1 at the origin, V2 on +x; Rs = 8, Rf = 12, Omega = 40 deg, elasticity 2 (absolute)
    pts = np.array([
        [8.0, 0, 0],  # D = Rs on the axis: A = 1, R = 1 -> 2 towards V1
        [4.0, 0, 0],  # D = Rs/2: R = cos(pi/4)
        [10.0, 0, 0],  # between Rs and Rf: R = cos((10-8)/4 * pi/2) = cos(pi/4)
        [8 * np.cos(np.radians(20)), 8 * np.sin(np.radians(20)), 0],  # alpha = Omega/2: A = cos(pi/4)
        [8 * np.cos(np.radians(45)), 8 * np.sin(np.radians(45)), 0],  # outside the cone
        [13.0, 0, 0],  # beyond Rf
        [0.0, 0, 0],  # the attachment itself
        [-3.0, 0, 0],  # behind the attachment
    ])
    idx, d = M.linear_field(pts, [0, 0, 0], [10, 0, 0], 40.0, 8.0, 12.0, 2.0)
    assert list(idx) == [0, 1, 2, 3]
    c = np.cos(np.pi / 4)
    np.testing.assert_allclose(d[0], [-2.0, 0, 0], atol=1e-12)
    np.testing.assert_allclose(d[1], [-2.0 * c, 0, 0], atol=1e-12)
    np.testing.assert_allclose(d[2], [-2.0 * c, 0, 0], atol=1e-12)
    # direction towards V1, magnitude 2 * A * R = 2 * cos(pi/4) * 1
    np.testing.assert_allclose(np.linalg.norm(d[3]), 2 * c, atol=1e-12)
    np.testing.assert_allclose(d[3] / np.linalg.norm(d[3]), -pts[3] / 8.0, atol=1e-12)


def test_linear_muscle_zero_at_attachment_and_rf_continuous():
    pts = np.array([[1e-6, 0, 0], [12.0 - 1e-9, 0, 0]])
    idx, d = M.linear_field(pts, [0, 0, 0], [10, 0, 0], 40.0, 8.0, 12.0, 2.0)
    assert np.abs(d).max() < 1e-6


def test_sphincter_hand_values():
    frame = np.eye(3)  # x across the mouth, y up, z forwards
    pts = np.array([
        [0.0, 0, 0],  # centre: f = 1, g = 0 -> forward 2 * 0.5 * 1 = 1
        [10.0, 0, 0],  # rho = .5: f = .5, g = (10-5)/15: inwards 2*.5/3, forwards .5
        [3.0, 0, 0],  # inside r0: only forwards, f = .85
        [0.0, 11.0, 0],  # outside the ellipse (ly = 10)
        [0.0, 0, 30.0],  # outside the depth zone
    ])
    idx, d = M.sphincter_field(pts, [0, 0, 0], frame, lx=20, ly=10, r0=5, forward=0.5, strength=2.0,
                               depth_zone=20)
    assert list(idx) == [0, 1, 2]
    np.testing.assert_allclose(d[0], [0, 0, 1.0], atol=1e-12)
    np.testing.assert_allclose(d[1], [-2 * 0.5 / 3, 0, 0.5], atol=1e-12)
    np.testing.assert_allclose(d[2], [0, 0, 2 * 0.5 * 0.85], atol=1e-12)


def test_sphincter_vertical_and_plateau_hand_values():
    """``vertical`` scales Eq. 4's y part only; ``plateau`` makes Eq. 5's profile a cosine
    ramp of f: 1 inside rho = plateau, 0 at the ellipse, half way at f = (1 - plateau) / 2."""
    frame = np.eye(3)
    pts = np.array([[0.0, 6.0, 0], [10.0, 0, 0], [0.0, 0, 0], [16.0, 0, 0]])  # rho .6, .5, 0, .8
    idx, d = M.sphincter_field(pts, [0, 0, 0], frame, lx=20, ly=10, r0=5, forward=0.5, strength=2.0,
                               depth_zone=20, vertical=0.25, plateau=0.6)
    assert list(idx) == [0, 1, 2, 3]
    # (0, 6): f = .4, g = (6-5)/15, inwards along -y, scaled by vertical; forward at the plateau
    np.testing.assert_allclose(d[0], [0, -0.25 * 2 * 0.4 / 15, 1.0], atol=1e-12)
    np.testing.assert_allclose(d[1], [-2 * 0.5 / 3, 0, 1.0], atol=1e-12)  # x untouched by vertical
    np.testing.assert_allclose(d[2], [0, 0, 1.0], atol=1e-12)
    np.testing.assert_allclose(d[3, 2], 0.5, atol=1e-12)  # f = .2 = half of 1 - plateau


def test_sphincter_rotated_frame():
    r = M.rotation_matrix(np.array([0, 1.0, 0]), 0.7)
    frame = r.T  # rows = rotated axes
    p = np.array([[10.0, 0, 0]]) @ frame
    idx, d = M.sphincter_field(p, [0, 0, 0], frame, 20, 10, 5, 0.5, 2.0, 20)
    np.testing.assert_allclose(d[0], np.array([-2 * 0.5 / 3, 0, 0.5]) @ frame, atol=1e-12)


def test_rotation_helpers():
    out = M.rotate_about_axis(np.array([[1.0, 0, 0], [2.0, 0, 1]]), np.zeros(3), np.array([0, 0, 1.0]),
                              np.array([np.pi / 2, np.pi]))
    np.testing.assert_allclose(out, [[0, 1, 0], [-2, 0, 1]], atol=1e-12)
    r = M.rotation_matrix(np.array([0, 0, 1.0]), np.pi / 2)
    np.testing.assert_allclose(r @ [1, 0, 0], [0, 1, 0], atol=1e-12)
    assert M.cosine_ramp(0.5, 0, 1) == pytest.approx(0.5)


def test_surface_points_roundtrip():
    import trimesh

    s = trimesh.creation.icosphere(3, radius=50.0)
    targets = np.array([[0, 0, 40.0], [10, 20, 30], [0, 0, 60.0]])
    pts = S.embed_points(targets, s.vertices, s.faces, scale=90.0)
    np.testing.assert_allclose(S.evaluate_points(pts, s.vertices, s.faces, 90.0), targets, atol=1e-9)
    under = S.embed_points(targets[:1], s.vertices, s.faces, depths=[0.1], scale=90.0)
    p = S.evaluate_points(under, s.vertices, s.faces, 90.0)[0]
    assert np.linalg.norm(p) == pytest.approx(50.0 - 9.0, abs=0.3)  # 9 mm under a 50 mm sphere
    assert S.SurfacePoint.from_json(pts[1].to_json()) == pts[1]


def test_row_norms_equal_numpy_norm_bit_for_bit():
    rng = np.random.default_rng(3)
    a = rng.normal(size=(5000, 3)) * rng.lognormal(size=(5000, 1))
    assert np.array_equal(row_norms(a), np.linalg.norm(a, axis=1))
    assert np.array_equal(row_norms(a, keepdims=True), np.linalg.norm(a, axis=1, keepdims=True))
    b = rng.normal(size=(7, 4))  # not (n, 3): numpy's own
    assert np.array_equal(row_norms(b), np.linalg.norm(b, axis=1))


def test_linear_squeeze_is_the_axis_spacing_lost():
    """linear_squeeze is how much of its spacing the skin on the axis loses at D = Rs: measured
    on a row of points along the axis, and past 1 the row folds (a later point overtakes)."""
    length, rs, rf = 10.0, 0.5, 1.5
    x = np.linspace(0.05, rf * length - 0.05, 4001)
    pts = np.column_stack([x, np.zeros_like(x), np.zeros_like(x)])
    for e in (0.1, 0.3, 0.5):
        idx, d = M.linear_field(pts, [0, 0, 0], [length, 0, 0], 30.0, rs * length, rf * length, e * length)
        moved = x[idx] + d[:, 0]
        spacing = np.diff(moved) / np.diff(x[idx])
        np.testing.assert_allclose(1.0 - spacing.min(), M.linear_squeeze(rs, e), rtol=2e-3)
        assert (np.diff(moved) > 0).all() == (M.linear_squeeze(rs, e) < 1.0)
