"""ARKit's 52 blendshapes: exact names, mapping to the rig, sides, gaze, documented approximations."""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np
import pytest

sys.path.insert(0, str(Path(__file__).parent))
from standin_head import rigged_face_head, standin_head  # noqa: E402

from adapt.export import arkit, rig_targets, rotations  # noqa: E402

# Apple's ARFaceAnchor.BlendShapeLocation raw values, typed out independently of adapt.export.arkit.
APPLE = """eyeBlinkLeft eyeLookDownLeft eyeLookInLeft eyeLookOutLeft eyeLookUpLeft eyeSquintLeft eyeWideLeft
eyeBlinkRight eyeLookDownRight eyeLookInRight eyeLookOutRight eyeLookUpRight eyeSquintRight eyeWideRight
jawForward jawLeft jawRight jawOpen mouthClose mouthFunnel mouthPucker mouthLeft mouthRight
mouthSmileLeft mouthSmileRight mouthFrownLeft mouthFrownRight mouthDimpleLeft mouthDimpleRight
mouthStretchLeft mouthStretchRight mouthRollLower mouthRollUpper mouthShrugLower mouthShrugUpper
mouthPressLeft mouthPressRight mouthLowerDownLeft mouthLowerDownRight mouthUpperUpLeft mouthUpperUpRight
browDownLeft browDownRight browInnerUp browOuterUpLeft browOuterUpRight cheekPuff cheekSquintLeft
cheekSquintRight noseSneerLeft noseSneerRight tongueOut""".split()


def test_names_are_apples():
    assert len(APPLE) == 52
    assert sorted(arkit.ARKIT_NAMES) == sorted(APPLE)


@pytest.mark.parametrize("name, base, side", [("mouthSmileLeft", "mouthSmile", "L"),
                                              ("mouthLeft", "mouthSide", "L"), ("jawLeft", "jawLeft", None),
                                              ("browInnerUp", "browInnerUp", None),
                                              ("eyeLookInRight", "eyeLookIn", "R")])
def test_split_name(name, base, side):
    assert arkit.split_name(name) == (base, side)


@pytest.fixture(scope="module")
def real():
    h = standin = rigged_face_head()
    rx = rig_targets.rig_export(h)
    return standin, rx


def test_every_shape_maps_to_the_rig(real):
    h, rx = real
    x = h.vertices[:, 0]
    for name in arkit.ARKIT_NAMES:
        info = rx.arkit[name]
        d = np.linalg.norm(rx.deltas[rx.names.index(name)], axis=1)
        assert info["note"], name
        if info["kind"] == "gaze":
            assert info["eye_rotation"], name  # turns an eye node instead of the skin
            continue
        assert d.max() > 0.3, (name, d.max())  # every other shape moves the skin visibly
        if info["kind"] != "synthetic":
            assert info["controls"] and set(info["controls"]) <= set(h.rig.controls), name
        if name.endswith("Left") and name not in ("jawLeft", "mouthLeft"):
            assert (d * (x > 0)).sum() > 3 * (d * (x < 0)).sum(), name  # subject's left = +x
        if name.endswith("Right") and name not in ("jawRight", "mouthRight"):
            assert (d * (x < 0)).sum() > 3 * (d * (x > 0)).sum(), name


def test_jaw_and_lid_shapes_use_those_controls(real):
    _, rx = real
    assert rx.arkit["jawOpen"]["controls"].get("jaw_open", 0) == pytest.approx(1.0)
    assert rx.arkit["eyeBlinkLeft"]["controls"] == {"blink_L": 1.0}
    assert rx.arkit["eyeBlinkRight"]["controls"] == {"blink_R": 1.0}
    assert "jaw_forward" in rx.arkit["jawForward"]["controls"]
    smile = rx.arkit["mouthSmileLeft"]["controls"]
    assert "zygomatic_major_L" in smile and "zygomatic_major_R" not in smile


def test_gaze_directions(real):
    _, rx = real

    def forward(name, eye):
        return rotations.quat_to_matrix(rx.arkit[name]["eye_rotation"][eye]) @ [0, 0, 1.0]

    assert forward("eyeLookUpLeft", "eye_L")[1] > 0.2
    assert forward("eyeLookDownRight", "eye_R")[1] < -0.2
    assert forward("eyeLookInLeft", "eye_L")[0] < -0.2   # towards the nose
    assert forward("eyeLookOutLeft", "eye_L")[0] > 0.2
    assert forward("eyeLookInRight", "eye_R")[0] > 0.2
    assert forward("eyeLookOutRight", "eye_R")[0] < -0.2
    assert set(rx.arkit["eyeLookUpLeft"]["eye_rotation"]) == {"eye_L"}  # one eye per shape


def test_synthetic_shapes_are_documented(real):
    _, rx = real
    for name in ("cheekPuff", "tongueOut", "mouthClose", "mouthRollLower", "mouthRollUpper"):
        info = rx.arkit[name]
        assert info["kind"] == "synthetic" and info["note"].startswith("synthetic:"), name
    assert "tongue" in rx.arkit["tongueOut"]["note"]
    # air behind closed lips: the lips go forward, the cheeks outwards (away from the midline)
    d = rx.deltas[rx.names.index("cheekPuff")]
    h, _ = real
    v = np.asarray(h.vertices, float)
    for lip in ("ibug52", "ibug58"):
        i = int(np.argmin(np.linalg.norm(v - np.asarray(h.landmarks[lip], float), axis=1)))
        assert d[i, 2] > 5.0, lip
    sideways = np.abs(d[:, 0]) > 0.5
    assert sideways.sum() > 50 and np.all(np.sign(d[sideways, 0]) == np.sign(v[sideways, 0]))


def test_a_poor_rig_still_has_all_52_with_reasons():
    """A rig without a FACS table or most muscles: nothing silently missing."""
    h = standin_head(subdiv=3)
    rx = rig_targets.rig_export(h)
    assert [n for n in rx.names if n in arkit.ARKIT_NAMES] == arkit.ARKIT_NAMES
    missing = [n for n, v in rx.arkit.items() if v["kind"] == "unavailable"]
    assert missing  # this stand-in really lacks muscles ...
    for n in missing:  # ... and says so for each shape
        assert rx.arkit[n]["note"].startswith("unavailable:")
        assert np.abs(rx.deltas[rx.names.index(n)]).max() == 0


def test_mouth_left_slides_the_whole_mouth_to_the_subjects_left():
    """mouthLeft moves both corners and both lips towards +x (the subject's left), the far
    (right) corner the most, the nose and the eyes hardly; mouthRight mirrors it."""
    from test_gltf import prototype_head

    from adapt.export.rig_targets import rig_export

    h = prototype_head()
    if h is None:
        pytest.skip("needs the default prototype")
    rx = rig_export(h)
    lm = h.landmarks
    d = {n: rx.deltas[rx.names.index(n)] for n in ("mouthLeft", "mouthRight")}
    v = np.asarray(h.vertices, float)

    def at(name):
        return int(np.argmin(np.linalg.norm(v - np.asarray(lm[name], float), axis=1)))

    right, left, top = at("ibug49"), at("ibug55"), at("ibug52")
    for shape, sgn in (("mouthLeft", 1), ("mouthRight", -1)):
        dx = sgn * d[shape][:, 0]
        far, near = (right, left) if sgn > 0 else (left, right)
        assert dx[far] > dx[near] > 3.0 and dx[top] > 8.0
        assert np.abs(d[shape][at("ibug37")]).max() < 0.5 and np.abs(d[shape][at("ibug31")]).max() < 4.0


def test_eye_look_moves_that_sides_lids_with_the_eye():
    """eyeLookDownLeft: the left upper lid rides down with the eyeball, the right lids and the
    brow stay; eyeLookUpLeft lifts it."""
    from test_gltf import prototype_head

    from adapt.export.rig_targets import rig_export

    h = prototype_head()
    if h is None:
        pytest.skip("needs the default prototype")
    rx = rig_export(h)
    up_l, up_r = (np.asarray(h.masks[f"upper_eyelid_{s}"], bool) for s in ("L", "R"))
    down = rx.deltas[rx.names.index("eyeLookDownLeft")]
    up = rx.deltas[rx.names.index("eyeLookUpLeft")]
    assert down[up_l, 1].min() < -2.0 and np.abs(down[up_r]).max() == 0.0
    assert up[up_l, 1].max() > 1.0
    brow = np.linalg.norm(np.asarray(h.vertices, float) - np.asarray(h.landmarks["ibug25"], float), axis=1) < 4
    assert np.abs(down[brow]).max() < 0.5


@pytest.fixture(scope="module")
def proto_rx():
    from test_gltf import prototype_head

    h = prototype_head()
    if h is None:
        pytest.skip("needs the default prototype")
    v = np.asarray(h.vertices, float)
    at = {n: int(np.argmin(np.linalg.norm(v - np.asarray(h.landmarks[n], float), axis=1)))
          for n in ("ibug49", "ibug55", "ibug52", "ibug58", "ibug31")}
    rx = rig_targets.rig_export(h)
    return (lambda name: rx.deltas[rx.names.index(name)]), at


def test_pucker_carries_lips_and_corners_forwards_and_the_corners_in(proto_rx):
    """mouthPucker (the sphincter, Tanguy Eqs. 4-5 in the head's frame): the lips' middles and
    both corners come forwards by at least 6 mm (ICT: 9-10), the corners in towards the
    midline by at least 2 mm, the lips' middles not sideways (the frame was tilted with the
    mouth corner: 2.5 mm to the subject's left) nor down (pursed, not pressed)."""
    delta, at = proto_rx
    d = delta("mouthPucker")
    for n in ("ibug49", "ibug55", "ibug52", "ibug58"):
        assert d[at[n], 2] > 6.0, n
    assert d[at["ibug49"], 0] > 2.0 and d[at["ibug55"], 0] < -2.0  # right corner (-x) moves +x
    for n in ("ibug52", "ibug58"):
        assert abs(d[at[n], 0]) < 0.5 and abs(d[at[n], 1]) < 1.0, n
    assert np.abs(d[at["ibug31"]]).max() < 1.0  # the nose tip stays


def test_funnel_carries_the_lips_forwards_and_apart(proto_rx):
    """mouthFunnel: the lips forwards (≥ 4 mm) and apart (the upper lip's middle up, the
    lower's down, ≥ 5 mm between them; ICT 7), the corners in."""
    delta, at = proto_rx
    d = delta("mouthFunnel")
    assert d[at["ibug52"], 2] > 4.0 and d[at["ibug58"], 2] > 4.0
    assert d[at["ibug52"], 1] > 1.5 and d[at["ibug52"], 1] - d[at["ibug58"], 1] > 5.0
    assert d[at["ibug49"], 0] > 2.0 and d[at["ibug55"], 0] < -2.0


def test_mouth_close_seals_the_lips_under_an_open_jaw_without_folding_the_corners(proto_rx):
    """jawOpen + mouthClose: the corners and both lips back where they rest (sealed), the chin
    still down with the jaw, and far fewer turned-over triangles than when only the lower lip
    returned (which left the corners, half on the jaw, folded: 20+ triangles)."""
    from test_gltf import prototype_head

    from adapt.fit.folds import flipped_triangles
    from headfit.triangles import unit_face_normals

    delta, at = proto_rx
    both = delta("jawOpen") + delta("mouthClose")
    for n in ("ibug49", "ibug55", "ibug52", "ibug58"):
        assert np.linalg.norm(both[at[n]]) < 1.5, (n, both[at[n]])
    assert np.linalg.norm(delta("jawOpen")[at["ibug58"]]) > 5.0  # the jaw did part them
    h = prototype_head()
    v = np.asarray(h.vertices, float)
    ref = unit_face_normals(v, h.faces)
    assert np.count_nonzero(flipped_triangles(v + both, h.faces, ref)) <= 8
