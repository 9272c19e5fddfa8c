"""Offline animation (frames, gif, mp4), the glb → Head reader, and the export/animate CLIs."""

from __future__ import annotations

import json
import sys
from pathlib import Path

import numpy as np
import pytest

sys.path.insert(0, str(Path(__file__).parent))
from standin_head import standin_head  # noqa: E402
from test_gltf import EXPR, assert_valid, prototype_head  # noqa: E402

from adapt.export import animate, glb_read, gltf  # noqa: E402
from adapt.cli import main  # noqa: E402
from headfit.errors import HeadfitError  # noqa: E402


@pytest.fixture(scope="module")
def head():
    return standin_head(subdiv=3)


@pytest.fixture(scope="module")
def keyfile(tmp_path_factory):
    p = tmp_path_factory.mktemp("kf") / "smile.json"
    p.write_text(json.dumps([{"t": 0.0, "expression": "neutral"},
                             {"t": 0.25, "zygomatic_major_L": 1.0, "zygomatic_major_R": 1.0, "jaw": 0.6},
                             {"t": 0.5, "expression": "neutral"}]))
    return p


def test_keyframe_frames_follow_the_file(head, keyfile):
    times, frames = animate.keyframe_frames(head, keyfile, fps=8)
    np.testing.assert_allclose(times, np.arange(5) / 8)
    assert frames[2]["zygomatic_major_L"] == pytest.approx(1.0)
    assert frames[2]["jaw_open"] == pytest.approx(0.6)  # "jaw" is jaw_open
    assert frames[1]["zygomatic_major_L"] == pytest.approx(0.5)  # Tanguy eq. 6, linear
    assert not any(frames[0].values())


def test_png_frames_show_the_motion(head, keyfile, tmp_path):
    info = animate.animate(head, tmp_path / "frames", keyframes=keyfile, fps=8, size=(96, 80))
    files = sorted((tmp_path / "frames").glob("frame_*.png"))
    assert info["frames"] == len(files) == 5
    import cv2

    imgs = [cv2.imread(str(f)) for f in files]
    assert imgs[0].shape == (80, 96, 3)
    assert np.abs(imgs[0].astype(int) - imgs[4]).max() <= 1      # neutral at both ends
    assert np.abs(imgs[0].astype(int) - imgs[2]).sum() > 1000    # the peak differs


def ffmpeg_info(path):
    """The bundled ffmpeg's description of a movie (``ffmpeg -i``: its stderr; it exits 1
    because no output is named, which is expected)."""
    import subprocess

    import imageio_ffmpeg

    r = subprocess.run([imageio_ffmpeg.get_ffmpeg_exe(), "-hide_banner", "-i", str(path)],
                       capture_output=True, text=True, timeout=60)
    return r.stderr


def top_boxes(data: bytes):
    """The top-level ISO-BMFF box types of an mp4, in file order."""
    out, i = [], 0
    while i + 8 <= len(data):
        size, kind = int.from_bytes(data[i:i + 4], "big"), data[i + 4:i + 8].decode("latin-1")
        if size == 1:
            size = int.from_bytes(data[i + 8:i + 16], "big")
        out.append(kind)
        if size < 8:
            break
        i += size
    return out


def test_movies(head, keyfile, tmp_path):
    import cv2
    from PIL import Image

    gif = animate.animate(head, tmp_path / "a.gif", keyframes=keyfile, fps=8, size=(64, 64))
    im = Image.open(tmp_path / "a.gif")
    assert gif["frames"] == im.n_frames == 5
    assert im.info.get("comment") == b"written by headfit"
    mp4 = animate.animate(head, tmp_path / "a.mp4", keyframes=keyfile, fps=8, size=(64, 64))
    data = (tmp_path / "a.mp4").read_bytes()
    info = ffmpeg_info(tmp_path / "a.mp4")
    video = next(ln for ln in info.splitlines() if "Video:" in ln)
    assert "Video: h264" in video and "avc1" in video and "yuv420p" in video and "64x64" in video, video
    assert "comment         : written by headfit" in info
    assert b"avc1" in data[:4096]
    boxes = top_boxes(data)
    assert boxes.index("moov") < boxes.index("mdat"), boxes   # +faststart
    # how headfit will recognise its own movie: the mark near the start
    assert 0 <= data.find(b"written by headfit") < 4096
    assert not list(tmp_path.glob(".*"))                      # no temporary left
    cap = cv2.VideoCapture(str(tmp_path / "a.mp4"))
    frames = []
    while True:
        ok, img = cap.read()
        if not ok:
            break
        frames.append(img)
    assert mp4["frames"] == len(frames) == 5
    # the peak frame differs from the neutral ends: the motion survived the encoder
    assert np.abs(frames[0].astype(int) - frames[2]).sum() > 1000


def test_mp4_odd_size_is_padded_even(head, keyfile, tmp_path):
    info = animate.animate(head, tmp_path / "odd.mp4", keyframes=keyfile, fps=8, size=(65, 49))
    assert info["frame_size"] == [66, 50]
    assert "66x50" in next(ln for ln in ffmpeg_info(tmp_path / "odd.mp4").splitlines() if "Video:" in ln)


def test_mp4_encoder_failure_is_one_line(head, keyfile, tmp_path, monkeypatch, capsys):
    import imageio_ffmpeg

    fake = tmp_path / "ffmpeg"
    fake.write_text("#!/bin/sh\ncat > /dev/null\necho 'warming up' >&2\n"
                    "echo \"Unknown encoder 'libx264'\" >&2\nexit 1\n")
    fake.chmod(0o755)
    monkeypatch.setattr(imageio_ffmpeg, "get_ffmpeg_exe", lambda: str(fake))
    out = tmp_path / "m"
    out.mkdir()
    with pytest.raises(HeadfitError) as e:
        animate.animate(head, out / "x.mp4", keyframes=keyfile, fps=8, size=(32, 32))
    assert "\n" not in str(e.value) and "Unknown encoder 'libx264'" in str(e.value)
    assert str(e.value).startswith(str(out / "x.mp4"))
    assert list(out.iterdir()) == []                         # nothing half-written
    monkeypatch.setattr(animate, "load_head", lambda out: head)   # the CLI path, same head
    import adapt.export.viewer

    monkeypatch.setattr(adapt.export.viewer, "find_glb", lambda out: tmp_path / "head.glb")
    assert main(["animate", str(tmp_path), "--keyframes", str(keyfile),
                 "-o", str(out / "y.mp4"), "--size", "32"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "Unknown encoder" in err[0] and "Traceback" not in err[0], err
    assert list(out.iterdir()) == []


@pytest.mark.browser
def test_mp4_plays_in_chromium(browser, head, keyfile, tmp_path):
    """Chromium decodes the movie and plays it (an mp4v file fails here: MEDIA_ERR_SRC_NOT_SUPPORTED)."""
    import functools
    import http.server
    import threading

    info = animate.animate(head, tmp_path / "movie.mp4", keyframes=keyfile, fps=8, size=(96, 64), seconds=2.0)
    assert info["frames"] == 17
    (tmp_path / "index.html").write_text('<!doctype html><video id="v" muted playsinline src="movie.mp4"></video>')

    class Quiet(http.server.SimpleHTTPRequestHandler):
        def log_message(self, *a):
            pass

    httpd = http.server.ThreadingHTTPServer(("127.0.0.1", 0), functools.partial(Quiet, directory=str(tmp_path)))
    threading.Thread(target=httpd.serve_forever, daemon=True).start()
    try:
        page = browser.new_page()
        page.goto(f"http://127.0.0.1:{httpd.server_address[1]}/index.html")
        page.wait_for_function("(v => v.readyState >= 2 || v.error)(document.getElementById('v'))", timeout=20000)
        state = page.evaluate("(v => ({ready: v.readyState, w: v.videoWidth, h: v.videoHeight,"
                              " error: v.error && `${v.error.code} ${v.error.message}`,"
                              " can: v.canPlayType('video/mp4; codecs=\"avc1.64000b\"')}))"
                              "(document.getElementById('v'))")
        assert state["error"] is None, state
        assert state["ready"] >= 2 and (state["w"], state["h"]) == (96, 64), state
        t0 = page.evaluate("document.getElementById('v').currentTime")
        page.evaluate("document.getElementById('v').play()")
        page.wait_for_function(f"document.getElementById('v').currentTime > {t0} + 0.25", timeout=20000)
        assert page.evaluate("document.getElementById('v').error") is None
        page.close()
    finally:
        httpd.shutdown()
        httpd.server_close()


def test_bad_inputs(head, tmp_path):
    bad = tmp_path / "bad.json"
    bad.write_text("[{\"t\": 0, ")
    with pytest.raises(HeadfitError, match="bad.json"):
        animate.animate(head, tmp_path / "f", keyframes=bad)
    with pytest.raises(HeadfitError, match="movie format"):
        animate.write_frames(iter([np.zeros((4, 4, 3), np.uint8)]), tmp_path / "x.avi")
    assert not (tmp_path / "f").exists()


def test_head_from_glb_round_trip(head, tmp_path):
    p = tmp_path / "head.glb"
    gltf.write_glb(head, p, expressions=EXPR)
    assert_valid(p)
    back = animate.head_from_glb(p)
    np.testing.assert_allclose(back.vertices, head.vertices, atol=1e-4)
    np.testing.assert_array_equal(back.faces, head.faces)
    np.testing.assert_allclose(back.uv, head.uv, atol=1e-6)
    assert back.texture.shape == head.texture.shape
    err = np.abs(back.texture - head.texture)  # the skin atlas is a JPEG (quality 92, 4:4:4)
    assert err.mean() < 1.5 / 255 and np.percentile(err, 99) < 8 / 255, (err.mean(), np.percentile(err, 99))
    assert set(back.parts) == set(head.parts)
    for k, part in head.parts.items():
        assert back.parts[k].attach == part.attach
        np.testing.assert_allclose(back.parts[k].vertices, part.vertices, atol=1e-4)


def test_export_cli_obj_ply(head, tmp_path, capsys):
    gltf.write_glb(head, tmp_path / "head.glb", expressions=EXPR)
    assert_valid(tmp_path / "head.glb")
    assert main(["export", str(tmp_path), "--format", "obj", "-o", str(tmp_path / "x.obj")]) == 0
    import trimesh

    text = (tmp_path / "x.obj").read_text()
    assert "o skin" in text and "o teeth_lower" in text and "map_Kd" in (tmp_path / "x.mtl").read_text()
    assert (tmp_path / "x_texture.jpg").is_file()
    assert text.count("\nv ") == len(head.vertices) + sum(len(p.vertices) for p in head.parts.values())
    assert main(["export", str(tmp_path), "--format", "ply", "-o", str(tmp_path / "x.ply")]) == 0
    m = trimesh.load(tmp_path / "x.ply", process=False)
    assert len(m.vertices) == len(head.vertices) + sum(len(p.vertices) for p in head.parts.values())
    # a missing folder is a one-line error with exit code 2
    assert main(["export", str(tmp_path / "nope")]) == 2
    assert "no such folder" in capsys.readouterr().err


def test_cli_on_prototype(tmp_path, capsys):
    h = prototype_head()
    if h is None:
        pytest.skip("prototype.load_default() not available yet")
    gltf.write_glb(h, tmp_path / "head.glb")
    # 400 px: the textured skin covers more than cv2.remap's 32767-sample limit (see _render)
    assert main(["animate", str(tmp_path), "--expression", "happiness", "-o", str(tmp_path / "f"),
                 "--fps", "2", "--seconds", "1", "--size", "400"]) == 0
    assert len(list((tmp_path / "f").glob("*.png"))) == 3
    # posed export: the jaw drops the lower teeth with it
    assert main(["export", str(tmp_path), "--format", "obj", "-o", str(tmp_path / "s.obj"),
                 "--expression", "surprise"]) == 0
    from adapt.cli.export import posed_head

    posed = posed_head(h, "surprise")
    assert posed.parts["teeth_lower"].vertices[:, 1].mean() < h.parts["teeth_lower"].vertices[:, 1].mean() - 1
    np.testing.assert_allclose(posed.parts["teeth_upper"].vertices, h.parts["teeth_upper"].vertices)
    assert main(["export", str(tmp_path), "--format", "glb", "-o", str(tmp_path / "again.glb"),
                 "--no-animations"]) == 0
    assert_valid(tmp_path / "head.glb", tmp_path / "again.glb")
    s = glb_read.read_glb_summary(tmp_path / "again.glb")
    assert s["meshes"]["skin"]["targets"] == glb_read.read_glb_summary(tmp_path / "head.glb")["meshes"]["skin"]["targets"]
    assert main(["animate", str(tmp_path), "--expression", "nosuch", "-o", str(tmp_path / "g")]) == 2
    kf = tmp_path / "kf.json"
    kf.write_text(json.dumps([{"t": 0.0, "expression": "neutral"}, {"t": 0.5, "AU12": 0.8, "jaw": 0.2},
                              {"t": 1.0, "expression": "surprise"}]))
    assert main(["animate", str(tmp_path), "--keyframes", str(kf), "-o", str(tmp_path / "k.gif"),
                 "--fps", "4", "--size", "64"]) == 0
    from PIL import Image

    assert Image.open(tmp_path / "k.gif").n_frames == 5
    sheet = animate.expression_sheet(h, size=(64, 64))
    assert sheet.shape[1] == 4 * 64 + 5 * 6 and sheet.dtype == np.uint8


def command_parser(name):
    import argparse

    from adapt.cli import build_parser

    sub = next(a for a in build_parser()._actions if isinstance(a, argparse._SubParsersAction))
    return sub.choices[name]


def test_every_animate_option_has_help():
    import argparse

    p = command_parser("animate")
    undocumented = [a.option_strings or a.dest for a in p._actions
                    if not isinstance(a, argparse._HelpAction) and not (a.help or "").strip()]
    assert not undocumented
    assert "H.264" in p.description and "OpenCV" not in p.description
