"""Checks on 2D landmarks before lifting: errors for what cannot work, warnings for what looks wrong.

Errors (:class:`adapt.errors.HeadfitError`, one line naming the landmark and the file):
a required landmark is missing; a landmark lies outside the image. Holes are checked while
lifting (:meth:`landmarks.lift.Lifter.resolve`), because that needs the mesh.

Warnings (returned as strings): left/right apparently swapped. *Right* is the subject's right,
the image's left in a frontal view, so ``right_eye_outer`` should have the smallest x of the
four eye corners and ``left_eye_outer`` the largest; the warning says how to fix it.
"""

from __future__ import annotations

from adapt.errors import HeadfitError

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


def check_in_image(lm, width: int, height: int) -> None:
    """Raise if a landmark lies outside the ``width`` x ``height`` image (pixel convention)."""
    for name, (x, y) in lm.points.items():
        if not (0 <= x <= width and 0 <= y <= height):
            raise HeadfitError(f"landmark {name} at ({x:g}, {y:g}) is outside the {width}x{height} image",
                               path=_where(lm))


def check_left_right(lm) -> list[str]:
    """Warnings for landmarks whose left/right order looks swapped, each with the fix."""
    p = lm.points
    out = []
    swapped = [(r, l) for r, l in _PAIRS if r in p and l in p and p[r][0] > p[l][0]]
    if swapped:
        names = ", ".join(f"{r}/{l}" for r, l in swapped)
        out.append(
            f"{_where(lm)}: left and right look swapped ({names}: the right one is to the image's right); "
            "right = the subject's right = the image's LEFT in a frontal view. Fix: swap the right_*/left_* "
            "names (headfit landmarks swap FILE), unless the image is mirrored")
    else:
        bad = [(a, b) for a, b in _ORDER if a in p and b in p and p[a][0] > p[b][0]]
        if bad:
            names = ", ".join(f"{a}/{b}" for a, b in bad)
            out.append(f"{_where(lm)}: inner and outer eye corners look swapped ({names}). "
                       "Fix: the outer corner is the one farther from the nose")
    return out


def check_landmarks(lm, width: int, height: int, required=()) -> list[str]:
    """All image-level checks: raises on errors, returns warnings."""
    check_required(lm, required)
    check_in_image(lm, width, height)
    return check_left_right(lm)


SWAP = {"right_eye_outer": "left_eye_outer", "right_eye_inner": "left_eye_inner"}


def swap_left_right(lm):
    """A copy of ``lm`` with the subject's right and left landmark names exchanged (iBUG too)."""
    from landmarks.io import Landmarks
    from landmarks.names import IBUG_MIRROR

    m = dict(SWAP)
    m.update({b: a for a, b in SWAP.items()})
    m.update(IBUG_MIRROR)
    pts = {m.get(k, k): v for k, v in lm.points.items()}
    return Landmarks(image=lm.image, points=pts, extra=dict(lm.extra), path=lm.path)


def _where(lm):
    return lm.where() if hasattr(lm, "where") else None
