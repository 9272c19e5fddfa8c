"""Batch runs: adapt every scan folder under a root, in parallel, resumably, with a report.

The engine is independent of what a job does: :func:`run_batch` takes the job function as a
parameter (default :func:`adapt.pipeline.adapt_scan`, imported lazily in each worker), so the
isolation, resume, manifest and Dask machinery are testable with a fast fake job.

Pieces
------
* :func:`find_scans` — which subfolders are scans (a folder holding a range file).
* :func:`hash_inputs`, :func:`prototype_identity`, :func:`job_key` — what a result depends on.
* :class:`Manifest` — ``OUT_ROOT/manifest.json`` (atomic snapshots) plus a journal line fsynced
  after every job, so a ``kill -9`` loses nothing finished; a rerun skips jobs whose key is
  unchanged.
* local engine — :class:`concurrent.futures.ProcessPoolExecutor` (``spawn``) whose initializer
  loads the prototype and heavy modules once per worker ("warm" workers); a worker that dies
  (segfault, OOM kill) breaks the pool, the pool is rebuilt and the jobs that were in flight
  are re-run one at a time so that only the culprit is recorded as crashed.
* Dask engine — the same task function on a ``dask.distributed`` cluster (``--scheduler``).
* :func:`summary_row`, :func:`qc_flags`, :func:`write_summary` — ``summary.csv``/``summary.json``;
  :mod:`adapt.batch.report_page` writes ``report.html``.
"""

from __future__ import annotations

import contextlib
import csv
import dataclasses
import gc
import hashlib
import importlib
import importlib.util
import io
import json
import math
import os
import re
import shutil
import threading
import time
import traceback
import uuid
from collections import deque
from dataclasses import dataclass, field
from pathlib import Path

from headfit import __version__
from headfit.atomic import check_output_dir, os_errors_as_user_errors, write_json, write_marker, write_text
from headfit.errors import HeadfitError
from headfit.jsonio import json_default

#: Suffixes of range files; a folder holding one is a scan (``.abs.gz`` checked by name).
RANGE_SUFFIXES = (".abs", ".abs.gz", ".exr", ".tif", ".tiff", ".pfm", ".ply", ".obj")
MANIFEST_NAME = "manifest.json"
MANIFEST_VERSION = 1
#: The lock file older versions left in an output root (now the folder itself is locked).
LOCK_NAME = ".headfit-batch.lock"
#: The kind of output folder an output root is (see :func:`headfit.atomic.check_output_dir`).
KIND = "batch"
#: The job every worker runs unless told otherwise, and whether workers preload the prototype.
DEFAULT_JOB = "adapt.pipeline:adapt_scan"
DEFAULT_WARM = True
#: Seconds to wait for a Dask scheduler to answer before giving up (usage error).
SCHEDULER_TIMEOUT = 10
#: Seconds one scan may take in a local worker before the worker is stopped and the scan
#: recorded as failed (a 640×480 scan takes a few seconds; a hang must not stall a night's run).
JOB_TIMEOUT = 300.0

#: Row statuses. Only "ok" counts as finished (skipped on rerun); the others are retried.
OK, FAILED, CRASHED, NEEDS_LANDMARKS = "ok", "failed", "crashed", "needs_landmarks"

#: summary.csv columns, in order.
SUMMARY_COLUMNS = [
    "name",
    "status",
    "error",
    "error_type",
    "seconds",
    "landmarks",
    "landmark_residual_mean_mm",
    "landmark_residual_max_mm",
    "fit_residual_mean_mm",
    "fit_residual_p95_mm",
    "coverage",
    "relaxed",
    "relaxed_fraction",
    "asymmetry_mm",
    "auto_confidence",
    "flags",
    "warnings",
    "reused",
    "out_dir",
]


# ---------------------------------------------------------------------------------------------
# Discovery and keys
# ---------------------------------------------------------------------------------------------
def is_range_file(path) -> bool:
    """True when ``path`` has one of :data:`RANGE_SUFFIXES` (case-insensitive)."""
    name = Path(path).name.lower()
    return name.endswith(RANGE_SUFFIXES)


def is_scan_folder(folder) -> bool:
    """A scan is a folder holding a range file (``.abs``, ``.exr``, ``.ply``, ...)."""
    folder = Path(folder)
    try:
        return folder.is_dir() and any(
            p.is_file() and not p.name.startswith(".") and is_range_file(p) for p in folder.iterdir()
        )
    except OSError:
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
    try:
        children = sorted(root.iterdir(), key=lambda p: p.name)
    except OSError as e:
        raise HeadfitError(f"cannot list: {e.strerror or e}", path=root) from None
    return [
        p
        for p in children
        if not p.name.startswith(".") and p.resolve() not in excluded and is_scan_folder(p)
    ]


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


def find_landmarks_file(scan_dir) -> Path | None:
    """The scan's landmark file: ``landmarks.json``, else a single iBUG ``.pts`` file."""
    scan_dir = Path(scan_dir)
    lm = scan_dir / "landmarks.json"
    if lm.is_file():
        return lm
    pts = sorted(p for p in scan_dir.glob("*.pts") if p.is_file() and not p.name.startswith("."))
    return pts[0] if len(pts) == 1 else None


# ---------------------------------------------------------------------------------------------
# Manifest
# ---------------------------------------------------------------------------------------------
class Manifest:
    """``OUT_ROOT/manifest.json``: what finished, keyed by scan name, kill-safe.

    Entry: ``{"key", "status", "error", "seconds", "finished", "row"}``.

    Each finished job is appended as one JSON line to ``manifest.journal.jsonl`` and fsynced
    (O(1) per job however large the batch); ``manifest.json`` is a snapshot written atomically
    (temporary file + rename) when a run starts, every :attr:`snapshot_every` seconds and when it
    ends, after which the journal is emptied. Loading reads the snapshot and replays the journal;
    a line torn by a kill is ignored (that one job is redone).
    """

    snapshot_every = 30.0

    def __init__(self, path, entries=None):
        self.path = Path(path)
        self.entries: dict = dict(entries or {})
        self._last_snapshot = time.monotonic()

    @property
    def journal(self) -> Path:
        return self.path.with_name("manifest.journal.jsonl")

    @classmethod
    def load(cls, path) -> "Manifest":
        path = Path(path)
        m = cls(path)
        if path.exists():
            try:
                data = json.loads(path.read_text())
                if data.get("version") != MANIFEST_VERSION or not isinstance(data.get("jobs"), dict):
                    raise ValueError("unknown manifest version")
                m.entries = dict(data["jobs"])
            except (ValueError, OSError, AttributeError):
                # A manifest we cannot read only costs recomputation: start afresh, keep a copy.
                with contextlib.suppress(OSError):
                    shutil.copy2(path, path.with_name(path.name + ".unreadable"))
        with contextlib.suppress(OSError):
            with open(m.journal, encoding="utf-8") as f:
                for line in f:
                    try:
                        rec = json.loads(line)
                        m.entries[rec["name"]] = rec["entry"]
                    except (ValueError, KeyError, TypeError):
                        break  # torn last line of a killed run
        return m

    def is_done(self, name: str, key: str, out_dir: Path) -> bool:
        e = self.entries.get(name)
        return bool(e) and e.get("status") == OK and e.get("key") == key and Path(out_dir).is_dir()

    def record(self, name: str, key: str, row: dict) -> None:
        entry = {
            "key": key,
            "status": row["status"],
            "error": row.get("error", ""),
            "seconds": row.get("seconds"),
            "finished": time.strftime("%Y-%m-%dT%H:%M:%S%z"),
            "row": row,
        }
        self.entries[name] = entry
        line = json.dumps({"name": name, "entry": entry}, default=str) + "\n"
        with open(self.journal, "a", encoding="utf-8") as f:
            f.write(line)
            f.flush()
            os.fsync(f.fileno())
        if time.monotonic() - self._last_snapshot > self.snapshot_every:
            self.save()

    def save(self) -> None:
        """Atomic snapshot of every entry, then the journal is emptied."""
        write_json(self.path, {"version": MANIFEST_VERSION, "headfit": __version__, "jobs": self.entries})
        with contextlib.suppress(FileNotFoundError):
            os.unlink(self.journal)
        self._last_snapshot = time.monotonic()


# ---------------------------------------------------------------------------------------------
# Output-root housekeeping
# ---------------------------------------------------------------------------------------------
_TMP_DIR = re.compile(r"^\.(?P<name>.+)\.[^.]+\.tmp$")  # headfit.atomic.output_dir temp folders
_OLD_DIR = re.compile(r"^\.(?P<name>.+)\.old\.\d+$")  # output_dir's previous result, mid-swap
_TMP_FILE = re.compile(r"^\..+\.tmp(\.[A-Za-z0-9]+)?$")  # write_bytes/output_file temporaries


def clean_leftovers(out_root) -> list[str]:
    """Remove what a killed run left half-written in ``out_root``; returns the names removed.

    A previous result caught mid-swap (``.NAME.old.PID`` with ``NAME`` missing) is put back.
    Only names of the patterns :mod:`headfit.atomic` creates are touched.
    """
    out_root = Path(out_root)
    removed = []
    for p in sorted(out_root.iterdir()):
        n = p.name
        if not n.startswith("."):
            continue
        if n == LOCK_NAME and p.is_file():  # an older version's lock file: headfit's own
            with contextlib.suppress(OSError):
                p.unlink()
            continue
        m_old = _OLD_DIR.match(n)
        if p.is_dir() and m_old:
            target = out_root / m_old["name"]
            if not target.exists():
                os.replace(p, target)
                removed.append(f"{n} -> {target.name}")
                continue
            shutil.rmtree(p, ignore_errors=True)
            removed.append(n)
        elif p.is_dir() and _TMP_DIR.match(n):
            shutil.rmtree(p, ignore_errors=True)
            removed.append(n)
        elif p.is_file() and _TMP_FILE.match(n):
            with contextlib.suppress(OSError):
                p.unlink()
                removed.append(n)
    return removed


@contextlib.contextmanager
def _lock(out_root: Path):
    # One batch per output root: a second one would clean the first one's temporaries. The
    # folder itself is locked (flock on its descriptor), so no lock file outlives any exit.
    import fcntl

    fd = os.open(out_root, os.O_RDONLY | os.O_DIRECTORY)
    try:
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except OSError:
            raise HeadfitError("another headfit batch is running in this folder", path=out_root) from None
        yield
    finally:
        os.close(fd)


def _claim_out_root(out_root: Path, scans: list[Path]) -> None:
    """Make ``out_root`` an output root: missing (created), empty, or an earlier batch's root.

    It is added to, never replaced whole, so what else it holds is not listed; each scan's
    folder in it is checked by the output rule when that scan is written.
    """
    check_output_dir(out_root, inputs=scans, kind=KIND, deep=False, parents=True)
    with os_errors_as_user_errors(out_root):
        out_root.mkdir(parents=True, exist_ok=True)
        probe = out_root / f".write-test.{os.getpid()}.tmp"
        probe.write_bytes(b"")
        probe.unlink()
    write_marker(out_root, KIND, files=[])


# ---------------------------------------------------------------------------------------------
# Worker side (runs in pool processes and on Dask workers)
# ---------------------------------------------------------------------------------------------
_WARM: dict = {}
_WARM_LOCK = threading.Lock()


def _resolve(job_fn):
    """A job function from a callable or a ``"module:function"`` string."""
    if job_fn is None:
        job_fn = DEFAULT_JOB
    if isinstance(job_fn, str):
        mod, _, name = job_fn.partition(":")
        return getattr(importlib.import_module(mod), name)
    return job_fn


def _warm_up(job_fn, prototype, warm: bool) -> dict:
    """Load once per process what every job needs: the job function, prototype, heavy modules."""
    key = (repr(job_fn), repr(prototype), warm)
    with _WARM_LOCK:
        state = _WARM.get(key)
        if state is not None:
            return state
        state = {"fn": None, "prototype": None, "error": None, "pid": os.getpid()}
        t0 = time.perf_counter()
        try:
            state["fn"] = _resolve(job_fn)
            if warm:
                # Heavy imports and Embree's first BVH build happen here, not per scan.
                import numpy  # noqa: F401
                import trimesh  # noqa: F401

                with contextlib.suppress(ImportError):
                    import adapt.pipeline  # noqa: F401
                import prototype as proto_pkg

                if prototype is None:
                    state["prototype"] = proto_pkg.load_default()
                elif isinstance(prototype, (str, os.PathLike)):
                    state["prototype"] = proto_pkg.load(prototype)
                else:
                    state["prototype"] = prototype
            elif prototype is not None and not isinstance(prototype, (str, os.PathLike)):
                state["prototype"] = prototype
        except Exception as e:  # reported by every job of this worker, the pool survives
            state["error"] = _describe(e)
        state["warm_seconds"] = time.perf_counter() - t0
        _WARM[key] = state
        return state


def _parent_watchdog(parent_pid: int) -> None:
    # Pool workers are not told when the batch process is SIGKILLed; exit instead of idling.
    def watch():
        while True:
            time.sleep(0.25)
            if os.getppid() != parent_pid:
                os._exit(0)

    threading.Thread(target=watch, daemon=True, name="headfit-parent-watchdog").start()


#: Thread-count variables of the numeric libraries, set in each worker before NumPy loads
#: (what dask's nanny does too): N workers x all-core BLAS would oversubscribe the CPU.
THREAD_VARS = ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS", "NUMEXPR_NUM_THREADS")


def _pool_init(job_fn, prototype, warm, parent_pid, threads=None) -> None:
    _parent_watchdog(parent_pid)
    if threads:
        for var in THREAD_VARS:
            os.environ.setdefault(var, str(threads))
    _POOL_ARGS[:] = [job_fn, prototype, warm]
    # a worker process of our own: its scans' short-lived containers are freed by reference
    # counting, so the cyclic collector only costs time (see headfit.collector)
    gc.disable()
    _warm_up(job_fn, prototype, warm)


_POOL_ARGS: list = []


def _describe(e: BaseException) -> str:
    if isinstance(e, HeadfitError):
        return str(e)
    msg = str(e).strip().splitlines()[0] if str(e).strip() else ""
    return f"{type(e).__name__}: {msg}" if msg else type(e).__name__


def run_job(payload: dict, job_fn=None, prototype=None, warm=True) -> dict:
    """Run one job in this process and return its outcome; never raises for a job's failure.

    ``payload``: ``{"name", "scan_dir", "out_dir", "landmarks_file", "auto_landmarks", "method"}``.
    Returns ``{"name", "status", "error", "error_type", "seconds", "report", "pid"}``.
    """
    if _POOL_ARGS and job_fn is None:
        job_fn, prototype, warm = _POOL_ARGS
    state = _warm_up(job_fn, prototype, warm)
    out = {"name": payload["name"], "pid": os.getpid(), "report": None, "error": "", "error_type": ""}
    t0 = time.perf_counter()
    try:
        if state["error"]:
            raise RuntimeError(f"worker could not start: {state['error']}")
        report = state["fn"](
            payload["scan_dir"],
            payload["out_dir"],
            prototype=state["prototype"],
            landmarks_file=payload.get("landmarks_file"),
            auto_landmarks=payload.get("auto_landmarks", False),
            method=payload.get("method"),
        )
        out["status"] = OK
        out["report"] = _jsonable(report) if report is not None else _read_report(payload["out_dir"])
        rep = out["report"]
        if rep is not None:
            with contextlib.suppress(Exception):  # QC extras; never fail a finished scan
                if "asymmetry_mm" not in rep:
                    rep["asymmetry_mm"] = result_asymmetry(payload["out_dir"], rep)
                head = _head_landmarks(payload["out_dir"], rep)
                if head:  # frontal (x, y) of each landmark, for the report's heat-map
                    rep["qc_landmarks_xy"] = {k: [round(float(v[0]), 2), round(float(v[1]), 2)] for k, v in head.items()}
    except HeadfitError as e:
        # The same one line `headfit adapt` prints.
        out.update(status=FAILED, error=str(e), error_type="HeadfitError")
    except MemoryError:
        out.update(status=FAILED, error="MemoryError: out of memory", error_type="MemoryError")
    except Exception as e:
        out.update(status=FAILED, error=_describe(e), error_type=type(e).__name__)
        out["traceback"] = traceback.format_exc(limit=8)
    out["seconds"] = time.perf_counter() - t0
    return out


def _read_report(out_dir) -> dict | None:
    p = Path(out_dir) / "report.json"
    with contextlib.suppress(OSError, ValueError):
        return json.loads(p.read_text())
    return None


def _jsonable(obj):
    # Reports travel between processes and into JSON: plain Python types only.
    try:
        return json.loads(json.dumps(obj, default=json_default))
    except (TypeError, ValueError):
        return None


def _pool_task(payload: dict) -> dict:
    return run_job(payload)


def _dask_task(payload: dict, job_fn, prototype, warm) -> dict:
    # Warm state is cached per worker process by _warm_up (module global), i.e. once per worker.
    return run_job(payload, job_fn=job_fn, prototype=prototype, warm=warm)


# ---------------------------------------------------------------------------------------------
# QC and summary rows
# ---------------------------------------------------------------------------------------------
@dataclass
class QCThresholds:
    """Limits beyond which a result is flagged for a person to look at.

    Calibrated on 12 simulated VIVID-700 scans of ``adapt.testdata.face_mesh`` (yaw -12..12 deg)
    through the real pipeline and default prototype as of 2026-12-13 22:40: clean scans gave a
    landmark residual max of 0.8-4.5 mm, coverage 0.35-0.39, relaxed fraction 0.11-0.14 and
    asymmetry 0.2-2.2 mm; one eye corner clicked 15 px off gave relaxed 0.15, asymmetry 3.3 mm.
    The pipeline still changes: recalibrate with ``benchmarks/bench_batch.py`` outputs.
    """

    landmark_residual_mm: float = 6.0  # max distance of a clicked landmark to the fitted head
    coverage: float = 0.2  # fraction of the prototype's visible skin fitted to the scan
    relaxed_fraction: float = 0.2  # fraction of skin vertices relaxed after fold-overs
    relaxed_count: int = 250  # used when the fraction is unknown
    asymmetry_mm: float = 5.0  # mean left/right mismatch of mirror landmark pairs
    auto_confidence: float = 0.5  # automatic landmarks below this are unreliable


#: QC flag names and what they mean (shown in report.html).
FLAG_TEXT = {
    "large_landmark_residual": "large residual at clicked landmarks",
    "low_coverage": "low scan coverage",
    "many_relaxed": "many relaxed fold-overs",
    "asymmetric": "asymmetric result",
    "landmarks_swapped": "landmarks probably swapped (left/right or up/down)",
    "auto_landmarks": "automatic landmarks: review them",
    "auto_low_confidence": "automatic landmarks of low confidence",
}


def _get(d, *paths, default=None):
    """First present value among dotted ``paths`` in nested dict ``d``."""
    for path in paths:
        cur = d
        for part in path.split("."):
            if isinstance(cur, dict) and part in cur:
                cur = cur[part]
            else:
                cur = None
                break
        if cur is not None:
            return cur
    return default


def _num(x):
    try:
        v = float(x)
    except (TypeError, ValueError):
        return None
    return v if math.isfinite(v) else None


def report_metrics(report: dict | None) -> dict:
    """Pull the figures the summary shows out of a pipeline ``report.json`` dict.

    Field names are those of :func:`adapt.pipeline.adapt_scan` (``landmark_residuals_mm``,
    ``fit_residual_mm``, ``counts``, ``inputs``, ``warnings``); a few alternatives are accepted
    so that older reports and other job functions still give a summary.
    """
    r = report or {}
    per_lm = _get(r, "landmark_residuals_mm", "residuals.landmarks", "landmark_residuals") or {}
    if isinstance(per_lm, dict):
        per_lm = {str(k): _num(v) for k, v in per_lm.items() if _num(v) is not None}
    else:
        per_lm = {}
    vals = list(per_lm.values())
    lm_mean = _num(_get(r, "landmark_residual_mean_mm", "residuals.landmarks_mean"))
    lm_max = _num(_get(r, "landmark_residual_max_mm", "residuals.landmarks_max"))
    if lm_mean is None and vals:
        lm_mean = sum(vals) / len(vals)
    if lm_max is None and vals:
        lm_max = max(vals)
    counts = r.get("counts") if isinstance(r.get("counts"), dict) else {}
    n_vertices = _num(counts.get("vertices", counts.get("skin_vertices")))
    relaxed = _num(_get(r, "counts.relaxed", "relaxed.count", "relaxed"))
    relaxed_fraction = _num(_get(r, "relaxed.fraction", "relaxed_fraction"))
    if relaxed_fraction is None and relaxed is not None and n_vertices:
        relaxed_fraction = relaxed / n_vertices
    coverage = _num(_get(r, "coverage.fraction", "coverage"))
    if coverage is None and _num(counts.get("fitted")) is not None and n_vertices:
        # fraction of the visible prototype skin that found the scan (Zhang eq 18-19 hits)
        skin = n_vertices - (_num(counts.get("interior")) or 0)
        coverage = _num(counts["fitted"]) / skin if skin > 0 else None
    warnings = [str(w) for w in (_get(r, "warnings") or [])]
    auto = _get(r, "inputs.auto_landmarks", "landmarks.auto", "auto_landmarks")
    return {
        "landmark_residuals": per_lm,
        "landmark_residual_mean_mm": lm_mean,
        "landmark_residual_max_mm": lm_max,
        "fit_residual_mean_mm": _num(_get(r, "fit_residual_mm.mean", "residuals.fit_mean", "residuals.fit.mean")),
        "fit_residual_p95_mm": _num(_get(r, "fit_residual_mm.p95", "residuals.fit_p95", "residuals.fit.p95")),
        "coverage": coverage,
        "relaxed": relaxed,
        "relaxed_fraction": relaxed_fraction,
        "asymmetry_mm": _num(_get(r, "asymmetry_mm", "asymmetry.mm", "asymmetry")),
        "auto": bool(auto),
        "auto_confidence": _num(_get(r, "landmarks.confidence", "auto_confidence")),
        "auto_low_confidence": any("low-confidence" in w or "low confidence" in w for w in warnings),
        "swapped": bool(_get(r, "landmarks.swapped", "landmarks_swapped", default=False)),
        "warnings": warnings,
    }


def mirror_pairs() -> list[tuple[str, str]]:
    """(right, left) landmark name pairs: ``right_*``/``left_*`` and the iBUG-68 mirror pairs."""
    pairs = [("right_eye_outer", "left_eye_outer"), ("right_eye_inner", "left_eye_inner")]
    try:
        from landmarks.names import IBUG_MIRROR
    except ImportError:
        return pairs
    # which member of an iBUG pair is the subject's right does not matter for a distance
    seen = set()
    for a, b in IBUG_MIRROR.items():
        if a != b and (b, a) not in seen:
            seen.add((a, b))
            pairs.append((a, b))
    return pairs


def _head_landmarks(out_dir, report: dict | None) -> dict | None:
    """The result's landmarks in the head frame (mm): landmarks3d.json mapped by scan_to_head."""
    import numpy as np

    try:
        pts = json.loads((Path(out_dir) / "landmarks3d.json").read_text())["points"]
        T = np.asarray(report["scan_to_head"], dtype=float)
        if T.shape != (4, 4):
            return None
        return {k: T[:3, :3] @ np.asarray(v, float) + T[:3, 3] for k, v in pts.items()}
    except (OSError, ValueError, KeyError, TypeError):
        return None


def result_asymmetry(out_dir, report: dict | None) -> float | None:
    """Mean left/right mismatch (mm) of the adapted head's mirror landmark pairs.

    The landmarks of ``landmarks3d.json`` (scan frame) are mapped to the head frame with
    ``report["scan_to_head"]``; the mirror plane x = x0 is fitted (mean of the pairs' mid-x), so
    the figure measures shape asymmetry, not placement. None when the files lack what it needs.
    """
    import numpy as np

    head = _head_landmarks(out_dir, report)
    if head is None:
        return None
    pairs = [(a, b) for a, b in mirror_pairs() if a in head and b in head]
    if not pairs:
        return None
    R = np.array([head[a] for a, _ in pairs])
    L = np.array([head[b] for _, b in pairs])
    x0 = float(np.mean((R[:, 0] + L[:, 0]) / 2))
    L_m = L.copy()
    L_m[:, 0] = 2 * x0 - L[:, 0]
    d = np.linalg.norm(R - L_m, axis=1)
    return float(np.mean(d)) if np.isfinite(d).all() else None


def landmarks_look_swapped(points: dict) -> bool:
    """True when 2D clicks on a frontal image are in an impossible order.

    Subject's right is the image's left: ``right_eye_outer < right_eye_inner < left_eye_inner <
    left_eye_outer`` in x; the upper lip lies below the eyes and the hairline above them (y down).
    Only the names present are checked.
    """
    order = ["right_eye_outer", "right_eye_inner", "left_eye_inner", "left_eye_outer"]
    xs = [points[n][0] for n in order if n in points]
    if any(b <= a for a, b in zip(xs, xs[1:])):
        return True
    eyes = [points[n][1] for n in order if n in points]
    if eyes:
        ey = sum(eyes) / len(eyes)
        if "upper_lip_top" in points and points["upper_lip_top"][1] <= ey:
            return True
        if "hairline" in points and points["hairline"][1] >= ey:
            return True
    return False


def qc_flags(metrics: dict, thresholds: QCThresholds | None = None) -> list[str]:
    """QC flag names (keys of :data:`FLAG_TEXT`) for one scan's :func:`report_metrics`."""
    t = thresholds or QCThresholds()
    m = metrics
    flags = []
    if (m.get("landmark_residual_max_mm") or 0) > t.landmark_residual_mm:
        flags.append("large_landmark_residual")
    if m.get("coverage") is not None and m["coverage"] < t.coverage:
        flags.append("low_coverage")
    frac = m.get("relaxed_fraction")
    if (frac is not None and frac > t.relaxed_fraction) or (frac is None and (m.get("relaxed") or 0) > t.relaxed_count):
        flags.append("many_relaxed")
    if (m.get("asymmetry_mm") or 0) > t.asymmetry_mm:
        flags.append("asymmetric")
    if m.get("swapped") or any("swap" in w.lower() for w in m.get("warnings", [])):
        flags.append("landmarks_swapped")
    if m.get("auto"):
        flags.append("auto_landmarks")
        low = m.get("auto_confidence") is not None and m["auto_confidence"] < t.auto_confidence
        if low or m.get("auto_low_confidence"):
            flags.append("auto_low_confidence")
    return flags


def summary_row(job: "Job", outcome: dict, thresholds: QCThresholds | None = None) -> dict:
    """One summary row (dict with :data:`SUMMARY_COLUMNS` + ``landmark_residuals``)."""
    metrics = report_metrics(outcome.get("report"))
    if job.auto_landmarks:
        metrics["auto"] = True
    if job.clicked_swapped:
        metrics["swapped"] = True
    ok = outcome["status"] == OK
    row = {
        "name": job.name,
        "status": outcome["status"],
        "error": outcome.get("error", ""),
        "error_type": outcome.get("error_type", ""),
        "seconds": round(outcome.get("seconds") or 0.0, 3),
        "landmarks": "auto" if job.auto_landmarks else ("clicked" if job.landmarks_file else "none"),
        "landmark_residuals": metrics["landmark_residuals"],
        "landmark_xy": {k: v for k, v in ((outcome.get("report") or {}).get("qc_landmarks_xy") or {}).items()
                        if k in metrics["landmark_residuals"]},
        "flags": qc_flags(metrics, thresholds) if ok else [],
        "warnings": metrics["warnings"],
        "reused": False,
        "out_dir": job.name if ok else "",
    }
    if outcome.get("traceback"):  # unexpected exceptions: kept in summary.json for debugging
        row["traceback"] = outcome["traceback"]
    for k in SUMMARY_COLUMNS:
        if k not in row:
            v = metrics.get(k)
            row[k] = round(v, 4) if isinstance(v, float) else v
    row["landmark_residuals"] = {k: round(v, 4) for k, v in row["landmark_residuals"].items()}
    return row


def refresh_flags(row: dict, thresholds: QCThresholds | None = None) -> dict:
    """Recompute a stored row's QC flags with the current thresholds (rows reused from the manifest)."""
    if row.get("status") != OK:
        return row
    warnings = row.get("warnings") or []
    m = {k: row.get(k) for k in ("landmark_residual_max_mm", "coverage", "relaxed", "relaxed_fraction",
                                 "asymmetry_mm", "auto_confidence")}
    m.update(
        warnings=warnings,
        auto=row.get("landmarks") == "auto",
        auto_low_confidence=any("low-confidence" in w or "low confidence" in w for w in warnings),
        swapped="landmarks_swapped" in (row.get("flags") or []),
    )
    return {**row, "flags": qc_flags(m, thresholds)}


def write_summary(out_root, rows: list[dict]) -> tuple[Path, Path]:
    """Write ``summary.csv`` and ``summary.json`` (atomically); returns their paths."""
    out_root = Path(out_root)
    buf = io.StringIO()
    w = csv.DictWriter(buf, fieldnames=SUMMARY_COLUMNS, extrasaction="ignore", lineterminator="\n")
    w.writeheader()
    for r in rows:
        flat = dict(r)
        flat["flags"] = ";".join(r.get("flags") or [])
        flat["warnings"] = len(r.get("warnings") or [])
        flat = {k: ("" if v is None else v) for k, v in flat.items()}
        w.writerow(flat)
    csv_path, json_path = out_root / "summary.csv", out_root / "summary.json"
    write_text(csv_path, buf.getvalue())
    counts = {s: sum(r["status"] == s for r in rows) for s in (OK, FAILED, CRASHED, NEEDS_LANDMARKS)}
    write_json(json_path, {"headfit": __version__, "counts": counts, "flag_text": FLAG_TEXT, "scans": rows})
    return csv_path, json_path


def severity(row: dict) -> tuple:
    """Sort key, worst first: failures, then number of flags, then landmark residual."""
    rank = {CRASHED: 0, FAILED: 1, NEEDS_LANDMARKS: 2, OK: 3}.get(row["status"], 1)
    return (rank, -len(row.get("flags") or []), -(row.get("landmark_residual_max_mm") or 0.0), row["name"])


# ---------------------------------------------------------------------------------------------
# The batch
# ---------------------------------------------------------------------------------------------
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

    def payload(self, method=None) -> dict:
        return {
            "name": self.name,
            "scan_dir": str(self.scan_dir),
            "out_dir": str(self.out_dir),
            "landmarks_file": str(self.landmarks_file) if self.landmarks_file else None,
            "auto_landmarks": self.auto_landmarks,
            "method": method,
        }


@dataclass
class BatchResult:
    """What :func:`run_batch` returns."""

    rows: list
    out_root: Path
    summary_csv: Path
    summary_json: Path
    report_html: Path | None
    ran: int
    reused: int
    seconds: float
    needs_landmarks: list = field(default_factory=list)
    scans_root: Path | None = None

    @property
    def auto_landmarks(self) -> list:
        """Scans whose landmarks were detected automatically (to be reviewed)."""
        return [r["name"] for r in self.rows if r.get("landmarks") == "auto" and r["status"] == OK]

    def click_command(self) -> str | None:
        """The ``headfit click`` command for the scans that need (or should get) clicks.

        ``headfit click SCANS_ROOT`` takes the whole folder and visits only the scans without the
        six landmarks; auto-detected ones are reviewed with ``--redo`` on their folders.
        """
        import shlex

        if self.needs_landmarks:
            return f"headfit click {shlex.quote(str(self.scans_root))}"
        if self.auto_landmarks:
            dirs = " ".join(shlex.quote(str(Path(self.scans_root) / n)) for n in self.auto_landmarks)
            return f"headfit click --redo {dirs}"
        return None

    @property
    def counts(self) -> dict:
        return {s: sum(r["status"] == s for r in self.rows) for s in (OK, FAILED, CRASHED, NEEDS_LANDMARKS)}

    @property
    def exit_code(self) -> int:
        """0 when every scan succeeded, 1 when some did not."""
        return 0 if all(r["status"] == OK for r in self.rows) else 1


class Progress:
    """Progress callbacks; the base class is silent. See :mod:`adapt.cli.batch`."""

    def start(self, total: int, reused: int, running: int) -> None: ...

    def update(self, row: dict, done: int, total: int, failures: list) -> None: ...

    def finish(self, result: BatchResult) -> None: ...


def _clicked_points(lm_file: Path) -> dict | None:
    if lm_file is None or lm_file.suffix != ".json":
        return None
    try:
        from landmarks.io import read_landmarks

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


def plan_jobs(scans_root, out_root, auto_landmarks=False, prototype=None, method=None, job_fn=None):
    """The jobs for a batch with their keys (no work done)."""
    scans_root, out_root = Path(scans_root).resolve(), Path(out_root).resolve()
    proto = prototype_identity(prototype)
    job_fn = DEFAULT_JOB if job_fn is None else job_fn
    fn_name = job_fn if isinstance(job_fn, str) else (
        f"{getattr(job_fn, '__module__', '?')}:{getattr(job_fn, '__qualname__', type(job_fn).__name__)}"
    )
    jobs = []
    for folder in find_scans(scans_root, exclude=[out_root]):
        lm = find_landmarks_file(folder)
        auto = bool(auto_landmarks and lm is None)
        options = {"auto_landmarks": auto, "landmarks": lm.name if lm else None, "method": method, "job": fn_name}
        job = Job(folder.name, folder, out_root / folder.name, lm, auto)
        job.key = job_key(hash_inputs(folder), proto, options)
        pts = _clicked_points(lm)
        job.clicked_swapped = bool(pts) and landmarks_look_swapped(pts)
        dups = duplicated_landmark_names(lm)
        if dups:
            names = ", ".join(repr(d) for d in dups)
            job.precheck_error = str(HeadfitError(
                f"{names} given more than once (only the last would count)", path=lm))
        jobs.append(job)
    return jobs


def run_batch(
    scans_root,
    out_root,
    workers: int = 2,
    auto_landmarks: bool = False,
    force: bool = False,
    scheduler=None,
    job_fn=None,
    prototype=None,
    method=None,
    warm: bool | None = None,
    progress: Progress | None = None,
    thresholds: QCThresholds | None = None,
    report: bool = True,
    timeout: float | None = JOB_TIMEOUT,
) -> BatchResult:
    """Adapt every scan folder under ``scans_root`` into ``out_root/<scan name>/``.

    Parameters
    ----------
    scans_root, out_root : path
        Folder of scan folders; output root (created). ``out_root`` may lie inside ``scans_root``.
    workers : int
        Local worker processes (ignored with ``scheduler``).
    auto_landmarks : bool
        Detect landmarks for scans without a landmark file (flagged for review); otherwise such
        scans are listed with status ``needs_landmarks``.
    force : bool
        Redo every scan, even those the manifest says are finished with the same inputs.
    scheduler : str or distributed.Client, optional
        ``tcp://host:port`` of a Dask scheduler (or a Client): run the jobs there.
    job_fn : callable or "module:function", optional
        ``job_fn(scan_dir, out_dir, prototype=, landmarks_file=, auto_landmarks=, method=) ->
        report dict``; must write ``out_dir`` atomically. Default :func:`adapt.pipeline.adapt_scan`.
        Must be importable by the workers (a module-level function or a partial of one).
    prototype : path, optional
        Prototype folder; default the committed default prototype.
    warm : bool, optional
        Load the prototype and heavy modules once per worker (default :data:`DEFAULT_WARM`;
        turn off for fake jobs).
    progress : Progress, optional
        Receives start/update/finish callbacks.
    timeout : float or None
        Seconds a scan may run in a local worker; past it the worker is stopped (its process
        killed, a fresh one started) and the scan recorded as failed with ``error_type``
        ``"Timeout"``; scans running beside it are restarted. None or 0: no limit. On a Dask
        cluster, limit tasks with the workers' own settings instead.

    Returns
    -------
    BatchResult
        Rows (sorted by name), counts, summary paths; ``exit_code`` 0 all ok, 1 some failed.

    Raises
    ------
    HeadfitError
        Usage errors: bad ``scans_root``, unwritable ``out_root``, no scans, another batch running.
    """
    t_start = time.perf_counter()
    progress = progress or Progress()
    job_fn = DEFAULT_JOB if job_fn is None else job_fn
    warm = DEFAULT_WARM if warm is None else warm
    scans_root, out_root = Path(scans_root), Path(out_root)
    if not scans_root.is_dir():
        raise HeadfitError("scans root is not a folder", path=scans_root)
    if workers < 1:
        raise HeadfitError(f"-j must be at least 1, got {workers}")
    if timeout is not None and not timeout >= 0:  # NaN too
        raise HeadfitError(f"--timeout must be 0 (no limit) or a number of seconds, got {timeout:g}")
    if out_root.resolve() == scans_root.resolve():
        raise HeadfitError("output root must differ from the scans root", path=out_root)
    # (an output root inside the scans root is allowed: scan discovery skips it)
    if out_root.resolve() in scans_root.resolve().parents:
        raise HeadfitError("holds the scans root: write the batch somewhere else", path=out_root)
    # every refusal before anything is created
    if isinstance(prototype, (str, os.PathLike)) and not Path(prototype).exists():
        raise HeadfitError("prototype not found", path=prototype)
    scans = find_scans(scans_root, exclude=[out_root])
    if not scans:
        if is_scan_folder(scans_root):
            raise HeadfitError("is itself a scan folder: run `headfit adapt` on it, or `headfit batch` on "
                               "the folder that holds it", path=scans_root)
        raise HeadfitError(f"no scan folders (folders with a {'/'.join(RANGE_SUFFIXES)} file)", path=scans_root)
    _claim_out_root(out_root, scans)
    with _lock(out_root):
        clean_leftovers(out_root)
        jobs = plan_jobs(scans_root, out_root, auto_landmarks, prototype, method, job_fn)
        manifest = Manifest.load(out_root / MANIFEST_NAME)
        manifest.save()  # fold a killed run's journal into the snapshot
        rows: dict[str, dict] = {}
        todo = []
        for job in jobs:
            if not force and manifest.is_done(job.name, job.key, job.out_dir):
                row = refresh_flags(dict(manifest.entries[job.name]["row"]), thresholds)
                row["reused"] = True
                rows[job.name] = row
            elif job.precheck_error:
                row = summary_row(job, {"status": FAILED, "error": job.precheck_error,
                                        "error_type": "HeadfitError", "seconds": 0.0})
                rows[job.name] = row
                manifest.record(job.name, job.key, row)
            elif job.landmarks_file is None and not job.auto_landmarks:
                row = summary_row(job, {
                    "status": NEEDS_LANDMARKS,
                    "error": f"{job.scan_dir}: no landmarks.json (click them with `headfit click "
                             f"{job.scan_dir.parent}` or rerun with --auto-landmarks)",
                    "error_type": "NoLandmarks",
                    "seconds": 0.0,
                })
                rows[job.name] = row
                manifest.record(job.name, job.key, row)
            else:
                todo.append(job)
        reused = sum(1 for r in rows.values() if r.get("reused"))
        progress.start(len(jobs), reused, len(todo))
        failures = [r for r in rows.values() if r["status"] != OK and not r.get("reused")]
        done = [len(rows)]

        def finished(job: Job, outcome: dict) -> None:
            row = summary_row(job, outcome, thresholds)
            rows[job.name] = row
            manifest.record(job.name, job.key, row)
            if row["status"] != OK:
                failures.append(row)
            done[0] += 1
            progress.update(row, done[0], len(jobs), failures)

        if todo:
            if scheduler is not None:
                _run_dask(todo, scheduler, job_fn, prototype, warm, method, finished)
            else:
                _run_local(todo, workers, job_fn, prototype, warm, method, finished, timeout)
        manifest.save()
        # a worker stopped mid-write (a crash beside it, a timeout) leaves its temporary folder
        clean_leftovers(out_root)
        # Jobs are run and recorded; the summary lists the scans of this run, by name.
        ordered = [rows[j.name] for j in jobs]
        csv_path, json_path = write_summary(out_root, ordered)
        html = None
        if report:
            from adapt.batch.report_page import write_report

            html = write_report(out_root, ordered)
        result = BatchResult(
            rows=ordered,
            out_root=out_root,
            summary_csv=csv_path,
            summary_json=json_path,
            report_html=html,
            ran=len(todo),
            reused=reused,
            seconds=time.perf_counter() - t_start,
            needs_landmarks=[r["name"] for r in ordered if r["status"] == NEEDS_LANDMARKS],
            scans_root=scans_root,
        )
    progress.finish(result)
    return result


CRASH_MESSAGE = "worker process died while adapting this scan (crash, out-of-memory kill or signal)"


def _timeout_outcome(timeout: float) -> dict:
    return {"status": FAILED, "error": f"took longer than {timeout:g} s (--timeout); its worker was stopped",
            "error_type": "Timeout", "seconds": float(timeout)}


def _stop_workers(pool) -> None:
    """Kill a pool's worker processes (the only way to stop a job stuck in native code)."""
    for proc in list(getattr(pool, "_processes", {}).values()):
        with contextlib.suppress(Exception):
            proc.kill()


def _run_local(todo, workers, job_fn, prototype, warm, method, finished, timeout=None) -> None:
    """Warm process pool; survives worker deaths and stops jobs past ``timeout`` (see module
    docstring)."""
    import multiprocessing as mp
    from concurrent.futures import FIRST_COMPLETED, ProcessPoolExecutor, wait
    from concurrent.futures.process import BrokenProcessPool

    ctx = mp.get_context("spawn")
    queue = deque(todo)
    suspects: deque = deque()
    jobs_in_pool = min(workers, len(todo))

    def make_pool(n):
        return ProcessPoolExecutor(
            max_workers=n,
            mp_context=ctx,
            initializer=_pool_init,
            initargs=(job_fn, prototype, warm, os.getpid(), max(1, (os.cpu_count() or 1) // n)),
            max_tasks_per_child=None,
        )

    def drain(source: deque, n: int) -> None:
        # At most n jobs in flight, so that when the pool breaks we know which jobs were running.
        while source:
            pool = make_pool(n)
            inflight = {}
            started = {}
            broken = False
            try:
                while (source or inflight) and not broken:
                    while source and len(inflight) < n:
                        job = source.popleft()
                        try:
                            fut = pool.submit(_pool_task, job.payload(method))
                        except BrokenProcessPool:  # broke before we noticed: not this job's fault
                            source.appendleft(job)
                            break
                        inflight[fut] = job
                        # at most n jobs for n workers: a job starts when it is submitted
                        started[fut] = time.monotonic()
                    left = None
                    if timeout and inflight:
                        left = max(0.0, min(started[f] for f in inflight) + timeout - time.monotonic())
                    done, _ = wait(inflight, timeout=left, return_when=FIRST_COMPLETED)
                    if not done and timeout:
                        now = time.monotonic()
                        late = [f for f in inflight if now - started[f] >= timeout]
                        if late:
                            # Which worker runs the late job is not known: stop them all; the
                            # jobs beside it are innocent and start again on a fresh pool.
                            _stop_workers(pool)
                            for f in late:
                                finished(inflight.pop(f), _timeout_outcome(timeout))
                            source.extendleft(reversed(list(inflight.values())))
                            inflight.clear()
                            broken = True
                        continue
                    for fut in done:
                        job = inflight.pop(fut)
                        try:
                            finished(job, fut.result())
                        except BrokenProcessPool:
                            broken = True
                            if n == 1:
                                finished(job, {"status": CRASHED, "error": CRASH_MESSAGE,
                                               "error_type": "WorkerCrash", "seconds": 0.0})
                            else:
                                suspects.append(job)
                if broken:
                    # The other in-flight jobs died with the pool; which one killed it is unknown.
                    for fut, job in inflight.items():
                        try:
                            finished(job, fut.result(timeout=0))
                        except Exception:
                            (suspects if n > 1 else source).append(job)
            finally:
                pool.shutdown(wait=True, cancel_futures=True)

    drain(queue, jobs_in_pool)
    # Jobs caught in a pool break: rerun alone, so a crash now is that job's own.
    drain(suspects, 1)


def _run_dask(todo, scheduler, job_fn, prototype, warm, method, finished) -> None:
    """The same task on a dask.distributed cluster; inputs/outputs on a shared filesystem."""
    try:
        from distributed import Client, as_completed
    except ImportError:
        raise HeadfitError("--scheduler needs dask.distributed: pip install 'headfit[batch]'") from None
    own = not hasattr(scheduler, "submit")
    if own:
        try:
            client = Client(scheduler, timeout=SCHEDULER_TIMEOUT)
        except Exception as e:
            raise HeadfitError(f"cannot connect to the Dask scheduler ({_describe(e)})", path=str(scheduler)) from None
    else:
        client = scheduler
    try:
        futs = {}
        for job in todo:
            # a fresh key per submission: a rerun on the same scheduler must not get a cached result
            fut = client.submit(_dask_task, job.payload(method), job_fn, prototype, warm,
                                key=f"headfit-{job.name}-{job.key[:12]}-{uuid.uuid4().hex[:8]}",
                                pure=False, retries=0)
            futs[fut] = job
        for fut in as_completed(list(futs)):
            job = futs[fut]
            try:
                outcome = fut.result()
            except Exception as e:
                # KilledWorker: the scan took down every worker that tried it.
                crashed = type(e).__name__ == "KilledWorker"
                outcome = {"status": CRASHED if crashed else FAILED,
                           "error": CRASH_MESSAGE if crashed else _describe(e),
                           "error_type": type(e).__name__, "seconds": 0.0}
            finished(job, outcome)
    finally:
        if own:
            client.close()
