"""``headfit landmarks suggest IMAGE…``: suggestions on plain photos (issue 17, item 4)."""

import json

import numpy as np
import pytest

from adapt.cli import main
from adapt.scan.rangeio import write_image
from landmarks import auto
from landmarks.names import IBUG68, PAPER_SIX

needs_extra = pytest.mark.skipif(not auto.available(), reason=auto.INSTALL_HINT)


@pytest.fixture(scope="module")
def face_photo():
    """The prototype's textured head rendered from the front: a face photo of our own (uint8 RGB)."""
    import prototype
    from prototype.render import render

    p = prototype.load_default()
    meshes = [{"vertices": p.vertices, "faces": p.faces, "uv": p.uv, "texture": p.texture}]
    meshes += [{"vertices": q.vertices, "faces": q.faces, "color": q.color} for q in p.parts.values() if q.color]
    return render(meshes, view="front", size=(320, 320), supersample=1)


def _grey(rgb8):
    y = rgb8.astype(np.float32) @ np.array([0.299, 0.587, 0.114], np.float32)
    return np.repeat(y[..., None], 3, axis=2).astype(np.uint8)


def _flat(rgb8, k=0.03):
    """A grey version with a contrast of ``k`` (0.03: a luminance spread of 8 levels of 255)."""
    return (_grey(rgb8).astype(np.float32) * k + 128 * (1 - k)).astype(np.uint8)


def test_normalise_grey_and_low_contrast():
    rng = np.random.default_rng(0)
    colour = rng.integers(0, 256, (40, 50, 3)).astype(np.uint8)
    out, notes = auto.normalise(colour)
    assert notes == [] and np.array_equal(out, colour)  # a normal colour image is left alone
    flat = _flat(colour, 0.1)
    out, notes = auto.normalise(flat)
    assert any("stretched" in n for n in notes) and "grey image tinted" in notes
    y = out.astype(np.float32) @ np.array([0.299, 0.587, 0.114], np.float32)
    assert np.ptp(np.percentile(y, [1, 99])) > 150  # the spread now fills most of the range
    assert (out[..., 0] >= out[..., 2]).all() and np.abs(out[..., 0].astype(int) - out[..., 2]).max() > 10


@needs_extra
@pytest.mark.parametrize("kind", ["grey", "flat"])
def test_rendered_face_grey_and_low_contrast(face_photo, kind):
    ref = auto.suggest_photo(face_photo)
    im = _grey(face_photo) if kind == "grey" else _flat(face_photo)
    s = auto.suggest_photo(im)
    assert "grey image tinted" in s.notes
    if kind == "flat":
        assert any("stretched" in n for n in s.notes)
    io = np.linalg.norm(np.subtract(ref.points["right_eye_outer"], ref.points["left_eye_outer"]))
    assert io > 50  # the render's face is framed: its eyes are far apart in pixels
    err = [np.linalg.norm(np.subtract(s.points[n], ref.points[n])) / io for n in IBUG68[17:]]
    assert np.mean(err) < 0.05, np.mean(err)
    # suggest() (scans) falls back to the normalised image when the detector misses the flat one
    assert np.linalg.norm(np.subtract(auto.suggest(im).points["right_eye_outer"],
                                      ref.points["right_eye_outer"])) / io < 0.1


@needs_extra
def test_cli_writes_beside_each_image_and_reports_misses(face_photo, tmp_path, capsys):
    write_image(tmp_path / "face.png", _grey(face_photo).astype(np.float32) / 255)
    write_image(tmp_path / "blank.png", np.full((96, 96, 3), 0.5, np.float32))
    (tmp_path / "sub").mkdir()
    write_image(tmp_path / "sub" / "flat.png", _flat(face_photo).astype(np.float32) / 255)
    rc = main(["landmarks", "suggest", str(tmp_path / "face.png"), str(tmp_path / "blank.png"),
               str(tmp_path / "sub" / "flat.png"), "--ibug"])
    out = capsys.readouterr().out
    assert rc == 2  # one face missed
    assert len([ln for ln in out.splitlines() if "blank.png" in ln]) == 1 and "no face" in out
    assert not (tmp_path / "blank.landmarks.json").exists()
    for f, image in ((tmp_path / "face.landmarks.json", "face.png"), (tmp_path / "sub" / "flat.landmarks.json",
                                                                     "flat.png")):
        d = json.loads(f.read_text())
        assert d["image"] == image and set(d["points"]) == set(PAPER_SIX) | set(IBUG68)
    # -o in a folder above the image: the image is named relative to the file's folder
    assert main(["landmarks", "suggest", str(tmp_path / "sub" / "flat.png"), "-o", str(tmp_path / "f.json")]) == 0
    d = json.loads((tmp_path / "f.json").read_text())
    assert d["image"] == "sub/flat.png" and set(d["points"]) == set(PAPER_SIX)
    x, y = d["points"]["right_eye_outer"]
    assert 0 < x < face_photo.shape[1] and 0 < y < face_photo.shape[0]
    # again: the points already there are kept (no --force)
    before = json.loads((tmp_path / "face.landmarks.json").read_text())["points"]
    assert main(["landmarks", "suggest", str(tmp_path / "face.png")]) == 0
    assert "kept 6 existing" in capsys.readouterr().out
    assert json.loads((tmp_path / "face.landmarks.json").read_text())["points"] == before


def test_cli_refusals_before_any_detection(tmp_path, capsys):
    """Refused outputs cost no detection and touch nothing (no detector needed to see them)."""
    write_image(tmp_path / "a.png", np.full((32, 32, 3), 0.5, np.float32))
    write_image(tmp_path / "b.png", np.full((32, 32, 3), 0.5, np.float32))
    (tmp_path / "mine.json").write_text('{"not": "landmarks"}')
    (tmp_path / "sub").mkdir()
    cases = [
        (["-o", str(tmp_path / "mine.json")], "not written by headfit"),  # someone else's file
        (["-o", str(tmp_path / "sub" / "x.json")], "relative to its own folder"),  # image not below it
        (["-o", str(tmp_path / "x.pts")], "JSON"),
        ([str(tmp_path / "b.png"), "-o", str(tmp_path / "x.json")], "one image"),
        ([str(tmp_path / "missing.png")], "image not found"),
    ]
    for extra, words in cases:
        args = ["landmarks", "suggest", str(tmp_path / "a.png")] + extra
        assert main(args) == 2, extra
        err = capsys.readouterr().err
        assert words in err and len(err.strip().splitlines()) == 1, (extra, err)
    assert (tmp_path / "mine.json").read_text() == '{"not": "landmarks"}'
    assert sorted(p.name for p in tmp_path.iterdir()) == ["a.png", "b.png", "mine.json", "sub"]
    # an existing landmark file of another image is not mixed with this one's points
    (tmp_path / "a.landmarks.json").write_text(json.dumps({"image": "b.png", "points": {}}))
    assert main(["landmarks", "suggest", str(tmp_path / "a.png")]) == 2
    assert "holds the landmarks of b.png" in capsys.readouterr().err
