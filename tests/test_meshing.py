"""Range scan -> target mesh F* (adapt.scan.meshing)."""

from __future__ import annotations

import json

import numpy as np
import pytest
import trimesh

from adapt.scan.holes import boundary_loops, face_components
from adapt.scan.meshing import build_target, drop_small_components, sample_texture, write_target
from adapt.scan.rangeio import read_mesh, write_abs, write_image
from adapt.scan.folder import load_scan
from adapt.scan.simulate import simulate, simulate_scan
from adapt.testdata import face_mesh, height_field


@pytest.fixture(scope="module")
def face():
    return face_mesh()


@pytest.fixture(scope="module")
def frontal(tmp_path_factory, face):
    out = tmp_path_factory.mktemp("m") / "front"
    return simulate_scan(face.vertices, face.faces, out, uv=face.uv, texture=face.texture, noise=0.2, seed=11)


def _grid_scan(tmp_path, P, image=None, meta=None):
    write_abs(tmp_path / "range.abs", P)
    R, C = P.shape[:2]
    write_image(tmp_path / "reflectance.png", image if image is not None else np.full((2 * R, 2 * C, 3), 0.5, np.float32))
    if meta:
        (tmp_path / "scan.json").write_text(json.dumps(meta))
    return load_scan(tmp_path)


def test_target_mesh_is_clean_and_oriented(frontal):
    s = load_scan(frontal)
    t = build_target(s)
    r = t.report
    assert r["samples_in"] == s.valid.sum()
    assert r["vertices"] == len(t.vertices) and r["triangles"] == len(t.faces)
    assert t.faces.dtype == np.int64 and t.uv.shape == (len(t.vertices), 2)
    assert t.texture is s.reflectance and t.synthetic.shape == (len(t.vertices),)
    m = trimesh.Trimesh(t.vertices, t.faces, process=False)
    assert m.is_winding_consistent
    # normals towards the scanner at the origin
    toward = np.einsum("ij,ij->i", m.face_normals, -m.triangles_center)
    assert (toward > 0).mean() > 0.999
    # one component, no unreferenced vertices
    assert len(np.unique(t.faces)) == len(t.vertices)
    assert len(m.split(only_watertight=False)) == 1


def test_target_vertices_lie_on_the_source_within_the_noise(frontal, face):
    t = build_target(load_scan(frontal))
    M = simulate(face.vertices, face.faces, noise=0.2, seed=11).mesh_to_scan
    src = trimesh.Trimesh(face.vertices @ M[:3, :3].T + M[:3, 3], face.faces, process=False)
    _, d, _ = trimesh.proximity.closest_point(src, t.vertices)
    assert d[~t.synthetic].max() < 5 * 0.2  # measured: the noise along the ray
    assert d[t.synthetic].max() < 0.5  # filled: the fairing's error


def test_grid_and_delaunay_agree(frontal):
    s = load_scan(frontal)
    a = build_target(s, method="grid")
    b = build_target(s, method="delaunay")
    # same samples; both give lattice triangulations (diagonals may differ)
    ka = {tuple(x) for x in a.grid_index.tolist()}
    kb = {tuple(x) for x in b.grid_index.tolist()}
    assert len(ka ^ kb) < 0.01 * len(ka)
    assert abs(a.report["triangles"] - b.report["triangles"]) < 0.01 * a.report["triangles"]
    assert trimesh.Trimesh(b.vertices, b.faces, process=False).is_winding_consistent


@pytest.mark.parametrize("yaw", [30, 90])
def test_no_triangle_bridges_a_discontinuity_in_a_profile_scan(tmp_path, yaw):
    # a big nose in front of the far cheek: the classic depth jump of three-quarter/profile scans
    fm = face_mesh(texture=False, nose=2.0, n_theta=320, n_phi=200)
    kw = dict(preset="vivid700", pose=(yaw, 0, 0), noise=0.0, seed=2)
    out = simulate_scan(fm.vertices, fm.faces, tmp_path / "p", **kw)
    sim = simulate(fm.vertices, fm.faces, **kw)
    M = sim.mesh_to_scan
    src = trimesh.Trimesh(fm.vertices @ M[:3, :3].T + M[:3, 3], fm.faces, process=False)
    s = load_scan(out)

    def worst_edge_midpoint(t):
        T = t.vertices[t.faces]
        mids = np.concatenate([(T[:, 0] + T[:, 1]) / 2, (T[:, 1] + T[:, 2]) / 2, (T[:, 2] + T[:, 0]) / 2])
        return trimesh.proximity.closest_point(src, mids)[1].reshape(3, -1).max(axis=0)

    d = worst_edge_midpoint(build_target(s))
    assert d.max() < 0.5  # every edge runs along the surface
    if yaw == 30:  # the test can fail: without the discontinuity filter, triangles bridge the jump
        raw = worst_edge_midpoint(build_target(s, max_edge=1e9, max_angle=90.0, fill_holes=False))
        assert raw.max() > 5.0


def test_checkerboard_reflectance_maps_to_the_right_texture_coordinates(tmp_path):
    R, C = 20, 30
    P = height_field(R, C, spacing=2.0, amplitude=5.0)
    P[..., 2] -= 600
    # 3x3 reflectance pixels per range pixel, each block coloured by its range pixel's parity
    rr, cc = np.mgrid[0 : 3 * R, 0 : 3 * C] // 3
    img = np.where(((rr + cc) % 2 == 0)[..., None], [1.0, 1.0, 1.0], [0.0, 0.0, 0.0]).astype(np.float32)
    img[..., 1] = (cc / (C - 1)).astype(np.float32)  # green encodes the column, blue the row
    img[..., 2] = (rr / (R - 1)).astype(np.float32)
    s = _grid_scan(tmp_path, P, img)
    t = build_target(s)
    col = sample_texture(t.texture, t.uv)
    r, c = t.grid_index[:, 0], t.grid_index[:, 1]
    assert np.array_equal(col[:, 0] > 0.5, (r + c) % 2 == 0)
    np.testing.assert_allclose(col[:, 1], c / (C - 1), atol=1 / 255 + 1e-6)
    np.testing.assert_allclose(col[:, 2], r / (R - 1), atol=1 / 255 + 1e-6)
    # u = x / W with x = (c + .5) * 3, v = 1 - y / H
    np.testing.assert_allclose(t.uv[:, 0], (c + 0.5) * 3 / (3 * C))
    np.testing.assert_allclose(t.uv[:, 1], 1 - (r + 0.5) * 3 / (3 * R))


def test_mapping_from_scan_json(tmp_path):
    R, C = 10, 10
    P = height_field(R, C)
    P[..., 2] -= 600
    img = np.zeros((50, 40, 3), np.float32)
    s = _grid_scan(tmp_path, P, img, {"range_to_image": [[3.0, 0.0, 5.0], [0.0, 4.0, 2.0]]})
    t = build_target(s)
    r, c = t.grid_index[:, 0], t.grid_index[:, 1]
    np.testing.assert_allclose(t.uv[:, 0], (3 * (c + 0.5) + 5) / 40)
    np.testing.assert_allclose(t.uv[:, 1], 1 - (4 * (r + 0.5) + 2) / 50)


def test_spikes_isolated_points_and_small_components_removed(tmp_path):
    R, C = 60, 60
    P = height_field(R, C, spacing=1.0, amplitude=8.0)
    P[..., 2] -= 700
    P[30, 30, 2] += 25.0  # a spike
    P[:, 48:52] = np.nan  # a gap, and a small island beyond it
    P[:, 52:] = np.nan
    P[5:8, 54:57] = height_field(R, C, 1.0, 8.0)[5:8, 54:57] + [0, 0, -700]
    P[50, 20] = np.nan
    P[45, 10] = np.nan  # isolated valid sample surrounded by invalid ones
    P[44:47, 9:12] = np.nan
    P[45, 10] = height_field(R, C)[45, 10] + [0, 0, -700]
    s = _grid_scan(tmp_path, P)
    t = build_target(s, fill_holes=False)
    assert t.report["removed_spikes"] >= 2  # the spike and the isolated sample
    assert t.report["removed_components"] == 1
    keys = {tuple(x) for x in t.grid_index.tolist()}
    assert (30, 30) not in keys and (45, 10) not in keys and (6, 55) not in keys
    assert (30, 31) in keys


def test_smoothing_reduces_noise_and_keeps_a_step(tmp_path):
    R, C = 60, 60
    rng = np.random.default_rng(0)
    y, x = np.mgrid[0:R, 0:C].astype(float)
    z = np.where(x < 30, -700.0, -690.0)  # a 10 mm step
    P = np.stack([x, -y, z + rng.normal(0, 0.3, (R, C))], -1)
    s = _grid_scan(tmp_path, P)
    raw = build_target(s, smooth=0, max_edge=20)
    sm = build_target(s, smooth=3, max_edge=20)
    truth = lambda v: np.where(v[:, 0] < 29.5, -700.0, -690.0)  # noqa: E731
    far = lambda v: np.abs(v[:, 0] - 29.5) > 2  # noqa: E731
    e_raw = np.std((raw.vertices[:, 2] - truth(raw.vertices))[far(raw.vertices)])
    e_sm = np.std((sm.vertices[:, 2] - truth(sm.vertices))[far(sm.vertices)])
    assert e_sm < 0.6 * e_raw
    edge = np.abs(sm.vertices[:, 0] - 29.5) < 1
    assert np.abs(sm.vertices[edge, 2] - truth(sm.vertices[edge])).max() < 1.5  # the step is not blurred


def test_write_target_ply_and_obj(tmp_path, frontal):
    t = build_target(load_scan(frontal))
    write_target(t, tmp_path / "t.ply")
    write_target(t, tmp_path / "t.obj")
    assert sorted(p.name for p in tmp_path.iterdir()) == ["t.mtl", "t.obj", "t.ply", "t.png"]
    ply = read_mesh(tmp_path / "t.ply")
    np.testing.assert_allclose(ply.vertices, t.vertices, atol=1e-3)
    assert np.array_equal(ply.faces, t.faces)
    np.testing.assert_allclose(ply.uv, t.uv, atol=1e-6)
    obj = read_mesh(tmp_path / "t.obj")
    np.testing.assert_allclose(obj.vertices[obj.faces], t.vertices[t.faces], atol=1e-5)
    np.testing.assert_allclose(obj.uv[obj.faces], t.uv[t.faces], atol=1e-6)
    np.testing.assert_allclose(obj.texture, t.texture, atol=0.5 / 255 + 1e-6)
    with pytest.raises(Exception):
        write_target(t, tmp_path / "t.stl")


def test_mesh_scan_folder(tmp_path, face):
    """A textured OBJ mesh scan: cleaned, uv and texture carried, holes filled."""
    from adapt.scan.rangeio import write_mesh_obj

    V, F = face.vertices, face.faces
    c = V[F].mean(axis=1)
    keep = c[:, 2] > 20  # the front of the head, as a structured-light scanner sees it
    keep &= np.linalg.norm(c - [45, -30, 80], axis=1) > 8  # a hole in the cheek
    F2 = F[keep]
    F2 = np.vstack([F2, [[0, 0, 1]]])  # a degenerate face
    write_mesh_obj(tmp_path / "scan.obj", V, F2, uv=face.uv, texture=face.texture)
    s = load_scan(tmp_path)
    assert s.mesh is not None and s.points is None
    t = build_target(s)
    assert t.report["holes_filled"] == 1 and t.synthetic.sum() > 5
    assert t.report["removed_triangles"] >= 1
    assert trimesh.Trimesh(t.vertices, t.faces, process=False).is_winding_consistent
    # filled vertices lie near the true surface and get sensible texture coordinates
    src = trimesh.Trimesh(V, F, process=False)
    _, d, _ = trimesh.proximity.closest_point(src, t.vertices[t.synthetic])
    assert d.max() < 0.5
    assert np.all((t.uv >= 0) & (t.uv <= 1))


def test_vertex_coloured_ply_mesh_scan(tmp_path):
    from adapt.scan.rangeio import write_mesh_ply
    from adapt.testdata import sphere

    V, F = sphere(60, 3)
    F = F[V[F].mean(axis=1)[:, 2] > 0]
    col = np.where(V[:, :1] > 0, [0.9, 0.1, 0.1], [0.1, 0.1, 0.9])
    write_mesh_ply(tmp_path / "scan.ply", V, F, colors=col)
    t = build_target(load_scan(tmp_path))
    got = sample_texture(t.texture, t.uv)
    # vertex colours become a palette texture: each vertex samples its own colour
    used = np.unique(F)
    np.testing.assert_allclose(got, col[used], atol=1 / 255 + 1e-6)


def test_write_target_obj_leaves_nothing_when_a_write_fails(tmp_path, frontal, monkeypatch):
    import adapt.scan.rangeio as rio

    t = build_target(load_scan(frontal))

    def broken(path, image):
        raise OSError(28, "No space left on device")

    monkeypatch.setattr(rio, "write_image", broken)
    from headfit.errors import HeadfitError

    with pytest.raises(HeadfitError, match="No space left on device"):  # one line for the user
        write_target(t, tmp_path / "t.obj")
    assert list(tmp_path.iterdir()) == []


def test_demo_face_as_a_mesh_scan(shared_data, tmp_path):
    """The real MeshMonk DemoFace (noisy borders, pinched holes, no colour) as a mesh-scan folder."""
    import shutil

    src = shared_data / "meshmonk" / "DemoFace_10K.obj"
    if not src.is_file():
        pytest.skip(f"{src} not present")
    (tmp_path / "scan").mkdir()
    shutil.copy(src, tmp_path / "scan" / "DemoFace_10K.obj")
    s = load_scan(tmp_path / "scan")
    assert s.mesh is not None and "none" in s.meta["_texture"]
    t = build_target(s)
    m = trimesh.Trimesh(t.vertices, t.faces, process=False)
    assert m.is_winding_consistent
    e = np.sort(np.concatenate([t.faces[:, [0, 1]], t.faces[:, [1, 2]], t.faces[:, [2, 0]]]), axis=1)
    _, counts = np.unique(e, axis=0, return_counts=True)
    assert counts.max() <= 2  # filling never made an edge non-manifold
    assert t.report["holes_filled"] >= 5 and t.report["vertices"] >= 9900
    # its islands of 6, 8 and 25 triangles hang on by single vertices: dropped all the same
    assert t.report["removed_components"] == 3
    assert len(np.unique(face_components(build_target(s, fill_holes=False).faces))) == 1


def _sheet_with_islands(sizes=(5, 20)):
    """A 40 x 40 height-field sheet and, beyond its border, islands of ``sizes`` triangles that
    each share one corner vertex with it (as a range grid leaves them beside a dropout)."""
    P = height_field(40, 40, spacing=1.0, amplitude=5.0).reshape(-1, 3)
    idx = np.arange(1600).reshape(40, 40)
    a, b, c, d = idx[:-1, :-1], idx[:-1, 1:], idx[1:, :-1], idx[1:, 1:]
    F = [np.stack([a, c, d], -1).reshape(-1, 3), np.stack([a, d, b], -1).reshape(-1, 3)]
    V = [P]
    for k, size in enumerate(sizes):
        corner = idx[39, 39] if k == 0 else idx[0, 39]
        cols = (size + 1) // 2 + 1  # a strip of cells, two triangles each (the last one half)
        gx, gy = np.meshgrid(np.arange(cols) + 1.0, [0.0, 1.0] if k == 0 else [0.0, -1.0])
        pts = P[corner] + np.stack([gx.ravel(), gy.ravel() + (1.0 if k == 0 else -1.0), 0 * gx.ravel()], 1)
        n = sum(len(v) for v in V)
        ids = (n - 1 + np.arange(2 * cols)).reshape(2, cols)
        ids[0, 0] = corner  # the one vertex it shares with the sheet; its own point 0 is not used
        ia, ib, ic, idd = ids[0, :-1], ids[0, 1:], ids[1, :-1], ids[1, 1:]
        tri = np.concatenate([np.stack([ia, ic, idd], 1), np.stack([ia, idd, ib], 1)])
        F.append(tri[:size])
        V.append(pts[1:])
    return np.vstack(V), np.vstack(F).astype(np.int64)


def test_islands_that_touch_the_surface_at_one_vertex_are_dropped():
    V, F = _sheet_with_islands((5, 20))
    lab = face_components(F)
    assert sorted(np.bincount(lab)) == [5, 20, 39 * 39 * 2]
    kept, removed = drop_small_components(F, 0.01, 200)
    assert removed == 2 and len(kept) == 39 * 39 * 2
    # a fraction of the largest component alone drops them too; min_triangles alone as well
    assert drop_small_components(F, 0.01, 0)[1] == 2 and drop_small_components(F, 0.0, 200)[1] == 2
    assert drop_small_components(F, 0.0, 0)[1] == 0


def test_mesh_scan_islands_are_dropped(tmp_path):
    from adapt.scan.rangeio import write_mesh_obj

    V, F = _sheet_with_islands((5, 20))
    write_mesh_obj(tmp_path / "scan.obj", V, F, uv=np.clip(V[:, :2] / 60 + 0.5, 0, 1))
    t = build_target(load_scan(tmp_path))
    assert t.report["removed_components"] == 2 and t.report["removed_component_triangles"] == 25
    assert len(t.vertices) == 1600 and len(np.unique(face_components(t.faces))) == 1
