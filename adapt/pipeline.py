"""The adaptation pipeline: scan folder → textured, rigged head → the output folder.

Stages (each timed in ``report["timings"]``): ``prototype`` (load, cached), ``load`` (scan
folder), ``mesh`` (F*), ``landmarks`` (read/suggest + lift), ``global`` (section 4.2),
``local`` (section 4.3 + blending), ``rig`` (rebinding, parts refit, landmarks), ``texture``
(eq 20 + atlas bake), ``outputs`` (files). ``total`` is the sum measured in-process around the
whole call (imports and interpreter start-up excluded).
"""

from __future__ import annotations

import dataclasses
import os
import time
from pathlib import Path

import numpy as np

import prototype as proto_mod
from adapt.export import outputs
from adapt.export import texture as tx
from adapt.fit import local
from adapt.fit.global_align import DEFAULT_METHOD, EYE_CORNERS, METHODS, align, apply, eye_centres
from adapt.fit.intersect import TargetIntersector
from adapt.fit.lips import LIP_POINTS, mouth_corners
from adapt.fit.profile import PROFILE_POINTS, profile_points
from adapt.head import Head
from adapt.scan.folder import load_scan
from adapt.scan.meshing import build_target
from headfit.atomic import check_output_dir
from headfit.errors import HeadfitError
from headfit.jsonio import jsonable
from headfit.units import mm_per_unit
from landmarks import auto
from landmarks.checks import check_head_size, check_lifted
from landmarks.io import Landmarks, read_landmarks
from landmarks.lift import Lifter, lift_landmarks
from landmarks.names import PAPER_SIX
from prototype.muscles import embed_points


_PROTO_CACHE: dict = {}


def load_prototype(prototype=None):
    """The prototype: an object is returned as is, a path is loaded (cached), None = the default."""
    if prototype is not None and not isinstance(prototype, (str, Path)):
        return prototype
    key = "default" if prototype is None else str(Path(prototype).resolve())
    if key in _PROTO_CACHE:
        return _PROTO_CACHE[key]

    try:
        p = proto_mod.load_default() if prototype is None else proto_mod.load(prototype)
    except HeadfitError:
        raise
    except (OSError, ValueError, KeyError, TypeError) as e:
        raise HeadfitError(f"cannot read the prototype ({type(e).__name__}: {e})", path=prototype) from None
    _PROTO_CACHE[key] = p
    return p


def _timer(timings, name, t0):
    t = time.perf_counter()
    timings[name] = timings.get(name, 0.0) + (t - t0)
    return t


# --------------------------------------------------------------------------- parts and rig
def place_parts(proto, head_vertices, to_head, bound=None, aligned_head=None) -> dict:
    """Carry the prototype's eyes, teeth and mouth socket over to the adapted skin.

    ``to_head`` maps prototype points to the globally aligned head (the global stage, no local
    fit). Eyes are re-centred on the rig's eye centres evaluated on the adapted skin and scaled
    by the adapted eye-contour size; teeth and the mouth socket follow the mean local
    displacement of the lips, so they stay behind them.
    """
    parts = {}
    if not getattr(proto, "parts", None):
        return parts
    V = np.asarray(head_vertices, float)
    A = np.asarray(aligned_head, float) if aligned_head is not None else np.asarray(to_head(proto.vertices), float)
    disp = V - A
    masks = getattr(proto, "masks", {}) or {}
    lm_new = proto.landmarks(V)
    lm_old = proto.landmarks(np.asarray(proto.vertices, float))

    def eye_size(lm, side):
        idx = range(37, 43) if side == "R" else range(43, 49)
        pts = [lm[f"ibug{i:02d}"] for i in idx if f"ibug{i:02d}" in lm]
        if len(pts) < 2:
            c = ("right_eye_outer", "right_eye_inner") if side == "R" else ("left_eye_outer", "left_eye_inner")
            pts = [lm[k] for k in c if k in lm]
        pts = np.asarray(pts, float)
        return float(np.linalg.norm(pts - pts.mean(0), axis=1).mean()) if len(pts) >= 2 else 1.0

    for name, p in proto.parts.items():
        pv = np.asarray(p.vertices, float)
        side = name[-1] if name.startswith("eye_") else None
        if side in ("L", "R"):
            c_old = pv.mean(0)
            if bound is not None and side in getattr(bound, "eye_centres", {}):
                c_new = np.asarray(bound.eye_centres[side], float)
                if getattr(proto, "_bound_proto", None) is not None:
                    c_old = np.asarray(proto._bound_proto.eye_centres[side], float)
            else:
                c_new = to_head(c_old[None])[0]
            k = eye_size(lm_new, side) / max(eye_size(lm_old, side), 1e-9)
            nv = c_new + k * (pv - c_old)
        else:
            m = None
            if name == "teeth_upper":
                m = masks.get("upper_lip")
            elif name == "teeth_lower":
                m = masks.get("lower_lip")
            else:
                a, b = masks.get("upper_lip"), masks.get("lower_lip")
                m = None if a is None or b is None else (np.asarray(a) | np.asarray(b))
            shift = disp[np.asarray(m, bool)].mean(0) if m is not None and np.any(m) else np.zeros(3)
            nv = to_head(pv) + shift
        parts[name] = dataclasses.replace(p, vertices=nv)
    return parts


SLITS = (("mouth_slit", "upper_lip", "lower_lip"),
         ("eye_opening", "upper_eyelid_L", "lower_eyelid_L"),
         ("eye_opening", "upper_eyelid_R", "lower_eyelid_R"))


def slit_bridges(proto) -> np.ndarray:
    """(K, 2) vertex pairs across the mouth slit and the eye openings (cached on the object).

    Each rim vertex of one side is paired with the nearest rim vertex of the other side, so the
    Laplacian ties the lips (and lids) together and they keep their opening instead of
    crossing when the fitted skin around them moves.
    """
    b = getattr(proto, "_slit_bridges", None)
    if b is not None:
        return b
    m = getattr(proto, "masks", {}) or {}
    V = np.asarray(proto.vertices, float)
    pairs = []
    for slit, up, lo in SLITS:
        if not all(k in m for k in (slit, up, lo)):
            continue
        s = np.asarray(m[slit], bool)
        a = np.flatnonzero(s & np.asarray(m[up], bool) & ~np.asarray(m[lo], bool))
        c = np.flatnonzero(s & np.asarray(m[lo], bool) & ~np.asarray(m[up], bool))
        if not len(a) or not len(c):
            continue
        d = np.linalg.norm(V[a][:, None] - V[c][None], axis=2)
        pairs += [(i, c[j]) for i, j in zip(a, d.argmin(1))]
        pairs += [(a[i], j) for j, i in zip(c, d.argmin(0))]
    b = np.unique(np.array(pairs, np.int64).reshape(-1, 2), axis=0) if pairs else np.zeros((0, 2), np.int64)
    try:
        object.__setattr__(proto, "_slit_bridges", b)
    except (AttributeError, TypeError):
        pass
    return b


def _relief_points(vertices, faces, lm, intersector=None) -> dict:
    """Points found on a surface's relief in the head frame: the midline profile's
    (:func:`adapt.fit.profile.profile_points`) and the mouth corners (:mod:`adapt.fit.lips`)."""
    lips = mouth_corners(vertices, faces, lm, intersector=intersector)
    st = lips.get("lips_stomion")
    return {**profile_points(vertices, faces, lm, intersector=intersector, stomion=None if st is None else st[1]),
            **lips}


def _proto_profile(proto) -> dict:
    """The prototype's relief points (:func:`_relief_points`, cached on the object)."""
    pp = getattr(proto, "_profile_points", None)
    if pp is None:
        pp = _relief_points(proto.vertices, proto.faces, proto.landmarks())
        try:
            object.__setattr__(proto, "_profile_points", pp)
        except (AttributeError, TypeError):
            pass
    return pp


EYE_CONTOURS = {"R": tuple(f"ibug{i:02d}" for i in range(37, 43)),
                "L": tuple(f"ibug{i:02d}" for i in range(43, 49))}


def refit_eyes(rig, proto, vertices, faces):
    """A copy of ``rig`` whose eyeball centres sit in the adapted eye openings.

    The prototype's eye centre keeps its place relative to the eye contour (iBUG 37–42 /
    43–48): ``c = mean(new contour) + k (c_proto − mean(prototype contour))`` with ``k`` the
    contour's size ratio; it is re-attached to the adapted skin so that the glTF writer, the
    previews and ``rig.json`` all pivot the eyes (gaze, lids) about the same point.

    Returns ``(rig, bound)``: the new rig and it bound to ``vertices`` (one binding only).
    """
    bp = _bound_prototype(proto)
    bound = rig.bind(vertices, faces)
    if bp is None or not getattr(rig, "eyes", None):
        return rig, bound
    lm_old = proto.landmarks()
    lm_new = proto.landmarks(vertices)
    # only the eyes change: a new Rig sharing everything else (a deep copy cost 4 ms a scan)
    out = dataclasses.replace(rig, eyes={s: dataclasses.replace(e) for s, e in rig.eyes.items()})
    scale = bound.scale
    sides, centres = [], []
    for s, eye in out.eyes.items():
        names = [n for n in EYE_CONTOURS.get(s, ()) if n in lm_old]
        if len(names) < 3 or s not in bp.eye_centres:
            continue
        P0 = np.array([lm_old[n] for n in names])
        P1 = np.array([lm_new[n] for n in names])
        k = np.sqrt(((P1 - P1.mean(0)) ** 2).sum(1).mean() / max(((P0 - P0.mean(0)) ** 2).sum(1).mean(), 1e-12))
        sides.append(s)
        centres.append(P1.mean(0) + k * (np.asarray(bp.eye_centres[s], float) - P0.mean(0)))
    if sides:  # both eyes in one call: one proximity index of the skin, not one per eye
        embedded = embed_points(np.array(centres), vertices, faces, scale=scale, normals=bound.normals)
        for s, sp in zip(sides, embedded):
            out.eyes[s].centre = sp
    # the binding depends on the eyes only through their centres: update it in place
    bound.rig = out
    bound.eye_centres = {s: bound._eval([e.centre])[0] for s, e in out.eyes.items()}
    return out, bound


def _bound_prototype(proto):
    """The prototype's own rig bound to its own skin (cached on the object)."""
    b = getattr(proto, "_bound_proto", None)
    if b is None and getattr(proto, "rig", None) is not None:
        b = proto.rig.bind(np.asarray(proto.vertices, float), np.asarray(proto.faces, np.int64))
        try:
            object.__setattr__(proto, "_bound_proto", b)
        except (AttributeError, TypeError):
            pass
    return b


# --------------------------------------------------------------------------- in memory
def _target_in(target, vertices, scan_to_frame):
    """F* as a :class:`adapt.fit.intersect.TargetIntersector` with ``vertices`` (F* moved into another
    frame by ``scan_to_frame``): rays are mapped into the scan-frame Embree scene that lifting
    built (``TargetMesh.ray_scene``) instead of building a scene of the moved copy."""
    own = getattr(target, "ray_scene", None)
    return TargetIntersector(vertices, target.faces, getattr(target, "uv", None),
                                   scene=own() if own is not None else None,
                                   to_scene=np.linalg.inv(scan_to_frame) if own is not None else None)


def adapt_target(target, points3d: dict, prototype=None, method: str | None = None, *,
                 texture: bool = True, timings: dict | None = None, warnings: list | None = None,
                 max_distance: float | None = None, profile: bool = True) -> Head:
    """Adapt the prototype to a target mesh F* with lifted landmarks (no files).

    Parameters
    ----------
    target : TargetMesh
        F* (scan frame and units).
    points3d : dict
        Landmarks on F* (scan frame and units), at least the paper's six or ≥ 4 iBUG points.
    prototype : Prototype or path, optional
    method : {"paper", "similarity", "rbf"}, optional
        Global adaptation; default :data:`adapt.fit.global_align.DEFAULT_METHOD`.
    texture : bool
        Bake the scan texture into the atlas (else the prototype's texture is kept).
    profile : bool
        ``rbf`` only: add midline-profile points (:func:`adapt.fit.profile.profile_points`)
        for nose and chin when no click covers them.

    Returns
    -------
    Head
        In the head frame (mm); ``scan_to_head`` maps the scan onto it; ``report`` holds counts,
        residuals and the method.
    """
    timings = {} if timings is None else timings
    warnings = [] if warnings is None else warnings
    t = time.perf_counter()
    proto = load_prototype(prototype)
    t = _timer(timings, "prototype", t)
    method = method or DEFAULT_METHOD
    if method not in METHODS:
        raise HeadfitError(f"unknown method {method!r}; choose one of {', '.join(METHODS)}")
    units = getattr(target, "units", "mm") or "mm"
    k = mm_per_unit(units)
    check_head_size(points3d, units)

    lm_p = proto.landmarks()
    pts = {n: np.asarray(p, float) for n, p in points3d.items() if n in lm_p}
    ignored = sorted(set(points3d) - set(pts))
    if ignored:
        warnings.append(f"landmarks unknown to the prototype ignored: {', '.join(ignored)}")
    if method == "paper" and not all(n in pts for n in PAPER_SIX):
        missing = [n for n in PAPER_SIX if n not in pts]
        raise HeadfitError(f"method 'paper' needs the six paper landmarks; missing {', '.join(missing)}")
    al = align(lm_p, pts, proto.vertices, method=method, mm_per_unit=k, proto_faces=proto.faces)
    clicked = dict(pts)
    used_profile = []
    relief_frame = None  # (scan → frame, F* there, its intersector): reused by the local fit
    if method == "rbf" and profile:
        # Beyond the clicks: midline profile points (nasion, nose tip, subnasale, lower lip, chin)
        # and the mouth corners, found by the same geometric rule on prototype and scan, for the
        # features no click covers.
        pp = _proto_profile(proto)
        S2H = al.scan_to_head
        lt_h = {n: apply(S2H, p) for n, p in pts.items()}
        # the relief rules measure from the eye corners and the lip top: where one was not
        # clicked (or could not be lifted), the similarity-aligned prototype's stands in
        lt_h = {**{n: apply(al.proto_to_frame, lm_p[n]) for n in (*EYE_CORNERS, "upper_lip_top") if n in lm_p}, **lt_h}
        tv_h = apply(S2H, np.asarray(target.vertices, float))
        relief_frame = (S2H, tv_h, _target_in(target, tv_h, S2H))
        tp = _relief_points(tv_h, target.faces, lt_h, intersector=relief_frame[2])
        H2S = np.linalg.inv(S2H)
        extra = {n: apply(H2S, tp[n]) for n, ib in {**PROFILE_POINTS, **LIP_POINTS}.items()
                 if n in tp and n in pp and ib not in pts}
        if extra:
            used_profile = sorted(extra)
            lm_p = {**lm_p, **{n: pp[n] for n in extra}}
            pts = {**pts, **extra}
            al = align(lm_p, pts, proto.vertices, method=method, mm_per_unit=k, proto_faces=proto.faces)
    if method == "rbf" and al.warp is None:
        warnings.append("the landmarks disagree too much for an RBF pre-warp without folds; similarity only")
    if al.params.get("outliers"):
        warnings.append(f"landmarks rejected as outliers by the robust similarity: {', '.join(al.params['outliers'])}")
    skin0 = np.asarray(proto.vertices, float)
    faces = np.asarray(proto.faces, np.int64)
    aligned = al.prototype_in_frame(skin0)
    t = _timer(timings, "global", t)

    if relief_frame is not None and np.array_equal(relief_frame[0], al.scan_to_frame):
        _, tv, tgt = relief_frame  # the relief points' similarity is the clicks' alone: same frame
    else:
        tv = al.scan_in_frame(np.asarray(target.vertices, float))
        tgt = _target_in(target, tv, al.scan_to_frame)
    masks = getattr(proto, "masks", {}) or {}
    interior = np.asarray(masks.get("interior", np.zeros(len(skin0), bool)), bool)
    scale = float(np.linalg.norm(eye_centres(lm_p)[0] - eye_centres(lm_p)[1])) if "right_eye_outer" in lm_p else 60.0
    s_head = float(np.linalg.norm(eye_centres({n: apply(al.proto_to_frame, lm_p[n]) for n in lm_p})[0]
                                  - eye_centres({n: apply(al.proto_to_frame, lm_p[n]) for n in lm_p})[1])) / scale
    md = max_distance if max_distance is not None else 0.3 * scale * s_head
    # folds are judged against the prototype under the affine part of the alignment
    M = al.proto_to_frame[:3, :3]
    ref = local.face_normals(skin0, faces) @ np.linalg.inv(M) * np.sign(np.linalg.det(M))
    # the rims of the mouth slit and the eye openings are grazed by their rays, which may
    # meet the opposite lip or lid: they follow their neighbours instead, so the slits stay open
    rims = np.zeros(len(skin0), bool)
    for name in ("mouth_slit", "eye_opening"):
        if name in masks:
            rims |= np.asarray(masks[name], bool)
    # the clicked landmarks stay on the clicks: their triangles' corners are anchored where the
    # aligned prototype puts them, shifted by what is left between landmark and click
    lt_frame = {n: al.scan_in_frame(np.asarray(p, float)[None])[0] for n, p in clicked.items()}
    lm_aligned = proto.landmarks(aligned)
    a_idx, a_goal = [], []
    # (the six of the paper only, and not for the paper's own method: anchoring every iBUG
    # click fights the fit and crumples the skin between close clicks)
    for n, q in lt_frame.items():
        if method != "paper" and n in PAPER_SIX and n in proto.landmark_tri and n in lm_aligned:
            tri_v = faces[proto.landmark_tri[n][0]]
            a_idx += list(tri_v)
            a_goal += list(aligned[tri_v] + (q - lm_aligned[n]))
    anchors = (np.array(a_idx, np.int64), np.array(a_goal, float).reshape(-1, 3))
    fit = local.adapt_local(aligned, faces, tgt, al.axis, interior=interior, free=rims, max_distance=md,
                            ref_normals=ref, bridges=slit_bridges(proto), anchors=anchors)
    V = apply(al.frame_to_head, fit.vertices)
    t = _timer(timings, "local", t)

    # rig carry-over: rebinding the skin-relative rig, eyes/teeth refit, landmarks re-evaluated
    def to_head(p):
        return apply(al.frame_to_head, al.prototype_in_frame(np.asarray(p, float)))

    rig = getattr(proto, "rig", None)
    head = Head(vertices=V, faces=faces, uv=np.asarray(proto.uv, float), texture=getattr(proto, "texture", None),
                parts={}, rig=rig, landmarks={}, masks=dict(masks), scan_to_head=al.scan_to_head,
                units="mm", name=getattr(proto, "name", "head"), scan_uv=fit.scan_uv,
                scan_texture=getattr(target, "texture", None), fitted=fit.fitted)
    bound = None
    if rig is not None:
        head.rig, bound = refit_eyes(rig, proto, V, faces)
        object.__setattr__(head, "_bound", bound)
    head.parts = place_parts(proto, V, to_head, bound, apply(al.frame_to_head, aligned))
    head.landmarks = {n: np.asarray(p, float) for n, p in proto.landmarks(V).items()}
    t = _timer(timings, "rig", t)

    tex_info = {}
    if texture and getattr(target, "texture", None) is not None:
        skin = None
        if "face" in masks:
            skin = np.asarray(masks["face"], bool) & ~interior
        # trust the scan colour less where the scanner saw the skin at a grazing angle
        fwd = np.linalg.inv(al.frame_to_head)[:3, :3] @ np.array([0.0, 0.0, 1.0])
        ok = fit.tri >= 0
        conf = np.zeros(len(V))
        tn = tgt.normals[fit.tri[ok]]
        facing = tn @ fwd
        if np.median(facing) < 0:
            facing = -facing
        conf[ok] = np.clip((facing - 0.45) / 0.4, 0, 1)
        head.texture, tex_info = tx.bake(proto.uv, faces, fit.scan_uv, target.texture,
                                         getattr(proto, "texture", None), skin=skin, confidence=conf)
    t = _timer(timings, "texture", t)

    # residuals at the landmarks: adapted prototype landmark vs the lifted one (mm)
    inv = np.linalg.inv(al.scan_to_head)
    lres = {}
    for n, p in clicked.items():
        q = apply(al.scan_to_head, p)
        lres[n] = float(np.linalg.norm(head.landmarks[n] - q))
    res = fit.residual if fit.residual is not None and len(fit.residual) else np.zeros(1)
    head.report = {
        "method": method,
        "counts": {**fit.counts, "skin_vertices": int(len(V)), "skin_triangles": int(len(faces)),
                   "target_vertices": int(len(target.vertices)), "target_triangles": int(len(target.faces))},
        "landmark_residuals_mm": lres,
        "landmark_residual_mean_mm": float(np.mean(list(lres.values()))) if lres else None,
        "landmark_residual_inlier_mean_mm": float(np.mean([lres[n] for n in al.inliers if n in lres]))
        if any(n in lres for n in al.inliers) else None,
        "fit_residual_mm": {"mean": float(np.mean(res)), "median": float(np.median(res)),
                            "p95": float(np.percentile(res, 95)), "max": float(np.max(res))},
        "max_distance_mm": float(md),
        "scan_to_head": al.scan_to_head.tolist(),
        "head_to_scan": inv.tolist(),
        "alignment": {"method": al.method, "inliers": al.inliers, "profile_points": used_profile,
                      **jsonable(al.params)},
        "texture": tex_info,
        "warnings": warnings,
    }
    return head


# --------------------------------------------------------------------------- files
def read_points(scan, target, landmarks_file=None, auto_landmarks=False, warnings=None):
    """Landmarks of a scan: the given file, the folder's landmarks.json, or suggestions; lifted."""
    warnings = [] if warnings is None else warnings
    if auto_landmarks and landmarks_file is None:
        sug = auto.suggest(scan.reflectance)
        name = Path(scan.files.get("reflectance", "reflectance.png")).name
        lm = Landmarks(image=name, points=dict(sug.points), extra={"suggested": True})
        if sug.low_confidence:
            warnings.append(f"low-confidence suggested landmarks: {', '.join(sug.low_confidence)}")
    else:
        f = landmarks_file if landmarks_file is not None else (
            scan.files.get("landmarks") or Path(scan.folder) / "landmarks.json")
        if landmarks_file is None and not Path(f).exists():
            raise HeadfitError("no landmarks.json in the scan folder (click them with `headfit click`, "
                               "or pass --landmarks FILE or --auto-landmarks)", path=scan.folder)
        lm = read_landmarks(f)  # refuses names given twice (json would keep the last silently)
    if not (auto_landmarks and landmarks_file is None):
        pts, w = lift_landmarks(target, lm, required=PAPER_SIX)
        warnings.extend(w)
        return pts, lm
    # Suggested points off the scan (the jaw line beyond the silhouette, say) are dropped with
    # a warning rather than stopping the run; the paper's six must lift.
    lifter = Lifter(target, where="suggested landmarks")
    pts, dropped = {}, []
    for name, xy in lm.points.items():
        try:
            P, w = lifter.lift(name, xy, "cylindrical")
        except HeadfitError:
            if name in PAPER_SIX:
                raise
            dropped.append(name)
            continue
        pts[name] = P
        if w:
            warnings.append(w)
    if dropped:
        warnings.append(f"{len(dropped)} suggested landmarks off the scan dropped: {', '.join(dropped)}")
    return pts, lm


def _prototype_label(prototype) -> str:
    """How report.json names the prototype: its path, "default", or an object's name (not its
    repr, which prints every array and costs more than the adaptation)."""
    if prototype is None or isinstance(prototype, (str, Path)):
        return str(prototype or "default")
    return str(getattr(prototype, "name", None) or type(prototype).__name__)


def adapt_scan(scan_dir, out_dir, prototype=None, landmarks_file=None, auto_landmarks=False,
               method=None, preview: bool = True) -> dict:
    """Adapt the prototype to one scan folder and write ``out_dir`` atomically.

    Writes ``head.glb``, ``head.obj`` + ``head.mtl`` + ``head_texture.png``, ``rig.json``,
    ``landmarks3d.json``, ``report.json`` and ``preview.png`` (see :mod:`adapt.export.outputs`).

    Returns
    -------
    dict
        The report (also written to ``report.json``).

    Raises
    ------
    HeadfitError
        Bad scan, landmarks or prototype; nothing is written then.
    """
    return _adapt_scan(scan_dir, out_dir, prototype, landmarks_file, auto_landmarks, method, preview)


def _adapt_scan(scan_dir, out_dir, prototype, landmarks_file, auto_landmarks, method, preview) -> dict:
    t_start = time.perf_counter()
    timings: dict = {}
    warnings: list = []
    # the output rule before any work: a refused OUT costs the user no wait
    inputs = [scan_dir, landmarks_file] + ([prototype] if isinstance(prototype, (str, os.PathLike)) else [])
    check_output_dir(out_dir, inputs, kind=outputs.KIND, parents=True)
    t = time.perf_counter()
    proto = load_prototype(prototype)
    t = _timer(timings, "prototype", t)
    scan = load_scan(scan_dir)
    t = _timer(timings, "load", t)
    target = build_target(scan)
    t = _timer(timings, "mesh", t)
    pts, lm = read_points(scan, target, landmarks_file, auto_landmarks, warnings)
    check_lifted(pts, target, lm, scan)  # the checks `headfit landmarks check` runs too
    t = _timer(timings, "landmarks", t)
    head = adapt_target(target, pts, proto, method, timings=timings, warnings=warnings)
    t = time.perf_counter()
    rep = head.report
    rep["inputs"] = {"scan": str(Path(scan_dir)), "landmarks": str(landmarks_file or lm.where()),
                     "auto_landmarks": bool(auto_landmarks), "prototype": _prototype_label(prototype),
                     "method": rep["method"], "units": target.units,
                     "landmark_names": sorted(pts)}
    rep["target"] = jsonable(getattr(target, "report", {}))
    rep["timings"] = timings
    outputs.write_outputs(head, out_dir, units=target.units, timings=timings, t_start=t_start, preview=preview,
                          inputs=inputs)
    return rep
