"""Synthetic meshes for tests, demos and benchmarks (no third-party data needed).

* :func:`sphere` — an icosphere (exact surface known: a sphere);
* :func:`face_mesh` — a face-like head: an ellipsoid with a nose, brow ridges, eye sockets,
  lips and chin as smooth bumps, with an equirectangular texture holding dark eyebrows and
  pupils (which a laser scanner loses) and reddish lips; head frame (+y up, looking along +z, mm).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np


def sphere(radius: float = 80.0, subdivisions: int = 5):
    """Icosphere ``(vertices, faces)`` centred at the origin."""
    import trimesh  # lazy: only the sphere needs it, the face and height field do not

    m = trimesh.creation.icosphere(subdivisions=subdivisions, radius=radius)
    return np.asarray(m.vertices, dtype=np.float64), np.asarray(m.faces, dtype=np.int64)


# (theta, phi, amplitude mm, sigma_theta, sigma_phi): bumps along the ellipsoid normal
_BUMPS = [
    (0.0, -0.02, 24.0, 0.09, 0.20),  # nose
    (0.0, -0.20, 6.0, 0.16, 0.06),  # nose base / upper lip
    (0.0, -0.36, 6.0, 0.25, 0.06),  # lips
    (0.0, -0.62, 8.0, 0.22, 0.12),  # chin
    (0.33, 0.17, -7.0, 0.13, 0.07),  # eye sockets
    (-0.33, 0.17, -7.0, 0.13, 0.07),
    (0.33, 0.30, 4.0, 0.16, 0.05),  # brow ridges
    (-0.33, 0.30, 4.0, 0.16, 0.05),
    (0.55, -0.15, 5.0, 0.20, 0.18),  # cheekbones
    (-0.55, -0.15, 5.0, 0.20, 0.18),
]
_RADII = np.array([75.0, 105.0, 95.0])
# paper-six-like landmarks as (theta, phi); the subject's right is -x (theta < 0)
FACE_LANDMARKS = {
    "right_eye_outer": (-0.47, 0.17),
    "right_eye_inner": (-0.19, 0.17),
    "left_eye_inner": (0.19, 0.17),
    "left_eye_outer": (0.47, 0.17),
    "upper_lip_top": (0.0, -0.28),
    "hairline": (0.0, 0.75),
    "nose_tip": (0.0, -0.02),
}


def _surface(theta, phi, nose=1.0):
    """Point on the face surface at longitude theta (0 = +z) and latitude phi.

    ``nose`` scales the nose's height (1 = 24 mm); a large nose makes a strong depth
    discontinuity (nose in front of the far cheek) in a three-quarter or profile view.
    """
    dirs = np.stack([np.cos(phi) * np.sin(theta), np.sin(phi), np.cos(phi) * np.cos(theta)], axis=-1)
    base = dirs * _RADII
    n = dirs / _RADII
    n = n / np.linalg.norm(n, axis=-1, keepdims=True)
    h = np.zeros(np.shape(theta))
    for k, (t0, p0, a, st, sph) in enumerate(_BUMPS):
        if k == 0:
            a = a * nose
        dt = np.angle(np.exp(1j * (theta - t0)))
        h = h + a * np.exp(-0.5 * ((dt / st) ** 2 + ((phi - p0) / sph) ** 2))
    return base + n * h[..., None]


def _texture(width=1024, height=512) -> np.ndarray:
    """Equirectangular texture: skin, dark eyebrows and pupils, reddish lips, darker hair cap."""
    u, v = np.meshgrid((np.arange(width) + 0.5) / width, (np.arange(height) + 0.5) / height)
    theta = u * 2 * np.pi - np.pi
    phi = (1.0 - v) * np.pi - np.pi / 2  # texture row 0 is the top (v = 1)
    img = np.ones((height, width, 3), np.float32) * np.array([0.86, 0.66, 0.56], np.float32)
    shade = 0.92 + 0.08 * np.cos(3 * theta) * np.cos(2 * phi)
    img *= shade[..., None].astype(np.float32)
    for s in (-1, 1):
        brow = ((theta - s * 0.33) / 0.14) ** 2 + ((phi - 0.31) / 0.025) ** 2 < 1
        img[brow] = (0.09, 0.06, 0.05)
        pupil = ((theta - s * 0.33) / 0.035) ** 2 + ((phi - 0.17) / 0.035) ** 2 < 1
        img[pupil] = (0.03, 0.03, 0.04)
    lips = (theta / 0.17) ** 2 + ((phi + 0.36) / 0.04) ** 2 < 1
    img[lips] = (0.72, 0.36, 0.36)
    hair = phi > 0.9
    img[hair] = (0.25, 0.17, 0.12)
    return img


@dataclass
class FaceMesh:
    vertices: np.ndarray
    faces: np.ndarray
    uv: np.ndarray
    texture: np.ndarray
    landmarks: dict = field(default_factory=dict)  # name -> (3,) point on the surface

    nose: float = 1.0

    def surface(self, theta, phi):
        return _surface(np.asarray(theta, float), np.asarray(phi, float), self.nose)


def face_mesh(n_theta: int = 160, n_phi: int = 100, texture: bool = True, nose: float = 1.0) -> FaceMesh:
    """A textured face-like head (mm, head frame), open at the poles and along the back seam."""
    theta = np.linspace(-np.pi, np.pi, n_theta + 1)
    phi = np.linspace(-np.pi / 2 + 0.15, np.pi / 2 - 0.05, n_phi + 1)
    T, Ph = np.meshgrid(theta, phi)  # rows: latitude bottom -> top
    V = _surface(T, Ph, nose).reshape(-1, 3)
    uv = np.stack([(T + np.pi) / (2 * np.pi), (Ph + np.pi / 2) / np.pi], axis=-1).reshape(-1, 2)
    idx = np.arange(V.shape[0]).reshape(Ph.shape)
    a, b, c, d = idx[:-1, :-1], idx[:-1, 1:], idx[1:, :-1], idx[1:, 1:]
    # outward normals: theta increases towards +x when facing +z, phi upwards
    F = np.concatenate([np.stack([a, b, d], -1).reshape(-1, 3), np.stack([a, d, c], -1).reshape(-1, 3)])
    lms = {k: _surface(np.array(t), np.array(p), nose) for k, (t, p) in FACE_LANDMARKS.items()}
    return FaceMesh(V, F.astype(np.int64), uv, _texture() if texture else None, lms, nose)


def height_field(rows=200, cols=200, spacing=1.0, amplitude=15.0):
    """A smooth bump surface z = f(x, y) on a grid (for direct meshing tests)."""
    y, x = np.mgrid[0:rows, 0:cols].astype(np.float64)
    x = (x - cols / 2) * spacing
    y = -(y - rows / 2) * spacing
    z = amplitude * np.exp(-(x**2 + y**2) / (2 * (0.25 * cols * spacing) ** 2))
    return np.stack([x, y, z], axis=-1)
