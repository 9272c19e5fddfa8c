"""Clicks and the detector together (landmarks.merge, adapt.pipeline.read_points): clicked points
win, the detector supplies the rest, carried onto the clicks by a smooth 2D warp."""

from __future__ import annotations

import json
from types import SimpleNamespace

import numpy as np
import pytest

from landmarks.merge import merge_clicks_and_suggestions
from landmarks.names import IBUG68, PAPER_SIX


def _affine(points: dict, scale=1.04, shift=(5.0, -3.0), centre=(200.0, 200.0)) -> dict:
    c = np.asarray(centre)
    return {n: tuple(c + scale * (np.asarray(p, float) - c) + shift) for n, p in points.items()}


def test_clicks_win_and_the_rest_is_carried_onto_them():
    rng = np.random.default_rng(1)
    truth = {n: tuple(rng.uniform(50, 350, 2)) for n in IBUG68}
    clicked = {n: truth[n] for n in ("ibug37", "ibug40", "ibug43", "ibug46", "ibug52", "ibug09")}
    found = _affine(truth)  # the detector: every point a few pixels off, smoothly
    points, source, conf = merge_clicks_and_suggestions(clicked, found, {n: 0.5 for n in found})
    assert all(points[n] == clicked[n] and source[n] == "clicked" and conf[n] == 1.0 for n in clicked)
    others = [n for n in IBUG68 if n not in clicked]
    raw = np.mean([np.hypot(*np.subtract(found[n], truth[n])) for n in others])
    merged = np.mean([np.hypot(*np.subtract(points[n], truth[n])) for n in others])
    assert raw > 5 and merged < 0.5, (raw, merged)  # an affine offset is undone by the spline
    assert all(source[n] == "suggested" and conf[n] == 0.5 for n in others)


@pytest.mark.parametrize("n_clicks", [0, 1, 2, 3])
def test_few_clicks_still_carry_the_detector_over(n_clicks):
    truth = {"a": (10.0, 10.0), "b": (40.0, 12.0), "c": (22.0, 35.0), "d": (25.0, 20.0)}
    found = {n: (x + 3.0, y - 2.0) for n, (x, y) in truth.items()}  # a pure shift
    clicked = {n: truth[n] for n in list(truth)[:n_clicks]}
    points, source, _ = merge_clicks_and_suggestions(clicked, found)
    err = np.hypot(*np.subtract(points["d"], truth["d"]))
    assert err < 1e-9 if n_clicks else err == pytest.approx(np.hypot(3, 2))
    assert set(points) == set(truth)


def test_adapt_with_clicks_and_the_detector_merges_them(tmp_path, monkeypatch):
    """``--auto-landmarks`` beside a landmarks.json: the six as clicked, the other 68 from the
    detector carried onto them; no error, a warning that says so."""
    from adapt import pipeline, points
    from adapt.demo import make_demo_scan
    from adapt.scan.folder import load_scan
    from adapt.scan.meshing import build_target

    scan_dir = make_demo_scan(tmp_path / "scan", landmark_names=tuple(PAPER_SIX) + tuple(IBUG68))
    gt = json.loads((scan_dir / "gt.json").read_text())["pixels"]
    lm_file = scan_dir / "landmarks.json"
    everything = json.loads(lm_file.read_text())
    clicks = {n: everything["points"][n] for n in PAPER_SIX}  # a person clicked the six only
    lm_file.write_text(json.dumps({"image": everything["image"], "points": clicks}))
    found = _affine({n: gt[n] for n in list(IBUG68) + list(PAPER_SIX) if n in gt}, scale=1.03, shift=(4.0, 3.0))
    fake = SimpleNamespace(points=found, confidence={n: 0.9 for n in found}, low_confidence=[])
    monkeypatch.setattr(points.auto, "suggest", lambda image: fake)
    scan = load_scan(scan_dir)
    warnings = []
    pts, lm = pipeline.read_points(scan, build_target(scan), auto_landmarks=True, warnings=warnings)
    assert all(tuple(lm.points[n]) == tuple(clicks[n]) for n in PAPER_SIX)
    carried = [n for n in IBUG68 if n in lm.points and n in gt and n not in ("ibug37", "ibug40", "ibug43",
                                                                                  "ibug46", "ibug52")]
    raw = np.mean([np.hypot(*np.subtract(found[n], gt[n])) for n in carried])
    merged = np.mean([np.hypot(*np.subtract(lm.points[n], gt[n])) for n in carried])
    assert merged < raw / 3, (raw, merged)
    assert any("carried onto the clicks" in w for w in warnings)
    assert set(PAPER_SIX) <= set(pts) and len(pts) > 40
    rep = pipeline.adapt_scan(scan_dir, tmp_path / "out", auto_landmarks=True, preview=False)
    assert len(rep["inputs"]["landmark_names"]) > 40


def test_an_extrapolated_point_fits_no_warp():
    """A clicked hairline far above the detector's extrapolated one (a receding hairline) wins
    for the hairline but does not drag the detector's brow up with it."""
    clicked = {"a": (10.0, 50.0), "b": (30.0, 50.0), "c": (20.0, 80.0), "e": (20.0, 60.0), "hairline": (20.0, -30.0)}
    found = {"a": (10.0, 50.0), "b": (30.0, 50.0), "c": (20.0, 80.0), "e": (20.0, 60.0), "hairline": (20.0, 10.0),
             "brow": (15.0, 40.0)}
    points, source, _ = merge_clicks_and_suggestions(clicked, found)
    assert points["hairline"] == (20.0, -30.0) and source["hairline"] == "clicked"
    np.testing.assert_allclose(points["brow"], (15.0, 40.0), atol=1e-6)
    dragged, _, _ = merge_clicks_and_suggestions(clicked, found, extrapolated=())
    assert dragged["brow"][1] < 35.0  # fitted on the hairline too, the brow would move up
