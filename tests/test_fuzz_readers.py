"""Property-based fuzzing of the readers a batch meets first: ``.abs``, ``.pts``, ``landmarks.json``.

Property: every input either parses into something well-formed or raises HeadfitError (never
another exception type, never a hang). Inputs are random bytes, structured near-valid files
and mutations (truncation, byte flips, insertions) of valid files made by the project's writers.
"""

from __future__ import annotations

import gzip
import json
import math
import tempfile
from pathlib import Path

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from headfit.errors import HeadfitError
from adapt.scan.rangeio import format_abs, parse_abs, read_abs
from landmarks.io import read_landmarks, read_pts
from landmarks.names import IBUG68

SETTINGS = settings(max_examples=150, deadline=None, suppress_health_check=[HealthCheck.too_slow])
TMP = Path(tempfile.mkdtemp(prefix="headfit-fuzz-"))


def _valid_abs(rows=3, cols=4) -> bytes:
    rng = np.random.default_rng(0)
    pts = rng.normal(size=(rows, cols, 3)) * 50
    valid = rng.random((rows, cols)) > 0.3
    return format_abs(pts, valid)


def _valid_pts() -> str:
    return "version: 1\nn_points: 68\n{\n" + "".join(f"{10 + i}.5 {20 + i}.25\n" for i in range(68)) + "}\n"


def _valid_landmarks() -> str:
    return json.dumps({"image": "reflectance.png", "points": {"right_eye_outer": [10.5, 20.5], "hairline": [50, 3]}})


@st.composite
def mutated(draw, base: bytes):
    """A valid file with a few random edits."""
    data = bytearray(base)
    for _ in range(draw(st.integers(1, 4))):
        op = draw(st.sampled_from(["truncate", "flip", "insert", "delete"]))
        if not data:
            break
        i = draw(st.integers(0, len(data) - 1))
        if op == "truncate":
            data = data[:i]
        elif op == "flip":
            data[i] = draw(st.integers(0, 255))
        elif op == "insert":
            data[i:i] = draw(st.sampled_from([b" ", b"\n", b"nan", b"-999999", b"1e999", b"x", b"\x00", b"{", b"}", b",", b"\xff"]))
        else:
            del data[i : i + draw(st.integers(1, 8))]
    return bytes(data)


_tokens = st.sampled_from(["0", "1", "2", "-1", "3.5", "nan", "inf", "-999999", "1e308", "x", "", "0x10", "1,0"])


@st.composite
def near_abs(draw):
    rows, cols = draw(st.integers(-2, 4)), draw(st.integers(-2, 4))
    header = [
        f"{rows} {draw(st.sampled_from(['rows', 'row', 'Rows', 'lines']))}",
        f"{cols} {draw(st.sampled_from(['columns', 'cols', 'col', 'x']))}",
        draw(st.sampled_from(["pixels (flag X Y Z):", "pixels", "data:"])),
    ]
    n = draw(st.integers(0, 4 * max(rows * cols, 0) + 3))
    body = " ".join(draw(st.lists(_tokens, min_size=n, max_size=n)))
    return ("\n".join(header[: draw(st.integers(0, 3))] + [body])).encode()


# Two bugs these tests found in readers of other stages (numpy's ValueError escaping parse_abs;
# '1e9.5' passing read_pts' number check) were fixed by their owners; kept as regressions.


def test_abs_unparsable_token_is_a_headfit_error():
    # found by this fuzzing (numpy's ValueError escaped parse_abs); fixed in adapt.scan.rangeio
    with pytest.raises(HeadfitError):
        parse_abs(b"1 rows\n1 columns\npixels (flag X Y Z):\nx", "x.abs")


def test_pts_malformed_number_is_a_headfit_error():
    p = TMP / "bad_number.pts"
    p.write_text(_valid_pts().replace("10.5 20.25", "1e9.5 20.25"))
    with pytest.raises(HeadfitError):
        read_pts(p)


def _check_abs_result(points, valid):
    assert points.ndim == 3 and points.shape[2] == 3 and valid.shape == points.shape[:2]
    assert valid.dtype == bool
    assert np.isfinite(points[valid]).all() and np.isnan(points[~valid]).all()


def _abs_property(data: bytes, gz: bool = False):
    try:
        _check_abs_result(*parse_abs(data, "fuzz.abs"))
    except HeadfitError:
        pass
    # the file path: plain and gzip
    p = TMP / ("f.abs.gz" if gz else "f.abs")
    p.write_bytes(gzip.compress(data) if gz else data)
    try:
        _check_abs_result(*read_abs(p))
    except HeadfitError as e:
        assert str(e).startswith(str(p))


@SETTINGS
@given(st.binary(max_size=400))
def test_abs_random_bytes(data):
    _abs_property(data)


@SETTINGS
@given(near_abs())
def test_abs_near_valid(data):
    _abs_property(data)


@SETTINGS
@given(mutated(_valid_abs()), st.booleans())
def test_abs_mutations(data, gz):
    _abs_property(data, gz)


def test_abs_corrupt_gzip_is_a_headfit_error():
    p = TMP / "bad.abs.gz"
    p.write_bytes(gzip.compress(_valid_abs())[:-10])
    with pytest.raises(HeadfitError):
        read_abs(p)


# --- .pts -------------------------------------------------------------------------------------
@st.composite
def near_pts(draw):
    n = draw(st.integers(0, 70))
    lines = []
    if draw(st.booleans()):
        lines.append("version: 1")
    if draw(st.booleans()):
        lines.append(f"n_points: {draw(st.sampled_from([str(n), '68', 'sixty', '1e2', '']))}")
    if draw(st.booleans()):
        lines.append("{")
    for _ in range(n):
        lines.append(f"{draw(_tokens)} {draw(_tokens)}")
    if draw(st.booleans()):
        lines.append("}")
    if draw(st.booleans()):
        lines.append(draw(st.text(max_size=10)))
    return "\n".join(lines).encode("utf-8", "replace")


def _pts_property(data: bytes):
    p = TMP / "f.pts"
    p.write_bytes(data)
    try:
        lm = read_pts(p)
    except HeadfitError as e:
        assert str(e).startswith(str(p))
        return

    assert list(lm.points) == list(IBUG68)
    assert all(isinstance(x, float) and isinstance(y, float) for x, y in lm.points.values())


@SETTINGS
@given(st.binary(max_size=300))
def test_pts_random_bytes(data):
    _pts_property(data)


@SETTINGS
@given(near_pts())
def test_pts_near_valid(data):
    _pts_property(data)


@SETTINGS
@given(mutated(_valid_pts().encode()))
def test_pts_mutations(data):
    _pts_property(data)


def test_pts_valid_parses():
    p = TMP / "ok.pts"
    p.write_text(_valid_pts())
    lm = read_pts(p)
    assert lm.points["ibug01"] == (10.0, 19.75)


# --- landmarks.json ---------------------------------------------------------------------------
_json_scalars = st.one_of(
    st.none(), st.booleans(), st.integers(-10**20, 10**20), st.floats(allow_nan=False), st.text(max_size=8)
)
_json = st.recursive(_json_scalars, lambda c: st.lists(c, max_size=4) | st.dictionaries(st.text(max_size=6), c, max_size=4), max_leaves=12)


@st.composite
def near_landmarks(draw):
    obj = {}
    if draw(st.booleans()):
        obj["image"] = draw(st.one_of(st.sampled_from(["reflectance.png", "", "../x.png", "/abs.png", "a/b.png"]), _json))
    if draw(st.booleans()):
        names = draw(st.lists(st.sampled_from(["right_eye_outer", "hairline", "ibug37", "", "x"]), max_size=4))
        pts = {}
        for nm in names:
            pts[nm] = draw(st.one_of(
                st.tuples(st.floats(), st.floats()).map(list),
                st.lists(st.one_of(st.integers(), st.floats(), st.text(max_size=3), st.booleans()), max_size=3),
                _json,
            ))
        obj["points"] = pts
    else:
        obj["points"] = draw(_json)
    if draw(st.booleans()):
        obj[draw(st.text(max_size=5))] = draw(_json)
    return obj


def _lm_property(data: bytes):
    p = TMP / "landmarks.json"
    p.write_bytes(data)
    try:
        lm = read_landmarks(p)
    except HeadfitError as e:
        assert str(e).startswith(str(p))
        return
    assert isinstance(lm.image, str) and lm.image
    for name, (x, y) in lm.points.items():
        assert isinstance(name, str) and math.isfinite(x) and math.isfinite(y)


@SETTINGS
@given(st.binary(max_size=200))
def test_landmarks_random_bytes(data):
    _lm_property(data)


@SETTINGS
@given(_json)
def test_landmarks_any_json(obj):
    _lm_property(json.dumps(obj).encode())


@SETTINGS
@given(near_landmarks())
def test_landmarks_near_valid(obj):
    # allow_nan: Python's json writes NaN/Infinity, which readers must also handle
    _lm_property(json.dumps(obj, allow_nan=True).encode())


@SETTINGS
@given(mutated(_valid_landmarks().encode()))
def test_landmarks_mutations(data):
    _lm_property(data)
