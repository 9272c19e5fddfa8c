"""Every subcommand as a user runs it: the installed ``headfit`` in a subprocess, from a folder
outside the source tree, on a tiny generated scan.

These catch what in-process tests cannot: a module imported only by accident elsewhere, a file
missing from the package data, a dependency missing from ``pyproject.toml``. Under CI (``CI`` set,
as ``.ci/run`` is run) the package must also be a real, non-editable install.
"""

from __future__ import annotations

import json
import os
import re
import shutil
import subprocess
import sys
import time
import urllib.request
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
HEADFIT = shutil.which("headfit", path=str(Path(sys.executable).parent)) or shutil.which("headfit")

pytestmark = pytest.mark.skipif(HEADFIT is None, reason="the headfit console script is not installed")


def _env() -> dict:
    env = {k: v for k, v in os.environ.items() if k not in ("PYTHONPATH", "PYTHONSTARTUP")}
    env["PYTHONNOUSERSITE"] = "1"
    return env


def headfit(*args, cwd, timeout=300, ok=(0,)) -> subprocess.CompletedProcess:
    """Run the installed ``headfit`` with ``args`` in ``cwd``; assert exit code and no traceback."""
    p = subprocess.run([HEADFIT, *map(str, args)], cwd=cwd, env=_env(), capture_output=True, text=True,
                       timeout=timeout, stdin=subprocess.DEVNULL)
    assert p.returncode in ok, f"headfit {' '.join(map(str, args))} -> {p.returncode}\n{p.stdout}\n{p.stderr}"
    assert "Traceback" not in p.stderr, p.stderr
    return p


def test_the_package_is_installed_not_the_checkout(tmp_path):
    code = ("import adapt, landmarks, prototype, json; "
            "print(json.dumps([m.__file__ for m in (adapt, landmarks, prototype)]))")
    p = subprocess.run([sys.executable, "-c", code], cwd=tmp_path, env=_env(), capture_output=True, text=True,
                       check=True)
    files = [Path(f).resolve() for f in json.loads(p.stdout)]
    editable = [f for f in files if f.parent.parent == ROOT]  # the checkout's own adapt/__init__.py
    if os.environ.get("CI"):
        assert not editable, f"CI must test a non-editable install, got {editable}"
    elif editable:
        pytest.skip("an editable install (a developer's): the CI run tests the installed wheel")
    # the package data every command needs at run time
    pkg = {f.parent.name: f.parent for f in files}
    needed = [pkg["prototype"] / "assets" / "default" / n for n in ("prototype.json", "arrays.npz")]
    needed += [pkg["adapt"] / "export" / "static" / "viewer" / "index.html",
               pkg["adapt"] / "click" / "static" / "session.html"]
    assert [n for n in needed if not n.exists()] == []


def _serve_and_get(args, cwd, path_check) -> None:
    """Start a serving command (view, click) with --no-browser, GET its URL, stop it."""
    proc = subprocess.Popen([HEADFIT, *map(str, args), "--no-browser"], cwd=cwd, env=_env(), text=True,
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, stdin=subprocess.DEVNULL)
    try:
        url, t0, seen = None, time.time(), []
        while url is None and time.time() - t0 < 60:
            line = proc.stdout.readline()
            if not line:
                break
            seen.append(line)
            m = re.search(r"http://127\.0\.0\.1:\d+/\S*", line)
            url = m.group(0) if m else None
        assert url, "".join(seen) + proc.stderr.read() if proc.poll() is not None else "".join(seen)
        with urllib.request.urlopen(url, timeout=20) as r:
            assert r.status == 200
            assert path_check(r.read().decode("utf-8", "replace"))
    finally:
        proc.terminate()
        try:
            proc.wait(timeout=10)
        except subprocess.TimeoutExpired:
            proc.kill()
    assert "Traceback" not in (proc.stderr.read() or "")


@pytest.mark.slow
def test_every_subcommand_runs_from_the_installed_package(tmp_path):
    cwd = tmp_path / "work"
    cwd.mkdir()
    assert "headfit" in headfit("--version", cwd=cwd).stdout
    helptext = headfit("--help", cwd=cwd).stdout
    for name in ("demo", "adapt", "mesh", "simulate", "click", "landmarks", "prototype", "export", "view",
                 "animate", "batch"):
        assert name in helptext
        headfit(name, "--help", cwd=cwd)

    # demo: the whole job on a built-in demo scan
    headfit("demo", "-o", "demo", cwd=cwd)
    scan, head = cwd / "demo" / "scan", cwd / "demo" / "head"
    assert {"head.glb", "head.obj", "rig.json", "report.json", "preview.png"} <= {p.name for p in head.iterdir()}

    # mesh, simulate (of the mesh it wrote), adapt, export, animate
    headfit("mesh", scan, "-o", "target.ply", cwd=cwd)
    headfit("simulate", "target.ply", "-o", "sim", "--pose", "-10,5,0", cwd=cwd)
    assert (cwd / "sim" / "scan.json").is_file()
    headfit("adapt", scan, "-o", "out", "--no-preview", cwd=cwd)
    assert (cwd / "out" / "head.glb").is_file()
    headfit("export", "out", "--format", "obj", "-o", "exported.obj", cwd=cwd)
    assert (cwd / "exported.mtl").is_file()
    headfit("animate", "out", "--expression", "happiness", "-o", "movie.gif", "--size", "64", "--seconds", "0.2",
            cwd=cwd)
    assert (cwd / "movie.gif").stat().st_size > 0

    # landmarks: check, suggest
    headfit("landmarks", "check", scan, cwd=cwd)
    p = headfit("landmarks", "suggest", scan, cwd=cwd, ok=(0, 1, 2))
    if p.returncode == 2:  # the detector is not installed: one line with the exact install command
        assert "pip install --no-deps mediapipe==" in p.stderr and p.stderr.count("\n") == 1, p.stderr

    # prototype
    assert json.loads(headfit("prototype", "--json", cwd=cwd).stdout)
    headfit("prototype", "--render", "sheets", "--size", "96", cwd=cwd)

    # batch: a folder of scans, twice (the second reuses), no lock file left
    (cwd / "scans").mkdir()
    shutil.copytree(scan, cwd / "scans" / "a")
    headfit("batch", "scans", "-o", "batch", "-j", "1", cwd=cwd)
    headfit("batch", "scans", "-o", "batch", "-j", "1", cwd=cwd)
    assert (cwd / "batch" / "summary.csv").is_file()
    assert not (cwd / "batch" / ".headfit-batch.lock").exists()

    # the two serving commands answer on 127.0.0.1
    _serve_and_get(["view", "out"], cwd, lambda html: "<html" in html.lower())
    _serve_and_get(["click", scan, "--redo", "--no-suggest"], cwd, lambda html: "<html" in html.lower())


def test_bad_input_is_one_line_and_exit_2(tmp_path):
    p = headfit("adapt", tmp_path / "missing", "-o", tmp_path / "out", cwd=tmp_path, ok=(2,))
    assert p.stderr.count("\n") == 1 and "missing" in p.stderr
    assert not (tmp_path / "out").exists()
