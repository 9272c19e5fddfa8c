"""A range scanner that is not ``headfit simulate``: to judge the adaptation on scans our own
simulator did not make (issue 16).

What differs from :mod:`adapt.scan.simulate`, on purpose:

* **projection**: an orthographic laser grid (parallel rays along −z, as a sweeping stripe
  scanner sees the face), not a pinhole camera; range written as an XYZ float EXR;
* **dropouts**: a grazing-angle cut at 65° (not the simulator's model), a shadow test against
  a light off to the side (the laser's shadow beside the nose and under the lip), and random
  speckle;
* **reflectance**: Lambertian shading of the skin colour under that light, at twice the range
  grid's resolution, so what a person clicks on is shaded, not flat albedo;
* **rays**: trimesh's ray queries, not :mod:`headfit.rays`.

``scan(vertices, faces, colors, out_dir, landmarks=...)`` writes a scan folder headfit reads
(``range.exr``, ``reflectance.png``, ``scan.json``, ``landmarks.json`` with the clicks) and
returns the ground truth in the scan's frame.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np

GRAZING_DEG = 65.0
SPECKLE = 0.004
LIGHT = np.array([-0.45, 0.35, 0.82])  # from the subject's right, above, in front


def _rotation(yaw_deg: float, pitch_deg: float) -> np.ndarray:
    y, p = np.radians([yaw_deg, pitch_deg])
    Ry = np.array([[np.cos(y), 0, np.sin(y)], [0, 1, 0], [-np.sin(y), 0, np.cos(y)]])
    Rx = np.array([[1, 0, 0], [0, np.cos(p), -np.sin(p)], [0, np.sin(p), np.cos(p)]])
    return Rx @ Ry


def _cast(mesh, xs, ys, z0):
    """First hits of rays along −z through the grid (xs, ys); returns (hit mask, points, tri)."""
    X, Y = np.meshgrid(xs, ys)
    origins = np.c_[X.ravel(), Y.ravel(), np.full(X.size, z0)]
    dirs = np.tile([0.0, 0.0, -1.0], (len(origins), 1))
    loc, ray, tri = mesh.ray.intersects_location(origins, dirs, multiple_hits=False)
    pts = np.full((len(origins), 3), np.nan)
    tris = np.full(len(origins), -1)
    pts[ray], tris[ray] = loc, tri
    return ~np.isnan(pts[:, 0]), pts, tris, X.shape


def _texture_colours(texture, uv, faces, tri, bary):
    """Colours of the hit points from a texture image: the hit's uv (barycentric blend of its
    triangle's corners; (0, 0) = the image's top-left) sampled bilinearly."""
    import cv2

    h, w = texture.shape[:2]
    st = np.einsum("nk,nkc->nc", bary, np.asarray(uv, float)[faces[tri]])
    n, cols = len(st), 1024  # remap's maps must stay under 32767 in each dimension
    pad = -n % cols
    mx = np.r_[st[:, 0] * w - 0.5, np.zeros(pad)].astype(np.float32).reshape(-1, cols)
    my = np.r_[st[:, 1] * h - 0.5, np.zeros(pad)].astype(np.float32).reshape(-1, cols)
    col = cv2.remap(np.asarray(texture, np.float32), mx, my, cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE)
    return col.reshape(-1, 3)[:n].astype(float)


def scan(vertices, faces, colors, out_dir, landmarks: dict, click_names, pose=(0.0, 0.0),
         spacing: float = 1.0, seed: int = 0, click_jitter_px: float = 0.7, uv=None, texture=None) -> dict:
    """Scan a head mesh (mm, +y up, looking along +z) into ``out_dir``.

    Parameters
    ----------
    vertices, faces, colors : the head (colours (N, 3) in [0, 1] per vertex)
    landmarks : dict of str to (3,) points on the head (mm), the ground truth
    click_names : the landmarks written to ``landmarks.json`` as a person's clicks
    pose : (yaw, pitch) of the head in degrees
    spacing : range grid spacing (mm)
    uv, texture : per-vertex texture coordinates ((0, 0) = top-left) and an (H, W, 3) RGB
        image in [0, 1]: the reflectance samples the texture instead of ``colors``

    Returns
    -------
    dict
        ``{"points": ground truth in the scan frame (mm), "visible": names clicked}``.
    """
    import cv2
    import trimesh

    from adapt.scan.rangeio import write_range_image

    rng = np.random.default_rng(seed)
    R = _rotation(*pose)
    V = np.asarray(vertices, float) @ R.T
    mesh = trimesh.Trimesh(V, faces, process=False)
    lo, hi = V.min(0), V.max(0)
    xs = np.arange(lo[0] - 5, hi[0] + 5, spacing)
    ys = np.arange(hi[1] + 5, lo[1] - 5, -spacing)  # rows top to bottom
    z0 = hi[2] + 100.0
    hit, pts, tri, shape = _cast(mesh, xs, ys, z0)
    # a scanner sees either side of a surface: the mesh's winding (fran's faces point inwards)
    # must not decide what it measures
    n = mesh.face_normals[np.maximum(tri, 0)]
    grazing = np.degrees(np.arccos(np.clip(np.abs(n[:, 2]), 0, 1))) > GRAZING_DEG
    # the laser's shadow: points the light cannot reach
    light = LIGHT / np.linalg.norm(LIGHT)
    probe = np.flatnonzero(hit)
    shadow = np.zeros(len(pts), bool)
    if len(probe):
        origins = pts[probe] + light * 0.05
        shadow[probe] = mesh.ray.intersects_any(origins, np.tile(light, (len(probe), 1)))
    valid = hit & ~grazing & ~shadow & (rng.random(len(pts)) > SPECKLE)
    grid = np.where(valid[:, None], pts, np.nan).reshape(shape + (3,))
    # reflectance at twice the grid resolution: shaded skin colour
    xs2 = xs[0] + (np.arange(2 * len(xs)) + 0.5 - 1.0) * spacing / 2
    ys2 = ys[0] - (np.arange(2 * len(ys)) + 0.5 - 1.0) * spacing / 2
    hit2, pts2, tri2, shape2 = _cast(mesh, xs2, ys2, z0)
    bary = trimesh.triangles.points_to_barycentric(mesh.triangles[np.maximum(tri2, 0)], np.nan_to_num(pts2))
    if texture is not None:
        col = _texture_colours(texture, uv, np.asarray(faces), np.maximum(tri2, 0), bary)
    else:
        col = np.einsum("nk,nkc->nc", bary, np.asarray(colors, float)[faces[np.maximum(tri2, 0)]])
    n2 = mesh.face_normals[np.maximum(tri2, 0)]
    n2 = n2 * np.where(n2[:, 2:] < 0, -1.0, 1.0)  # towards the scanner, whatever the winding
    shade = 0.25 + 0.75 * np.clip(n2 @ light, 0, 1)
    img = np.where(hit2[:, None], np.clip(col * shade[:, None], 0, 1), 0.05).reshape(shape2 + (3,))
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    write_range_image(out / "range.exr", grid, ~np.isnan(grid[..., 0]))
    cv2.imwrite(str(out / "reflectance.png"), (img[..., ::-1] * 255 + 0.5).astype(np.uint8))
    (out / "scan.json").write_text(json.dumps({"units": "mm", "range": "range.exr",
                                               "reflectance": "reflectance.png",
                                               "scanner": "independent orthographic laser grid"}))
    truth = {k: np.asarray(p, float) @ R.T for k, p in landmarks.items()}
    clicks = {}
    for name in [c for c in click_names if c in truth]:
        p = truth[name]
        # image pixel of the point: column/row on the 2x grid, our corner-origin convention
        x = (p[0] - xs2[0]) / (spacing / 2) + 0.5 + rng.normal(0, click_jitter_px)
        y = (ys2[0] - p[1]) / (spacing / 2) + 0.5 + rng.normal(0, click_jitter_px)
        clicks[name] = [float(x), float(y)]
    (out / "landmarks.json").write_text(json.dumps({"image": "reflectance.png", "points": clicks}))
    return {"points": {k: v.tolist() for k, v in truth.items()}, "visible": sorted(clicks)}
