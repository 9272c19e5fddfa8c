"""Resemblance of the adapted head's texture to the scan (issue 19): before and after a change.

Cases: the real scans with colour (``realscans.py``: Lee Perry-Smith, Fran) and ICT identities
(``bench_adapt_accuracy.ict_cases``, their synthetic skin colours), all scanned by
``independent_scanner.py`` (an orthographic laser grid with a shaded reflectance, not headfit's
simulator) and clicked at their true six + 68 landmarks, as ``bench_realscans.py`` does.

For each case and each texture module (``before``: ``adapt/export/texture.py`` at ``--before``,
a git commit; ``after``: the installed one) the head is adapted with ``adapt_target`` and:

* **rendered from the scan's own camera**: the scanner's orthographic rays (the reflectance
  pixel grid, mapped to the scan frame by an affine fit to the range grid's points) cast onto
  the adapted head, unlit, its atlas sampled at the hit; compared with the reflectance over the
  face (pixels whose head triangle is in the prototype's ``face`` mask and not ``interior``,
  where the scan's own surface is within 3 mm of the head): mean CIE76 ΔE (sRGB → Lab, D65)
  and SSIM of L* (Gaussian window σ = 1.5 px, written here: scikit-image is not a dependency),
  averaged over the face pixels;
* **seam**: the ΔE between filled and seen skin next to the border of what the scan saw
  (:func:`adapt.export.texture.border_delta_e` on both atlases resampled to 512², seen texels
  from the fit, skin by :func:`adapt.export.texture.skin_pixels`, the fill's skin where the
  prototype's texture is plain skin): median and 90th percentile over the border;
* the skin tone each module estimated, and the scalp's decision (``texture.scalp`` of the
  report: bald / hair from the scan / generated; ``–`` for a module that makes none).

``--sheets DIR`` writes one sheet per case (rows before / after: reflectance | front |
three-quarter | profile) to DIR, which must be outside the repository.

Usage::

    python benchmarks/bench_resemblance.py [--ict 2] [--before COMMIT] [--sheets DIR]

Writes ``benchmarks/results/resemblance.md``.
"""

from __future__ import annotations

import argparse
import datetime
import importlib.util
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE))

import bench_adapt_accuracy as B  # noqa: E402
import common as C  # noqa: E402
import independent_scanner as S  # noqa: E402
import realscans as R  # noqa: E402

SIX = ["right_eye_outer", "right_eye_inner", "left_eye_inner", "left_eye_outer", "upper_lip_top", "hairline"]
IBUG = [f"ibug{i:02d}" for i in range(1, 69)]
#: the commit before issue 19's texture work (the 512² atlas, flat tinted fill)
BEFORE = "d9c4f43"
POSES = {"leeperrysmith": (8.0, 3.0), "fran": (-5.0, -2.0)}


# ------------------------------------------------------------------------------------ cases
def make_cases(root: Path, n_ict: int) -> list:
    """``[(name, scan folder)]``: the two coloured real scans and ``n_ict`` ICT identities."""
    import bench_realscans as BR

    cases = []
    data = C.require_shared()
    for name in ("leeperrysmith", "fran"):
        scan = R.load(name, data)
        folder = root / name
        truth = BR.truth_of(scan)
        names = [n for n in SIX + IBUG if n in truth]
        S.scan(scan.vertices, scan.faces, scan.colors, folder, truth, names, pose=POSES[name],
               uv=scan.uv, texture=scan.texture)
        cases.append((name, folder))
    for case in B.ict_cases(n_ict, data)[:n_ict]:
        folder = root / case.name
        S.scan(case.vertices, case.faces, case.colors, folder, case.landmarks,
               [n for n in SIX + IBUG if n in case.landmarks], pose=(6.0, 3.0))
        cases.append((case.name, folder))
    return cases


def old_texture(commit: str):
    """``adapt/export/texture.py`` at ``commit`` as a module of its own."""
    src = subprocess.run(["git", "-C", str(HERE.parent), "show", f"{commit}:adapt/export/texture.py"],
                         capture_output=True, text=True, check=True).stdout
    path = Path(tempfile.mkdtemp(prefix="bench_resemblance_")) / "texture_before.py"
    path.write_text(src)
    spec = importlib.util.spec_from_file_location("texture_before", path)
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


def adapt(folder: Path, proto, bake=None):
    """The adapted head of a scan folder (its landmarks.json), with the pipeline's bake or ``bake``."""
    from adapt import pipeline as P
    from adapt.scan.folder import load_scan
    from adapt.scan.meshing import build_target

    scan = load_scan(folder)
    target = build_target(scan)
    pts, _ = P.read_points(scan, target)
    real = P.tx.bake
    try:
        if bake is not None:
            P.tx.bake = bake
        t = time.process_time()
        head = P.adapt_target(target, pts, proto)
        secs = time.process_time() - t
    finally:
        P.tx.bake = real
    return scan, target, head, secs


def before_bake(old):
    """The old module's ``bake`` under the new call (the old took no size, mask or correction)."""
    def bake(proto_uv, faces, scan_uv, scan_texture, proto_texture=None, size=None, feather=24, skin=None,
             confidence=None, valid=None, colour_correct=False, eyes=None):
        return old.bake(proto_uv, faces, scan_uv, scan_texture, proto_texture, feather=feather, skin=skin,
                        confidence=confidence)
    return bake


# ------------------------------------------------------------------------------ measuring
def scan_camera_view(scan, target, head, proto):
    """The head seen by the scanner's own (orthographic, along −z) rays, one per reflectance pixel:
    ``(rendered (h, w, 3), face mask (h, w))``."""
    from adapt.export import texture as tx
    from headfit.rays import RayScene

    h, w = scan.reflectance.shape[:2]
    pts = scan.points.reshape(-1, 3)
    ok = scan.valid.reshape(-1)
    R_, C_ = scan.points.shape[:2]
    rr, cc = np.mgrid[0:R_, 0:C_]
    A = np.asarray(scan.range_to_image, float)
    pix = np.column_stack([cc.ravel() + 0.5, rr.ravel() + 0.5, np.ones(R_ * C_)]) @ A.T
    M, *_ = np.linalg.lstsq(np.c_[pix[ok], np.ones(ok.sum())], pts[ok, :2], rcond=None)
    yy, xx = np.mgrid[0:h, 0:w]
    xy = np.c_[xx.ravel() + 0.5, yy.ravel() + 0.5, np.ones(h * w)] @ M
    head_v = C.apply(np.linalg.inv(np.asarray(head.scan_to_head, float)), np.asarray(head.vertices, float))
    z0 = max(head_v[:, 2].max(), np.nanmax(pts[:, 2])) + 100.0
    origins = np.c_[xy, np.full(h * w, z0)]
    dirs = np.tile([0.0, 0.0, -1.0], (h * w, 1))
    tri, t, bary = RayScene(head_v, np.asarray(head.faces, np.int64)).first(origins, dirs, 1e4)
    tri_s, t_s, _ = RayScene(np.asarray(target.vertices, float), np.asarray(target.faces, np.int64)).first(
        origins, dirs, 1e4)
    hit = (tri >= 0) & (tri_s >= 0)
    hit[hit] = np.abs(t[hit] - t_s[hit]) < 3.0  # the scan's own surface is where the head is
    F = np.asarray(head.faces, np.int64)
    face_v = np.asarray(proto.masks["face"], bool) & ~np.asarray(proto.masks["interior"], bool)
    face = hit & face_v[F[np.maximum(tri, 0)]].all(1)
    uv = np.einsum("nk,nkc->nc", bary[hit], np.asarray(head.uv, float)[F[tri[hit]]])
    img = np.zeros((h * w, 3), np.float32)
    img[hit] = tx.sample(head.texture, uv)
    return img.reshape(h, w, 3), face.reshape(h, w)


def ssim(a, b, mask, sigma: float = 1.5, L: float = 100.0) -> float:
    """SSIM (Wang et al. 2004, Gaussian window) of two single-channel images, averaged over ``mask``."""
    import cv2

    a, b = np.asarray(a, np.float64), np.asarray(b, np.float64)
    g = lambda x: cv2.GaussianBlur(x, (0, 0), sigma)  # noqa: E731
    mu_a, mu_b = g(a), g(b)
    va, vb, cov = g(a * a) - mu_a ** 2, g(b * b) - mu_b ** 2, g(a * b) - mu_a * mu_b
    c1, c2 = (0.01 * L) ** 2, (0.03 * L) ** 2
    s = ((2 * mu_a * mu_b + c1) * (2 * cov + c2)) / ((mu_a ** 2 + mu_b ** 2 + c1) * (va + vb + c2))
    return float(s[mask].mean())


def seam(head, proto, size=(512, 512)) -> dict | None:
    """:func:`adapt.export.texture.border_delta_e` of a head's atlas, the same way for every module."""
    import cv2

    from adapt.export import texture as tx

    atlas = cv2.resize(np.asarray(head.texture, np.float32), size[::-1], interpolation=cv2.INTER_AREA)
    tri, _, _ = tx.texel_map(proto.uv, proto.faces, size)
    F = np.asarray(proto.faces, np.int64)
    covered = tri >= 0
    ok_v = head.fitted & np.isfinite(head.scan_uv).all(1)
    seen = covered & ok_v[F[np.maximum(tri, 0)]].all(-1)
    skin_v = tx.skin_vertices(proto.masks, len(proto.vertices))
    skin = seen & skin_v[F[np.maximum(tri, 0)]].all(-1)
    idx = np.flatnonzero(skin)
    keep = np.zeros(skin.size, bool)
    keep[idx[tx.skin_pixels(atlas.reshape(-1, 3)[idx])]] = True
    ptex = cv2.resize(np.asarray(proto.texture, np.float32), size[::-1], interpolation=cv2.INTER_AREA)
    plain = np.linalg.norm(tx.to_lab(ptex) - tx.to_lab(np.median(ptex[covered], axis=0)), axis=-1) < 8
    return tx.border_delta_e(atlas, seen, keep.reshape(size), covered & plain, 24.0)


def measure(scan, target, head, proto) -> dict:
    from adapt.export import texture as tx

    img, face = scan_camera_view(scan, target, head, proto)
    refl = np.asarray(scan.reflectance, np.float32)
    la, lb = tx.to_lab(img), tx.to_lab(refl)
    de = np.linalg.norm(la - lb, axis=-1)
    s = seam(head, proto)
    t = head.report.get("texture", {})
    return {"de_face": float(de[face].mean()), "ssim_face": ssim(la[..., 0], lb[..., 0], face),
            "face_px": int(face.sum()), "seam_median": s["median"] if s else None,
            "seam_p90": s["p90"] if s else None, "tone": t.get("skin_tone"), "scalp": t.get("scalp"),
            "atlas": f"{head.texture.shape[1]}²", "work": t.get("work_size"), "view": img, "face": face}


# --------------------------------------------------------------------------------- output
def sheet(rows, refl, path: Path) -> None:
    """before / after rows: reflectance | front | three-quarter | profile."""
    import cv2

    from prototype.render import prepare, render

    tiles = []
    size = 320
    r = cv2.resize(np.asarray(refl, np.float32), (size, size), interpolation=cv2.INTER_AREA)
    r8 = (np.clip(r, 0, 1) * 255 + 0.5).astype(np.uint8)
    for label, head in rows:
        pre = prepare(head.meshes_for_render())
        views = [render(pre["meshes"], view=v, size=(size, size), prepared=pre)
                 for v in ("front", "three_quarter", "profile")]
        row = np.hstack([r8] + views)
        cv2.putText(row, label, (8, 24), cv2.FONT_HERSHEY_SIMPLEX, 0.7, (255, 255, 255), 2)
        tiles.append(row)
    path.parent.mkdir(parents=True, exist_ok=True)
    cv2.imwrite(str(path), cv2.cvtColor(np.vstack(tiles), cv2.COLOR_RGB2BGR))


def fmt(x, p=2):
    return "–" if x is None else (f"{x:.{p}f}" if isinstance(x, float) else str(x))


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--ict", type=int, default=2, help="ICT identities (default 2)")
    ap.add_argument("--before", default=BEFORE, help=f"git commit of the 'before' texture module (default {BEFORE})")
    ap.add_argument("--sheets", default=None, metavar="DIR", help="write side-by-side sheets here (outside the repo)")
    ap.add_argument("--out", default=str(HERE / "results" / "resemblance.md"))
    args = ap.parse_args(argv)
    if args.sheets and Path(args.sheets).resolve().is_relative_to(HERE.parent):
        raise SystemExit("--sheets must be outside the repository")
    from adapt.pipeline import load_prototype

    proto = load_prototype(None)
    old = old_texture(args.before)
    root = Path(tempfile.mkdtemp(prefix="bench_resemblance_"))
    rows = []
    for name, folder in make_cases(root, args.ict):
        heads = []
        for label, bake in (("before", before_bake(old)), ("after", None)):
            scan, target, head, secs = adapt(folder, proto, bake)
            m = measure(scan, target, head, proto)
            rows.append({"case": name, "variant": label, "adapt_cpu_s": secs, **m})
            heads.append((label, head))
            print(name, label, {k: v for k, v in rows[-1].items() if k not in ("view", "face")}, flush=True)
        if args.sheets:
            sheet(heads, scan.reflectance, Path(args.sheets) / f"{name}.png")
    write(rows, args)
    return 0


def write(rows, args) -> None:
    head = ["case", "variant", "atlas (work)", "face ΔE mean", "face SSIM (L*)", "face px",
            "seam ΔE median", "seam ΔE p90", "skin tone (RGB)", "scalp", "adapt_target CPU s"]
    lines = [f"# Texture resemblance — {datetime.datetime.now():%Y-%m-%d %H:%M}", "",
             f"`python benchmarks/bench_resemblance.py --ict {args.ict} --before {args.before}`. "
             "Independent scanner (orthographic, shaded reflectance), six + 68 true clicks. "
             "`before`: adapt/export/texture.py at " + args.before + "; `after`: this checkout. "
             "Face ΔE / SSIM: the head rendered unlit from the scan's own camera against the "
             "reflectance over the face; seam: CIE76 ΔE between filled and seen skin next to the "
             "border (target ≤ 5).", "",
             "| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    for r in rows:
        work = r["work"]
        atlas = r["atlas"] + (f" ({work[1]}²)" if work else "")
        tone = ", ".join(f"{c:.2f}" for c in r["tone"]) if r["tone"] else "–"
        lines.append("| " + " | ".join([r["case"], r["variant"], atlas, fmt(r["de_face"]), fmt(r["ssim_face"], 3),
                                        str(r["face_px"]), fmt(r["seam_median"]), fmt(r["seam_p90"]), tone,
                                        fmt(r["scalp"]),
                                        fmt(r["adapt_cpu_s"])]) + " |")
    Path(args.out).write_text("\n".join(lines) + "\n")
    print("\n".join(lines))


if __name__ == "__main__":
    sys.exit(main())
