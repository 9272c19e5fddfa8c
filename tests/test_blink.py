"""Blink on the default prototype: the lids' margins meet at 1 and no lid enters the eyeball
along the glb's straight (linear-morph) path (issue 18)."""

from __future__ import annotations

import numpy as np
import pytest

import prototype
from adapt.export import arkit, rig_targets
from adapt.head import Head
from headfit.triangles import unit_face_normals
from prototype.rig import BoundRig


@pytest.fixture(scope="module")
def head():
    h = Head.from_prototype(prototype.load_default())
    rx = rig_targets.rig_export(h)
    return h, rx, arkit.arkit_shapes(h, h.bound_rig(), rx)


def _margins(h, side):
    f = np.asarray(h.faces)
    e = np.sort(np.concatenate([f[:, [0, 1]], f[:, [1, 2]], f[:, [2, 0]]]), 1)
    u, c = np.unique(e, axis=0, return_counts=True)
    rim = np.unique(u[c == 1])
    return rim[h.masks[f"upper_eyelid_{side}"][rim]], rim[h.masks[f"lower_eyelid_{side}"][rim]]


def _slit(v, up, lo):
    """Largest height (mm, frontal view) of the upper margin above the lower one at its x."""
    pl = v[lo][np.argsort(v[lo, 0])]
    pu = v[up]
    inside = (pu[:, 0] > pl[0, 0]) & (pu[:, 0] < pl[-1, 0])
    return float(np.max((pu[:, 1] - np.interp(pu[:, 0], pl[:, 0], pl[:, 1]))[inside], initial=0.0))


def _depth_into_eye(h, rx, side, v):
    """Per skin vertex near the eye: how far (mm) it lies inside the eyeball sphere, less
    how far it did at rest."""
    c = rx.pivots[f"eye_{side}"]
    r_eye = np.linalg.norm(np.asarray(h.parts[f"eye_{side}"].vertices) - c, axis=1).min()
    r0 = np.linalg.norm(np.asarray(h.vertices) - c, axis=1)
    near = r0 < r_eye + 6.0
    return np.clip(r_eye - np.linalg.norm(v[near] - c, axis=1), 0, None) - np.clip(r_eye - r0[near], 0, None)


@pytest.mark.parametrize("side, name", [("L", "eyeBlinkLeft"), ("R", "eyeBlinkRight")])
def test_blink_closes_the_whole_opening(head, side, name):
    h, rx, shapes = head
    up, lo = _margins(h, side)
    rest = np.asarray(h.vertices, float)
    assert _slit(rest, up, lo) > 5.0  # open at rest: the measure sees the opening
    rig_pose = h.bound_rig().deform({f"blink_{side}": 1.0})
    assert _slit(rig_pose, up, lo) <= 0.2
    assert _slit(rest + shapes[name].delta, up, lo) <= 0.2
    # the lower lid takes part: it slides towards the nose and rises a little (ICT's eyeBlink)
    d_low = shapes[name].delta[lo].mean(0)
    assert d_low[1] > 0.1 and d_low[0] * (1 if side == "R" else -1) > 0.2


@pytest.mark.parametrize("name", ["eyeBlinkLeft", "eyeBlinkRight", "eyeSquintLeft", "eyeLookDownRight",
                                  "eyeLookUpLeft", "cheekSquintLeft"])
def test_no_lid_inside_the_eyeball_along_the_morph(head, name):
    h, rx, shapes = head
    side = arkit.split_name(name)[1]
    d = shapes[name].delta
    rest = np.asarray(h.vertices, float)
    for w in (0.25, 0.5, 0.75, 1.0):
        assert _depth_into_eye(h, rx, side, rest + w * d).max() <= 0.1, (name, w)


def test_the_guard_is_what_keeps_the_chord_out(head):
    """The rig's blink is a turn about the eye centre: its chord at 0.5 dips into the eyeball
    (the glb's linear morph would cut it) until _clear_eyeball carries the pose out."""
    h, rx, shapes = head
    rest = np.asarray(h.vertices, float)
    raw = h.bound_rig().deform({"blink_L": 1.0}) - rest
    assert _depth_into_eye(h, rx, "L", rest + 0.5 * raw).max() > 0.1
    assert _depth_into_eye(h, rx, "L", rest + 0.5 * shapes["eyeBlinkLeft"].delta).max() <= 0.1


@pytest.mark.parametrize("name", ["eyeBlinkLeft", "eyeBlinkRight", "eyeSquintLeft", "eyeWideRight"])
def test_eye_targets_fold_nothing(head, name):
    h, _, shapes = head
    rest = np.asarray(h.vertices, float)
    n0 = unit_face_normals(rest, h.faces)
    for w in (0.5, 1.0):
        n = unit_face_normals(rest + w * shapes[name].delta, h.faces)
        assert int((np.einsum("ij,ij->i", n, n0) < 0).sum()) == 0, (name, w)


def test_a_skin_without_an_opening_keeps_the_stored_angles():
    """A closed skin (no boundary on the lids) blinks with the rig's own angles."""
    p = prototype.load_default()
    b = BoundRig(p.rig, p.vertices, p.faces)
    lid = p.rig.eyelids["L"]
    up, push, low, slide = b._blink_lid(lid, b.eye_centres["L"], np.zeros(len(p.vertices), bool))
    assert np.array_equal(up, lid.upper_angle) and not push.any() and not slide.any()
