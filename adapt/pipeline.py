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
from adapt.export import eyes, normalmap
from adapt.export import outputs
from adapt.export import texture as tx
from adapt.fit import local, refine
from adapt.fit.brows import BROW_POINTS, brow_points, prior_points
from adapt.fit.global_align import DEFAULT_METHOD, EYE_CORNERS, METHODS, align, apply, eye_centres
from adapt.fit.intersect import TargetIntersector
from adapt.fit.lips import LIP_POINTS, mouth_corners
from adapt.fit.lod import check_lod, head_lod
from adapt.fit.profile import PROFILE_POINTS, profile_points
from adapt.head import Head, bind_rig
from adapt.points import read_points
from adapt.scan.folder import load_scan
from adapt.scan.meshing import build_target
from headfit.atomic import check_output_dir
from headfit.errors import HeadfitError
from headfit.jsonio import jsonable
from headfit.memo import LRU, content_key
from headfit.triangles import unit_face_normals
from headfit.units import mm_per_unit
from landmarks.checks import OUTER_EYES_MM, check_head_size, check_lifted, units_from_eyes
from landmarks.names import PAPER_SIX, REQUIRED
from prototype.surface_points import embed_points


#: Loaded prototypes, by what identifies one: ``"default"`` or the folder's resolved path with
#: the modification stamps of its files (an asset folder rebuilt in place is read again).
_PROTOTYPES = LRU(4)


def _prototype_key(folder: Path) -> tuple:
    """The cache key of a prototype folder: its resolved path and its files' (mtime, size)."""
    stamps = []
    for name in ("prototype.json", "arrays.npz"):
        try:
            st = (folder / name).stat()
            stamps.append((st.st_mtime_ns, st.st_size))
        except OSError:
            stamps.append(None)
    return (str(folder.resolve()), *stamps)


def load_prototype(prototype=None):
    """The prototype: an object is returned as is, a path is loaded (cached), None = the default."""
    if prototype is not None and not isinstance(prototype, (str, Path)):
        return prototype
    key = "default" if prototype is None else _prototype_key(Path(prototype))
    return _PROTOTYPES.get(key, lambda: _read_prototype(prototype))


def _read_prototype(prototype):
    """Read the default prototype (None) or the asset folder ``prototype``; one-line errors."""
    try:
        return proto_mod.load_default() if prototype is None else proto_mod.load(prototype)
    except HeadfitError:
        raise
    except (OSError, ValueError, KeyError, TypeError) as e:
        raise HeadfitError(f"cannot read the prototype ({type(e).__name__}: {e})", path=prototype) from None


def _timer(timings, name, t0):
    t = time.perf_counter()
    timings[name] = timings.get(name, 0.0) + (t - t0)
    return t


# --------------------------------------------------------------------------- parts and rig
def _eye_size(landmarks, side) -> float:
    """Mean distance of an eye's contour points (iBUG 37–42 / 43–48, else its two corners) from
    their centre: the eye's size, to scale an eyeball by."""
    contour = range(37, 43) if side == "R" else range(43, 49)
    points = [landmarks[f"ibug{i:02d}"] for i in contour if f"ibug{i:02d}" in landmarks]
    if len(points) < 2:
        corners = ("right_eye_outer", "right_eye_inner") if side == "R" else ("left_eye_outer", "left_eye_inner")
        points = [landmarks[k] for k in corners if k in landmarks]
    points = np.asarray(points, float)
    return float(np.linalg.norm(points - points.mean(0), axis=1).mean()) if len(points) >= 2 else 1.0


def _lip_mask(masks, part_name):
    """The lip vertices a mouth part follows: the upper lip for the upper teeth, the lower lip
    for the lower teeth and the tongue, both for the mouth socket (None without the masks)."""
    if part_name == "teeth_upper":
        return masks.get("upper_lip")
    if part_name in ("teeth_lower", "tongue"):
        return masks.get("lower_lip")
    upper, lower = masks.get("upper_lip"), masks.get("lower_lip")
    return None if upper is None or lower is None else (np.asarray(upper) | np.asarray(lower))


def place_parts(proto, head_vertices, to_head, bound=None, aligned_head=None, proto_bound=None) -> dict:
    """Carry the prototype's eyes, teeth and mouth socket over to the adapted skin.

    ``to_head`` maps prototype points to the globally aligned head (the global stage, no local
    fit). Eyes are re-centred on the rig's eye centres evaluated on the adapted skin and scaled
    by the adapted eye-contour size; teeth and the mouth socket follow the mean local
    displacement of the lips, so they stay behind them.
    """
    parts = {}
    if not getattr(proto, "parts", None):
        return parts
    skin = np.asarray(head_vertices, float)
    aligned = np.asarray(aligned_head, float) if aligned_head is not None else np.asarray(to_head(proto.vertices), float)
    local_shift = skin - aligned
    masks = getattr(proto, "masks", {}) or {}
    lm_head = proto.landmarks(skin)
    lm_proto = proto.landmarks(np.asarray(proto.vertices, float))
    if bound is None:
        proto_bound = None
    elif proto_bound is None:
        proto_bound = _bound_prototype(proto)

    for name, part in proto.parts.items():
        part_vertices = np.asarray(part.vertices, float)
        side = name[-1] if name.startswith("eye_") else None
        if side in ("L", "R"):
            centre_proto = part_vertices.mean(0)
            if bound is not None and side in getattr(bound, "eye_centres", {}):
                centre_head = np.asarray(bound.eye_centres[side], float)
                if proto_bound is not None:
                    centre_proto = np.asarray(proto_bound.eye_centres[side], float)
            else:
                centre_head = to_head(centre_proto[None])[0]
            size_ratio = _eye_size(lm_head, side) / max(_eye_size(lm_proto, side), 1e-9)
            placed = centre_head + size_ratio * (part_vertices - centre_proto)
        else:
            lips = _lip_mask(masks, name)
            shift = local_shift[np.asarray(lips, bool)].mean(0) if lips is not None and np.any(lips) else np.zeros(3)
            placed = to_head(part_vertices) + shift
        parts[name] = dataclasses.replace(part, vertices=placed)
    return parts


SLITS = (("mouth_slit", "upper_lip", "lower_lip"),
         ("eye_opening", "upper_eyelid_L", "lower_eyelid_L"),
         ("eye_opening", "upper_eyelid_R", "lower_eyelid_R"))

#: slit bridges by the content of the skin and the masks they come from
_BRIDGES = LRU(4)


def slit_bridges(proto) -> np.ndarray:
    """(K, 2) vertex pairs across the mouth slit and the eye openings (cached by content).

    Each rim vertex of one side is paired with the nearest rim vertex of the other side, so the
    Laplacian ties the lips (and lids) together and they keep their opening instead of
    crossing when the fitted skin around them moves.
    """
    masks = getattr(proto, "masks", {}) or {}
    skin = np.asarray(proto.vertices, float)
    slits = [names for names in SLITS if all(k in masks for k in names)]
    key = content_key(skin, *(np.asarray(masks[k], bool) for names in slits for k in names))
    return _BRIDGES.get(key, lambda: _slit_pairs(skin, masks, slits))


def _slit_pairs(skin, masks, slits) -> np.ndarray:
    """:func:`slit_bridges` computed: for each ``(slit, upper, lower)`` mask triple, the rim
    vertices of either side paired with their nearest on the other."""
    pairs = []
    for slit, upper, lower in slits:
        in_slit = np.asarray(masks[slit], bool)
        upper_rim = np.flatnonzero(in_slit & np.asarray(masks[upper], bool) & ~np.asarray(masks[lower], bool))
        lower_rim = np.flatnonzero(in_slit & np.asarray(masks[lower], bool) & ~np.asarray(masks[upper], bool))
        if not len(upper_rim) or not len(lower_rim):
            continue
        dist = np.linalg.norm(skin[upper_rim][:, None] - skin[lower_rim][None], axis=2)
        pairs += [(i, lower_rim[j]) for i, j in zip(upper_rim, dist.argmin(1))]
        pairs += [(upper_rim[i], j) for j, i in zip(lower_rim, dist.argmin(0))]
    return np.unique(np.array(pairs, np.int64).reshape(-1, 2), axis=0) if pairs else np.zeros((0, 2), np.int64)


def _relief_points(vertices, faces, lm, intersector=None, texture=None) -> dict:
    """Points found on a surface's relief in the head frame: the midline profile's
    (:func:`adapt.fit.profile.profile_points`) and the mouth corners (:mod:`adapt.fit.lips`,
    checked against the lips' colour where the surface has a ``texture``)."""
    lips = mouth_corners(vertices, faces, lm, intersector=intersector, texture=texture)
    stomion = lips.get("lips_stomion")
    return {**profile_points(vertices, faces, lm, intersector=intersector,
                             stomion=None if stomion is None else stomion[1]),
            **lips}


#: the prototype's relief points by the content of its skin and landmarks
_PROTO_RELIEF = LRU(4)


def _proto_profile(proto, lm_proto) -> dict:
    """The prototype's relief points (:func:`_relief_points`; ``lm_proto`` its landmarks),
    cached by content."""
    key = content_key(proto.vertices, proto.faces, np.array(list(lm_proto)),
                      np.array([lm_proto[n] for n in lm_proto], float).reshape(-1, 3))
    return _PROTO_RELIEF.get(key, lambda: _relief_points(proto.vertices, proto.faces, lm_proto))


EYE_CONTOURS = {"R": tuple(f"ibug{i:02d}" for i in range(37, 43)),
                "L": tuple(f"ibug{i:02d}" for i in range(43, 49))}


def refit_eyes(rig, proto, vertices, faces, proto_bound=None):
    """A copy of ``rig`` whose eyeball centres sit in the adapted eye openings.

    The prototype's eye centre keeps its place relative to the eye contour (iBUG 37–42 /
    43–48): ``c = mean(new contour) + k (c_proto − mean(prototype contour))`` with ``k`` the
    contour's size ratio; it is re-attached to the adapted skin so that the glTF writer, the
    previews and ``rig.json`` all pivot the eyes (gaze, lids) about the same point.

    ``proto_bound``: the prototype's own rig bound to its skin, when the caller has it.
    Returns ``(rig, bound)``: the new rig and it bound to ``vertices`` (one binding only).
    """
    proto_bound = _bound_prototype(proto) if proto_bound is None else proto_bound
    bound = rig.bind(vertices, faces)
    if proto_bound is None or not getattr(rig, "eyes", None):
        return rig, bound
    lm_proto = proto.landmarks()
    lm_head = proto.landmarks(vertices)
    # only the eyes change: a new Rig sharing everything else, not a deep copy of it
    out = dataclasses.replace(rig, eyes={side: dataclasses.replace(e) for side, e in rig.eyes.items()})
    sides, centres = [], []
    for side in out.eyes:
        names = [n for n in EYE_CONTOURS.get(side, ()) if n in lm_proto]
        if len(names) < 3 or side not in proto_bound.eye_centres:
            continue
        contour_proto = np.array([lm_proto[n] for n in names])
        contour_head = np.array([lm_head[n] for n in names])
        size_ratio = np.sqrt(((contour_head - contour_head.mean(0)) ** 2).sum(1).mean()
                             / max(((contour_proto - contour_proto.mean(0)) ** 2).sum(1).mean(), 1e-12))
        sides.append(side)
        centres.append(contour_head.mean(0)
                       + size_ratio * (np.asarray(proto_bound.eye_centres[side], float) - contour_proto.mean(0)))
    if sides:  # both eyes in one call: one proximity index of the skin, not one per eye
        embedded = embed_points(np.array(centres), vertices, faces, scale=bound.scale, normals=bound.normals)
        for side, surface_point in zip(sides, embedded):
            out.eyes[side].centre = surface_point
    # the binding depends on the eyes only through their centres: update it in place
    bound.rig = out
    bound.eye_centres = {side: bound._eval([e.centre])[0] for side, e in out.eyes.items()}
    return out, bound


def _bound_prototype(proto):
    """The prototype's own rig bound to its own skin (cached by content, :func:`adapt.head.bind_rig`)."""
    if getattr(proto, "rig", None) is None:
        return None
    return bind_rig(proto.rig, np.asarray(proto.vertices, float), np.asarray(proto.faces, np.int64))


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
                 max_distance: float | None = None, profile: bool = True, dense: bool = True,
                 texture_size: int | None = None, colour_correct: bool = False, normal_map: bool = True,
                 lod: int = 0) -> Head:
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
    texture_size : int, optional
        The atlas side (:func:`adapt.export.texture.check_texture_size`; default
        :data:`adapt.export.texture.DEFAULT_ATLAS`).
    colour_correct : bool
        Exposure / white balance of the scan's colour from the sclera or the skin
        (:func:`adapt.export.texture.colour_gain`), reported under ``texture``.
    normal_map : bool
        Bake F*'s relief into ``head.normal_map`` (:func:`adapt.export.normalmap.bake`),
        reported under ``normal_map``.
    lod : int
        The exported skin's level of detail, 0–2 (``head.lod``, :func:`adapt.fit.lod.head_lod`).
    profile : bool
        ``rbf`` only: add midline-profile points (:func:`adapt.fit.profile.profile_points`)
        for nose and chin when no click covers them.
    dense : bool
        Register the aligned prototype onto F* densely (:func:`adapt.fit.refine.refine`)
        before the ray cast, so features between the landmarks land on the scan's (not for
        ``paper``, which stays the paper's method).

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
    texture_size, lod = tx.check_texture_size(tx.DEFAULT_ATLAS if texture_size is None else texture_size), check_lod(lod)
    units = getattr(target, "units", "mm") or "mm"
    scale = mm_per_unit(units)
    lm_proto, clicked = _known_landmarks(proto, points3d, method, units, warnings)
    glob = _global_stage(proto, target, lm_proto, clicked, method, scale, profile, warnings)
    aligned = glob.alignment.prototype_in_frame(np.asarray(proto.vertices, float))
    t = _timer(timings, "global", t)

    target_frame = _target_frame(target, glob)
    start = aligned
    dense = dense and method != "paper"  # the paper's method stays the paper's
    if dense:
        refined = _refine_stage(proto, glob, target_frame, aligned, clicked)
        start = refined.vertices
        refine_counts = refined.counts
    t = _timer(timings, "refine", t)
    fit, fit_max_distance = _local_stage(proto, glob, target_frame, start, clicked, method, max_distance)
    if dense and fit.counts.get("flipped", 0):
        # the refined start left folds the local fit could not relax: the fit from the aligned
        # prototype instead, when it has fewer (a scan with surfaces inside the mouth, say)
        plain, _ = _local_stage(proto, glob, target_frame, aligned, clicked, method, max_distance)
        if plain.counts.get("flipped", 0) < fit.counts["flipped"]:
            warnings.append(f"the dense refinement left {fit.counts['flipped']} triangles turned over; "
                            "the head is fitted without it")
            fit, refine_counts = plain, {**refine_counts, "used": False}
    if dense:
        fit.counts["refine"] = refine_counts
    head_vertices = apply(glob.alignment.frame_to_head, fit.vertices)
    t = _timer(timings, "local", t)

    head = _carry_rig(proto, glob.alignment, fit, head_vertices, apply(glob.alignment.frame_to_head, aligned), target)
    t = _timer(timings, "rig", t)

    tex_info = {}
    if texture and getattr(target, "texture", None) is not None:
        tex_info = _texture_stage(proto, glob, fit, target_frame, target, head, texture_size, colour_correct)
    t = _timer(timings, "texture", t)
    head.normal_map, nm_info = _bake_normal_map(proto, fit, target_frame, target, texture_size) if normal_map \
        else (None, {"baked": False})
    t = _timer(timings, "normal_map", t)

    head.report = _report(head, glob, fit, target, clicked, method, fit_max_distance, tex_info, warnings)
    head.report["normal_map"] = nm_info
    head.lod = head_lod(head, lod, target_frame, np.linalg.inv(glob.alignment.frame_to_head), timings)
    return head


def _known_landmarks(proto, points3d, method, units, warnings):
    """``(the prototype's landmarks, the clicks it knows)``: unknown names dropped with a
    warning, a head of implausible size and ``paper`` without its six refused."""
    check_head_size(points3d, units)
    lm_proto = proto.landmarks()
    known = {n: np.asarray(p, float) for n, p in points3d.items() if n in lm_proto}
    ignored = sorted(set(points3d) - set(known))
    if ignored:
        warnings.append(f"landmarks unknown to the prototype ignored: {', '.join(ignored)}")
    if method == "paper" and not all(n in known for n in PAPER_SIX):
        missing = [n for n in PAPER_SIX if n not in known]
        raise HeadfitError(f"method 'paper' needs the six paper landmarks; missing {', '.join(missing)}")
    if "hairline" not in known and all(n in known for n in REQUIRED):
        warnings.append("no hairline landmark: the head's height comes from the eyes and the upper lip "
                        "(the facial-thirds estimate)")
    return lm_proto, known


@dataclasses.dataclass
class _GlobalStage:
    """What the global stage hands on: the alignment, the landmark pairs it used (clicks and
    relief points), the relief points used, and F* moved into the frame of the relief points'
    search as ``(scan → frame, F* vertices there, its intersector)`` or None."""

    alignment: object
    lm_proto: dict
    lm_target: dict
    relief_used: list
    relief_frame: tuple | None


def _global_stage(proto, target, lm_proto, clicked, method, scale, profile, warnings) -> _GlobalStage:
    """Section 4.2 (or the similarity / RBF alignment), with the relief points for ``rbf``;
    ``scale``: millimetres per scan unit."""
    alignment = align(lm_proto, clicked, proto.vertices, method=method, mm_per_unit=scale, proto_faces=proto.faces)
    glob = _GlobalStage(alignment, lm_proto, clicked, [], None)
    if method == "rbf" and profile:
        glob = _with_relief_points(proto, target, glob, scale)
    if method == "rbf" and glob.alignment.warp is None:
        warnings.append("the landmarks disagree too much for an RBF pre-warp without folds; similarity only")
    if glob.alignment.params.get("outliers"):
        warnings.append("landmarks rejected as outliers by the robust similarity: "
                        f"{', '.join(glob.alignment.params['outliers'])}")
    hairline = glob.alignment.params.get("hairline") or {}
    if hairline.get("used") == "estimate":
        change = hairline["scale_with_click"] / hairline["scale_without"] - 1.0
        warnings.append(f"the clicked hairline lies {hairline['distance_mm']:.0f} mm from where the eyes and the "
                        f"upper lip put it (the facial-thirds estimate) and would have scaled the head by "
                        f"{100 * change:+.0f}%: the estimate was used (a receding hairline, a fringe?)")
    return glob


def _with_relief_points(proto, target, glob: _GlobalStage, scale) -> _GlobalStage:
    """Beyond the clicks: midline profile points (nasion, nose tip, subnasale, lower lip, chin)
    and the mouth corners, found by the same geometric rule on prototype and scan, for the
    features no click covers; the alignment redone with them."""
    alignment, lm_proto, clicked = glob.alignment, glob.lm_proto, glob.lm_target
    proto_relief = _proto_profile(proto, lm_proto)
    scan_to_head = alignment.scan_to_head
    clicked_head = {n: apply(scan_to_head, p) for n, p in clicked.items()}
    # the relief rules measure from the eye corners and the lip top: where one was not
    # clicked (or could not be lifted), the similarity-aligned prototype's stands in
    clicked_head = {**{n: apply(alignment.proto_to_frame, lm_proto[n]) for n in (*EYE_CORNERS, "upper_lip_top")
                       if n in lm_proto}, **clicked_head}
    target_head = apply(scan_to_head, np.asarray(target.vertices, float))
    relief_frame = (scan_to_head, target_head, _target_in(target, target_head, scan_to_head))
    target_relief = _relief_points(target_head, target.faces, clicked_head, intersector=relief_frame[2],
                                   texture=getattr(target, "texture", None))
    head_to_scan = np.linalg.inv(scan_to_head)
    extra = {n: apply(head_to_scan, target_relief[n]) for n, ibug in {**PROFILE_POINTS, **LIP_POINTS}.items()
             if n in target_relief and n in proto_relief and ibug not in clicked}
    brows_scan, brows_proto = _scan_brows(target, target_head, relief_frame[2], clicked_head, alignment, lm_proto,
                                          clicked, head_to_scan)
    extra.update(brows_scan)
    if not extra:
        return _GlobalStage(alignment, lm_proto, clicked, [], relief_frame)
    lm_proto = {**lm_proto, **{n: proto_relief[n] for n in extra if n in proto_relief}, **brows_proto}
    lm_target = {**clicked, **extra}
    alignment = align(lm_proto, lm_target, proto.vertices, method="rbf", mm_per_unit=scale, proto_faces=proto.faces)
    return _GlobalStage(alignment, lm_proto, lm_target, sorted(extra), relief_frame)


def _scan_brows(target, target_head, intersector, clicked_head, alignment, lm_proto, clicked, head_to_scan):
    """The brows' upper margins found in the scan's colour (:mod:`adapt.fit.brows`) for the brow
    points no click covers, as ``({"brows_ibugNN": scan point}, {"brows_ibugNN": the prototype's
    ibugNN})``: pairs for the pre-warp that do not steer the similarity."""
    texture = getattr(target, "texture", None)
    proto_brows = {n: apply(alignment.proto_to_frame, lm_proto[n]) for n in BROW_POINTS
                   if n in lm_proto and n not in clicked}
    if not proto_brows:
        return {}, {}
    found = {} if texture is None else brow_points(target_head, target.faces, getattr(target, "uv", None), texture,
                                                   clicked_head, proto_brows, intersector=intersector)
    # a brow the colour does not show: at real faces' height above the eyes, not the prototype's
    found.update(prior_points(clicked_head, {n: p for n, p in proto_brows.items() if n not in found}, intersector))
    names = [n for n in proto_brows if n in found]
    return ({f"brows_{n}": apply(head_to_scan, found[n]) for n in names},
            {f"brows_{n}": lm_proto[n] for n in names})


def _target_frame(target, glob: _GlobalStage):
    """F* in the adaptation frame, as an intersector (the relief search's when it is the same
    frame: the relief points' similarity is the clicks' alone)."""
    relief_frame = glob.relief_frame
    if relief_frame is not None and np.array_equal(relief_frame[0], glob.alignment.scan_to_frame):
        return relief_frame[2]
    moved = glob.alignment.scan_in_frame(np.asarray(target.vertices, float))
    return _target_in(target, moved, glob.alignment.scan_to_frame)


#: What the dense refinement moves only as its surroundings move (harmonically, no shear): the
#: lid rims, the eye openings, the inner lips and the mouth slit. The lids themselves take
#: correspondences (open eyes are followed); shut ones can still fold the fit, which then falls
#: back to the plain one.
LID_AND_SLIT_MASKS = ("eyelid_rim", "eye_opening", "inner_lips", "mouth_slit")


def _refine_stage(proto, glob: _GlobalStage, target_frame, aligned, clicked):
    """The dense refinement (:mod:`adapt.fit.refine`) of the aligned skin onto F*, the clicks (and
    the brows found in the colour) held."""
    alignment = glob.alignment
    masks = getattr(proto, "masks", {}) or {}
    n = len(aligned)
    never = np.asarray(masks.get("interior", np.zeros(n, bool)), bool) | _slit_rims(masks, n)
    # nor the lid rims, eye openings, inner lips and mouth slit (LID_AND_SLIT_MASKS): thin folded
    # structures that any shear turns over (a closed mouth puts the inner lip line's clicks of
    # both lips on one line); they move as their surroundings do
    thin = np.zeros(n, bool)
    for name in LID_AND_SLIT_MASKS:
        if name in masks:
            thin |= np.asarray(masks[name], bool)
    never |= thin
    # the clicks, and the brows found in the colour (which the relief cannot show the refinement);
    # not the jaw contour (iBUG 1–17): the face's outline in the image, not a point of the surface
    not_held = {f"ibug{i:02d}" for i in (*range(1, 18), *range(61, 69))}  # and the inner lip line, on the slit
    held = {**{m: p for m, p in clicked.items() if m not in not_held},
            **{m: p for m, p in glob.lm_target.items() if m.startswith("brows_")}}
    names = [m for m in held if m.removeprefix("brows_") in proto.landmark_tri]
    tri = {m: proto.landmark_tri[m.removeprefix("brows_")] for m in names}
    rows = refine.landmark_rows(proto.faces, n, tri, names)
    goals = np.array([alignment.scan_in_frame(np.asarray(held[m], float)[None])[0] for m in names]).reshape(-1, 3)
    eyes = eye_centres(proto.landmarks(aligned))
    return refine.refine(aligned, proto.faces, target_frame.vertices, target_frame.faces,
                         float(np.linalg.norm(eyes[0] - eyes[1])), never=never, bridges=slit_bridges(proto),
                         landmarks=(rows, goals), filled=thin)


def _slit_rims(masks, n) -> np.ndarray:
    """(n,) bool: the rims of the mouth slit and the eye openings. Their rays graze them and may
    meet the opposite lip or lid: they follow their neighbours instead, so the slits stay open."""
    rims = np.zeros(n, bool)
    for name in ("mouth_slit", "eye_opening"):
        if name in masks:
            rims |= np.asarray(masks[name], bool)
    return rims


def _landmark_anchors(proto, alignment, aligned, faces, clicked, method):
    """``(vertex indices, goals)`` holding the clicked landmarks on the clicks: their
    triangles' corners where the aligned prototype puts them, shifted by what is left between
    landmark and click. The six of the paper only, and not for the paper's own method:
    anchoring every iBUG click fights the fit and crumples the skin between close clicks."""
    clicked_frame = {n: alignment.scan_in_frame(np.asarray(p, float)[None])[0] for n, p in clicked.items()}
    lm_aligned = proto.landmarks(aligned)
    indices, goals = [], []
    for n, click in clicked_frame.items():
        if method != "paper" and n in PAPER_SIX and n in proto.landmark_tri and n in lm_aligned:
            corners = faces[proto.landmark_tri[n][0]]
            indices += list(corners)
            goals += list(aligned[corners] + (click - lm_aligned[n]))
    return np.array(indices, np.int64), np.array(goals, float).reshape(-1, 3)


def _local_stage(proto, glob: _GlobalStage, target_frame, aligned, clicked, method, max_distance):
    """Section 4.3: the ``aligned`` prototype skin fitted to F* by :func:`adapt.fit.local.adapt_local`.
    Returns ``(fit, the hit distance limit used, mm)``."""
    alignment, lm_proto = glob.alignment, glob.lm_proto
    skin = np.asarray(proto.vertices, float)
    faces = np.asarray(proto.faces, np.int64)
    masks = getattr(proto, "masks", {}) or {}
    interior = np.asarray(masks.get("interior", np.zeros(len(skin), bool)), bool)
    if "right_eye_outer" in lm_proto:
        eyes = eye_centres(lm_proto)
        eye_distance = float(np.linalg.norm(eyes[0] - eyes[1]))
    else:
        eye_distance = 60.0
    eyes_aligned = eye_centres({n: apply(alignment.proto_to_frame, lm_proto[n]) for n in lm_proto})
    head_scale = float(np.linalg.norm(eyes_aligned[0] - eyes_aligned[1])) / eye_distance
    limit = max_distance if max_distance is not None else 0.3 * eye_distance * head_scale
    # folds are judged against the prototype under the affine part of the alignment
    affine = alignment.proto_to_frame[:3, :3]
    ref = unit_face_normals(skin, faces) @ np.linalg.inv(affine) * np.sign(np.linalg.det(affine))
    anchors = _landmark_anchors(proto, alignment, aligned, faces, clicked, method)
    fit = local.adapt_local(aligned, faces, target_frame, alignment.axis, interior=interior,
                            free=_slit_rims(masks, len(skin)), max_distance=limit, ref_normals=ref,
                            bridges=slit_bridges(proto), anchors=anchors)
    return fit, limit


def _carry_rig(proto, alignment, fit, head_vertices, aligned_head, target) -> Head:
    """The adapted head: the skin-relative rig rebound to the fitted skin (eyes refit), the
    parts placed and the landmarks re-evaluated (``aligned_head``: the aligned prototype skin
    in the head frame, before the local fit)."""
    faces = np.asarray(proto.faces, np.int64)

    def to_head(points):
        return apply(alignment.frame_to_head, alignment.prototype_in_frame(np.asarray(points, float)))

    rig = getattr(proto, "rig", None)
    head = Head(vertices=head_vertices, faces=faces, uv=np.asarray(proto.uv, float),
                texture=getattr(proto, "texture", None), parts={}, rig=rig, landmarks={},
                masks=dict(getattr(proto, "masks", {}) or {}), scan_to_head=alignment.scan_to_head,
                units="mm", name=getattr(proto, "name", "head"), scan_uv=fit.scan_uv,
                scan_texture=getattr(target, "texture", None), fitted=fit.fitted)
    bound = None
    if rig is not None:
        proto_bound = _bound_prototype(proto)  # one lookup for both steps
        head.rig, bound = refit_eyes(rig, proto, head_vertices, faces, proto_bound=proto_bound)
        head.binding = bound
    else:
        proto_bound = None
    head.parts = place_parts(proto, head_vertices, to_head, bound, aligned_head, proto_bound=proto_bound)
    head.landmarks = {n: np.asarray(p, float) for n, p in proto.landmarks(head_vertices).items()}
    return head


def _texture_stage(proto, glob, fit, target_frame, target, head, texture_size, colour_correct) -> dict:
    """The eyes' iris from the scan (:mod:`adapt.export.eyes`), then the skin's atlas (in place
    on ``head``): the eyes first, so that a closed-eyed scan's colour over the lids is not baked
    on open lids. Returns the texture's part of ``report.json``."""
    skin = tx.skin_vertices(getattr(proto, "masks", {}) or {}, len(proto.vertices))
    tone = eyes.seen_skin_tone(fit.scan_uv, target.texture, skin)
    head.parts, iris = eyes.paint_irises(head.parts, np.linalg.inv(glob.alignment.frame_to_head), target_frame,
                                         target, tx.SKIN_TONE if tone is None else tone)
    closed = eyes.closed_eyes(iris)
    head.texture, info = _bake_texture(proto, glob.alignment, fit, target_frame, target, texture_size, colour_correct,
                                       closed, skin)
    return {**info, "iris": iris, "eyes_closed_in_scan": closed}


def _bake_texture(proto, alignment, fit, target_frame, target, texture_size, colour_correct, closed_eyes, skin):
    """Eq 20's scan colours baked into the prototype's atlas, trusting the scan colour less
    where the scanner saw the skin at a grazing angle, and not at all over the lids of a scan
    whose eyes are closed (``closed_eyes``: the fill paints them); ``skin``: the vertices whose
    colour may count as skin (:func:`adapt.export.texture.skin_vertices`). Returns ``(texture, info)``."""
    masks = getattr(proto, "masks", {}) or {}
    forward = np.linalg.inv(alignment.frame_to_head)[:3, :3] @ np.array([0.0, 0.0, 1.0])
    hit = fit.tri >= 0
    confidence = np.zeros(len(fit.vertices))
    facing = target_frame.normals[fit.tri[hit]] @ forward
    if np.median(facing) < 0:
        facing = -facing
    confidence[hit] = np.clip((facing - 0.45) / 0.4, 0, 1)
    if closed_eyes:
        confidence[eyes.lid_vertices(masks, proto.faces, len(confidence))] = 0.0
    scan_uv = fit.scan_uv
    valid = getattr(target, "texture_valid", None)
    if valid is not None:  # texels without a colour (black, unregistered) are unseen, not skin
        scan_uv = scan_uv.copy()
        ok = np.isfinite(scan_uv).all(1)
        have = np.zeros(len(scan_uv))
        have[ok] = tx.sample(np.asarray(valid, np.float32)[..., None], scan_uv[ok])[:, 0]
        scan_uv[have < 0.999] = np.nan
    return tx.bake(proto.uv, np.asarray(proto.faces, np.int64), scan_uv, target.texture,
                   getattr(proto, "texture", None), size=(texture_size, texture_size), skin=skin,
                   confidence=confidence, valid=valid, colour_correct=colour_correct, eyes=masks.get("eye_opening"))


def _bake_normal_map(proto, fit, target_frame, target, texture_size):
    """F*'s relief on the fitted skin (the adaptation frame: mm, F*'s scene the fit cast into)
    as the atlas's 8-bit tangent-space normal map; ``(map, info)``. Hole fills stay flat."""
    interior = (getattr(proto, "masks", {}) or {}).get("interior")
    select = fit.fitted if interior is None else fit.fitted & ~np.asarray(interior, bool)
    nmap, info = normalmap.bake(fit.vertices, np.asarray(proto.faces, np.int64), proto.uv, target_frame,
                                (texture_size, texture_size), select=select,
                                synthetic=getattr(target, "synthetic", None))
    # kept at the bake's size (glTF and MTL maps need not match the colour atlas's): an
    # upsampled copy holds no more relief, only more bytes to encode and load
    return normalmap.encode(nmap), {"baked": True, **info}


def _report(head, glob: _GlobalStage, fit, target, clicked, method, fit_max_distance, tex_info, warnings) -> dict:
    """The adaptation's part of ``report.json``: counts, residuals at the landmarks (adapted
    prototype landmark against the lifted one, mm) and of the fit, the alignment."""
    alignment = glob.alignment
    residuals = {n: float(np.linalg.norm(head.landmarks[n] - apply(alignment.scan_to_head, p)))
                 for n, p in clicked.items()}
    fit_residual = fit.residual if fit.residual is not None and len(fit.residual) else np.zeros(1)
    return {
        "method": method,
        "counts": {**fit.counts, "skin_vertices": int(len(head.vertices)), "skin_triangles": int(len(head.faces)),
                   "target_vertices": int(len(target.vertices)), "target_triangles": int(len(target.faces))},
        "landmark_residuals_mm": residuals,
        "landmark_residual_mean_mm": float(np.mean(list(residuals.values()))) if residuals else None,
        "landmark_residual_inlier_mean_mm": float(np.mean([residuals[n] for n in alignment.inliers if n in residuals]))
        if any(n in residuals for n in alignment.inliers) else None,
        "fit_residual_mm": {"mean": float(np.mean(fit_residual)), "median": float(np.median(fit_residual)),
                            "p95": float(np.percentile(fit_residual, 95)), "max": float(np.max(fit_residual))},
        "max_distance_mm": float(fit_max_distance),
        "scan_to_head": alignment.scan_to_head.tolist(),
        "head_to_scan": np.linalg.inv(alignment.scan_to_head).tolist(),
        "alignment": {"method": alignment.method, "inliers": alignment.inliers, "profile_points": glob.relief_used,
                      **jsonable(alignment.params)},
        "texture": tex_info,
        "warnings": warnings,
    }


def _prototype_label(prototype) -> str:
    """How report.json names the prototype: its path, "default", or an object's name (not its
    repr, which prints every array and costs more than the adaptation)."""
    if prototype is None or isinstance(prototype, (str, Path)):
        return str(prototype or "default")
    return str(getattr(prototype, "name", None) or type(prototype).__name__)


def adapt_scan(scan_dir, out_dir, prototype=None, landmarks_file=None, auto_landmarks=False,
               method=None, preview: bool = True, texture_size: int | None = None,
               colour_correct: bool = False, normal_map: bool = True, lod: int = 0) -> dict:
    """Adapt the prototype to one scan folder and write ``out_dir`` atomically.

    Writes ``head.glb``, ``head.obj`` + ``head.mtl`` + ``head_texture.jpg``, ``rig.json``,
    ``landmarks3d.json``, ``report.json`` and ``preview.png`` (see :mod:`adapt.export.outputs`).
    ``texture_size`` (the atlas side, a power of two 256–8192, default 2048) and
    ``colour_correct`` (exposure / white balance from the sclera or skin, off by default) as
    :func:`adapt_target` takes them, and ``normal_map`` (the scan's relief as
    ``head_normal.png``, on by default) and ``lod`` (the skin's level of detail, 0–2).

    Returns
    -------
    dict
        The report (also written to ``report.json``).

    Raises
    ------
    HeadfitError
        Bad scan, landmarks or prototype; nothing is written then.
    """
    return _adapt_scan(scan_dir, out_dir, prototype, landmarks_file, auto_landmarks, method, preview,
                       texture_size, colour_correct, normal_map, lod)


def _units_from_eyes(scan, target, pts: dict, warnings: list):
    """``target``, remeshed in the units the eyes give when ``scan.json`` states none and the
    size guess made the eyes no adult's (an exporter's unit of its own, such as a model in
    units of 5 cm): :func:`landmarks.checks.units_from_eyes`. The loading's guess gives way to
    one warning saying what was assumed; stated units are never second-guessed."""
    if "_units" not in scan.meta:
        return target
    units = units_from_eyes(pts, scan.units)
    if units is None or units == scan.units:
        return target
    outer = float(np.linalg.norm(np.asarray(pts["left_eye_outer"], float) - np.asarray(pts["right_eye_outer"], float)))
    warnings[:] = [w for w in warnings if not str(w).startswith("units:")]
    warnings.append(f"units: scan.json gives none; the outer eye corners are {outer:.3g} units apart (an adult's "
                    f"about {OUTER_EYES_MM:.0f} mm), so {units!r} was assumed: state it in scan.json, e.g. "
                    f'{{"units": "{units}"}}')
    scan.units = units
    scan.meta["_units"] = {**scan.meta["_units"], "guessed": units, "from": "eyes"}
    return build_target(scan)


def skin_tone(scan) -> tuple:
    """scan.json's ``"skin_tone"`` (three numbers in [0, 1], or ``"#rrggbb"``), else
    :data:`adapt.export.texture.SKIN_TONE`."""
    tone = scan.meta.get("skin_tone")
    if tone is None:
        return tx.SKIN_TONE
    where = scan.files.get("scan_json")
    if isinstance(tone, str) and len(tone) == 7 and tone.startswith("#"):
        try:
            return tuple(int(tone[i:i + 2], 16) / 255.0 for i in (1, 3, 5))
        except ValueError:
            pass
    elif isinstance(tone, (list, tuple)) and len(tone) == 3 and all(isinstance(c, (int, float)) for c in tone) \
            and all(0.0 <= c <= 1.0 for c in tone):
        return tuple(float(c) for c in tone)
    raise HeadfitError("'skin_tone' must be [r, g, b] in 0..1 or \"#rrggbb\"", path=where)


def _adapt_scan(scan_dir, out_dir, prototype, landmarks_file, auto_landmarks, method, preview,
                texture_size=None, colour_correct=False, normal_map=True, lod=0) -> dict:
    t_start = time.perf_counter()
    timings: dict = {}
    warnings: list = []
    # the output rule before any work: a refused OUT costs the user no wait
    inputs = [scan_dir, landmarks_file] + ([prototype] if isinstance(prototype, (str, os.PathLike)) else [])
    check_output_dir(out_dir, inputs, kind=outputs.KIND, parents=True)
    texture_size = tx.check_texture_size(tx.DEFAULT_ATLAS if texture_size is None else texture_size)
    lod = check_lod(lod)
    t = time.perf_counter()
    proto = load_prototype(prototype)
    t = _timer(timings, "prototype", t)
    scan = load_scan(scan_dir)
    warnings.extend(scan.meta.get("_warnings", []))  # what loading assumed (units guessed, say)
    t = _timer(timings, "load", t)
    target = build_target(scan)
    t = _timer(timings, "mesh", t)
    pts, lm = read_points(scan, target, landmarks_file, auto_landmarks, warnings)
    target = _units_from_eyes(scan, target, pts, warnings)
    check_lifted(pts, target, lm, scan)  # the checks `headfit landmarks check` runs too
    t = _timer(timings, "landmarks", t)
    colourless = str(scan.meta.get("_texture", "")).startswith("none")
    tone = skin_tone(scan) if colourless else None  # a bad scan.json value stops the run before the work
    head = adapt_target(target, pts, proto, method, timings=timings, warnings=warnings, texture=not colourless,
                        texture_size=texture_size, colour_correct=colour_correct, normal_map=normal_map,
                        lod=lod)
    if colourless:
        head.texture = tx.tinted(proto.texture, tone, size=(texture_size, texture_size))
        warnings.append("the mesh scan has no colour: the head has the prototype's skin in the tone "
                        f"({', '.join(f'{c:.2f}' for c in tone)}); scan.json \"skin_tone\": [r, g, b] sets it")
    t = time.perf_counter()
    rep = head.report
    rep["inputs"] = {"scan": str(Path(scan_dir)), "landmarks": str(landmarks_file or lm.where()),
                     "auto_landmarks": bool(auto_landmarks), "prototype": _prototype_label(prototype),
                     "method": rep["method"], "units": target.units,
                     "landmark_names": sorted(pts), "texture_size": texture_size,
                     "colour_correct": bool(colour_correct), "normal_map": bool(normal_map), "lod": lod}
    rep["target"] = jsonable(getattr(target, "report", {}))
    rep["timings"] = timings
    outputs.write_outputs(head, out_dir, units=target.units, timings=timings, t_start=t_start, preview=preview,
                          inputs=inputs)
    return rep
