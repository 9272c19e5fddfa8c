"""FACS table coverage and the expressions' direction of motion on a synthetic face."""

import numpy as np
import pytest

from headfit.errors import HeadfitError
from prototype import facs
from prototype.rig_placement import rig_from_landmarks
from test_rig import synthetic_face

REQUIRED = [1, 2, 4, 5, 6, 7, 9, 10, 12, 15, 17, 20, 23, 25, 26, 27, 45]


@pytest.fixture(scope="module")
def face():
    v, f, lm = synthetic_face(4)
    rig = rig_from_landmarks(v, f, lm)
    return v, f, lm, rig, rig.bind(v, f)


def test_table_covers_required_aus_and_real_controls(face):
    rig = face[3]
    for i in REQUIRED:
        assert f"AU{i}" in facs.ACTION_UNITS
    for au, w in facs.ACTION_UNITS.items():
        assert w and set(w) <= set(rig.controls), au
        assert au in facs.AU_NAMES and au in facs.__doc__
    assert set(facs.UNIVERSAL) | {"neutral"} == set(facs.EXPRESSIONS)
    for e, aus in facs.EXPRESSIONS.items():
        assert set(aus) <= set(facs.ACTION_UNITS), e


def test_controls_for_sums_and_validates(face):
    rig = face[3]
    c = facs.controls_for({"AU12": 0.5, "zygomatic_major_L": 0.25, "jaw": 0.3}, rig.controls)
    assert c["zygomatic_major_L"] == pytest.approx(0.75) and c["zygomatic_major_R"] == pytest.approx(0.5)
    assert c["jaw_open"] == pytest.approx(0.3)
    assert facs.controls_for("neutral") == {}
    h = facs.controls_for({"happiness": 0.5})
    assert h["zygomatic_major_L"] == pytest.approx(0.5 * facs.EXPRESSIONS["happiness"]["AU12"])
    with pytest.raises(HeadfitError, match="unknown expression"):
        facs.controls_for("joy")
    with pytest.raises(HeadfitError, match="not in the FACS table"):
        facs.controls_for({"AU99": 1})
    with pytest.raises(HeadfitError, match="unknown control"):
        facs.controls_for({"smile": 1}, rig.controls)


def _at(v, lm, name):
    return int(np.argmin(np.linalg.norm(v - lm[name], axis=1)))


def test_expressions_move_the_right_way(face):
    v, f, lm, rig, b = face
    dy = lambda e, k: (b.deform(facs.controls_for(e)) - v)[_at(v, lm, k), 1]  # noqa: E731
    assert dy("happiness", "ibug49") > 2 and dy("happiness", "ibug55") > 2  # corners up
    assert dy("sadness", "ibug49") < -1.5  # corners down
    assert dy("sadness", "ibug22") > 0.5  # inner brow up
    assert dy("surprise", "ibug20") > 2 and dy("surprise", "ibug58") < -3  # brows up, jaw down
    assert dy("anger", "ibug22") < -1  # brows down
    inner = (b.deform(facs.controls_for("anger")) - v)[_at(v, lm, "ibug22"), 0]
    assert inner > 0.3  # right inner brow pulled towards the midline (+x)
    assert dy("disgust", "ibug51") > 1  # upper lip raised
    for e in facs.EXPRESSIONS:
        assert np.isfinite(b.deform(facs.controls_for(e))).all()
