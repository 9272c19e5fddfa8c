"""Scanner simulator: any mesh in, a scan folder out, as a range scanner would write it.

The camera is a pinhole at the origin of the scanner frame looking along −z with +y up and
+x to the right (so a head in the project's head frame, looking along +z, faces it). One ray per
range pixel (Embree via trimesh) gives the range grid; the reflectance is rendered with the same
camera at the reflectance resolution, so the two are registered exactly as the default mapping
of the scan folder format says: range pixel centre (r, c) ↔ ((c + .5)·W/C, (r + .5)·H/R).

What real scanners do to the data, and the simulator too:

* grazing-angle dropout — the return weakens as the surface turns away; samples between
  ``grazing[0]`` and ``grazing[1]`` degrees drop out with rising probability, beyond always;
* random blob dropouts (specular spots, hair);
* dark-region dropout — laser scanners lose dark surfaces (eyebrows, pupils): an albedo darker
  than ``dark`` gives no sample;
* range noise along the ray (Gaussian, ``noise`` mm);
* a head pose (yaw, pitch, roll about the mesh centre, then a translation).
"""

from __future__ import annotations

import io
import os
import re
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from adapt.scan import rangeio
from adapt.scan.meshing import sample_texture
from headfit.atomic import output_dir, write_json
from headfit.errors import HeadfitError, read_json
from headfit.rays import RayScene
from headfit.units import MM_PER_UNIT

PRESETS = {
    # Minolta VIVID 700 (the paper's scanner): 200x200 range, 400x400 registered colour image.
    "vivid700": dict(
        scanner="Minolta VIVID 700 (simulated)",
        range_shape=(200, 200),
        image_shape=(400, 400),
        hfov=28.0,
        noise=0.25,
        grazing=(70.0, 82.0),
        blobs=2.0,
        dark=0.12,
        fill=0.92,
    ),
    # FRGC v2 (Minolta VIVID 900/910): 640x480 range and colour.
    "frgc": dict(
        scanner="Minolta VIVID 910, FRGC-like (simulated)",
        range_shape=(480, 640),
        image_shape=(480, 640),
        hfov=24.0,
        noise=0.15,
        grazing=(72.0, 84.0),
        blobs=2.0,
        dark=0.10,
        fill=0.92,
    ),
}

SKIN = np.array([0.86, 0.66, 0.56], dtype=np.float32)
BACKGROUND = np.array([0.04, 0.04, 0.05], dtype=np.float32)

SCAN_FRAME = "scanner camera frame: origin at the optical centre, x right, y up, looking along -z; mm"


@dataclass
class SimulatedScan:
    """A simulated scan in memory (what :func:`simulate_scan` writes)."""

    points: np.ndarray  # (R, C, 3) mm, NaN where invalid
    valid: np.ndarray  # (R, C) bool
    reflectance: np.ndarray  # (H, W, 3) float32
    camera: dict  # range camera intrinsics and the reflectance's
    mesh_to_scan: np.ndarray  # (4, 4): mesh units → scanner frame, mm
    landmarks_3d: dict = field(default_factory=dict)  # name -> (3,) scanner frame
    landmarks_mesh: dict = field(default_factory=dict)  # name -> (3,) the input mesh's frame and units
    landmarks_2d: dict = field(default_factory=dict)  # name -> (x, y) reflectance pixels (exact)
    clicks: dict = field(default_factory=dict)  # name -> (x, y) as clicked (jittered), visible ones
    visible: dict = field(default_factory=dict)
    hidden: dict = field(default_factory=dict)  # name -> why it could not be clicked (the not visible ones)
    dropped: dict = field(default_factory=dict)  # counts per dropout cause
    meta: dict = field(default_factory=dict)


def rotation(yaw=0.0, pitch=0.0, roll=0.0) -> np.ndarray:
    """R = Rz(roll) · Rx(pitch) · Ry(yaw), degrees, right-handed (yaw about +y first)."""
    y, p, r = np.radians([yaw, pitch, roll])
    Ry = np.array([[np.cos(y), 0, np.sin(y)], [0, 1, 0], [-np.sin(y), 0, np.cos(y)]])
    Rx = np.array([[1, 0, 0], [0, np.cos(p), -np.sin(p)], [0, np.sin(p), np.cos(p)]])
    Rz = np.array([[np.cos(r), -np.sin(r), 0], [np.sin(r), np.cos(r), 0], [0, 0, 1]])
    return Rz @ Rx @ Ry


def parse_pose(pose) -> dict:
    """Pose as a dict ``{"yaw", "pitch", "roll", "translation"}`` (degrees, mm).

    Accepts None, a dict, a sequence ``(yaw, pitch, roll[, tx, ty, tz])`` or a string of those
    numbers separated by commas (``"-10,5,0"``, spaces allowed) or by spaces alone.

    Raises
    ------
    HeadfitError
        One line naming the pose as given when it is not 3 or 6 finite numbers.
    """
    out = {"yaw": 0.0, "pitch": 0.0, "roll": 0.0, "translation": [0.0, 0.0, 0.0]}
    if pose is None:
        return out
    given = pose
    expected = "expected yaw,pitch,roll[,tx,ty,tz]: 3 angles in degrees, optionally 3 translations in mm, e.g. -10,5,0"
    try:
        if isinstance(pose, str):
            text = pose.strip()
            # an empty field ("10,,0") is a typo, not a zero: float("") raises
            pose = [float(t) for t in (text.split(",") if "," in text else text.split())]
        if isinstance(pose, dict):
            for k in ("yaw", "pitch", "roll"):
                out[k] = float(pose.get(k, 0.0))
            out["translation"] = [float(t) for t in pose.get("translation", [0, 0, 0])]
        else:
            vals = [float(t) for t in pose]
            if len(vals) not in (3, 6):
                raise HeadfitError(f"bad pose {given!r}: {expected} (got {len(vals)} numbers)")
            out["yaw"], out["pitch"], out["roll"] = vals[:3]
            if len(vals) == 6:
                out["translation"] = vals[3:]
    except (TypeError, ValueError):
        raise HeadfitError(f"bad pose {given!r}: {expected}") from None
    if len(out["translation"]) != 3:
        raise HeadfitError(f"bad pose {given!r}: the translation needs 3 numbers (tx, ty, tz in mm)")
    if not np.isfinite([out["yaw"], out["pitch"], out["roll"], *out["translation"]]).all():
        raise HeadfitError(f"bad pose {given!r}: {expected} (finite numbers)")
    return out


def _as_mesh(vertices, faces, uv, texture, colors):
    """Normalise the mesh inputs: arrays, a trimesh, a RawMesh or a file path."""
    if isinstance(vertices, (str, os.PathLike)):
        m = rangeio.read_mesh(vertices)
        return m.vertices, m.faces, m.uv, m.texture, m.colors
    if isinstance(vertices, rangeio.RawMesh):
        m = vertices
        return m.vertices, m.faces, m.uv, m.texture, m.colors
    if hasattr(vertices, "vertices") and hasattr(vertices, "faces"):  # trimesh.Trimesh
        m = vertices
        vis = getattr(m, "visual", None)
        if uv is None and getattr(vis, "kind", None) == "texture" and getattr(vis, "uv", None) is not None:
            uv = np.asarray(vis.uv)
            img = getattr(getattr(vis, "material", None), "image", None)
            if texture is None and img is not None:
                texture = np.asarray(img.convert("RGB"), dtype=np.float32) / 255.0
        elif colors is None and getattr(vis, "kind", None) == "vertex":
            colors = np.asarray(vis.vertex_colors[:, :3], dtype=np.float32) / 255.0
        return np.asarray(m.vertices), np.asarray(m.faces), uv, texture, colors
    if faces is None:
        raise HeadfitError("simulate_scan needs faces with vertex arrays")
    return np.asarray(vertices), np.asarray(faces), uv, texture, colors


def _albedo(tri, bary, faces, uv, texture, colors) -> np.ndarray:
    """Surface colour at ray hits (texture via uv, vertex colours, or the skin tone)."""
    if uv is not None and texture is not None:
        huv = np.einsum("nk,nkd->nd", bary, uv[faces[tri]])
        out = (huv < 0) | (huv > 1)
        huv[out] -= np.floor(huv[out])  # repeat-wrap like a renderer
        return sample_texture(np.asarray(texture, dtype=np.float32), huv)
    if colors is not None:
        return np.einsum("nk,nkd->nd", bary, np.asarray(colors, dtype=np.float32)[faces[tri]]).astype(np.float32)
    return np.broadcast_to(SKIN, (len(tri), 3)).astype(np.float32)


def _cast(scene, dirs):
    """First hits of rays from the origin: (ray index, triangle, location) of the rays that hit."""
    tri, loc = scene.hits(np.zeros_like(dirs), dirs)
    ray = np.flatnonzero(tri >= 0)
    return ray, tri[ray], loc[ray]


def _pixel_rays(rows, cols, fx, fy, cx, cy):
    cc, rr = np.meshgrid(np.arange(cols) + 0.5, np.arange(rows) + 0.5)
    d = np.stack([(cc - cx) / fx, -(rr - cy) / fy, -np.ones_like(cc)], axis=-1).reshape(-1, 3)
    return d / np.linalg.norm(d, axis=1, keepdims=True)


def simulate(
    vertices,
    faces=None,
    *,
    uv=None,
    texture=None,
    colors=None,
    landmarks=None,
    preset: str = "vivid700",
    pose=None,
    noise: float | None = None,
    seed: int = 0,
    units: str = "mm",
    distance: float | None = None,
    dropouts: bool = True,
    blobs: float | None = None,
    dark: float | None = None,
    grazing: tuple | None = None,
    click_jitter: float = 0.0,
) -> SimulatedScan:
    """Simulate a scan in memory; see :func:`simulate_scan` for the parameters."""
    import trimesh  # lazy: trimesh is heavy and only simulating a scan needs it

    if preset not in PRESETS:
        raise HeadfitError(f"unknown preset {preset!r} (choose {', '.join(PRESETS)})")
    if units not in MM_PER_UNIT:
        raise HeadfitError(f"unknown units {units!r} (mm, cm or m)")
    P = dict(PRESETS[preset])
    V, F, uv, texture, colors = _checked_mesh(vertices, faces, uv, texture, colors)
    rng = np.random.default_rng(seed)
    noise = P["noise"] if noise is None else float(noise)
    blobs = P["blobs"] if blobs is None else float(blobs)
    dark = P["dark"] if dark is None else float(dark)
    grazing = P["grazing"] if grazing is None else tuple(grazing)
    pz = parse_pose(pose)
    lm = _mesh_landmarks(vertices, landmarks, V) if landmarks else {}
    view = _frame_the_head(V, P, pz, units, distance)
    mesh = trimesh.Trimesh(view.vertices, F, process=False)
    scene = RayScene(view.vertices, F)
    vn = np.asarray(mesh.vertex_normals)
    pts, valid, dropped = _range_grid(mesh, scene, view, F, uv, texture, colors, rng, noise, dropouts, blobs,
                                      dark, grazing)
    img, image_camera = _reflectance(mesh, scene, vn, view, F, uv, texture, colors)
    Rr, Cr = P["range_shape"]
    camera = {
        "model": "pinhole",
        "position": [0.0, 0.0, 0.0],
        "fx": view.fx, "fy": view.fy, "cx": view.cx, "cy": view.cy,
        "reflectance": image_camera,
    }
    out = SimulatedScan(pts.reshape(Rr, Cr, 3), valid.reshape(Rr, Cr), img, camera, view.to_camera,
                        dropped=dropped)
    out.meta = {"preset": preset, "scanner": P["scanner"], "noise": noise, "seed": seed, "pose": pz,
                "distance": view.distance, "units_in": units}
    if lm:
        _place_landmarks(out, lm, mesh, scene, vn, rng, click_jitter)
    return out


def _checked_mesh(vertices, faces, uv, texture, colors):
    """The mesh to scan as float64 vertices and int64 triangles; UVs and colours that do not
    match the vertices are dropped, colours scaled to [0, 1]."""
    V, F, uv, texture, colors = _as_mesh(vertices, faces, uv, texture, colors)
    V = np.asarray(V, dtype=np.float64)
    F = np.asarray(F, dtype=np.int64)
    if V.ndim != 2 or V.shape[1] != 3 or F.ndim != 2 or F.shape[1] != 3 or len(F) == 0:
        raise HeadfitError("simulate_scan needs (N, 3) vertices and (M, 3) triangle faces")
    if not np.isfinite(V).all():
        raise HeadfitError("mesh has NaN or infinite vertices")
    if uv is not None:
        uv = np.asarray(uv, dtype=np.float64)
        if len(uv) != len(V):
            uv = None
    if colors is not None:
        colors = np.asarray(colors, dtype=np.float32)
        if colors.max() > 1.0:
            colors = colors / 255.0
        if len(colors) != len(V):
            colors = None
    return V, F, uv, texture, colors


def _mesh_landmarks(vertices, landmarks, V) -> dict:
    """The landmarks' mesh positions (name → (3,)) from their spec (file, dict of vertex
    indices or points)."""
    spec, lm_path = _read_landmark_spec(landmarks)
    table, mesh_name = V, "the mesh"
    if isinstance(vertices, (str, os.PathLike)) and any(_is_index(v) for v in spec.values()):
        # indices count in the file's own vertex order, not in trimesh's (split at UV seams)
        table, mesh_name = mesh_file_vertices(vertices), Path(vertices).name
    return _landmark_points(spec, table, lm_path, mesh_name)


@dataclass
class _View:
    """The head placed in front of the scanner: its vertices in the camera frame, the
    range camera's intrinsics, the head's distance and the mesh → camera transform (4, 4)."""

    vertices: np.ndarray
    fx: float
    fy: float
    cx: float
    cy: float
    range_shape: tuple
    image_shape: tuple
    distance: float
    to_camera: np.ndarray


def _frame_the_head(V, P: dict, pz: dict, units: str, distance) -> _View:
    """Place the mesh in front of the camera of preset ``P`` in pose ``pz``."""
    s = MM_PER_UNIT[units]
    R3 = rotation(pz["yaw"], pz["pitch"], pz["roll"])
    centre = 0.5 * (V.min(axis=0) + V.max(axis=0))
    Vr = (V - centre) @ R3.T * s
    Rr, Cr = P["range_shape"]
    tan_half_fov = np.tan(np.radians(P["hfov"]) / 2)
    fx = (Cr / 2) / tan_half_fov
    fy = fx  # square pixels
    cx, cy = Cr / 2.0, Rr / 2.0
    if distance is None:
        # an operator frames the head: its silhouette fills `fill` of the frame
        ex = np.abs(Vr[:, 0]).max()
        ey = np.abs(Vr[:, 1]).max()
        d = max(ex * fx / (P["fill"] * Cr / 2), ey * fy / (P["fill"] * Rr / 2)) + Vr[:, 2].max()
    else:
        d = float(distance)
    T = np.array([0.0, 0.0, -d]) + np.asarray(pz["translation"], dtype=np.float64)
    M = np.eye(4)
    M[:3, :3] = R3 * s
    M[:3, 3] = T - R3 @ centre * s
    return _View(Vr + T, fx, fy, cx, cy, (Rr, Cr), tuple(P["image_shape"]), d, M)


def _range_grid(mesh, scene, view: _View, F, uv, texture, colors, rng, noise, dropouts, blobs, dark, grazing):
    """The range grid ``(points (R·C, 3) NaN where missing, valid (R·C,), dropped counts)``:
    the first hits of the pixels' rays, less the scanner's ``dropouts`` (grazing angles, dark
    albedo, random blobs), with noise along the ray."""
    import trimesh  # lazy: as in simulate

    Rr, Cr = view.range_shape
    fn = np.asarray(mesh.face_normals)
    dirs = _pixel_rays(Rr, Cr, view.fx, view.fy, view.cx, view.cy)
    ray, tri, loc = _cast(scene, dirs)
    n_hit = len(ray)
    cosang = np.abs(np.einsum("nd,nd->n", fn[tri], dirs[ray]))
    ang = np.degrees(np.arccos(np.clip(cosang, 0, 1)))
    keep = np.ones(n_hit, bool)
    dropped = {"hits": int(n_hit), "grazing": 0, "dark": 0, "blobs": 0}
    bary = trimesh.triangles.points_to_barycentric(mesh.triangles[tri], loc)
    if dropouts:
        g0, g1 = grazing
        p_drop = np.clip((ang - g0) / max(g1 - g0, 1e-6), 0.0, 1.0)
        gz = rng.random(n_hit) < p_drop
        dropped["grazing"] = int(gz.sum())
        keep &= ~gz
        alb = _albedo(tri, bary, F, uv, texture, colors)
        lum = alb @ np.array([0.299, 0.587, 0.114], dtype=np.float32)
        dk = (lum < dark) & keep
        dropped["dark"] = int(dk.sum())
        keep &= ~dk
        nb = rng.poisson(blobs) if blobs > 0 else 0
        if nb and n_hit:
            rr, cc = np.divmod(ray, Cr)
            centres = rng.integers(0, n_hit, nb)
            radii = rng.uniform(0.01, 0.035, nb) * Cr
            bl = np.zeros(n_hit, bool)
            for k, rad in zip(centres, radii):
                bl |= (rr - rr[k]) ** 2 + (cc - cc[k]) ** 2 <= rad * rad
            bl &= keep
            dropped["blobs"] = int(bl.sum())
            keep &= ~bl
    ray, loc = ray[keep], loc[keep]
    t = np.linalg.norm(loc, axis=1)
    if noise > 0:
        t = t + rng.normal(0.0, noise, len(t))
    pts = np.full((Rr * Cr, 3), np.nan)
    pts[ray] = dirs[ray] * t[:, None]
    valid = np.zeros(Rr * Cr, bool)
    valid[ray] = True
    return pts, valid, dropped


def _reflectance(mesh, scene, vn, view: _View, F, uv, texture, colors):
    """The reflectance image (H, W, 3) float32 and its camera (intrinsics and size): the albedo
    lit by the scanner's own light, at the camera."""
    import trimesh  # lazy: as in simulate

    Rr, Cr = view.range_shape
    H, W = view.image_shape
    kx, ky = W / Cr, H / Rr
    fxi, fyi, cxi, cyi = view.fx * kx, view.fy * ky, view.cx * kx, view.cy * ky
    idirs = _pixel_rays(H, W, fxi, fyi, cxi, cyi)
    iray, itri, iloc = _cast(scene, idirs)
    img = np.broadcast_to(BACKGROUND, (H * W, 3)).copy()
    if len(iray):
        ib = trimesh.triangles.points_to_barycentric(mesh.triangles[itri], iloc)
        alb = _albedo(itri, ib, F, uv, texture, colors)
        n = np.einsum("nk,nkd->nd", ib, vn[F[itri]])
        n /= np.maximum(np.linalg.norm(n, axis=1, keepdims=True), 1e-12)
        # the scanner's own light sits at the camera: Lambert with an ambient term
        lam = np.abs(np.einsum("nd,nd->n", n, -idirs[iray]))
        shade = 0.3 + 0.7 * lam
        img[iray] = alb * shade[:, None]
    img = np.clip(img, 0, 1).reshape(H, W, 3).astype(np.float32)
    return img, {"fx": fxi, "fy": fyi, "cx": cxi, "cy": cyi, "width": W, "height": H}


def _place_landmarks(out: SimulatedScan, lm: dict, mesh, scene, vn, rng, click_jitter: float) -> None:
    """The landmarks in the scan (3D, 2D, visibility, why hidden) and the clicks a person would
    make on the visible ones (with ``click_jitter`` pixels of noise), filled into ``out``."""
    M = out.mesh_to_scan
    image = out.camera["reflectance"]
    fxi, fyi, cxi, cyi, W, H = (image[k] for k in ("fx", "fy", "cx", "cy", "width", "height"))
    names = list(lm)
    P = np.array([M[:3, :3] @ lm[k] + M[:3, 3] for k in names])
    why = _why_unclickable(P, mesh, scene, vn, image)
    for name, pc, reason in zip(names, P, why):
        depth = -pc[2]
        x = fxi * pc[0] / depth + cxi
        y = cyi - fyi * pc[1] / depth
        out.landmarks_3d[name] = pc
        out.landmarks_mesh[name] = lm[name]
        out.landmarks_2d[name] = (float(x), float(y))
        out.visible[name] = reason is None
        if reason is None:
            j = rng.normal(0, click_jitter, 2) if click_jitter > 0 else np.zeros(2)
            out.clicks[name] = (float(np.clip(x + j[0], 0, W)), float(np.clip(y + j[1], 0, H)))
        else:
            out.hidden[name] = reason


#: How far in front of a landmark (scan mm) the surface seen at its pixel may lie for the
#: landmark still to count as seen. A click there lifts to that surface, as close to the truth as
#: a person clicks eye corners (~2 mm); thin geometry over a landmark (eyelid margin, lashes
#: hugging it) stays within it. Real occluders are far beyond: a nose in front of an eye corner
#: ~10 mm and more, the face in front of the back of the head ~150 mm; a point this far behind a
#: head's silhouette (radius 80 mm) is only ~1.5 mm past it.
OCCLUSION_TOL_MM = 3.0
#: When the ray through a landmark passes it without meeting its surface, the landmark lies on a
#: silhouette (a nose tip in profile) or on the rim of a hole; it faces away only when its
#: smoothed normal turns more than this past perpendicular to the view. A silhouette point is
#: seen up to ~15° from behind in the perspective view (the reflectance's half field of view is
#: 14°, plus the head's own extent), and stays visible; the rim of an open shell seen from
#: behind is turned far more.
FACING_SLACK_DEG = 20.0


def _why_unclickable(P, mesh, scene, vn, image) -> list:
    """Why a person could not click each landmark on the reflectance; None where they could.

    Only what the colour image shows counts: outside the image, behind the camera, hidden by
    geometry in front of it (the nose, the silhouette, the face in front of the back of the
    head), or facing away. Range dropouts (grazing angle, dark albedo, blobs, holes in the
    range grid) do not enter: the reflectance still shows those points.

    Parameters
    ----------
    P : (K, 3) landmark points, scanner frame (camera at the origin looking along -z), mm
    mesh : trimesh.Trimesh in the scanner frame; scene its RayScene; vn its vertex normals
    image : dict with the reflectance camera's ``fx, fy, cx, cy, width, height``
    """
    import trimesh  # lazy: as in simulate

    P = np.asarray(P, dtype=np.float64).reshape(-1, 3)
    dist = np.linalg.norm(P, axis=1)
    depth = -P[:, 2]
    with np.errstate(divide="ignore", invalid="ignore"):
        x = image["fx"] * P[:, 0] / depth + image["cx"]
        y = image["cy"] - image["fy"] * P[:, 1] / depth
    inside = (depth > 0) & (x >= 0) & (x < image["width"]) & (y >= 0) & (y < image["height"])
    # the first surface on the ray through the landmark: what its pixel shows
    dirs = P / np.maximum(dist, 1e-12)[:, None]
    ray, _, loc = _cast(scene, dirs)
    t_first = np.full(len(P), np.inf)
    t_first[ray] = np.linalg.norm(loc, axis=1)
    occluded = t_first < dist - OCCLUSION_TOL_MM
    # Facing away: the pixel shows the back of the surface (the inside of an open shell seen from
    # behind). Normals are oriented outwards by the sign of sum(area * n . (centroid - centre)):
    # 3x the signed volume for a closed mesh (divergence theorem), positive for an outward-wound
    # open face shell as well. The smoothed normal at the landmark's nearest surface point
    # judges it, with slack for the silhouette: not the one triangle its ray meets first, which
    # at a crease (an eye corner, where the lid folds in) may be the fold's back while a person
    # still sees and clicks the corner.
    centre = 0.5 * (mesh.vertices.min(axis=0) + mesh.vertices.max(axis=0))
    fn = mesh.face_normals
    outward = 1.0 if np.sum(mesh.area_faces * np.einsum("nd,nd->n", fn, mesh.triangles_center - centre)) >= 0 else -1.0
    away = np.zeros(len(P), bool)
    rest = np.flatnonzero(~occluded & inside)
    if len(rest):
        closest, _, ctri = trimesh.proximity.closest_point(mesh, P[rest])
        bary = trimesh.triangles.points_to_barycentric(mesh.triangles[ctri], closest)
        n = outward * np.einsum("nk,nkd->nd", bary, vn[mesh.faces[ctri]])
        nn = np.linalg.norm(n, axis=1)
        cos_view = np.einsum("nd,nd->n", n, -dirs[rest]) / np.maximum(nn, 1e-12)
        away[rest] = (nn > 1e-12) & (cos_view < -np.sin(np.radians(FACING_SLACK_DEG)))
    out = []
    for k in range(len(P)):
        if depth[k] <= 0:
            out.append("behind the camera")
        elif not inside[k]:
            out.append("outside the image")
        elif occluded[k]:
            out.append(f"hidden behind the surface {dist[k] - t_first[k]:.0f} mm in front of it")
        elif away[k]:
            out.append("facing away from the camera")
        else:
            out.append(None)
    return out


def mesh_file_vertices(path) -> np.ndarray:
    """The vertex positions of a mesh file in the file's own order: what vertex indices count.

    trimesh keeps one texture coordinate per vertex, so its OBJ loader splits every vertex on a
    UV seam and renumbers them all (ICT-FaceKit's head: 26,719 ``v`` lines, 28,911 vertices
    loaded), and groups faces by material; index ``i`` of the loaded mesh is then some other
    point. Here only the file's ``v`` statements go to trimesh's OBJ parser, which reads a file
    without faces as a point cloud, in the file's order. A PLY is read by trimesh with
    ``fix_texture=False`` (per-corner texture coordinates would split its vertices too); other
    formats as trimesh loads them.

    Parameters
    ----------
    path : path-like
        OBJ, PLY or any mesh trimesh reads.

    Returns
    -------
    (N, 3) float64 array: for an OBJ, row ``i`` is its ``i``-th ``v`` line (0-based).
    """
    import trimesh  # lazy: as in simulate

    path = Path(path)
    try:
        suffix = path.suffix.lower()
        if suffix == ".obj":
            # a backslash at a line's end continues the statement (the OBJ format; trimesh joins them too)
            raw = path.read_bytes().replace(b"\\\r\n", b"").replace(b"\\\n", b"")
            vlines = re.findall(rb"^[ \t]*v[ \t][^\n]*", raw, flags=re.M)
            if not vlines:
                return np.zeros((0, 3))
            m = trimesh.load(io.BytesIO(b"\n".join(vlines)), file_type="obj", process=False)
        elif suffix == ".ply":
            m = trimesh.load(str(path), process=False, fix_texture=False)
        else:
            m = trimesh.load(str(path), process=False, force="mesh")
        return np.asarray(m.vertices, dtype=np.float64).reshape(-1, 3)
    except (OSError, ValueError, IndexError, KeyError, TypeError, AttributeError) as e:
        raise HeadfitError(f"cannot read the mesh's vertices: {e}".splitlines()[0], path=path) from None


def _read_landmark_spec(landmarks):
    """(name -> vertex index or point, the landmark file or None) from a dict or a JSON file."""
    path = None
    if isinstance(landmarks, (str, os.PathLike)):
        path = Path(landmarks)
        landmarks = read_json(path, "landmark file")
    if isinstance(landmarks, dict):
        for key in ("vertices", "points"):  # {"vertices": {...}} as MeshMonk's file, or ours
            if key in landmarks and isinstance(landmarks[key], dict):
                landmarks = landmarks[key]
                break
    if not isinstance(landmarks, dict):
        raise HeadfitError("landmarks must map names to vertex indices or [x, y, z] points", path=path)
    return landmarks, path


def _is_index(val) -> bool:
    return isinstance(val, (int, np.integer)) and not isinstance(val, bool)


def _landmark_points(landmarks, V, path=None, mesh_name="the mesh") -> dict:
    """name -> (3,) point in mesh units, from vertex indices into ``V`` or points.

    ``V`` is the table vertex indices count in: the mesh file's own vertex order when the mesh
    came from a file (:func:`mesh_file_vertices`), else the given vertex array.
    """
    out = {}
    for name, val in landmarks.items():
        if _is_index(val):
            if not 0 <= int(val) < len(V):
                order = "" if mesh_name == "the mesh" else ", counted in the file's own vertex order"
                raise HeadfitError(f"landmark {name!r}: vertex index {val} out of range: {mesh_name} has {len(V)} "
                                   f"vertices (indices 0 to {len(V) - 1}{order})", path=path)
            out[name] = V[int(val)].astype(np.float64)
        else:
            try:
                a = np.asarray(val, dtype=np.float64)
            except (TypeError, ValueError):
                a = np.zeros(0)
            if a.shape != (3,) or not np.isfinite(a).all():
                raise HeadfitError(f"landmark {name!r}: expected a vertex index or [x, y, z], got {val!r}", path=path)
            out[name] = a
    return out


def simulate_scan(
    vertices,
    faces=None,
    out_dir=None,
    *,
    range_format: str = "abs",
    image_format: str = "png",
    **kwargs,
) -> Path:
    """Simulate a range scanner and write a scan folder.

    Parameters
    ----------
    vertices : (N, 3) array, trimesh.Trimesh, RawMesh or path of an OBJ/PLY
        The mesh (head frame: +y up, looking along +z). With a mesh object or path, the second
        positional argument may be ``out_dir``.
    faces : (M, 3) int array, optional
    out_dir : path
        The scan folder to write (replaced whole, atomically).
    uv, texture, colors : optional
        Texture coordinates + (H, W, 3) image, or per-vertex RGB; else a shaded skin tone.
    landmarks : dict or path, optional
        name → vertex index or [x, y, z] (mesh units); writes ``landmarks.json`` (the points a
        person could click, as 2D reflectance pixels) and ``gt.json`` (3D in the scan frame, the
        pose, which are ``visible`` and why the others are ``hidden``). A vertex index counts
        from 0 in the mesh file's own vertex order (an OBJ's ``v`` lines) when the mesh is a
        path, else in the given vertex array.
    preset : "vivid700" | "frgc"
    pose : (yaw, pitch, roll[, tx, ty, tz]) degrees/mm, dict or "y,p,r" string
    noise : float, range noise along the ray in mm (preset default when None)
    seed : int
    units : "mm" | "cm" | "m", the mesh's units
    distance : float, camera distance in mm (default: frame the head)
    dropouts : bool, grazing/dark/blob dropouts on (default) or off
    click_jitter : float, standard deviation in reflectance pixels of the landmark "clicks"
    range_format : "abs" | "abs.gz" | "exr" (3-channel XYZ) | "depth.exr" (1-channel + pinhole)
    image_format : "png" | "jpg" | "tif" | "exr"

    Returns
    -------
    Path of the scan folder.
    """

    if out_dir is None and isinstance(faces, (str, os.PathLike)):
        faces, out_dir = None, faces
    if out_dir is None:
        raise HeadfitError("simulate_scan needs out_dir")
    sim = simulate(vertices, faces, **kwargs)
    out_dir = Path(out_dir)
    refl_name = f"reflectance.{image_format}"
    range_name = {"abs": "range.abs", "abs.gz": "range.abs.gz", "exr": "range.exr", "depth.exr": "depth.exr"}.get(range_format)
    if range_name is None:
        raise HeadfitError(f"unknown range format {range_format!r} (abs, abs.gz, exr, depth.exr)")
    R, C = sim.valid.shape
    H, W = sim.reflectance.shape[:2]
    cam = sim.camera
    scan_json = {
        "scanner": sim.meta["scanner"],
        "units": "mm",
        "range": range_name,
        "reflectance": refl_name,
        "range_to_image": [[W / C, 0.0, 0.0], [0.0, H / R, 0.0]],
        "camera": cam,
        "frame": SCAN_FRAME,
        "simulated": {k: sim.meta[k] for k in ("preset", "noise", "seed", "pose", "distance")},
    }
    inputs = [p for p in (vertices, kwargs.get("landmarks")) if isinstance(p, (str, os.PathLike))]
    with output_dir(out_dir, inputs=inputs, kind="scan") as tmp:
        if range_format in ("abs", "abs.gz"):
            rangeio.write_abs(tmp / range_name, sim.points, sim.valid)
        elif range_format == "exr":
            rangeio.write_range_image(tmp / range_name, sim.points, sim.valid)
        else:
            depth = np.where(sim.valid, -sim.points[..., 2], 0.0).astype(np.float32)
            rangeio.write_image(tmp / range_name, depth[..., None])
            scan_json["projection"] = {"type": "pinhole", "fx": cam["fx"], "fy": cam["fy"], "cx": cam["cx"], "cy": cam["cy"]}
        rangeio.write_image(tmp / refl_name, sim.reflectance)
        write_json(tmp / "scan.json", scan_json)
        if sim.landmarks_3d:
            write_json(tmp / "landmarks.json", {"image": refl_name, "points": {k: list(v) for k, v in sim.clicks.items()}})
            write_json(
                tmp / "gt.json",
                {
                    "units": "mm",
                    "frame": SCAN_FRAME,
                    "points": {k: [float(x) for x in v] for k, v in sim.landmarks_3d.items()},
                    "mesh_points": {k: [float(x) for x in v] for k, v in sim.landmarks_mesh.items()},
                    "pixels": {k: list(v) for k, v in sim.landmarks_2d.items()},
                    "visible": sim.visible,
                    "hidden": sim.hidden,
                    "pose": {**sim.meta["pose"], "mesh_to_scan": sim.mesh_to_scan.tolist(), "units_in": sim.meta["units_in"]},
                    "preset": sim.meta["preset"],
                    "noise": sim.meta["noise"],
                    "seed": sim.meta["seed"],
                },
            )
    return out_dir


__all__ = ["simulate_scan", "simulate", "SimulatedScan", "PRESETS", "rotation", "parse_pose"]
