"""The skin's level of detail (adapt.fit.lod): the operator S, the scan's detail, seams, the rig
carried to the fine glb, the command line."""

from __future__ import annotations

import json
import sys
from pathlib import Path

import numpy as np
import pytest
import scipy.sparse as sp

sys.path.insert(0, str(Path(__file__).parent))
from test_gltf import assert_valid  # noqa: E402

from adapt.fit import lod as L  # noqa: E402
from headfit.errors import HeadfitError  # noqa: E402
from headfit.triangles import edge_faces, split_faces, unit_face_normals  # noqa: E402


@pytest.fixture(scope="module")
def proto():
    import prototype

    return prototype.load_default()


@pytest.fixture(scope="module")
def adapted(tmp_path_factory):
    """The default prototype adapted to a simulated scan of the synthetic face, at level 1, and
    its glb."""
    from adapt import testdata
    from adapt.export.gltf import write_glb
    from adapt.pipeline import adapt_target
    from adapt.points import read_points
    from adapt.scan.folder import load_scan
    from adapt.scan.meshing import build_target
    from adapt.scan.simulate import simulate_scan

    tmp = tmp_path_factory.mktemp("lod")
    fm = testdata.face_mesh()
    folder = simulate_scan(fm.vertices, fm.faces, tmp / "scan", uv=fm.uv, texture=fm.texture,
                           landmarks=fm.landmarks, pose=(6, 3, 0), seed=0)
    scan = load_scan(folder)
    target = build_target(scan)
    pts, _ = read_points(scan, target, None, False, [])
    head = adapt_target(target, pts, lod=1, texture_size=256)
    glb = tmp / "head.glb"
    write_glb(head, glb)
    return head, glb, folder


def _border_edges_by_position(vertices, faces) -> int:
    """Border edges of the mesh welded by exact position: a crack along a seam shows up as more."""
    ids = L.weld_ids(vertices)
    _, count, _ = edge_faces(ids[faces])
    return int((count == 1).sum())


def test_rows_sum_to_one_convex_and_coarse_vertices_kept(proto):
    n = len(proto.vertices)
    for level in (1, 2):
        S, fine = L.subdivision(proto.faces, n, level)
        assert S.shape == (fine.max() + 1, n) and len(fine) == 4 ** level * len(proto.faces)
        assert np.allclose(np.asarray(S.sum(1)).ravel(), 1.0, atol=1e-15, rtol=0)
        assert S.data.min() > 0
        assert (S[:n] != sp.identity(n)).nnz == 0
        # coarse face t back from the fine faces, as the module docstring says
        step = 4 ** (level - 1)
        t = np.arange(len(proto.faces))
        back = np.column_stack([fine[4 ** level * t + k * step, 0] for k in range(3)])
        assert np.array_equal(back, proto.faces)


def test_flat_patch_stays_flat_and_orientation_kept():
    g = np.stack(np.meshgrid(np.arange(6.0), np.arange(5.0)), -1).reshape(-1, 2)
    v = np.column_stack([g, np.zeros(len(g))]) @ np.array([[1, 0, 0], [0, 0.8, 0.6], [0, -0.6, 0.8]]) + [3, 1, 2]
    idx = np.arange(30).reshape(5, 6)
    a, b, c, d = idx[:-1, :-1].ravel(), idx[:-1, 1:].ravel(), idx[1:, :-1].ravel(), idx[1:, 1:].ravel()
    f = np.concatenate([np.column_stack([a, b, d]), np.column_stack([a, d, c])])
    uv = g / 5.0
    lod = L.skin_lod(v, f, uv, 2)  # the butterfly rule inside, midpoints on the border
    n = np.cross(v[1] - v[0], v[6] - v[0])
    n /= np.linalg.norm(n)
    assert np.abs((lod.vertices - v[0]) @ n).max() < 1e-12
    assert (unit_face_normals(lod.vertices, lod.faces) @ n > 0.999).all()
    assert lod.info["levels"][0]["smoothed"] > 0  # the smoothing did run


def test_linear_field_is_reproduced(proto):
    """deltas = A v + b on the coarse skin are A (S v) + b on the fine one: any field of the
    rig (morph deltas, UVs) that is affine stays affine."""
    rng = np.random.default_rng(0)
    A, b = rng.normal(size=(3, 3)), rng.normal(size=3)
    v = np.asarray(proto.vertices, float)
    lod = L.skin_lod(v, proto.faces, proto.uv, 2)
    S = lod.S
    np.testing.assert_allclose(lod.refine(v @ A.T + b), (S @ v) @ A.T + b, rtol=0, atol=1e-9)
    np.testing.assert_allclose(lod.uv, S @ np.asarray(proto.uv, float), rtol=0, atol=0)


def test_masks_by_half_rule(proto):
    lod = L.skin_lod(proto.vertices, proto.faces, proto.uv, 1, masks=proto.masks)
    n = len(proto.vertices)
    for k, m in proto.masks.items():
        assert np.array_equal(lod.masks[k][:n], m)  # the coarse vertices keep theirs
    # an edge's vertex is in exactly when both ends are (½ ties go out)
    edges, _ = split_faces(proto.faces, n)
    m = np.asarray(proto.masks["mouth_slit"], bool)
    assert np.array_equal(lod.masks["mouth_slit"][n:], m[edges[:, 0]] & m[edges[:, 1]])


def _cylinder(radius, rows=8, cols=24, height=60.0, bump=0.0):
    """An open cylinder about y with a UV seam: column ``cols`` repeats column 0's positions (bit
    for bit) with u = 1, as an atlas cut duplicates vertices. Faces wound outwards."""
    ang = 2 * np.pi * np.arange(cols) / cols
    y = np.linspace(0, height, rows + 1)
    A, Y = np.meshgrid(ang, y)
    r = radius + bump * np.sin(3 * A) * np.sin(np.pi * Y / height)
    v = np.stack([r * np.sin(A), Y, r * np.cos(A)], -1)
    v = np.concatenate([v, v[:, :1]], axis=1).reshape(-1, 3)  # the seam's copies
    U, V = np.meshgrid(np.arange(cols + 1) / cols, y / height)
    uv = np.column_stack([U.ravel(), V.ravel()])
    idx = np.arange((rows + 1) * (cols + 1)).reshape(rows + 1, cols + 1)
    a, b, c, d = idx[:-1, :-1].ravel(), idx[:-1, 1:].ravel(), idx[1:, :-1].ravel(), idx[1:, 1:].ravel()
    f = np.concatenate([np.column_stack([a, b, d]), np.column_stack([a, d, c])])
    return v, f, uv


def test_no_cracks_at_uv_seams():
    """Both sides of a seam get the same fine positions: by the midpoints, by the butterfly rule (its
    stencil reaches across the seam) and by the cast onto F* (one ray per position)."""
    from adapt.fit.intersect import TargetIntersector

    v, f, uv = _cylinder(50.0)
    coarse = _border_edges_by_position(v, f)
    assert int((edge_faces(f)[1] == 1).sum()) > coarse  # the seam is a border of the split mesh
    tv, tf, _ = _cylinder(50.0, rows=40, cols=120, bump=1.5)
    scan = TargetIntersector(tv, tf)
    for level in (1, 2):
        for hits in (None, scan):
            lod = L.skin_lod(v, f, uv, level, fitted=np.ones(len(v), bool), intersector=hits)
            assert _border_edges_by_position(lod.vertices, lod.faces) == 2 ** level * coarse
            if hits is not None:
                assert sum(c["moved_onto_scan"] for c in lod.info["levels"]) > 100
            # the seam's fine copies: same position, their own u (0 on one side, 1 on the other)
            on_seam = np.isclose(lod.vertices[:, 0], 0.0, atol=1e-9) & (lod.vertices[:, 2] > 0)
            assert set(np.round(lod.uv[on_seam, 0], 9)) == {0.0, 1.0}
            # and no fine triangle turned against its parent
            parent = np.repeat(unit_face_normals(v, f), 4 ** level, axis=0)
            assert (np.einsum("ij,ij->i", unit_face_normals(lod.vertices, lod.faces), parent) > 0).all()


def test_adapted_skin_has_no_cracks(adapted):
    head, _, _ = adapted
    lod = head.lod
    assert lod.info["levels"][0]["moved_onto_scan"] > 1000
    assert _border_edges_by_position(lod.vertices, lod.faces) == \
        2 * _border_edges_by_position(head.vertices, head.faces)


def test_adapted_level_one_adds_no_flipped_triangles(adapted):
    head, _, _ = adapted
    lod = head.lod
    parent = np.repeat(unit_face_normals(head.vertices, head.faces), 4, axis=0)
    dots = np.einsum("ij,ij->i", unit_face_normals(lod.vertices, lod.faces), parent)
    assert (dots > 0).all()
    assert np.abs(lod.offset[: len(head.vertices)]).max() == 0.0
    # the detail is the scan's: a few mm at most, never across a slit
    assert np.linalg.norm(lod.offset, axis=1).max() <= L.MAX_MOVE_MM * 1.5
    slit = head.masks["mouth_slit"]
    on_rim = np.flatnonzero(lod.masks["mouth_slit"][len(slit):]) + len(slit)
    assert len(on_rim) and np.abs(lod.offset[on_rim]).max() == 0.0


def test_fine_glb_targets_are_S_times_the_coarse_ones(adapted):
    from adapt.export import glb_read
    from adapt.export.rig_targets import rig_export

    head, glb, _ = adapted
    g, b = glb_read.read_glb(glb)
    skin = next(m for m in g["meshes"] if m["name"] == "skin")
    prim = skin["primitives"][0]
    lod = head.lod
    pos = glb_read.read_accessor(g, b, prim["attributes"]["POSITION"])
    assert len(pos) == len(lod.vertices) > 3 * len(head.vertices)
    np.testing.assert_allclose(pos, (lod.vertices * 1e-3).astype(np.float32), rtol=0, atol=0)
    rx = rig_export(head)
    targets = glb_read.morph_targets(g, b)["skin"]
    assert list(targets) == list(rx.names)
    for name in ("jaw_open_corrective", "zygomatic_major_L", "jawOpen", "mouthSmileLeft", "AU12"):
        k = rx.names.index(name)
        want = lod.refine(rx.target_deltas[k]) * 1e-3
        assert np.abs(want).max() > 1e-4, name  # a target that moves the fine skin
        np.testing.assert_allclose(targets[name], want, rtol=1e-6, atol=1e-9, err_msg=name)
    w = glb_read.read_accessor(g, b, prim["attributes"]["WEIGHTS_0"])[:, 1]
    np.testing.assert_allclose(w, lod.refine(rx.jaw_weights), rtol=0, atol=1e-7)
    extras = g["nodes"][0]["extras"]["headfit"]
    assert extras["lod"]["level"] == 1 and extras["lod"]["coarse_vertices"] == len(head.vertices)
    assert_valid(glb)


def test_a_fine_glb_reads_back_as_the_coarse_head_the_rig_is_bound_to(adapted):
    """``headfit animate`` / ``export`` rebuild the head from the glb: at a finer level they get
    the coarse skin back (its vertices first, its faces from the children's corners)."""
    from adapt.export.animate import head_from_glb

    head, glb, _ = adapted
    back = head_from_glb(glb)
    np.testing.assert_array_equal(back.faces, head.faces)
    np.testing.assert_allclose(back.vertices, head.vertices, atol=1e-3)  # float32 metres in the file
    assert back.rig is not None and back.bound_rig() is not None
    assert all(len(m) == len(head.vertices) for m in back.masks.values())


def test_level_zero_and_the_report(tmp_path, adapted):
    from adapt.pipeline import adapt_scan

    head, _, folder = adapted
    assert head.report["lod"]["vertices"] == {"coarse": len(head.vertices), "fine": len(head.lod.vertices)}
    rep = adapt_scan(folder, tmp_path / "OUT", lod=2, preview=False, texture_size=256)
    assert rep["lod"]["level"] == 2 and rep["inputs"]["lod"] == 2 and "lod" in rep["timings"]
    n2 = rep["lod"]["vertices"]["fine"]
    obj = (tmp_path / "OUT" / "head.obj").read_text()
    skin = obj.split("o skin\n")[1].split("\no ")[0]
    assert sum(1 for line in skin.splitlines() if line.startswith("v ")) == n2
    rig = json.loads((tmp_path / "OUT" / "rig.json").read_text())
    assert rig["lod"]["level"] == 2 and rig["lod"]["vertices"]["fine"] == n2
    rep0 = adapt_scan(folder, tmp_path / "OUT0", preview=False, texture_size=256)
    assert "lod" not in rep0 and rep0["inputs"]["lod"] == 0
    assert json.loads((tmp_path / "OUT0" / "report.json").read_text())["counts"] == rep0["counts"]


@pytest.mark.parametrize("bad", ["3", "x", "-1", "1.5"])
def test_cli_rejects_a_bad_level_in_one_line(tmp_path, capsys, bad, adapted):
    from adapt.cli import main

    _, _, folder = adapted
    assert main(["adapt", str(folder), "-o", str(tmp_path / "o"), "--lod", bad]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and "(--lod)" in err and repr(bad) in err
    assert not (tmp_path / "o").exists()
    assert main(["batch", str(folder.parent), "-o", str(tmp_path / "b"), "--lod", bad]) == 2
    assert len(capsys.readouterr().err.strip().splitlines()) == 1


def test_check_lod():
    assert [L.check_lod(x) for x in (0, 1, 2, "2", np.int64(1))] == [0, 1, 2, 2, 1]
    for bad in (3, 1.5, True, "two", None):
        with pytest.raises(HeadfitError):
            L.check_lod(bad)


def test_batch_passes_the_level(tmp_path):
    from batch_jobs import make_fake_scan

    from adapt.batch.runner import run_batch

    scans = tmp_path / "scans"
    make_fake_scan(scans, "a")
    out = tmp_path / "out"
    run_batch(scans, out, workers=1, job_fn="batch_jobs:fake_job", warm=False, lod=2)
    assert json.loads((out / "a" / "report.json").read_text())["options"] == {"lod": 2}
