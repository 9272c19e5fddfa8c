"""The house's rules, checked on the source: floors and no import circles (import-linter's
contracts in pyproject.toml), no file over 800 lines, no function over 100, every lazy import
with its reason, one cache policy, one ``face_normals``.

These read the package's own files (found through the installed package, so they run against
what is installed) and fail on a new violation.
"""

from __future__ import annotations

import ast
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

import adapt
import headfit
import landmarks
import prototype

ROOT = Path(__file__).resolve().parents[1]
PACKAGES = [Path(m.__file__).parent for m in (headfit, prototype, landmarks, adapt)]
MAX_FILE_LINES = 800
MAX_FUNCTION_LINES = 100


def _sources():
    for pkg in PACKAGES:
        for p in sorted(pkg.rglob("*.py")):
            yield p, p.read_text(encoding="utf-8")


def test_import_contracts_hold():
    exe = shutil.which("lint-imports", path=str(Path(sys.executable).parent)) or shutil.which("lint-imports")
    if exe is None:
        pytest.skip("import-linter is not installed (it is in the 'test' extra)")
    # the contracts are read from the checkout's pyproject.toml; the code analysed is the one
    # importable here (the installed package)
    r = subprocess.run([exe, "--config", str(ROOT / "pyproject.toml")], capture_output=True, text=True,
                       cwd=Path(__file__).parent)
    assert r.returncode == 0, r.stdout[-4000:] + r.stderr[-2000:]
    assert "0 broken" in r.stdout


def test_no_file_is_longer_than_800_lines():
    long = [(str(p), n) for p, s in _sources() if (n := len(s.splitlines())) > MAX_FILE_LINES]
    assert long == []


def test_no_function_is_longer_than_100_lines():
    long = []
    for p, s in _sources():
        for node in ast.walk(ast.parse(s)):
            if isinstance(node, (ast.FunctionDef, ast.AsyncFunctionDef)):
                n = node.end_lineno - node.lineno + 1
                if n > MAX_FUNCTION_LINES:
                    long.append((str(p), node.name, n))
    assert long == []


def test_every_lazy_import_says_why():
    """A function-level import is for start-up speed or an optional extra, and says so with a
    ``# lazy: ...`` comment on its line or the line above. The command modules (``adapt/cli``)
    import heavy modules inside ``run`` by the rule their package docstring states."""
    cli = Path(adapt.__file__).parent / "cli"
    missing = []
    for p, s in _sources():
        if cli in p.parents:
            continue
        lines = s.splitlines()
        for node in ast.walk(ast.parse(s)):
            if not isinstance(node, (ast.FunctionDef, ast.AsyncFunctionDef)):
                continue
            for sub in ast.walk(node):
                if isinstance(sub, (ast.Import, ast.ImportFrom)) and sub.col_offset > 0:
                    here = lines[sub.lineno - 1]
                    above = lines[sub.lineno - 2] if sub.lineno > 1 else ""
                    block = [lines[i] for i in range(max(0, sub.lineno - 4), sub.lineno)]
                    if "# lazy" not in here and "# lazy" not in above and not any("# lazy" in b for b in block):
                        missing.append(f"{p}:{sub.lineno}: {here.strip()}")
    assert missing == []


def test_one_cache_policy_and_no_stamping():
    bad = []
    for p, s in _sources():
        if p.name == "memo.py":
            continue
        for i, line in enumerate(s.splitlines(), 1):
            code = line.split("#", 1)[0]
            if "object.__setattr__" in code:
                bad.append(f"{p}:{i}: {line.strip()}")
    assert bad == []


def test_one_face_normals():
    defs = [str(p) for p, s in _sources() for node in ast.walk(ast.parse(s))
            if isinstance(node, ast.FunctionDef) and node.name == "face_normals"]
    assert len(defs) == 1 and defs[0].endswith("triangles.py"), defs


def test_the_ground_floor_imports_no_higher_floor():
    """Belt and braces beside import-linter (which may be missing on a developer's machine)."""
    bad = []
    for p in sorted(PACKAGES[0].rglob("*.py")):
        for node in ast.walk(ast.parse(p.read_text(encoding="utf-8"))):
            names = ([a.name for a in node.names] if isinstance(node, ast.Import)
                     else [node.module or ""] if isinstance(node, ast.ImportFrom) and node.level == 0 else [])
            bad += [f"{p}: {n}" for n in names if n.split(".")[0] in ("adapt", "landmarks", "prototype")]
    assert bad == []


def test_adapting_a_scan_never_imports_the_prototype_builders():
    """The parametric head's builder modules (prototype.parametric*, prototype.build) compute
    their tables at import, seconds of it: the pipeline and the command line must not need them
    (the committed prototype is loaded from its files)."""
    code = ("import sys, adapt.pipeline, adapt.cli.adapt; "
            "print(sorted(m for m in sys.modules if m.startswith(('prototype.parametric', 'prototype.build'))))")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True).stdout
    assert out.strip() == "[]", out


def test_adapting_a_scan_never_imports_trimesh(tmp_path):
    """trimesh takes about a second to import (networkx, its exchange formats): a range scan's
    adaptation and its outputs need none of it (triangle geometry is headfit.triangles')."""
    from adapt.scan.simulate import simulate_scan
    from adapt.testdata import face_mesh

    fm = face_mesh()
    scan = simulate_scan(fm.vertices, fm.faces, tmp_path / "scan", uv=fm.uv, texture=fm.texture,
                         landmarks=fm.landmarks, seed=0)
    code = ("import sys; from adapt.pipeline import adapt_scan; "
            f"adapt_scan({str(scan)!r}, {str(tmp_path / 'out')!r}); print('trimesh' in sys.modules)")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True).stdout
    assert out.strip().splitlines()[-1] == "False", out
