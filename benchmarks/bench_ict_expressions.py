"""Plausibility of the muscle rig against ICT-FaceKit's scan-derived expressions (issue 6).

Heads are made from ``../shared/data/ict``: an ICT identity is scanned with the project's
simulator, the prototype adapted to the scan (default method, every clicked landmark); then for
each FACS action unit of the prototype's table the rig's displacement field (``BoundRig.deform``
of ``controls_for({AU: 1})`` minus the rest skin) is compared with the ICT toolkit's shape for
that AU (the sum of its ARKit-style shapes, per its FACS table in ``../shared/README.md``),
evaluated at the closest point of the ICT surface to each adapted-head vertex.

Per AU: ``cos_w`` — magnitude-weighted cosine similarity ``Σ w_i cos(a_i, b_i) / Σ w_i`` with
``w_i = |a_i| + |b_i|`` (a vertex that moves in one field only counts with cosine 0, so the
*where* matters as much as the *direction*); ``cos_global`` — the cosine of the two stacked
fields ``Σ a·b / √(Σ|a|² Σ|b|²)``; ``ratio`` — ``Σ|a| / Σ|b|`` (rig over ICT, 1 = same overall
amount of motion); peak displacements. Target (issue 6): ``cos_w ≥ 0.6`` on AU1, AU2, AU4, AU12,
AU15, AU27 and AU45.

Usage::

    python benchmarks/bench_ict_expressions.py [--identities 2] [--max-dist 3]

Writes ``benchmarks/results/ict_expressions.md`` (the rig engineer reads it).
"""

from __future__ import annotations

import argparse
import datetime
import re
import sys
import tempfile
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))

import common as C  # noqa: E402

TARGET_AUS = ["AU1", "AU2", "AU4", "AU12", "AU15", "AU27", "AU45"]


def au_key(name: str) -> str | None:
    """``"AU01"``/``"AU1"``/``"au_12"`` → ``"AU1"``/``"AU12"``."""
    m = re.fullmatch(r"(?i)au_?0*(\d+)", str(name))
    return f"AU{int(m.group(1))}" if m else None


def compare_fields(a, b, eps=1e-3):
    """Similarity of two displacement fields sampled at the same points (module doc)."""
    a = np.asarray(a, float)
    b = np.asarray(b, float)
    na, nb = np.linalg.norm(a, axis=1), np.linalg.norm(b, axis=1)
    tiny = eps * max(na.max(initial=0), nb.max(initial=0), 1e-12)
    both = (na > tiny) & (nb > tiny)
    cos = np.zeros(len(a))
    cos[both] = np.einsum("ij,ij->i", a[both], b[both]) / (na[both] * nb[both])
    w = na + nb
    cos_w = float((w * cos).sum() / w.sum()) if w.sum() > 0 else float("nan")
    den = np.sqrt((na ** 2).sum() * (nb ** 2).sum())
    cos_g = float(np.einsum("ij,ij->", a, b) / den) if den > 0 else float("nan")
    ratio = float(na.sum() / nb.sum()) if nb.sum() > 0 else float("inf")
    return {"cos_w": cos_w, "cos_global": cos_g, "ratio": ratio,
            "peak_rig": float(na.max(initial=0)), "peak_ict": float(nb.max(initial=0))}


def closest_on_mesh(points, vertices, faces):
    """Closest surface point: (distance, triangle, barycentric) per point."""
    import trimesh

    m = trimesh.Trimesh(np.asarray(vertices, float), np.asarray(faces), process=False)
    cp, d, tri = trimesh.proximity.closest_point(m, np.asarray(points, float))
    bary = trimesh.triangles.points_to_barycentric(m.vertices[m.faces[tri]], cp)
    return np.asarray(d), np.asarray(tri), np.clip(bary, 0, 1)


def adapted_head(ict, seed, work: Path, method=None):
    """Scan ICT identity ``seed`` and adapt the prototype to it; returns (head, case, mesh_to_scan)."""
    import bench_adapt_accuracy as B
    import prototype
    from adapt.pipeline import adapt_target

    v = ict.identity(seed=1000 + seed)
    lm = ict.landmarks(v)
    lm.update({"right_eye_outer": lm["ibug37"], "right_eye_inner": lm["ibug40"],
               "left_eye_inner": lm["ibug43"], "left_eye_outer": lm["ibug46"],
               "upper_lip_top": lm["ibug52"], "hairline": v[B.ICT_HAIRLINE_VERTEX]})
    case = B.Case(f"ict_id{seed}", "ict", v, ict.faces, lm, {}, [], B.skin_colors(v, seed))
    sd = B.simulate(case, work / case.name, seed=seed, pose={"yaw": 4.0, "pitch": 2.0},
                    noise=0.2, click_jitter=0.5)
    target, pts, _ = B.ingest(sd)
    _, mesh_to_scan, _ = B.read_gt(sd, case)
    proto = prototype.load_default()
    head = adapt_target(target, pts, proto, method)
    return head, case, mesh_to_scan


def rig_fields(head):
    """AU name → (N, 3) displacement of the head's skin at unit AU weight (head frame)."""
    from prototype import facs

    br = head.bound_rig() if hasattr(head, "bound_rig") else head.rig.bind(head.vertices, head.faces)
    rest = np.asarray(head.vertices, float)
    out = {}
    for name in facs.ACTION_UNITS:
        k = au_key(name)
        if k is None:
            continue
        w = facs.controls_for({name: 1.0})
        out[k] = np.asarray(br.deform(w), float) - rest
    return out


def evaluate_head(head, ict, case, mesh_to_scan, max_dist=3.0):
    """Rows of the per-AU comparison for one adapted head."""
    # head frame → ICT mesh frame (both rigid up to the units, mm throughout)
    M = np.linalg.inv(np.asarray(mesh_to_scan, float)) @ np.linalg.inv(np.asarray(head.scan_to_head, float))
    hv = C.apply(M, head.vertices)
    lin = M[:3, :3]
    d, tri, bary = closest_on_mesh(hv, case.vertices, case.faces)
    keep = d <= max_dist
    fields = rig_fields(head)
    rows = []
    for au, disp in sorted(fields.items(), key=lambda kv: int(kv[0][2:])):
        names = C.ICT_FACS.get(au)
        if names is None or any(n not in ict.expressions for n in names):
            rows.append({"AU": au, "note": "no ICT shape"})
            continue
        ict_d = ict.au_shape(names)
        b = np.einsum("kj,kji->ki", bary[keep], ict_d[case.faces[tri[keep]]])
        a = (disp @ lin.T)[keep]
        r = {"AU": au, "ict": "+".join(names)}
        r.update(compare_fields(a, b))
        # where does the disagreement sit: share of the ICT motion on vertices the rig leaves still
        na, nb = np.linalg.norm(a, axis=1), np.linalg.norm(b, axis=1)
        still = na < 0.1 * max(na.max(initial=0), 1e-12)
        r["ict_motion_missed"] = float(nb[still].sum() / max(nb.sum(), 1e-12))
        # where each field's motion is centred, head frame, mirrored to one side (|x|): tells
        # the rig which way to move a muscle's zone
        hp = np.asarray(head.vertices, float)[keep]
        hp = np.column_stack([np.abs(hp[:, 0]), hp[:, 1], hp[:, 2]])
        ca = (na[:, None] * hp).sum(0) / max(na.sum(), 1e-12)
        cb = (nb[:, None] * hp).sum(0) / max(nb.sum(), 1e-12)
        r["d_lat"], r["d_up"], r["d_fwd"] = (float(x) for x in ca - cb)
        r["n"] = int(keep.sum())
        rows.append(r)
    return rows


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--identities", type=int, default=2)
    ap.add_argument("--max-dist", type=float, default=3.0,
                    help="compare head vertices within this distance (mm) of the ICT surface")
    ap.add_argument("--method", default=None)
    ap.add_argument("--out", default=str(C.RESULTS / "ict_expressions.md"))
    args = ap.parse_args(argv)

    data = C.require_shared()
    ict = C.load_ict(data)
    work = Path(tempfile.mkdtemp(prefix="bench_ict_"))
    per_id = []
    for s in range(args.identities):
        head, case, m2s = adapted_head(ict, s, work, args.method)
        rows = evaluate_head(head, ict, case, m2s, args.max_dist)
        for r in rows:
            r["head"] = case.name
        per_id.append(rows)
        print(C.fmt_table(rows), flush=True)

    # mean over identities per AU
    aus = [r["AU"] for r in per_id[0] if "cos_w" in r]
    summary = []
    for au in aus:
        rs = [r for rows in per_id for r in rows if r["AU"] == au and "cos_w" in r]
        row = {"AU": au, "ICT shapes": rs[0]["ict"]}
        for k in ("cos_w", "cos_global", "ratio", "peak_rig", "peak_ict", "ict_motion_missed",
                  "d_lat", "d_up", "d_fwd"):
            row[k] = float(np.mean([r[k] for r in rs]))
        if au in TARGET_AUS:
            row["target ≥ 0.6"] = "PASS" if row["cos_w"] >= 0.6 else "FAIL"
        summary.append(row)
    missing = [a for a in TARGET_AUS if a not in aus]
    text = report(summary, per_id, missing, args)
    print(text)
    C.save_result(args.out, text)
    return summary


def advice(r):
    """One line of reading for the rig engineer."""
    out = []
    peak = r["peak_rig"] / max(r["peak_ict"], 1e-9)
    if r["ratio"] < 0.5 and peak >= 0.7:
        out.append(f"peak {peak:.2f}× ICT's but only {r['ratio']:.2f}× its total motion: the motion "
                   "is confined to too small an area (widen the influence zone / falloff)")
    elif r["ratio"] < 0.5:
        out.append(f"{r['ratio']:.2f}× ICT's total motion and {peak:.2f}× its peak: too weak at "
                   "weight 1 (more contraction) and too local")
    elif r["ratio"] > 2.0:
        out.append(f"{r['ratio']:.2f}× ICT's total motion: too strong or too wide at weight 1")
    if r["ict_motion_missed"] > 0.4:
        out.append(f"{100 * r['ict_motion_missed']:.0f}% of ICT's motion lies where the rig barely "
                   "moves")
    if r["cos_global"] < 0.3 and r["ict_motion_missed"] <= 0.4:
        out.append("same region, different direction of pull")
    off = {"lat": r["d_lat"], "up": r["d_up"], "fwd": r["d_fwd"]}
    words = {"lat": ("more lateral", "more medial"), "up": ("higher", "lower"),
             "fwd": ("more forward", "further back")}
    big = {k: v for k, v in off.items() if abs(v) >= 5.0}
    if big:
        out.append("rig's motion centred " + ", ".join(
            f"{abs(v):.0f} mm {words[k][0] if v > 0 else words[k][1]}"
            for k, v in big.items()) + " than ICT's")
    return "; ".join(out) or "close"


def report(summary, per_id, missing, args):
    now = datetime.datetime.now().strftime("%Y-%m-%d %H:%M")
    lines = [f"# Rig plausibility against ICT-FaceKit expressions — {now}", "",
             f"`python benchmarks/bench_ict_expressions.py --identities {args.identities}`: "
             f"{args.identities} ICT identities scanned (vivid700, yaw 4°, noise 0.2 mm), the "
             "prototype adapted with every clicked landmark "
             f"(method {args.method or 'default'}); rig AU at weight 1 vs ICT's AU shape at weight 1, "
             f"compared on adapted-head vertices within {args.max_dist} mm of the ICT surface "
             "(closest-point mapping). Means over identities.", "",
             "`cos_w` magnitude-weighted cosine (target ≥ 0.6), `cos_global` cosine of the stacked "
             "fields, `ratio` Σ|rig| / Σ|ICT|, `peak_*` largest displacement (mm), "
             "`ict_motion_missed` share of ICT's motion on vertices where the rig moves < 10 % of its "
             "peak, `d_lat`/`d_up`/`d_fwd` offset (mm, head frame, mirrored to one side) of the "
             "rig's motion-weighted centre from ICT's (+ = more lateral / higher / more forward).", "", C.fmt_table(summary), "## Reading, per AU (for the rig)", ""]
    for r in summary:
        tag = f" **{r['target ≥ 0.6']}**" if "target ≥ 0.6" in r else ""
        lines.append(f"- {r['AU']} ({r['ICT shapes']}): cos_w {r['cos_w']:.2f}{tag} — {advice(r)}")
    if missing:
        lines.append(f"- not in the prototype's FACS table: {', '.join(missing)} (target not measurable)")
    lines += ["", "## Per identity", ""]
    for rows in per_id:
        lines.append(C.fmt_table(rows, ["head", "AU", "cos_w", "cos_global", "ratio", "peak_rig",
                                        "peak_ict", "ict_motion_missed", "d_lat", "d_up", "d_fwd",
                                        "n", "note"]))
    return "\n".join(lines) + "\n"


if __name__ == "__main__":
    main()
