"""The eyeball's texture layout and its default iris: light enough for the pipeline to import.

The eyeball (:func:`prototype.parametric_parts.eyeball`) is a sphere looking along its gaze; its
texture coordinates are polar round the gaze, ``uv`` radius ``0.5 * angle / EYE_BACK``, so the
iris and the pupil are concentric disks round (0.5, 0.5). The adaptation redraws the iris in
the person's colour (:mod:`adapt.export.eyes`) from this module alone: the builder modules of
the parametric head take seconds to import.
"""

from __future__ import annotations

import numpy as np

EYE_RADIUS = 12.0                                # eyeball: 24 mm diameter
IRIS_ANGLE = np.arcsin(6.0 / EYE_RADIUS)         # iris ~12 mm across
PUPIL_ANGLE = np.arcsin(2.0 / EYE_RADIUS)        # pupil ~4 mm across (rest, room light)
EYE_BACK = np.radians(170.0)                     # the sphere stops short of its back pole


def texel_angles(size: int):
    """``(polar, azimuth)`` (size, size) of every texel centre of a ``size``² eye texture: its
    angle from the gaze on the ball and its angle round it (image rows from the top, v up)."""
    yy, xx = np.mgrid[0:size, 0:size]
    u = (xx + 0.5) / size
    v = 1.0 - (yy + 0.5) / size
    return np.hypot(u - 0.5, v - 0.5) / 0.5 * EYE_BACK, np.arctan2(v - 0.5, u - 0.5)


def eye_texture(size=512):
    """Sclera, iris and pupil in the eyeball UVs (polar round the gaze: texture radius
    ``0.5 * angle / EYE_BACK``), RGB in [0, 1].

    The iris is grey-brown with the structure an eye shows at a glance: radial fibres (sums of
    angular waves whose phase drifts with the radius, from a fixed seed), a lighter collarette
    ring a third of the way out, a dark limbal ring at its edge; the pupil is black; the sclera
    off-white, a little darker towards the back. Every edge is antialiased over one texel.
    """
    r, ang = texel_angles(size)
    texel = EYE_BACK / (0.5 * size)                           # one texel, as an angle

    def inside(edge):  # 1 inside the angle ``edge``, 0 outside, a one-texel ramp between
        return np.clip((edge - r) / texel + 0.5, 0.0, 1.0)[..., None]

    sclera = np.array([0.93, 0.91, 0.88], np.float32) - 0.06 * np.clip(r / EYE_BACK, 0, 1)[..., None]
    t = np.clip((r - PUPIL_ANGLE) / (IRIS_ANGLE - PUPIL_ANGLE), 0, 1)  # 0 at the pupil, 1 at the limbus
    rng = np.random.default_rng(7)
    fibres = np.zeros_like(r)
    for k, a in zip(np.concatenate([rng.integers(5, 15, 3), rng.integers(20, 90, 6)]),
                    np.concatenate([rng.uniform(0.05, 0.09, 3), rng.uniform(0.02, 0.05, 6)])):
        fibres += a * np.sin(k * ang + rng.uniform(0, 2 * np.pi) + 3.0 * t * rng.uniform(-1, 1))
    collarette = 0.12 * np.exp(-((t - 0.3) / 0.07) ** 2)
    limbus = np.clip((t - 0.82) / 0.18, 0, 1) ** 1.5
    base = np.array([0.36, 0.27, 0.18], np.float32)
    iris = (base * (1.0 + fibres + collarette - 0.25 * t)[..., None]) * (1.0 - 0.55 * limbus)[..., None]
    img = sclera + inside(IRIS_ANGLE) * (iris - sclera)
    img = img + inside(PUPIL_ANGLE) * (np.array([0.03, 0.03, 0.03]) - img)
    return np.clip(img, 0, 1).astype(np.float32)
