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
mesh scans (PLY, OBJ)
    vertices, faces and a texture (OBJ + MTL + image, PLY with UVs) or vertex colours.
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
MESH_EXT = (".ply", ".obj")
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
# mesh scans
# --------------------------------------------------------------------------------------------
def _image_from_pil(img) -> np.ndarray:
    arr = np.asarray(img.convert("RGB"), dtype=np.float32) / 255.0
    return arr


def read_mesh(path) -> RawMesh:
    """Read a mesh scan (PLY/OBJ) with its texture (uv + image) or vertex colours."""
    import trimesh  # lazy: trimesh is heavy and only mesh scans need it

    path = Path(path)
    if not path.is_file():
        raise HeadfitError("file not found", path=path)
    try:
        m = trimesh.load(str(path), process=False, force="mesh")
    except Exception as e:  # trimesh raises many types for bad files
        raise HeadfitError(f"cannot read mesh: {e}".splitlines()[0], path=path) from None
    if not isinstance(m, trimesh.Trimesh) or len(m.faces) == 0:
        raise HeadfitError("no triangles in the mesh", path=path)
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
    "write_mesh_ply",
    "write_mesh_obj",
    "suffix",
]
