"""Smoke tests of the benchmark harness (benchmarks/): its metrics, its data loading, the
MeshMonk wrapper, and one tiny accuracy case end to end. The benchmarks themselves are scripts."""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np
import pytest

BENCH = Path(__file__).resolve().parents[1] / "benchmarks"
sys.path.insert(0, str(BENCH))

import common as C  # noqa: E402


def test_self_intersections_counts_crossings_only():
    v = np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0], [0.2, 0.2, -1], [0.3, 0.2, 1], [0.2, 0.3, 1]], float)
    f = np.array([[0, 1, 2], [3, 4, 5]])
    assert C.self_intersections(v, f) >= 1
    v[3:, 2] += 5.0  # lift the second triangle clear of the first
    assert C.self_intersections(v, f) == 0


def test_validity_flags_flips_and_degenerates():
    import trimesh

    s = trimesh.creation.icosphere(2)
    v = np.asarray(s.vertices, float)
    f = np.asarray(s.faces)
    ok = C.mesh_validity(v, f, v)
    assert ok == {"flipped": 0, "degenerate": 0, "self_intersections": 0}
    w = v.copy()
    w[0] *= -1.5  # pull one vertex through to the far side: its fan flips and crosses the sphere
    bad = C.mesh_validity(w, f, v)
    assert bad["flipped"] > 0 and bad["self_intersections"] > 0
    f2 = f.copy()
    f2[0] = [f[0, 0], f[0, 0], f[0, 1]]
    assert C.mesh_validity(v, f2)["degenerate"] == 1


def test_similarity_recovers_a_known_transform():
    rng = np.random.default_rng(0)
    p = rng.normal(size=(10, 3))
    a = np.radians(30)
    R = np.array([[np.cos(a), 0, np.sin(a)], [0, 1, 0], [-np.sin(a), 0, np.cos(a)]])
    q = 1.7 * p @ R.T + [1, 2, 3]
    m = C.similarity_from_points(p, q)
    assert np.allclose(C.apply(m, p), q, atol=1e-9)


def test_compare_fields_separates_same_and_opposite():
    sys.path.insert(0, str(BENCH))
    from bench_ict_expressions import au_key, compare_fields

    a = np.zeros((100, 3))
    a[:10, 1] = 1.0
    assert compare_fields(a, 2 * a)["cos_w"] == pytest.approx(1.0)
    assert compare_fields(a, 2 * a)["ratio"] == pytest.approx(0.5)
    assert compare_fields(a, -a)["cos_w"] == pytest.approx(-1.0)
    b = np.zeros_like(a)
    b[50:60, 1] = 1.0  # same motion at other vertices: no credit
    assert compare_fields(a, b)["cos_w"] == pytest.approx(0.0)
    assert au_key("AU01") == "AU1" and au_key("AU45") == "AU45" and au_key("jaw") is None


def test_obj_reader_keeps_vertex_order(shared_data, tmp_path):
    p = tmp_path / "q.obj"
    p.write_text("v 0 0 0\nv 1 0 0\nv 1 1 0\nv 0 1 0\nvt 0 0\nvt 1 0\nvt 1 1\nvt 0 1\n"
                 "f 1/1 2/2 3/3 4/4\n")
    m = C.read_obj(p)
    assert m.faces.tolist() == [[0, 1, 2], [0, 2, 3]]
    assert np.allclose(m.uv[2], [1, 1])
    mm = C.load_meshmonk(shared_data, n_simpop=1, demoface=False)
    T, S = mm.template, mm.simpop["SIMPOP_01"]
    assert T.vertices.shape == S.vertices.shape == (7160, 3)
    assert (T.faces == S.faces).all()


def test_ict_loads_in_mm_with_landmarks(shared_data):
    ict = C.load_ict(shared_data, expressions=False)
    assert ict.neutral.shape == (11248, 3) and ict.faces.max() < 11248
    lm = ict.landmarks(ict.neutral)
    eye = np.linalg.norm(lm["ibug37"] - lm["ibug46"])
    assert 70 < eye < 120                     # outer canthi ~ 90 mm apart: cm → mm done
    assert lm["ibug37"][0] < 0 < lm["ibug46"][0]  # subject's right is −x
    v = ict.identity(seed=3)
    assert not np.allclose(v, ict.neutral) and np.allclose(v, ict.identity(seed=3))


@pytest.mark.slow
def test_meshmonk_wrapper_template_to_simpop(shared_data):
    pytest.importorskip("meshmonk")
    mm = C.load_meshmonk(shared_data, n_simpop=1, demoface=False)
    T, S = mm.template, mm.simpop["SIMPOP_01"]
    idx = list(mm.landmarks.values())
    v0 = C.apply(C.similarity_from_points(T.vertices[idx], S.vertices[idx]), T.vertices)
    fit, dt = C.meshmonk_fit(v0, T.faces, S.vertices, S.faces)
    err = np.linalg.norm(fit - S.vertices, axis=1).mean()
    assert err < np.linalg.norm(v0 - S.vertices, axis=1).mean() / 3
    assert err < 1.0 and dt > 0


@pytest.mark.slow
def test_accuracy_harness_one_tiny_case(shared_data, tmp_path):
    pytest.importorskip("adapt.pipeline")
    pytest.importorskip("prototype.model")
    import bench_adapt_accuracy as B

    from adapt.fit.global_align import DEFAULT_METHOD

    rows = B.main(["--ict", "1", "--simpop", "0", "--no-demoface", "--no-nricp",
                   "--methods", DEFAULT_METHOD, "--sets", "six", "--out", str(tmp_path / "acc.md"),
                   "--keep", str(tmp_path / "scans")])
    by = {(r["set"].split("(")[0], r["method"]): r for r in rows}
    hf = by[("six", f"headfit:{DEFAULT_METHOD}")]
    assert "note" not in hf or not hf["note"], hf
    assert np.isfinite(hf["lm_mean"]) and hf["lm_mean"] < 20.0   # a sane fit, not a target
    assert hf["n_fitted"] > 100
    assert ("six", "meshmonk") in by and np.isfinite(by[("six", "meshmonk")]["lm_mean"])


@pytest.mark.slow
def test_ict_expression_harness_one_head(shared_data, tmp_path):
    pytest.importorskip("adapt.pipeline")
    pytest.importorskip("prototype.facs")
    import bench_ict_expressions as E

    out = tmp_path / "ict.md"
    summary = E.main(["--identities", "1", "--out", str(out)])
    by = {r["AU"]: r for r in summary}
    assert "AU27" in by and np.isfinite(by["AU27"]["cos_w"])
    # jaw opening moves the chin down in both fields: whatever the tuning, not opposite
    assert by["AU27"]["cos_global"] > 0
    assert all(-1.0 <= r["cos_w"] <= 1.0 for r in summary)
    assert "AU27" in out.read_text()
