"""One rig frame with every muscle, the jaw and the lids active: time per frame on one core.

Uses the default prototype when it is built, else a stand-in of similar size (an ellipsoid
head with ~5k vertices and the canonical landmarks from tests/test_rig.py), and the ICT head
(11,248 skin vertices) when ../shared is present. Target (issue 2): < 0.5 ms on the default.

    python benchmarks/bench_muscles.py
"""

from __future__ import annotations

import json
import os
import sys
import time
from pathlib import Path

os.environ.setdefault("OMP_NUM_THREADS", "1")
os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")
ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "tests"))
sys.path.insert(0, str(ROOT / "benchmarks"))

import numpy as np  # noqa: E402


def heads():
    out = []
    try:
        from prototype import load_default
        from prototype.byo import landmark_positions
        from prototype.rig_placement import rig_from_landmarks

        p = load_default()
        rig = p.rig or rig_from_landmarks(p.vertices, p.faces, landmark_positions(p), p.masks)
        out.append(("default prototype", p.vertices, p.faces, rig))
    except Exception as e:  # noqa: BLE001 - report and fall back
        print(f"(default prototype not available: {type(e).__name__}: {e})")
    from test_rig import synthetic_face

    from prototype.rig_placement import rig_from_landmarks

    v, f, lm = synthetic_face(5)
    out.append((f"stand-in ellipsoid ({len(v)} v)", v, f, rig_from_landmarks(v, f, lm)))
    ict = ROOT.parent / "shared" / "data" / "ict"
    if (ict / "generic_neutral_mesh.obj").exists():
        from prototype.byo import load_byo

        spec = {"format": "headfit-byo-prototype", "version": 1, "mesh": str(ict / "generic_neutral_mesh.obj"),
                "units": "cm", "keep_vertices": 11248,
                "landmark_vertices": json.loads((ict / "vertex_indices.json").read_text())["idx_to_landmark_verts"]}
        tmp = Path("/tmp/bench_muscles_ict.json")
        tmp.write_text(json.dumps(spec))
        p = load_byo(tmp)
        out.append(("ICT head", p.vertices, p.faces, p.rig))
    return out


def timeit(fn, reps=200):
    fn()
    best = []
    for _ in range(5):
        t = time.perf_counter()
        for _ in range(reps):
            fn()
        best.append((time.perf_counter() - t) / reps)
    return min(best) * 1e3


def main():
    rows = []
    for name, v, f, rig in heads():
        b = rig.bind(v, f)
        w = {m.name: 0.5 for m in rig.muscles}
        w["jaw_open"] = 0.4
        w_lids = dict(w, blink_L=0.5, blink_R=0.5)
        nnz = sum(len(b.fields[m.name][0]) for m in rig.muscles)
        t_bind = timeit(lambda: rig.bind(v, f), reps=3)
        rows.append((name, len(v), len(rig.muscles), nnz,
                     timeit(lambda: b.deform(w)), timeit(lambda: b.deform(w_lids)),
                     timeit(lambda: b.deform(w, lod=2)), timeit(lambda: b.deform_direct(w), reps=20), t_bind))
    hdr = ("head", "vertices", "muscles", "influenced", "frame ms", "+lids ms", "LoD2 ms", "direct ms", "bind ms")
    print("| " + " | ".join(hdr) + " |")
    print("|" + "---|" * len(hdr))
    for r in rows:
        print(f"| {r[0]} | {r[1]} | {r[2]} | {r[3]} | {r[4]:.3f} | {r[5]:.3f} | {r[6]:.3f} | {r[7]:.2f} | {r[8]:.0f} |")
    print("\nframe = all muscles at 0.5 + jaw 0.4 from the precomputed influence lists (sparse product +"
          " jaw rotation); direct = Waters' equations re-evaluated over the influence lists each frame.")


def ict_agreement():
    """Rig AU fields on the ICT head vs the toolkit's own AU shapes (same vertices, no fitting)."""
    try:
        import common as C

        m = C.load_ict()
    except Exception as e:  # noqa: BLE001 - shared data absent
        print(f"(ICT comparison skipped: {e})")
        return
    from prototype.facs import ACTION_UNITS, controls_for
    from prototype.rig_placement import rig_from_landmarks

    v, f = m.neutral, m.faces
    rig = rig_from_landmarks(v, f, m.landmarks(v))
    b = rig.bind(v, f)
    print("\nRig (placed from the 68 landmarks) vs ICT-FaceKit AU shapes on the ICT neutral head")
    print("| AU | cos_w | cos_global | ratio | rig max mm | ICT max mm |")
    print("|---|---|---|---|---|---|")
    for au, names in C.ICT_FACS.items():
        if au not in ACTION_UNITS:
            continue
        a = b.deform(controls_for({au: 1.0}, rig.controls)) - v
        t = m.au_shape(names)
        na, nt = np.linalg.norm(a, axis=1), np.linalg.norm(t, axis=1)
        w = na + nt
        cos = (a * t).sum(1) / np.maximum(na * nt, 1e-12)
        cw = float((w * cos).sum() / w.sum())
        cg = float((a * t).sum() / np.sqrt((a * a).sum() * (t * t).sum()))
        print(f"| {au} | {cw:.2f} | {cg:.2f} | {na.sum() / nt.sum():.2f} | {na.max():.1f} | {nt.max():.1f} |")
    print("cos_w: magnitude-weighted per-vertex cosine (as benchmarks/bench_ict_expressions.py); "
          "ratio: total rig motion / total ICT motion.")


if __name__ == "__main__":
    main()
    ict_agreement()
