"""Keyframe file format and Tanguy's Equation 6 interpolation."""

import json

import pytest

from headfit.errors import HeadfitError
from prototype import facs
from prototype.keyframes import parse_keyframes, read_keyframes, sample


def _write(tmp_path, obj, name="anim.json"):
    p = tmp_path / name
    p.write_text(obj if isinstance(obj, str) else json.dumps(obj))
    return p


def test_linear_interpolation(tmp_path):
    p = _write(tmp_path, [{"t": 0.0, "expression": "neutral"}, {"t": 0.5, "AU12": 0.8, "jaw": 0.2},
                          {"t": 1.5, "zygomatic_major_L": 0.2}])
    keys = read_keyframes(p)
    assert sample(keys, -1.0) == {}
    mid = sample(keys, 0.25)
    assert mid["zygomatic_major_L"] == pytest.approx(0.4) and mid["jaw_open"] == pytest.approx(0.1)
    # Eq. 6 when the contraction decreases: StartC - (StartC - EndC) * fraction
    later = sample(keys, 1.0)
    assert later["zygomatic_major_L"] == pytest.approx(0.8 - (0.8 - 0.2) * 0.5)
    assert later["zygomatic_major_R"] == pytest.approx(0.4) and later["jaw_open"] == pytest.approx(0.1)
    assert sample(keys, 9.0) == {"zygomatic_major_L": 0.2}


def test_ease_and_expressions():
    keys = parse_keyframes({"ease": "ease", "keyframes": [{"t": 0, "expression": "neutral"},
                                                          {"t": 2, "expression": ["happiness"]}]})
    full = facs.controls_for("happiness")
    q = sample(keys, 0.5)  # fraction 0.25 -> smoothstep 0.15625
    for k, v in full.items():
        assert q[k] == pytest.approx(v * 0.15625)
    lin = parse_keyframes([{"t": 0}, {"t": 1, "happiness": 0.5, "ease": "linear"}])
    assert sample(lin, 1.0)["zygomatic_major_L"] == pytest.approx(0.5 * full["zygomatic_major_L"])


@pytest.mark.parametrize("content,match", [
    ("{not json", "invalid JSON"),
    ([], "non-empty list"),
    ({"frames": []}, "keyframes"),
    ([{"t": 0}, {"t": 0}], "times must increase"),
    ([{"AU12": 1}], "no time"),
    ([{"t": "zero"}], "finite number"),
    ([{"t": 0, "AU12": "much"}], "not a number"),
    ([{"t": 0, "ease": "bouncy"}], "unknown ease"),
    ([{"t": 0, "AU99": 1}], "FACS table"),
    ([{"t": 0, "expression": "joy"}], "unknown expression"),
    ([3], "not an object"),
])
def test_malformed_files_name_the_file(tmp_path, content, match):
    p = _write(tmp_path, content, "bad.json")
    with pytest.raises(HeadfitError, match=match) as e:
        read_keyframes(p)
    assert "bad.json" in str(e.value)


def test_unknown_control_with_rig_controls(tmp_path):
    p = _write(tmp_path, [{"t": 0, "smile": 1}])
    with pytest.raises(HeadfitError, match="unknown control"):
        read_keyframes(p, controls=["zygomatic_major_L"])
    with pytest.raises(HeadfitError, match="not found"):
        read_keyframes(tmp_path / "missing.json")
