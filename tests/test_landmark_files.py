"""Landmark files as people have them (issue 17): iBUG-68 only (.json, .pts), 3D files (.pp, 3D
JSON, .npy, .txt) checked on the scan, and required points over holes placed with a warning."""

from __future__ import annotations

import copy
import json

import numpy as np
import pytest

from headfit.errors import HeadfitError
from landmarks.names import IBUG68, PAPER_SIX, PAPER_SIX_IBUG, REQUIRED


@pytest.fixture(scope="module")
def demo(tmp_path_factory):
    """A simulated scan with the six and the 68 clicked, its F* and its ground truth."""
    from adapt.demo import make_demo_scan
    from adapt.scan.folder import load_scan
    from adapt.scan.meshing import build_target

    d = make_demo_scan(tmp_path_factory.mktemp("files") / "scan", landmark_names=tuple(PAPER_SIX) + IBUG68)
    scan = load_scan(d)
    gt = json.loads((d / "gt.json").read_text())
    return scan, build_target(scan), gt


def _on_scan(gt, names):
    """The ground-truth 3D points (scan frame, mm) of the points the scanner saw."""
    return {n: np.asarray(gt["points"][n], float) for n in names if gt["visible"].get(n)}


def _ibug_only_folder(tmp_path, scan):
    """A copy of the scan folder whose landmarks.json has the iBUG-68 clicks and nothing else."""
    import shutil

    d = tmp_path / "ibug_only"
    shutil.copytree(scan.folder, d)
    lm = json.loads((d / "landmarks.json").read_text())
    lm["points"] = {n: p for n, p in lm["points"].items() if n.startswith("ibug")}
    (d / "landmarks.json").write_text(json.dumps(lm))
    return d, lm


# --------------------------------------------------------------------------- iBUG-68 only (2D)
def test_ibug_only_json_adapts_with_one_warning(tmp_path, demo):
    from adapt.pipeline import adapt_scan

    scan, _, _ = demo
    d, lm = _ibug_only_folder(tmp_path, scan)
    assert not set(PAPER_SIX) & set(lm["points"])
    rep = adapt_scan(d, tmp_path / "out", preview=False)
    said = [w for w in rep["warnings"] if "taken from their iBUG-68 points" in w]
    assert len(said) == 1 and all(n in said[0] for n in REQUIRED), rep["warnings"]
    assert set(REQUIRED) <= set(rep["inputs"]["landmark_names"])
    assert "hairline" not in rep["inputs"]["landmark_names"]  # estimated, not clicked
    assert any("hairline" in w for w in rep["warnings"])


def test_pts_file_via_read_points(tmp_path, demo):
    from adapt.pipeline import read_points
    from landmarks.io import Landmarks, write_pts

    scan, target, gt = demo
    pts_file = tmp_path / "face.pts"
    write_pts(pts_file, Landmarks(points={n: tuple(gt["pixels"][n]) for n in IBUG68}))
    warnings = []
    pts, lm = read_points(scan, target, landmarks_file=pts_file, warnings=warnings)
    assert lm.image == "reflectance.png"  # the scan's reflectance, not a face.png beside the file
    assert sum("taken from their iBUG-68 points" in w for w in warnings) == 1
    for n in REQUIRED:
        np.testing.assert_allclose(pts[n], pts[PAPER_SIX_IBUG[n]])
        assert np.linalg.norm(pts[n] - np.asarray(gt["points"][PAPER_SIX_IBUG[n]])) < 2.0, n
    # the points that do not lift (the jaw line at the silhouette) do not stop the run: they are
    # left out, by name
    missing = sorted(set(IBUG68) - set(pts))
    assert len(pts) >= 60 and all(any(n in w and "left out" in w for w in warnings) for n in missing)


def test_paper_names_win_over_ibug(demo):
    from landmarks.names import required_from_ibug

    pts, taken = required_from_ibug({"ibug37": (1.0, 2.0), "right_eye_outer": (5.0, 6.0), "ibug40": (3.0, 4.0)})
    assert taken == ["right_eye_inner"] and pts["right_eye_outer"] == (5.0, 6.0)
    assert pts["right_eye_inner"] == (3.0, 4.0)


# --------------------------------------------------------------------------- 3D files
def _write(kind, path, points):
    """Write ``points`` (mm, scan frame) as a 3D landmark file of ``kind``; returns the file."""
    if kind == "pp":
        f = path / "picked.pp"
        rows = "\n".join(f'  <point x="{float(p[0])!r}" y="{float(p[1])!r}" z="{float(p[2])!r}" name="{n}" active="1"/>'
                         for n, p in points.items())
        f.write_text('<!DOCTYPE PickedPoints>\n<PickedPoints>\n <DocumentData>\n  <DataFileName name="scan.ply"/>'
                     f'\n </DocumentData>\n{rows}\n  <point x="0" y="0" z="0" name="unticked" active="0"/>\n'
                     '</PickedPoints>\n')
    elif kind == "json_cm":
        f = path / "points3d.json"
        f.write_text(json.dumps({"units": "cm", "points": {n: [c / 10.0 for c in p] for n, p in points.items()}}))
    elif kind == "npy":
        f = path / "face.npy"
        np.save(f, np.array([points[n] for n in IBUG68]))
    else:
        f = path / "face.txt"
        f.write_text("# x y z, iBUG order\n" + "\n".join(" ".join(repr(float(c)) for c in points[n])
                                                         for n in IBUG68) + "\n")
    return f


@pytest.mark.parametrize("kind", ["pp", "json_cm", "npy", "txt"])
def test_3d_files_give_the_points_written(tmp_path, demo, kind):
    from adapt.pipeline import adapt_scan, read_points

    scan, target, gt = demo
    if kind in ("pp", "json_cm"):
        written = _on_scan(gt, list(PAPER_SIX) + ["ibug34", "ibug28"])
    else:  # a whole 68-point array: the points the scanner did not see are in it too
        written = {n: np.asarray(gt["points"][n], float) for n in IBUG68}
    f = _write(kind, tmp_path, written)
    warnings = []
    pts, lm = read_points(scan, target, landmarks_file=f, warnings=warnings)
    assert "unticked" not in pts
    seen = _on_scan(gt, written)
    assert set(seen) - set(pts) == set() or kind in ("npy", "txt")
    for n in pts:
        if n in written:
            np.testing.assert_allclose(pts[n], written[n], atol=1e-6, rtol=0)
    assert set(REQUIRED) <= set(pts)
    if kind in ("npy", "txt"):
        assert any("taken from their iBUG-68 points" in w for w in warnings)
        np.testing.assert_allclose(pts["right_eye_outer"], written["ibug37"], atol=1e-6, rtol=0)
        hidden = [n for n in IBUG68 if not gt["visible"][n] and n not in pts]
        assert hidden and any("3D landmarks farther than" in w and hidden[0] in w for w in warnings)
    rep = adapt_scan(scan.folder, tmp_path / "out", landmarks_file=f, preview=False)
    assert rep["inputs"]["landmarks"] == str(f)
    assert set(REQUIRED) <= set(rep["inputs"]["landmark_names"])
    assert rep["landmark_residual_mean_mm"] < 5.0


def test_3d_point_off_the_scan(tmp_path, demo):
    """5 cm off the surface (towards the scanner): an optional point is dropped, a required one
    is an error naming it and the distance."""
    from adapt.pipeline import read_points

    scan, target, gt = demo
    pts = _on_scan(gt, PAPER_SIX)
    off = dict(pts, ibug31=np.asarray(gt["points"]["ibug31"], float) + [0.0, 0.0, 50.0])
    warnings = []
    got, _ = read_points(scan, target, landmarks_file=_write("pp", tmp_path, off), warnings=warnings)
    assert "ibug31" not in got and set(PAPER_SIX) <= set(got)
    w = [w for w in warnings if "ibug31" in w]
    assert len(w) == 1 and "left out" in w[0]
    bad = dict(pts, right_eye_inner=pts["right_eye_inner"] + [0.0, 0.0, 50.0])
    with pytest.raises(HeadfitError) as e:
        read_points(scan, target, landmarks_file=_write("json_cm", tmp_path, bad))
    msg = str(e.value)
    assert "right_eye_inner" in msg and "\n" not in msg and msg.startswith(str(tmp_path / "points3d.json"))
    d = float(msg.split(" is ")[1].split(" mm")[0])
    assert 20.0 < d <= 50.0 and "mm from the scan" in msg, msg  # (the nose is nearer than 50 mm)


@pytest.mark.parametrize("name, text, says", [
    ("a.npy", None, "shape 68x2"),
    ("a.txt", "1 2 3\n" * 67 + "1 nan 3\n", "not finite"),
    ("a.txt", "1 2 3\n" * 67 + "1 2\n", "line 68"),
    ("a.txt", "1 2 3\n" * 60, "found shape 60x3"),
    ("a.json", json.dumps({"units": "furlong", "points": {"x": [1, 2, 3]}}), "unknown units 'furlong'"),
    ("a.json", json.dumps({"units": "mm", "points": {"x": [1, 2, 3], "y": [1, 2]}}), "mixes 2D"),
    ("a.json", json.dumps({"units": "mm", "points": {"x": [1, 2, "z"]}}), "not numbers"),
    ("a.pp", "<PickedPoints><point x='1' y='2' name='a'/></PickedPoints>", "expected x, y and z"),
    ("a.pp", "<PickedPoints><point x='1' y='2' z='3' name='a'/>", "not a MeshLab picked-points file"),
    ("a.pp", "<PickedPoints><point x='1' y='2' z='3' name='a' active='0'/></PickedPoints>", "no active"),
    ("a.pp", "<PickedPoints><point x='1' y='2' z='3' name='a'/><point x='1' y='2' z='3' name='a'/>"
             "</PickedPoints>", "given twice"),
])
def test_malformed_3d_files_one_line(tmp_path, name, text, says):
    from landmarks.io import read_landmark_file

    f = tmp_path / name
    if text is None:
        np.save(f, np.zeros((68, 2)))
    else:
        f.write_text(text)
    with pytest.raises(HeadfitError) as e:
        read_landmark_file(f)
    msg = str(e.value)
    assert says in msg and "\n" not in msg and msg.startswith(str(f)), msg


def test_3d_json_refused_where_clicks_are_needed(tmp_path):
    from landmarks.io import read_landmark_file, read_landmarks

    f = tmp_path / "p.json"
    f.write_text(json.dumps({"points": {"right_eye_outer": [1.0, 2.0, 3.0]}}))
    assert read_landmark_file(f).units is None  # no units: the scan's
    with pytest.raises(HeadfitError, match="3D points"):
        read_landmarks(f)
    f.write_text(json.dumps({"image": "r.png", "points": {"right_eye_outer": [1.0, 2.0]}}))
    assert read_landmark_file(f).points == {"right_eye_outer": (1.0, 2.0)}  # 2D stays 2D


# --------------------------------------------------------------------------- required points over holes
def _punched(target, centre, radius, fill=False):
    """A copy of F* with the triangles within ``radius`` (mm, 3D) of ``centre`` cut out, or with
    their vertices marked as hole fill."""
    t = copy.copy(target)
    near = np.linalg.norm(target.vertices - centre, axis=1) < radius
    if fill:
        t.synthetic = np.asarray(target.synthetic, bool) | near
    else:
        t.faces = target.faces[~near[target.faces].any(axis=1)]
    return t


def _distance(warning):
    return float(warning.split("snapped ")[1].split(" mm")[0]) if "snapped" in warning else \
        float(warning.split("scan, ")[1].split(" mm")[0])


def test_required_eye_corner_over_a_hole_is_placed(demo):
    from adapt.pipeline import read_points

    scan, target, gt = demo
    # the hole the scanner leaves in a dark, specular eye: the outer corner at its edge, the
    # measured surface about 4 mm away (beyond the 3 mm tolerance, within three times it)
    p = np.asarray(gt["points"]["right_eye_outer"], float)
    tg = _punched(target, p, 4.5)
    warnings = []
    pts, _ = read_points(scan, tg, warnings=warnings)
    w = [w for w in warnings if w.startswith("required landmark right_eye_outer")]
    assert len(w) == 1, warnings
    assert 3.0 < _distance(w[0]) < 6.0, w
    assert 3.0 < np.linalg.norm(pts["right_eye_outer"] - p) < 7.0
    # the same point on an optional name (ibug37) over the same hole is dropped instead
    assert "ibug37" not in pts and any("ibug37" in w and "left out" in w for w in warnings)
    # a hole as wide as an eye (16 mm around the corner): the nearest measured surface beyond 9 mm
    # in the image, an error naming it
    with pytest.raises(HeadfitError) as e:
        read_points(scan, _punched(target, p, 16.0))
    assert "right_eye_outer" in str(e.value) and "for a required landmark" in str(e.value)


def test_required_eye_corner_on_a_filled_hole_is_placed_on_the_fill(demo):
    from landmarks.io import read_landmarks
    from landmarks.lift import lift_landmarks

    scan, target, gt = demo
    p = np.asarray(gt["points"]["right_eye_outer"], float)
    tg = _punched(target, p, 6.0, fill=True)
    lm = read_landmarks(scan.folder)
    for method in ("cylindrical", "texture"):
        pts, warnings = lift_landmarks(tg, lm, method=method)
        w = [w for w in warnings if w.startswith("required landmark right_eye_outer")]
        assert len(w) == 1 and "placed on the hole's fill" in w[0], warnings
        assert 3.0 < _distance(w[0]) < 7.0
        # on the fill: here the "fill" is the measured surface relabelled, so the true point
        assert np.linalg.norm(pts["right_eye_outer"] - p) < 1.5
