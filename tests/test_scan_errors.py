"""Bad scan input: one-line HeadfitError naming the file; CLI exit 2, no traceback, no output."""

from __future__ import annotations

import json
import subprocess
import sys

import numpy as np
import pytest

from headfit.errors import HeadfitError
from adapt.scan.meshing import build_target
from adapt.scan.rangeio import format_abs, write_abs, write_image, write_range_image
from adapt.scan.folder import load_scan
from adapt.testdata import height_field

R, C = 8, 10


def _good(folder, image_shape=(16, 20)):
    folder.mkdir(parents=True, exist_ok=True)
    P = height_field(R, C)
    P[..., 2] -= 700
    write_abs(folder / "range.abs", P)
    write_image(folder / "reflectance.png", np.full(image_shape + (3,), 0.5, np.float32))
    return folder


def _abs_text(valid=None, P=None):
    P = height_field(R, C) if P is None else P
    return format_abs(P, valid).decode()


def _case_truncated(d):
    _good(d)
    text = _abs_text()
    (d / "range.abs").write_text(text[: int(len(text) * 0.8)].rsplit(" ", 1)[0])
    return "range.abs", "truncated"


def _case_inconsistent_header(d):
    _good(d)
    (d / "range.abs").write_text(_abs_text().replace(f"{R} rows", f"{R + 1} rows", 1))
    return "range.abs", "needs"


def _case_no_valid(d):
    _good(d)
    write_abs(d / "range.abs", height_field(R, C), np.zeros((R, C), bool))
    return "range.abs", "no valid samples"


def _poke(d, line, index, token):
    """Replace one value of the .abs text (line number, position in the line) by ``token``."""
    _good(d)
    lines = _abs_text().splitlines()
    vals = lines[line].split()
    vals[index] = token
    lines[line] = " ".join(vals)
    (d / "range.abs").write_text("\n".join(lines) + "\n")


def _case_nan(d):
    _poke(d, 5, 3, "nan")
    return "range.abs", "nan"


def _case_inf(d):
    _poke(d, 6, 0, "inf")
    return "range.abs", "infinite"


def _case_not_abs(d):
    _good(d)
    (d / "range.abs").write_text("hello\nworld\n")
    return "range.abs", "not an .abs"


def _case_garbage_value(d):
    _good(d)
    (d / "range.abs").write_text(_abs_text().replace(" 1 ", " x ", 1))
    return "range.abs", "non-numeric"


def _case_bad_gzip(d):
    _good(d)
    (d / "range.abs").unlink()
    (d / "range.abs.gz").write_bytes(b"not gzip at all")
    return "range.abs.gz", "cannot read"


def _case_unreadable_reflectance(d):
    _good(d)
    (d / "reflectance.png").write_bytes(b"\x89PNG\r\n\x1a\n garbage")
    return "reflectance.png", "cannot read image"


def _case_missing_reflectance(d):
    _good(d)
    (d / "reflectance.png").unlink()
    return d.name, "no reflectance image"


def _case_aspect(d):
    _good(d, image_shape=(30, 20))
    return "reflectance.png", "aspect ratio"


def _case_several_ranges(d):
    _good(d)
    (d / "other.abs").write_text(_abs_text())
    return d.name, "several candidate range files"


def _case_empty(d):
    d.mkdir()
    return d.name, "empty folder"


def _case_missing_folder(d):
    return d.name, "does not exist"


def _case_not_a_folder(d):
    d.write_text("x")
    return d.name, "not a folder"


def _case_no_range(d):
    d.mkdir()
    write_image(d / "reflectance.png", np.zeros((4, 4, 3), np.float32))
    return d.name, "no range file"


def _case_bad_scan_json(d):
    _good(d)
    (d / "scan.json").write_text("{units: mm")
    return "scan.json", "invalid JSON"


def _case_bad_units(d):
    _good(d)
    (d / "scan.json").write_text(json.dumps({"units": "furlong"}))
    return "scan.json", "unknown units"


def _case_bad_mapping(d):
    _good(d)
    (d / "scan.json").write_text(json.dumps({"range_to_image": [1, 2, 3]}))
    return "scan.json", "2x3"


def _case_exr_inf(d):
    _good(d)
    (d / "range.abs").unlink()
    P = height_field(R, C).astype(np.float32)
    P[2, 2, 0] = np.inf
    write_range_image(d / "range.exr", P)
    return "range.exr", "infinite"


def _case_depth_without_projection(d):
    _good(d)
    (d / "range.abs").unlink()
    write_image(d / "depth.exr", np.full((R, C, 1), 500.0, np.float32))
    return "depth.exr", "projection"


def _case_named_file_missing(d):
    _good(d)
    (d / "scan.json").write_text(json.dumps({"range": "nope.abs"}))
    return "nope.abs", "missing"


def _case_reflectance_nan(d):
    _good(d)
    img = np.full((16, 20, 3), 0.5, np.float32)
    img[0, 0, 0] = np.nan
    (d / "reflectance.png").unlink()
    write_image(d / "reflectance.exr", img)
    return "reflectance.exr", "NaN"


CASES = {k[6:]: v for k, v in globals().items() if k.startswith("_case_")}


@pytest.mark.parametrize("case", sorted(CASES))
def test_bad_input_raises_one_line_error_naming_the_file(tmp_path, case):
    d = tmp_path / "scan"
    fname, words = CASES[case](d)
    with pytest.raises(HeadfitError) as ei:
        build_target(load_scan(d))
    msg = str(ei.value)
    assert "\n" not in msg
    assert fname in msg, msg
    assert words.lower() in msg.lower(), msg
    assert ei.value.exit_code == 2


def test_good_folder_loads(tmp_path):
    s = load_scan(_good(tmp_path / "scan"))
    assert s.valid.all()


@pytest.mark.parametrize("case", ["truncated", "aspect", "several_ranges", "missing_folder", "empty", "no_valid"])
def test_cli_mesh_exits_2_without_traceback_or_output(tmp_path, case):
    d = tmp_path / "scan"
    fname, words = CASES[case](d)
    out = tmp_path / "target.obj"
    r = subprocess.run([sys.executable, "-m", "adapt.cli", "mesh", str(d), "-o", str(out)],
                       capture_output=True, text=True, timeout=60)
    assert r.returncode == 2
    assert "Traceback" not in r.stderr
    lines = r.stderr.strip().splitlines()
    assert len(lines) == 1 and fname in lines[0] and words.lower() in lines[0].lower()
    assert not out.exists() and not (tmp_path / "target.png").exists()
    assert sorted(p.name for p in tmp_path.iterdir() if p.name != "scan") == []
