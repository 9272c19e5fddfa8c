"""Blender imports our glb: texture, shape keys named as the morph targets, jaw bone, teeth on it.

Skips when Blender is absent (Debian: ``apt-get install -y blender python3-numpy``).
"""

from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

sys.path.insert(0, str(Path(__file__).parent))
from standin_head import standin_head  # noqa: E402
from test_gltf import EXPR, assert_valid, prototype_head  # noqa: E402

from adapt.export import glb_read, gltf  # noqa: E402
from adapt.export.arkit import ARKIT_NAMES  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]
BLENDER = shutil.which("blender")


@pytest.mark.skipif(BLENDER is None, reason="Blender not installed (apt-get install -y blender python3-numpy)")
def test_blender_import(tmp_path):
    h = prototype_head()
    glb = tmp_path / "head.glb"
    if h is None:
        gltf.write_glb(standin_head(), glb, expressions=EXPR)
    else:
        gltf.write_glb(h, glb)
    assert_valid(glb)
    names = glb_read.read_glb_summary(glb)["meshes"]["skin"]["target_names"]
    out = tmp_path / "blender.json"
    # Debian's Blender finds its Python home through PATH: keep a pyenv/venv python from
    # shadowing the system one it was built against.
    env = {k: v for k, v in os.environ.items() if not k.startswith(("PYENV", "VIRTUAL_ENV", "PYTHONHOME"))}
    env["PATH"] = "/usr/bin:/bin:" + env.get("PATH", "")
    r = subprocess.run([BLENDER, "-b", "--factory-startup", "--python", str(ROOT / "tools" / "blender_import_check.py"),
                        "--", str(glb), str(out)], capture_output=True, text=True, timeout=300, env=env)
    assert out.is_file(), r.stdout[-2000:] + r.stderr[-2000:]
    d = json.loads(out.read_text())
    meshes = {k: v for k, v in d["objects"].items() if v["type"] == "MESH"}
    skin = next(v for v in meshes.values() if len(v["shape_keys"]) == len(names) + 1)
    assert skin["shape_keys"][0] == "Basis" and skin["shape_keys"][1:] == names
    assert set(ARKIT_NAMES) <= set(skin["shape_keys"])
    assert "ARMATURE" in skin["modifiers"]
    arm = next(v for v in d["objects"].values() if v["type"] == "ARMATURE")
    assert {"skull", "jaw"} <= set(arm["bones"])
    assert meshes["teeth_lower"]["parent_bone"] == "jaw"
    assert any(size[0] > 0 for size in d["images"].values()), d["images"]
    assert any(a.startswith("happiness") for a in d["actions"])
    # metres: a head is 0.1–0.3 m tall (Blender's z is glTF's +y)
    assert 0.1 < skin["dimensions"][2] < 0.3


@pytest.mark.skipif(BLENDER is None, reason="Blender not installed (apt-get install -y blender python3-numpy)")
def test_blender_plays_an_arkit_only_animation(tmp_path):
    """Issue 18: a glb driven by ARKit weights alone (the file's arkit_demo clip keys morph
    weights only, no joint) moves the lower teeth with jawOpen and the eyeballs with eyeLookUp*,
    as the viewer shows them; the armature is not keyed; the upper teeth stay."""
    from adapt.export.clips import ARKIT_DEMO_KEYS

    h = prototype_head()
    if h is None:
        pytest.skip("needs the default prototype's parts and rig")
    glb = tmp_path / "head.glb"
    gltf.write_glb(h, glb)
    assert "arkit_demo" in glb_read.read_glb_summary(glb)["animations"]
    out = tmp_path / "play.json"
    env = {k: v for k, v in os.environ.items() if not k.startswith(("PYENV", "VIRTUAL_ENV", "PYTHONHOME"))}
    env["PATH"] = "/usr/bin:/bin:" + env.get("PATH", "")
    t_jaw, t_look, t_end = (t for t, w in ARKIT_DEMO_KEYS if w.get("jawOpen") and not w.get("eyeLookUpLeft")), \
        next(t for t, w in ARKIT_DEMO_KEYS if w.get("eyeLookUpLeft")), ARKIT_DEMO_KEYS[-1][0]
    t_jaw = next(t_jaw)
    r = subprocess.run([BLENDER, "-b", "--factory-startup", "--python", str(ROOT / "tools" / "blender_play_check.py"),
                        "--", str(glb), "arkit_demo", str(out), str(t_jaw), str(t_look), str(t_end)],
                       capture_output=True, text=True, timeout=300, env=env)
    assert out.is_file(), r.stdout[-2000:] + r.stderr[-2000:]
    d = json.loads(out.read_text())
    assert not any(v for k, v in d["keyed"].items() if not k.endswith(":shape_keys")), d["keyed"]  # no joint keys
    jaw, look, end = (d["moved"][str(t)] for t in (t_jaw, t_look, t_end))
    eyes = [n for n in look if n.startswith("eye_L") or n.startswith("eye_R")]
    assert jaw["teeth_lower"] > 0.005 and jaw["mouth_socket"] > 0.002, jaw   # metres: the jaw drops
    assert jaw["teeth_upper"] == 0.0 and all(jaw[e] == 0.0 for e in eyes), jaw
    assert len(eyes) == 2 and all(look[e] > 0.002 for e in eyes), look       # the eyeballs turn
    assert end["teeth_lower"] == 0.0 and all(end[e] == 0.0 for e in eyes), end
