"""Benchmark scan ingestion: .abs parsing, meshing into F*, the scanner simulator.

Targets (issue 3): parse a 640x480 .abs <= 0.3 s; mesh a 200x200 scan into the cleaned,
textured F* <= 50 ms and a 640x480 one <= 250 ms, on one core, excluding parsing.

    python benchmarks/bench_mesh.py [--repeat N]
"""

from __future__ import annotations

import os

for _v in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_v, "1")  # one core, as the targets say

import argparse  # noqa: E402
import sys  # noqa: E402
import tempfile  # noqa: E402
import time  # noqa: E402
from pathlib import Path  # noqa: E402



def best(fn, repeat):
    """Best wall time and best CPU time of ``repeat`` runs (CPU time is what one core spends,
    and barely moves when other processes share the machine)."""
    out, ts, cs = None, [], []
    for _ in range(repeat):
        t, c = time.perf_counter(), time.process_time()
        out = fn()
        ts.append(time.perf_counter() - t)
        cs.append(time.process_time() - c)
    return (min(ts), min(cs)), out


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeat", type=int, default=5)
    args = ap.parse_args(argv)

    from adapt.scan.meshing import build_target
    from adapt.scan.rangeio import read_abs
    from adapt.scan.folder import load_scan
    from adapt.scan.simulate import simulate_scan
    from adapt.testdata import face_mesh

    fm = face_mesh()
    rows = []
    with tempfile.TemporaryDirectory() as tmp:
        tmp = Path(tmp)
        scans = {}
        for preset, fmt in (("vivid700", "abs"), ("frgc", "abs"), ("frgc", "abs.gz")):
            kw = dict(uv=fm.uv, texture=fm.texture, preset=preset, noise=0.2, seed=1, range_format=fmt)
            t, out = best(lambda kw=kw, p=preset, f=fmt: simulate_scan(fm.vertices, fm.faces, tmp / f"{p}_{f}", **kw), 1)
            scans[(preset, fmt)] = out
            rows.append((f"simulate {preset} ({fmt})", t, None, ""))
        for key, target in ((("vivid700", "abs"), None), (("frgc", "abs"), 0.3), (("frgc", "abs.gz"), None)):
            path = next(p for p in scans[key].iterdir() if p.name.startswith("range"))
            t, (P, valid) = best(lambda path=path: read_abs(path), args.repeat)
            rows.append((f"parse {P.shape[0]}x{P.shape[1]} {path.name}", t, target, f"{path.stat().st_size / 1e6:.1f} MB"))
        for preset, target in (("vivid700", 0.05), ("frgc", 0.25)):
            scan = load_scan(scans[(preset, "abs")])
            R, C = scan.valid.shape
            for method in ("grid", "delaunay"):
                build_target(scan, method=method)  # warm imports
                t, tm = best(lambda scan=scan, m=method: build_target(scan, method=m), args.repeat)
                r = tm.report
                note = (f"{r['samples_in']} samples -> {r['vertices']} v / {r['triangles']} t, "
                        f"{r['holes_filled']} holes (largest {r['largest_hole']}), -{r['removed_triangles']} tri")
                rows.append((f"mesh {R}x{C} {method}", t, target if method == "grid" else None, note))
            t, tm = best(lambda scan=scan: build_target(scan, fill_holes=False), args.repeat)
            rows.append((f"mesh {R}x{C} grid, no hole filling", t, None, ""))

        demo = Path(__file__).resolve().parents[2] / "shared" / "data" / "meshmonk" / "DemoFace_10K.obj"
        if demo.is_file():
            out = simulate_scan(demo, tmp / "demo", preset="frgc", noise=0.2, seed=1)
            scan = load_scan(out)
            t, tm = best(lambda: build_target(scan), args.repeat)
            r = tm.report
            rows.append(("mesh 480x640 DemoFace_10K (grid)", t, 0.25,
                         f"{r['samples_in']} samples -> {r['vertices']} v, {r['holes_filled']} holes"))

    print(f"load average {os.getloadavg()[0]:.1f} on {os.cpu_count()} cores; best of {args.repeat}; "
          "'ok' compares the CPU time (one thread) with the target")
    print(f"{'task':40s} {'wall':>9s} {'cpu':>9s} {'target':>7s}  ok   notes")
    for name, (t, c), target, note in rows:
        ok = "" if target is None else ("yes" if c <= target else "NO")
        tgt = "" if target is None else f"{target * 1000:.0f} ms"
        print(f"{name:40s} {t * 1000:6.1f} ms {c * 1000:6.1f} ms {tgt:>7s}  {ok:4s} {note}")


if __name__ == "__main__":
    main()
