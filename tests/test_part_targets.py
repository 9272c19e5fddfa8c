"""The parts' own morph targets (issue 18, item 1): a glb driven by ARKit/AU weights alone moves
the lower teeth, the mouth socket and the eyeballs as the rig does."""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np
import pytest

sys.path.insert(0, str(Path(__file__).parent))
from test_gltf import prototype_head  # noqa: E402

from adapt.export import glb_read, gltf  # noqa: E402
from adapt.export.glb import MM_TO_M  # noqa: E402
from adapt.export.rig_targets import rig_export  # noqa: E402
from adapt.export.rotations import quat_to_matrix  # noqa: E402


@pytest.fixture(scope="module")
def rigged():
    h = prototype_head()
    if h is None:
        pytest.skip("needs the default prototype")
    return h, h.bound_rig(), rig_export(h)


@pytest.fixture(scope="module")
def glb(rigged, tmp_path_factory):
    p = tmp_path_factory.mktemp("parts") / "head.glb"
    gltf.write_glb(rigged[0], p)
    return glb_read.read_glb(p)


def _targets(g, b, mesh_name):
    m = next(m for m in g["meshes"] if m["name"] == mesh_name)
    names = (m.get("extras") or {}).get("targetNames", [])
    prim = m["primitives"][0]
    rest = glb_read.read_accessor(g, b, prim["attributes"]["POSITION"]).astype(float)
    return rest, {n: glb_read.read_accessor(g, b, t["POSITION"]).astype(float)
                  for n, t in zip(names, prim.get("targets", []))}


def test_lower_teeth_carry_the_jaw_shapes(rigged, glb):
    """teeth_lower's jawOpen and AU26 are the rig's rigid jaw motion at those shapes' controls."""
    h, bound, rx = rigged
    _, t = _targets(*glb, "teeth_lower")
    assert {"jawOpen", "jawForward", "jawLeft", "jawRight", "AU26", "AU27"} <= set(t)
    p = np.asarray(h.parts["teeth_lower"].vertices, float)
    T = bound.part_transforms(rx.arkit["jawOpen"]["controls"])["jaw"]
    np.testing.assert_allclose(t["jawOpen"], (p @ T[:3, :3].T + T[:3, 3] - p) * MM_TO_M, atol=2e-7)
    assert np.abs(t["jawOpen"]).max() > 0.005  # metres: a real drop
    # a synthetic jaw shift moves the teeth as it moves the jaw-weighted skin
    np.testing.assert_allclose(t["jawLeft"].mean(0), np.asarray(rx.arkit["jawLeft"]["jaw"])[:3, 3] * MM_TO_M, atol=1e-7)
    assert t["jawLeft"][:, 0].min() > 0  # the subject's left is +x
    _, upper = _targets(*glb, "teeth_upper")
    assert upper == {}


def test_eyeballs_carry_the_gaze_shapes(rigged, glb):
    h, bound, rx = rigged
    rest, t = _targets(*glb, "eye_L")
    assert {f"eyeLook{d}Left" for d in ("Up", "Down", "In", "Out")} <= set(t)
    assert not any(n.endswith("Right") for n in t)
    R = quat_to_matrix(rx.arkit["eyeLookUpLeft"]["eye_rotation"]["eye_L"])
    np.testing.assert_allclose(rest + t["eyeLookUpLeft"], rest @ R.T, atol=2e-7)  # about the eye's node origin
    front = np.argmax(rest[:, 2])  # the cornea's apex goes up
    assert t["eyeLookUpLeft"][front, 1] > 0.002
    assert (rest + t["eyeLookInLeft"])[front, 0] < rest[front, 0]  # the left eye looks in along -x


def test_mouth_socket_floor_follows_the_jaw(rigged, glb):
    h, bound, rx = rigged
    part = h.parts["mouth_socket"]
    _, t = _targets(*glb, "mouth_socket")
    assert {"jaw_open", "jawOpen", "AU26"} <= set(t)
    p = np.asarray(part.vertices, float)
    T = bound.part_transforms({"jaw_open": 1.0})["jaw"]
    expect = part.jaw_weight[:, None] * (p @ T[:3, :3].T + T[:3, 3] - p) * MM_TO_M
    np.testing.assert_allclose(t["jaw_open"], expect, atol=2e-7)
    moved = np.linalg.norm(t["jaw_open"], axis=1)
    assert moved[part.jaw_weight == 1].min() > 0.002 and moved[part.jaw_weight == 0].max() == 0


def test_clips_drive_the_socket_with_the_jaw(glb):
    """The clips' recipe (control targets + joints) moves the skull-held socket through its
    jaw-control targets: surprise opens the jaw, so its socket channel is keyed."""
    g, b = glb
    node = next(i for i, n in enumerate(g["nodes"]) if n.get("name") == "mouth_socket")
    surprise = next(a for a in g["animations"] if a["name"] == "surprise")
    ch = [c for c in surprise["channels"] if c["target"]["node"] == node]
    assert len(ch) == 1 and ch[0]["target"]["path"] == "weights"
    w = glb_read.read_accessor(g, b, surprise["samplers"][ch[0]["sampler"]]["output"])
    assert w.max() > 0.1


def test_arkit_demo_keys_morphs_only(glb):
    g, _ = glb
    a = next(a for a in g["animations"] if a["name"] == "arkit_demo")
    assert {c["target"]["path"] for c in a["channels"]} == {"weights"}
    keyed = {g["nodes"][c["target"]["node"]]["name"] for c in a["channels"]}
    assert {"skin", "teeth_lower", "mouth_socket"} <= keyed and any(k.startswith("eye_L") for k in keyed)
