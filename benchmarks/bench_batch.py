"""Batch throughput: scans per minute of 200x200 simulated scans with the default prototype.

    python benchmarks/bench_batch.py [--n 8] [--skip-dask] [--skip-real]

Rows:
* ``engine only``  — a no-op job (tests/batch_jobs.fake_job): what the batch machinery itself
  (hashing, manifest after every scan, pool IPC, summary and report) can sustain;
* ``local -j 1/2`` — the real ``adapt_scan`` in the warm process pool;
* ``dask 1/2 workers`` — the same on a loopback LocalCluster (processes, 1 thread each).

Wall time includes starting the workers (and the prototype load in each); ``per scan`` is the
mean in-worker time of one scan and ``steady/min`` the rate once the workers are warm. The target of issue 7 is >= 200 scans/min with -j 2 on a
2-core machine. The stage table shows where the time goes (``report.json`` ``timings``).
"""

from __future__ import annotations

import argparse
import datetime
import json
import os
import shutil
import statistics
import sys
import time
from pathlib import Path

from adapt.batch.runner import run_batch
from adapt.scan.simulate import simulate_scan
from adapt.testdata import face_mesh

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "tests"))  # the no-op job lives with the tests
from batch_jobs import make_fake_scan  # noqa: E402


def make_scans(folder: Path, n: int) -> Path:
    """n simulated VIVID-700 scans (200x200 range, 400x400 colour) of the synthetic face."""
    folder.mkdir(parents=True, exist_ok=True)
    have = sorted(p for p in folder.iterdir() if (p / "range.abs").exists())
    if len(have) >= n:
        return folder
    fm = face_mesh()
    for i in range(len(have), n):
        simulate_scan(fm.vertices, fm.faces, folder / f"scan{i:03d}", uv=fm.uv, texture=fm.texture,
                      landmarks=fm.landmarks, seed=i, pose=((i % 5) * 6 - 12, 0, 0))
    return folder


def make_fake(folder: Path, n: int, behaviour=None) -> Path:
    shutil.rmtree(folder, ignore_errors=True)
    for i in range(n):
        make_fake_scan(folder, f"scan{i:03d}", behaviour or {})
    return folder


def timed(label, scans, out, **kw):
    shutil.rmtree(out, ignore_errors=True)
    t0 = time.perf_counter()
    res = run_batch(scans, out, force=True, **kw)
    wall = time.perf_counter() - t0
    ok = res.counts["ok"]
    per = statistics.mean(r["seconds"] for r in res.rows if r["status"] == "ok") if ok else float("nan")
    for r in res.rows:
        if r["status"] != "ok":
            print(f"  {label}: {r['name']} {r['status']}: {r['error']}", flush=True)
    workers = kw.get("workers", 1) if kw.get("scheduler") is None else _dask_workers(kw["scheduler"])
    return {"label": label, "n": len(res.rows), "ok": ok, "wall": wall, "per_scan": per,
            "per_min": 60.0 * ok / wall if wall > 0 else float("nan"),
            "steady": 60.0 * workers / per if ok else float("nan"), "out": out}


def _dask_workers(address) -> int:
    from distributed import Client  # lazy: optional 'batch' extra

    with Client(address) as c:
        return len(c.scheduler_info()["workers"])


def stage_table(out: Path):
    stages: dict[str, list[float]] = {}
    for rep in out.glob("*/report.json"):
        for k, v in json.loads(rep.read_text()).get("timings", {}).items():
            stages.setdefault(k, []).append(float(v))
    return {k: statistics.mean(v) for k, v in stages.items()}


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--n", type=int, default=8, help="scans for the real-pipeline rows (default 8)")
    ap.add_argument("--n-fake", type=int, default=400, help="scans for the engine-only row")
    ap.add_argument("--skip-dask", action="store_true")
    ap.add_argument("--skip-real", action="store_true")
    ap.add_argument("--work", default=str(ROOT / "scratch" / "bench_batch"))
    ap.add_argument("--out", default=str(ROOT / "benchmarks" / "results" / "batch.md"),
                    help="where the table is written ('' for nowhere)")
    args = ap.parse_args(argv)

    load0 = os.getloadavg()[0]
    work = Path(args.work)
    rows = []

    fake = make_fake(work / "fake_scans", args.n_fake)
    rows.append(timed("engine only (no-op job), -j 2", fake, work / "out_fake", workers=2,
                      job_fn="batch_jobs:fake_job", warm=False, report=True))
    # scheduling scales when the CPU is not the limit: a job that sleeps 0.25 s
    sleepy = make_fake(work / "sleep_scans", 24, {"sleep": 0.25})
    fake_kw = dict(job_fn="batch_jobs:fake_job", warm=False)
    for j in (1, 2):
        rows.append(timed(f"sleep-0.25s job, -j {j}", sleepy, work / f"out_sleep{j}", workers=j, **fake_kw))
    # the local rows run before any LocalCluster: a cluster's event-loop threads linger in this
    # process after it closes and slow down local rows run after it
    scans = None
    if not args.skip_real:
        t0 = time.perf_counter()
        scans = make_scans(work / "scans", args.n)
        print(f"simulated/reused {args.n} scans in {time.perf_counter() - t0:.1f} s", flush=True)
        for j in (1, 2):
            rows.append(timed(f"local -j {j}", scans, work / f"out_j{j}", workers=j))
            print(f"  {rows[-1]['label']}: {rows[-1]['per_min']:.1f} scans/min", flush=True)
    if not args.skip_dask:
        # lazy: optional 'batch' extra
        import dask
        from distributed import LocalCluster

        # the worker settings docs/batch_dask.md recommends (profiler off, glibc's trim threshold
        # back to a sane size): Dask's defaults slow a CPU-bound worker down
        dask.config.set({"distributed.worker.profile.enabled": False,
                         "distributed.nanny.pre-spawn-environ.MALLOC_TRIM_THRESHOLD_": 128 * 1024 * 1024})

        # the workers import the fake job from tests/
        os.environ["PYTHONPATH"] = str(ROOT / "tests") + os.pathsep + os.environ.get("PYTHONPATH", "")
        for nw in (1, 2):
            with LocalCluster(n_workers=nw, processes=True, threads_per_worker=1, dashboard_address=None,
                              host="127.0.0.1", silence_logs=40) as cluster:
                rows.append(timed(f"sleep-0.25s job, dask {nw} worker{'s' if nw > 1 else ''}", sleepy,
                                  work / f"out_sleep_dask{nw}", scheduler=cluster.scheduler_address, **fake_kw))
        for nw in (1, 2) if scans is not None else ():
            with LocalCluster(n_workers=nw, processes=True, threads_per_worker=1, dashboard_address=None,
                              host="127.0.0.1", silence_logs=40) as cluster:
                rows.append(timed(f"dask LocalCluster, {nw} worker{'s' if nw > 1 else ''}", scans,
                                  work / f"out_dask{nw}", scheduler=cluster.scheduler_address))
            print(f"  {rows[-1]['label']}: {rows[-1]['per_min']:.1f} scans/min", flush=True)

    lines = []

    def out(text=""):
        print(text)
        lines.append(text)

    out()
    out(f"{'run':<34} {'scans':>5} {'ok':>4} {'wall s':>8} {'s/scan in worker':>17} {'scans/min':>10} {'steady/min':>11}")
    for r in rows:
        out(f"{r['label']:<34} {r['n']:>5} {r['ok']:>4} {r['wall']:>8.2f} {r['per_scan']:>17.3f} {r['per_min']:>10.1f}"
              f" {r['steady']:>11.1f}")
    out("scans/min = ok scans / wall time (worker start-up included); steady/min = workers x 60 / s-per-scan")
    by = {r["label"]: r for r in rows}
    for a, b in (("local -j 1", "local -j 2"), ("dask LocalCluster, 1 worker", "dask LocalCluster, 2 workers"),
                 ("sleep-0.25s job, -j 1", "sleep-0.25s job, -j 2"),
                 ("sleep-0.25s job, dask 1 worker", "sleep-0.25s job, dask 2 workers")):
        if a in by and b in by:
            out(f"scaling {a} -> {b}: x{by[b]['per_min'] / by[a]['per_min']:.2f}")
    if "local -j 2" in by:
        target = 200.0
        got = by["local -j 2"]["per_min"]
        out(f"target >= {target:.0f} scans/min with -j 2: {'met' if got >= target else 'NOT met'} ({got:.1f})")
        st = stage_table(by["local -j 2"]["out"])
        if st:
            out("\nwhere the time goes (mean seconds per scan, report.json timings, -j 2):")
            total = st.get("total") or sum(v for k, v in st.items() if k != "total")
            for k, v in sorted(st.items(), key=lambda kv: -kv[1]):
                if k != "total":
                    out(f"  {k:<12} {v:7.3f} s  {100 * v / total:5.1f} %")
            out(f"  {'total':<12} {total:7.3f} s")
    if args.out:
        head = (f"# Batch throughput — {datetime.datetime.now():%Y-%m-%d %H:%M}\n\n"
                f"`python benchmarks/bench_batch.py --n {args.n}{' --skip-dask' if args.skip_dask else ''}` on "
                f"{os.cpu_count()} shared cores, load average {load0:.1f} at the start and "
                f"{os.getloadavg()[0]:.1f} at the end. Scans: {args.n} simulated VIVID-700 scans (200x200 range, "
                "400x400 colour) of the synthetic face, default prototype; a scan whose simulated click "
                "lies on a hole is refused (as `headfit adapt` refuses it) and not counted as ok.\n\n```\n")
        Path(args.out).parent.mkdir(parents=True, exist_ok=True)
        Path(args.out).write_text(head + "\n".join(lines).strip("\n") + "\n```\n")


if __name__ == "__main__":
    main()
