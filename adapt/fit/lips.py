"""Mouth corners from the relief: the lip line traced along its groove to where it ends.

Six clicks leave the width and height of the mouth to the prototype, and the mouth is where
adapted heads were furthest off (mouth corners 3.6 mm on average on ICT identities 10–29,
8 mm on some). A closed mouth shows as a groove in the depth relief — the line where the lips
meet, a strong valley across the face between two convex lips — that runs from one corner of
the mouth to the other and fades out in the cheek. So, in the head frame (+y up, +z forwards):

1. a depth image of the mouth region (rays cast backwards), holes where the scanner saw into
   the slit filled with the nearest surface;
2. the groove strength ``z_yy · d`` (second derivative across the line, smoothed over 0.02 d,
   ``d`` the eye–lip height: a number without units);
3. the groove traced from the midline outwards, column by column, always to the strongest
   valley within two pixels of the last;
4. each corner where the strength stays below :data:`GROOVE_MIN` for :data:`GROOVE_GAP`
   columns (0.08 d);
5. checks before a corner is trusted (issue 16: "every relief point needs a confidence and a
   check against the scan's colour and geometry"): where the surface has a texture and its lips
   are redder than the skin around (:func:`lip_colour_ends`), a line that runs on beyond the
   lips' colour stops where the colour does (a smile line or a nasolabial crease continues the
   groove, not the lips); and a mouth must be as wide as adult mouths are, relative to the
   outer eye corners (:data:`WIDTH_RANGE`), each corner within :data:`HALF_WIDTH_MAX` of the
   midline, or its corners are dropped.

The same function runs on the prototype and on the scan, so the pairs correspond by
construction (the prototype's own slit is open: the rays see into it, which counts as
groove). On ICT identities 10–29 (the tuning set) the corners found lie 1.2 mm from iBUG 49 /
55 on average (lateral 0.9, vertical 0.5, depth 0.4 mm), on fresh identities 30–49 1.4 mm;
the adapted head put them 3.6 mm off. On the one real scan at hand (MeshMonk's DemoFace) the
crease runs on about 5 mm beyond each annotated corner, and the corners come out that much
wider: they only nudge the pre-warp (ridge 1), but real faces may want a stricter end.
On the real-scan benchmark's fran (independent scanner) the groove at the midline is too weak
(11.6 < :data:`GROOVE_MIN`) and no corner is found at all: its mouth, 0.69 outer-eye distances
wide, keeps the prototype's width (benchmarks/results/realscans.md).

Examples
--------
>>> import numpy as np
>>> from adapt.fit.lips import groove_strength
>>> y = np.linspace(-10, 10, 81)
>>> z = np.abs(y)[:, None] * np.ones((1, 5))  # a V-shaped valley along x at y = 0
>>> s = groove_strength(z, h=0.25, d=50.0)
>>> int(np.argmax(s[:, 2])), bool(s[40, 2] > 0)
(40, True)
"""

from __future__ import annotations

import warnings

import numpy as np
from scipy.ndimage import distance_transform_edt, gaussian_filter

from adapt.fit.intersect import TargetIntersector
from adapt.fit.profile import eyes_and_lip
from adapt.scan.meshing import texture_at_hits

#: the corner points, each with the iBUG point it stands for (a click of it makes it unnecessary)
LIP_POINTS = {"lips_corner_right": "ibug49", "lips_corner_left": "ibug55"}
#: groove strength (``z_yy · d``) below which the lip line has ended; on ICT identities 10–29
#: the line runs at 30–60 between the corners, the cheek beyond them below 10
GROOVE_MIN = 16.0
#: columns (0.01 d each) below :data:`GROOVE_MIN` in a row that end the line: a groove can
#: weaken for a few millimetres before the corner. 3 to 12 are alike on ICT identities 10–29
#: (15 loses a corner); 3 stopped 11 mm short on a fresh identity whose groove fades for
#: 3 mm. The middle of that range.
GROOVE_GAP = 8
#: mouth width (corner to corner, along x) as a fraction of the outer eye corners' distance:
#: ICT identities 0–49 span 0.445–0.677 (median 0.56), the real scans' annotations 0.46 (Lee
#: Perry-Smith), 0.55 (DemoFace) and 0.69 (fran); the range leaves a margin on both sides
#: (the brief's 0.45–0.65 would refuse fran's own mouth)
WIDTH_RANGE = (0.38, 0.8)
#: a corner's largest distance from the lip top's x, in outer-eye distances (half the widest
#: mouth plus the asymmetry of a slightly turned or lopsided mouth)
HALF_WIDTH_MAX = 0.45
#: redness ``(R − G) / (R + G + B)`` of the lips above the skin's (a chromaticity: the
#: scanner's shading divides out) below which the colour says nothing: the real scans' lips
#: stand 0.16 (Lee Perry-Smith) and 0.05 (fran) above their skin; the ICT benchmark's skin is
#: one colour, lips included (about 0)
COLOUR_MIN = 0.03
#: a column is still lip where its redness is above this fraction of the way from the skin's
#: to the lips' (the middle: on Lee Perry-Smith, independent scanner, the colour ends 2.1 and
#: 0.4 mm inside the annotated corners, the groove 0.5 mm inside and 0.7 mm outside)
COLOUR_LEVEL = 0.5
#: where the relief shows no groove and the colour's dark line stands in, the line has ended
#: where its strength falls below this fraction of its strength at the midline (the colour
#: has no absolute scale: exposure, skin and scanner differ)
DARK_LINE_END = 0.25
#: how far (eye–lip heights ``d``) the groove may run on beyond the colour's end before the
#: colour's end is taken instead: the colour ends a little inside the corner, where the
#: vermilion thins out (about 3 mm)
COLOUR_TOL = 0.06


def groove_strength(z, h: float, d: float) -> np.ndarray:
    """Strength of a horizontal groove at every pixel of a depth image.

    Parameters
    ----------
    z : (H, W) array
        Depth (+z towards the viewer), rows along y, pixel size ``h``; no NaN.
    h : float
        Pixel size.
    d : float
        Eye–lip height: the image is smoothed over ``0.02 d`` and the strength is
        ``d · ∂²z/∂y²``, positive in a valley.
    """
    zs = gaussian_filter(np.asarray(z, float), 0.02 * d / h)
    return np.gradient(np.gradient(zs, h, axis=0), h, axis=0) * d


def trace_groove(s, row: int, col: int, step: int = 2):
    """Rows of the strongest valley in every column of ``s``, traced from ``(row, col)``
    outwards in both directions, moving at most ``step`` rows per column."""
    ny, nx = s.shape
    rows = np.empty(nx, np.int64)
    rows[col] = row
    for sgn in (-1, 1):
        i = row
        for j in range(col + sgn, nx if sgn > 0 else -1, sgn):
            lo, hi = max(i - step, 0), min(i + step + 1, ny)
            i = lo + int(np.argmax(s[lo:hi, j]))
            rows[j] = i
    return rows


def _end(strength, start: int, sgn: int, floor: float = GROOVE_MIN) -> int | None:
    """Last column at least ``floor`` strong walking from ``start`` in direction ``sgn`` (None:
    the line runs off the image, so its end is not seen)."""
    last, weak, j = start, 0, start
    while 0 <= j + sgn < len(strength):
        j += sgn
        if strength[j] < floor:
            weak += 1
            if weak >= GROOVE_GAP:
                return last
        else:
            weak, last = 0, j
    return None


def _redness(vertices, faces, uv, texture, tri, loc) -> np.ndarray:
    """``(R − G) / (R + G + B)`` of ``texture`` where the rays hit (``tri``, ``loc``); NaN for
    a miss."""
    rgb = texture_at_hits(vertices, faces, uv, texture, tri, loc).astype(float)
    red = (rgb[:, 0] - rgb[:, 1]) / np.maximum(rgb.sum(1), 1e-6)
    return np.where(tri >= 0, red, np.nan)


def _luminance(vertices, faces, uv, texture, tri, loc) -> np.ndarray:
    """Mean of R, G, B where the rays hit, NaN for a miss."""
    return np.where(tri >= 0, texture_at_hits(vertices, faces, uv, texture, tri, loc).astype(float).mean(1), np.nan)


def dark_line_strength(lum, h: float, d: float) -> np.ndarray:
    """Strength of a horizontal dark line at every pixel of a luminance image: the colour's
    counterpart of :func:`groove_strength` (the shadow where the lips meet).

    ``lum`` is divided by its median (a number without units, whatever the exposure) and its
    holes take the nearest seen value; the strength is then :func:`groove_strength` of it
    scaled by ``d``, positive along a line darker than above and below it.

    >>> y = np.linspace(-10, 10, 81)
    >>> lum = 0.5 + 0.02 * np.abs(y)[:, None] * np.ones((1, 5))  # darkest along y = 0
    >>> s = dark_line_strength(lum, h=0.25, d=50.0)
    >>> int(np.argmax(s[:, 2])), bool(s[40, 2] > 0)
    (40, True)
    """
    lum = np.asarray(lum, float)
    bad = ~np.isfinite(lum)
    if bad.all():
        return np.zeros_like(lum)
    near = distance_transform_edt(bad, return_distances=False, return_indices=True)
    lum = lum[near[0], near[1]]
    return groove_strength(lum / max(float(np.median(lum)), 1e-6) * d, h, d)


def lip_colour_ends(red, rows, col: int, h: float, d: float):
    """Where the lips' colour ends along a traced lip line.

    Parameters
    ----------
    red : (H, W) array
        Redness of the depth image's pixels (NaN where unknown).
    rows : (W,) int array
        The traced line's row in every column; ``col`` its midline column.
    h, d : float
        Pixel size and eye–lip height.

    Returns
    -------
    (right, left) or None
        The last lip-coloured column on each side of ``col`` (a side None where the colour
        runs off the image); None when the lips are not redder than the skin by
        :data:`COLOUR_MIN` (no texture worth the name, lipstick-free pale lips, a grey scan).
    """
    ny, nx = red.shape
    dist = np.abs(np.arange(ny)[:, None] - np.asarray(rows)[None, :])
    with warnings.catch_warnings():  # columns all holes are NaN, and say so
        warnings.simplefilter("ignore", RuntimeWarning)
        # the lips' colour in a band about the line (±0.05 d: the vermilion's height near
        # the corners), its upper quartile: the slit's shadow and a dark lip line must not
        # hide it
        lipcol = np.nanpercentile(np.where(dist <= 0.05 * d / h, red, np.nan), 75, axis=0)
        # the skin: what lies 0.25 d or more from the line (the chin, the cheeks)
        skin = np.nanmedian(np.where(dist >= 0.25 * d / h, red, np.nan))
        reach = int(0.1 * d / h)
        lip = np.nanmedian(lipcol[max(col - reach, 0):col + reach + 1])
    if not np.isfinite(lip) or not np.isfinite(skin) or lip - skin < COLOUR_MIN:
        return None
    is_lip = np.nan_to_num(lipcol, nan=-np.inf) > skin + COLOUR_LEVEL * (lip - skin)
    ends = []
    for sgn in (-1, 1):
        last, weak, j, end = col, 0, col, None
        while 0 <= j + sgn < nx:
            j += sgn
            if is_lip[j]:
                weak, last = 0, j
            else:
                weak += 1
                if weak >= GROOVE_GAP:
                    end = last
                    break
        ends.append(end)
    return tuple(ends)


def _plausible(out: dict, m, outer: float) -> dict:
    """``out`` without the corners a mouth cannot have: each within :data:`HALF_WIDTH_MAX`
    outer-eye distances of the lip top, both together :data:`WIDTH_RANGE` wide."""
    for name in LIP_POINTS:
        if name in out and abs(out[name][0] - m[0]) > HALF_WIDTH_MAX * outer:
            del out[name]
    if all(n in out for n in LIP_POINTS):
        w = out["lips_corner_left"][0] - out["lips_corner_right"][0]
        if not WIDTH_RANGE[0] * outer <= w <= WIDTH_RANGE[1] * outer:
            for name in LIP_POINTS:
                del out[name]
    return out


def mouth_corners(vertices, faces, lm: dict, intersector=None, *, uv=None, texture=None) -> dict:
    """The mouth corners at the ends of the lip line (head frame: +y up, +z forwards).

    Parameters
    ----------
    vertices, faces : arrays
        The surface (the scan's F* or the prototype skin) in the head frame.
    lm : dict
        At least the four eye corners and ``upper_lip_top``.
    intersector : adapt.fit.intersect.TargetIntersector, optional
        Of the same mesh, to reuse its Embree scene (and its ``uv`` when ``uv`` is not given).
    uv, texture : arrays, optional
        The surface's texture coordinates (per vertex, OBJ convention) and its reflectance
        (``(H, W, 3)`` float RGB): where given, the lips' colour bounds the groove
        (:func:`lip_colour_ends`).

    Returns
    -------
    dict
        ``{"lips_corner_right": (3,), "lips_corner_left": (3,), "lips_stomion": (3,)}``, a
        corner missing where its end is not seen or not trusted (a line that stopped short,
        wandered off, or makes a mouth too narrow or too wide for the eyes); {} when there is
        no lip line (open mouth, beard, holes). ``lips_stomion`` is where the line crosses the midline: as an RBF point
        it did not help (ICT identities 10–29, 1.78 mm either way), it places the band of
        :func:`adapt.fit.profile.labrale_inferius`.
    """
    V = np.asarray(vertices, float)
    ref = eyes_and_lip(lm)
    if ref is None or len(faces) == 0:
        return {}
    le, re, c, m, d = ref
    e = abs(le[0] - re[0])  # eye distance
    if e <= 0:
        return {}
    h = d / 100
    xs = m[0] - 0.75 * e + h * np.arange(int(1.5 * e / h) + 1)
    ys = m[1] - 0.5 * d + h * np.arange(int(0.52 * d / h) + 1)
    gx, gy = np.meshgrid(xs, ys)
    o = np.column_stack([gx.ravel(), gy.ravel(), np.full(gx.size, V[:, 2].max() + 10.0)])
    target = intersector or TargetIntersector(V, faces, uv)
    tri, loc = target.first_hits(o, np.tile([0.0, 0.0, -1.0], (len(o), 1)), exact=False)
    hole = (tri < 0).reshape(gx.shape)
    if hole.mean() > 0.3:
        return {}
    z = loc[:, 2].reshape(gx.shape)
    near = distance_transform_edt(hole, return_distances=False, return_indices=True)
    z = z[near[0], near[1]]  # holes: the nearest surface
    s = groove_strength(z, h, d)
    # where the rays see through the slit the lips part: groove by definition
    s[hole] = np.maximum(s[hole], 2 * GROOVE_MIN)
    col = int(np.argmin(np.abs(xs - m[0])))
    band = np.flatnonzero((ys >= m[1] - 0.4 * d) & (ys <= m[1] - 0.02 * d))
    row = band[np.argmax(s[band, col])]
    uv = target.uv if uv is None else uv
    textured = uv is not None and texture is not None
    floor = GROOVE_MIN
    if s[row, col] < GROOVE_MIN:
        if not textured:
            return {}
        # the relief shows no line where the lips meet (a soft mouth, a smoothing scanner):
        # the colour's dark line between the lips stands in for it
        s = dark_line_strength(_luminance(V, faces, uv, texture, tri, loc).reshape(gx.shape), h, d)
        row = band[np.argmax(s[band, col])]
        if not s[row, col] > 0:
            return {}
        floor = DARK_LINE_END * s[row, col]
    rows = trace_groove(s, row, col)
    strength = s[rows, np.arange(len(xs))]
    out = {"lips_stomion": np.array([xs[col], ys[row], z[row, col]])}
    colour = None
    if textured:
        colour = lip_colour_ends(_redness(V, faces, uv, texture, tri, loc).reshape(gx.shape), rows, col, h, d)
    for k, (name, sgn) in enumerate((("lips_corner_right", -1), ("lips_corner_left", 1))):  # right = −x
        j = _end(strength, col, sgn, floor)
        c_end = None if colour is None else colour[k]
        if c_end is not None and (j is None or sgn * (j - c_end) * h > COLOUR_TOL * d):
            j = c_end  # the groove runs on beyond the lips: the colour's end is the corner
        # a mouth is at least 0.4 eye distances wide and its corners within 0.2 d of the
        # height where the lips meet (ICT ids 10–29: 0.54–0.97 e wide, within 0.07 d): a line
        # that stopped short or wandered off into another crease is not a mouth's
        if j is not None and abs(xs[j] - m[0]) >= 0.2 * e and abs(ys[rows[j]] - ys[row]) <= 0.2 * d:
            out[name] = np.array([xs[j], ys[rows[j]], z[rows[j], j]])
    try:
        outer = abs(float(lm["left_eye_outer"][0]) - float(lm["right_eye_outer"][0]))
    except KeyError:  # eye centres without the corners: outer corners lie ~1.45 times as far apart
        outer = 1.45 * e
    return _plausible(out, m, outer)
