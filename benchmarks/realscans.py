"""The three real scans of the real-scan benchmark, in one frame and unit, with ground truth.

``load(name)`` reads a scan from ``../shared/data`` (never copied into the repository) and
returns it in millimetres in the canonical frame of the project (DEVELOPERS.md, "Frames and
units"): +y up, the face looks along +z, +x is the subject's **left**. The canonical origin is
the file's origin, scaled and rotated (not recentred), so each transform below is a plain
``p_canonical = MM_PER_UNIT * R @ p_file``:

``leeperrysmith``  ``realscans/leeperrysmith/LeePerrySmith.glb`` (+ ``Map-COL.jpg``)
    No units in the file; 50 mm per unit (shared/README.md: about 5 cm per unit, crown to chin
    4.6 units; the annotated outer eye corners then lie 90 mm apart). The file is
    already +Y up with the face towards +Z, so ``R = I``. One geometry, identity scene transform
    (applied anyway). UV: trimesh reports ``v' = 1 - v_glTF``; the colour map lines up only as
    three.js's ``flipY`` applies it, which is texel row ``v' * H`` from the top, so the image
    convention uv is ``(u, v')`` on the unflipped JPEG.
``fran``  ``realscans/fran/fran_cut.vtk`` (+ ``fran_cut.png``)
    Metres: 1000 mm per unit. +Y up; the file's +X is roughly the face's direction, but the
    scanned face is turned 36 degrees from it (the detector's left/right landmark pairs on a
    render, median over eight pairs, rounded to a degree). So ``R = R_y(-36) @ B`` with
    ``B = [[0, 0, -1], [0, 1, 0], [1, 0, 0]]`` (+X -> +z, and file -Z, the subject's left for a
    right-handed, unmirrored scan, -> +x) and ``R_y(a)`` the right-handed rotation by ``a``
    degrees about +y. UV: VTK's v = 0 at the image bottom, so the image convention uv is
    ``(u, 1 - v)``. Read by headfit's own mesh reader (VTK's, the ``vtk`` extra).
``demoface``  ``meshmonk/DemoFace_10K.obj``
    Millimetres (the annotated outer eye corners lie 93 mm apart): 1 mm per unit. +Y up and
    the face along +Z already (the bust's shoulders are slanted, the head is not: the eyes are level in the
    file); the face is turned 4 degrees (as for fran, from the left/right pairs), so
    ``R = R_y(-4)``. No texture: flat skin colour.

Texture coordinates here follow the image convention ``(0, 0)`` = top-left of ``texture``,
``(u, v) = (x / W, y / H)`` (the brief of issue 16): note that this differs from the project's
in-memory OBJ convention (``v = 1 - y / H``); a caller that builds a ``TargetMesh`` from these
flips v.

The ground-truth landmarks are ``benchmarks/data/realscan_landmarks/<name>.json`` (canonical
frame, mm; made by ``benchmarks/annotate_realscans.py``; how, and how sure, in the README there).
"""

from __future__ import annotations

import json
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from common import require_shared

NAMES = ("leeperrysmith", "fran", "demoface")
LANDMARK_DIR = Path(__file__).resolve().parent / "data" / "realscan_landmarks"
SKIN = (0.78, 0.6, 0.5)

#: file units -> mm
MM_PER_UNIT = {"leeperrysmith": 50.0, "fran": 1000.0, "demoface": 1.0}


def _rot_y(deg: float) -> np.ndarray:
    a = np.radians(deg)
    c, s = np.cos(a), np.sin(a)
    return np.array([[c, 0.0, s], [0.0, 1.0, 0.0], [-s, 0.0, c]])


#: The yaws of DemoFace and fran: the median over eight left/right landmark pairs (eye corners,
#: brows, nostrils, mouth corners, jaw) of the detector's points on a render, of the angle of
#: the pair's vector out of the x-y plane, rounded to a degree (annotate_realscans.py prints
#: the residual yaw and roll; both are within 1.5 degrees after these).
R_DEMOFACE = _rot_y(-4.0)

R_FRAN_YAW = _rot_y(-36.0)

#: file frame -> canonical frame (rotation part)
ROTATION = {
    "leeperrysmith": np.eye(3),
    "fran": R_FRAN_YAW @ np.array([[0.0, 0.0, -1.0], [0.0, 1.0, 0.0], [1.0, 0.0, 0.0]]),
    "demoface": R_DEMOFACE,
}


@dataclass
class RealScan:
    """One real scan in millimetres, canonical frame (see the module docstring)."""

    name: str                  # "leeperrysmith" | "fran" | "demoface"
    vertices: np.ndarray       # (N, 3) float, mm, +y up, face along +z, x = subject's left
    faces: np.ndarray          # (M, 3) int
    uv: np.ndarray | None      # (N, 2) image convention: (0, 0) = top-left of `texture`
    texture: np.ndarray | None  # (H, W, 3) float RGB in [0, 1]
    colors: np.ndarray         # (N, 3) per-vertex RGB in [0, 1]
    landmarks: dict = field(default_factory=dict)  # name -> (3,) mm, canonical frame


def transform(name: str) -> np.ndarray:
    """3x3 matrix ``M`` with ``p_canonical = M @ p_file`` (scale times rotation)."""
    return MM_PER_UNIT[name] * ROTATION[name]


def read_image(path) -> np.ndarray:
    """An image file as (H, W, 3) float32 RGB in [0, 1]."""
    import cv2  # lazy: only the textured scans need it

    a = cv2.imread(str(path), cv2.IMREAD_UNCHANGED)
    if a is None:
        raise ValueError(f"{path}: cannot read the image")
    if a.ndim == 2:
        a = np.repeat(a[..., None], 3, axis=2)
    a = a[..., :3][..., ::-1]  # BGR(A) -> RGB
    scale = 65535.0 if a.dtype == np.uint16 else 255.0
    return np.ascontiguousarray(a.astype(np.float32) / scale)


def sample_texture(texture: np.ndarray, uv: np.ndarray) -> np.ndarray:
    """Bilinear samples of ``texture`` at image-convention ``uv`` (pixel centres at +0.5)."""
    h, w = texture.shape[:2]
    x = np.clip(np.asarray(uv[:, 0], float) * w - 0.5, 0, w - 1)
    y = np.clip(np.asarray(uv[:, 1], float) * h - 0.5, 0, h - 1)
    x0, y0 = np.floor(x).astype(int), np.floor(y).astype(int)
    x1, y1 = np.minimum(x0 + 1, w - 1), np.minimum(y0 + 1, h - 1)
    fx, fy = (x - x0)[:, None], (y - y0)[:, None]
    top = texture[y0, x0] * (1 - fx) + texture[y0, x1] * fx
    bot = texture[y1, x0] * (1 - fx) + texture[y1, x1] * fx
    return np.clip(top * (1 - fy) + bot * fy, 0.0, 1.0)


def _read_file(name: str, data: Path):
    """``(vertices, faces, uv image convention or None, texture or None)`` in file units."""
    import trimesh  # lazy: benchmarks only

    if name == "leeperrysmith":
        d = data / "realscans" / "leeperrysmith"
        scene = trimesh.load(d / "LeePerrySmith.glb", process=False)
        (node,) = scene.graph.nodes_geometry
        tf, geom = scene.graph[node]
        g = scene.geometry[geom]
        v = np.asarray(g.vertices, float) @ tf[:3, :3].T + tf[:3, 3]
        uv = np.asarray(g.visual.uv, float).copy()  # (u, 1 - v_glTF): row v' * H (three.js flipY)
        return v, np.asarray(g.faces, np.int64), uv, read_image(d / "Map-COL.jpg")
    if name == "fran":
        d = data / "realscans" / "fran"
        from adapt.scan.rangeio import read_mesh  # the product's reader: VTK's own (the vtk extra)

        m = read_mesh(d / "fran_cut.vtk")
        v, f, tc = m.vertices, m.faces, m.uv
        uv = np.stack([tc[:, 0], 1.0 - tc[:, 1]], axis=1)  # VTK v = 0 at the bottom
        return v, f, uv, read_image(d / "fran_cut.png")
    if name == "demoface":
        m = trimesh.load(data / "meshmonk" / "DemoFace_10K.obj", process=False)
        return np.asarray(m.vertices, float), np.asarray(m.faces, np.int64), None, None
    raise ValueError(f"unknown real scan {name!r}; expected one of {', '.join(NAMES)}")


def read_landmarks(name: str) -> dict:
    """The committed ground truth ``name -> (3,) mm`` (canonical frame), {} when absent."""
    p = LANDMARK_DIR / f"{name}.json"
    if not p.is_file():
        return {}
    doc = json.loads(p.read_text())
    return {k: np.asarray(x, float) for k, x in doc["points"].items()}


def load(name: str, data: Path | None = None) -> RealScan:
    """One real scan in mm, canonical frame, with its colours and ground-truth landmarks.

    Parameters
    ----------
    name : str
        One of :data:`NAMES`.
    data : Path, optional
        The shared data folder (default ``common.require_shared()``, which exits with a reason
        when it is missing).
    """
    data = Path(data) if data is not None else require_shared()
    v, f, uv, tex = _read_file(name, data)
    vertices = v @ transform(name).T
    if tex is not None:
        colors = sample_texture(tex, uv)
    else:
        colors = np.tile(np.asarray(SKIN, float), (len(vertices), 1))
    return RealScan(name=name, vertices=vertices, faces=f, uv=uv, texture=tex, colors=colors,
                    landmarks=read_landmarks(name))
