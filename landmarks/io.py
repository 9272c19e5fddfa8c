"""Landmark files: ``landmarks.json`` (read, atomic write keeping unknown keys) and iBUG ``.pts``.

``landmarks.json`` is exactly::

    {"image": "reflectance.png", "points": {"right_eye_outer": [x, y], ...}}

with ``x, y`` in pixels of that image: origin at the image's top-left *corner*, pixel ``(i, j)``
covers ``[i, i+1) x [j, j+1)``, y down, so the centre of the top-left pixel is ``(0.5, 0.5)``.
Any other top-level keys are kept in :attr:`Landmarks.extra` and written back unchanged.

iBUG / menpo ``.pts`` files store 68 ``x y`` pairs (x = column) whose origin is the *centre*
of the top-left pixel, counted from 1 (Matlab style: the top-left pixel's centre is ``(1, 1)``;
menpo's importer subtracts 1 to get 0-based pixel centres). :func:`read_pts` converts them to
our corner-origin convention by subtracting 0.5 from both coordinates (``1.0 -> 0.5``). Drawn on
the menpo sample photos (``takeo``, ``breakingbad``) the converted points sit on the features
(no axis swap, no whole-pixel offset); a half-pixel shift cannot be seen on these images, so
the −0.5 rests on the documented 1-based convention. See ``docs/landmarks.md``.

3D landmark files (points on the scan itself, not on an image: :class:`Points3D`, read by
:func:`read_points3d`) are MeshLab picked points (``.pp``), a JSON
``{"units": "mm", "points": {name: [x, y, z]}}`` and iBUG-order arrays (``.npy`` 68×3, ``.txt``
68 rows ``x y z``, named ``ibug01..68``). :func:`read_landmark_file` reads any landmark file and
returns :class:`Landmarks` or :class:`Points3D` by what the file holds.
"""

from __future__ import annotations

import json
import math
import os
import re
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from headfit.atomic import os_errors_as_user_errors, write_json, write_text
from headfit.errors import HeadfitError, read_json
from headfit.units import mm_per_unit
from landmarks.names import IBUG68

#: Shift from the iBUG/menpo pts convention (1-based pixel centres) to ours (0-based corners).
PTS_OFFSET = -0.5


@dataclass
class Landmarks:
    """2D landmark clicks on one image.

    Attributes
    ----------
    image : str
        Image file name, relative to the folder of the landmark file (the scan folder).
    points : dict of str to (float, float)
        Landmark name -> ``(x, y)`` pixel position (convention in the module docstring).
    extra : dict
        Unknown top-level keys of the file, written back unchanged.
    path : Path or None
        The file the landmarks were read from (used to name it in error messages); not written.
    """

    image: str = "reflectance.png"
    points: dict = field(default_factory=dict)
    extra: dict = field(default_factory=dict)
    path: Path | None = None

    def to_json(self) -> dict:
        d = dict(self.extra)
        d["image"] = self.image
        d["points"] = {k: [float(x), float(y)] for k, (x, y) in self.points.items()}
        return d

    def where(self) -> str:
        """Name for messages: the file, or "landmarks" when not read from a file."""
        return os.fspath(self.path) if self.path is not None else "landmarks"


def _check_point(name, xy, path) -> tuple[float, float]:
    if not isinstance(name, str) or not name:
        raise HeadfitError(f"landmark name {name!r} is not a non-empty string", path=path)
    if not isinstance(xy, (list, tuple)) or len(xy) != 2:
        raise HeadfitError(f"landmark {name!r}: expected [x, y], found {xy!r}", path=path)
    try:
        x, y = float(xy[0]), float(xy[1])
    except (TypeError, ValueError):
        raise HeadfitError(f"landmark {name!r}: coordinates {xy!r} are not numbers", path=path) from None
    if isinstance(xy[0], bool) or isinstance(xy[1], bool) or not (math.isfinite(x) and math.isfinite(y)):
        raise HeadfitError(f"landmark {name!r}: coordinates {xy!r} are not finite numbers", path=path)
    return x, y


def landmarks_from_json(obj, path=None) -> Landmarks:
    """Validate a parsed ``landmarks.json`` object and return :class:`Landmarks`."""
    if not isinstance(obj, dict):
        raise HeadfitError("expected a JSON object with 'image' and 'points'", path=path)
    image = obj.get("image", "reflectance.png")
    if not isinstance(image, str) or not image:
        raise HeadfitError(f"'image' must be a file name, found {image!r}", path=path)
    if Path(image).is_absolute() or ".." in Path(image).parts:
        raise HeadfitError(f"'image' must be a file name inside the scan folder, found {image!r}", path=path)
    pts = obj.get("points")
    if not isinstance(pts, dict):
        raise HeadfitError("'points' must be an object {name: [x, y]}", path=path)
    if _is_3d(obj, path):
        raise HeadfitError("holds 3D points [x, y, z], not clicks on an image: give it to headfit adapt "
                           "(--landmarks), which reads 3D landmark files", path=path)
    points = {name: _check_point(name, xy, path) for name, xy in pts.items()}
    extra = {k: v for k, v in obj.items() if k not in ("image", "points")}
    return Landmarks(image=image, points=points, extra=extra, path=Path(path) if path else None)


def read_landmarks(path) -> Landmarks:
    """Read a ``landmarks.json`` file (or an iBUG ``.pts`` file, by its suffix).

    Raises
    ------
    HeadfitError
        Missing file, invalid JSON, or malformed points (one line naming the file).
    """
    path = Path(path)
    if path.is_dir():
        path = path / "landmarks.json"
    if path.suffix.lower() == ".pts":
        return read_pts(path)
    return landmarks_from_json(read_json(path, "landmark file"), path)


#: Landmark files this process has written: their earlier version is backed up already.
_WRITTEN: set = set()


def backup(path) -> Path | None:
    """Keep a copy of ``path`` as ``path.~N~`` (the first free N) before headfit replaces it.

    Numbered backups, as ``cp --backup=numbered`` makes them: an earlier backup is never
    overwritten. Returns the backup's path, or None when ``path`` does not exist.

    Examples
    --------
    >>> import tempfile
    >>> f = Path(tempfile.mkdtemp()) / "landmarks.json"
    >>> _ = f.write_text("{}")
    >>> backup(f).name, backup(f).name
    ('landmarks.json.~1~', 'landmarks.json.~2~')
    """
    path = Path(path)
    if not path.is_file():
        return None
    with os_errors_as_user_errors(path):
        data = path.read_bytes()
        n = 1
        while True:
            dest = path.with_name(f"{path.name}.~{n}~")
            try:
                fd = os.open(dest, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o666)
            except FileExistsError:
                n += 1
                continue
            with os.fdopen(fd, "wb") as f:
                f.write(data)
            return dest


def write_landmarks(path, lm: Landmarks) -> Path | None:
    """Write ``lm`` to ``path`` atomically; unknown keys already in the file are kept.

    Keys in ``lm.extra`` win over keys found in the existing file; keys that only exist in the
    file on disk (written by another tool since ``lm`` was read) are kept too. The file's
    previous version is kept by :func:`backup` the first time this process replaces it (a
    clicking session saves a scan many times; the version before it is what matters).
    Returns the backup's path, if one was made.
    """
    path = Path(path)
    if path.is_dir():
        path = path / "landmarks.json"
    key = os.path.abspath(path)
    made = backup(path) if key not in _WRITTEN else None
    merged = {}
    if path.exists():
        try:
            old = json.loads(path.read_text(encoding="utf-8"))
            if isinstance(old, dict):
                merged = {k: v for k, v in old.items() if k not in ("image", "points")}
        except (OSError, ValueError):
            pass  # an unreadable old file is simply replaced
    merged.update(lm.to_json())
    # image and points first, for people reading the file
    ordered = {"image": merged.pop("image"), "points": merged.pop("points"), **merged}
    write_json(path, ordered)
    _WRITTEN.add(key)
    return made


_PTS_NUM = re.compile(r"^[-+0-9.eE]+$")


def read_pts(path, image: str | None = None, names=IBUG68) -> Landmarks:
    """Read an iBUG/menpo ``.pts`` file (68 points) into :class:`Landmarks` named ``ibug01..68``.

    The ``.pts`` convention puts the centre of the top-left pixel at ``(1, 1)``; ours puts it at
    ``(0.5, 0.5)``, so both coordinates are shifted by :data:`PTS_OFFSET` (−0.5).

    Parameters
    ----------
    path : path-like
        The ``.pts`` file (``version: 1``, ``n_points: 68``, ``{`` x y lines ``}``).
    image : str, optional
        Image file name to record; defaults to a same-stem image beside the file if one exists.
    names : sequence of str
        Names for the points in file order (iBUG-68 by default).
    """
    path = Path(path)
    try:
        lines = path.read_text(encoding="utf-8", errors="replace").splitlines()
    except FileNotFoundError:
        raise HeadfitError("pts file not found", path=path) from None
    header, body, state = {}, [], "header"
    for ln, raw in enumerate(lines, 1):
        s = raw.strip()
        if not s:
            continue
        if state == "header":
            if s == "{":
                state = "body"
            elif ":" in s:
                k, v = s.split(":", 1)
                header[k.strip()] = v.strip()
            else:
                raise HeadfitError(f"line {ln}: expected 'key: value' or '{{', found {s[:40]!r}", path=path)
        elif state == "body":
            if s == "}":
                state = "done"
                continue
            parts = s.split()
            try:
                xy = tuple(float(p) for p in parts) if all(_PTS_NUM.match(p) for p in parts) else ()
            except ValueError:  # '1e9.5' matches the character class but is no number
                xy = ()
            if len(xy) != 2 or not all(math.isfinite(c) for c in xy):
                raise HeadfitError(f"line {ln}: expected 'x y', found {s[:40]!r}", path=path)
            body.append(xy)
    if state != "done":
        raise HeadfitError("truncated: no closing '}'", path=path)
    try:
        n = int(header.get("n_points", len(body)))
    except ValueError:
        raise HeadfitError(f"n_points {header.get('n_points')!r} is not an integer", path=path) from None
    if n != len(body):
        raise HeadfitError(f"n_points says {n} but {len(body)} points follow", path=path)
    if len(body) != len(names):
        raise HeadfitError(f"expected {len(names)} points, found {len(body)}", path=path)
    if image is None:
        image = path.with_suffix(".png").name
        for ext in (".png", ".jpg", ".jpeg", ".ppm", ".tif", ".tiff", ".exr"):
            if path.with_suffix(ext).exists():
                image = path.with_suffix(ext).name
                break
    points = {nm: (x + PTS_OFFSET, y + PTS_OFFSET) for nm, (x, y) in zip(names, body)}
    return Landmarks(image=image, points=points, extra={}, path=path)


def write_pts(path, lm: Landmarks, names=IBUG68) -> None:
    """Write the iBUG-68 points of ``lm`` as a ``.pts`` file (inverse of :func:`read_pts`)."""
    missing = [n for n in names if n not in lm.points]
    if missing:
        raise HeadfitError(f"cannot write .pts: {len(missing)} points missing (first {missing[0]})", path=path)
    rows = [f"{lm.points[n][0] - PTS_OFFSET:.6f} {lm.points[n][1] - PTS_OFFSET:.6f}" for n in names]
    write_text(path, f"version: 1\nn_points: {len(names)}\n{{\n" + "\n".join(rows) + "\n}\n")


# --------------------------------------------------------------------------- 3D landmark files

#: Suffixes of the files that hold 3D points only (a JSON may hold either; see read_landmark_file).
SUFFIXES_3D = (".pp", ".npy", ".txt")


@dataclass
class Points3D:
    """3D landmarks read from a file: points on the scan's surface, in the file's units.

    Attributes
    ----------
    points3d : dict of str to (3,) ndarray
        Landmark name -> position, in ``units`` (the scan's units when ``units`` is None).
    units : str or None
        The units the file declares (a JSON's ``"units"``); None for files that have none
        (``.pp``, ``.npy``, ``.txt``), which are in the scan's units.
    path : Path or None
        The file, for messages.
    """

    points3d: dict = field(default_factory=dict)
    units: str | None = None
    path: Path | None = None

    def where(self) -> str:
        """Name for messages: the file, or "3D landmarks" when not read from a file."""
        return os.fspath(self.path) if self.path is not None else "3D landmarks"

    def in_units(self, units: str) -> dict:
        """The points converted to ``units`` (the scan's), as new float64 arrays."""
        k = mm_per_unit(self.units or units, self.path) / mm_per_unit(units)
        return {n: np.asarray(p, float) * k for n, p in self.points3d.items()}


def _point3(name, xyz, path) -> np.ndarray:
    """One 3D point as a finite float64 (3,) array, or one HeadfitError line naming it."""
    if not isinstance(name, str) or not name:
        raise HeadfitError(f"landmark name {name!r} is not a non-empty string", path=path)
    if isinstance(xyz, (list, tuple)) and any(isinstance(c, bool) for c in xyz):
        raise HeadfitError(f"landmark {name!r}: coordinates {xyz!r} are not numbers", path=path)
    try:
        p = np.asarray(xyz, dtype=float)
    except (TypeError, ValueError):
        raise HeadfitError(f"landmark {name!r}: coordinates {xyz!r} are not numbers", path=path) from None
    if p.shape != (3,):
        raise HeadfitError(f"landmark {name!r}: expected [x, y, z], found {xyz!r}", path=path)
    if not np.isfinite(p).all():
        raise HeadfitError(f"landmark {name!r}: coordinates {p.tolist()!r} are not finite numbers", path=path)
    return p


def points3d_from_json(obj, path=None) -> Points3D:
    """Validate a parsed 3D landmark JSON ``{"units": ..., "points": {name: [x, y, z]}}``."""
    if not isinstance(obj, dict) or not isinstance(obj.get("points"), dict):
        raise HeadfitError("expected a JSON object with 'points': {name: [x, y, z]}", path=path)
    units = obj.get("units")
    if units is not None:
        mm_per_unit(units, path)  # unknown units: one line now, not at the first use
    pts = {name: _point3(name, xyz, path) for name, xyz in obj["points"].items()}
    if not pts:
        raise HeadfitError("no points", path=path)
    return Points3D(points3d=pts, units=units, path=Path(path) if path else None)


def _read_pp(path: Path) -> Points3D:
    """MeshLab picked points: ``<point x= y= z= name= active=/>`` elements; inactive ones skipped."""
    import xml.etree.ElementTree as ET  # lazy: only .pp files need an XML parser

    try:
        root = ET.parse(path).getroot()
    except FileNotFoundError:
        raise HeadfitError("landmark file not found", path=path) from None
    except (ET.ParseError, OSError, UnicodeDecodeError) as e:
        raise HeadfitError(f"not a MeshLab picked-points file ({e.__class__.__name__}: {e})", path=path) from None
    pts = {}
    for k, el in enumerate(root.iter("point"), 1):
        if el.get("active", "1").strip() == "0":  # MeshLab keeps unticked points as active="0"
            continue
        name = el.get("name")
        if not name:
            raise HeadfitError(f"point {k} has no name", path=path)
        if name in pts:
            raise HeadfitError(f"landmark {name!r} is given twice", path=path)
        xyz = [el.get(c) for c in "xyz"]
        if None in xyz:
            raise HeadfitError(f"landmark {name!r}: expected x, y and z attributes", path=path)
        pts[name] = _point3(name, xyz, path)
    if not pts:
        raise HeadfitError("no active <point> in the picked-points file", path=path)
    return Points3D(points3d=pts, units=None, path=path)


def _ibug_rows(a, path: Path) -> Points3D:
    a = np.asarray(a)
    if a.shape != (len(IBUG68), 3):
        raise HeadfitError(f"expected {len(IBUG68)} rows of x y z in iBUG order, found shape "
                           f"{'x'.join(map(str, a.shape)) or 'scalar'}", path=path)
    if not np.issubdtype(a.dtype, np.number) or np.issubdtype(a.dtype, np.complexfloating):
        raise HeadfitError(f"expected numbers, found {a.dtype}", path=path)
    a = a.astype(float)
    bad = np.flatnonzero(~np.isfinite(a).all(axis=1))
    if len(bad):
        raise HeadfitError(f"{IBUG68[bad[0]]} (row {bad[0] + 1}) is not finite", path=path)
    return Points3D(points3d={n: a[i].copy() for i, n in enumerate(IBUG68)}, units=None, path=path)


def _read_npy(path: Path) -> Points3D:
    try:
        a = np.load(path, allow_pickle=False)
    except FileNotFoundError:
        raise HeadfitError("landmark file not found", path=path) from None
    except (ValueError, OSError, EOFError) as e:
        raise HeadfitError(f"not a NumPy .npy array ({e.__class__.__name__})", path=path) from None
    if not isinstance(a, np.ndarray):
        raise HeadfitError("expected one .npy array, found an archive", path=path)
    return _ibug_rows(a, path)


def _read_txt(path: Path) -> Points3D:
    try:
        text = path.read_text(encoding="utf-8")
    except FileNotFoundError:
        raise HeadfitError("landmark file not found", path=path) from None
    except (OSError, UnicodeDecodeError) as e:
        raise HeadfitError(f"cannot read landmark file ({e.__class__.__name__})", path=path) from None
    rows = []
    for ln, raw in enumerate(text.splitlines(), 1):
        s = raw.split("#", 1)[0].replace(",", " ").strip()
        if not s:
            continue
        parts = s.split()
        try:
            xyz = [float(c) for c in parts]
        except ValueError:
            xyz = []
        if len(xyz) != 3:
            raise HeadfitError(f"line {ln}: expected 'x y z', found {s[:40]!r}", path=path)
        rows.append(xyz)
    return _ibug_rows(np.array(rows, float).reshape(-1, 3), path)


def read_points3d(path) -> Points3D:
    """Read a 3D landmark file (``.pp``, ``.npy``, ``.txt`` or a JSON with 3D points).

    Raises
    ------
    HeadfitError
        Missing file, malformed content (wrong shape, NaN, unknown units): one line naming it.
    """
    path = Path(path)
    suffix = path.suffix.lower()
    if suffix == ".pp":
        return _read_pp(path)
    if suffix == ".npy":
        return _read_npy(path)
    if suffix == ".txt":
        return _read_txt(path)
    return points3d_from_json(read_json(path, "landmark file"), path)


def _is_3d(obj, path) -> bool:
    """Whether a parsed landmark JSON holds 3D points (every point [x, y, z]) or 2D ones."""
    pts = obj.get("points") if isinstance(obj, dict) else None
    if not isinstance(pts, dict):
        return False
    sizes = {len(v) for v in pts.values() if isinstance(v, (list, tuple))}
    if sizes >= {2, 3}:
        raise HeadfitError("mixes 2D points [x, y] and 3D points [x, y, z]", path=path)
    return sizes == {3}


def read_landmark_file(path, image: str | None = None):
    """Read any landmark file: :class:`Landmarks` (2D clicks) or :class:`Points3D`.

    ``landmarks.json`` (2D, a folder means its ``landmarks.json``), iBUG ``.pts`` (2D, on
    ``image`` when given), ``.pp`` / ``.npy`` / ``.txt`` (3D) and a JSON whose points are
    ``[x, y, z]`` (3D).
    """
    path = Path(path)
    if path.is_dir():
        path = path / "landmarks.json"
    suffix = path.suffix.lower()
    if suffix == ".pts":
        return read_pts(path, image=image)
    if suffix in SUFFIXES_3D:
        return read_points3d(path)
    obj = read_json(path, "landmark file")
    if _is_3d(obj, path):
        return points3d_from_json(obj, path)
    return landmarks_from_json(obj, path)
