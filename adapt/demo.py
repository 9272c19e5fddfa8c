"""``headfit demo``: a varied head is "scanned" by the simulator, then the prototype adapted to it.

The scanned head is the prototype with a random, smooth *identity deformation* (never the
prototype itself): overall size, head width, face height, a bigger or smaller nose, a chin
pushed forwards or back, and a few smooth random bumps along the skin normals; its skin texture
is the prototype's, re-toned to a random skin colour with soft blotches. The simulator places
the landmarks as a person would click them (visible points only, with click jitter) and writes
``landmarks.json`` and the ground truth ``gt.json``.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np

from adapt.pipeline import adapt_scan, load_prototype
from adapt.scan.simulate import simulate_scan
from headfit.atomic import check_output_dir, os_errors_as_user_errors, write_marker
from landmarks.names import PAPER_SIX

#: Skin tones (linear-ish RGB in [0, 1]) the demo picks from.
SKIN_TONES = np.array([
    [0.93, 0.76, 0.66], [0.86, 0.66, 0.55], [0.76, 0.56, 0.44], [0.62, 0.44, 0.33], [0.45, 0.31, 0.23],
])


@dataclass
class Identity:
    """A smooth displacement field of the head frame (mm) defining a new identity."""

    scale: np.ndarray       # (3,) per-axis scale about the eye midpoint
    centre: np.ndarray      # (3,)
    regions: list           # (centre (3,), sigma, displacement (3,) or scale factor, kind)

    def __call__(self, points) -> np.ndarray:
        p = np.asarray(points, float)
        out = self.centre + (p - self.centre) * self.scale
        for c, sigma, val, kind in self.regions:
            w = np.exp(-((p - c) ** 2).sum(1) / (2 * sigma**2))[:, None]
            if kind == "scale":  # grow/shrink a feature about its centre
                out = out + w * (val - 1.0) * (p - c) * self.scale
            else:  # move a region
                out = out + w * np.asarray(val, float)
        return out


def random_identity(proto, seed: int = 0) -> Identity:
    """A plausible, clearly different head shape from ``proto`` (reproducible by ``seed``)."""
    rng = np.random.default_rng(seed)
    lm = proto.landmarks()
    V = np.asarray(proto.vertices, float)

    def L(name, fallback):
        return np.asarray(lm[name], float) if name in lm else np.asarray(fallback, float)

    eye_mid = 0.5 * (L("right_eye_outer", V.mean(0)) + L("left_eye_outer", V.mean(0)))
    size = rng.uniform(0.94, 1.07)
    scale = size * np.array([rng.uniform(0.93, 1.07), rng.uniform(0.95, 1.06), rng.uniform(0.95, 1.05)])
    # keep the change clearly visible: at least 4 % in some axis
    if np.abs(scale - 1).max() < 0.04:
        scale[0] *= 1.05
    nose = L("ibug31", eye_mid + [0, -35, 25])
    chin = L("ibug09", eye_mid + [0, -115, 10])
    regions = [
        (nose, 14.0, rng.choice([rng.uniform(0.8, 0.9), rng.uniform(1.12, 1.25)]), "scale"),
        (chin, 22.0, np.array([0.0, rng.uniform(-5, 3), rng.uniform(-6, 7)]), "move"),
    ]
    # cheeks out or in, brows up or down
    for side in (-1, 1):
        ck = eye_mid + [side * 40.0, -35.0, -5.0]
        regions.append((ck, 18.0, np.array([side * rng.uniform(-3, 4), 0, rng.uniform(-2, 3)]), "move"))
    regions.append((eye_mid + [0, 20, 5], 25.0, np.array([0, rng.uniform(-3, 3), rng.uniform(-3, 3)]), "move"))
    # a few smooth random bumps on the skin
    idx = rng.choice(len(V), size=6, replace=False)
    for i in idx:
        regions.append((V[i], rng.uniform(15, 30), rng.normal(scale=2.0, size=3), "move"))
    return Identity(scale=scale, centre=eye_mid, regions=regions)


def skin_texture(proto, seed: int = 0, size: int = 512) -> np.ndarray:
    """The prototype's texture re-toned to a random skin colour, with soft blotches."""
    rng = np.random.default_rng(seed + 1)
    tone = SKIN_TONES[rng.integers(len(SKIN_TONES))] * rng.uniform(0.95, 1.05, 3)
    tex = getattr(proto, "texture", None)
    if tex is None:
        base = np.ones((size, size, 3), np.float32) * 0.8
    else:
        base = np.asarray(tex, np.float32)
    ref = np.median(base.reshape(-1, 3), axis=0)
    out = base * (tone / np.maximum(ref, 1e-3))
    H, W = out.shape[:2]
    noise = cv2.GaussianBlur(rng.normal(size=(H, W)).astype(np.float32), (0, 0), max(H, W) / 60)
    noise /= max(1e-6, float(np.abs(noise).max()))
    out = out * (1 + 0.06 * noise[..., None])
    return np.clip(out, 0, 1).astype(np.float32)


def make_demo_scan(scan_dir, seed: int = 0, prototype=None, landmark_names=None, pose=None,
                   dropouts: bool = False) -> Path:
    """Simulate a scan of a varied head into ``scan_dir`` (written atomically). Returns the folder.

    ``dropouts`` (off by default, so the demo's clicks never land on a hole) turns on the
    simulator's grazing, dark-region and blob dropouts.
    """
    proto = load_prototype(prototype)
    ident = random_identity(proto, seed)
    V = ident(proto.vertices)
    faces = np.asarray(proto.faces, np.int64)
    uv = np.asarray(proto.uv, float)
    tex = skin_texture(proto, seed)
    # eyeballs in the openings so the scanner sees eyes, not holes (untextured parts get a tone)
    meshes_v, meshes_f, meshes_uv = [V], [faces], [uv]
    off = len(V)
    for name in ("eye_L", "eye_R"):
        p = (getattr(proto, "parts", {}) or {}).get(name)
        if p is None:
            continue
        pv = ident(p.vertices)
        meshes_v.append(pv)
        meshes_f.append(np.asarray(p.faces, np.int64) + off)
        # sample a bright texel so the eyes come out white-ish in the reflectance
        meshes_uv.append(np.tile([[0.999, 0.999]], (len(pv), 1)))
        off += len(pv)
    allv = np.concatenate(meshes_v)
    allf = np.concatenate(meshes_f)
    alluv = np.concatenate(meshes_uv)
    if len(meshes_v) > 1:
        tex = tex.copy()
        tex[:2, -2:] = (0.92, 0.92, 0.9)
    lm = ident(np.array(list(proto.landmarks().values())))
    names = list(proto.landmarks())
    want = PAPER_SIX if landmark_names is None else tuple(landmark_names)
    landmarks = {n: lm[i] for i, n in enumerate(names) if n in want}
    return simulate_scan(allv, allf, scan_dir, uv=alluv, texture=tex, landmarks=landmarks, seed=seed,
                         pose=pose if pose is not None else {"yaw": 8.0, "pitch": -4.0, "roll": 2.0},
                         click_jitter=0.7, dropouts=dropouts)


#: The kind of output folder :func:`run_demo` writes (``scan/`` and ``head/`` inside).
KIND = "demo"


def run_demo(out_dir, seed: int = 0, prototype=None, method=None) -> dict:
    """Simulate a scan into ``OUT/scan`` and adapt the prototype to it into ``OUT/head``."""
    out_dir = check_output_dir(out_dir, kind=KIND, parents=True)
    with os_errors_as_user_errors(out_dir):
        out_dir.mkdir(parents=True, exist_ok=True)
    write_marker(out_dir, KIND, files=[])  # headfit's from the start: a rerun may replace it
    scan = make_demo_scan(out_dir / "scan", seed=seed, prototype=prototype)
    rep = adapt_scan(scan, out_dir / "head", prototype=prototype, method=method)
    write_marker(out_dir, KIND)
    return rep
