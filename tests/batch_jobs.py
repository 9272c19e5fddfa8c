"""Job functions for the batch tests: fast fakes, and fault-injecting wrappers of the real one.

They live in a module (not in a test file) so that spawned pool workers and Dask workers can
import them by name. A fake scan folder holds ``range.abs`` (any bytes), optionally
``landmarks.json``, and ``behaviour.json`` saying what the fake job does with it::

    {"sleep": 0.2, "raise": "headfit" | "value" | "memory", "crash": "segv" | "exit",
     "report": {...merged into report.json...}}

Every run appends ``"<name> <pid> <id(prototype)>"`` to the file named by ``$HEADFIT_TEST_RUNLOG``.
"""

from __future__ import annotations

import contextlib
import json
import os
import signal
import sys
import tempfile
import time
import zlib
from pathlib import Path

import numpy as np

import headfit.atomic as atomic
import prototype
from adapt.batch.runner import _resolve as resolve_job
from adapt.scan.folder import load_scan
from headfit.atomic import output_dir
from headfit.errors import HeadfitError
from landmarks.io import read_landmarks
from landmarks.lift import lift_landmarks

LANDMARKS = {
    "image": "reflectance.png",
    "points": {
        "right_eye_outer": [60.5, 80.5], "right_eye_inner": [85.5, 80.5], "left_eye_inner": [115.5, 80.5],
        "left_eye_outer": [140.5, 80.5], "upper_lip_top": [100.5, 140.5], "hairline": [100.5, 20.5],
    },
}


def make_fake_scan(root, name, behaviour=None, landmarks=True) -> Path:
    """A folder that :func:`adapt.scan.discovery.find_scans` sees as a scan, for :func:`fake_job`."""
    d = Path(root) / name
    d.mkdir(parents=True, exist_ok=True)
    (d / "range.abs").write_text(f"fake range of {name}\n")
    if landmarks:
        (d / "landmarks.json").write_text(json.dumps(LANDMARKS if landmarks is True else landmarks))
    (d / "behaviour.json").write_text(json.dumps(behaviour or {}))
    return d


def _log(name, prototype):
    log = os.environ.get("HEADFIT_TEST_RUNLOG")
    if log:
        with open(log, "a") as f:
            f.write(f"{name} {os.getpid()} {id(prototype) if prototype is not None else 0}\n")


def fake_job(scan_dir, out_dir, prototype=None, landmarks_file=None, auto_landmarks=False, method=None, **options):
    """Do what ``behaviour.json`` says, then write a small result folder atomically (its report
    names the job function's ``options`` it was given: ``texture_size``, ``normal_map``)."""
    scan_dir, out_dir = Path(scan_dir), Path(out_dir)
    b = json.loads((scan_dir / "behaviour.json").read_text() or "{}")
    _log(scan_dir.name, prototype)
    if b.get("sleep"):
        time.sleep(b["sleep"])
    if b.get("crash") == "segv":
        os.kill(os.getpid(), signal.SIGSEGV)
    if b.get("crash") == "exit":
        os._exit(3)
    if b.get("raise") == "headfit":
        raise HeadfitError("truncated: expected 40000 values, found 12", path=scan_dir / "range.abs")
    if b.get("raise") == "value":
        raise ValueError("something unexpected")
    if b.get("raise") == "memory":
        raise MemoryError()
    report = {
        "scan": str(scan_dir),
        "pid": os.getpid(),
        "auto_landmarks": bool(auto_landmarks),
        "residuals": {"landmarks": {"right_eye_outer": 0.4, "left_eye_outer": 0.6, "upper_lip_top": 1.1}},
        "coverage": {"fraction": 0.9},
        "warnings": [],
        "options": options,
    }
    report.update(b.get("report", {}))
    with output_dir(out_dir) as tmp:
        (tmp / "head.obj").write_text("v 0 0 0\n")
        if b.get("preview"):
            _fake_preview(tmp / "preview.png", scan_dir.name)
        if b.get("landmarks3d"):  # scan frame; the report then carries scan_to_head
            (tmp / "landmarks3d.json").write_text(json.dumps({"units": "mm", "frame": "scan", "points": b["landmarks3d"]}))
        # Halfway: a kill here must not leave a visible, half-written result.
        time.sleep(b.get("sleep_inside", 0.0))
        (tmp / "report.json").write_text(json.dumps(report))
    return report


def _fake_preview(path, name):
    """A small picture of a 'head' (an ellipse whose colour depends on the name)."""
    import cv2  # lazy: cv2 is heavy; only the fake jobs asked for a preview draw one

    h = zlib.crc32(name.encode())
    img = np.full((160, 160, 3), 235, np.uint8)
    colour = (int(h % 200), int((h >> 8) % 200), int((h >> 16) % 200))
    cv2.ellipse(img, (80, 80), (48, 64), 0, 0, 360, colour, -1)
    cv2.circle(img, (62, 68), 6, (30, 30, 30), -1)
    cv2.circle(img, (98, 68), 6, (30, 30, 30), -1)
    cv2.imwrite(str(path), img)


class FaultyWrites:
    """Wrap a job so that its Nth atomic write fails with ENOSPC for the named scans.

    Simulates a full disk midway through writing a result (``headfit.atomic`` is the only way
    the project writes files, so patching it in the worker reaches every writer).
    """

    def __init__(self, job, names, after=1, errno_=28):
        self.job, self.names, self.after, self.errno = job, set(names), after, errno_

    def __call__(self, scan_dir, out_dir, **kw):
        if Path(scan_dir).name not in self.names:
            return _resolve(self.job)(scan_dir, out_dir, **kw)
        count = [0]
        orig_bytes, orig_file = atomic.write_bytes, atomic.output_file

        def failing(path, *a, **k):
            count[0] += 1
            if count[0] > self.after:
                raise OSError(self.errno, os.strerror(self.errno), str(path))
            return orig_bytes(path, *a, **k)

        @contextlib.contextmanager
        def failing_file(path):
            count[0] += 1
            if count[0] > self.after:
                raise OSError(self.errno, os.strerror(self.errno), str(path))
            with orig_file(path) as tmp:
                yield tmp

        # Modules bind these by name (`from headfit.atomic import write_bytes`): patch every binding.
        # lazy: imported now so that its bindings are patched, not created patched
        import adapt.export.outputs  # noqa: F401

        patched = []
        for mod in list(sys.modules.values()):
            for attr, val in list(getattr(mod, "__dict__", {}).items()):
                if val is orig_bytes or val is orig_file:
                    setattr(mod, attr, failing if val is orig_bytes else failing_file)
                    patched.append((mod, attr, val))
        try:
            return _resolve(self.job)(scan_dir, out_dir, **kw)
        finally:
            for mod, attr, val in patched:
                setattr(mod, attr, val)


class ReadOnlyOutput:
    """Wrap a job so that the named scans' output folder cannot be created (EACCES/EROFS).

    The tests run as root, for whom chmod does not make a folder read-only; this injects the
    error the operating system would raise when creating the temporary output folder.
    """

    def __init__(self, job, names, errno_=30):
        self.job, self.names, self.errno = job, set(names), errno_

    def __call__(self, scan_dir, out_dir, **kw):
        if Path(scan_dir).name not in self.names:
            return _resolve(self.job)(scan_dir, out_dir, **kw)
        orig = tempfile.mkdtemp

        def ro(*a, dir=None, **k):
            if dir is not None and Path(dir).resolve() == Path(out_dir).resolve().parent:
                raise OSError(self.errno, os.strerror(self.errno), str(dir))
            return orig(*a, dir=dir, **k)

        tempfile.mkdtemp = ro
        try:
            return _resolve(self.job)(scan_dir, out_dir, **kw)
        finally:
            tempfile.mkdtemp = orig


def _resolve(job):
    return resolve_job(job)


def ingest_job(scan_dir, out_dir, prototype=None, landmarks_file=None, auto_landmarks=False, method=None):
    """The real front of the pipeline — load_scan, build_target, read + lift landmarks — with a
    small result folder. Used by the corpus test when :func:`adapt.pipeline.adapt_scan` is not
    importable, so the real readers' errors are what the batch records either way."""
    # lazy: meshing loads SciPy; the fake jobs' workers import this module too
    from adapt.scan.meshing import build_target

    _log(Path(scan_dir).name, prototype)
    scan = load_scan(scan_dir)
    target = build_target(scan)
    lm_path = landmarks_file or scan.files.get("landmarks")
    if lm_path is None:
        raise HeadfitError("no landmarks.json", path=scan_dir)
    pts3d, warnings = lift_landmarks(target, read_landmarks(lm_path))
    report = {"landmarks3d": {k: [float(c) for c in v] for k, v in pts3d.items()}, "warnings": warnings,
              "target": {k: v for k, v in target.report.items() if isinstance(v, (int, float, str))}}
    with output_dir(out_dir) as tmp:
        atomic.write_json(tmp / "landmarks3d.json", report["landmarks3d"])
        atomic.write_json(tmp / "report.json", report)
    return report


def real_job():
    """The job the corpus runs: the real adapt_scan once it exists, else :func:`ingest_job`."""
    try:
        # lazy: the whole pipeline is heavy; only the corpus test asks for the real job
        from adapt.pipeline import adapt_scan  # noqa: F401

        prototype.load_default  # noqa: B018  (the default prototype must exist too)
    except (ImportError, AttributeError):
        return "batch_jobs:ingest_job", False
    return "adapt.pipeline:adapt_scan", True
