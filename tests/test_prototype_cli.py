"""``headfit prototype --json / --render`` (on a bring-your-own spec; the default when built)."""

import json
import subprocess
import sys

import pytest

from adapt.cli import main
from test_byo_prototype import write_synthetic_byo


def test_json_contract(tmp_path, capsys):
    spec, v, _ = write_synthetic_byo(tmp_path)
    assert main(["prototype", "--json", "--byo", str(spec)]) == 0
    d = json.loads(capsys.readouterr().out)
    assert d["units"] == "mm" and d["vertices"] == len(v) and d["triangles"] > 0
    assert {f"ibug{i:02d}" for i in range(1, 69)} <= set(d["landmarks"])
    assert len(d["landmarks"]["ibug31"]) == 3
    types = {m["type"] for m in d["muscles"]}
    assert types == {"linear", "sphincter"} and all("name" in m for m in d["muscles"])
    assert {"happiness", "anger", "fear", "surprise", "disgust", "sadness"} <= set(d["expressions"])
    assert "AU12" in d["action_units"]


def test_render(tmp_path):
    spec, _, _ = write_synthetic_byo(tmp_path)
    out = tmp_path / "renders"
    assert main(["prototype", "--render", str(out), "--byo", str(spec), "--size", "120"]) == 0
    names = {p.name for p in out.iterdir()}
    assert {"neutral_front.png", "neutral_three_quarter.png", "neutral_profile.png", "action_units.png"} <= names
    assert {f"{e}.png" for e in ("happiness", "anger", "fear", "surprise", "disgust", "sadness")} <= names


def test_bad_spec_exit_code(tmp_path):
    bad = tmp_path / "bad.json"
    bad.write_text("{}")
    r = subprocess.run([sys.executable, "-m", "adapt.cli", "prototype", "--json", "--byo", str(bad)],
                       capture_output=True, text=True)
    assert r.returncode == 2 and "bad.json" in r.stderr and "Traceback" not in r.stderr


def test_default_prototype_json(capsys):
    pytest.importorskip("prototype.model", reason="default prototype not built yet")
    from prototype import load_default  # noqa: F401

    assert main(["prototype", "--json"]) == 0
    d = json.loads(capsys.readouterr().out)
    assert d["units"] == "mm" and len(d["muscles"]) >= 25
