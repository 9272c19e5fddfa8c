"""Automatic hole filling (adapt.scan.holes) on range grids and mesh scans."""

from __future__ import annotations

import numpy as np
import pytest
import trimesh

from adapt.scan.holes import boundary_loops, fill_grid_holes, fill_interior_holes, fill_mesh_holes
from adapt.scan.meshing import build_target
from adapt.scan.folder import load_scan
from adapt.scan.simulate import simulate, simulate_scan
from adapt.testdata import face_mesh, sphere


def _punch(scan, centres, radius):
    """Invalidate discs of range pixels (in place); returns the punched mask."""
    R, C = scan.valid.shape
    rr, cc = np.mgrid[0:R, 0:C]
    hole = np.zeros((R, C), bool)
    for r0, c0 in centres:
        hole |= (rr - r0) ** 2 + (cc - c0) ** 2 <= radius**2
    hole &= scan.valid
    scan.valid = scan.valid & ~hole
    scan.points = scan.points.copy()
    scan.points[hole] = np.nan
    return hole


def _scan_frame_mesh(V, F, **kw):
    M = simulate(V, F, **kw).mesh_to_scan
    return trimesh.Trimesh(V @ M[:3, :3].T + M[:3, 3], F, process=False), M


@pytest.mark.parametrize("noise", [0.0, 0.2])
def test_filled_hole_on_a_sphere_is_within_half_a_millimetre(tmp_path, noise):
    V, F = sphere(80, 6)
    kw = dict(noise=noise, seed=1, dropouts=False)
    out = simulate_scan(V, F, tmp_path / "s", **kw)
    M = simulate(V, F, **kw).mesh_to_scan
    s = load_scan(out)
    hole = _punch(s, [(100, 100), (70, 130)], 9)  # two ~14 mm wide holes
    t = build_target(s)
    assert t.report["holes_filled"] == 2
    assert t.synthetic.sum() == hole.sum()
    r = np.linalg.norm(t.vertices[t.synthetic] - M[:3, 3], axis=1)
    assert np.abs(r - 80).max() <= 0.5
    # the patch meets the surface smoothly: no crease, compare with a flat (harmonic) lid
    assert np.abs(r - 80).mean() < 0.25


def test_filled_holes_on_a_face_are_within_half_a_millimetre(tmp_path):
    fm = face_mesh(texture=False)
    kw = dict(noise=0.0, seed=1, dropouts=False)
    out = simulate_scan(fm.vertices, fm.faces, tmp_path / "f", **kw)
    src, _ = _scan_frame_mesh(fm.vertices, fm.faces, **kw)
    s = load_scan(out)
    sim = simulate(fm.vertices, fm.faces, landmarks=fm.landmarks, **kw)
    # holes where scanners lose a face: an eye, beside the nose, on the cheek
    pix = {k: (v[1] / 2, v[0] / 2) for k, v in sim.landmarks_2d.items()}  # reflectance px -> range (r, c)
    eye = np.mean([pix["right_eye_outer"], pix["right_eye_inner"]], axis=0)
    cheek = (pix["left_eye_outer"][0] + 25, pix["left_eye_outer"][1] - 5)
    # an iris-sized (12 mm) hole over the eye and an 18 mm one on the cheek; a larger hole
    # over this face's eye socket (a 7 mm dip, no eyeball) cannot be recovered by any fairing
    hole = _punch(s, [eye], 4) | _punch(s, [cheek], 6)
    t = build_target(s)
    assert t.report["holes_filled"] >= 2 and t.synthetic.sum() == hole.sum()
    _, d, _ = trimesh.proximity.closest_point(src, t.vertices[t.synthetic])
    assert d.max() <= 0.5


def test_outer_border_stays_open_and_big_holes_are_left(tmp_path):
    V, F = sphere(80, 5)
    out = simulate_scan(V, F, tmp_path / "s", noise=0.0, dropouts=False)
    s = load_scan(out)
    _punch(s, [(100, 100)], 36)  # ~66 mm wide (~3300 mm²): larger than max_hole_area and max_fill_diameter
    _punch(s, [(40, 100)], 4)
    t = build_target(s, max_hole_area=2500)
    assert t.report["holes_filled"] == 1 and t.report["holes_left_open"] == 1
    loops = boundary_loops(t.faces)
    assert len(loops) == 2  # the outer border and the big hole
    # the outer border of the silhouette is not closed over the background
    assert not trimesh.Trimesh(t.vertices, t.faces, process=False).is_watertight


def test_fill_grid_holes_exact_for_a_plane_and_a_quadratic():
    R, C = 40, 50
    y, x = np.mgrid[0:R, 0:C].astype(float)
    for z in (0.3 * x - 0.2 * y + 5, 0.01 * (x - 25) ** 2 + 0.02 * (y - 20) ** 2):
        P = np.stack([x, y, z], -1)
        valid = np.ones((R, C), bool)
        valid[15:25, 20:32] = False
        valid[0, 0] = False  # touches the border: not a hole
        Q = P.copy()
        Q[~valid] = np.nan
        filled, labels, rep = fill_grid_holes(Q, valid, max_samples=500)
        assert rep.count == 1 and rep.largest == 120 and labels[0, 0] == 0
        # biharmonic fill reproduces planes exactly and quadratics closely
        np.testing.assert_allclose(filled[15:25, 20:32], P[15:25, 20:32], atol=0.05)
        assert np.isnan(filled[0, 0]).all()


def test_fill_mesh_holes_on_a_sphere():
    V, F = sphere(80, 5)
    c = V[F].mean(axis=1)
    cut = (np.linalg.norm(c - [0, 0, 80], axis=1) < 15) | (np.linalg.norm(c - [40, 40, 56], axis=1) < 9) | (c[:, 2] < -20)
    F2 = F[~cut]
    used = np.unique(F2)
    remap = np.full(len(V), -1)
    remap[used] = np.arange(len(used))
    V2, F2 = V[used], remap[F2]
    assert len(boundary_loops(F2)) == 3
    uv = V2[:, :2] / 200 + 0.5
    V3, F3, uv3, syn, rep = fill_mesh_holes(V2, F2, max_perimeter=200.0, uv=uv)
    assert rep.count == 2 and syn.sum() > 20
    m = trimesh.Trimesh(V3, F3, process=False)
    assert m.is_winding_consistent
    assert len(boundary_loops(F3)) == 1  # only the outer border is left
    assert np.abs(np.linalg.norm(V3[syn], axis=1) - 80).max() < 0.5
    # outward normals on the patches too
    assert (np.einsum("ij,ij->i", m.face_normals, m.triangles_center) > 0).all()
    np.testing.assert_allclose(uv3[syn], V3[syn, :2] / 200 + 0.5, atol=0.003)
    # a perimeter limit below the holes' sizes fills nothing
    *_, rep2 = fill_mesh_holes(V2, F2, max_perimeter=10.0)
    assert rep2.count == 0 and rep2.skipped == 2


def _sphere_with_holes(centres_radii, below=-20.0):
    """A sphere mesh (r = 80) cut open below ``z = below`` (its outer border) and at discs."""
    V, F = sphere(80, 5)
    c = V[F].mean(axis=1)
    cut = c[:, 2] < below
    for centre, r in centres_radii:
        cut |= np.linalg.norm(c - centre, axis=1) < r
    F2 = F[~cut]
    used = np.unique(F2)
    remap = np.full(len(V), -1)
    remap[used] = np.arange(len(used))
    return V[used], remap[F2]


def test_fill_interior_holes_closes_all_but_the_outer_border():
    V, F = _sphere_with_holes([([0, 0, 80], 10), ([40, 40, 56], 18)])
    assert len(boundary_loops(F)) == 3
    uv = V[:, :2] / 200 + 0.5
    V2, F2, uv2, syn, rep = fill_interior_holes(V, F, max_diameter=60.0, uv=uv)
    assert rep.count == 2 and rep.skipped == 0
    assert len(boundary_loops(F2)) == 1  # the border below is not closed
    assert not syn[: len(V)].any() and syn[len(V):].all() and syn.sum() > 50
    np.testing.assert_array_equal(V2[: len(V)], V)  # measured vertices untouched
    m = trimesh.Trimesh(V2, F2, process=False)
    assert m.is_winding_consistent
    assert (np.einsum("ij,ij->i", m.face_normals, m.triangles_center) > 0).all()
    assert np.abs(np.linalg.norm(V2[syn], axis=1) - 80).max() < 0.3  # faired onto the sphere
    np.testing.assert_allclose(uv2[syn], V2[syn, :2] / 200 + 0.5, atol=0.003)
    e = np.sort(np.concatenate([F2[:, [0, 1]], F2[:, [1, 2]], F2[:, [2, 0]]]), axis=1)
    assert np.unique(e, axis=0, return_counts=True)[1].max() <= 2
    # the diameter limit and the acceptance test leave holes open
    *_, rep2 = fill_interior_holes(V, F, max_diameter=25.0)
    assert rep2.count == 1 and rep2.skipped == 1
    V3, F3, _, syn3, rep3 = fill_interior_holes(V, F, max_diameter=60.0, accept=lambda P, T, n: False)
    assert rep3.count == 0 and rep3.skipped == 2 and len(F3) == len(F) and not syn3.any()


def test_dense_and_sparse_fairing_agree(monkeypatch):
    """Small patches are faired with dense algebra, large ones sparse: the same patches."""
    import adapt.scan.holes as H

    V, F = _sphere_with_holes([([0, 0, 80], 10), ([40, 40, 56], 18)])
    uv = V[:, :2] / 200 + 0.5
    dense = fill_interior_holes(V, F, max_diameter=60.0, uv=uv)
    monkeypatch.setattr(H, "DENSE_MAX", 0)
    sparse = fill_interior_holes(V, F, max_diameter=60.0, uv=uv)
    np.testing.assert_array_equal(dense[1], sparse[1])
    np.testing.assert_allclose(dense[0], sparse[0], atol=1e-9)
    np.testing.assert_allclose(dense[2], sparse[2], atol=1e-12)
    assert dense[3].sum() > 50


def test_a_hole_beside_the_nose_the_grid_fill_undoes_is_filled_in_3d(tmp_path):
    """A 30 mm dropout on the side of the nose facing a scanner turned 20 degrees: the grid fill's
    patch is steep there and is put back, the 3D fill closes the hole on the skin."""
    fm = face_mesh(texture=False, nose=1.5)
    kw = dict(noise=0.0, seed=1, dropouts=False, pose=(20, 0, 0))
    out = simulate_scan(fm.vertices, fm.faces, tmp_path / "f", **kw)
    src, _ = _scan_frame_mesh(fm.vertices, fm.faces, **kw)
    sim = simulate(fm.vertices, fm.faces, landmarks=fm.landmarks, **kw)
    s = load_scan(out)
    base = build_target(s)
    r0, c0 = sim.landmarks_2d["nose_tip"][1] / 2, sim.landmarks_2d["nose_tip"][0] / 2  # reflectance px -> range
    spacing = base.report["spacing"]
    hole = _punch(s, [(r0, c0 - 16 / spacing)], 15 / spacing)
    assert hole.sum() > 250
    grid_only = build_target(s, max_fill_diameter=0.0)
    big = lambda t: sum(len(lp) > 20 for lp in boundary_loops(t.faces))  # noqa: E731
    assert big(grid_only) == big(base) + 1  # the grid fill left it open
    t = build_target(s)
    assert t.report["holes_filled_3d"] >= 1
    # the hole is closed; what is left is what the unpunched scan has: its outer border and the
    # cheek the nose hides (a depth jump, not skin the scanner missed)
    assert len(boundary_loops(t.faces)) == len(boundary_loops(base.faces))
    new = t.grid_index[:, 0] < 0
    assert new.sum() > 100 and t.synthetic[new].all()
    _, d, _ = trimesh.proximity.closest_point(src, t.vertices[new])
    assert d.max() < 1.0 and d.mean() < 0.4
    assert np.all((t.uv[new] >= 0) & (t.uv[new] <= 1))
