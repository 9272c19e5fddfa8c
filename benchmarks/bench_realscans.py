"""Landmark transfer on the real scans, against ground truth we annotated ourselves (issue 16).

The three real meshes of ``../shared/data`` (Lee Perry-Smith's head, VTK's Fran face patch,
MeshMonk's DemoFace; :mod:`realscans`), each made into scan folders twice:

* ``independent``: :mod:`independent_scanner` (orthographic laser grid, shaded reflectance from
  the scan's own texture, grazing/shadow/speckle dropouts, a small fixed pose), not our code;
* ``simulate``: ``headfit simulate``'s ``vivid700`` preset (pinhole camera, its own dropouts).

The clicks are the ground truth's own points projected into the reflectance (0.7 px jitter for
the independent scanner, none for the simulator): ``six`` (the paper's six: iBUG 37, 40, 43, 46,
52 and the trichion where the truth has one; otherwise the hairline is estimated), ``68`` (the six
plus iBUG 1–68), ``ibug`` (an iBUG-68 file alone: the required points come from its 37/40/43/46/52,
the hairline is estimated), ``none`` (the detector's suggestions, ``--auto-landmarks``) and
``six+auto`` (the six clicks with the detector supplying the rest: ``--auto-landmarks`` with the
six in ``landmarks.json``, clicks winning, the detector's points warped onto them). Every
configuration adapts the same prototype to the same F* from the same lifted points. The peers,
on the six-click rows, register the same prototype skin onto the same F* after the same landmark
similarity (:func:`bench_adapt_accuracy.peer_init`): MeshMonk (rigid + pyramid,
:func:`common.meshmonk_fit`) and trimesh's ``nricp_amberg`` (:func:`common.nricp_fit`, the six
clicks as its landmark term); their landmarks are read off the registered skin. ``cpu s``: CPU
seconds of each fit (``time.process_time``: every thread of the process, the landmarks' lifting
left out). Errors: adapted landmark vs. truth, scan frame, mm;
``mean`` over iBUG 18–68 (the issue's measure), regions brows 18–27, nose 28–36, eyes 37–48,
mouth 49–68, jaw 1–17 (where the truth has them).

    python benchmarks/bench_realscans.py [--scans leeperrysmith,fran,demoface]
        [--configs default,no-dense,no-relief,similarity] [--peers MeshMonk,nricp_amberg]
        [--previews DIR] [--out FILE]

Needs ``../shared/data``. Writes ``benchmarks/results/realscans.md``; ``--previews DIR`` also
writes reflectance | adapted-head sheets there (not into the repository: they carry the scans'
textures).
"""

from __future__ import annotations

import argparse
import json
import shutil
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE))

import bench_adapt_accuracy as B  # noqa: E402  (ingest, MeshMonk's run)
import common as C  # noqa: E402
import independent_scanner as S  # noqa: E402
import realscans as R  # noqa: E402

REGIONS = {"brows": range(18, 28), "nose": range(28, 37), "eyes": range(37, 49),
           "mouth": range(49, 69), "jaw": range(1, 18)}
SIX = ["right_eye_outer", "right_eye_inner", "left_eye_inner", "left_eye_outer", "upper_lip_top", "hairline"]
IBUG_OF = {"right_eye_outer": "ibug37", "right_eye_inner": "ibug40", "left_eye_inner": "ibug43",
           "left_eye_outer": "ibug46", "upper_lip_top": "ibug52", "hairline": "trichion"}
#: adapt_target keyword sets compared (the default is the pipeline as shipped)
CONFIGS = {"default": {}, "no-dense": {"dense": False}, "no-relief": {"profile": False},
           "similarity": {"method": "similarity"}}
#: (yaw, pitch) of each scan in the independent scanner: a little turned, as people sit
POSES = {"leeperrysmith": (8.0, 3.0), "fran": (-5.0, -2.0), "demoface": (6.0, 2.0)}
#: the peers run on the six clicks: (target, points, proto) -> bench_adapt_accuracy.Fit
PEERS = {"MeshMonk": lambda target, points, proto: B.run_meshmonk(target, points, proto),
         "nricp_amberg": lambda target, points, proto: B.run_nricp(target, points, proto, SIX)}


def truth_of(scan: R.RealScan) -> dict:
    """The ground truth under the pipeline's names: iBUG points, the six, the trichion as hairline."""
    t = {k: np.asarray(v, float) for k, v in scan.landmarks.items() if k.startswith("ibug")}
    t.update({n: np.asarray(scan.landmarks[i], float) for n, i in IBUG_OF.items() if i in scan.landmarks})
    return t


def make_independent(scan: R.RealScan, folder: Path) -> dict:
    """An independent-scanner scan folder with every truth point clicked; returns the truth (scan frame)."""
    truth = truth_of(scan)
    names = [n for n in SIX + [f"ibug{i:02d}" for i in range(1, 69)] if n in truth]
    got = S.scan(scan.vertices, scan.faces, scan.colors, folder, truth, names, pose=POSES[scan.name],
                 uv=scan.uv, texture=scan.texture)
    return {k: np.asarray(v, float) for k, v in got["points"].items()}


def make_simulated(scan: R.RealScan, folder: Path) -> dict:
    """A ``headfit simulate`` scan folder (vivid700) clicking every truth point; returns the truth."""
    from adapt.scan.simulate import simulate_scan

    truth = truth_of(scan)
    uv = None if scan.uv is None else np.c_[scan.uv[:, 0], 1.0 - scan.uv[:, 1]]  # OBJ convention there
    simulate_scan(scan.vertices, scan.faces, folder, uv=uv, texture=scan.texture,
                  colors=None if scan.texture is not None else scan.colors,
                  landmarks={k: v.tolist() for k, v in truth.items()}, preset="vivid700", seed=1)
    gt = json.loads((folder / "gt.json").read_text())
    return {k: np.asarray(v, float) for k, v in (gt.get("landmarks") or gt.get("points")).items()}


def click_files(folder: Path) -> dict:
    """Split the folder's clicks into ``six.json`` and ``68.json`` beside it; the folder itself
    is left without a landmarks.json, so ``none`` sees the detector alone."""
    lm = json.loads((folder / "landmarks.json").read_text())
    pts = lm["points"]
    out = {}
    for name, keep in (("six", SIX), ("68", SIX + [f"ibug{i:02d}" for i in range(1, 69)]),
                       ("ibug", [f"ibug{i:02d}" for i in range(1, 69)])):
        f = folder.parent / f"{folder.name}_{name}.json"
        f.write_text(json.dumps({**lm, "points": {k: v for k, v in pts.items() if k in keep}}))
        out[name] = f
    (folder / "landmarks.json").unlink()
    return out


def errors(pred: dict, truth: dict) -> dict:
    """Mean error (mm) over iBUG 18–68 and per region, where both have the point."""
    err = C.landmark_errors(pred, truth, [f"ibug{i:02d}" for i in range(1, 69)])
    row = {"mean": float(np.mean([e for n, e in err.items() if int(n[4:]) >= 18]))}
    for region, ids in REGIONS.items():
        vals = [err[f"ibug{i:02d}"] for i in ids if f"ibug{i:02d}" in err]
        row[region] = float(np.mean(vals)) if vals else float("nan")
    return row


def points_for(folder: Path, target, clicks: str, files: dict, warnings: list):
    from adapt.pipeline import read_points
    from adapt.scan.folder import load_scan

    scan = load_scan(folder)
    if clicks == "none":
        pts, _ = read_points(scan, target, auto_landmarks=True, warnings=warnings)
    elif clicks == "six+auto":  # the six clicks and the detector (--auto-landmarks with a landmarks.json)
        pts, _ = read_points(scan, target, landmarks_file=files["six"], auto_landmarks=True, warnings=warnings)
    else:
        pts, _ = read_points(scan, target, landmarks_file=files[clicks], warnings=warnings)
    return pts


def run_headfit(target, points, proto, kw):
    """``(landmarks in the scan frame, {"flipped": n, "dense": used, "cpu s": seconds})``."""
    from adapt.pipeline import adapt_target

    t0 = time.process_time()
    head = adapt_target(target, points, proto, texture=False, **kw)
    cpu = time.process_time() - t0
    inv = np.linalg.inv(np.asarray(head.scan_to_head, float))
    counts = head.report["counts"]
    used = "refine" in counts and counts["refine"].get("used", True)
    return ({k: C.apply(inv, np.asarray(p, float)[None])[0] for k, p in head.landmarks.items()},
            {"flipped": int(counts.get("flipped", 0)), "dense": "yes" if used else "no", "cpu s": cpu})


def run_peer(name, target, points, proto) -> dict:
    """A peer's landmarks (scan frame) and its CPU seconds, its landmark similarity included."""
    t0 = time.process_time()
    fit = PEERS[name](target, points, proto)
    return {"landmarks": fit.landmarks, "cpu s": time.process_time() - t0}


def run_case(scan: R.RealScan, scanner: str, root: Path, configs, proto, previews, peers=tuple(PEERS)) -> list:
    from adapt.scan.folder import load_scan
    from adapt.scan.meshing import build_target

    folder = root / f"{scan.name}_{scanner}"
    try:
        truth = (make_independent if scanner == "independent" else make_simulated)(scan, folder)
        files = click_files(folder)
        target = build_target(load_scan(folder))
    except Exception as e:  # a scan that cannot be made or meshed is a row too
        return [{"scan": scan.name, "scanner": scanner, "clicks": "-", "config": "(scan)",
                 "error": f"{type(e).__name__}: {str(e)[:90]}"}]
    rows = []
    for clicks in ("six", "six+auto", "68", "ibug", "none"):
        warnings = []
        base = {"scan": scan.name, "scanner": scanner, "clicks": clicks}
        try:
            points = points_for(folder, target, clicks, files, warnings)
        except Exception as e:  # a scan the detector misses is a row, not the end of the table
            rows.append({**base, "config": "(landmarks)", "error": f"{type(e).__name__}: {str(e)[:90]}"})
            continue
        for name in configs:
            try:
                pred, extra = run_headfit(target, points, proto, CONFIGS[name])
                rows.append({**base, "config": name, **errors(pred, truth), **extra})
            except Exception as e:
                rows.append({**base, "config": name, "error": f"{type(e).__name__}: {str(e)[:90]}"})
            print(json.dumps(rows[-1]), flush=True)
        for peer in peers if clicks == "six" else ():
            try:
                got = run_peer(peer, target, points, proto)
                rows.append({**base, "config": peer, **errors(got["landmarks"], truth), "cpu s": got["cpu s"]})
            except Exception as e:
                rows.append({**base, "config": peer, "error": f"{type(e).__name__}: {str(e)[:90]}"})
            print(json.dumps(rows[-1]), flush=True)
    if previews:
        write_preview(folder, files["six"], Path(previews) / f"{scan.name}_{scanner}.png", root)
    return rows


def write_preview(folder: Path, clicks: Path, out: Path, root: Path) -> None:
    """reflectance | the default adaptation's preview, side by side (six clicks)."""
    import cv2

    from adapt.pipeline import adapt_scan

    done = root / f"{folder.name}_preview"
    adapt_scan(folder, done, landmarks_file=clicks, preview=True)
    refl = cv2.imread(str(next(folder.glob("reflectance.*"))))
    prev = cv2.imread(str(done / "preview.png"))
    h = prev.shape[0]
    refl = cv2.resize(refl, (int(refl.shape[1] * h / refl.shape[0]), h))
    out.parent.mkdir(parents=True, exist_ok=True)
    cv2.imwrite(str(out), np.hstack([refl, prev]))


def summarise(rows) -> list:
    out = []
    keys = []
    for r in rows:
        k = (r["clicks"], r["config"])
        if k not in keys:
            keys.append(k)
    for clicks, config in keys:
        rs = [r for r in rows if (r["clicks"], r["config"]) == (clicks, config)]
        ok = [r for r in rs if "mean" in r]
        out.append({"clicks": clicks, "config": config, "scans": len(ok), "failed": len(rs) - len(ok),
                    **{c: float(np.nanmean([r[c] for r in ok])) if ok else float("nan")
                       for c in ("mean", *REGIONS)},
                    "worst": max((r["mean"] for r in ok), default=float("nan")),
                    "flipped": sum(r.get("flipped", 0) for r in ok),
                    "dense used": f"{sum(r.get('dense') == 'yes' for r in ok)}/{len(ok)}" if ok and "dense" in ok[0] else "–",
                    "cpu s": float(np.mean([r["cpu s"] for r in ok])) if ok else float("nan")})
    return out


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--scans", default=",".join(R.NAMES))
    ap.add_argument("--scanners", default="independent,simulate")
    ap.add_argument("--configs", default=",".join(CONFIGS))
    ap.add_argument("--peers", default=",".join(PEERS),
                    help="peers run on the six clicks (comma-separated; empty for none)")
    ap.add_argument("--previews", default=None, help="folder for reflectance | head sheets (outside the repo)")
    ap.add_argument("--out", default=str(HERE / "results" / "realscans.md"))
    args = ap.parse_args(argv)
    unknown = [p for p in args.peers.split(",") if p and p not in PEERS]
    if unknown:
        ap.error(f"unknown peer {unknown[0]!r}; known: {', '.join(PEERS)}")
    data = C.require_shared()
    from adapt.pipeline import load_prototype

    proto = load_prototype()
    rows = []
    with tempfile.TemporaryDirectory(prefix="bench_real_") as tmp:
        for name in args.scans.split(","):
            scan = R.load(name, data)
            for scanner in args.scanners.split(","):
                rows += run_case(scan, scanner, Path(tmp), args.configs.split(","), proto, args.previews,
                                 [p for p in args.peers.split(",") if p])
    from landmarks import auto

    auto.close()  # MediaPipe's own clean-up at interpreter exit prints a traceback
    summary = summarise(rows)
    cmd = "python benchmarks/bench_realscans.py " + " ".join(argv if argv is not None else sys.argv[1:])
    text = ("# Landmark transfer on real scans, against our own ground truth (issue 16)\n\n"
            f"`{cmd.strip()}` · truth: `benchmarks/data/realscan_landmarks/` (how made and how sure: its README)."
            " Errors in mm, scan frame; `mean` over iBUG 18–68, `jaw` 1–17 where annotated. Configs: `default` the"
            " pipeline as shipped; `no-dense` without the dense refinement; `no-relief` without the midline"
            " relief points; `similarity` the similarity method; the peers from the same six clicks, after the"
            " same landmark similarity: MeshMonk rigid + pyramid, trimesh's `nricp_amberg` with the six as its"
            " landmark term. `cpu s`: CPU seconds per fit (`time.process_time`). `flipped`: turned-over skin"
            " triangles of the adapted heads (summed); `dense used`: heads whose"
            " dense refinement was kept (it is dropped when its fit has folds the plain fit has not).\n\n"
            "## Summary (mean over scans and scanners)\n\n" + C.fmt_table(summary)
            + "\n\n## Per scan\n\n" + C.fmt_table(rows) + "\n")
    C.save_result(args.out, text)
    print(C.fmt_table(summary))
    return 0


if __name__ == "__main__":
    sys.exit(main())
