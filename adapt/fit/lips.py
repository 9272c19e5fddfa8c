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
   columns (0.08 d).

The same function runs on the prototype and on the scan, so the pairs correspond by
construction (the prototype's own slit is open: the rays see into it, which counts as
groove). On ICT identities 10–29 (the tuning set) the corners found lie 1.2 mm from iBUG 49 /
55 on average (lateral 0.9, vertical 0.5, depth 0.4 mm), on fresh identities 30–49 1.4 mm;
the adapted head put them 3.6 mm off. On the one real scan at hand (MeshMonk's DemoFace) the
crease runs on about 5 mm beyond each annotated corner, and the corners come out that much
wider: they only nudge the pre-warp (ridge 1), but real faces may want a stricter end.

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

import numpy as np
from scipy.ndimage import distance_transform_edt, gaussian_filter

from adapt.fit.intersect import TargetIntersector
from adapt.fit.profile import eyes_and_lip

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


def _end(strength, start: int, sgn: int) -> int | None:
    """Last strong column walking from ``start`` in direction ``sgn`` (None: the line runs
    off the image, so its end is not seen)."""
    last, weak, j = start, 0, start
    while 0 <= j + sgn < len(strength):
        j += sgn
        if strength[j] < GROOVE_MIN:
            weak += 1
            if weak >= GROOVE_GAP:
                return last
        else:
            weak, last = 0, j
    return None


def mouth_corners(vertices, faces, lm: dict, intersector=None) -> dict:
    """The mouth corners at the ends of the lip line (head frame: +y up, +z forwards).

    Parameters
    ----------
    vertices, faces : arrays
        The surface (the scan's F* or the prototype skin) in the head frame.
    lm : dict
        At least the four eye corners and ``upper_lip_top``.
    intersector : adapt.fit.intersect.TargetIntersector, optional
        Of the same mesh, to reuse its Embree scene.

    Returns
    -------
    dict
        ``{"lips_corner_right": (3,), "lips_corner_left": (3,), "lips_stomion": (3,)}``, a
        corner missing where its end is not seen; {} when there is no lip line (open mouth,
        beard, holes). ``lips_stomion`` is where the line crosses the midline: as an RBF point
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
    tri, loc = (intersector or TargetIntersector(V, faces)).first_hits(o, np.tile([0.0, 0.0, -1.0], (len(o), 1)),
                                                                        exact=False)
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
    if s[row, col] < GROOVE_MIN:
        return {}
    rows = trace_groove(s, row, col)
    strength = s[rows, np.arange(len(xs))]
    out = {"lips_stomion": np.array([xs[col], ys[row], z[row, col]])}
    for name, sgn in (("lips_corner_right", -1), ("lips_corner_left", 1)):  # right = −x
        j = _end(strength, col, sgn)
        # a mouth is at least 0.4 eye distances wide and its corners within 0.2 d of the
        # height where the lips meet (ICT ids 10–29: 0.54–0.97 e wide, within 0.07 d): a line
        # that stopped short or wandered off into another crease is not a mouth's
        if j is not None and abs(xs[j] - m[0]) >= 0.2 * e and abs(ys[rows[j]] - ys[row]) <= 0.2 * d:
            out[name] = np.array([xs[j], ys[rows[j]], z[rows[j], j]])
    return out
