"""Batch runs: adapt every scan folder under a root, in parallel, resumably, with a report.

The engine is independent of what a job does: :func:`run_batch` takes the job function as a
parameter (default :func:`adapt.pipeline.adapt_scan`, imported lazily in each worker), so the
isolation, resume, manifest and Dask machinery are testable with a fast fake job.

Pieces
------
* :mod:`adapt.scan.discovery` — which subfolders are scans (a folder holding a range file).
* :mod:`adapt.batch.jobs` — the jobs and what a result depends on (its key).
* :mod:`adapt.batch.manifest` — the manifest of finished jobs, kill-safe, and the output root's
  lock, claim and clean-up.
* local engine (here) — :class:`concurrent.futures.ProcessPoolExecutor` (``spawn``) whose
  initializer loads the prototype and heavy modules once per worker ("warm" workers); a worker
  that dies (segfault, OOM kill) breaks the pool, the pool is rebuilt and the jobs that were in
  flight are re-run one at a time so that only the culprit is recorded as crashed.
* Dask engine (here) — the same task function on a ``dask.distributed`` cluster
  (``--scheduler``).
* :mod:`adapt.batch.qc` — summary rows, QC flags, ``summary.csv``/``summary.json``;
  :mod:`adapt.batch.report_page` writes ``report.html``.
"""

from __future__ import annotations

import contextlib
import importlib
import json
import multiprocessing as mp
import os
import shlex
import threading
import time
import traceback
import uuid
from collections import deque
from concurrent.futures import FIRST_COMPLETED, ProcessPoolExecutor, wait
from concurrent.futures.process import BrokenProcessPool
from dataclasses import dataclass, field
from pathlib import Path

from adapt.batch.jobs import Job, plan_jobs
from adapt.batch.manifest import MANIFEST_NAME, Manifest, claim_out_root, clean_leftovers, lock_out_root
from adapt.batch.qc import (
    CRASHED,
    FAILED,
    NEEDS_LANDMARKS,
    OK,
    QCThresholds,
    head_landmarks,
    refresh_flags,
    result_asymmetry,
    summary_row,
    write_summary,
)
from adapt.batch import worker_start
from adapt.batch.report_page import write_report
from adapt.scan.discovery import RANGE_SUFFIXES, find_scans, is_scan_folder
from headfit.errors import HeadfitError
from headfit.jsonio import json_default
import prototype as prototype_package  # not `prototype`: that name is the batch's argument

#: The job every worker runs unless told otherwise, and whether workers preload the prototype.
DEFAULT_JOB = "adapt.pipeline:adapt_scan"
DEFAULT_WARM = True
#: Seconds to wait for a Dask scheduler to answer before giving up (usage error).
SCHEDULER_TIMEOUT = 10
#: Seconds one scan may take in a local worker before the worker is stopped and the scan
#: recorded as failed: far above a scan's normal time, so only a hang reaches it (and a hang
#: must not stall a night's run).
JOB_TIMEOUT = 300.0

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
                # Heavy imports and Embree's first BVH build happen here, not per scan; the
                # batch's own process and cold workers (fake jobs) never load them.
                # lazy: heavy, and loading it once per worker is the warm-up itself
                import trimesh  # noqa: F401

                with contextlib.suppress(ImportError):
                    # lazy: the whole pipeline, loaded once per worker (the warm-up itself)
                    import adapt.pipeline  # noqa: F401
                if prototype is None:
                    state["prototype"] = prototype_package.load_default()
                elif isinstance(prototype, (str, os.PathLike)):
                    state["prototype"] = prototype_package.load(prototype)
                else:
                    state["prototype"] = prototype
            elif prototype is not None and not isinstance(prototype, (str, os.PathLike)):
                state["prototype"] = prototype
        except Exception as e:  # reported by every job of this worker, the pool survives
            state["error"] = _describe(e)
        state["warm_seconds"] = time.perf_counter() - t0
        _WARM[key] = state
        return state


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
    if worker_start.settings and job_fn is None:  # a pool worker: the batch's own settings
        job_fn, prototype, warm = (worker_start.settings[k] for k in ("job_fn", "prototype", "warm"))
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
            **payload.get("options", {}),
        )
        out["status"] = OK
        out["report"] = _jsonable(report) if report is not None else _read_report(payload["out_dir"])
        rep = out["report"]
        if rep is not None:
            with contextlib.suppress(Exception):  # QC extras; never fail a finished scan
                if "asymmetry_mm" not in rep:
                    rep["asymmetry_mm"] = result_asymmetry(payload["out_dir"], rep)
                head = head_landmarks(payload["out_dir"], rep)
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
# The batch
# ---------------------------------------------------------------------------------------------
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
    texture_size: int | None = None,
    normal_map: bool | None = None,
    lod: int | None = None,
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
    thresholds : QCThresholds, optional
        QC limits for the flags (default :class:`QCThresholds`).
    report : bool
        Also write ``report.html``.
    timeout : float or None
        Seconds a scan may run in a local worker; past it the worker is stopped (its process
        killed, a fresh one started) and the scan recorded as failed with ``error_type``
        ``"Timeout"``; scans running beside it are restarted. None or 0: no limit. On a Dask
        cluster, limit tasks with the workers' own settings instead.
    texture_size, normal_map, lod : optional
        Passed to ``job_fn`` as keywords when given (``headfit batch --texture-size N``,
        ``--no-normal-map``, ``--lod N``), each then part of the results' keys; None: not passed.

    Returns
    -------
    BatchResult
        Rows (sorted by name), counts, summary paths; ``exit_code`` 0 all ok, 1 some failed.

    Raises
    ------
    HeadfitError
        Usage errors: bad ``scans_root``, unwritable ``out_root``, no scans, another batch running.
    """
    t_start, progress = time.perf_counter(), progress or Progress()
    job_fn, warm = DEFAULT_JOB if job_fn is None else job_fn, DEFAULT_WARM if warm is None else warm
    scans_root, out_root = Path(scans_root), Path(out_root)
    _check_arguments(scans_root, out_root, workers, timeout, prototype)
    scans = _discover_scans(scans_root, out_root)
    claim_out_root(out_root, scans)
    with lock_out_root(out_root):
        clean_leftovers(out_root)
        asked = {"texture_size": texture_size and int(texture_size), "normal_map": normal_map, "lod": lod}
        jobs = plan_jobs(scans_root, out_root, auto_landmarks, prototype, method, job_fn=job_fn,
                         options={k: v for k, v in asked.items() if v is not None})
        manifest = Manifest.load(out_root / MANIFEST_NAME)
        manifest.save()  # fold a killed run's journal into the snapshot
        recorder = _Recorder(manifest, progress, thresholds, total=len(jobs))
        todo = _settle_without_running(jobs, recorder, force)
        reused = sum(1 for r in recorder.rows.values() if r.get("reused"))
        recorder.start(reused, len(todo))
        if todo:
            if scheduler is not None:
                _run_dask(todo, scheduler, job_fn, prototype, warm, method, recorder.finished)
            else:
                _run_local(todo, workers, job_fn, prototype, warm, method, recorder.finished, timeout)
        manifest.save()
        # a worker stopped mid-write (a crash beside it, a timeout) leaves its temporary folder
        clean_leftovers(out_root)
        # Jobs are run and recorded; the summary lists the scans of this run, by name.
        ordered = [recorder.rows[j.name] for j in jobs]
        result = _write_results(scans_root, out_root, ordered, report, ran=len(todo), reused=reused)
    result.seconds = time.perf_counter() - t_start
    progress.finish(result)
    return result


def _check_arguments(scans_root: Path, out_root: Path, workers: int, timeout, prototype) -> None:
    """Every usage error found from the arguments alone, before anything is created."""
    if not scans_root.is_dir():
        raise HeadfitError("scans root is not a folder", path=scans_root)
    if workers < 1:
        raise HeadfitError(f"the number of workers must be at least 1, got {workers}", options=("workers",))
    if timeout is not None and not timeout >= 0:  # NaN too
        raise HeadfitError(f"the timeout must be 0 (no limit) or a number of seconds, got {timeout:g}",
                           options=("timeout",))
    if out_root.resolve() == scans_root.resolve():
        raise HeadfitError("output root must differ from the scans root", path=out_root)
    # (an output root inside the scans root is allowed: scan discovery skips it)
    if out_root.resolve() in scans_root.resolve().parents:
        raise HeadfitError("holds the scans root: write the batch somewhere else", path=out_root)
    if isinstance(prototype, (str, os.PathLike)) and not Path(prototype).exists():
        raise HeadfitError("prototype not found", path=prototype)


def _discover_scans(scans_root: Path, out_root: Path) -> list[Path]:
    """The scan folders of the batch; a usage error when there are none."""
    scans = find_scans(scans_root, exclude=[out_root])
    if not scans:
        if is_scan_folder(scans_root):
            raise HeadfitError("is itself a scan folder: run `headfit adapt` on it, or `headfit batch` on "
                               "the folder that holds it", path=scans_root)
        raise HeadfitError(f"no scan folders (folders with a {'/'.join(RANGE_SUFFIXES)} file)", path=scans_root)
    return scans


def _write_results(scans_root: Path, out_root: Path, rows: list[dict], report: bool, ran: int,
                   reused: int) -> BatchResult:
    """Write the summary (and the report page) of a batch's rows; its result, time not yet set."""
    csv_path, json_path = write_summary(out_root, rows)
    html = write_report(out_root, rows) if report else None
    return BatchResult(
        rows=rows,
        out_root=out_root,
        summary_csv=csv_path,
        summary_json=json_path,
        report_html=html,
        ran=ran,
        reused=reused,
        seconds=0.0,
        needs_landmarks=[r["name"] for r in rows if r["status"] == NEEDS_LANDMARKS],
        scans_root=scans_root,
    )


class _Recorder:
    """Rows of a batch as they are decided: into the manifest, the progress display, the summary."""

    def __init__(self, manifest: Manifest, progress: Progress, thresholds: QCThresholds | None, total: int):
        self.manifest = manifest
        self.progress = progress
        self.thresholds = thresholds
        self.total = total
        self.rows: dict[str, dict] = {}
        self.failures: list[dict] = []
        self.done = 0

    def reuse(self, job: Job) -> None:
        """A result the manifest holds with the same key: its flags under today's thresholds."""
        row = refresh_flags(dict(self.manifest.entries[job.name]["row"]), self.thresholds)
        row["reused"] = True
        self.rows[job.name] = row

    def decide(self, job: Job, outcome: dict) -> None:
        """A job's status found without running it (recorded, not counted as progress)."""
        row = summary_row(job, outcome)
        self.rows[job.name] = row
        self.manifest.record(job.name, job.key, row)

    def start(self, reused: int, running: int) -> None:
        """Tell the progress display what is to come; rows decided so far that failed count."""
        self.progress.start(self.total, reused, running)
        self.failures = [r for r in self.rows.values() if r["status"] != OK and not r.get("reused")]
        self.done = len(self.rows)

    def finished(self, job: Job, outcome: dict) -> None:
        """A job an engine ran: its row, recorded at once (the journal makes it kill-safe)."""
        row = summary_row(job, outcome, self.thresholds)
        self.rows[job.name] = row
        self.manifest.record(job.name, job.key, row)
        if row["status"] != OK:
            self.failures.append(row)
        self.done += 1
        self.progress.update(row, self.done, self.total, self.failures)


def _settle_without_running(jobs: list[Job], recorder: _Recorder, force: bool) -> list[Job]:
    """Record the jobs whose row is known without a worker; returns the jobs to run.

    Known: finished earlier with the same key (reused unless ``force``), refused by the
    planner's checks, or without landmarks when none are to be detected.
    """
    todo = []
    for job in jobs:
        if not force and recorder.manifest.is_done(job.name, job.key, job.out_dir):
            recorder.reuse(job)
        elif job.precheck_error:
            recorder.decide(job, {"status": FAILED, "error": job.precheck_error,
                                  "error_type": "HeadfitError", "seconds": 0.0})
        elif job.landmarks_file is None and not job.auto_landmarks:
            recorder.decide(job, {
                "status": NEEDS_LANDMARKS,
                "error": f"{job.scan_dir}: no landmarks.json (click them with `headfit click "
                         f"{job.scan_dir.parent}`, or run the batch with automatic landmarks)",
                "error_type": "NoLandmarks",
                "seconds": 0.0,
            })
        else:
            todo.append(job)
    return todo


CRASH_MESSAGE = "worker process died while adapting this scan (crash, out-of-memory kill or signal)"


def _timeout_outcome(timeout: float) -> dict:
    return {"status": FAILED, "error": f"took longer than the batch's timeout of {timeout:g} s; its worker was stopped",
            "error_type": "Timeout", "seconds": float(timeout)}


def _stop_workers(pool) -> None:
    """Kill a pool's worker processes (the only way to stop a job stuck in native code)."""
    for proc in list(getattr(pool, "_processes", {}).values()):
        with contextlib.suppress(Exception):
            proc.kill()


def _run_local(todo, workers, job_fn, prototype, warm, method, finished, timeout=None) -> None:
    """Warm process pool; survives worker deaths and stops jobs past ``timeout`` (see module
    docstring)."""
    ctx = mp.get_context("spawn")
    queue = deque(todo)
    suspects: deque = deque()
    jobs_in_pool = min(workers, len(todo))

    def make_pool(n):
        return ProcessPoolExecutor(
            max_workers=n,
            mp_context=ctx,
            initializer=worker_start.start_worker,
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
        from distributed import Client, as_completed  # lazy: optional 'batch' extra
    except ImportError:
        raise HeadfitError("a Dask scheduler needs dask.distributed: pip install 'headfit[batch]'",
                           options=("scheduler",)) from None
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
