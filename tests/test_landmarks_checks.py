"""``headfit landmarks check`` runs the checks ``headfit adapt`` runs, with messages that say what
is wrong (issue 14: swapped eye corners passed ``check`` and failed ``adapt`` with "the mouth is
above the eyes" while the mouth was below them)."""

from __future__ import annotations

import argparse
import json
import shutil

import pytest

from landmarks.checks import mirrored_message
from landmarks.io import Landmarks

# frontal clicks, y down: the subject's right eye at the image's left
GOOD = {"right_eye_outer": (148, 172), "right_eye_inner": (178, 172), "left_eye_inner": (222, 172),
        "left_eye_outer": (252, 172), "upper_lip_top": (200, 257), "hairline": (200, 87)}


def _swap(points, *pairs):
    p = dict(points)
    for a, b in pairs:
        p[a], p[b] = points[b], points[a]
    return p


OUTER = ("right_eye_outer", "left_eye_outer")
INNER = ("right_eye_inner", "left_eye_inner")


@pytest.fixture(scope="module")
def scans(tmp_path_factory):
    """A simulated scan with good clicks and variants of them (name -> scan folder)."""
    from adapt.scan.simulate import simulate_scan
    from adapt.testdata import face_mesh

    tmp = tmp_path_factory.mktemp("checks")
    fm = face_mesh(n_theta=100, n_phi=64)
    good = simulate_scan(fm.vertices, fm.faces, tmp / "good", uv=fm.uv, texture=fm.texture,
                         landmarks=fm.landmarks, seed=1, dropouts=False)
    pts = {k: tuple(v) for k, v in json.loads((good / "landmarks.json").read_text())["points"].items()}
    lip_up = dict(pts, upper_lip_top=(pts["upper_lip_top"][0], pts["hairline"][1] + 40))
    variants = {
        "outer": _swap(pts, OUTER),
        "both": _swap(pts, OUTER, INNER),
        "mouth_up": lip_up,
        "upside": dict(pts, upper_lip_top=pts["hairline"], hairline=pts["upper_lip_top"]),
    }
    out = {"good": good}
    for name, p in variants.items():
        d = tmp / name
        shutil.copytree(good, d)
        (d / "landmarks.json").write_text(json.dumps({"image": "reflectance.png", "points": p}))
        out[name] = d
    return out


def _check(capsys, scan):
    from adapt.cli import main

    code = main(["landmarks", "check", str(scan)])
    return code, capsys.readouterr().out


def test_good_file_passes(scans, capsys):
    code, out = _check(capsys, scans["good"])
    assert code == 0 and out.startswith("ok "), out
    assert "warning" not in out


def test_swapped_outer_corners_fail_check_and_name_the_pair(scans, capsys):
    code, out = _check(capsys, scans["outer"])
    assert code == 1, out
    fail = out.splitlines()[0]
    assert fail.startswith("FAIL ") and str(scans["outer"] / "landmarks.json") in fail
    assert "right_eye_outer and left_eye_outer look swapped" in fail
    assert "above the eyes" not in out  # the mouth is below them
    assert "landmarks swap" not in fail  # that would swap the inner corners too


def test_all_eye_corners_swapped_suggest_landmarks_swap(scans, capsys):
    code, out = _check(capsys, scans["both"])
    assert code == 1, out
    fail = out.splitlines()[0]
    assert "right_eye_outer/left_eye_outer and right_eye_inner/left_eye_inner look swapped" in fail
    assert f"headfit landmarks swap {scans['both'] / 'landmarks.json'}" in fail
    assert "above the eyes" not in out


@pytest.mark.parametrize("case", ["mouth_up", "upside"])
def test_mouth_above_the_eyes_said_when_true(scans, capsys, case):
    code, out = _check(capsys, scans[case])
    assert code == 1, out
    assert "upper_lip_top is above the eyes in the image" in out.splitlines()[0], out
    assert "look swapped" not in out.splitlines()[0]


def test_mirrored_message_says_only_what_the_clicks_show():
    lm = Landmarks(image="r.png", points=_swap(GOOD, OUTER))
    msg = mirrored_message(lm)
    assert "right_eye_outer and left_eye_outer look swapped" in msg and "above" not in msg
    up = dict(GOOD, upper_lip_top=(200, 120))
    msg = mirrored_message(Landmarks(image="r.png", points=up))
    assert "upper_lip_top is above the eyes" in msg and "swapped" not in msg
    # the hairline's side: a low hairline is named, a left/right swap is not (it moves neither)
    low = dict(_swap(GOOD, OUTER), hairline=(200, 300))
    msg = mirrored_message(Landmarks(image="r.png", points=low), hairline=True)
    assert "hairline is below the eyes" in msg and "swapped" not in msg and "upper_lip_top is above" not in msg
    # clicks that look right: the image itself may be mirrored; no clicks: say what the points do
    assert "mirrored" in mirrored_message(Landmarks(image="r.png", points=dict(GOOD)))
    assert "above" not in mirrored_message(Landmarks(image="r.png", points=dict(GOOD)))
    assert "left and right swapped" in mirrored_message(None)


def test_validate_points_mirror_and_hairline_side():
    """On a tiny frontal surface (normals towards the scanner, +z): the 3D checks themselves."""
    import numpy as np

    from headfit.errors import HeadfitError
    from landmarks.checks import validate_points

    class Target:  # a 200 x 200 mm plane of 10 mm squares facing +z, the scanner's side
        g = np.linspace(-100, 100, 21)
        X, Y = np.meshgrid(g, g)
        vertices = np.column_stack([X.ravel(), Y.ravel(), np.zeros(X.size)])
        i = np.arange(20 * 21).reshape(20, 21)[:, :20].ravel()  # lower-left corner of each square
        faces = np.concatenate([np.column_stack([i, i + 1, i + 22]), np.column_stack([i, i + 22, i + 21])])

    # head frame: the subject's right at -x, up +y
    p3 = {"right_eye_outer": (-45, 30, 0), "right_eye_inner": (-15, 30, 0), "left_eye_inner": (15, 30, 0),
          "left_eye_outer": (45, 30, 0), "upper_lip_top": (0, -40, 0), "hairline": (0, 90, 0)}
    validate_points(p3, Target)  # an upright face passes
    lm = Landmarks(image="r.png", points=_swap(GOOD, OUTER))
    with pytest.raises(HeadfitError, match="right_eye_outer and left_eye_outer look swapped"):
        validate_points(_swap(p3, OUTER), Target, lm=lm)
    with pytest.raises(HeadfitError, match="hairline is below the eyes"):
        validate_points(dict(p3, hairline=(0, -90, 0)), Target,
                        lm=Landmarks(image="r.png", points=dict(GOOD, hairline=(200, 300))))
    with pytest.raises(HeadfitError, match="coincide"):
        validate_points(dict(p3, left_eye_inner=(-15, 30, 0), left_eye_outer=(-45, 30, 0)), Target)


@pytest.fixture(scope="module")
def verdicts(scans, tmp_path_factory):
    """name -> (check's exit code, its first line, adapt's exit code, its stderr line)."""
    import contextlib
    import io

    from adapt.cli import main

    tmp = tmp_path_factory.mktemp("adapt")
    res = {}
    for name, scan in scans.items():
        out, err = io.StringIO(), io.StringIO()
        with contextlib.redirect_stdout(out), contextlib.redirect_stderr(err):
            code = main(["landmarks", "check", str(scan)])
            a = main(["adapt", str(scan), "-o", str(tmp / name), "--no-preview"])
        res[name] = (code, out.getvalue().splitlines()[0], a, err.getvalue().strip())
    return res


def test_check_fails_where_adapt_fails(verdicts):
    for name, (code, line, a, err) in verdicts.items():
        assert (code == 0) == (a == 0), (name, line, err)
        assert code in (0, 1) and a in (0, 2), (name, code, a)


def test_check_and_adapt_give_the_same_line(verdicts):
    for name, (code, line, a, err) in verdicts.items():
        if code:
            assert err == "headfit adapt: error: " + line[len("FAIL "):], (name, line, err)


def _actions(parser, prefix):
    for a in parser._actions:
        if isinstance(a, argparse._SubParsersAction):
            yield prefix, a
            for name, sub in a.choices.items():
                yield from _actions(sub, f"{prefix} {name}")
        elif not isinstance(a, argparse._HelpAction):
            yield prefix, a


def test_every_option_and_argument_has_help():
    from adapt.cli import build_parser

    parser = build_parser()
    sub = next(a for a in parser._actions if isinstance(a, argparse._SubParsersAction))
    missing = [f"{where}: {a.option_strings or a.metavar or a.dest}"
               for where, a in _actions(sub.choices["landmarks"], "landmarks")
               if not a.help or a.help == argparse.SUPPRESS]
    assert not missing, missing
    acts = next(a for a in sub.choices["landmarks"]._actions if isinstance(a, argparse._SubParsersAction))
    assert set(acts.choices) == {"suggest", "convert", "check", "swap"}
