"""Landmark-transfer accuracy on scans made by a scanner that is not ours (issue 16).

ICT identities scanned by :mod:`independent_scanner` (orthographic laser grid, shaded
reflectance, grazing, shadow and speckle dropouts, a random pose within ±12° yaw and ±5°
pitch), clicked at their true landmarks with 0.7 px jitter, adapted with six or 68 clicks;
errors over iBUG 18–68 against ICT's landmark vertices, in the scan frame, per region.

    python benchmarks/bench_independent.py --ict 8 [--methods rbf,similarity]

Needs ``../shared/data/ict``. Writes ``benchmarks/results/independent_scanner.md``.
"""

from __future__ import annotations

import argparse
import json
import sys
import tempfile
from pathlib import Path

import numpy as np

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE))

import bench_adapt_accuracy as B  # noqa: E402  (the ICT cases and their skin colours)
import common as C  # noqa: E402
import independent_scanner as S  # noqa: E402

REGIONS = {"brows": range(18, 28), "nose": range(28, 37), "eyes": range(37, 49), "mouth": range(49, 69)}
SIX = ["right_eye_outer", "right_eye_inner", "left_eye_inner", "left_eye_outer", "upper_lip_top", "hairline"]


def run_case(case, k: int, method: str, clicks: str, root: Path) -> dict:
    from adapt.pipeline import adapt_scan

    rng = np.random.default_rng(100 + k)
    pose = (float(rng.uniform(-12, 12)), float(rng.uniform(-5, 5)))
    names = SIX if clicks == "six" else SIX + [f"ibug{i:02d}" for i in range(1, 69)]
    scan_dir = root / f"{case.name}_{clicks}"
    if not scan_dir.exists():
        truth = S.scan(case.vertices, case.faces, case.colors, scan_dir, case.landmarks, names, pose=pose, seed=k)
        (scan_dir / "truth.json").write_text(json.dumps(truth))
    truth = json.loads((scan_dir / "truth.json").read_text())["points"]
    out = root / f"out_{case.name}_{clicks}_{method}"
    row = {"scan": case.name, "clicks": clicks, "method": method, "yaw": round(pose[0], 1)}
    try:
        adapt_scan(scan_dir, out, method=method, preview=False)
    except Exception as e:  # a failed scan is a row, not the end of the table
        return {**row, "error": f"{type(e).__name__}: {str(e)[:80]}"}
    pred = json.loads((out / "landmarks3d.json").read_text())["points"]
    err = C.landmark_errors(pred, truth, [f"ibug{i:02d}" for i in range(18, 69)])
    row["mean"] = float(np.mean(list(err.values())))
    for region, ids in REGIONS.items():
        row[region] = float(np.mean([err[f"ibug{i:02d}"] for i in ids if f"ibug{i:02d}" in err]))
    return row


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--ict", type=int, default=8, help="number of ICT identities")
    ap.add_argument("--methods", default="rbf,similarity", help="comma list of adaptation methods")
    ap.add_argument("--sets", default="six,68", help="comma list: six, 68")
    ap.add_argument("--out", default=str(HERE / "results" / "independent_scanner.md"))
    args = ap.parse_args(argv)
    data = C.require_shared()
    cases = B.ict_cases(args.ict, data)
    rows = []
    with tempfile.TemporaryDirectory(prefix="bench_indep_") as tmp:
        for k, case in enumerate(cases):
            for clicks in args.sets.split(","):
                for method in args.methods.split(","):
                    rows.append(run_case(case, k, method, clicks, Path(tmp)))
                    print(json.dumps(rows[-1]), flush=True)
    summary = []
    for clicks in args.sets.split(","):
        for method in args.methods.split(","):
            rs = [r for r in rows if r["clicks"] == clicks and r["method"] == method and "mean" in r]
            failed = sum(1 for r in rows if r["clicks"] == clicks and r["method"] == method and "error" in r)
            summary.append({"clicks": clicks, "method": method, "scans": len(rs), "failed": failed,
                            **{c: float(np.mean([r[c] for r in rs])) if rs else float("nan")
                               for c in ("mean", *REGIONS)},
                            "worst": max((r["mean"] for r in rs), default=float("nan"))})
    text = ("# Landmark transfer on scans of an independent scanner (issue 16)\n\n"
            f"`python benchmarks/bench_independent.py --ict {args.ict} --methods {args.methods} --sets {args.sets}`"
            " · orthographic laser grid 1 mm, shaded 2x reflectance, grazing > 65°, laser shadow, 0.4% speckle,"
            " pose ±12° yaw / ±5° pitch, clicks at the true landmarks with 0.7 px jitter. Errors (mm) over"
            " iBUG 18–68 against ICT's landmark vertices, in the scan frame.\n\n## Summary\n\n"
            + C.fmt_table(summary) + "\n\n## Per scan\n\n" + C.fmt_table(rows) + "\n")
    C.save_result(args.out, text)
    print(C.fmt_table(summary))
    return 0


if __name__ == "__main__":
    sys.exit(main())
