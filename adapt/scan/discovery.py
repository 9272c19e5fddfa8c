"""Which folders are scans: discovery for the batch, the clicking page and the command line.

Two questions, two answers:

* :func:`find_scans` / :func:`is_scan_folder` — the batch's quick test: a scan is a folder
  holding a range file (:data:`RANGE_SUFFIXES`), judged by file names only, so planning a
  batch of thousands of scans reads no file.
* :func:`expand_scan_dirs` — the command line's paths for ``headfit click`` and ``headfit
  landmarks``: each path is a scan or a folder of scans, judged by
  :func:`adapt.scan.folder.find_scan_files` (the reader's own rules), since these commands
  open the scans at once.

Hidden entries (names starting with ``.``: editor and atomic-write temporaries) are never
scans nor scan files.
"""

from __future__ import annotations

import json
from pathlib import Path

from adapt.scan.folder import find_scan_files
from headfit.errors import HeadfitError

#: Suffixes of range files; a folder holding one is a scan (``.abs.gz`` checked by name).
RANGE_SUFFIXES = (".abs", ".abs.gz", ".exr", ".tif", ".tiff", ".pfm", ".ply", ".obj", ".stl", ".off", ".glb", ".gltf",
                  ".vtk", ".vtp")


def _hidden(path: Path) -> bool:
    return path.name.startswith(".")


def _subfolders(root: Path) -> list[Path]:
    """The visible folders directly under ``root``, sorted by name."""
    try:
        children = sorted(root.iterdir(), key=lambda p: p.name)
    except OSError as e:
        raise HeadfitError(f"cannot list: {e.strerror or e}", path=root) from None
    return [p for p in children if not _hidden(p) and p.is_dir()]


def is_range_file(path) -> bool:
    """True when ``path`` has one of :data:`RANGE_SUFFIXES`, or is a depth camera's ``depth*.png``
    (case-insensitive)."""
    name = Path(path).name.lower()
    return name.endswith(RANGE_SUFFIXES) or (name.startswith("depth") and name.endswith(".png"))


def is_scan_folder(folder) -> bool:
    """A scan is a folder holding a range file (``.abs``, ``.exr``, ``.ply``, ``depth.png`` ...) or a
    ``scan.json`` that names its ``"range"``."""
    folder = Path(folder)
    try:
        if not folder.is_dir():
            return False
        if any(p.is_file() and not _hidden(p) and is_range_file(p) for p in folder.iterdir()):
            return True
        meta = folder / "scan.json"
        return meta.is_file() and "range" in (json.loads(meta.read_text()) or {})
    except (OSError, ValueError, TypeError):  # an unreadable scan.json: not found here, reported when loaded
        return False


def find_scans(scans_root, exclude=()) -> list[Path]:
    """Scan folders directly under ``scans_root``, sorted by name.

    Hidden folders and the folders in ``exclude`` (e.g. an output root placed inside the scans
    root) are skipped. Raises HeadfitError when ``scans_root`` is not a readable folder.
    """
    root = Path(scans_root)
    if not root.is_dir():
        raise HeadfitError("not a folder", path=root)
    excluded = {Path(e).resolve() for e in exclude}
    return [p for p in _subfolders(root) if p.resolve() not in excluded and is_scan_folder(p)]


def find_landmarks_file(scan_dir) -> Path | None:
    """The scan's landmark file: ``landmarks.json``, else a single iBUG ``.pts`` file."""
    scan_dir = Path(scan_dir)
    lm = scan_dir / "landmarks.json"
    if lm.is_file():
        return lm
    pts = sorted(p for p in scan_dir.glob("*.pts") if p.is_file() and not _hidden(p))
    return pts[0] if len(pts) == 1 else None


def _is_readable_scan(folder: Path) -> bool:
    try:
        find_scan_files(folder)
    except HeadfitError:
        return False
    return True


def expand_scan_dirs(paths) -> list[Path]:
    """Scan folders from the command line: each path is a scan or a folder of scans (sorted).

    A path that is neither raises :class:`HeadfitError` with the reason it is not a scan; a
    folder named twice (or inside a folder also named) is listed once.
    """
    out = []
    for p in map(Path, paths):
        try:
            find_scan_files(p)
            out.append(p)
            continue
        except HeadfitError as e:
            if not p.is_dir():
                raise
            subs = [q for q in _subfolders(p) if _is_readable_scan(q)]
            if not subs:
                raise HeadfitError(f"neither a scan nor a folder of scans ({e.message})", path=p) from None
            out.extend(subs)
    seen, uniq = set(), []
    for p in out:
        r = p.resolve()
        if r not in seen:
            seen.add(r)
            uniq.append(p)
    return uniq


def reflectance_path(folder: Path) -> Path:
    """The image a person clicks on: the one ``landmarks.json`` names, else the scan's reflectance.

    The landmark file's ``image`` wins because its pixel coordinates refer to that image.
    """
    files = find_scan_files(folder)
    lm = folder / "landmarks.json"
    if lm.is_file():
        try:
            name = json.loads(lm.read_text()).get("image")
            if isinstance(name, str) and (folder / name).is_file() and ".." not in Path(name).parts:
                return folder / name
        except (OSError, ValueError, AttributeError):
            pass
    if files.get("reflectance") is None:
        raise HeadfitError("no reflectance image to click on", path=folder)
    return files["reflectance"]
