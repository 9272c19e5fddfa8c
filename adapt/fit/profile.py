"""The midline profile: nasion, nose tip, subnasale, lower lip and chin found on the relief.

Rays cast backwards along the sagittal line give the frontmost surface at every height; the
same rules pick the points on the prototype and on the scan, so the pairs correspond by
construction and the ``rbf`` pre-warp (:mod:`adapt.fit.global_align`) can place the nose and
chin from six clicks.
"""

from __future__ import annotations

import numpy as np
from scipy.ndimage import gaussian_filter1d

from adapt.fit.intersect import TargetIntersector
from landmarks.checks import eye_centres


#: the midline-profile points, each with the iBUG point it stands for (a click of that point
#: makes it unnecessary)
PROFILE_POINTS = {"profile_nasion": "ibug28", "profile_pronasale": "ibug31", "profile_subnasale": "ibug34",
                  "profile_pogonion": "ibug09", "profile_labrale_inferius": "ibug58"}


def eyes_and_lip(lm: dict):
    """``(left eye centre, right eye centre, their midpoint, lip top, eye–lip height d)`` of a
    landmark set in the head frame (+y up), the reference the relief rules measure in; None
    without those landmarks or when the lip top is not below the eyes."""
    try:
        le, re, c = eye_centres(lm)
        m = np.asarray(lm["upper_lip_top"], float)
    except KeyError:
        return None
    d = float(c[1] - m[1])
    return (le, re, c, m, d) if d > 0 else None


def subnasale(ys, z, tip, lip, d, x=0.0):
    """The subnasale on a midline profile ``z(ys)`` (+y up, +z forwards): the corner where the
    underside of the nose meets the upper lip, taken as the profile point farthest behind the
    chord from the nose tip ``tip`` to the lip top ``lip``.

    Not the deepest point between them: where the philtrum is concave that lies halfway down
    the lip (up to 10 mm below the subnasale on ICT identities; the chord rule's spread about
    iBUG 34 on identities 10–29 is 1.0 mm against 3.1 mm for the deepest point). ``d`` is the
    eye–lip height; returns ``(x, y, z)`` or None.
    """
    s = np.flatnonzero((ys >= lip[1] + 0.02 * d) & (ys <= tip[1] - 0.05 * d))
    if not len(s):
        return None
    a = np.array([tip[1], tip[2]])
    chord = np.array([lip[1], np.interp(lip[1], ys, z)]) - a
    n = np.array([chord[1], -chord[0]]) / max(np.linalg.norm(chord), 1e-12)
    if n[1] > 0:  # the normal pointing backwards (−z): behind the chord is positive
        n = -n
    behind = (np.column_stack([ys[s], z[s]]) - a) @ n
    i = s[np.argmax(behind)]
    return np.array([x, ys[i], z[i]])


def labrale_inferius(ys, z, lip, d, x=0.0, stomion=None):
    """The labrale inferius on a midline profile ``z(ys)`` (+y up, +z forwards, ``ys``
    increasing and evenly spaced): the lower vermilion border, where the front of the lower lip
    turns back towards the mentolabial sulcus.

    Taken as the sharpest convex bend (most negative z'' of the profile smoothed over 0.05 ``d``)
    between 0.15 and 0.5 ``d`` below the lip top ``lip`` — or, given the height ``stomion``
    where the lips meet (:func:`adapt.fit.lips.mouth_corners`), between 0.03 and 0.35 ``d`` below
    that: a thin upper lip puts the lower lip's border less than 0.15 ``d`` below the lip top
    (benchmark ICT identity 2: the lips meet 0.08 ``d`` below it and the fixed band began below
    its border; on identities 10–29 both bands give the same points). None when the bend lies
    on the band's edge or is barely a bend. A mouth slit the rays see into (the prototype's) is
    bridged first, so the prototype and a closed-mouth scan get the same point: on ICT
    identities 10–29 it is found on all 20 and lies at the same place relative to iBUG 58 as on
    the prototype within ±0.5 mm (worst 1.4 mm); the chord rule of :func:`subnasale`, tried
    here, was refused on four of them and 20 mm off on another.
    """
    ys = np.asarray(ys, float)
    z = np.array(z, float)
    top = np.interp(lip[1], ys, z)
    slit = (ys < lip[1]) & (ys > lip[1] - 0.5 * d) & (z < top - 0.25 * d)
    if slit.any() and (~slit).sum() >= 2:
        z[slit] = np.interp(ys[slit], ys[~slit], z[~slit])
    h = float(ys[1] - ys[0])
    z2 = np.gradient(np.gradient(gaussian_filter1d(z, 0.05 * d / h), h), h)
    if stomion is None:
        s = np.flatnonzero((ys >= lip[1] - 0.5 * d) & (ys <= lip[1] - 0.15 * d))
    else:
        s = np.flatnonzero((ys >= stomion - 0.35 * d) & (ys <= stomion - 0.03 * d))
    if len(s) < 3:
        return None
    j = s[np.argmin(z2[s])]
    # (on the 20 ICT heads the bend's z''·d was −5 to −14; a straight profile has none)
    if j in (s[0], s[-1]) or z2[j] * d > -1.0:
        return None
    return np.array([x, ys[j], z[j]])


def profile_points(vertices, faces, lm: dict, bins: int = 160, intersector=None, stomion=None) -> dict:
    """Points of the midline profile found from the geometry alone (head frame: +y up, +z forwards).

    Rays cast backwards (−z) along the sagittal line through the eye midpoint give the
    frontmost surface at every height: the nose tip (most forward between the eyes and the
    upper lip), the nasion (deepest above it, up to just over the eye line), the subnasale
    (:func:`subnasale`, the corner between the tip and the upper lip), the labrale inferius
    (:func:`labrale_inferius`, the lower lip's lower border, when the lip has one) and the
    pogonion (most forward on the chin).
    The same function runs on the prototype and on the scan, so the pairs correspond by
    construction; with only the six clicked landmarks they let the pre-warp place the nose and
    chin too. Each pick needs the profile measured around it (not bridged over a hole); {} when
    the profile is implausible (mostly holes, or a nose that does not stand out).
    The sampling is relative to the eye–lip height, so a scaled head gives scaled points.
    ``intersector``: an :class:`adapt.fit.intersect.TargetIntersector` of the same mesh, to reuse its
    Embree scene; ``stomion``: the height where the lips meet, when known (for
    :func:`labrale_inferius`).
    """
    V = np.asarray(vertices, float)
    ref = eyes_and_lip(lm)
    if ref is None or len(faces) == 0:
        return {}
    _, _, c, m, d = ref
    ys = m[1] - 1.3 * d + 2.6 * d * (np.arange(bins) + 0.5) / bins
    front = float(V[:, 2].max()) + 10.0
    o = np.column_stack([np.full(len(ys), c[0]), ys, np.full(len(ys), front)])
    dirs = np.tile([0.0, 0.0, -1.0], (len(ys), 1))
    tri, loc = (intersector or TargetIntersector(V, faces)).first_hits(o, dirs)
    ok = tri >= 0
    if ok.mean() < 0.3:
        return {}
    z = np.interp(ys, ys[ok], loc[ok, 2])  # bridge small holes
    k = max(1, bins // 100)
    z = np.convolve(np.pad(z, k, mode="edge"), np.ones(2 * k + 1) / (2 * k + 1), mode="valid")

    def pick(lo, hi, best):
        s = (ys >= lo) & (ys <= hi) & ~in_gap  # an extremum inside a hole is not seen: refused below
        if not s.any():
            return None
        i = np.flatnonzero(s)[np.argmax(z[s]) if best == "max" else np.argmin(z[s])]
        return np.array([c[0], ys[i], z[i]])

    # holes the profile bridges: short ones (nostril shadows under the tip) are harmless, long
    # ones are not (scans often end under the chin; a scanner's shadow can leave a hole over the
    # nose) — a pick is trusted only 0.05 d or more from a hole longer than 0.05 d, the others
    # still hold
    run = np.concatenate([[0], np.flatnonzero(np.diff(ok.astype(np.int8))) + 1, [len(ok)]])
    in_gap = np.zeros(len(ok), bool)
    for a, b in zip(run[:-1], run[1:]):
        in_gap[a:b] = not ok[a] and ys[b - 1] - ys[a] >= 0.05 * d
    gaps = ys[in_gap]

    def measured(p):
        return p is not None and (not len(gaps) or np.abs(gaps - p[1]).min() >= 0.05 * d)

    tip = pick(m[1] + 0.2 * d, c[1] - 0.2 * d, "max")
    nas = sub = None
    if measured(tip):  # the nasion and subnasale are found from the tip
        nas = pick(tip[1] + 0.15 * d, c[1] + 0.25 * d, "min")
        sub = subnasale(ys, z, tip, m, d, c[0])
    else:
        tip = None
    pog = pick(m[1] - 1.1 * d, m[1] - 0.45 * d, "max")
    li = labrale_inferius(ys, z, m, d, c[0], stomion)
    out = {}
    for name, p in zip(PROFILE_POINTS, (nas, tip, sub, pog, li)):
        if measured(p):
            out[name] = p
    # a nose must stand out of the face by a plausible amount, else the profile is not a face
    if "profile_nasion" in out and tip[2] - out["profile_nasion"][2] < 0.1 * d:
        return {}
    return out
