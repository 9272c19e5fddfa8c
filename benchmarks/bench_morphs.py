"""Morph-target + jaw evaluation speed (issue 6 target: >= 2,000 frames/s on one core).

A frame is what a glTF client computes: ``v = rest + Σ_k w_k · D_k`` over *all* the skin's
morph targets (per control, AU, ARKit), then linear-blend skinning of the jaw joint. Timed
three ways on one core: a dense float32 (K, 3N) matrix product, a scipy CSR product (most
muscle targets touch few vertices), and the clip recipe (only the per-control targets are
non-zero — per control, in-betweens, cross terms — so only those columns are used).

    python benchmarks/bench_morphs.py [--frames 2000]

Uses the default prototype head when ``prototype.load_default`` exists, else the test
stand-in head refined to ~10k vertices.
"""
import os

os.environ.setdefault("OMP_NUM_THREADS", "1")
os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")
os.environ.setdefault("MKL_NUM_THREADS", "1")

import argparse  # noqa: E402
import sys  # noqa: E402
import time  # noqa: E402
from pathlib import Path  # noqa: E402

import numpy as np  # noqa: E402
import scipy.sparse as sp  # noqa: E402

import prototype  # noqa: E402
from adapt.export import rig_targets  # noqa: E402
from adapt.head import Head  # noqa: E402
from prototype.muscles import rotation_matrix  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "tests"))
from standin_head import standin_head  # noqa: E402  (the tests' stand-in, from tests/)


def load_heads():
    """The default prototype (adapted heads share its topology) and a 10k-vertex stand-in."""
    out = []
    try:
        out.append((Head.from_prototype(prototype.load_default()), "default prototype"))
    except (ImportError, AttributeError, FileNotFoundError):
        pass
    out.append((standin_head(subdiv=5), "stand-in ellipsoid, subdivided (scaling check)"))
    return out


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--frames", type=int, default=2000)
    a = ap.parse_args()
    for head, label in load_heads():
        bench(head, label, a.frames)


def bench(head, label, frames):
    rx = rig_targets.rig_export(head)
    n, k = len(head.vertices), len(rx.names)
    D = rx.deltas.reshape(k, 3 * n).astype(np.float32)  # (K, 3N)
    Dt = np.ascontiguousarray(D.T)
    S = sp.csr_matrix(Dt)  # (3N, K)
    # the targets the clips drive: per control, in-betweens and lid x muscle cross terms
    ctrl = sorted(set(rx.control_targets.values()) | set(rx.inbetween_targets.values()) | set(rx.cross_targets))
    Dc = np.ascontiguousarray(Dt[:, ctrl])
    rest = head.vertices.reshape(-1).astype(np.float32)
    J = np.flatnonzero(rx.jaw_weights > 0)  # only jaw-weighted vertices need skinning
    jw = rx.jaw_weights[J].astype(np.float32)[:, None]
    piv = rx.pivots["jaw"].astype(np.float32)
    axis = np.array([1.0, 0, 0])
    rng = np.random.default_rng(0)
    W = rng.uniform(0, 1, (frames, k)).astype(np.float32)
    angles = rng.uniform(0, 0.35, frames)

    def skin(flat, theta):
        v = flat.reshape(-1, 3)
        R = rotation_matrix(axis, theta).astype(np.float32)
        vj = v[J]
        v[J] = vj + jw * ((vj - piv) @ R.T + piv - vj)  # linear-blend skinning, 2 joints
        return v

    rows = []
    for name, fn in (
        ("dense (K,3N) product, all targets", lambda i: rest + Dt @ W[i]),
        ("sparse CSR product, all targets", lambda i: rest + S @ W[i]),
        ("clip targets only (dense)", lambda i: rest + Dc @ W[i, :len(ctrl)]),
    ):
        fn(0)
        t = time.perf_counter()
        for i in range(frames):
            skin(fn(i), angles[i])
        dt = time.perf_counter() - t
        rows.append((name, frames / dt, 1e3 * dt / frames))
    nnz = S.nnz / (3 * n * k)
    print(f"head: {label}; {n} skin vertices ({len(J)} jaw-weighted); {k} morph targets ({len(ctrl)} driven by clips); "
          f"non-zero fraction {nnz:.3f}; {frames} frames, one core (OMP_NUM_THREADS=1)")
    print(f"{'method':40s} {'frames/s':>10s} {'ms/frame':>9s}")
    for name, fps, ms in rows:
        print(f"{name:40s} {fps:10.0f} {ms:9.3f}")
    print(f"target: >= 2000 frames/s -> {'met' if max(r[1] for r in rows[:2]) >= 2000 else 'NOT met'} "
          f"(best all-target method)\n")


if __name__ == "__main__":
    main()
