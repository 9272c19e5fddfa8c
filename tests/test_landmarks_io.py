"""landmarks.json and iBUG .pts files, and the image-level checks."""

import json

import numpy as np
import pytest

from headfit.errors import HeadfitError
from landmarks.checks import check_landmarks, check_left_right, swap_left_right
from landmarks.io import Landmarks, read_landmarks, read_pts, write_landmarks, write_pts
from landmarks.names import IBUG68, IBUG_MIRROR, PAPER_SIX

SIX = {"right_eye_outer": [100.25, 200.5], "right_eye_inner": [150, 201], "left_eye_inner": [210, 202],
       "left_eye_outer": [260, 203], "upper_lip_top": [180, 300], "hairline": [181, 40]}


def test_roundtrip_exact_format(tmp_path):
    p = tmp_path / "landmarks.json"
    write_landmarks(p, Landmarks(image="reflectance.png", points={k: tuple(v) for k, v in SIX.items()}))
    obj = json.loads(p.read_text())
    assert list(obj) == ["image", "points"]
    assert obj["image"] == "reflectance.png"
    assert obj["points"]["right_eye_outer"] == [100.25, 200.5]
    lm = read_landmarks(p)
    assert lm.points["right_eye_outer"] == (100.25, 200.5) and lm.path == p
    assert set(lm.points) == set(PAPER_SIX)


def test_unknown_keys_kept_on_rewrite(tmp_path):
    p = tmp_path / "landmarks.json"
    p.write_text(json.dumps({"image": "r.png", "points": SIX, "operator": "ab", "seconds": {"a": 1}}))
    lm = read_landmarks(tmp_path)  # a folder means its landmarks.json
    assert lm.extra == {"operator": "ab", "seconds": {"a": 1}}
    lm.points["hairline"] = (1.0, 2.0)
    write_landmarks(p, lm)
    obj = json.loads(p.read_text())
    assert obj["operator"] == "ab" and obj["seconds"] == {"a": 1} and obj["points"]["hairline"] == [1.0, 2.0]
    # keys another tool added to the file after we read it survive too
    obj["reviewer"] = "cd"
    p.write_text(json.dumps(obj))
    write_landmarks(p, lm)
    assert json.loads(p.read_text())["reviewer"] == "cd"
    assert not [f for f in tmp_path.iterdir() if f.name.startswith(".")]  # no temp files left


@pytest.mark.parametrize("text,needle", [
    ("{", "invalid JSON"),
    ("[]", "expected a JSON object"),
    ('{"image": "r.png", "points": {"a": [1]}}', "expected [x, y]"),
    ('{"image": "r.png", "points": {"a": ["x", 2]}}', "not numbers"),
    ('{"image": "r.png", "points": {"a": [NaN, 2]}}', "not finite"),
    ('{"image": "../r.png", "points": {}}', "inside the scan folder"),
    ('{"image": "r.png", "points": []}', "'points' must be"),
])
def test_bad_files(tmp_path, text, needle):
    p = tmp_path / "landmarks.json"
    p.write_text(text)
    with pytest.raises(HeadfitError) as e:
        read_landmarks(p)
    assert needle in str(e.value) and str(p) in str(e.value) and "\n" not in str(e.value)


def test_missing_file(tmp_path):
    with pytest.raises(HeadfitError, match="not found"):
        read_landmarks(tmp_path / "nope.json")


def test_pts_convention_and_roundtrip(tmp_path):
    p = tmp_path / "face.pts"
    rows = "\n".join(f"{1.0 + i} {2.0 + 2 * i}" for i in range(68))
    p.write_text(f"version: 1\nn_points:  68\n{{\n{rows}\n}}\n")
    (tmp_path / "face.jpg").write_bytes(b"")
    lm = read_pts(p)
    assert lm.image == "face.jpg"
    assert list(lm.points) == list(IBUG68)
    # 1-based pixel centres -> our corner-origin pixels: 1.0 -> 0.5
    assert lm.points["ibug01"] == (0.5, 1.5)
    assert lm.points["ibug68"] == (67.5, 135.5)
    q = tmp_path / "back.pts"
    write_pts(q, lm)
    assert read_pts(q).points == lm.points


@pytest.mark.parametrize("body,needle", [
    ("version: 1\nn_points: 68\n{\n1 2\n", "truncated"),
    ("version: 1\nn_points: 3\n{\n1 2\n3 4\n}\n", "n_points says 3"),
    ("version: 1\nn_points: 2\n{\n1 2\n3 4\n}\n", "expected 68 points"),
    ("version: 1\n{\n1 2 3\n}\n", "expected 'x y'"),
    ("version: 1\n{\n1e9.5 2\n}\n", "expected 'x y'"),
    ("version: 1\n{\n1e999 2\n}\n", "expected 'x y'"),
])
def test_bad_pts(tmp_path, body, needle):
    p = tmp_path / "x.pts"
    p.write_text(body)
    with pytest.raises(HeadfitError, match=needle):
        read_pts(p)


def test_shared_photos_pts(shared_data):
    import cv2

    for stem, ext in (("takeo", ".ppm"), ("breakingbad", ".jpg")):
        lm = read_pts(shared_data / "photos" / f"{stem}.pts")
        assert lm.image == stem + ext
        img = cv2.imread(str(shared_data / "photos" / lm.image))
        h, w = img.shape[:2]
        xy = np.array(list(lm.points.values()))
        assert (xy >= 0).all() and (xy[:, 0] <= w).all() and (xy[:, 1] <= h).all()
        # subject's right eye outer corner (37) is on the image's left of the left one (46)
        assert lm.points["ibug37"][0] < lm.points["ibug46"][0]
        assert check_left_right(lm) == []


def _lm(points):
    return Landmarks(image="r.png", points={k: tuple(v) for k, v in points.items()})


def test_checks_required_and_outside():
    lm = _lm({k: v for k, v in SIX.items() if k != "hairline"})
    with pytest.raises(HeadfitError, match="required landmark hairline is missing"):
        check_landmarks(lm, 400, 400, required=PAPER_SIX)
    lm = _lm({**SIX, "hairline": [181, -3]})
    with pytest.raises(HeadfitError, match=r"landmark hairline at \(181, -3\) is outside the 400x400 image"):
        check_landmarks(lm, 400, 400, required=PAPER_SIX)
    # the far image border is inside (pixel convention: [0, W] x [0, H])
    assert check_landmarks(_lm({**SIX, "hairline": [400, 400]}), 400, 400) == []


def test_left_right_swap_warning_and_fix():
    swapped = dict(SIX)
    swapped["right_eye_outer"], swapped["left_eye_outer"] = SIX["left_eye_outer"], SIX["right_eye_outer"]
    swapped["right_eye_inner"], swapped["left_eye_inner"] = SIX["left_eye_inner"], SIX["right_eye_inner"]
    w = check_left_right(_lm(swapped))
    assert len(w) == 1 and "swapped" in w[0] and "Fix" in w[0]
    fixed = swap_left_right(_lm(swapped))
    assert check_left_right(fixed) == []
    assert fixed.points["right_eye_outer"] == tuple(SIX["right_eye_outer"])
    # inner/outer mix-up on one eye is reported separately
    bad = dict(SIX)
    bad["right_eye_outer"], bad["right_eye_inner"] = SIX["right_eye_inner"], SIX["right_eye_outer"]
    assert "inner and outer" in check_left_right(_lm(bad))[0]


def test_ibug_mirror_is_an_involution():
    for a, b in IBUG_MIRROR.items():
        assert IBUG_MIRROR[b] == a and a != b
    assert "ibug34" not in IBUG_MIRROR and IBUG_MIRROR["ibug37"] == "ibug46"


# ------------------------------------------------------------------ headfit landmarks CLI


def test_cli_convert_and_swap(tmp_path, capsys):
    from adapt.cli import main

    p = tmp_path / "face.pts"
    p.write_text("version: 1\nn_points: 68\n{\n" + "\n".join(f"{10 + i} {20 + i}" for i in range(68)) + "\n}\n")
    out = tmp_path / "landmarks.json"
    assert main(["landmarks", "convert", str(p), "-o", str(out), "--image", "reflectance.png"]) == 0
    lm = read_landmarks(out)
    assert lm.image == "reflectance.png" and lm.points["ibug37"] == (45.5, 55.5)
    assert main(["landmarks", "swap", str(out)]) == 0
    assert read_landmarks(out).points["ibug46"] == (45.5, 55.5)
    assert main(["landmarks", "convert", str(tmp_path / "nope.pts"), "-o", str(out)]) == 2
    assert "pts file not found" in capsys.readouterr().err


def test_cli_check_simulated_scan(tmp_path, capsys):
    from adapt.cli import main
    from adapt.scan.simulate import simulate_scan
    from adapt.testdata import face_mesh

    fm = face_mesh()
    d = simulate_scan(fm.vertices, fm.faces, tmp_path / "scan", uv=fm.uv, texture=fm.texture,
                      landmarks=fm.landmarks, seed=1, dropouts=False)
    assert main(["landmarks", "check", str(d)]) == 0
    assert "ok" in capsys.readouterr().out
    lm = read_landmarks(d)
    lm.points.pop("hairline")  # estimated by the adaptation: not required
    write_landmarks(d / "landmarks.json", lm)
    assert main(["landmarks", "check", str(d)]) == 0
    capsys.readouterr()
    lm.points.pop("upper_lip_top")
    write_landmarks(d / "landmarks.json", lm)
    assert main(["landmarks", "check", str(d)]) == 1
    assert "required landmark upper_lip_top is missing" in capsys.readouterr().out


def test_cli_suggest_without_extra(tmp_path, capsys, monkeypatch):
    from adapt.cli import main
    from landmarks import auto

    monkeypatch.setattr(auto, "available", lambda: False)
    assert main(["landmarks", "suggest", str(tmp_path)]) == 2
    assert "pip install" in capsys.readouterr().err


def test_duplicated_landmark_names_are_an_error(tmp_path):
    from headfit.errors import HeadfitError
    from landmarks.io import read_landmarks

    p = tmp_path / "landmarks.json"
    p.write_text('{"image": "r.png", "points": {"hairline": [1, 2], "hairline": [3, 4]}}')
    with pytest.raises(HeadfitError, match="'hairline' given more than once"):
        read_landmarks(p)
