"""Planning a batch: the jobs, and the key each finished result is stored under.

A result depends on the scan folder's files (:func:`hash_inputs`), the prototype
(:func:`prototype_identity`), the headfit version and the options; :func:`job_key` hashes them
all, so a rerun redoes exactly the scans whose key changed. :func:`plan_jobs` also runs the
checks that need no worker (landmark names given twice, clicks in an impossible order).
"""

from __future__ import annotations

import contextlib
import hashlib
import importlib.util
import json
import os
from dataclasses import dataclass, field
from pathlib import Path

from adapt.batch.qc import landmarks_look_swapped
from adapt.scan.discovery import find_landmarks_file, find_scans
from headfit import __version__
from headfit.errors import HeadfitError
from landmarks.io import read_landmarks


def _input_files(folder: Path) -> list[Path]:
    # Every input file, recursively; hidden files are editor/atomic-write temporaries.
    out = []
    for dirpath, dirnames, filenames in os.walk(folder):
        dirnames[:] = sorted(d for d in dirnames if not d.startswith("."))
        out += [Path(dirpath) / f for f in sorted(filenames) if not f.startswith(".")]
    return out


def hash_inputs(folder) -> str:
    """SHA-256 over the relative names, sizes and contents of every input file in ``folder``."""
    folder = Path(folder)
    h = hashlib.sha256()
    for p in _input_files(folder):
        rel = p.relative_to(folder).as_posix()
        try:
            with open(p, "rb") as f:
                h.update(f"{rel}\0{os.fstat(f.fileno()).st_size}\0".encode())
                for chunk in iter(lambda: f.read(1 << 20), b""):
                    h.update(chunk)
        except OSError as e:
            # An unreadable file still gets a key; the job itself reports the problem.
            h.update(f"{rel}\0unreadable:{e.errno}\0".encode())
    return h.hexdigest()


def _hash_folder_or_file(path: Path) -> str:
    h = hashlib.sha256()
    files = [path] if path.is_file() else _input_files(path)
    for p in files:
        h.update(p.name.encode() + b"\0")
        h.update(p.read_bytes())
    return h.hexdigest()


def prototype_identity(prototype=None) -> dict:
    """Name, version and content hash of the prototype a batch uses.

    ``prototype`` is None (the default committed asset folder, ``prototype/assets/default``) or a
    path to a prototype folder/file. Computed from the files, without loading the prototype.
    """
    if prototype is None:
        try:
            spec = importlib.util.find_spec("prototype")
            folder = Path(spec.origin).parent / "assets" / "default" if spec and spec.origin else None
        except (ImportError, ValueError):
            folder = None
        ident = {"name": "default", "path": None}
    elif isinstance(prototype, (str, os.PathLike)):
        folder = Path(prototype)
        if not folder.exists():
            raise HeadfitError("prototype not found", path=folder)
        ident = {"name": folder.name, "path": str(folder.resolve())}
    else:  # an in-memory Prototype object
        return {"name": getattr(prototype, "name", "custom"), "path": None, "version": None,
                "hash": f"object:{id(prototype)}"}
    ident["version"] = None
    ident["hash"] = None
    if folder is not None and folder.exists():
        meta = folder / "prototype.json" if folder.is_dir() else None
        if meta is not None and meta.is_file():
            with contextlib.suppress(ValueError, OSError):
                m = json.loads(meta.read_text())
                ident["version"] = m.get("version")
                ident["name"] = m.get("name", ident["name"])
        ident["hash"] = _hash_folder_or_file(folder)
    return ident


def job_key(input_hash: str, proto: dict, options: dict) -> str:
    """The key a finished result is stored under: inputs + prototype + headfit version + options."""
    blob = json.dumps(
        {"inputs": input_hash, "prototype": proto, "headfit": __version__, "options": options},
        sort_keys=True,
        default=str,
    )
    return hashlib.sha256(blob.encode()).hexdigest()


@dataclass
class Job:
    """One scan folder to adapt."""

    name: str
    scan_dir: Path
    out_dir: Path
    landmarks_file: Path | None
    auto_landmarks: bool
    key: str = ""
    clicked_swapped: bool = False
    precheck_error: str = ""  # a problem found before running: recorded as the job's failure
    #: keyword options for the job function (``texture_size``, ``normal_map``), only those asked
    #: for: the job function's defaults stand for the rest
    options: dict = field(default_factory=dict)

    def payload(self, method=None) -> dict:
        """What a worker needs to run the job (plain strings: it travels to other processes)."""
        return {
            "name": self.name,
            "scan_dir": str(self.scan_dir),
            "out_dir": str(self.out_dir),
            "landmarks_file": str(self.landmarks_file) if self.landmarks_file else None,
            "auto_landmarks": self.auto_landmarks,
            "method": method,
            "options": dict(self.options),
        }


def _clicked_points(lm_file: Path) -> dict | None:
    if lm_file is None or lm_file.suffix != ".json":
        return None
    try:
        return read_landmarks(lm_file).points
    except Exception:  # a bad file is the job's error to report, not the planner's
        return None


def duplicated_landmark_names(lm_file) -> list[str]:
    """Keys given more than once in a ``landmarks.json`` (``json.loads`` silently keeps the last)."""
    if lm_file is None or Path(lm_file).suffix != ".json":
        return []
    dups: list[str] = []

    def hook(pairs):
        keys = [k for k, _ in pairs]
        dups.extend(k for i, k in enumerate(keys) if k in keys[:i] and k not in dups)
        return dict(pairs)

    try:
        json.loads(Path(lm_file).read_text(encoding="utf-8"), object_pairs_hook=hook)
    except (OSError, ValueError):
        return []  # unreadable files are the reader's to report
    return dups


def job_name(job_fn) -> str:
    """``"module:function"`` of a job function (or the string it was given as): part of the key."""
    if isinstance(job_fn, str):
        return job_fn
    return f"{getattr(job_fn, '__module__', '?')}:{getattr(job_fn, '__qualname__', type(job_fn).__name__)}"


def plan_jobs(scans_root, out_root, auto_landmarks=False, prototype=None, method=None, *, job_fn,
              options=None) -> list[Job]:
    """The jobs for a batch with their keys (no work done).

    ``job_fn`` is the job function (or its ``"module:function"`` name) the batch runs; its name
    is part of every key, so results of another job are never reused; so are the job function's
    ``options`` asked for (:attr:`Job.options`; keys without them stay those of earlier batches).
    """
    scans_root, out_root = Path(scans_root).resolve(), Path(out_root).resolve()
    proto = prototype_identity(prototype)
    fn_name = job_name(job_fn)
    jobs = []
    for folder in find_scans(scans_root, exclude=[out_root]):
        lm = find_landmarks_file(folder)
        auto = bool(auto_landmarks and lm is None)
        keyed = {"auto_landmarks": auto, "landmarks": lm.name if lm else None, "method": method, "job": fn_name}
        asked = dict(options or {})
        job = Job(folder.name, folder, out_root / folder.name, lm, auto, options=asked)
        job.key = job_key(hash_inputs(folder), proto, {**keyed, **asked})
        pts = _clicked_points(lm)
        job.clicked_swapped = bool(pts) and landmarks_look_swapped(pts)
        dups = duplicated_landmark_names(lm)
        if dups:
            names = ", ".join(repr(d) for d in dups)
            job.precheck_error = str(HeadfitError(
                f"{names} given more than once (only the last would count)", path=lm))
        jobs.append(job)
    return jobs

