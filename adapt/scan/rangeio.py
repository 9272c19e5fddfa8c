"""Readers and writers for what range scanners write: range grids, reflectance images, mesh scans.

Range grids come back as ``points`` ``(R, C, 3)`` float64 (NaN where invalid) and ``valid``
``(R, C)`` bool; images as float32 RGB in ``[0, 1]`` with shape ``(H, W, 3)``.

Formats
-------
``.abs`` / ``.abs.gz``
    The FRGC / Minolta VIVID text grid: ``R rows``, ``C columns``, ``pixels (flag X Y Z):``, then
    four whitespace-separated lists of R·C values (row-major, rows top to bottom): flags (1 valid,
    0 invalid), X, Y, Z. Invalid samples hold -999999.
float images (EXR, TIFF, PFM)
    3 channels X, Y, Z (NaN or a zero/negative-depth marks invalid), or 1 channel depth plus a
    projection (orthographic pixel spacing or pinhole fx, fy, cx, cy) given by ``scan.json``.
16-bit PNG depth images
    depth cameras' exports (Kinect, RealSense, TrueDepth): one channel of integer depth, 0 where
    invalid, ``depth_scale`` metres per unit (default 0.001: millimetres), plus the pinhole
    projection of ``scan.json``; see :func:`read_depth` and the depth-camera helpers below.
mesh scans (PLY, OBJ, STL, OFF, glb/glTF; VTK's legacy .vtk and XML .vtp with the ``vtk`` extra)
    vertices, faces and a texture (OBJ + MTL + image, PLY with UVs, glb's base colour) or vertex
    colours.
"""

from __future__ import annotations

import contextlib
import gzip
import io
import warnings
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from headfit.atomic import MARK, mark_png, output_file, write_bytes
from headfit.errors import HeadfitError

ABS_INVALID = -999999.0
_ABS_EXT = (".abs", ".abs.gz")
FLOAT_RANGE_EXT = (".exr", ".tif", ".tiff", ".pfm")
MESH_EXT = (".ply", ".obj", ".stl", ".off", ".glb", ".gltf", ".vtk", ".vtp")
#: RealSense's and Kinect's 16-bit depth unit: metres per stored unit (millimetres).
DEFAULT_DEPTH_SCALE = 0.001
IMAGE_EXT = (".png", ".jpg", ".jpeg", ".tif", ".tiff", ".ppm", ".pgm", ".pnm", ".bmp", ".exr")


@dataclass
class RawMesh:
    """A mesh scan as read from disk (scan frame and units)."""

    vertices: np.ndarray  # (N, 3) float64
    faces: np.ndarray  # (M, 3) int64
    uv: np.ndarray | None = None  # (N, 2) texture coordinates (u = x/W, v = 1 - y/H)
    colors: np.ndarray | None = None  # (N, 3) float32 RGB in [0, 1]
    texture: np.ndarray | None = None  # (H, W, 3) float32, the image the uv point into
    texture_path: Path | None = None
    extra: dict = field(default_factory=dict)


def suffix(path) -> str:
    """Lower-case suffix that knows ``.abs.gz``."""
    name = Path(path).name.lower()
    return ".abs.gz" if name.endswith(".abs.gz") else Path(name).suffix


# --------------------------------------------------------------------------------------------
# .abs text grids
# --------------------------------------------------------------------------------------------
def _read_bytes(path) -> bytes:
    path = Path(path)
    try:
        if suffix(path) == ".abs.gz" or path.name.lower().endswith(".gz"):
            with gzip.open(path, "rb") as f:
                return f.read()
        return path.read_bytes()
    except FileNotFoundError:
        raise HeadfitError("file not found", path=path) from None
    except (OSError, EOFError, gzip.BadGzipFile) as e:
        raise HeadfitError(f"cannot read: {e}", path=path) from None


def parse_abs(data: bytes, path=None) -> tuple[np.ndarray, np.ndarray]:
    """Parse the bytes of an ``.abs`` file into ``(points, valid)``.

    Vectorised: the whole value block is converted by one ``np.fromstring`` call.
    """
    lines = data.split(b"\n", 3)
    if len(lines) < 4:
        raise HeadfitError("not an .abs range grid: header (rows, columns, pixels) is incomplete", path)
    try:
        r_tok, r_word = lines[0].split()[:2]
        c_tok, c_word = lines[1].split()[:2]
        rows, cols = int(r_tok), int(c_tok)
    except ValueError:
        raise HeadfitError("not an .abs range grid: expected 'R rows' and 'C columns' on the first two lines", path) from None
    if not (r_word.lower().startswith(b"row") and c_word.lower().startswith(b"col")):
        raise HeadfitError("not an .abs range grid: expected 'R rows' and 'C columns' on the first two lines", path)
    if rows <= 0 or cols <= 0:
        raise HeadfitError(f"invalid grid size {rows} x {cols}", path)
    if not lines[2].lower().startswith(b"pixels"):
        raise HeadfitError("not an .abs range grid: third line should be 'pixels (flag X Y Z):'", path)
    body = lines[3]
    n = rows * cols
    vals = _four_lines(body, n)
    if vals is None:
        # np.fromstring in text mode stops at the first token it cannot parse; the count check
        # below then reports it; splitting into Python values first would be much slower.
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", DeprecationWarning)
            try:
                vals = np.fromstring(body, dtype=np.float64, sep=" ")
            except ValueError:  # newer NumPy raises on a token it cannot parse
                vals = np.zeros(0)
    if vals.size != 4 * n:
        tokens = body.split()
        ntok = len(tokens)
        bad = next((t for t in tokens if not _is_number(t)), None)
        if bad is not None:
            raise HeadfitError(f"non-numeric value {bad[:20].decode(errors='replace')!r} in the pixel lists", path)
        raise HeadfitError(
            f"inconsistent .abs: {rows} rows x {cols} columns needs 4 x {n} = {4 * n} values, found {ntok}"
            + (" (truncated?)" if ntok < 4 * n else ""),
            path,
        )
    flags = vals[:n]
    xyz = np.stack([vals[n : 2 * n], vals[2 * n : 3 * n], vals[3 * n :]], axis=-1).reshape(rows, cols, 3)
    if not np.isfinite(vals).all():
        raise HeadfitError("NaN or infinite values in the pixel lists", path)
    if not np.isin(flags, (0.0, 1.0)).all():
        raise HeadfitError("flags must be 0 or 1", path)
    valid = (flags.reshape(rows, cols) == 1.0) & (xyz > ABS_INVALID * 0.5).all(axis=-1)
    points = xyz.copy()
    points[~valid] = np.nan
    return points, valid


def _four_lines(body: bytes, n: int):
    """The four lists of ``n`` values when each is one line (FRGC's layout, and ours), read by
    numpy's C text reader (twice as fast as ``np.fromstring``, the same doubles); None for any
    other layout or an unreadable token (the general path then reads or reports it)."""
    if body.count(b"\n") > 5:
        return None
    lines = [ln for ln in body.split(b"\n") if ln.strip()]
    if len(lines) != 4:
        return None
    try:
        vals = np.loadtxt(lines, dtype=np.float64, comments=None, ndmin=2)
    except ValueError:
        return None
    return vals.reshape(-1) if vals.shape == (4, n) else None


def _is_number(tok: bytes) -> bool:
    try:
        float(tok)
        return True
    except ValueError:
        return False


def read_abs(path) -> tuple[np.ndarray, np.ndarray]:
    """Read an ``.abs`` or ``.abs.gz`` range grid.

    Returns
    -------
    points : (R, C, 3) float64, NaN where invalid
    valid : (R, C) bool
    """
    return parse_abs(_read_bytes(path), path)


def format_abs(points: np.ndarray, valid: np.ndarray | None = None, fmt: str = "%.4f") -> bytes:
    """Format a range grid as ``.abs`` bytes (each list on one line, as FRGC files do)."""
    points = np.asarray(points, dtype=np.float64)
    rows, cols = points.shape[:2]
    if valid is None:
        valid = np.isfinite(points).all(axis=-1)
    xyz = np.where(valid[..., None], points, ABS_INVALID).reshape(-1, 3)
    out = io.BytesIO()
    out.write(f"{rows} rows\n{cols} columns\npixels (flag X Y Z):\n".encode())
    out.write(" ".join("1" if v else "0" for v in valid.ravel()).encode() + b"\n")
    for k in range(3):
        np.savetxt(out, xyz[:, k][None, :], fmt=fmt, delimiter=" ")
    return out.getvalue()


def write_abs(path, points: np.ndarray, valid: np.ndarray | None = None) -> None:
    """Write an ``.abs`` (or, by the name, ``.abs.gz``) range grid atomically."""
    data = format_abs(points, valid)
    if suffix(path) == ".abs.gz":
        data = gzip.compress(data, compresslevel=6, mtime=0)
    write_bytes(path, data)


# --------------------------------------------------------------------------------------------
# images (OpenImageIO)
# --------------------------------------------------------------------------------------------
def read_float_image(path) -> np.ndarray:
    """Read any image OpenImageIO understands as float32 ``(H, W, channels)``."""
    import OpenImageIO as oiio  # lazy: OpenImageIO is heavy and only EXR/TIFF images need it

    path = Path(path)
    if not path.is_file():
        raise HeadfitError("file not found", path=path)
    # keep colour values as stored: OpenImageIO would otherwise premultiply RGBA by alpha
    config = oiio.ImageSpec()
    config.attribute("oiio:UnassociatedAlpha", 1)
    inp = oiio.ImageInput.open(str(path), config)
    if inp is None:
        raise HeadfitError(f"cannot read image: {oiio.geterror().strip() or 'unknown format'}", path=path)
    try:
        spec = inp.spec()
        pix = inp.read_image(0, 0, 0, spec.nchannels, "float")
    finally:
        inp.close()
    if pix is None or not isinstance(pix, np.ndarray) or pix.size == 0:
        raise HeadfitError("cannot read image: no pixel data (truncated?)", path=path)
    pix = np.asarray(pix, dtype=np.float32)
    if pix.ndim == 2:
        pix = pix[:, :, None]
    return pix


def read_image(path) -> np.ndarray:
    """Read a reflectance image as float32 RGB in ``[0, 1]`` with shape ``(H, W, 3)``.

    Grey becomes RGB, alpha is dropped; 8/16-bit are scaled by OpenImageIO, float images are
    clipped to ``[0, 1]``.
    """
    pix = read_float_image(path)
    ch = pix.shape[2]
    if ch in (1, 2):  # grey (+ alpha)
        pix = np.repeat(pix[:, :, :1], 3, axis=2)
    else:
        pix = pix[:, :, :3]
    if not np.isfinite(pix).all():
        raise HeadfitError("image holds NaN or infinite values", path=path)
    return np.ascontiguousarray(np.clip(pix, 0.0, 1.0), dtype=np.float32)


def write_image(path, image: np.ndarray) -> None:
    """Write a float RGB image atomically: 8-bit for PNG/JPEG/PPM, float for EXR/TIFF/PFM."""
    import OpenImageIO as oiio  # lazy: OpenImageIO is heavy and only EXR/TIFF images need it

    path = Path(path)
    img = np.asarray(image)
    if img.ndim == 2:
        img = img[:, :, None]
    ext = suffix(path)
    floaty = ext in (".exr", ".pfm", ".tif", ".tiff") and img.dtype.kind == "f"
    if floaty:
        data, fmt = np.ascontiguousarray(img, dtype=np.float32), "float"
    elif img.dtype == np.uint8:
        data, fmt = np.ascontiguousarray(img), "uint8"
    else:
        data = np.ascontiguousarray(np.round(np.clip(img, 0, 1) * 255), dtype=np.uint8)
        fmt = "uint8"
    h, w, c = data.shape
    with output_file(path) as tmp:
        out = oiio.ImageOutput.create(str(tmp))
        if out is None:
            raise HeadfitError(f"cannot write image: {oiio.geterror().strip()}", path=path)
        spec = oiio.ImageSpec(w, h, c, fmt)
        if not out.open(str(tmp), spec):
            raise HeadfitError(f"cannot write image: {out.geterror().strip()}", path=path)
        ok = out.write_image(data)
        out.close()
        if not ok:
            raise HeadfitError("cannot write image", path=path)


# --------------------------------------------------------------------------------------------
# float range images
# --------------------------------------------------------------------------------------------
def depth_to_points(depth: np.ndarray, projection: dict, path=None) -> np.ndarray:
    """Turn a depth image into scanner-frame points (camera looks along −z, y up).

    ``projection`` is ``{"type": "orthographic", "spacing": [sx, sy]}`` (optionally ``"origin"``,
    the x, y of the grid centre) or ``{"type": "pinhole", "fx", "fy", "cx", "cy"}`` in range-pixel
    units; depth is the positive distance along the optical axis.
    """
    rows, cols = depth.shape
    cc, rr = np.meshgrid(np.arange(cols) + 0.5, np.arange(rows) + 0.5)
    kind = str(projection.get("type", "")).lower()
    try:
        if kind == "orthographic":
            sp = projection.get("spacing", 1.0)
            sx, sy = (float(sp), float(sp)) if np.isscalar(sp) else (float(sp[0]), float(sp[1]))
            ox, oy = projection.get("origin", (0.0, 0.0))
            x = (cc - cols / 2.0) * sx + float(ox)
            y = -(rr - rows / 2.0) * sy + float(oy)
        elif kind == "pinhole":
            fx, fy = float(projection["fx"]), float(projection["fy"])
            cx, cy = float(projection.get("cx", cols / 2.0)), float(projection.get("cy", rows / 2.0))
            x = (cc - cx) / fx * depth
            y = -(rr - cy) / fy * depth
        else:
            raise KeyError("type")
    except (KeyError, TypeError, ValueError):
        raise HeadfitError(
            "a 1-channel depth image needs scan.json 'projection': "
            '{"type": "orthographic", "spacing": s} or {"type": "pinhole", "fx", "fy", "cx", "cy"}',
            path,
        ) from None
    return np.stack([x, y, -depth], axis=-1).astype(np.float64)


def read_range_image(path, projection: dict | None = None) -> tuple[np.ndarray, np.ndarray]:
    """Read a float range image (EXR/TIFF/PFM): 3 channels X, Y, Z or 1 channel depth."""
    pix = read_float_image(path).astype(np.float64)
    if np.isinf(pix).any():
        raise HeadfitError("range image holds infinite values", path=path)
    ch = pix.shape[2]
    if ch >= 3:
        points = pix[:, :, :3].copy()
        valid = np.isfinite(points).all(axis=-1) & (points > ABS_INVALID * 0.5).all(axis=-1)
        # an all-zero sample is how many writers mark "no return"
        valid &= np.any(points != 0.0, axis=-1)
    elif ch == 1:
        depth = pix[:, :, 0]
        if projection is None:
            raise HeadfitError(
                "1-channel depth image but scan.json gives no 'projection' (orthographic spacing or pinhole fx, fy, cx, cy)",
                path,
            )
        valid = np.isfinite(depth) & (depth > 0)
        points = depth_to_points(np.where(valid, depth, 0.0), projection, path)
    else:
        raise HeadfitError(f"range image must have 1 (depth) or 3 (X, Y, Z) channels, found {ch}", path)
    points[~valid] = np.nan
    return points, valid


def write_range_image(path, points: np.ndarray, valid: np.ndarray | None = None) -> None:
    """Write a 3-channel float X, Y, Z range image (EXR/TIFF/PFM), NaN where invalid."""
    pts = np.array(points, dtype=np.float32)
    if valid is not None:
        pts[~valid] = np.nan
    if suffix(path) == ".pfm":  # PFM has no NaN convention across readers: use zeros
        pts = np.nan_to_num(pts, nan=0.0)
    write_image(path, pts)


# --------------------------------------------------------------------------------------------
# depth cameras (Kinect, RealSense, TrueDepth exports)
# --------------------------------------------------------------------------------------------
def read_depth(path, depth_scale=None, mm_per_scan_unit: float = 1.0) -> np.ndarray:
    """A depth camera's 1-channel depth image in scan units, 0 where invalid.

    A PNG must hold 16-bit integers (the cameras' export; 8 bits give 256 depth levels): a value
    times ``depth_scale`` (metres per unit, default :data:`DEFAULT_DEPTH_SCALE`) is metres.
    A float TIFF/EXR/PFM is in scan units already unless ``depth_scale`` is given.
    """
    path = Path(path)
    if suffix(path) == ".png":
        import cv2  # lazy: only depth PNGs need it

        if not path.is_file():
            raise HeadfitError("file not found", path=path)
        raw = cv2.imread(str(path), cv2.IMREAD_UNCHANGED)
        if raw is None:
            raise HeadfitError("cannot read the depth PNG", path=path)
        if raw.dtype != np.uint16 or raw.ndim != 2:
            raise HeadfitError(f"a depth PNG must be 1-channel 16-bit (this one is {raw.dtype}, "
                               f"{1 if raw.ndim == 2 else raw.shape[2]} channel(s))", path=path)
        depth = raw.astype(np.float64)
        scale = DEFAULT_DEPTH_SCALE if depth_scale is None else depth_scale
    else:
        pix = read_float_image(path).astype(np.float64)
        if pix.shape[2] != 1:
            raise HeadfitError(f"a depth image must have 1 channel, found {pix.shape[2]}", path=path)
        depth = pix[:, :, 0]
        scale = depth_scale
    if scale is not None:
        scale = positive_number(scale, "scan.json 'depth_scale' must be a positive number (metres per unit)", path)
        depth = depth * (scale * 1000.0 / mm_per_scan_unit)
    return np.where(np.isfinite(depth) & (depth > 0), depth, 0.0)


def positive_number(value, message: str, where=None) -> float:
    """``value`` as a float > 0, else a one-line :class:`HeadfitError` saying ``message``."""
    try:
        out = float(value)
    except (TypeError, ValueError):
        out = float("nan")
    if not out > 0 or not np.isfinite(out) or isinstance(value, bool):
        raise HeadfitError(message, where)
    return out


def mirror_projection(projection: dict, width: int) -> dict:
    """Pinhole intrinsics of an image flipped left-right: ``cx → W − cx`` (our pixel convention,
    origin at the top-left corner, so the flip is ``x → W − x``)."""
    out = dict(projection)
    if str(out.get("type", "pinhole")).lower() == "pinhole" and "cx" in out:
        out["cx"] = width - float(out["cx"])
    return out


def mirror_transform(T) -> np.ndarray:
    """A rigid transform between two cameras as seen in their left-right flipped images:
    ``M T M`` with ``M = diag(−1, 1, 1, 1)`` (still a rotation: det M² = 1)."""
    M = np.diag([-1.0, 1.0, 1.0, 1.0])
    return M @ np.asarray(T, np.float64) @ M


def quantization_step(depth: np.ndarray, valid: np.ndarray) -> float | None:
    """The depth step of a quantised depth image, from the histogram of neighbour differences.

    On a quantised surface most non-zero differences between adjacent pixels are one step (the
    terraces' risers) and nearly all are whole multiples of it; the most common small non-zero
    difference is taken and accepted when ≥ 80 % of the differences below 20 steps are within
    0.1 step of a multiple. None for continuous (not quantised) depth.
    """
    d = np.concatenate([np.abs(np.diff(depth, axis=a))[valid[1:] & valid[:-1] if a == 0 else
                                                       valid[:, 1:] & valid[:, :-1]] for a in (0, 1)])
    d = d[d > 0]
    if d.size < 50:
        return None
    lo = np.percentile(d, 2)
    counts, edges = np.histogram(d, bins=160, range=(0.0, 40.0 * lo))
    k = int(np.argmax(counts))
    inbin = d[(d >= edges[k]) & (d <= edges[k + 1])]
    q = float(inbin.mean()) if inbin.size else 0.0
    if not q > 0:
        return None
    r = d[d < 20 * q] / q
    return q if r.size and np.mean(np.abs(r - np.round(r)) < 0.1) >= 0.8 else None


def smooth_quantized_depth(depth, valid, step: float, spatial: float = 2.0, edge_steps: float = 10.0) -> np.ndarray:
    """Edge-preserving smoothing of a quantised depth grid (the terraces of a depth camera).

    A bilateral filter on depth: spatial sigma ``spatial`` px (window ±2σ), range sigma 1.5
    steps (so a terrace's neighbours, one step off, count), no weight across invalid pixels
    nor across a depth difference over ``edge_steps`` steps (a real edge: nose, chin, head
    against background). Invalid pixels are returned unchanged.
    """
    depth = np.asarray(depth, np.float64)
    R, C = depth.shape
    r = int(np.ceil(2 * spatial))
    sr2 = 2.0 * (1.5 * step) ** 2
    D = np.pad(np.where(valid, depth, 0.0), r)
    V = np.pad(valid, r)
    acc = np.zeros((R, C))
    wsum = np.zeros((R, C))
    base = np.where(valid, depth, 0.0)
    for dy in range(-r, r + 1):
        for dx in range(-r, r + 1):
            ws = np.exp(-(dx * dx + dy * dy) / (2.0 * spatial * spatial))
            nb = D[r + dy: r + dy + R, r + dx: r + dx + C]
            diff = nb - base
            w = ws * np.exp(-diff * diff / sr2) * (V[r + dy: r + dy + R, r + dx: r + dx + C]
                                                   & (np.abs(diff) <= edge_steps * step))
            acc += w * nb
            wsum += w
    return np.where(valid & (wsum > 0), acc / np.maximum(wsum, 1e-300), depth)


def black_pixels(image, threshold: float = 0.02) -> np.ndarray:
    """(H, W) bool: pixels with every channel below ``threshold``, a depth camera's colour
    where nothing was registered (no colour, not black skin)."""
    return (np.asarray(image) < threshold).all(axis=-1)


def register_color(depth, valid, depth_projection: dict, color, color_projection: dict, depth_to_color,
                   m_per_unit: float, path=None) -> tuple[np.ndarray, np.ndarray]:
    """The colour image resampled onto the depth grid: each depth pixel's point projected into
    the colour camera and the colour sampled there (bilinear).

    ``depth_to_color`` is the 4×4 rigid transform from the depth camera's frame to the colour
    camera's, both in the computer-vision convention (x right, y down, z forward, what
    calibration tools give), translation in metres; ``m_per_unit`` turns scan units to metres.

    Returns ``(reflectance (R, C, 3) float32, registered (R, C) bool)``: registered is False for
    invalid depth, a point behind the colour camera or outside its image, and for colour pixels
    that are black (:func:`black_pixels`) or blend with one.
    """
    import cv2  # lazy: only registered depth captures need it

    try:
        T = np.asarray(depth_to_color, np.float64)
        if T.shape != (4, 4) or not np.isfinite(T).all():
            raise ValueError
        fx, fy = float(color_projection["fx"]), float(color_projection["fy"])
        cx, cy = float(color_projection["cx"]), float(color_projection["cy"])
    except (KeyError, TypeError, ValueError):
        raise HeadfitError("'depth_to_color' must be a 4x4 matrix and 'color_projection' pinhole fx, fy, cx, cy",
                           path) from None
    P = depth_to_points(depth, depth_projection, path).reshape(-1, 3) * m_per_unit
    P[:, 1:] *= -1.0  # our camera frame (y up, looking along −z) → x right, y down, z forward
    Q = P @ T[:3, :3].T + T[:3, 3]
    z = Q[:, 2]
    front = z > 1e-9
    zs = np.where(front, z, 1.0)
    u = (fx * Q[:, 0] / zs + cx).reshape(depth.shape)
    v = (fy * Q[:, 1] / zs + cy).reshape(depth.shape)
    H, W = color.shape[:2]
    inside = front.reshape(depth.shape) & (u >= 0) & (u <= W) & (v >= 0) & (v <= H) & valid
    # pixel centres sit at +0.5 in our convention; cv2.remap samples at integer centres
    mx, my = (u - 0.5).astype(np.float32), (v - 0.5).astype(np.float32)
    img = cv2.remap(np.ascontiguousarray(color, np.float32), mx, my, cv2.INTER_LINEAR,
                    borderMode=cv2.BORDER_REPLICATE)
    black = cv2.remap(black_pixels(color).astype(np.float32), mx, my, cv2.INTER_LINEAR,
                      borderMode=cv2.BORDER_REPLICATE)
    registered = inside & (black == 0)
    img[~inside] = 0.0
    return np.clip(img, 0.0, 1.0), registered


# --------------------------------------------------------------------------------------------
# mesh scans
# --------------------------------------------------------------------------------------------
def _image_from_pil(img) -> np.ndarray:
    arr = np.asarray(img.convert("RGB"), dtype=np.float32) / 255.0
    return arr


def read_mesh(path) -> RawMesh:
    """Read a mesh scan (PLY/OBJ/STL/OFF/glb/glTF; .vtk/.vtp with the ``vtk`` extra) with its texture
    (uv + image) or vertex colours.

    The vertices keep the file's order (``process=False``) except in STL, which stores every
    triangle's corners apart: those are merged (first occurrence first) so the scan is one
    connected surface. A glb/glTF scene's geometries are merged with their node transforms
    applied; the base-colour texture and its uv are kept.
    """
    import trimesh  # lazy: trimesh is heavy and only mesh scans need it

    path = Path(path)
    if not path.is_file():
        raise HeadfitError("file not found", path=path)
    ext = suffix(path)
    if ext in (".vtk", ".vtp"):
        return _read_vtk(path)
    try:
        if ext in (".glb", ".gltf"):
            m = _scene_mesh(trimesh.load(str(path), process=False), path)
        else:
            m = trimesh.load(str(path), process=False, force="mesh")
    except HeadfitError:
        raise
    except Exception as e:  # trimesh raises many types for bad files
        raise HeadfitError(f"cannot read mesh: {e}".splitlines()[0], path=path) from None
    if not isinstance(m, trimesh.Trimesh) or len(m.faces) == 0:
        raise HeadfitError("no triangles in the mesh", path=path)
    if ext == ".stl":
        m.merge_vertices()
    v = np.asarray(m.vertices, dtype=np.float64)
    f = np.asarray(m.faces, dtype=np.int64)
    if not np.isfinite(v).all():
        raise HeadfitError("NaN or infinite vertex coordinates", path=path)
    uv = colors = texture = None
    tpath = None
    vis = m.visual
    if getattr(vis, "kind", None) == "texture":
        if getattr(vis, "uv", None) is not None and len(vis.uv) == len(v):
            uv = np.asarray(vis.uv, dtype=np.float64)
        mat = getattr(vis, "material", None)
        img = getattr(mat, "image", None) if mat is not None else None
        if img is None and mat is not None and hasattr(mat, "baseColorTexture"):
            img = mat.baseColorTexture
        if img is not None:
            texture = _image_from_pil(img)
            fname = getattr(img, "filename", None)
            tpath = Path(fname) if fname else None
    elif getattr(vis, "kind", None) == "vertex":
        colors = np.asarray(vis.vertex_colors[:, :3], dtype=np.float32) / 255.0
    return RawMesh(v, f, uv, colors, texture, tpath)


def _scene_mesh(loaded, path):
    """One mesh of a glTF scene: its geometries with their node transforms applied, merged
    (trimesh packs several base-colour textures into one atlas)."""
    import trimesh  # lazy: trimesh is heavy and only mesh scans need it

    if isinstance(loaded, trimesh.Trimesh):
        return loaded
    parts = [g for g in loaded.dump(concatenate=False) if isinstance(g, trimesh.Trimesh) and len(g.faces)]
    if not parts:
        raise HeadfitError("no triangles in the glTF scene", path=path)
    return parts[0] if len(parts) == 1 else trimesh.util.concatenate(parts)


def _read_vtk(path) -> RawMesh:
    """A VTK mesh (legacy ``.vtk`` of any dataset type, XML ``.vtp``) through VTK itself, the
    ``vtk`` extra: its surface as triangles, with its texture coordinates and its RGB point
    colours when it has them."""
    try:
        # lazy: the vtk wheel is large and optional; only VTK scans need it
        from vtkmodules import vtkCommonCore, vtkFiltersCore, vtkFiltersGeometry, vtkIOLegacy, vtkIOXML
        from vtkmodules.util.numpy_support import vtk_to_numpy  # lazy: as above
    except ImportError:
        raise HeadfitError('reading VTK meshes needs VTK: pip install "headfit[vtk]"', path=path) from None
    vtkCommonCore.vtkObject.GlobalWarningDisplayOff()  # a bad file is our one line, not VTK's console dump
    if suffix(path) == ".vtp":
        reader = vtkIOXML.vtkXMLPolyDataReader()
    else:
        reader = vtkIOLegacy.vtkDataSetReader()
        reader.ReadAllTCoordsOn()
        reader.ReadAllScalarsOn()
    reader.SetFileName(str(path))
    reader.Update()
    data = reader.GetOutputDataObject(0)
    if reader.GetErrorCode() or data is None or not data.GetNumberOfPoints():
        raise HeadfitError("cannot read mesh: not a VTK dataset with points", path=path)
    surface = vtkFiltersGeometry.vtkGeometryFilter()
    surface.SetInputData(data)
    triangles = vtkFiltersCore.vtkTriangleFilter()  # polygons and strips to triangles; lines and vertices dropped
    triangles.SetInputConnection(surface.GetOutputPort())
    triangles.PassLinesOff()
    triangles.PassVertsOff()
    triangles.Update()
    mesh = triangles.GetOutput()
    if not mesh.GetNumberOfPolys():
        raise HeadfitError("no triangles in the mesh", path=path)
    v = vtk_to_numpy(mesh.GetPoints().GetData()).astype(np.float64)
    f = vtk_to_numpy(mesh.GetPolys().GetConnectivityArray()).astype(np.int64).reshape(-1, 3)
    if not np.isfinite(v).all():
        raise HeadfitError("NaN or infinite vertex coordinates", path=path)
    pd = mesh.GetPointData()
    uv = colors = None
    if pd.GetTCoords() is not None and pd.GetTCoords().GetNumberOfComponents() >= 2:
        uv = vtk_to_numpy(pd.GetTCoords())[:, :2].astype(np.float64)  # VTK's v runs up, as OBJ's
    sc = pd.GetScalars()
    if sc is not None and sc.GetNumberOfComponents() in (3, 4):
        c = vtk_to_numpy(sc)[:, :3].astype(np.float32)
        colors = c / 255.0 if sc.GetDataTypeAsString() == "unsigned char" else np.clip(c, 0.0, 1.0)
    return RawMesh(v, f, uv, colors, None, None)


def write_mesh_ply(path, vertices, faces, uv=None, colors=None) -> None:
    """Write a binary PLY with optional per-vertex ``s, t`` texture coordinates and colours."""
    v = np.asarray(vertices, dtype=np.float32)
    f = np.asarray(faces, dtype=np.int32)
    props = [("x", "f4"), ("y", "f4"), ("z", "f4")]
    cols = [v]
    if uv is not None:
        props += [("s", "f4"), ("t", "f4")]
        cols.append(np.asarray(uv, dtype=np.float32))
    vert = np.empty(len(v), dtype=props + ([("red", "u1"), ("green", "u1"), ("blue", "u1")] if colors is not None else []))
    vert["x"], vert["y"], vert["z"] = v[:, 0], v[:, 1], v[:, 2]
    if uv is not None:
        vert["s"], vert["t"] = cols[1][:, 0], cols[1][:, 1]
    if colors is not None:
        c8 = np.round(np.clip(np.asarray(colors, dtype=np.float32), 0, 1) * 255).astype(np.uint8)
        vert["red"], vert["green"], vert["blue"] = c8[:, 0], c8[:, 1], c8[:, 2]
    face = np.empty(len(f), dtype=[("n", "u1"), ("i", "<i4", (3,))])
    face["n"] = 3
    face["i"] = f
    tname = {"f": "float", "u": "uchar"}
    head = ["ply", "format binary_little_endian 1.0", f"comment {MARK}", f"element vertex {len(v)}"]
    head += [f"property {tname[vert.dtype[n].kind]} {n}" for n in vert.dtype.names]
    head += [f"element face {len(f)}", "property list uchar int vertex_indices", "end_header"]
    write_bytes(path, ("\n".join(head) + "\n").encode() + vert.tobytes() + face.tobytes())


def write_mesh_obj(path, vertices, faces, uv=None, texture=None, colors=None) -> None:
    """Write an OBJ (+ MTL + PNG texture beside it when ``texture`` is given), atomically.

    All files are written under temporary names and renamed only when every one is complete.
    Vertex colours, when given and there is no texture, go on the ``v`` lines (x y z r g b).
    """
    path = Path(path)
    v = np.asarray(vertices, dtype=np.float64)
    f = np.asarray(faces, dtype=np.int64) + 1
    parts = [f"# {MARK} (scan frame and units)\n"]
    stem = path.stem
    if texture is not None:
        parts.append(f"mtllib {stem}.mtl\n")
    if colors is not None and texture is None:
        parts.append(_lines("v", np.hstack([v, np.asarray(colors, dtype=np.float64)]), "%.6f"))
    else:
        parts.append(_lines("v", v, "%.6f"))
    if uv is not None:
        parts.append(_lines("vt", np.asarray(uv, dtype=np.float64), "%.6f"))
    if texture is not None:
        parts.append(f"usemtl {stem}\n")
    if uv is not None:
        parts.append(_lines("f", np.repeat(f, 2, axis=1), "%d", pattern="{0}/{1} {2}/{3} {4}/{5}"))
    else:
        parts.append(_lines("f", f, "%d"))
    with contextlib.ExitStack() as stack:
        if texture is not None:
            # the temporaries are renamed in reverse order on exit: OBJ first, texture last
            tpng = stack.enter_context(output_file(path.with_name(stem + ".png")))
            tmtl = stack.enter_context(output_file(path.with_name(stem + ".mtl")))
            write_image(tpng, texture)
            tpng.write_bytes(mark_png(tpng.read_bytes()))  # so a rerun knows the file is ours
            tmtl.write_text(f"# {MARK}\nnewmtl {stem}\nKa 1 1 1\nKd 1 1 1\nKs 0 0 0\nillum 1\nmap_Kd {stem}.png\n")
        tobj = stack.enter_context(output_file(path))
        tobj.write_text("".join(parts))


def _lines(tag, arr, fmt, pattern=None) -> str:
    if len(arr) == 0:
        return ""
    buf = io.StringIO()
    if pattern is None:
        np.savetxt(buf, arr, fmt=fmt, delimiter=" ")
        return "".join(f"{tag} {ln}\n" for ln in buf.getvalue().splitlines())
    ff = arr.astype(np.int64)
    return "".join(tag + " " + pattern.format(*row) + "\n" for row in ff.tolist())


def is_range_candidate(path) -> bool:
    """Does the file name look like a range file (by extension alone)?"""
    return suffix(path) in _ABS_EXT + FLOAT_RANGE_EXT + MESH_EXT


__all__ = [
    "RawMesh",
    "ABS_INVALID",
    "read_abs",
    "parse_abs",
    "format_abs",
    "write_abs",
    "read_image",
    "read_float_image",
    "write_image",
    "read_range_image",
    "write_range_image",
    "depth_to_points",
    "read_mesh",
    "read_depth",
    "mirror_projection",
    "mirror_transform",
    "quantization_step",
    "smooth_quantized_depth",
    "black_pixels",
    "register_color",
    "write_mesh_ply",
    "write_mesh_obj",
    "suffix",
    "positive_number",
]
