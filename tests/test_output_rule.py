"""The output rule (headfit.atomic): headfit never deletes or overwrites what it did not write.

Each case runs the command as the CLI does (``adapt.cli.main``) and asserts the exact files left
afterwards: the input intact, the user's files intact, the exit code, one stderr line and no
traceback. A scan made once by the project's own simulator serves every case.
"""

from __future__ import annotations

import errno
import hashlib
import os
import shutil
from pathlib import Path

import pytest

from adapt.cli import main


@pytest.fixture(scope="module")
def demo_scan(tmp_path_factory) -> Path:
    from adapt.demo import make_demo_scan

    return make_demo_scan(tmp_path_factory.mktemp("src") / "scan")


@pytest.fixture()
def scan(demo_scan, tmp_path) -> Path:
    """A private copy of the demo scan (a case may not touch the others')."""
    dst = tmp_path / "scan"
    shutil.copytree(demo_scan, dst)
    return dst


def tree(root) -> dict:
    """Every file and folder under ``root`` with a hash of its content (folders: None)."""
    root = Path(root)
    return {p.relative_to(root).as_posix(): (hashlib.sha256(p.read_bytes()).hexdigest() if p.is_file() else None)
            for p in sorted(root.rglob("*"))}


def refused(capsys, argv, message, where) -> None:
    """``headfit argv`` exits 2 with one line containing ``message`` and leaves ``where`` as it was."""
    before = tree(where)
    assert main([str(a) for a in argv]) == 2, argv
    err = capsys.readouterr().err
    assert message in err, err
    assert err.count("\n") == 1 and "Traceback" not in err, err
    assert tree(where) == before, argv


# --- adapt ------------------------------------------------------------------------------------
def test_adapt_into_its_own_input_is_refused(scan, tmp_path, capsys):
    refused(capsys, ["adapt", scan, "-o", scan], "is the input", tmp_path)


def test_adapt_into_a_folder_holding_the_input_is_refused(scan, tmp_path, capsys):
    inner = tmp_path / "parent" / "inner"
    inner.mkdir(parents=True)
    shutil.move(scan, inner / "scan")
    (tmp_path / "parent" / "mine.txt").write_text("mine")
    refused(capsys, ["adapt", inner / "scan", "-o", tmp_path / "parent"], "holds the input", tmp_path)


def test_adapt_into_a_folder_inside_the_input_is_refused(scan, tmp_path, capsys):
    refused(capsys, ["adapt", scan, "-o", scan / "out"], "lies inside the input", tmp_path)


def test_adapt_into_a_users_folder_is_refused(scan, tmp_path, capsys):
    mine = tmp_path / "myfolder"
    (mine / "sub").mkdir(parents=True)
    (mine / "notes.txt").write_text("mine")
    refused(capsys, ["adapt", scan, "-o", mine], "did not write (notes.txt, sub/)", tmp_path)


def test_adapt_onto_a_file_is_refused_and_nothing_is_hidden(scan, tmp_path, capsys):
    (tmp_path / "precious.txt").write_text("precious")
    refused(capsys, ["adapt", scan, "-o", tmp_path / "precious.txt"], "is a file", tmp_path)
    assert not list(tmp_path.glob(".precious*"))


@pytest.mark.parametrize("out", [".", ".."])
def test_adapt_into_the_current_folder_or_its_parent_is_refused(scan, tmp_path, capsys, monkeypatch, out):
    work = tmp_path / "work"
    work.mkdir()
    (work / "mine.txt").write_text("mine")
    monkeypatch.chdir(work)
    refused(capsys, ["adapt", scan, "-o", out], "-o", tmp_path)


def test_adapt_with_a_missing_parent_is_refused(scan, tmp_path, capsys):
    refused(capsys, ["adapt", scan, "-o", tmp_path / "nowhere" / "out"], "does not exist", tmp_path)


def test_adapt_into_an_unwritable_folder_is_one_line(scan, tmp_path, capsys, monkeypatch):
    # as root every folder is writable, so the operating system's answer is played here
    import tempfile

    def denied(*a, **k):
        raise PermissionError(errno.EACCES, "Permission denied", str(tmp_path))

    monkeypatch.setattr(tempfile, "mkdtemp", denied)
    refused(capsys, ["adapt", scan, "-o", tmp_path / "out"], "Permission denied", tmp_path)


def test_adapt_on_a_full_disk_leaves_nothing_half_written(scan, tmp_path, capsys, monkeypatch):
    import headfit.atomic as atomic

    real = os.fsync
    calls = []

    def full(fd):
        calls.append(fd)
        if len(calls) > 2:  # the third file of the output folder does not fit
            raise OSError(errno.ENOSPC, "No space left on device")
        return real(fd)

    monkeypatch.setattr(atomic.os, "fsync", full)
    refused(capsys, ["adapt", scan, "-o", tmp_path / "out", "--no-preview"], "No space left on device", tmp_path)


def test_adapt_replaces_its_own_output_but_not_a_file_a_user_added(scan, tmp_path, capsys):
    out = tmp_path / "out"
    assert main(["adapt", str(scan), "-o", str(out), "--no-preview"]) == 0
    first = tree(out)
    assert ".headfit-output" in first and "head.glb" in first
    assert main(["adapt", str(scan), "-o", str(out), "--no-preview"]) == 0  # a rerun replaces it
    assert set(tree(out)) == set(first)
    (out / "notes.txt").write_text("my notes on this head")
    capsys.readouterr()
    refused(capsys, ["adapt", scan, "-o", out, "--no-preview"], "did not write (notes.txt)", tmp_path)


def test_adapt_does_not_replace_a_headfit_output_of_another_kind(scan, tmp_path, capsys, demo_scan):
    other = tmp_path / "other_scan"
    shutil.copytree(demo_scan, other)  # a simulated scan folder: headfit's, but a scan, not a head
    refused(capsys, ["adapt", scan, "-o", other], "earlier headfit 'scan' output", tmp_path)


# --- mesh, export -----------------------------------------------------------------------------
def test_mesh_never_replaces_a_users_file(scan, tmp_path, capsys):
    (tmp_path / "user.ply").write_text("my own mesh")
    refused(capsys, ["mesh", scan, "-o", tmp_path / "user.ply"], "not written by headfit", tmp_path)
    (tmp_path / "t.mtl").write_text("my own material")
    refused(capsys, ["mesh", scan, "-o", tmp_path / "t.obj"], "not written by headfit", tmp_path)
    refused(capsys, ["mesh", scan, "-o", scan / "target.ply"], "lies inside the input", tmp_path)


def test_mesh_replaces_its_own_files(scan, tmp_path, capsys):
    for _ in range(2):
        assert main(["mesh", str(scan), "-o", str(tmp_path / "t.obj")]) == 0
        assert main(["mesh", str(scan), "-o", str(tmp_path / "t.ply")]) == 0
    assert {"t.obj", "t.mtl", "t.png", "t.ply"} <= set(tree(tmp_path))


def test_export_never_replaces_a_users_file(scan, tmp_path, capsys):
    out = tmp_path / "out"
    assert main(["adapt", str(scan), "-o", str(out), "--no-preview"]) == 0
    (tmp_path / "mine.glb").write_bytes(b"glTF my own")
    capsys.readouterr()
    refused(capsys, ["export", out, "-o", tmp_path / "mine.glb"], "not written by headfit", tmp_path)
    for fmt in ("glb", "obj", "ply"):  # its own files, twice: the rerun replaces them
        for _ in range(2):
            assert main(["export", str(out), "--format", fmt, "-o", str(tmp_path / f"e.{fmt}")]) == 0
    assert main(["export", str(out)]) == 0 and main(["export", str(out)]) == 0
    capsys.readouterr()
    refused(capsys, ["export", out, "-o", out / "head.glb"], "is the input", tmp_path)


# --- demo, simulate, prototype --render -------------------------------------------------------
def test_demo_never_replaces_a_users_folder(tmp_path, capsys):
    mine = tmp_path / "mine"
    mine.mkdir()
    (mine / "notes.txt").write_text("mine")
    refused(capsys, ["demo", "-o", mine], "did not write (notes.txt)", tmp_path)


def test_simulate_never_replaces_a_users_folder_or_its_input(tmp_path, capsys):
    from adapt.scan.rangeio import write_mesh_ply
    from adapt.testdata import face_mesh

    m = face_mesh(n_theta=40, n_phi=30, texture=False)
    (tmp_path / "meshes").mkdir()
    write_mesh_ply(tmp_path / "meshes" / "face.ply", m.vertices, m.faces)
    (tmp_path / "mine").mkdir()
    (tmp_path / "mine" / "a.txt").write_text("mine")
    refused(capsys, ["simulate", tmp_path / "meshes" / "face.ply", "-o", tmp_path / "mine"], "did not write",
            tmp_path)
    refused(capsys, ["simulate", tmp_path / "meshes" / "face.ply", "-o", tmp_path / "meshes"], "holds the input",
            tmp_path)


def test_prototype_render_never_replaces_a_users_folder(tmp_path, capsys):
    (tmp_path / "sheets").mkdir()
    (tmp_path / "sheets" / "a.png").write_bytes(b"mine")
    refused(capsys, ["prototype", "--render", tmp_path / "sheets"], "did not write (a.png)", tmp_path)


# --- landmark files ---------------------------------------------------------------------------
def test_landmark_files_keep_the_previous_version(scan, tmp_path, capsys):
    import landmarks.io as lio

    original = (scan / "landmarks.json").read_bytes()
    lio._WRITTEN.discard(os.path.abspath(scan / "landmarks.json"))
    assert main(["landmarks", "swap", str(scan / "landmarks.json")]) == 0
    assert (scan / "landmarks.json.~1~").read_bytes() == original
    assert main(["landmarks", "swap", str(scan / "landmarks.json")]) == 0  # same process: one backup
    assert sorted(p.name for p in scan.glob("landmarks.json*")) == ["landmarks.json", "landmarks.json.~1~"]
    lio._WRITTEN.clear()  # a new process: the user's file since then gets a second backup
    (scan / "landmarks.json.~1~").write_bytes(b"an older backup")
    assert main(["landmarks", "swap", str(scan / "landmarks.json")]) == 0
    assert (scan / "landmarks.json.~1~").read_bytes() == b"an older backup"  # never overwritten
    assert (scan / "landmarks.json.~2~").is_file()


def test_click_keeps_the_previous_landmarks_file(scan):
    import landmarks.io as lio
    from adapt.click.session import ClickSession

    lio._WRITTEN.clear()
    original = (scan / "landmarks.json").read_bytes()
    sess = ClickSession([scan], redo=True, suggest=False)
    try:
        sess.save(0, {"hairline": [10.0, 12.0]})
        sess.save(0, {"hairline": [11.0, 12.0]})
    finally:
        sess.close()
    assert (scan / "landmarks.json.~1~").read_bytes() == original
    assert not (scan / "landmarks.json.~2~").exists()


def test_animate_never_replaces_a_users_movie_or_folder(scan, tmp_path, capsys):
    out = tmp_path / "out"
    assert main(["adapt", str(scan), "-o", str(out), "--no-preview"]) == 0
    (tmp_path / "mine.gif").write_bytes(b"GIF89a my own")
    (tmp_path / "frames").mkdir()
    (tmp_path / "frames" / "a.png").write_bytes(b"mine")
    capsys.readouterr()
    args = ["--expression", "happiness", "--size", "32", "--seconds", "0.1"]
    refused(capsys, ["animate", out, "-o", tmp_path / "mine.gif", *args], "not written by headfit", tmp_path)
    refused(capsys, ["animate", out, "-o", tmp_path / "frames", *args], "did not write (a.png)", tmp_path)
    refused(capsys, ["animate", out, "-o", out, *args], "holds the input", tmp_path)
    for name in ("movie.gif", "movie.mp4", "frames2"):  # its own: a rerun replaces it
        for _ in range(2):
            assert main(["animate", str(out), "-o", str(tmp_path / name), *args]) == 0
