"""Mouth corners from the relief (adapt.fit.lips) and the lower-lip band placed by the stomion."""

import numpy as np
import pytest

from adapt.fit.profile import labrale_inferius
from adapt.fit.lips import LIP_POINTS, groove_strength, lip_colour_ends, mouth_corners

#: eye corners and lip top of the synthetic face (head frame, mm): eye–lip height 65, eye
#: distance 62
LM = {"right_eye_outer": [-47.0, 65.0, 0.0], "right_eye_inner": [-15.0, 65.0, 0.0],
      "left_eye_inner": [15.0, 65.0, 0.0], "left_eye_outer": [47.0, 65.0, 0.0],
      "upper_lip_top": [0.0, 0.0, 4.0]}


def grid_mesh(zfun, h=0.5):
    xs = np.arange(-60, 60 + h / 2, h)
    ys = np.arange(-60, 80 + h / 2, h)
    gx, gy = np.meshgrid(xs, ys)
    V = np.column_stack([gx.ravel(), gy.ravel(), zfun(gx, gy).ravel()])
    nx = len(xs)
    i = np.arange(len(ys) - 1)[:, None] * nx + np.arange(nx - 1)[None]
    i = i.ravel()
    F = np.concatenate([np.column_stack([i, i + 1, i + nx]), np.column_stack([i + 1, i + nx + 1, i + nx])])
    return V, F


def lips(half_width, stomion=-6.0, open_slit=False):
    """Two lips (Gaussian ridges) meeting in a groove at y = ``stomion`` that fades out at
    ``|x| = half_width`` (over ±3 mm)."""

    def z(x, y):
        t = np.clip((np.abs(x) - (half_width - 3.0)) / 6.0, 0, 1)
        window = 0.5 + 0.5 * np.cos(np.pi * t)
        zz = window * (4.0 * np.exp(-((y - stomion - 3.0) / 2.5) ** 2) + 4.0 * np.exp(-((y - stomion + 4.0) / 3.0) ** 2))
        if open_slit:  # a slit the rays see into
            zz = np.where((np.abs(y - stomion) < 0.6) & (np.abs(x) < half_width - 4), -15.0, zz)
        return zz

    return z


@pytest.mark.parametrize("half_width", [20.0, 26.0])
def test_corners_at_the_ends_of_the_groove(half_width):
    V, F = grid_mesh(lips(half_width))
    got = mouth_corners(V, F, LM)
    assert set(LIP_POINTS) <= set(got)
    r, l = got["lips_corner_right"], got["lips_corner_left"]
    assert r[0] < 0 < l[0]
    # the groove's strength halves about where the lips' window does: within 3 mm of its end
    assert abs(-r[0] - half_width) < 3.0 and abs(l[0] - half_width) < 3.0
    # the bottom of the valley on the midline (the two lips differ, so not exactly at -6)
    yy = np.linspace(-10, -3, 701)
    bottom = yy[np.argmin(lips(half_width)(np.zeros_like(yy), yy))]
    assert abs(r[1] - bottom) < 1.0 and abs(l[1] - bottom) < 1.0
    assert abs(got["lips_stomion"][1] - bottom) < 0.5
    # a wider mouth gives wider corners, by about the difference
    if half_width == 26.0:
        narrow = mouth_corners(*grid_mesh(lips(20.0)), LM)
        assert 4.0 < (l[0] - r[0]) / 2 - (narrow["lips_corner_left"][0] - narrow["lips_corner_right"][0]) / 2 < 8.0


def test_open_slit_counts_as_groove():
    V, F = grid_mesh(lips(24.0, open_slit=True))
    got = mouth_corners(V, F, LM)
    assert abs(got["lips_corner_left"][0] - 24.0) < 3.0
    assert abs(got["lips_corner_right"][0] + 24.0) < 3.0


def test_no_lip_line_no_corners():
    V, F = grid_mesh(lambda x, y: 2.0 * np.exp(-(y / 30.0) ** 2))  # a smooth face, no lips
    assert mouth_corners(V, F, LM) == {}
    # without the landmarks it needs
    assert mouth_corners(V, F, {k: v for k, v in LM.items() if k != "upper_lip_top"}) == {}


def test_too_short_a_line_is_not_a_mouth():
    got = mouth_corners(*grid_mesh(lips(8.0)), LM)  # 16 mm wide: 0.26 eye distances
    assert "lips_stomion" in got and "lips_corner_left" not in got and "lips_corner_right" not in got


def test_groove_strength_sign():
    y = np.linspace(-10, 10, 81)
    valley = np.abs(y)[:, None] * np.ones((1, 4))
    assert groove_strength(valley, 0.25, 60.0)[40, 1] > 0
    assert groove_strength(-valley, 0.25, 60.0)[40, 1] < 0


def test_prototype_corners_near_its_landmarks():
    import prototype

    p = prototype.load_default()
    lm = p.landmarks()
    got = mouth_corners(np.asarray(p.vertices), np.asarray(p.faces), lm)
    assert np.linalg.norm(got["lips_corner_right"] - lm["ibug49"]) < 2.5
    assert np.linalg.norm(got["lips_corner_left"] - lm["ibug55"]) < 2.5
    # the prototype's slit lies between its upper and lower inner lip
    assert lm["ibug67"][1] - 1.0 <= got["lips_stomion"][1] <= lm["ibug63"][1] + 1.0


def test_labrale_band_follows_the_stomion():
    """A thin upper lip: the lips meet 0.08 d below the lip top and the lower lip's border lies
    0.13 d below it, above the fixed band (0.15–0.5 d); placed by the stomion it is found."""
    d = 60.0
    ys = np.linspace(-40, 10, 400)
    border = -0.13 * d
    # lower lip face forwards down to its border, then a sulcus sloping back
    z = np.where(ys > border, 10.0 - 0.05 * (ys - border), 10.0 - 0.9 * (border - ys))
    z = np.where(ys > -0.08 * d, 10.0 + 0.2 * (ys + 0.08 * d), z)
    lip = np.array([0.0, 0.0, np.interp(0.0, ys, z)])
    old = labrale_inferius(ys, z, lip, d)
    new = labrale_inferius(ys, z, lip, d, stomion=-0.08 * d)
    assert new is not None and abs(new[1] - border) < 1.5
    assert old is None or abs(old[1] - border) > 1.5


def textured(V, lip_half_width, stomion=-6.0, size=(280, 240)):
    """Texture coordinates of the grid (OBJ convention: v up) and a reflectance whose lips,
    redder than the skin, span ``|x| < lip_half_width`` and 5 mm either side of the stomion."""
    uv = np.column_stack([(V[:, 0] + 60) / 120, (V[:, 1] + 60) / 140])
    H, W = size
    x = (np.arange(W) + 0.5) / W * 120 - 60
    y = (1 - (np.arange(H) + 0.5) / H) * 140 - 60
    lip = (np.abs(x)[None, :] < lip_half_width) & (np.abs(y - stomion)[:, None] < 5.0)
    tex = np.where(lip[..., None], [0.62, 0.30, 0.30], [0.80, 0.62, 0.52]).astype(np.float32)
    return uv, tex


def test_groove_beyond_the_lips_colour_stops_at_the_colour():
    """A groove that runs on 12 mm beyond the coloured lips on each side (a smile line): the
    corners stop where the colour ends; without the colour the groove's ends are taken."""
    V, F = grid_mesh(lips(34.0))
    uv, tex = textured(V, 22.0)
    got = mouth_corners(V, F, LM, uv=uv, texture=tex)
    assert abs(got["lips_corner_right"][0] + 22.0) < 2.0 and abs(got["lips_corner_left"][0] - 22.0) < 2.0
    blind = mouth_corners(V, F, LM)
    assert abs(blind["lips_corner_right"][0] + 34.0) < 3.0 and abs(blind["lips_corner_left"][0] - 34.0) < 3.0
    # the corners stay on the traced line
    assert abs(got["lips_corner_right"][1] - blind["lips_corner_right"][1]) < 1.0


def test_colourless_texture_leaves_the_groove():
    V, F = grid_mesh(lips(24.0))
    uv, tex = textured(V, 0.0)  # all skin: the colour has nothing to say
    got = mouth_corners(V, F, LM, uv=uv, texture=tex)
    blind = mouth_corners(V, F, LM)
    for name in LIP_POINTS:
        assert np.allclose(got[name], blind[name])
    ys = np.arange(100)
    assert lip_colour_ends(np.full((100, 80), 0.1), np.full(80, 50), 40, 0.5, 60.0) is None
    assert lip_colour_ends(np.where((np.abs(ys - 50) < 4)[:, None] & (np.abs(np.arange(80) - 40) < 20)[None], 0.3, 0.1),
                           np.full(80, 50), 40, 0.5, 60.0) == (21, 59)


def test_implausibly_wide_a_mouth_is_refused():
    """A line 80 mm long under eyes whose outer corners lie 94 mm apart (0.85 of it; adult
    mouths 0.45–0.68): no corners, the stomion kept."""
    got = mouth_corners(*grid_mesh(lips(40.0)), LM)
    assert "lips_stomion" in got and not set(LIP_POINTS) & set(got)
    # the same line under eyes 1.2 times as far apart (0.71) is a mouth
    wide = {k: [1.2 * v[0], v[1], v[2]] if "eye" in k else v for k, v in LM.items()}
    got = mouth_corners(*grid_mesh(lips(40.0)), wide)
    assert abs(got["lips_corner_left"][0] - 40.0) < 3.0 and abs(got["lips_corner_right"][0] + 40.0) < 3.0
