"""Quality control of a batch: summary rows, QC flags and their thresholds, ``summary.csv``.

A row is what a person needs to judge one scan's result without opening it: its status, the
residuals, coverage and relaxed fold-overs the pipeline reported, and the flags raised when one
of them crosses a :class:`QCThresholds` limit. :func:`severity` orders rows worst first, for
the summary and for :mod:`adapt.batch.report_page`.
"""

from __future__ import annotations

import csv
import io
import json
import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from headfit import __version__
from headfit.atomic import write_json, write_text
from landmarks.names import IBUG_MIRROR

#: Row statuses. Only "ok" counts as finished (skipped on rerun); the others are retried.
OK, FAILED, CRASHED, NEEDS_LANDMARKS = "ok", "failed", "crashed", "needs_landmarks"

#: summary.csv columns, in order.
SUMMARY_COLUMNS = [
    "name",
    "status",
    "error",
    "error_type",
    "seconds",
    "landmarks",
    "landmark_residual_mean_mm",
    "landmark_residual_max_mm",
    "fit_residual_mean_mm",
    "fit_residual_p95_mm",
    "coverage",
    "relaxed",
    "relaxed_fraction",
    "asymmetry_mm",
    "auto_confidence",
    "flags",
    "warnings",
    "reused",
    "out_dir",
]


@dataclass
class QCThresholds:
    """Limits beyond which a result is flagged for a person to look at.

    Calibrated on simulated scans of ``adapt.testdata.face_mesh`` at several yaws through the
    real pipeline and the default prototype: every clean scan stays inside each limit with a
    margin, so a flag is worth a person's look. When the pipeline changes, recalibrate them on
    the outputs of ``benchmarks/bench_batch.py``.
    """

    landmark_residual_mm: float = 6.0  # max distance of a clicked landmark to the fitted head
    coverage: float = 0.2  # fraction of the prototype's visible skin fitted to the scan
    relaxed_fraction: float = 0.2  # fraction of skin vertices relaxed after fold-overs
    relaxed_count: int = 250  # used when the fraction is unknown
    asymmetry_mm: float = 5.0  # mean left/right mismatch of mirror landmark pairs
    auto_confidence: float = 0.5  # automatic landmarks below this are unreliable


#: QC flag names and what they mean (shown in report.html).
FLAG_TEXT = {
    "large_landmark_residual": "large residual at clicked landmarks",
    "low_coverage": "low scan coverage",
    "many_relaxed": "many relaxed fold-overs",
    "asymmetric": "asymmetric result",
    "landmarks_swapped": "landmarks probably swapped (left/right or up/down)",
    "auto_landmarks": "automatic landmarks: review them",
    "auto_low_confidence": "automatic landmarks of low confidence",
}


def _get(d, *paths, default=None):
    """First present value among dotted ``paths`` in nested dict ``d``."""
    for path in paths:
        cur = d
        for part in path.split("."):
            if isinstance(cur, dict) and part in cur:
                cur = cur[part]
            else:
                cur = None
                break
        if cur is not None:
            return cur
    return default


def _num(x):
    try:
        v = float(x)
    except (TypeError, ValueError):
        return None
    return v if math.isfinite(v) else None


def report_metrics(report: dict | None) -> dict:
    """Pull the figures the summary shows out of a pipeline ``report.json`` dict.

    Field names are those of :func:`adapt.pipeline.adapt_scan` (``landmark_residuals_mm``,
    ``fit_residual_mm``, ``counts``, ``inputs``, ``warnings``); a few alternatives are accepted
    so that older reports and other job functions still give a summary.
    """
    r = report or {}
    per_lm = _get(r, "landmark_residuals_mm", "residuals.landmarks", "landmark_residuals") or {}
    if isinstance(per_lm, dict):
        per_lm = {str(k): _num(v) for k, v in per_lm.items() if _num(v) is not None}
    else:
        per_lm = {}
    vals = list(per_lm.values())
    lm_mean = _num(_get(r, "landmark_residual_mean_mm", "residuals.landmarks_mean"))
    lm_max = _num(_get(r, "landmark_residual_max_mm", "residuals.landmarks_max"))
    if lm_mean is None and vals:
        lm_mean = sum(vals) / len(vals)
    if lm_max is None and vals:
        lm_max = max(vals)
    counts = r.get("counts") if isinstance(r.get("counts"), dict) else {}
    n_vertices = _num(counts.get("vertices", counts.get("skin_vertices")))
    relaxed = _num(_get(r, "counts.relaxed", "relaxed.count", "relaxed"))
    relaxed_fraction = _num(_get(r, "relaxed.fraction", "relaxed_fraction"))
    if relaxed_fraction is None and relaxed is not None and n_vertices:
        relaxed_fraction = relaxed / n_vertices
    coverage = _num(_get(r, "coverage.fraction", "coverage"))
    if coverage is None and _num(counts.get("fitted")) is not None and n_vertices:
        # fraction of the visible prototype skin that found the scan (Zhang eq 18-19 hits)
        skin = n_vertices - (_num(counts.get("interior")) or 0)
        coverage = _num(counts["fitted"]) / skin if skin > 0 else None
    warnings = [str(w) for w in (_get(r, "warnings") or [])]
    auto = _get(r, "inputs.auto_landmarks", "landmarks.auto", "auto_landmarks")
    return {
        "landmark_residuals": per_lm,
        "landmark_residual_mean_mm": lm_mean,
        "landmark_residual_max_mm": lm_max,
        "fit_residual_mean_mm": _num(_get(r, "fit_residual_mm.mean", "residuals.fit_mean", "residuals.fit.mean")),
        "fit_residual_p95_mm": _num(_get(r, "fit_residual_mm.p95", "residuals.fit_p95", "residuals.fit.p95")),
        "coverage": coverage,
        "relaxed": relaxed,
        "relaxed_fraction": relaxed_fraction,
        "asymmetry_mm": _num(_get(r, "asymmetry_mm", "asymmetry.mm", "asymmetry")),
        "auto": bool(auto),
        "auto_confidence": _num(_get(r, "landmarks.confidence", "auto_confidence")),
        "auto_low_confidence": any("low-confidence" in w or "low confidence" in w for w in warnings),
        "swapped": bool(_get(r, "landmarks.swapped", "landmarks_swapped", default=False)),
        "warnings": warnings,
    }


def mirror_pairs() -> list[tuple[str, str]]:
    """(right, left) landmark name pairs: ``right_*``/``left_*`` and the iBUG-68 mirror pairs."""
    pairs = [("right_eye_outer", "left_eye_outer"), ("right_eye_inner", "left_eye_inner")]
    # which member of an iBUG pair is the subject's right does not matter for a distance
    seen = set()
    for a, b in IBUG_MIRROR.items():
        if a != b and (b, a) not in seen:
            seen.add((a, b))
            pairs.append((a, b))
    return pairs


def head_landmarks(out_dir, report: dict | None) -> dict | None:
    """The result's landmarks in the head frame (mm): landmarks3d.json mapped by scan_to_head."""
    try:
        pts = json.loads((Path(out_dir) / "landmarks3d.json").read_text())["points"]
        T = np.asarray(report["scan_to_head"], dtype=float)
        if T.shape != (4, 4):
            return None
        return {k: T[:3, :3] @ np.asarray(v, float) + T[:3, 3] for k, v in pts.items()}
    except (OSError, ValueError, KeyError, TypeError):
        return None


def result_asymmetry(out_dir, report: dict | None) -> float | None:
    """Mean left/right mismatch (mm) of the adapted head's mirror landmark pairs.

    The landmarks of ``landmarks3d.json`` (scan frame) are mapped to the head frame with
    ``report["scan_to_head"]``; the mirror plane x = x0 is fitted (mean of the pairs' mid-x), so
    the figure measures shape asymmetry, not placement. None when the files lack what it needs.
    """
    head = head_landmarks(out_dir, report)
    if head is None:
        return None
    pairs = [(a, b) for a, b in mirror_pairs() if a in head and b in head]
    if not pairs:
        return None
    R = np.array([head[a] for a, _ in pairs])
    L = np.array([head[b] for _, b in pairs])
    x0 = float(np.mean((R[:, 0] + L[:, 0]) / 2))
    L_m = L.copy()
    L_m[:, 0] = 2 * x0 - L[:, 0]
    d = np.linalg.norm(R - L_m, axis=1)
    return float(np.mean(d)) if np.isfinite(d).all() else None


def landmarks_look_swapped(points: dict) -> bool:
    """True when 2D clicks on a frontal image are in an impossible order.

    Subject's right is the image's left: ``right_eye_outer < right_eye_inner < left_eye_inner <
    left_eye_outer`` in x; the upper lip lies below the eyes and the hairline above them (y down).
    Only the names present are checked.
    """
    order = ["right_eye_outer", "right_eye_inner", "left_eye_inner", "left_eye_outer"]
    xs = [points[n][0] for n in order if n in points]
    if any(b <= a for a, b in zip(xs, xs[1:])):
        return True
    eyes = [points[n][1] for n in order if n in points]
    if eyes:
        ey = sum(eyes) / len(eyes)
        if "upper_lip_top" in points and points["upper_lip_top"][1] <= ey:
            return True
        if "hairline" in points and points["hairline"][1] >= ey:
            return True
    return False


def qc_flags(metrics: dict, thresholds: QCThresholds | None = None) -> list[str]:
    """QC flag names (keys of :data:`FLAG_TEXT`) for one scan's :func:`report_metrics`."""
    t = thresholds or QCThresholds()
    m = metrics
    flags = []
    if (m.get("landmark_residual_max_mm") or 0) > t.landmark_residual_mm:
        flags.append("large_landmark_residual")
    if m.get("coverage") is not None and m["coverage"] < t.coverage:
        flags.append("low_coverage")
    frac = m.get("relaxed_fraction")
    if (frac is not None and frac > t.relaxed_fraction) or (frac is None and (m.get("relaxed") or 0) > t.relaxed_count):
        flags.append("many_relaxed")
    if (m.get("asymmetry_mm") or 0) > t.asymmetry_mm:
        flags.append("asymmetric")
    if m.get("swapped") or any("swap" in w.lower() for w in m.get("warnings", [])):
        flags.append("landmarks_swapped")
    if m.get("auto"):
        flags.append("auto_landmarks")
        low = m.get("auto_confidence") is not None and m["auto_confidence"] < t.auto_confidence
        if low or m.get("auto_low_confidence"):
            flags.append("auto_low_confidence")
    return flags


def summary_row(job, outcome: dict, thresholds: QCThresholds | None = None) -> dict:
    """One summary row (dict with :data:`SUMMARY_COLUMNS` + ``landmark_residuals``).

    ``job`` is the :class:`adapt.batch.jobs.Job` the outcome belongs to (its name, landmark
    source and the planner's swap check); ``outcome`` is what :func:`adapt.batch.runner.run_job`
    returned, or a status decided before running.
    """
    metrics = report_metrics(outcome.get("report"))
    if job.auto_landmarks:
        metrics["auto"] = True
    if job.clicked_swapped:
        metrics["swapped"] = True
    ok = outcome["status"] == OK
    row = {
        "name": job.name,
        "status": outcome["status"],
        "error": outcome.get("error", ""),
        "error_type": outcome.get("error_type", ""),
        "seconds": round(outcome.get("seconds") or 0.0, 3),
        "landmarks": "auto" if job.auto_landmarks else ("clicked" if job.landmarks_file else "none"),
        "landmark_residuals": metrics["landmark_residuals"],
        "landmark_xy": {k: v for k, v in ((outcome.get("report") or {}).get("qc_landmarks_xy") or {}).items()
                        if k in metrics["landmark_residuals"]},
        "flags": qc_flags(metrics, thresholds) if ok else [],
        "warnings": metrics["warnings"],
        "reused": False,
        "out_dir": job.name if ok else "",
    }
    if outcome.get("traceback"):  # unexpected exceptions: kept in summary.json for debugging
        row["traceback"] = outcome["traceback"]
    for k in SUMMARY_COLUMNS:
        if k not in row:
            v = metrics.get(k)
            row[k] = round(v, 4) if isinstance(v, float) else v
    row["landmark_residuals"] = {k: round(v, 4) for k, v in row["landmark_residuals"].items()}
    return row


def refresh_flags(row: dict, thresholds: QCThresholds | None = None) -> dict:
    """Recompute a stored row's QC flags with the current thresholds (rows reused from the manifest)."""
    if row.get("status") != OK:
        return row
    warnings = row.get("warnings") or []
    m = {k: row.get(k) for k in ("landmark_residual_max_mm", "coverage", "relaxed", "relaxed_fraction",
                                 "asymmetry_mm", "auto_confidence")}
    m.update(
        warnings=warnings,
        auto=row.get("landmarks") == "auto",
        auto_low_confidence=any("low-confidence" in w or "low confidence" in w for w in warnings),
        swapped="landmarks_swapped" in (row.get("flags") or []),
    )
    return {**row, "flags": qc_flags(m, thresholds)}


def write_summary(out_root, rows: list[dict]) -> tuple[Path, Path]:
    """Write ``summary.csv`` and ``summary.json`` (atomically); returns their paths."""
    out_root = Path(out_root)
    buf = io.StringIO()
    w = csv.DictWriter(buf, fieldnames=SUMMARY_COLUMNS, extrasaction="ignore", lineterminator="\n")
    w.writeheader()
    for r in rows:
        flat = dict(r)
        flat["flags"] = ";".join(r.get("flags") or [])
        flat["warnings"] = len(r.get("warnings") or [])
        flat = {k: ("" if v is None else v) for k, v in flat.items()}
        w.writerow(flat)
    csv_path, json_path = out_root / "summary.csv", out_root / "summary.json"
    write_text(csv_path, buf.getvalue())
    counts = {s: sum(r["status"] == s for r in rows) for s in (OK, FAILED, CRASHED, NEEDS_LANDMARKS)}
    write_json(json_path, {"headfit": __version__, "counts": counts, "flag_text": FLAG_TEXT, "scans": rows})
    return csv_path, json_path


def severity(row: dict) -> tuple:
    """Sort key, worst first: failures, then number of flags, then landmark residual."""
    rank = {CRASHED: 0, FAILED: 1, NEEDS_LANDMARKS: 2, OK: 3}.get(row["status"], 1)
    return (rank, -len(row.get("flags") or []), -(row.get("landmark_residual_max_mm") or 0.0), row["name"])

