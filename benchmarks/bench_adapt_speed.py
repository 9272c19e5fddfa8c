"""Speed of adaptation on one core (issues 5, 16, 19), side by side with MeshMonk.

Three figures on the same 200×200 scan (the simulator's ``vivid700`` preset, of an ICT identity
when ``../shared`` is present, else of the project's synthetic face):

1. ``adapt_scan`` in-process with the default prototype — imports and the scan's simulation
   excluded; the first call and the best of ``--repeat`` calls, with ``report.json``'s per-stage
   ``timings`` of the best call (target :data:`CALL_S`, issues 16 and 19: ≤ 0.5 s); the same
   calls of the :data:`REFERENCE` commit's tree in the same run tell a slower machine from a
   slower product;
2. the cold ``headfit adapt SCAN -o OUT`` command, interpreter start-up and imports included,
   wall-clock around ``subprocess.run`` (target ≤ 2 s);
3. MeshMonk rigid + ``pyramid_register`` of the same prototype skin onto the same target F*,
   after the same landmark similarity (target: headfit ≥ :data:`MESHMONK_X` × faster).

Every measurement runs in a child process pinned to CPU 0 (``os.sched_setaffinity``, and
``taskset -c 0`` for the command) with ``OMP_NUM_THREADS=OPENBLAS_NUM_THREADS=MKL_NUM_THREADS=1``.

Usage::

    python benchmarks/bench_adapt_speed.py [--repeat 3] [--method M]

Writes ``benchmarks/results/adapt_speed.md``.
"""

from __future__ import annotations

import argparse
import datetime
import gc
import json
import os
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path

HERE = Path(__file__).resolve().parent
#: report.json stages that write the outputs rather than adapt (glTF, OBJ/JSON files, preview)
OUTPUT_STAGES = {"glb", "files", "preview", "write", "outputs"}
ROOT = HERE.parent
#: The commit whose speed run (2026-12-14) met the targets: timed again in every run, on the same
#: scan and machine, so that a slower machine is told apart from a slower product.
REFERENCE = "17160f9"
#: The targets of issues 16 and 19: the whole in-process call on one core (CPU s), and how many
#: times faster than MeshMonk on the same skin and target (the cold command's: 2 s)
CALL_S, MESHMONK_X = 0.5, 5.0
ONE_CORE = {"OMP_NUM_THREADS": "1", "OPENBLAS_NUM_THREADS": "1", "MKL_NUM_THREADS": "1",
            "NUMEXPR_NUM_THREADS": "1", "VECLIB_MAXIMUM_THREADS": "1"}


def child_env():
    env = dict(os.environ, **ONE_CORE)
    env["PYTHONPATH"] = os.pathsep.join([str(HERE), env.get("PYTHONPATH", "")])
    return env


def pin():
    """Pin this process to CPU 0 (before numpy starts any threads)."""
    os.environ.update(ONE_CORE)
    try:
        os.sched_setaffinity(0, {0})
    except (AttributeError, OSError):  # pragma: no cover - not Linux
        pass


# ------------------------------------------------------------------------------------ workers


def make_scan(out_dir: Path, seed: int = 0, identity: int = 0) -> dict:
    """Simulate the 200×200 benchmark scan (of ICT identity ``identity`` when ``../shared`` is
    present; the synthetic face otherwise, turned by ``identity`` degrees more); returns what it
    was made from."""
    import numpy as np

    import common as C
    from adapt.scan.simulate import simulate_scan

    d = C.shared_dir()
    if d.is_dir():
        import bench_adapt_accuracy as B

        case = B.ict_cases(identity + 1, d)[identity]
        simulate_scan(case.vertices, case.faces, out_dir, colors=case.colors,
                      landmarks={k: case.landmarks[k] for k in case.sets["six"]},
                      preset="vivid700", pose={"yaw": 6.0, "pitch": 3.0}, seed=seed,
                      click_jitter=0.5)
        src = f"ICT identity {identity}"
    else:
        from adapt import testdata

        fm = testdata.face_mesh()
        simulate_scan(fm.vertices, fm.faces, out_dir, uv=fm.uv, texture=fm.texture,
                      landmarks=fm.landmarks, preset="vivid700", pose=(6 + identity, 3, 0), seed=seed)
        src = "synthetic face (adapt.testdata)"
    meta = json.loads((out_dir / "scan.json").read_text())
    return {"source": src, "preset": "vivid700", "scanner": meta.get("scanner"),
            "noise": float(meta.get("simulated", {}).get("noise", np.nan))}


def worker_inprocess(scan_dir: str, repeat: int, method: str | None, scan2: str | None = None) -> dict:
    pin()
    # measured as the adapt command and a batch's worker processes run it: this process is ours,
    # so its cyclic collector is off (headfit.collector; the library itself never pauses it)
    gc.disable()
    t0 = time.perf_counter()
    import numpy as np

    import prototype
    from adapt.pipeline import adapt_scan

    proto = prototype.load_default()
    t_import = time.perf_counter() - t0
    calls, cpus = [], []
    reports = []
    for i in range(repeat):
        out = Path(tempfile.mkdtemp(prefix="bench_speed_")) / "out"
        t, c = time.perf_counter(), time.process_time()
        rep = adapt_scan(scan_dir, out, prototype=proto, method=method)
        calls.append(time.perf_counter() - t)
        cpus.append(time.process_time() - c)
        try:
            reports.append(json.loads((out / "report.json").read_text()))
        except OSError:
            reports.append(rep if isinstance(rep, dict) else {})
        shutil.rmtree(out.parent, ignore_errors=True)
    best = min(range(repeat), key=lambda i: calls[i])
    # The same calls with the pipeline's stage clock (time.perf_counter) switched to this
    # process's CPU time: per-stage CPU seconds, which other sessions' load inflates far less
    # than wall-clock seconds on a shared machine.
    wall_clock = time.perf_counter
    cpu_timings = []
    try:
        time.perf_counter = time.process_time
        for i in range(repeat):
            out = Path(tempfile.mkdtemp(prefix="bench_speed_")) / "out"
            rep = adapt_scan(scan_dir, out, prototype=proto, method=method)
            cpu_timings.append(dict(rep.get("timings", {})))
            shutil.rmtree(out.parent, ignore_errors=True)
    finally:
        time.perf_counter = wall_clock
    cpu_best = min(cpu_timings, key=lambda t: t.get("total", float("inf"))) if cpu_timings else {}
    # Repeating one scan flatters the warm figure: the local fit's factorisations are cached per
    # constraint set, and the same scan gives the same set. A second scan (another seed) adapted
    # once in this warm process is what a batch or a server pays per new scan.
    # Several new scans, each adapted once: one call is noisy on a shared machine; the best
    # and the median of them are reported (the best with its stage timings).
    fresh, news = {}, []
    for sc in (scan2.split(os.pathsep) if scan2 else []):
        # stage clock on CPU time here too (a busy shared machine inflates wall-clock stages)
        out = Path(tempfile.mkdtemp(prefix="bench_speed_")) / "out"
        t, c = time.time(), time.process_time()
        try:
            time.perf_counter = time.process_time
            rep = adapt_scan(sc, out, prototype=proto, method=method)
        finally:
            time.perf_counter = wall_clock
        news.append({"wall_s": time.time() - t, "cpu_s": time.process_time() - c,
                     "timings": dict(rep.get("timings", {}))})
        shutil.rmtree(out.parent, ignore_errors=True)
    if news:
        fresh = dict(min(news, key=lambda r: r["cpu_s"]))
        fresh.update(n=len(news), cpu_all=[r["cpu_s"] for r in news],
                     cpu_median=float(np.median([r["cpu_s"] for r in news])))
    return {"fresh_scan": fresh, "imports_and_prototype_s": t_import, "calls_s": calls, "calls_cpu_s": cpus,
            "timings_cpu_best": cpu_best,
            "timings_best": reports[best].get("timings", {}),
            "method": reports[best].get("method") or (reports[best].get("inputs") or {}).get("method"),
            "vertices": (reports[best].get("counts") or reports[best].get("vertex_counts") or {})}


def worker_meshmonk(scan_dir: str, method: str | None) -> dict:
    pin()
    import numpy as np

    import common as C
    import prototype
    from adapt.fit.global_align import align
    from adapt.scan.meshing import build_target
    from adapt.scan.folder import load_scan
    from landmarks.io import read_landmarks
    from landmarks.lift import lift_landmarks

    proto = prototype.load_default()
    target = build_target(load_scan(scan_dir))
    pts, _ = lift_landmarks(target, read_landmarks(Path(scan_dir) / "landmarks.json"))
    al = align(proto.landmarks(), pts, proto.vertices, method="similarity")
    v0 = C.apply(np.linalg.inv(al.scan_to_frame), al.prototype_in_frame(proto.vertices))
    flags = np.ones(len(proto.vertices), bool)
    if "interior" in proto.masks:
        flags &= ~np.asarray(proto.masks["interior"], bool)
    _, dt = C.meshmonk_fit(v0, proto.faces, target.vertices, target.faces, src_flags=flags)
    return {"meshmonk_s": dt, "target_vertices": int(len(target.vertices)),
            "prototype_vertices": int(len(proto.vertices))}


def run_child(*args, tree: Path | None = None) -> dict:
    """This script's worker ``args`` in a child process; with ``tree``, importing headfit from
    that source tree (an earlier commit's, for the same-run reference)."""
    cmd = [sys.executable, str(Path(__file__).resolve()), *map(str, args)]
    env = child_env()
    if tree is not None:
        env["PYTHONPATH"] = os.pathsep.join([str(tree), env["PYTHONPATH"]])
    p = subprocess.run(cmd, env=env, capture_output=True, text=True)
    if p.returncode != 0:
        return {"error": (p.stderr.strip().splitlines() or ["?"])[-1]}
    return json.loads(p.stdout.strip().splitlines()[-1])


def time_cli(scan_dir: Path, repeat: int, method: str | None) -> dict:
    exe = shutil.which("headfit")
    base = [exe] if exe else [sys.executable, "-m", "adapt"]
    taskset = ["taskset", "-c", "0"] if shutil.which("taskset") else []
    import resource

    def children_cpu():
        r = resource.getrusage(resource.RUSAGE_CHILDREN)
        return r.ru_utime + r.ru_stime

    times, cpus, err = [], [], None
    for i in range(repeat):
        out = Path(tempfile.mkdtemp(prefix="bench_cli_")) / "out"
        cmd = taskset + base + ["adapt", str(scan_dir), "-o", str(out)]
        if method:
            cmd += ["--method", method]
        t, c = time.perf_counter(), children_cpu()
        p = subprocess.run(cmd, env=child_env(), capture_output=True, text=True)
        dt, dc = time.perf_counter() - t, children_cpu() - c
        shutil.rmtree(out.parent, ignore_errors=True)
        if p.returncode != 0:
            err = f"exit {p.returncode}: " + (p.stderr.strip().splitlines() or ["?"])[-1]
            break
        times.append(dt)
        cpus.append(dc)
    # import-only baseline: what start-up alone costs
    t = time.perf_counter()
    subprocess.run(taskset + base + ["--help"], env=child_env(), capture_output=True)
    help_s = time.perf_counter() - t
    return {"cli_s": times, "cli_cpu_s": cpus, "error": err, "help_s": help_s, "command": " ".join(
        taskset + [Path(base[0]).name] + base[1:] + ["adapt", "SCAN", "-o", "OUT"])}


def reference_run(commit: str, scan: Path, repeat: int, extra) -> dict:
    """The in-process worker on ``commit``'s tree (``git archive`` into a temporary folder)."""
    tree = Path(tempfile.mkdtemp(prefix="bench_speed_ref_"))
    try:
        arc = subprocess.run(["git", "-C", str(ROOT), "archive", commit], capture_output=True)
        if arc.returncode != 0:
            return {"error": f"git archive {commit}: " + arc.stderr.decode(errors="replace").strip()[:80]}
        subprocess.run(["tar", "-x", "-C", str(tree)], input=arc.stdout, check=True)
        return run_child("--worker", "inprocess", "--scan", scan, "--repeat", repeat, *extra, tree=tree)
    finally:
        shutil.rmtree(tree, ignore_errors=True)


# ------------------------------------------------------------------------------------ main


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeat", type=int, default=3)
    ap.add_argument("--method", default=None, help="adaptation method (default: the pipeline's)")
    ap.add_argument("--out", default=str(HERE / "results" / "adapt_speed.md"))
    ap.add_argument("--reference", default=REFERENCE, metavar="COMMIT",
                    help=f"also time adapt_scan of this commit's tree on the same scan in the same run "
                         f"(default {REFERENCE}, the last run that met the targets; '' for none)")
    ap.add_argument("--worker", choices=["inprocess", "meshmonk"], help=argparse.SUPPRESS)
    ap.add_argument("--scan", help=argparse.SUPPRESS)
    ap.add_argument("--scan2", help=argparse.SUPPRESS)
    args = ap.parse_args(argv)
    if args.worker == "inprocess":
        print(json.dumps(worker_inprocess(args.scan, args.repeat, args.method, args.scan2)))
        return None
    if args.worker == "meshmonk":
        print(json.dumps(worker_meshmonk(args.scan, args.method)))
        return None

    sys.path.insert(0, str(HERE))
    import common as C

    load0 = os.getloadavg()[0]
    work = Path(tempfile.mkdtemp(prefix="bench_speed_scan_"))
    scan = work / "scan"
    src = make_scan(scan)
    news = [work / f"scan_new{i}" for i in (1, 2, 3)]
    srcs = [make_scan(p, seed=i, identity=i) for i, p in zip((1, 2, 3), news)]
    extra = ["--method", args.method] if args.method else []
    inproc = run_child("--worker", "inprocess", "--scan", scan, "--scan2", os.pathsep.join(map(str, news)),
                       "--repeat", args.repeat, *extra)
    cli = time_cli(scan, args.repeat, args.method)
    mm = run_child("--worker", "meshmonk", "--scan", scan, *extra)
    ref = reference_run(args.reference, scan, args.repeat, extra) if args.reference else {}
    shutil.rmtree(work, ignore_errors=True)

    rows = []
    nan = float("nan")
    best = min(inproc["calls_s"]) if inproc.get("calls_s") else nan
    first = inproc["calls_s"][0] if inproc.get("calls_s") else nan
    cpus = inproc.get("calls_cpu_s") or []
    ok = lambda x, lim: "PASS" if x == x and x <= lim else "FAIL"  # noqa: E731 (nan fails)
    rows.append({"measurement": "adapt_scan in-process, best of %d" % args.repeat,
                 "seconds": best, "cpu_s": min(cpus) if cpus else nan, "target": f"≤ {CALL_S}",
                 "verdict": ok(min(cpus) if cpus else best, CALL_S)})
    rows.append({"measurement": "adapt_scan in-process, first call", "seconds": first,
                 "cpu_s": cpus[0] if cpus else nan, "target": "", "verdict": ""})
    tb = inproc.get("timings_best") or {}
    tc = inproc.get("timings_cpu_best") or {}

    def adaptation(t):
        return sum(float(v) for k, v in t.items()
                   if isinstance(v, (int, float)) and k not in OUTPUT_STAGES and k != "total")

    core = adaptation(tb)
    if tb:
        rows.append({"measurement": "  of which adaptation stages (load → texture, no output files)",
                     "seconds": core, "cpu_s": adaptation(tc) if tc else nan, "target": f"(≤ {CALL_S})",
                     "verdict": ok(adaptation(tc) if tc else core, CALL_S)})
    fr = inproc.get("fresh_scan") or {}
    if fr:
        fcore = adaptation(fr.get("timings") or {})
        what = ", ".join(x["source"] for x in srcs)
        rows.append({"measurement": f"adapt_scan in-process, a new scan in the warm process: best of "
                                    f"{fr.get('n', 1)} ({what}; CPU median {fr.get('cpu_median', nan):.2f})",
                     "seconds": fr["wall_s"], "cpu_s": fr["cpu_s"], "target": f"≤ {CALL_S}",
                     "verdict": ok(fr["cpu_s"], CALL_S)})
        rows.append({"measurement": "  of which adaptation stages", "seconds": "", "cpu_s": fcore,
                     "target": f"(≤ {CALL_S})", "verdict": ok(fcore, CALL_S)})
    if ref.get("calls_cpu_s"):
        rc = min(ref["calls_cpu_s"])
        rows.append({"measurement": f"  the same at {args.reference} (same scan, machine and run; "
                                    f"0.30 s CPU when it was measured on 2026-12-14)",
                     "seconds": min(ref["calls_s"]), "cpu_s": rc, "target": "", "verdict": ""})
        if cpus:
            rows.append({"measurement": f"  this tree / {args.reference}, CPU", "seconds": min(cpus) / rc,
                         "target": "", "verdict": ""})
    elif args.reference:
        rows.append({"measurement": f"  the same at {args.reference}: {ref.get('error', 'not run')}",
                     "seconds": nan, "target": "", "verdict": ""})
    cl = min(cli["cli_s"]) if cli["cli_s"] else nan
    rows.append({"measurement": "cold `headfit adapt` (imports included), best of %d" % args.repeat,
                 "seconds": cl, "cpu_s": min(cli.get("cli_cpu_s") or [nan]), "target": "≤ 2.0",
                 "verdict": ok(cl, 2.0)})
    rows.append({"measurement": "`headfit --help` (start-up only)", "seconds": cli["help_s"],
                 "target": "", "verdict": ""})
    mms = mm.get("meshmonk_s", float("nan"))
    rows.append({"measurement": "MeshMonk rigid + pyramid_register, same skin & target",
                 "seconds": mms, "target": "", "verdict": ""})
    ratio = mms / best if best == best and best > 0 else float("nan")
    rows.append({"measurement": "speed-up: MeshMonk / adapt_scan (whole, with outputs)",
                 "seconds": ratio, "target": f"≥ {MESHMONK_X}×", "verdict": ok(-ratio, -MESHMONK_X)})
    if tb and core > 0:
        rows.append({"measurement": "speed-up: MeshMonk / adaptation stages", "seconds": mms / core,
                     "target": f"(≥ {MESHMONK_X}×)", "verdict": ok(-mms / core, -MESHMONK_X)})
    tf = (inproc.get("fresh_scan") or {}).get("timings") or {}
    stages = [{"stage": k, "seconds": float(v), "cpu_s": float(tc.get(k, nan)),
               "new scan, cpu_s": float(tf.get(k, nan))}
              for k, v in (inproc.get("timings_best") or {}).items() if isinstance(v, (int, float))]
    now = datetime.datetime.now().strftime("%Y-%m-%d %H:%M")
    text = "\n".join([
        f"# Adaptation speed — {now}", "",
        f"Scan: {src['scanner']} 200×200 range of {src['source']}; one core (CPU 0, BLAS/OpenMP "
        f"threads = 1); machine: {os.cpu_count()} shared cores, load average {load0:.1f} at the start "
        f"and {os.getloadavg()[0]:.1f} at the end (other sessions' work inflates every figure). Method: "
        f"{inproc.get('method') or args.method or 'pipeline default'}. MeshMonk target F* has "
        f"{mm.get('target_vertices', '?')} vertices, prototype skin {mm.get('prototype_vertices', '?')}.", "",
        C.fmt_table(rows), "",
        "Per-stage timings of the best in-process call (`report.json` `timings`; `cpu_s`: the best "
        "of the same calls with the stage clock on process CPU time; `new scan`: the best of the new "
        "scans, each adapted once in the same warm process, CPU seconds — nothing cached from the "
        "first scan helps them). "
        "In-process verdicts are on CPU time: on a shared machine that is what one core spends:", "",
        C.fmt_table(stages) if stages else "(report.json had no timings)", "",
        f"Imports + prototype load in the worker: {inproc.get('imports_and_prototype_s', float('nan')):.2f} s. "
        f"All in-process calls: {', '.join(f'{x:.3f}' for x in inproc.get('calls_s', []))} s "
        f"(CPU {', '.join(f'{x:.3f}' for x in cpus)} s). "
        + (f"New scans, CPU: {', '.join(f'{x:.3f}' for x in (inproc.get('fresh_scan') or {}).get('cpu_all', []))} s. "
           if (inproc.get("fresh_scan") or {}).get("cpu_all") else "")
        + f"CLI runs: {', '.join(f'{x:.2f}' for x in cli['cli_s'])} s "
        f"(CPU {', '.join(f'{x:.2f}' for x in cli.get('cli_cpu_s', []))} s; `{cli['command']}`).",
        *(["", f"Errors: in-process: {inproc.get('error')}; CLI: {cli.get('error')}; "
           f"MeshMonk: {mm.get('error')}"] if inproc.get("error") or cli.get("error") or mm.get("error") else []),
    ]) + "\n"
    print(text)
    C.save_result(args.out, text)
    return rows


if __name__ == "__main__":
    main()
