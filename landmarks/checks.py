"""Checks on landmarks: errors for what cannot work, warnings for what looks wrong.

Before lifting, on the 2D clicks (:func:`check_landmarks`). Errors
(:class:`headfit.errors.HeadfitError`, one line naming the landmark and the file): a required
landmark is missing; a landmark lies outside the image. Holes are checked while lifting
(:meth:`landmarks.lift.Lifter.resolve`), because that needs the mesh. Warnings (returned as
strings): left/right apparently swapped. *Right* is the subject's right, the image's left in a
frontal view, so ``right_eye_outer`` should have the smallest x of the four eye corners and
``left_eye_outer`` the largest; the warning says how to fix it.

After lifting, on the 3D points and F* (:func:`check_lifted`, the one function both
``headfit adapt`` and ``headfit landmarks check`` run): the eye centres coincide; the mouth is
on the hairline's side of the eyes; the labels are mirrored against the scan's surface (left
and right swapped, or the mouth clicked above the eyes); each message names what the clicks
show. Then the eye distance must fit the scan's declared units.
"""

from __future__ import annotations

import numpy as np

from headfit.errors import HeadfitError
from headfit.triangles import centroid_columns, corner_columns, face_normals
from headfit.units import GUESSED_UNITS, mm_per_unit, scaled_mm
from landmarks.io import Landmarks
from landmarks.names import IBUG_MIRROR

# (right name, left name) pairs whose x order is known in a frontal image: right < left
_PAIRS = [("right_eye_outer", "left_eye_outer"), ("right_eye_inner", "left_eye_inner")]
# iBUG-68 left/right pairs (the subject's right first): outer/inner eye corners, mouth corners
_PAIRS += [("ibug37", "ibug46"), ("ibug40", "ibug43"), ("ibug49", "ibug55")]
# an eye's outer corner lies farther out than its inner corner
_ORDER = [("right_eye_outer", "right_eye_inner"), ("left_eye_inner", "left_eye_outer")]


def check_required(lm, required) -> None:
    """Raise if a required landmark is missing."""
    missing = [n for n in required if n not in lm.points]
    if missing:
        more = f" (and {len(missing) - 1} more: {', '.join(missing[1:])})" if len(missing) > 1 else ""
        raise HeadfitError(f"required landmark {missing[0]} is missing{more}", path=_where(lm))


def in_image(xy, width: int, height: int) -> bool:
    """Whether a pixel position lies in the ``width`` x ``height`` image (pixel convention: the far
    borders are inside)."""
    return 0 <= xy[0] <= width and 0 <= xy[1] <= height


def check_in_image(lm, width: int, height: int, names=None) -> None:
    """Raise if a landmark (of ``names``, default all) lies outside the ``width`` x ``height`` image."""
    for name, (x, y) in lm.points.items():
        if (names is None or name in names) and not in_image((x, y), width, height):
            raise HeadfitError(f"landmark {name} at ({x:g}, {y:g}) is outside the {width}x{height} image",
                               path=_where(lm))


def check_left_right(lm) -> list[str]:
    """Warnings for landmarks whose left/right order looks swapped, each with the fix."""
    p = lm.points
    out = []
    swapped = [(r, l) for r, l in _PAIRS if r in p and l in p and p[r][0] > p[l][0]]
    if swapped:
        names = ", ".join(f"{r}/{l}" for r, l in swapped)
        present = [(r, l) for r, l in _PAIRS if r in p and l in p]
        # `landmarks swap` exchanges every right/left name: right only when every pair is swapped
        fix = ("swap the right_*/left_* names (headfit landmarks swap FILE)" if len(swapped) == len(present)
               else "exchange the names within each pair listed (headfit landmarks swap would swap them all)")
        out.append(
            f"{_where(lm)}: left and right look swapped ({names}: the right one is to the image's right); "
            f"right = the subject's right = the image's LEFT in a frontal view. Fix: {fix}, unless the image "
            "is mirrored")
    else:
        bad = [(a, b) for a, b in _ORDER if a in p and b in p and p[a][0] > p[b][0]]
        if bad:
            names = ", ".join(f"{a}/{b}" for a, b in bad)
            out.append(f"{_where(lm)}: inner and outer eye corners look swapped ({names}). "
                       "Fix: the outer corner is the one farther from the nose")
    return out


def check_landmarks(lm, width: int, height: int, required=(), optional_outside_ok: bool = False) -> list[str]:
    """All image-level checks: raises on errors, returns warnings. ``optional_outside_ok``: only
    the required landmarks must lie in the image (the caller drops the others)."""
    check_required(lm, required)
    check_in_image(lm, width, height, names=required if optional_outside_ok else None)
    return check_left_right(lm)


EYE_CORNERS = ("right_eye_outer", "right_eye_inner", "left_eye_inner", "left_eye_outer")


def eye_centres(lm: dict):
    """Reference points of section 4.1: ``p^le``, ``p^re`` and their midpoint ``p^c``.

    ``p^le = (p_l^le + p_r^le)/2`` etc. (the unnumbered equation after eq 2). Our names are the
    subject's: the left eye is at +x in the head frame.
    """
    p_re = 0.5 * (np.asarray(lm["right_eye_outer"], float) + np.asarray(lm["right_eye_inner"], float))
    p_le = 0.5 * (np.asarray(lm["left_eye_inner"], float) + np.asarray(lm["left_eye_outer"], float))
    return p_le, p_re, 0.5 * (p_le + p_re)


#: Plausible distance between the eye centres of an adult, mm (for the unit check).
EYE_DISTANCE_MM = (40.0, 90.0)


#: The outer eye corners' distance of an adult, mm (Farkas: 91 men, 87 women; the prototype's
#: ex-ex is 90): what :func:`units_from_eyes` takes a unit-less scan's scale from.
OUTER_EYES_MM = 90.0


def units_from_eyes(points3d: dict, units: str) -> str | None:
    """The units that make the eyes of ``points3d`` (in ``units``) an adult's: ``units`` when
    they already do, else the first of :data:`headfit.units.GUESSED_UNITS` that does, else a
    scaled unit (``"50 mm"``) that puts the outer eye corners :data:`OUTER_EYES_MM` apart. None
    without the four eye corners.

    >>> pts = {"right_eye_outer": [-0.9, 0, 0], "right_eye_inner": [-0.33, 0, 0],
    ...        "left_eye_inner": [0.33, 0, 0], "left_eye_outer": [0.9, 0, 0]}
    >>> units_from_eyes(pts, "mm")  # 1.8 units between the outer corners: no unit fits
    '50 mm'
    >>> scaled = lambda f: {k: [x[0] * f, 0, 0] for k, x in pts.items()}
    >>> units_from_eyes(scaled(5), "mm"), units_from_eyes(scaled(50), "mm")
    ('cm', 'mm')
    """
    if not all(k in points3d for k in EYE_CORNERS):
        return None
    le, re, _ = eye_centres(points3d)
    d = float(np.linalg.norm(le - re))  # in the file's units
    lo, hi = EYE_DISTANCE_MM
    for u in (units, *GUESSED_UNITS):
        if lo <= d * mm_per_unit(u) <= hi:
            return u
    outer = float(np.linalg.norm(np.asarray(points3d["left_eye_outer"], float)
                                 - np.asarray(points3d["right_eye_outer"], float)))
    return scaled_mm(OUTER_EYES_MM / outer) if outer > 0 else None


def check_head_size(points3d: dict, units: str, where=None) -> None:
    """Catch a scan whose declared units are wrong (metres given as mm and the like)."""
    if not all(k in points3d for k in EYE_CORNERS):
        return
    le, re, _ = eye_centres(points3d)
    d = float(np.linalg.norm(le - re)) * mm_per_unit(units)
    lo, hi = EYE_DISTANCE_MM
    if lo <= d <= hi:
        return
    u = units_from_eyes(points3d, units)
    if u is not None:
        raise HeadfitError(f"the eyes are {d:.3g} mm apart if the scan is in {units!r}; the head size says "
                           f"the scan is in {u!r} (set \"units\": \"{u}\" in scan.json)", path=where)
    raise HeadfitError(f"the eyes are {d:.3g} mm apart: not a plausible head at the scan's units {units!r}",
                       path=where)


def validate_points(points3d: dict, target=None, where=None, lm=None) -> None:
    """Degenerate landmark sets, one line each: coinciding eyes, the mouth on the hairline's
    side of the eyes, labels mirrored on the scan.

    "Mirrored" is judged against the scan itself, so any pose works: for an upright face the
    eye line × (eye midpoint → mouth) points into the head, against F*'s normals (which face
    the scanner). Left and right swapped, or the mouth clicked above the eyes, points it
    outwards; a face labelled upside down as a whole (both at once) does not, but then the
    mouth is on the hairline's side (the check :func:`adapt.fit.global_align.check_landmarks`
    makes while aligning, here first with the file named). ``lm`` (the 2D clicks) lets the
    message say what the clicks show (:func:`mirrored_message`).
    """

    if not all(k in points3d for k in EYE_CORNERS):
        return
    le, re, c = eye_centres(points3d)
    e = float(np.linalg.norm(le - re))
    m = points3d.get("upper_lip_top")
    if m is None:
        return
    m = np.asarray(m, float)
    if e < 0.1 * float(np.linalg.norm(m - c)) or e == 0:
        raise HeadfitError("the eye centres (nearly) coincide: check the eye corner landmarks", path=where)
    if "hairline" in points3d:
        up = np.asarray(points3d["hairline"], float) - c
        if np.linalg.norm(up) > 1e-9 and (m - c) @ up > 0:
            raise HeadfitError(mirrored_message(lm, hairline=True), path=where)
    if target is None or not len(getattr(target, "faces", [])):
        return
    V = np.asarray(target.vertices, float)
    F = np.asarray(target.faces, np.int64)
    cen = centroid_columns(corner_columns(V, F))  # the same values as V[F].mean(1), column by column
    d2 = 0.0
    for k in range(3):
        ck = cen[k] - c[k]
        d2 = d2 + ck * ck
    near = np.sqrt(d2) < max(e, 1e-9)
    if near.sum() < 3:
        return
    n = face_normals(V, F[near]).sum(0)
    if np.linalg.norm(n) == 0:
        return
    if np.cross(le - re, m - c) @ n > 0:
        raise HeadfitError(mirrored_message(lm), path=where)


def mirrored_message(lm=None, hairline: bool = False) -> str:
    """What is wrong when :func:`validate_points` finds the labels mirrored on the scan, or
    (``hairline=True``) the mouth on the hairline's side of the eyes.

    Only what the 2D clicks show is said (image y runs down; the subject's right is the
    image's left in a frontal view): for a mirror, the right/left eye-corner pairs whose x
    order is the wrong way round and an ``upper_lip_top`` above the eyes; for the hairline's
    side, an ``upper_lip_top`` above or a ``hairline`` below the eyes. When the clicks show
    none of these (or there are none), the message says what the 3D points do.
    """
    p = getattr(lm, "points", None) or {}
    path = getattr(lm, "path", None)
    said = []
    pairs = [(r, l) for r, l in _PAIRS[:2] if r in p and l in p and p[r][0] > p[l][0]]
    if hairline:
        pairs = []  # left/right swaps leave the mouth and the hairline where they are
    if len(pairs) == 2:
        fix = f"headfit landmarks swap {path}" if path is not None else "exchange the right_*/left_* names"
        said.append("right_eye_outer/left_eye_outer and right_eye_inner/left_eye_inner look swapped: the "
                    "subject's right eye is at the image's right (in a frontal view it is at the image's "
                    f"left); fix: {fix}, unless the image is mirrored")
    elif pairs:
        (r, l), = pairs
        said.append(f"{r} and {l} look swapped: {r} is at the image's right of {l}, but the subject's right "
                    "is the image's left in a frontal view; fix: exchange the two names")
    if all(k in p for k in EYE_CORNERS):
        eye_y = sum(p[k][1] for k in EYE_CORNERS) / 4
        if "upper_lip_top" in p and p["upper_lip_top"][1] < eye_y:
            said.append(f"upper_lip_top is above the eyes in the image (y {p['upper_lip_top'][1]:.0f} < "
                        f"{eye_y:.0f}, y down): check upper_lip_top and the eye corners")
        if hairline and "hairline" in p and p["hairline"][1] > eye_y:
            said.append(f"hairline is below the eyes in the image (y {p['hairline'][1]:.0f} > {eye_y:.0f}, "
                        "y down): check hairline and the eye corners")
    if said:
        return "; ".join(said)
    if hairline:
        return ("upper_lip_top and hairline are on the same side of the eyes on the scan: check the three "
                "(the mouth below the eyes, the hairline above them)")
    if p:
        return ("the landmarks are mirrored on the scan's surface (the eye line and the mouth turn the wrong "
                "way round) although the clicks look right in the image: is the reflectance image mirrored "
                "against the range data?")
    return ("the landmarks are mirrored on the scan's surface (the eye line and the mouth turn the wrong way "
            "round): left and right swapped, or the mouth above the eyes")


def check_lifted(points3d: dict, target, lm=None, scan=None) -> None:
    """The checks ``headfit adapt`` runs on lifted landmarks, also run by ``landmarks check``.

    Raises :class:`HeadfitError` (one line) for coinciding eyes, the mouth on the hairline's
    side, labels mirrored on the scan (:func:`validate_points`, naming the landmark file) and
    an eye distance the scan's units do not explain (:func:`check_head_size`, naming
    ``scan.json`` or the scan folder).

    Parameters
    ----------
    points3d : dict
        Lifted landmarks (scan frame and units), as :func:`landmarks.lift.lift_landmarks` returns.
    target : TargetMesh
        F* they were lifted onto.
    lm : Landmarks, optional
        The 2D clicks, for the file named in messages and what they show.
    scan : Scan, optional
        The scan, for the file named when the units are wrong.
    """
    validate_points(points3d, target, where=lm.where() if lm is not None else None, lm=lm)
    units_where = None if scan is None else (scan.files.get("scan_json") or scan.folder)
    check_head_size(points3d, getattr(target, "units", None) or "mm", where=units_where)


SWAP = {"right_eye_outer": "left_eye_outer", "right_eye_inner": "left_eye_inner"}


def swap_left_right(lm):
    """A copy of ``lm`` with the subject's right and left landmark names exchanged (iBUG too)."""
    m = dict(SWAP)
    m.update({b: a for a, b in SWAP.items()})
    m.update(IBUG_MIRROR)
    pts = {m.get(k, k): v for k, v in lm.points.items()}
    return Landmarks(image=lm.image, points=pts, extra=dict(lm.extra), path=lm.path)


def _where(lm):
    return lm.where() if hasattr(lm, "where") else None
