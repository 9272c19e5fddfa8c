"""Units guessed from the head's size when scan.json states none (issue 17, item 6)."""

import json

import numpy as np
import pytest

from adapt.scan import rangeio
from adapt.scan.folder import head_extent, load_scan
from adapt.scan.simulate import simulate_scan
from adapt.testdata import face_mesh
from headfit.errors import HeadfitError
from headfit.units import MM_PER_UNIT, guess_units, mm_per_unit

#: the test head's unit factors: a head-sized scan written in each unit (mm per unit)
UNITS = {"mm": 1.0, "cm": 10.0, "m": 1000.0, "in": 25.4}


@pytest.fixture(scope="module")
def mm_scan(tmp_path_factory):
    """A simulated range scan (EXR range grid, mm) of the test head, written once."""
    fm = face_mesh(n_theta=80, n_phi=50)
    d = simulate_scan(fm.vertices, fm.faces, tmp_path_factory.mktemp("u") / "scan", uv=fm.uv, texture=fm.texture,
                      seed=0, dropouts=False, range_format="exr")
    points, valid = rangeio.read_range_image(d / "range.exr")
    return d, points, valid


def _rescaled(src, dest, points, valid, mm_per, meta_units=None):
    """The scan folder ``src`` with its range grid in another unit and scan.json's units removed."""
    dest.mkdir()
    meta = json.loads((src / "scan.json").read_text())
    meta.pop("units")
    if meta_units is not None:
        meta["units"] = meta_units
    (dest / "scan.json").write_text(json.dumps(meta))
    (dest / "reflectance.png").write_bytes((src / "reflectance.png").read_bytes())
    rangeio.write_range_image(dest / "range.exr", np.where(valid[..., None], points / mm_per, np.nan), valid)
    return dest


def test_inch_is_a_known_unit():
    assert mm_per_unit("inch") == mm_per_unit("in") == 25.4
    with pytest.raises(HeadfitError, match="unknown units"):
        mm_per_unit("feet")


@pytest.mark.parametrize("unit", list(UNITS))
def test_range_scan_units_guessed(mm_scan, tmp_path, unit):
    src, points, valid = mm_scan
    s = load_scan(_rescaled(src, tmp_path / unit, points, valid, UNITS[unit]))
    assert s.units == unit
    assert s.meta["_units"]["guessed"] == unit
    # the extent the guess saw is the head's, in the file's own numbers
    assert s.meta["_units"]["extent"] * UNITS[unit] == pytest.approx(head_extent(points[valid]), rel=1e-4)
    warnings = s.meta.get("_warnings", [])
    if unit == "mm":
        assert warnings == []  # the documented default, and the size agrees
    else:
        assert len(warnings) == 1 and f"{unit!r} was assumed" in warnings[0] and '"units"' in warnings[0]
        assert "\n" not in warnings[0]


@pytest.mark.parametrize("unit", ["m", "inch"])
def test_mesh_scan_units_guessed(tmp_path, unit):
    """A mesh scan (OBJ) with no scan.json at all: its vertices decide."""
    fm = face_mesh(n_theta=40, n_phi=25, texture=False)
    d = tmp_path / "scan"
    d.mkdir()
    rangeio.write_mesh_obj(d / "head.obj", fm.vertices / MM_PER_UNIT[unit], fm.faces)
    s = load_scan(d)
    assert s.units == guess_units(head_extent(fm.vertices / MM_PER_UNIT[unit]))
    assert mm_per_unit(s.units) == MM_PER_UNIT[unit]  # "in", the spelling guesses use
    assert any("assumed" in w for w in s.meta["_warnings"])


def test_stated_units_never_second_guessed(mm_scan, tmp_path):
    """scan.json says cm for a grid whose numbers are a head in mm: cm it stays, silently."""
    src, points, valid = mm_scan
    s = load_scan(_rescaled(src, tmp_path / "cm", points, valid, 1.0, meta_units="cm"))
    assert s.units == "cm" and "_units" not in s.meta and "_warnings" not in s.meta


def test_no_unit_fits(mm_scan, tmp_path):
    """A grid a micrometre across is no head in any unit: mm is assumed, and said so."""
    src, points, valid = mm_scan
    s = load_scan(_rescaled(src, tmp_path / "tiny", points, valid, 1e6))
    assert s.units == "mm" and s.meta["_units"]["guessed"] == "mm"
    assert "no unit" in s.meta["_warnings"][0]


def test_guess_units_rules():
    assert guess_units(200.0) == "mm" and guess_units(0.2) == "m"
    assert guess_units(22.0) == "cm" and guess_units(8.7) == "in"  # a 220 mm head in cm / inches
    assert guess_units(5.0) == "in"  # 50 mm in cm is too small for a head, 127 mm in inches is not
    assert guess_units(1e-6) is None and guess_units(float("nan")) is None and guess_units(0.0) is None
    # an extent the default explains keeps the default, whatever else would fit
    assert guess_units(300.0, default="mm") == "mm" and guess_units(0.3, default="m") == "m"


def test_head_extent_ignores_stray_points():
    rng = np.random.default_rng(0)
    p = rng.uniform(0, 200, (5000, 3))
    p[0] = (1e5, 0, 0)  # one speck far away
    assert head_extent(p) == pytest.approx(200, rel=0.02)


def test_scaled_units_are_read():
    """A unit of the exporter's own, stated as a number and a unit."""
    assert mm_per_unit("50 mm") == 50.0 and mm_per_unit("0.05 m") == 50.0 and mm_per_unit("2in") == 50.8
    for bad in ("-5 mm", "50 furlongs", "mm 50", "", "0 mm"):
        with pytest.raises(HeadfitError, match="unknown units"):
            mm_per_unit(bad)


def test_units_from_the_eyes_when_no_unit_fits(tmp_path):
    """A mesh in units of 50 mm (Lee Perry-Smith's head is about that): the size guess says
    inches, the eyes say no standard unit; the run takes 50 mm from the eyes, says so once, and
    the glb head has the right size in metres."""
    from adapt.cli import main
    from adapt.export import glb_read
    from landmarks.names import REQUIRED

    fm = face_mesh(n_theta=60, n_phi=40)
    d = tmp_path / "scan"
    d.mkdir()
    rangeio.write_mesh_obj(d / "head.obj", fm.vertices / 50.0, fm.faces, uv=fm.uv, texture=fm.texture)
    lm = tmp_path / "points.json"
    lm.write_text(json.dumps({"points": {n: list(map(float, fm.landmarks[n] / 50.0)) for n in REQUIRED}}))
    out = tmp_path / "out"
    assert main(["adapt", str(d), "-o", str(out), "--landmarks", str(lm), "--no-preview"]) == 0
    rep = json.loads((out / "report.json").read_text())
    units = [w for w in rep["warnings"] if w.startswith("units:")]
    outer = np.linalg.norm(fm.landmarks["left_eye_outer"] - fm.landmarks["right_eye_outer"])
    expect = float(f"{90.0 / (outer / 50.0):.2g}")
    assert len(units) == 1 and f"'{expect:g} mm' was assumed" in units[0], rep["warnings"]
    assert rep["inputs"]["units"] == f"{expect:g} mm"
    # the same head in millimetres, stated: the glb heads differ by the rounding of the unit only
    ref = tmp_path / "mm"
    ref.mkdir()
    rangeio.write_mesh_obj(ref / "head.obj", fm.vertices, fm.faces, uv=fm.uv, texture=fm.texture)
    (ref / "scan.json").write_text('{"units": "mm"}')
    lm.write_text(json.dumps({"points": {n: list(map(float, fm.landmarks[n])) for n in REQUIRED}}))
    assert main(["adapt", str(ref), "-o", str(tmp_path / "out_mm"), "--landmarks", str(lm), "--no-preview"]) == 0

    def skin_size(glb):
        g, bin_ = glb_read.read_glb(glb)
        mesh = next(m for m in g["meshes"] if m["name"] == "skin")
        return np.ptp(glb_read.read_accessor(g, bin_, mesh["primitives"][0]["attributes"]["POSITION"]), axis=0)

    ratio = skin_size(out / "head.glb") / skin_size(tmp_path / "out_mm" / "head.glb")
    np.testing.assert_allclose(ratio, expect / 50.0, rtol=0.02)
