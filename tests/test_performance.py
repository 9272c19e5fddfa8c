"""Performance-driven animation (issue 18, item 5): ARKit takes from a CSV (Live Link Face) or a
video (MediaPipe's blendshape scores) played on the glb's own targets, written as a movie, a
per-frame JSON and a clip in the glb."""

from __future__ import annotations

import json
import math
import sys
from pathlib import Path

import numpy as np
import pytest

sys.path.insert(0, str(Path(__file__).parent))
from test_gltf import assert_valid, prototype_head  # noqa: E402

from adapt.cli import main  # noqa: E402
from adapt.export import glb_read, gltf, performance  # noqa: E402
from headfit.errors import HeadfitError  # noqa: E402


def _live_link(path, seconds=2.0, rate=60):
    """A Live Link Face-style take: timecode HH:MM:SS:FF.fff at ``rate``, capitalised ARKit
    columns, head rotation columns; the jaw opens and closes, the left eye blinks at 0.8–1.0 s."""
    rows = ["Timecode,BlendShapeCount,EyeBlinkLeft,EyeBlinkRight,JawOpen,MouthSmileLeft,HeadYaw,HeadPitch"]
    for i in range(int(seconds * rate)):
        t = i / rate
        s, f = divmod(i, rate)
        jaw = max(0.0, math.sin(math.pi * t / seconds))
        blink = 1.0 if 0.8 <= t < 1.0 else 0.0
        rows.append(f"10:00:{s:02d}:{f:02d}.000,52,{blink:.3f},0.000,{jaw:.3f},{0.4 * jaw:.3f},0.1,-0.05")
    path.write_text("\n".join(rows) + "\n")
    return path


def test_live_link_csv_is_read(tmp_path):
    take = performance.read_arkit_csv(_live_link(tmp_path / "take.csv"))
    assert set(take.weights) == {"eyeBlinkLeft", "eyeBlinkRight", "jawOpen", "mouthSmileLeft"}  # no head rotation
    assert len(take.times) == 120 and take.times[0] == 0.0
    np.testing.assert_allclose(np.diff(take.times), 1 / 60, atol=1e-9)  # the rate inferred from the frame field
    assert take.weights["jawOpen"].max() == pytest.approx(1.0, abs=1e-3)
    i = int(np.argmax(take.times >= 0.9))
    assert take.weights["eyeBlinkLeft"][i] == 1.0 and take.weights["eyeBlinkRight"][i] == 0.0


def test_seconds_csv_and_resampling(tmp_path):
    p = tmp_path / "s.csv"
    p.write_text("time,jawOpen,eye_blink_left\n0.0,0,0\n0.5,1.0,0.5\n1.0,0.0,2.0\n")
    take = performance.read_arkit_csv(p)
    assert take.weights["eyeBlinkLeft"][-1] == 1.0  # clipped to [0, 1]
    times, frames = take.frames(4)
    assert len(frames) == 5 and frames[1]["jawOpen"] == pytest.approx(0.5)
    smooth = take.smoothed(0.3)
    assert smooth.weights["jawOpen"][1] < 1.0 and smooth.weights["jawOpen"][0] > 0.0


@pytest.mark.parametrize("text, match", [
    ("time,foo\n0,1\n", "no ARKit-named column"),
    ("jawOpen\n0.5\n", "no time column"),
    ("time,jawOpen\n0,0.5\n0.1,abc\n", r"row 3, column jawOpen: 'abc' is not a number"),
    ("time,jawOpen\n0,0.5\n0,0.6\n", "row 3: time does not increase"),
    ("Timecode,JawOpen\n10:00:00:xx,0.5\n", "is not HH:MM:SS:FF"),
    ("", "no rows"),
])
def test_bad_csv_is_one_line(tmp_path, text, match):
    p = tmp_path / "bad.csv"
    p.write_text(text)
    with pytest.raises(HeadfitError, match=match) as e:
        performance.read_arkit_csv(p)
    assert "\n" not in str(e.value) and "bad.csv" in str(e.value)


@pytest.fixture(scope="module")
def out_dir(tmp_path_factory):
    h = prototype_head()
    if h is None:
        pytest.skip("needs the default prototype")
    d = tmp_path_factory.mktemp("perf") / "head01"
    d.mkdir()
    gltf.write_glb(h, d / "head.glb")
    return d


def test_animate_from_csv_writes_movie_json_and_clip(out_dir, tmp_path, capsys):
    take = _live_link(tmp_path / "take.csv")
    gif = tmp_path / "take.gif"
    assert main(["animate", str(out_dir), "--from-csv", str(take), "-o", str(gif), "--fps", "10",
                 "--size", "96", "--add-clip"]) == 0
    from PIL import Image, ImageSequence

    frames = [np.asarray(f.convert("RGB"), float) for f in ImageSequence.Iterator(Image.open(gif))]
    assert len(frames) == 20
    # the jaw is open at 1 s: the lower face changes; at 0 s nothing moved yet
    assert np.abs(frames[10] - frames[0])[55:80].mean() > 2 * np.abs(frames[10] - frames[0])[:30].mean()
    doc = json.loads((tmp_path / "take.json").read_text())
    assert doc["fps"] == 10 and len(doc["frames"]) == 20
    assert doc["frames"][10]["weights"]["jawOpen"] == pytest.approx(1.0, abs=0.01)
    g, _ = glb_read.read_glb(out_dir / "head.glb")
    clip = next(a for a in g["animations"] if a["name"] == "take")
    keyed = {g["nodes"][c["target"]["node"]]["name"] for c in clip["channels"]}
    assert {"skin", "teeth_lower", "mouth_socket"} <= keyed
    assert {c["target"]["path"] for c in clip["channels"]} == {"weights"}  # no joint
    assert_valid(out_dir / "head.glb")
    # again: the clip is replaced, not doubled; the movie (headfit's own) is replaced too
    assert main(["animate", str(out_dir), "--from-csv", str(take), "-o", str(gif), "--fps", "10",
                 "--size", "96", "--add-clip"]) == 0
    g, _ = glb_read.read_glb(out_dir / "head.glb")
    assert [a["name"] for a in g["animations"]].count("take") == 1


def test_animate_refuses_to_overwrite_a_users_json(out_dir, tmp_path, capsys):
    take = _live_link(tmp_path / "take.csv", seconds=0.5)
    (tmp_path / "mine.json").write_text("{}")
    assert main(["animate", str(out_dir), "--from-csv", str(take), "-o", str(tmp_path / "mine.gif")]) == 2
    assert "not written by headfit" in capsys.readouterr().err
    assert (tmp_path / "mine.json").read_text() == "{}" and not (tmp_path / "mine.gif").exists()


def test_take_from_our_own_rendered_video(out_dir, tmp_path):
    """A short clip of our own head, rendered from its ARKit targets (the jaw opens, then the
    subject's left eye blinks, then the right): MediaPipe's scores follow, on the right side."""
    from landmarks import auto

    if not auto.available():
        pytest.skip(auto.unavailable_message())
    from adapt.export.animate import load_head, write_frames

    head = load_head(out_dir)
    targets = performance.glb_targets(*glb_read.read_glb(out_dir / "head.glb"))
    frames = [{"jawOpen": 0.8 * math.sin(math.pi * i / 12) if i < 12 else 0.0,
               "eyeBlinkLeft": 1.0 if 14 <= i < 18 else 0.0, "eyeBlinkRight": 1.0 if 20 <= i < 24 else 0.0}
              for i in range(26)]
    movie = tmp_path / "own.mp4"
    write_frames(performance.render_take(head, targets, frames, size=(320, 320)), movie, fps=12)
    take = performance.take_from_video(movie)
    auto.close()
    w = take.weights
    assert len(take.times) == 26 and {"jawOpen", "eyeBlinkLeft", "eyeBlinkRight"} <= set(w)
    assert w["jawOpen"][6] > w["jawOpen"][0] + 0.1          # the open jaw is seen
    assert w["eyeBlinkLeft"][15] > w["eyeBlinkRight"][15] + 0.1  # Left is the subject's left
    assert w["eyeBlinkRight"][21] > w["eyeBlinkLeft"][21] + 0.1
    with pytest.raises(HeadfitError, match="cannot read the video"):
        performance.take_from_video(tmp_path / "take.csv")
