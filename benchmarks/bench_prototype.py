"""Prototype head: build time, load time, counts, symmetry, Farkas proportions (prints a table).

    python benchmarks/bench_prototype.py [--no-build]
"""

from __future__ import annotations

import argparse
import tempfile
import time
from pathlib import Path

import numpy as np

FARKAS = {"ex-ex": ("ibug37", "ibug46", 90.0), "en-en": ("ibug40", "ibug43", 33.0),
          "ch-ch": ("ibug49", "ibug55", 52.0), "n-sn": ("ibug28", "ibug34", 52.0),
          "n-gn": ("ibug28", "ibug09", 118.0), "al-al": ("alare_R", "alare_L", 34.0)}


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--no-build", action="store_true", help="skip the (slow) rebuild timing")
    args = ap.parse_args()
    import prototype
    from prototype.model import load
    from scipy.spatial import cKDTree

    rows = []
    if not args.no_build:
        from prototype.build import build_prototype
        from prototype.model import save

        t = time.perf_counter()
        proto, tex, info = build_prototype(with_rig=True)
        rows.append(("build (geometry + texture + rig)", f"{time.perf_counter() - t:.2f} s"))
        with tempfile.TemporaryDirectory() as d:
            t = time.perf_counter()
            save(proto, Path(d) / "p", extra_textures=tex, build_info=info)
            rows.append(("save", f"{(time.perf_counter() - t) * 1e3:.0f} ms"))
    load(prototype.DEFAULT_ASSETS)               # warm imports and the file cache
    times = []
    for _ in range(5):
        t = time.perf_counter()
        p = load(prototype.DEFAULT_ASSETS)
        times.append(time.perf_counter() - t)
    rows.append(("load(default) incl. rig + textures, best of 5", f"{min(times) * 1e3:.1f} ms"))
    t = time.perf_counter()
    p = load(prototype.DEFAULT_ASSETS, with_rig=False, with_textures=False)
    rows.append(("load(default) geometry only", f"{(time.perf_counter() - t) * 1e3:.1f} ms"))
    t = time.perf_counter()
    prototype.load_default()
    prototype.load_default()
    rows.append(("load_default() first + cached call", f"{(time.perf_counter() - t) * 1e3:.1f} ms"))
    rows.append(("skin vertices / triangles", f"{len(p.vertices)} / {len(p.faces)}"))
    V = p.vertices
    d, _ = cKDTree(V).query(V * [-1, 1, 1])
    rows.append(("mirror symmetry, max |v - mirror(v)|", f"{d.max():.2e} mm"))
    L = p.landmarks()
    for k, (a, b, norm) in FARKAS.items():
        dist = float(np.linalg.norm(L[a] - L[b]))
        rows.append((f"{k} (Farkas {norm:g})", f"{dist:.1f} mm ({(dist / norm - 1) * 100:+.1f} %)"))
    size = sum(f.stat().st_size for f in prototype.DEFAULT_ASSETS.iterdir())
    rows.append(("committed assets", f"{size / 1024:.0f} KiB"))
    w = max(len(r[0]) for r in rows)
    print(f"{'measure'.ljust(w)}  value")
    for a, b in rows:
        print(f"{a.ljust(w)}  {b}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
