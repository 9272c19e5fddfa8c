"""Scan folders: find the range file and the reflectance image, read them, register them.

A scan folder holds one range file (``.abs``/``.abs.gz``, an EXR/TIFF/PFM float image, a
depth camera's 16-bit PNG, or a PLY/OBJ/STL/OFF/glb/glTF/VTK mesh scan), one reflectance image,
and optionally ``landmarks.json`` and ``scan.json``.
See ``docs/scan_folder.md`` for the format. Everything wrong with a folder is a one-line
:class:`~headfit.errors.HeadfitError` naming the file.
"""

from __future__ import annotations

import re
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from adapt.scan import rangeio
from headfit.errors import HeadfitError, read_json
from headfit.triangles import outward_faces
from headfit.units import guess_units, mm_per_unit
from adapt.scan.rangeio import RawMesh


# Extensions that are only ever one thing; EXR/TIFF can be either a range or a reflectance.
_RANGE_ONLY = (".abs", ".abs.gz", ".pfm", ".ply", ".obj", ".stl", ".off", ".glb", ".gltf", ".vtk", ".vtp")
_IMAGE_ONLY = (".png", ".jpg", ".jpeg", ".ppm", ".pgm", ".pnm", ".bmp")
_EITHER = (".exr", ".tif", ".tiff")
_RANGE_HINT = re.compile(r"range|depth|xyz|points|abs", re.I)
_IMAGE_HINT = re.compile(r"reflect|texture|colou?r|rgb|image|photo|albedo|tex", re.I)
_IGNORED = {"landmarks.json", "scan.json", "gt.json"}
#: Without scan.json "range", a PNG whose name starts with this is a depth camera's depth image.
_DEPTH_PNG = re.compile(r"^depth", re.I)
#: scan.json keys that make a 1-channel depth image a depth camera's (smoothed, mirrored,
#: registered); a 16-bit PNG is one anyway. Laser range data never has them.
DEPTH_CAMERA_KEYS = ("depth_scale", "quantization_mm", "mirrored", "color_projection", "depth_to_color")


@dataclass
class Scan:
    """One scan as loaded from its folder (scan frame and units)."""

    folder: Path
    points: np.ndarray | None  # (R, C, 3) float64 in scan units, NaN where invalid (range scans)
    valid: np.ndarray | None  # (R, C) bool
    reflectance: np.ndarray  # (H, W, 3) float32 RGB [0, 1]
    range_to_image: np.ndarray  # (2, 3) affine: [x, y] = A @ [c + 0.5, r + 0.5, 1]
    units: str = "mm"
    mesh: RawMesh | None = None  # mesh scans (PLY/OBJ/STL/OFF/glb/VTK)
    files: dict = field(default_factory=dict)
    meta: dict = field(default_factory=dict)
    #: (H, W) bool over ``reflectance``: False where the colour is no colour (a depth camera's
    #: black or unregistered pixels) and must not be sampled as skin; None: all of it is colour.
    reflectance_valid: np.ndarray | None = None

    @property
    def shape(self) -> tuple[int, int] | None:
        """``(R, C)`` of the range grid, None for mesh scans."""
        return None if self.points is None else self.points.shape[:2]

    def pixel_coords(self, rows=None, cols=None) -> np.ndarray:
        """Reflectance pixel coordinates ``(…, 2)`` of range pixel centres (all when no args)."""
        if rows is None:
            R, C = self.shape
            cols, rows = np.meshgrid(np.arange(C), np.arange(R))
        A = self.range_to_image
        c = np.asarray(cols, dtype=np.float64) + 0.5
        r = np.asarray(rows, dtype=np.float64) + 0.5
        return np.stack([A[0, 0] * c + A[0, 1] * r + A[0, 2], A[1, 0] * c + A[1, 1] * r + A[1, 2]], axis=-1)


def default_range_to_image(rows: int, cols: int, height: int, width: int) -> np.ndarray:
    """Same field of view: range pixel centre (r, c) ↔ ((c + .5)·W/C, (r + .5)·H/R)."""
    return np.array([[width / cols, 0.0, 0.0], [0.0, height / rows, 0.0]])


def _read_meta(path: Path) -> dict:
    meta = read_json(path, "scan.json")
    if not isinstance(meta, dict):
        raise HeadfitError("must be a JSON object", path=path)
    return meta


def find_scan_files(folder) -> dict:
    """Find the range file, reflectance, landmarks.json and scan.json in a scan folder.

    Returns ``{"range", "reflectance", "landmarks", "scan_json"}`` (Paths or None) and raises
    :class:`HeadfitError` for a missing/empty folder or ambiguous/missing range file.
    """
    folder = Path(folder)
    if not folder.exists():
        raise HeadfitError("scan folder does not exist", path=folder)
    if not folder.is_dir():
        raise HeadfitError("not a folder (a scan is a folder holding a range file and a reflectance image)", path=folder)
    entries = sorted(p for p in folder.iterdir() if p.is_file() and not p.name.startswith("."))
    if not entries:
        raise HeadfitError("empty folder: expected a range file and a reflectance image", path=folder)
    scan_json = folder / "scan.json" if (folder / "scan.json").is_file() else None
    meta = _read_meta(scan_json) if scan_json else {}
    landmarks = folder / "landmarks.json" if (folder / "landmarks.json").is_file() else None

    def named(key):
        if key not in meta:
            return None
        p = folder / str(meta[key])
        if not p.is_file():
            raise HeadfitError(f"scan.json names {key} file {meta[key]!r}, which is missing", path=p)
        return p

    rng, refl = named("range"), named("reflectance")
    ranges, images, either = [], [], []
    for p in entries:
        if p.name in _IGNORED or p in (rng, refl):
            continue
        ext = rangeio.suffix(p)
        if ext in _RANGE_ONLY or (ext == ".png" and _DEPTH_PNG.match(p.name)):
            ranges.append(p)
        elif ext in _IMAGE_ONLY:
            images.append(p)
        elif ext in _EITHER:
            either.append(p)
    # EXR/TIFF: the name decides when it can, then whichever role is still empty.
    rest = []
    for p in either:
        if _RANGE_HINT.search(p.stem) and not _IMAGE_HINT.search(p.stem):
            ranges.append(p)
        elif _IMAGE_HINT.search(p.stem):
            images.append(p)
        else:
            rest.append(p)
    for p in rest:
        (ranges if rng is None and not ranges else images).append(p)
    if rng is None:
        if len(ranges) > 1:
            names = ", ".join(p.name for p in ranges)
            raise HeadfitError(
                f"several candidate range files ({names}); keep one or name it in scan.json 'range'", path=folder
            )
        if not ranges:
            raise HeadfitError(
                "no range file (.abs, .abs.gz, EXR/TIFF/PFM float image, depth*.png, PLY/OBJ/STL/OFF/glb/glTF/VTK "
                "mesh) in the folder", path=folder
            )
        rng = ranges[0]
    if refl is None and images:
        if len(images) > 1:
            hinted = [p for p in images if _IMAGE_HINT.search(p.stem)]
            if len(hinted) != 1:
                names = ", ".join(p.name for p in images)
                raise HeadfitError(
                    f"several candidate reflectance images ({names}); keep one or name it in scan.json 'reflectance'",
                    path=folder,
                )
            images = hinted
        refl = images[0]
    return {"range": rng, "reflectance": refl, "landmarks": landmarks, "scan_json": scan_json, "_meta": meta}


def _palette_texture(colors: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Vertex colours as a texture: one pixel per vertex, uv at the pixel centre."""
    n = len(colors)
    w = int(np.ceil(np.sqrt(n)))
    h = int(np.ceil(n / w))
    tex = np.zeros((h * w, 3), dtype=np.float32)
    tex[:n] = colors
    i = np.arange(n)
    x, y = i % w + 0.5, i // w + 0.5
    uv = np.stack([x / w, 1.0 - y / h], axis=1)
    return tex.reshape(h, w, 3), uv


def head_extent(points: np.ndarray) -> float:
    """The largest extent along x, y or z of ``points`` (N, 3), in their own units.

    From the 0.5th to the 99.5th percentile per axis, so that a few stray samples (a speck of
    dust in front of a laser scanner, a mesh's forgotten far vertex) do not decide it.
    """
    p = np.asarray(points, dtype=np.float64).reshape(-1, 3)
    p = p[np.isfinite(p).all(axis=1)]
    if len(p) < 2:
        return float("nan")
    lo, hi = np.percentile(p, [0.5, 99.5], axis=0)
    return float((hi - lo).max())


def _guessed_units(points, meta: dict) -> tuple[str, dict]:
    """Units for a scan whose ``scan.json`` states none: guessed from the head's size.

    Returns the units and ``meta`` with the guess recorded (``_units``) and, when the guess is
    not the documented default (mm) or nothing fits, a warning in ``_warnings`` that the report
    shows: what was assumed and how to state it.
    """
    extent = head_extent(points)
    guess = guess_units(extent)
    meta = {**meta, "_units": {"guessed": guess or "mm", "extent": extent}}
    how = 'state the units in scan.json, e.g. {"units": "mm"} (mm, cm, m, in or inch)'
    if guess == "mm":
        return "mm", meta  # the documented default, and the size agrees: nothing to say
    if guess is None:
        msg = (f"units: scan.json gives none and the scan is {extent:.3g} units across, which no unit "
               f"(mm, cm, m, in) makes head-sized; assumed mm: {how}")
        guess = "mm"
    else:
        msg = (f"units: scan.json gives none; the scan is {extent:.3g} units across, a head-sized "
               f"{extent * mm_per_unit(guess):.0f} mm if in {guess!r}, so {guess!r} was assumed: {how}")
    meta["_warnings"] = list(meta.get("_warnings", [])) + [msg]
    return guess, meta


def load_scan(folder) -> Scan:
    """Load a scan folder into a :class:`Scan`.

    Parameters
    ----------
    folder : str or Path
        The scan folder (see ``docs/scan_folder.md``).

    Returns
    -------
    Scan
        Its ``units`` are ``scan.json``'s ``units`` when given (never second-guessed); else they
        are guessed from the head's size (:func:`headfit.units.guess_units` on
        :func:`head_extent` of the valid points or the mesh's vertices), recorded in
        ``meta["_units"]``, and a guess other than mm leaves a warning in ``meta["_warnings"]``.

    Raises
    ------
    HeadfitError
        For a missing or empty folder, several or no range files, unreadable or inconsistent
        range data, no valid samples, a missing/unreadable reflectance, or a reflectance whose
        aspect ratio does not match the grid when ``scan.json`` gives no mapping.
    """
    folder = Path(folder)
    found = find_scan_files(folder)
    meta = found.pop("_meta")
    files = found
    stated = meta.get("units") is not None
    units = str(meta["units"]) if stated else "mm"
    mm_per_unit(units, where=files["scan_json"])  # one line for an unknown unit
    rng = files["range"]
    ext = rangeio.suffix(rng)

    if ext in rangeio.MESH_EXT:
        mesh = rangeio.read_mesh(rng)
        # F*'s normals face outwards whichever way the scanner wound its triangles (the fit's
        # normal tests and the landmark checks' handedness read them)
        mesh.faces = outward_faces(mesh.vertices, mesh.faces)
        if meta.get("flip_v") and mesh.uv is not None:
            if not isinstance(meta["flip_v"], bool):
                raise HeadfitError("'flip_v' must be true or false", path=files["scan_json"])
            mesh.uv = np.c_[mesh.uv[:, 0], 1.0 - mesh.uv[:, 1]]  # texture coordinates of the other convention
        if files["reflectance"] is not None:
            refl = rangeio.read_image(files["reflectance"])
            if mesh.texture is None and mesh.uv is not None:
                mesh.texture = refl  # a texture image beside the mesh (VTK, PLY with uv): its views show it
        elif mesh.texture is not None:
            refl = mesh.texture
        elif mesh.colors is not None:
            refl, mesh.uv = _palette_texture(mesh.colors)
            meta = {**meta, "_texture": "vertex colours as a palette texture"}
        else:
            # geometry-only scans (e.g. decimated research scans): a flat grey stands in
            refl = np.full((8, 8, 3), 0.7, np.float32)
            mesh.uv = np.full((len(mesh.vertices), 2), 0.5)
            meta = {**meta, "_texture": "none: the mesh scan has no colour; flat grey texture"}
        if mesh.uv is None:
            if mesh.colors is None:
                raise HeadfitError("mesh scan has a reflectance image but no texture coordinates", path=rng)
            refl, mesh.uv = _palette_texture(mesh.colors)
        if not stated:
            units, meta = _guessed_units(mesh.vertices, meta)
        return Scan(folder, None, None, refl, np.eye(2, 3), units, mesh, files, meta)

    if ext == ".png" or any(k in meta for k in DEPTH_CAMERA_KEYS):
        return _load_depth_camera(folder, files, meta, units if stated else None)
    if ext in (".abs", ".abs.gz"):
        points, valid = rangeio.read_abs(rng)
    else:
        points, valid = rangeio.read_range_image(rng, meta.get("projection"))
    if not valid.any():
        raise HeadfitError("no valid samples in the range grid", path=rng)
    if files["reflectance"] is None:
        raise HeadfitError("no reflectance image (PNG, JPEG, TIFF, PPM, EXR) in the folder", path=folder)
    refl = rangeio.read_image(files["reflectance"])
    A = _range_to_image(meta, files, valid.shape, refl.shape[:2])
    if not stated:
        units, meta = _guessed_units(points[valid], meta)
    return Scan(folder, points, valid, refl, A, units, None, files, meta)


def _range_to_image(meta: dict, files: dict, grid, image, mirrored: bool = False) -> np.ndarray:
    """scan.json's ``range_to_image`` (for the stored images; flipped with them when
    ``mirrored``), else the same field of view, which needs the same aspect ratio."""
    (R, C), (H, W) = grid, image
    if "range_to_image" not in meta:
        if abs(W / C - H / R) > 0.01 * max(W / C, H / R):
            raise HeadfitError(
                f"reflectance is {W}x{H} but the range grid is {C}x{R} (different aspect ratio) and scan.json gives no "
                "'range_to_image' mapping",
                path=files["reflectance"],
            )
        return default_range_to_image(R, C, H, W)
    try:
        A = np.asarray(meta["range_to_image"], dtype=np.float64)
        if A.shape != (2, 3) or not np.isfinite(A).all():
            raise ValueError
    except (TypeError, ValueError):
        raise HeadfitError("'range_to_image' must be a 2x3 matrix of numbers", path=files["scan_json"]) from None
    if mirrored:  # x → W − x in the image after c → C − c in the grid (pixel coordinates)
        A = np.array([[-1.0, 0.0, W], [0.0, 1.0, 0.0]]) @ np.vstack([A, [0, 0, 1]]) @ np.array(
            [[-1.0, 0.0, C], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]])
    return A


def _depth_step(depth, valid, meta: dict, mm: float, where) -> tuple[float | None, str]:
    """The depth camera's quantisation step in scan units and where it came from: scan.json's
    ``quantization_mm`` (0 or false: none), else inferred from the depth differences."""
    q = meta.get("quantization_mm")
    if q is None:
        step = rangeio.quantization_step(depth, valid)
        return step, "inferred" if step else "none found"
    if q is False or q == 0:
        return None, "off"
    q = rangeio.positive_number(q, "'quantization_mm' must be a positive number of mm (0 or false: no smoothing)",
                                where)
    return q / mm, "scan.json"


def _load_depth_camera(folder: Path, files: dict, meta: dict, units: str | None) -> Scan:
    """A depth camera's capture (docs/scan_folder.md, *Depth cameras*): the depth image (16-bit
    PNG or 1-channel float) mirrored back when ``mirrored``, smoothed by its quantisation step,
    turned into points by its pinhole ``projection``; the colour registered onto the depth grid
    when ``color_projection`` + ``depth_to_color`` are given; black/unregistered colour marked in
    :attr:`Scan.reflectance_valid`. A PNG's depth is metric (``depth_scale``): its units default
    to mm instead of being guessed."""
    rng, sj = files["range"], files["scan_json"]
    png = rangeio.suffix(rng) == ".png"
    unit = units or "mm"
    mm = mm_per_unit(unit)
    depth = rangeio.read_depth(rng, meta.get("depth_scale"), mm)
    proj = meta.get("projection")
    if not isinstance(proj, dict):
        raise HeadfitError("a depth image needs scan.json 'projection': "
                           '{"type": "pinhole", "fx", "fy", "cx", "cy"} (or orthographic spacing)', path=sj or rng)
    if files["reflectance"] is None:
        raise HeadfitError("no reflectance (colour) image in the folder", path=folder)
    refl = rangeio.read_image(files["reflectance"])
    mirrored = meta.get("mirrored", False)
    if not isinstance(mirrored, bool):
        raise HeadfitError("'mirrored' must be true or false", path=sj)
    cproj, d2c = meta.get("color_projection"), meta.get("depth_to_color")
    if (cproj is None) != (d2c is None):
        raise HeadfitError("colour registration needs both 'color_projection' and 'depth_to_color'", path=sj)
    (R, C), (H, W) = depth.shape, refl.shape[:2]
    if mirrored:  # everything in scan.json describes the stored (mirrored) images: flip it too
        depth, refl = depth[:, ::-1].copy(), np.ascontiguousarray(refl[:, ::-1])
        proj = rangeio.mirror_projection(proj, C)
        if cproj is not None:
            cproj = rangeio.mirror_projection(cproj, W) if isinstance(cproj, dict) else cproj
            d2c = rangeio.mirror_transform(d2c) if np.shape(d2c) == (4, 4) else d2c
    valid = depth > 0
    if not valid.any():
        raise HeadfitError("no valid samples in the depth image (all 0)", path=rng)
    step, how = _depth_step(depth, valid, meta, mm, sj)
    if step:
        depth = rangeio.smooth_quantized_depth(depth, valid, step)
    points = rangeio.depth_to_points(depth, proj, sj or rng)
    points[~valid] = np.nan
    if cproj is not None:
        refl, refl_valid = rangeio.register_color(depth, valid, proj, refl, cproj, d2c, mm / 1000.0, sj)
        A = default_range_to_image(R, C, R, C)
    else:
        A = _range_to_image(meta, files, (R, C), (H, W), mirrored)
        refl_valid = ~rangeio.black_pixels(refl)
    meta = {**meta, "_depth": {"mirrored": mirrored, "registered": cproj is not None,
                               "quantization": step, "quantization_from": how}}
    if units is None and not png:
        unit, meta = _guessed_units(points[valid], meta)
    return Scan(folder, points, valid, refl, A, unit, None, files, meta, reflectance_valid=refl_valid)


__all__ = ["Scan", "load_scan", "find_scan_files", "default_range_to_image", "head_extent"]
