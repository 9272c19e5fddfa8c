"""The output folder contract of ``adapt_scan`` / ``headfit adapt``."""

import json

import numpy as np
import pytest

from headfit.errors import HeadfitError

from test_pipeline import _simulated, standin  # noqa: E402  (same folder; pytest puts it on sys.path)

FILES = {"head.glb", "head.obj", "head.mtl", "head_texture.jpg", "head_normal.png", "rig.json", "landmarks3d.json",
         "report.json", "preview.png"}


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


def test_texture_png_is_the_glbs_and_obj_text_is_stable(run, tmp_path):
    # head_texture.jpg is the very JPEG the glb embeds (encoded once); the OBJ text does not
    # depend on whether its prototype-only lines came from the cache
    from adapt.export import glb_read, outputs
    from adapt.head import Head

    _, _, out, _, proto = run
    g, bin_ = glb_read.read_glb(out / "head.glb")
    skin = g["materials"][g["meshes"][0]["primitives"][0]["material"]]
    img = g["images"][g["textures"][skin["pbrMetallicRoughness"]["baseColorTexture"]["index"]]["source"]]
    bv = g["bufferViews"][img["bufferView"]]
    embedded = bytes(bin_[bv["byteOffset"]:bv["byteOffset"] + bv["byteLength"]])
    assert (out / "head_texture.jpg").read_bytes() == embedded
    head = Head.from_prototype(proto)
    outputs._TEXT.clear()
    (tmp_path / "a").mkdir()
    outputs.write_obj(head, tmp_path / "a")
    (tmp_path / "b").mkdir()
    outputs.write_obj(head, tmp_path / "b")  # from the cache
    assert (tmp_path / "a" / "head.obj").read_bytes() == (tmp_path / "b" / "head.obj").read_bytes()
    lines = (tmp_path / "b" / "head.obj").read_text().splitlines()
    f = [ln for ln in lines if ln.startswith("f ")][0].split()[1:]
    assert [int(x.split("/")[0]) for x in f] == [int(i) + 1 for i in proto.faces[0]]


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


@pytest.fixture(scope="module")
def bad_inputs(tmp_path_factory):
    """A good simulated scan plus broken variants of its landmarks, units and prototype."""
    import shutil

    from adapt.scan import rangeio

    tmp = tmp_path_factory.mktemp("bad")
    scan = _simulated(tmp, None)
    lm = json.loads((scan / "landmarks.json").read_text())
    pts = lm["points"]
    files = {}
    body = ", ".join(f'"{k}": {json.dumps(v)}' for k, v in pts.items())
    files["twice"] = '{"image": "reflectance.png", "points": {' + body + f', "hairline": {json.dumps(pts["hairline"])}' + "}}"
    up = dict(pts)
    up["upper_lip_top"], up["hairline"] = pts["hairline"], pts["upper_lip_top"]
    files["upside"] = json.dumps({"image": "reflectance.png", "points": up})
    same = dict(pts)
    same["left_eye_inner"], same["left_eye_outer"] = pts["right_eye_inner"], pts["right_eye_outer"]
    files["eyes"] = json.dumps({"image": "reflectance.png", "points": same})
    off = dict(pts)
    off["upper_lip_top"] = [1.0, 1.0]
    files["off"] = json.dumps({"image": "reflectance.png", "points": off})
    missing = {k: v for k, v in pts.items() if k != "left_eye_inner"}
    files["missing"] = json.dumps({"image": "reflectance.png", "points": missing})
    paths = {}
    for k, text in files.items():
        paths[k] = tmp / f"{k}.json"
        paths[k].write_text(text)
    metres = tmp / "metres"
    shutil.copytree(scan, metres)
    rng = next(metres.glob("range.*"))
    P, V = rangeio.read_abs(rng)
    rangeio.write_abs(rng, P / 1000.0, V)
    badproto = tmp / "proto"
    badproto.mkdir()
    (badproto / "prototype.json").write_text("{not json")
    return tmp, scan, paths, metres, badproto


@pytest.mark.parametrize("case,match", [
    ("twice", "more than once"), ("upside", "above the eyes"), ("eyes", "coincide"),
    ("off", "upper_lip_top"), ("missing", "left_eye_inner"), ("metres", "'m'"),
    ("prototype", "prototype"), ("nofolder", "not found"),
])
def test_bad_input_cli(bad_inputs, case, match, capsys):
    from adapt.cli import main

    tmp, scan, paths, metres, badproto = bad_inputs
    out = tmp / f"OUT_{case}"
    args = ["adapt", str(scan), "-o", str(out)]
    if case in paths:
        args += ["--landmarks", str(paths[case])]
    elif case == "metres":
        args[1] = str(metres)
    elif case == "prototype":
        args += ["--prototype", str(badproto)]
    elif case == "nofolder":
        args[1] = str(tmp / "nope")
    code = main(args)
    err = capsys.readouterr().err
    assert code == 2
    assert len(err.strip().splitlines()) == 1 and "Traceback" not in err
    assert match in err, err
    assert not out.exists()
    assert not [p for p in tmp.iterdir() if p.name.startswith(f".OUT_{case}")]


def test_writing_outputs_leaves_the_garbage_collector_as_it_was(run, tmp_path):
    import gc

    from adapt.head import Head
    from adapt.export.outputs import write_outputs

    from headfit.errors import HeadfitError
    from adapt.pipeline import adapt_scan

    _, scan, _, _, proto = run
    for enabled in (True, False):
        (gc.enable if enabled else gc.disable)()
        try:
            write_outputs(Head.from_prototype(proto), tmp_path / f"o{enabled}", preview=False)
            assert gc.isenabled() == enabled
            # adapt_scan pauses it for the whole call, failed calls included
            adapt_scan(scan, tmp_path / f"a{enabled}", prototype=proto, preview=False)
            assert gc.isenabled() == enabled
            with pytest.raises(HeadfitError):
                adapt_scan(tmp_path / "no such scan", tmp_path / f"b{enabled}", prototype=proto)
            assert gc.isenabled() == enabled
        finally:
            gc.enable()


def test_resized_texture_cache_follows_the_content():
    # the prototype texture's resize is kept by content: a hit is the same pixels (a fresh copy),
    # an array changed in place is resized again
    import cv2

    from adapt.export import texture

    img = np.random.default_rng(0).random((64, 48, 3)).astype(np.float32)
    a, b = texture._resized(img, (24, 32)), texture._resized(img, (24, 32))
    assert np.array_equal(a, b) and a is not b
    img[:8] = 0.25
    c = texture._resized(img, (24, 32))
    assert np.array_equal(c, cv2.resize(img, (24, 32), interpolation=cv2.INTER_AREA)) and not np.array_equal(c, a)
