"""CPU time of the glTF writer (``adapt.export.gltf.build_glb``) per adapted head, on one core.

Adapts the default prototype to ``--heads`` simulated scans of the project's synthetic face
(each turned a little more, another noise seed), then times ``build_glb`` of each head in one
warm process: the first call (imports, per-prototype caches) is reported apart, the figure is
the mean CPU time of the calls after it (``--rounds`` passes over the heads). ``--profile``
prints a cProfile of the warm calls; ``--save DIR`` writes the GLBs and ``--compare DIR``
compares them with GLBs saved before (say, by another version of the writer): bytes, then the
JSON apart from buffer views and offsets, then every accessor's decoded data (largest
difference relative to the data's scale, sparse indices exactly).

Usage::

    python benchmarks/bench_glb.py [--heads 3] [--rounds 3] [--profile] [--save DIR] [--compare DIR]
"""

from __future__ import annotations

import argparse
import copy
import cProfile
import pstats
import sys
import tempfile
import time
from pathlib import Path

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE))
from bench_adapt_speed import pin  # noqa: E402  (one core, one BLAS thread)


def make_heads(count: int):
    """``count`` heads adapted from simulated scans of the synthetic face (different poses/seeds)."""
    # lazy: after pin() in main, so that numpy's BLAS starts with one thread
    import prototype
    from adapt import testdata
    from adapt.scan.meshing import build_target
    from adapt.pipeline import adapt_target, read_points
    from adapt.scan.folder import load_scan
    from adapt.scan.simulate import simulate_scan

    proto = prototype.load_default()
    fm = testdata.face_mesh()
    heads = []
    with tempfile.TemporaryDirectory(prefix="bench_glb_") as tmp:
        for i in range(count):
            d = Path(tmp) / f"scan{i}"
            simulate_scan(fm.vertices, fm.faces, d, uv=fm.uv, texture=fm.texture, landmarks=fm.landmarks,
                          preset="vivid700", pose=(6 + 3 * i, 3, 0), seed=i)
            scan = load_scan(d)
            target = build_target(scan)
            pts, _ = read_points(scan, target, None, False, [])
            heads.append(adapt_target(target, pts, proto))
    return heads


def _strip(g):
    """The glTF JSON without what depends on the binary layout (views, offsets, lengths)."""
    g = copy.deepcopy(g)
    g.pop("bufferViews", None)
    g.pop("buffers", None)
    for a in g.get("accessors", []):
        a.pop("bufferView", None)
        a.pop("byteOffset", None)
        sp = a.get("sparse")
        if sp:
            for part in ("indices", "values"):
                sp[part].pop("bufferView", None)
                sp[part].pop("byteOffset", None)
    for im in g.get("images", []):
        im.pop("bufferView", None)
    return g


def compare_glb(a: bytes, b: bytes) -> dict:
    """How two GLBs differ: ``identical`` bytes, ``json_equal`` (layout aside), the largest
    accessor difference relative to its data's scale, sparse indices and images equal."""
    import numpy as np  # lazy: after pin() in main (one BLAS thread)

    from adapt.export import glb_read  # lazy: after pin() in main

    ga, ba = glb_read.parse_glb(a)
    gb, bb = glb_read.parse_glb(b)
    out = {"identical": a == b, "json_equal": _strip(ga) == _strip(gb), "worst_rel": 0.0,
           "sparse_indices_equal": True, "images_equal": True}
    if len(ga["accessors"]) != len(gb["accessors"]):
        out["json_equal"] = False
        return out
    for i, (xa, xb) in enumerate(zip(ga["accessors"], gb["accessors"])):
        da, db = glb_read.read_accessor(ga, ba, i), glb_read.read_accessor(gb, bb, i)
        scale = max(float(np.abs(da).max(initial=0.0)), 1e-30)
        out["worst_rel"] = max(out["worst_rel"], float(np.abs(da.astype(float) - db).max(initial=0.0)) / scale)
        sa, sb = xa.get("sparse"), xb.get("sparse")
        if sa or sb:
            def idx(g, bin_, sp):
                bv = g["bufferViews"][sp["indices"]["bufferView"]]
                return bytes(bin_[bv.get("byteOffset", 0):][:bv["byteLength"]])
            out["sparse_indices_equal"] &= bool(sa and sb) and idx(ga, ba, sa) == idx(gb, bb, sb)
    for ia, ib in zip(ga.get("images", []), gb.get("images", [])):
        va, vb = ga["bufferViews"][ia["bufferView"]], gb["bufferViews"][ib["bufferView"]]
        out["images_equal"] &= (ba[va.get("byteOffset", 0):][:va["byteLength"]]
                                == bb[vb.get("byteOffset", 0):][:vb["byteLength"]])
    return out


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--heads", type=int, default=3)
    ap.add_argument("--rounds", type=int, default=3)
    ap.add_argument("--profile", action="store_true")
    ap.add_argument("--save", type=Path, default=None)
    ap.add_argument("--compare", type=Path, default=None)
    args = ap.parse_args(argv)
    pin()
    from adapt.export import gltf  # lazy: after pin(), so that numpy's BLAS starts with one thread

    heads = make_heads(args.heads)
    for h in heads:
        h.bound_rig()  # the binding belongs to adaptation, not to the writer
    c = time.process_time()
    first = gltf.build_glb(heads[0])
    t_first = time.process_time() - c
    if args.save:
        args.save.mkdir(parents=True, exist_ok=True)
        for i, h in enumerate(heads):
            (args.save / f"head{i}.glb").write_bytes(first if i == 0 else gltf.build_glb(h))
    if args.compare:
        print("| head | identical bytes | JSON equal | worst accessor diff / scale | sparse indices | images |")
        print("|---|---|---|---|---|---|")
        for i, h in enumerate(heads):
            r = compare_glb((args.compare / f"head{i}.glb").read_bytes(), first if i == 0 else gltf.build_glb(h))
            print(f"| {i} | {r['identical']} | {r['json_equal']} | {r['worst_rel']:.2e} | "
                  f"{r['sparse_indices_equal']} | {r['images_equal']} |")
    prof = None
    if args.profile:
        prof = cProfile.Profile()
    cpus = []
    for _ in range(args.rounds):
        for h in heads:
            if prof:
                prof.enable()
            c = time.process_time()
            gltf.build_glb(h)
            cpus.append(time.process_time() - c)
            if prof:
                prof.disable()
    print("| heads | first call CPU s | warm CPU s per head (mean) | min | max | bytes |")
    print("|---|---|---|---|---|---|")
    print(f"| {len(heads)} | {t_first:.3f} | {sum(cpus) / len(cpus):.4f} | {min(cpus):.4f} | "
          f"{max(cpus):.4f} | {len(first)} |")
    if prof:
        st = pstats.Stats(prof)
        st.sort_stats("cumulative").print_stats(45)
        st.sort_stats("tottime").print_stats(30)


if __name__ == "__main__":
    main()
