"""The iris coloured from the scan where it saw the eyes open (adapt.export.eyes, issue 19)."""

from __future__ import annotations

import json

import numpy as np
import pytest

from adapt.export import eyes
from adapt.export.colour import to_lab
from prototype import eyeball
from prototype import parametric_parts as pparts

CLICKS = ("right_eye_outer", "right_eye_inner", "left_eye_inner", "left_eye_outer", "upper_lip_top", "hairline")


@pytest.fixture(scope="module")
def proto():
    import prototype

    return prototype.load_default()


def _eyed_scan(folder, proto, eye_texture, skin_texture=None):
    """A simulated scan of the default prototype's skin *and* its eyeballs (one mesh, an atlas of
    the skin texture beside ``eye_texture``), clicked at the six points."""
    from adapt.scan.simulate import simulate_scan

    skin_tex = np.asarray(proto.texture if skin_texture is None else skin_texture, np.float32)
    H = skin_tex.shape[0]
    import cv2

    atlas = np.concatenate([skin_tex, cv2.resize(np.asarray(eye_texture, np.float32), (H, H))], axis=1)
    V, F, UV = [np.asarray(proto.vertices, float)], [np.asarray(proto.faces)], [np.asarray(proto.uv, float) * [0.5, 1]]
    n = len(V[0])
    for name in ("eye_R", "eye_L"):
        e = proto.parts[name]
        V.append(np.asarray(e.vertices, float))
        F.append(np.asarray(e.faces) + n)
        UV.append(np.asarray(e.uv, float) * [0.5, 1] + [0.5, 0])
        n += len(e.vertices)
    lm = {k: v.tolist() for k, v in proto.landmarks().items() if k in CLICKS}
    return simulate_scan(np.vstack(V), np.vstack(F), folder, uv=np.vstack(UV), texture=atlas, landmarks=lm, seed=0)


@pytest.mark.slow
def test_an_open_eyed_scan_paints_its_iris_colour_on_both_eyes(tmp_path, proto):
    from adapt.pipeline import adapt_scan

    blue = (0.2, 0.35, 0.6)
    scan = _eyed_scan(tmp_path / "scan", proto, eyes.iris_texture(blue, 256))
    rep = adapt_scan(scan, tmp_path / "out", prototype=proto)
    iris = rep["texture"]["iris"]
    assert set(iris) == {"eye_L", "eye_R"}
    for info in iris.values():
        assert info["open"] and info["coloured"], info
        assert info["sclera_lighter"] > eyes.SCLERA_LIGHTER
        assert np.linalg.norm(to_lab(info["colour"]) - to_lab(blue)) < 6.0, info["colour"]
    saved = json.loads((tmp_path / "out" / "report.json").read_text())
    assert saved["texture"]["iris"]["eye_L"]["coloured"]


@pytest.mark.slow
def test_closed_eyes_keep_the_prototype_iris(tmp_path, proto):
    """Eyes the scanner saw as skin (closed lids): no colour, and the reason said."""
    from adapt.pipeline import adapt_scan

    tone = np.median(np.asarray(proto.texture, np.float32).reshape(-1, 3), axis=0)
    shut = np.tile(tone, (64, 64, 1))
    scan = _eyed_scan(tmp_path / "scan", proto, shut)
    rep = adapt_scan(scan, tmp_path / "out", prototype=proto)
    for info in rep["texture"]["iris"].values():
        assert not info["open"] and not info["coloured"]
        assert "closed" in info["reason"] or "sclera" in info["reason"], info


@pytest.mark.slow
def test_a_closed_eyed_scans_lid_colour_is_not_baked_on_open_lids(tmp_path, proto):
    """Closed eyes in the scan (skin over the iris): the colour the scan shows over the lids
    (here a green paint) is not baked; the fill paints them."""
    import cv2

    from adapt.export import texture as tx
    from adapt.pipeline import adapt_scan

    tex = np.asarray(proto.texture, np.float32).copy()
    H = tex.shape[0]
    tri, _, _ = tx.texel_map(proto.uv, proto.faces, (H, H))
    lids = eyes.lid_vertices(proto.masks, proto.faces, len(proto.vertices), rings=0)
    on_lids = (tri >= 0) & lids[np.asarray(proto.faces)[np.maximum(tri, 0)]].all(-1)
    tex[on_lids] = (0.1, 0.8, 0.1)
    tone = np.median(np.asarray(proto.texture, np.float32).reshape(-1, 3), axis=0)
    scan = _eyed_scan(tmp_path / "scan", proto, np.tile(tone, (64, 64, 1)), skin_texture=tex)
    rep = adapt_scan(scan, tmp_path / "out", prototype=proto, texture_size=512)
    assert rep["texture"]["eyes_closed_in_scan"]
    atlas = cv2.imread(str(tmp_path / "out" / "head_texture.jpg"))[..., ::-1].astype(np.float32) / 255
    small = cv2.resize(on_lids.astype(np.uint8), atlas.shape[1::-1], interpolation=cv2.INTER_NEAREST) > 0
    mean = atlas[small].mean(0)
    assert small.sum() > 200 and mean[0] > mean[1] + 0.05, mean  # skin (red over green), not the paint


def test_an_eye_narrowed_to_a_dark_slit_gives_no_colour():
    dark = np.tile([0.06, 0.05, 0.05], (60, 1))
    rgb, info = eyes.iris_colour(dark, np.tile([0.08, 0.06, 0.06], (30, 1)), [0.7, 0.5, 0.45])
    assert rgb is None and "sclera" in info["reason"]


def test_highlights_do_not_set_the_iris_colour():
    brown = np.tile([0.3, 0.18, 0.1], (50, 1))
    glint = np.tile([0.97, 0.97, 0.97], (8, 1))
    rgb, _ = eyes.iris_colour(np.vstack([brown, glint]), np.tile([0.85, 0.84, 0.82], (20, 1)), [0.8, 0.6, 0.5])
    np.testing.assert_allclose(rgb, brown[0], atol=1e-6)


def test_eyeball_frame_needs_the_polar_layout():
    V, F, uv = pparts.eyeball("L")
    c, g, r = eyes.eyeball_frame(V, uv)
    np.testing.assert_allclose(g, [0, 0, 1], atol=1e-9)
    assert eyes.eyeball_frame(V, np.random.default_rng(0).random(uv.shape)) is None
    # turned and moved, the frame follows
    R = np.array([[np.cos(0.3), 0, np.sin(0.3)], [0, 1, 0], [-np.sin(0.3), 0, np.cos(0.3)]])
    c2, g2, r2 = eyes.eyeball_frame(V @ R.T + [5.0, 1.0, 2.0], uv)
    np.testing.assert_allclose(g2, R @ [0, 0, 1], atol=1e-9)
    np.testing.assert_allclose(c2, R @ c + [5.0, 1.0, 2.0], atol=1e-9)
    assert r2 == pytest.approx(r)


def test_the_redrawn_iris_keeps_sclera_and_pupil():
    t = eyes.iris_texture((0.1, 0.5, 0.2), 256)
    base = eyeball.eye_texture(256)
    np.testing.assert_allclose(t[0, 0], base[0, 0])  # sclera
    np.testing.assert_allclose(t[128, 128], base[128, 128])  # pupil
    assert t.shape == (256, 256, 3)
