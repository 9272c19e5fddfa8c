"""The output folder contract of ``adapt_scan`` / ``headfit adapt``."""

import json

import numpy as np
import pytest

from adapt.errors import HeadfitError

from test_pipeline import _simulated, standin  # noqa: E402  (same folder; pytest puts it on sys.path)

FILES = {"head.glb", "head.obj", "head.mtl", "head_texture.png", "rig.json", "landmarks3d.json", "report.json",
         "preview.png"}


@pytest.fixture(scope="module")
def run(tmp_path_factory):
    from adapt.pipeline import adapt_scan

    tmp = tmp_path_factory.mktemp("out")
    proto = standin()[0]
    scan = _simulated(tmp, proto)
    rep = adapt_scan(scan, tmp / "OUT", prototype=proto)
    return tmp, scan, tmp / "OUT", rep, proto


def test_files_present(run):
    _, _, out, rep, _ = run
    assert FILES <= {p.name for p in out.iterdir()}
    assert not [p for p in out.parent.iterdir() if p.name.startswith(".OUT")]  # no temp folders left
    assert set(rep["files"]) == FILES


def test_report_keys(run):
    _, _, out, rep, _ = run
    r = json.loads((out / "report.json").read_text())
    for k in ("inputs", "timings", "landmark_residuals_mm", "fit_residual_mm", "counts", "scan_to_head",
              "method", "warnings"):
        assert k in r, k
    t = r["timings"]
    for k in ("load", "mesh", "landmarks", "global", "local", "rig", "texture", "total"):
        assert k in t and t[k] >= 0
    parts = sum(v for k, v in t.items() if k != "total")
    assert parts <= t["total"] * 1.01
    assert np.asarray(r["scan_to_head"]).shape == (4, 4)
    assert r["method"] == r["inputs"]["method"]
    for k in ("fitted", "blended", "relaxed", "flipped"):
        assert isinstance(r["counts"][k], int)


def test_landmarks3d_in_scan_frame(run):
    _, scan, out, _, proto = run
    d = json.loads((out / "landmarks3d.json").read_text())
    assert d["units"] == "mm" and d["frame"] == "scan"
    assert set(d["points"]) == set(proto.landmarks())
    gt = json.loads((scan / "gt.json").read_text())
    gpts = gt.get("points") or gt.get("landmarks")
    errs = [np.linalg.norm(np.array(d["points"][n]) - np.array(gpts[n])) for n in gpts if n in d["points"]]
    assert len(errs) >= 5
    assert np.mean(errs) < 4.0, errs  # they overlay the scan, not the head frame (which is ~1 m away)


def test_obj_and_glb_readable(run):
    import trimesh

    _, _, out, _, proto = run
    scene = trimesh.load(out / "head.obj", process=False)
    geoms = scene.geometry if hasattr(scene, "geometry") else {"skin": scene}
    assert sum(len(g.vertices) for g in geoms.values()) >= len(proto.vertices)
    g = trimesh.load(out / "head.glb", process=False)
    v = np.concatenate([m.vertices for m in g.geometry.values()])
    assert 0.05 < np.ptp(v, axis=0).max() < 0.5  # metres


def test_bad_input_leaves_no_output(tmp_path):
    from adapt.pipeline import adapt_scan

    proto = standin()[0]
    scan = _simulated(tmp_path, proto)
    lm = json.loads((scan / "landmarks.json").read_text())
    del lm["points"]["left_eye_inner"]
    bad = tmp_path / "bad.json"
    bad.write_text(json.dumps(lm))
    with pytest.raises(HeadfitError, match="left_eye_inner"):
        adapt_scan(scan, tmp_path / "OUT", prototype=proto, landmarks_file=bad)
    assert not (tmp_path / "OUT").exists()
    assert not [p for p in tmp_path.iterdir() if p.name.startswith(".OUT")]
    # metres declared as mm
    sj = json.loads((scan / "scan.json").read_text())
    assert sj["units"] == "mm"
    with pytest.raises(HeadfitError):
        adapt_scan(tmp_path / "nope", tmp_path / "OUT", prototype=proto)
    assert not (tmp_path / "OUT").exists()
