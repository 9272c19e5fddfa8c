"""Accuracy of adaptation, side by side with MeshMonk and trimesh's nricp_amberg (issue 5).

For every case a *scan* is made with the project's simulator from third-party heads whose
landmarks are known (ICT-FaceKit identities: 68 iBUG vertices; MeshMonk SIMPOP faces: 7
semantic vertices; DemoFace_10K, a real decimated scan: robustness only). The scan is ingested
like any other (``load_scan`` → ``build_target`` → ``lift_landmarks`` on the simulator's 2D
clicks), then the **same prototype skin** is registered onto the same target F* by

* headfit, each ``--method`` (``adapt.pipeline.adapt_target``);
* MeshMonk rigid + ``pyramid_register``;
* ``trimesh.registration.nricp_amberg`` (with the clicked landmarks as its landmark term),

where the peers start from the same landmark initialisation (``adapt.fit.global_align.align`` with
``method="similarity"``: the robust similarity from the same lifted landmarks), so only the
correspondence method differs.

Metrics per scan and method: landmark-transfer error (adapted prototype landmark vs. the
ground-truth landmark of the scanned head, scan frame, mm) over every iBUG point the source
defines (ICT: mean over 18–68 reported, 1–17 jawline separately), the surface residual of the
fitted vertices (distance to F*, and to the noiseless source surface), and mesh validity
(flipped / degenerate triangles, self-intersections).

Usage::

    python benchmarks/bench_adapt_accuracy.py [--ict 5] [--simpop 3] [--no-demoface]
        [--no-peers] [--methods paper,similarity,rbf] [--quick]

Writes ``benchmarks/results/adapt_accuracy.md``.
"""

from __future__ import annotations

import argparse
import datetime
import json
import os
import sys
import tempfile
import time
import traceback
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))

import common as C  # noqa: E402

ICT_HAIRLINE_VERTEX = 976   # midline forehead vertex one nasion–subnasale length above the
#                             nasion (facial thirds); ICT defines no hairline, we chose it by
#                             rendering (benchmarks/README.md)

INNER = [f"ibug{i:02d}" for i in range(18, 69)]
GROUPS = {"brows": (18, 27), "nose": (28, 36), "eyes": (37, 48), "mouth": (49, 68)}
JAW = [f"ibug{i:02d}" for i in range(1, 18)]


@dataclass
class Case:
    name: str
    source: str                    # "ict" | "simpop" | "demoface"
    vertices: np.ndarray           # source surface (its own frame, mm)
    faces: np.ndarray
    landmarks: dict                # name -> 3D in the source frame (ground truth)
    sets: dict                     # label -> landmark names given to the adaptation
    eval_names: list               # names whose transfer error is measured
    colors: np.ndarray | None = None
    meta: dict = field(default_factory=dict)


# ------------------------------------------------------------------------------------ cases


def skin_colors(vertices, seed=0):
    """A plausible, smoothly varying skin albedo per vertex (the scans need a reflectance)."""
    rng = np.random.default_rng(seed)
    base = np.array([0.80, 0.62, 0.52]) * rng.uniform(0.85, 1.1)
    v = np.asarray(vertices, float)
    wob = 0.04 * np.sin(v @ rng.normal(0, 0.05, 3))[:, None]
    return np.clip(base + wob, 0, 1)


NECK_BELOW_CHIN = 40.0   # mm of neck kept below the chin: a head scan, not a bust


def ict_head(ict, seed):
    """ICT identity ``seed`` cropped to the head (shoulders off, so the scanner frames the
    head as an operator would); returns (vertices, faces, ICT vertex index, landmarks)."""
    v = ict.identity(seed=1000 + seed)
    lm = ict.landmarks(v)
    keep = ict.neutral[:, 1] >= ict.neutral[ict.landmark_idx[8], 1] - NECK_BELOW_CHIN
    cv, cf, index = C.crop_mesh(v, ict.faces, keep)
    lm.update({"right_eye_outer": lm["ibug37"], "right_eye_inner": lm["ibug40"],
               "left_eye_inner": lm["ibug43"], "left_eye_outer": lm["ibug46"],
               "upper_lip_top": lm["ibug52"], "hairline": v[ICT_HAIRLINE_VERTEX]})
    return cv, cf, index, lm


def ict_cases(n, data, ict=None):
    ict = ict or C.load_ict(data, expressions=False)
    cases = []
    six = ["right_eye_outer", "right_eye_inner", "left_eye_inner", "left_eye_outer",
           "upper_lip_top", "hairline"]
    for k in range(n):
        v, f, index, lm = ict_head(ict, k)
        ibug = [f"ibug{i:02d}" for i in range(1, 69)]
        cases.append(Case(f"ict_id{k}", "ict", v, f, lm, {"six": six, "68": six + ibug}, ibug,
                          skin_colors(v, k), meta={"ict_index": index}))
    return cases


def simpop_cases(n, data, mm=None):
    mm = mm or C.load_meshmonk(data, n_simpop=n, demoface=False)
    cases = []
    for name, m in list(mm.simpop.items())[:n]:
        lm = {k: m.vertices[i] for k, i in mm.ibug.items()}
        sem = mm.landmarks
        lm.update({"upper_lip_top": m.vertices[sem["upper_lip_top"]],
                   "right_eye_inner": m.vertices[sem["right_eye_inner"]],
                   "left_eye_inner": m.vertices[sem["left_eye_inner"]]})
        seven = sorted(mm.ibug) + ["upper_lip_top", "right_eye_inner", "left_eye_inner"]
        cases.append(Case(name, "simpop", m.vertices, m.faces, lm, {"seven": seven},
                          sorted(mm.ibug), skin_colors(m.vertices, 7)))
    return cases


def demoface_case(data, mm=None):
    """DemoFace_10K has no landmarks: we transfer the template's 7 by MeshMonk registration
    (robustness figures only; every method gets the same ones)."""
    mm = mm or C.load_meshmonk(data, n_simpop=0)
    T, D = mm.template, mm.demoface
    fit, _ = C.meshmonk_fit(T.vertices, T.faces, D.vertices, D.faces)
    lm = {k: fit[i] for k, i in mm.ibug.items()}
    sem = mm.landmarks
    lm.update({"upper_lip_top": fit[sem["upper_lip_top"]],
               "right_eye_inner": fit[sem["right_eye_inner"]],
               "left_eye_inner": fit[sem["left_eye_inner"]]})
    seven = sorted(mm.ibug) + ["upper_lip_top", "right_eye_inner", "left_eye_inner"]
    # the bust scan cropped to the head, as for ICT
    chin = lm["ibug09"][1]
    keep = D.vertices[:, 1] >= chin - NECK_BELOW_CHIN
    v, f, _ = C.crop_mesh(D.vertices, D.faces, keep)
    return Case("DemoFace_10K", "demoface", v, f, lm, {"seven": seven}, [], skin_colors(v, 3))


# ------------------------------------------------------------------------------------ scans


def simulate(case: Case, out_dir: Path, preset="vivid700", seed=0, pose=None, noise=None, **kw):
    """Scan ``case`` with the project's simulator; returns the scan folder."""
    from adapt.scan.simulate import simulate_scan

    args = dict(colors=case.colors, landmarks=case.landmarks, preset=preset, seed=seed)
    if pose is not None:
        args["pose"] = pose
    if noise is not None:
        args["noise"] = noise
    args.update(kw)
    simulate_scan(case.vertices, case.faces, out_dir, **args)
    return Path(out_dir)


def read_gt(scan_dir: Path, case: Case):
    """Ground truth in the scan frame: landmark points and the source→scan transform."""
    gt = json.loads((scan_dir / "gt.json").read_text())
    pts = gt.get("landmarks") or gt.get("points") or {}
    pts = {k: np.asarray(v, float) for k, v in pts.items()}
    m = (gt.get("pose") or {}).get("mesh_to_scan")
    if m is not None and np.asarray(m).shape == (4, 4):
        m = np.asarray(m, float)
    else:   # recover it from the landmark correspondences (the pose is rigid)
        names = [n for n in pts if n in case.landmarks]
        m = C.similarity_from_points([case.landmarks[n] for n in names], [pts[n] for n in names])
    if not pts:
        pts = {k: C.apply(m, v[None])[0] for k, v in case.landmarks.items()}
    return pts, m, gt


def ingest(scan_dir: Path, lift="cylindrical"):
    """Scan folder → (TargetMesh, lifted 3D points of every clicked landmark, warnings)."""
    from adapt.scan.meshing import build_target
    from adapt.scan.folder import load_scan
    from headfit.errors import HeadfitError
    from landmarks.io import read_landmarks
    from landmarks.lift import Lifter

    scan = load_scan(scan_dir)
    target = build_target(scan)
    lm = read_landmarks(scan.files.get("landmarks") or scan_dir / "landmarks.json")
    # one landmark at a time: a point the simulator "clicked" over a scan hole (jawline at
    # grazing angles) is one a person could not click; it is left out and counted
    lifter = Lifter(target, where=str(scan_dir))
    pts, warns = {}, []
    for name, xy in lm.points.items():
        try:
            p, w = lifter.lift(name, xy, lift)
        except HeadfitError as e:
            warns.append(f"dropped {name}: {e}")
            continue
        pts[name] = np.asarray(p, float)
        if w:
            warns.append(w)
    return target, pts, warns


# ------------------------------------------------------------------------------------ methods


@dataclass
class Fit:
    vertices: np.ndarray       # prototype skin after registration, scan frame
    landmarks: dict            # every prototype landmark, scan frame
    seconds: float
    note: str = ""


def run_headfit(target, points, proto, method):
    from adapt.pipeline import adapt_target

    t0 = time.perf_counter()
    head = adapt_target(target, points, proto, method)
    dt = time.perf_counter() - t0
    inv = np.linalg.inv(np.asarray(head.scan_to_head, float))
    v = C.apply(inv, head.vertices)
    lm = {k: C.apply(inv, np.asarray(p, float)[None])[0] for k, p in head.landmarks.items()}
    return Fit(v, lm, dt, head.report.get("method", method) if isinstance(head.report, dict) else "")


def peer_init(points, proto):
    """The peers' initialisation: the robust landmark similarity (global_align 'similarity')."""
    from adapt.fit.global_align import align

    al = align(proto.landmarks(), points, proto.vertices, method="similarity")
    to_scan = np.linalg.inv(al.scan_to_frame)
    return C.apply(to_scan, al.prototype_in_frame(proto.vertices))


def peer_flags(proto, v0=None, target=None, reach=15.0):
    """Vertices the peers may pull onto the scan: the prototype's visible skin (not interior;
    the face mask when it has one) that, after the initialisation ``v0``, lies within ``reach``
    mm of F* — the usual cropping of a registration template to the scan's coverage (without
    it MeshMonk drags the back of the head onto the face)."""
    m = getattr(proto, "masks", {}) or {}
    flags = np.ones(len(proto.vertices), bool)
    if "interior" in m:
        flags &= ~np.asarray(m["interior"], bool)
    if v0 is not None and target is not None:
        d = C.surface_distance(v0, target.vertices, target.faces)
        flags &= d <= reach
    return flags


def run_meshmonk(target, points, proto, init=None):
    v0 = peer_init(points, proto) if init is None else init
    v, dt = C.meshmonk_fit(v0, proto.faces, target.vertices, target.faces,
                           src_flags=peer_flags(proto, v0, target))
    return Fit(v, proto.landmarks(v), dt)


def run_nricp(target, points, proto, names, init=None):
    v0 = peer_init(points, proto) if init is None else init
    # Amberg's landmark term: the prototype landmark surface points → the lifted points
    tri_bary = {n: proto.landmark_tri[n] for n in names if n in proto.landmark_tri and n in points}
    # nricp wants vertex landmarks: use each landmark triangle's dominant vertex
    vid, dst = [], []
    for n, (t, b) in tri_bary.items():
        vid.append(int(np.asarray(proto.faces)[t][int(np.argmax(b))]))
        dst.append(points[n])
    v, dt = C.nricp_fit(v0, proto.faces, target.vertices, target.faces,
                        src_landmarks=vid or None, dst_landmarks=np.array(dst) if dst else None)
    return Fit(v, proto.landmarks(v), dt)


# ------------------------------------------------------------------------------------ metrics


def residuals(fit_v, proto, target, src_scan_v, src_faces):
    """Distances of the fitted vertices to F* and to the noiseless source surface.

    "Fitted" = not interior, and whose closest point on F* lies on a triangle away from F*'s
    border (the scan covers it), the same rule for every method.
    """
    import trimesh

    tm = trimesh.Trimesh(target.vertices, target.faces, process=False)
    flags = peer_flags(proto)
    cp, d, tri = trimesh.proximity.closest_point(tm, fit_v[flags])
    border = np.zeros(len(tm.vertices), bool)
    e = tm.edges_sorted
    u, cnt = np.unique(e, axis=0, return_counts=True)
    border[u[cnt == 1].ravel()] = True
    synth = getattr(target, "synthetic", None)
    away = ~border[tm.faces[tri]].any(1)
    if synth is not None and len(synth) == len(tm.vertices):
        away &= ~np.asarray(synth, bool)[tm.faces[tri]].any(1)
    fitted = away & (d < 10.0)
    d_src = C.surface_distance(fit_v[flags][fitted], src_scan_v, src_faces)
    return {"n_fitted": int(fitted.sum()),
            "res_med": float(np.median(d[fitted])) if fitted.any() else float("nan"),
            "res_p95": float(np.percentile(d[fitted], 95)) if fitted.any() else float("nan"),
            "gt_med": float(np.median(d_src)) if len(d_src) else float("nan"),
            "gt_p95": float(np.percentile(d_src, 95)) if len(d_src) else float("nan")}


def region_offsets(pred, gt, scan_to_src):
    """Mean signed offset (adapted − truth) per iBUG region in the source's head-like frame
    (ICT: +y up, +z forward), lateral component mirrored so + = away from the midline."""
    R = np.asarray(scan_to_src, float)[:3, :3]
    out = {}
    for g, (lo, hi) in {"jaw": (1, 17), **GROUPS}.items():
        d = []
        for i in range(lo, hi + 1):
            n = f"ibug{i:02d}"
            if n in pred and n in gt:
                v = R @ (np.asarray(pred[n]) - np.asarray(gt[n]))
                side = np.sign((np.asarray(scan_to_src)[:3, :3] @ gt[n] + scan_to_src[:3, 3])[0])
                d.append([v[0] * side, v[1], v[2]])
        if d:
            out[g] = np.mean(d, axis=0)
    return out


def evaluate(fit: Fit, case: Case, gt_pts, proto, target, src_scan_v, scan_to_src=None):
    row = {"sec": fit.seconds}
    err = C.landmark_errors(fit.landmarks, gt_pts, case.eval_names)
    if case.source == "ict" and scan_to_src is not None:
        row["_offsets"] = region_offsets(fit.landmarks, gt_pts, scan_to_src)
    if case.source == "ict":
        inner = [err[n] for n in INNER if n in err]
        jaw = [err[n] for n in JAW if n in err]
        row["lm_mean"] = float(np.mean(inner)) if inner else float("nan")
        row["lm_max"] = float(np.max(inner)) if inner else float("nan")
        row["jaw_mean"] = float(np.mean(jaw)) if jaw else float("nan")
        six5 = [err[n] for n in ("ibug37", "ibug40", "ibug43", "ibug46", "ibug52") if n in err]
        row["eyes+lip"] = float(np.mean(six5)) if six5 else float("nan")
        for g, (lo, hi) in GROUPS.items():
            e = [err[f"ibug{i:02d}"] for i in range(lo, hi + 1) if f"ibug{i:02d}" in err]
            row[g] = float(np.mean(e)) if e else float("nan")
    else:
        vals = list(err.values())
        row["lm_mean"] = float(np.mean(vals)) if vals else float("nan")
        row["lm_max"] = float(np.max(vals)) if vals else float("nan")
    row["n_lm"] = len(err)
    row.update(residuals(fit.vertices, proto, target, src_scan_v, case.faces))
    val = C.mesh_validity(fit.vertices, proto.faces, proto.vertices)
    row.update(flip=val["flipped"], degen=val["degenerate"], selfx=val["self_intersections"])
    return row


# ------------------------------------------------------------------------------------ main


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--ict", type=int, default=5, help="number of ICT identities")
    ap.add_argument("--simpop", type=int, default=3, help="number of SIMPOP faces")
    ap.add_argument("--no-demoface", action="store_true")
    ap.add_argument("--no-peers", action="store_true")
    ap.add_argument("--no-nricp", action="store_true")
    ap.add_argument("--nricp-scans", type=int, default=1,
                    help="run nricp_amberg (slow: 15-50 s a fit here) on the first N scans of each source")
    ap.add_argument("--methods", default=None, help="comma list (default: every method)")
    ap.add_argument("--sets", default=None, help="landmark sets to run, e.g. six,68 (default: all)")
    ap.add_argument("--preset", default="vivid700")
    ap.add_argument("--lift", default="cylindrical", choices=["cylindrical", "texture"],
                    help="2D→3D landmark lifting (the pipeline's default is cylindrical)")
    ap.add_argument("--noise", type=float, default=0.2, help="range noise sigma, mm")
    ap.add_argument("--yaw", type=float, default=8.0, help="max |yaw| of the mild pose, deg")
    ap.add_argument("--click-jitter", type=float, default=0.5, help="click noise, reflectance px")
    ap.add_argument("--out", default=str(C.RESULTS / "adapt_accuracy.md"))
    ap.add_argument("--keep", default=None, help="keep the scans in this folder")
    args = ap.parse_args(argv)
    args.argv = list(sys.argv[1:] if argv is None else argv)

    data = C.require_shared()
    import prototype
    from adapt.fit import global_align

    proto = prototype.load_default()
    methods = args.methods.split(",") if args.methods else list(global_align.METHODS)
    cases = ict_cases(args.ict, data)
    mmdata = None
    if args.simpop or not args.no_demoface:
        mmdata = C.load_meshmonk(data, n_simpop=max(args.simpop, 0), demoface=not args.no_demoface)
    cases += simpop_cases(args.simpop, data, mmdata) if args.simpop else []
    if not args.no_demoface:
        cases.append(demoface_case(data, mmdata))

    base = C.mesh_validity(proto.vertices, proto.faces, proto.vertices)
    rows = [{"scan": "(prototype at rest)", "set": "-", "method": "-", "flip": base["flipped"],
             "degen": base["degenerate"], "selfx": base["self_intersections"]}]
    work = Path(args.keep) if args.keep else Path(tempfile.mkdtemp(prefix="bench_acc_"))
    rng = np.random.default_rng(7)
    nricp_done = {}
    for ci, case in enumerate(cases):
        yaw = float(rng.uniform(-args.yaw, args.yaw))
        pitch = float(rng.uniform(-args.yaw / 2, args.yaw / 2))
        sd = work / case.name
        try:
            simulate(case, sd, preset=args.preset, seed=ci,
                     pose={"yaw": yaw, "pitch": pitch}, noise=args.noise,
                     click_jitter=args.click_jitter)
            target, points, warns = ingest(sd, args.lift)
            gt_pts, src_to_scan, _ = read_gt(sd, case)
        except Exception as e:  # a broken case is reported, not hidden
            rows.append({"scan": case.name, "set": "-", "method": "scan failed",
                         "note": f"{type(e).__name__}: {e}"})
            traceback.print_exc()
            continue
        src_scan_v = C.apply(src_to_scan, case.vertices)
        if case.source == "demoface":  # no independent ground truth: residuals + validity only
            gt_pts = {}
        do_nricp = not args.no_nricp and nricp_done.get(case.source, 0) < args.nricp_scans
        nricp_done[case.source] = nricp_done.get(case.source, 0) + 1
        for label, names in case.sets.items():
            if args.sets and label not in args.sets.split(","):
                continue
            pts = {n: points[n] for n in names if n in points}
            runs = [(f"headfit:{m}", lambda m=m: run_headfit(target, pts, proto, m)) for m in methods]
            if not args.no_peers:
                init = None
                try:
                    init = peer_init(pts, proto)
                except Exception:
                    traceback.print_exc()
                runs.append(("meshmonk", lambda init=init: run_meshmonk(target, pts, proto, init)))
                if do_nricp:
                    runs.append(("nricp_amberg",
                                 lambda init=init: run_nricp(target, pts, proto, names, init)))
            in_err = C.landmark_errors(pts, gt_pts)
            for mname, fn in runs:
                row = {"scan": case.name, "set": f"{label}({len(pts)})", "method": mname,
                       "input_err": float(np.mean(list(in_err.values()))) if in_err else float("nan")}
                try:
                    fit = fn()
                    row.update(evaluate(fit, case, gt_pts, proto, target, src_scan_v,
                                        np.linalg.inv(src_to_scan)))
                except Exception as e:
                    row["note"] = f"{type(e).__name__}: {str(e)[:80]}"
                rows.append(row)
                print(C.fmt_table([row], COLUMNS), end="", flush=True)

    text = report(rows, args, proto)
    print(text)
    C.save_result(args.out, text)
    return rows


COLUMNS = ["scan", "set", "method", "input_err", "lm_mean", "lm_max", "eyes+lip", "brows", "nose", "eyes",
           "mouth", "jaw_mean", "n_lm",
           "res_med", "res_p95", "gt_med", "gt_p95", "n_fitted", "flip", "degen", "selfx", "sec",
           "note"]


def summarise(rows):
    """Per (source, set, method): mean of the scan means, worst scan, validity totals."""
    out = {}
    for r in rows:
        if "lm_mean" not in r and "res_med" not in r:
            continue
        src = r["scan"].split("_")[0].replace("SIMPOP", "simpop").replace("DemoFace", "demoface")
        key = (src, r["set"].split("(")[0], r["method"])
        out.setdefault(key, []).append(r)
    table = []
    for (src, s, m), rs in sorted(out.items()):
        lm = np.array([r.get("lm_mean", np.nan) for r in rs], float)
        table.append({"source": src, "set": s, "method": m, "scans": len(rs),
                      "lm_mean": float(np.nanmean(lm)) if np.isfinite(lm).any() else float("nan"),
                      "worst_scan": float(np.nanmax(lm)) if np.isfinite(lm).any() else float("nan"),
                      **{g: float(np.nanmean([r.get(g, np.nan) for r in rs]))
                         for g in ("brows", "nose", "eyes", "mouth", "jaw_mean")},
                      "gt_med": float(np.nanmean([r["gt_med"] for r in rs])),
                      "res_p95": float(np.nanmean([r["res_p95"] for r in rs])),
                      "flip": sum(r["flip"] for r in rs), "degen": sum(r["degen"] for r in rs),
                      "selfx": sum(r["selfx"] for r in rs),
                      "sec": float(np.mean([r["sec"] for r in rs]))})
    return table


def verdicts(rows, noise):
    """The issue's targets, checked per scan, one row per method (``worst`` values in mm)."""
    by = {}
    for r in rows:
        if r["method"] != "-":
            by.setdefault((r["scan"], r["set"].split("(")[0]), {})[r["method"]] = r
    methods = sorted({r["method"] for r in rows if r["method"] not in ("-", "scan failed")})
    out = []
    for m in methods:
        w6, w7, w68, worse, res, gt, bad, failed, na = [], [], [], [], [], [], 0, 0, 0
        for (scan, s), d in by.items():
            r = d.get(m)
            if r is None:
                continue
            if "sec" not in r:
                if "needs the six paper landmarks" in r.get("note", ""):
                    na += 1
                else:
                    failed += 1
                continue
            lm = r.get("lm_mean", float("nan"))
            if np.isfinite(lm):
                {"six": w6, "seven": w7, "68": w68}.get(s, []).append(lm)
                peer = d.get("meshmonk", {}).get("lm_mean")
                if s in ("six", "seven") and peer is not None and np.isfinite(peer):
                    worse.append(lm - peer)
            res.append(r["res_med"])
            gt.append(r["gt_med"])
            bad += r["flip"] + r["degen"] + r["selfx"]

        def verdict(vals, lim):
            if not vals:
                return "–"
            return f"{'PASS' if max(vals) <= lim else 'FAIL'} ({max(vals):.2f})"

        out.append({"method": m,
                    "ICT six ≤ 3.0 every scan": verdict(w6, 3.0),
                    "SIMPOP seven ≤ 3.0": verdict(w7, 3.0),
                    "≤ MeshMonk (worst diff)": verdict(worse, 0.0) if m != "meshmonk" else "–",
                    "ICT 68 ≤ 2.0": verdict(w68, 2.0),
                    f"res_med ≤ noise {noise}": verdict(res, noise),
                    "gt_med (worst)": f"{max(gt):.2f}" if gt else "–",
                    "0 invalid": ("PASS" if bad == 0 else f"FAIL ({bad})") if res else "–",
                    "failed runs": failed, "n/a": na})
    return out


def recommend(summary):
    """The headfit method with the lowest mean landmark error over the ICT scans (both sets),
    ties broken by validity."""
    score = {}
    for r in summary:
        if not r["method"].startswith("headfit:") or r["source"] == "demoface":
            continue
        s = score.setdefault(r["method"], [0.0, 0, 0])
        if np.isfinite(r["lm_mean"]):
            s[0] += r["lm_mean"]
            s[1] += 1
        s[2] += r["flip"] + r["degen"] + r["selfx"]
    ranked = sorted(((v[0] / max(v[1], 1) if v[1] else np.inf, v[2], k) for k, v in score.items()))
    return ranked


def offsets_table(rows):
    acc = {}
    for r in rows:
        for g, v in (r.get("_offsets") or {}).items():
            acc.setdefault((r["set"].split("(")[0], r["method"], g), []).append(v)
    out = []
    for (s, m, g), vs in sorted(acc.items()):
        v = np.mean(vs, axis=0)
        out.append({"set": s, "method": m, "region": g, "lateral": float(v[0]), "up": float(v[1]),
                    "forward": float(v[2]), "scans": len(vs)})
    return out


def report(rows, args, proto):
    now = datetime.datetime.now().strftime("%Y-%m-%d %H:%M")
    summary = summarise(rows)
    ranked = recommend(summary)
    out = [f"# Adaptation accuracy — {now}", "",
           f"`python benchmarks/bench_adapt_accuracy.py {' '.join(args.argv)}` · preset {args.preset}, range noise "
           f"σ = {args.noise} mm, pose |yaw| ≤ {args.yaw}°, clicks ±{args.click_jitter} px lifted {args.lift}, prototype `{proto.name}` "
           f"({len(proto.vertices)} vertices). Errors in mm, scan frame. Load average at the end "
           f"{os.getloadavg()[0]:.1f} on {os.cpu_count()} shared cores (times are wall-clock).", "",
           "Columns: `input_err` mean error of the lifted input clicks, `lm_mean` mean "
           "landmark-transfer error (ICT: iBUG 18–68; SIMPOP: its 7 points), `brows`/`nose`/`eyes`/"
           "`mouth` iBUG 18–27/28–36/37–48/49–68, `eyes+lip` the five paper landmarks with iBUG equivalents, `jaw_mean` iBUG "
           "1–17, `res_*` fitted-vertex distance to F*, `gt_*` to the noiseless source surface, "
           "`flip/degen/selfx` mesh validity of the whole skin, `sec` registration time.", "",
           "## Summary", "", C.fmt_table(summary), "## Targets", ""]
    out += ["PASS/FAIL with the worst scan's value in brackets; `n/a`: runs the method cannot do "
            "(the paper's method needs the hairline and outer eye corners, which SIMPOP lacks).", "",
            C.fmt_table(verdicts(rows, args.noise))]
    if ranked:
        out += ["", "## Recommended default method", "",
                f"**{ranked[0][2].split(':')[1]}** — lowest mean landmark error over the scans "
                "with ground truth: " + ", ".join(f"{k.split(':')[1]} {m:.2f} mm ({bad} invalid)"
                                                  for m, bad, k in ranked)]
    off = offsets_table(rows)
    if off:
        out += ["", "## Where the landmarks land (ICT, mean signed offset adapted − truth, mm)", "",
                "Source frame (+y up, +z forward), lateral mirrored (+ = away from the midline); "
                "a consistent offset across identities is a difference between the prototype's "
                "landmark placement/proportions and ICT's, not noise.", "", C.fmt_table(off)]
    out += ["", "## Every scan", "", C.fmt_table(rows, COLUMNS)]
    return "\n".join(out) + "\n"


if __name__ == "__main__":
    main()
