"""Clicks and the detector together: clicked points win, the detector supplies the rest.

A person clicks a few landmarks (the paper's six, say); the detector (:mod:`landmarks.auto`)
finds all of iBUG's 68 but each a few pixels off, and off in a way that varies smoothly over
the face (its mesh sits a little wide, a little low). So the detector's points are carried onto
the clicks by a smooth 2D warp fitted where both exist — a thin-plate spline with an affine
part — and only the points nobody clicked are taken from it, warped. Each merged point has a
confidence: 1 for a click, the detector's own for the others.

Examples
--------
>>> clicked = {"a": (10.0, 10.0), "b": (30.0, 10.0), "c": (20.0, 30.0)}
>>> found = {"a": (11.0, 12.0), "b": (31.0, 12.0), "c": (21.0, 32.0), "d": (21.0, 22.0)}
>>> points, source, _ = merge_clicks_and_suggestions(clicked, found)
>>> [round(v, 6) for v in points["d"]], source["d"], source["a"]
([20.0, 20.0], 'suggested', 'clicked')
"""

from __future__ import annotations

import numpy as np

#: Fewer common points than this fit no spline: an affine map needs three, a spline one more.
MIN_FOR_SPLINE = 4
#: The spline's smoothing, in squared pixels: clicks themselves are a pixel or so off, so the
#: warp need not pass through them exactly.
SMOOTHING = 1.0
#: Points the detector does not find but extrapolates (the hairline: the facial thirds from
#: its nasion and subnasale, :mod:`landmarks.auto`). Their clicks win as any click does, but
#: they fit no warp: a clicked hairline 40 mm above the extrapolated one (a receding hairline)
#: would drag the detector's brows up with it (real-scan benchmark, issue 16: brows 5.1 mm with
#: the six clicks and the detector, 2.7 with the detector alone).
EXTRAPOLATED = ("hairline",)


def _warp(src: np.ndarray, dst: np.ndarray):
    """The smooth 2D map that carries ``src`` onto ``dst`` as well as their number allows:
    a thin-plate spline (4+ points), an affine map (3), a translation (1–2), the identity (0)."""
    n = len(src)
    if n >= MIN_FOR_SPLINE:
        # lazy: scipy.interpolate is a few tenths of a second of every run's start-up, and only
        # a merge of clicks with the detector's points needs it
        from scipy.interpolate import RBFInterpolator

        return RBFInterpolator(src, dst - src, kernel="thin_plate_spline", smoothing=SMOOTHING, degree=1)
    if n == 3:
        A = np.c_[src, np.ones(3)]
        M = np.linalg.lstsq(A, dst, rcond=None)[0]
        return lambda p: np.c_[p, np.ones(len(p))] @ M - p
    shift = (dst - src).mean(0) if n else np.zeros(2)
    return lambda p: np.broadcast_to(shift, p.shape)


def merge_clicks_and_suggestions(clicked: dict, suggested: dict, confidence: dict | None = None,
                                 extrapolated=EXTRAPOLATED):
    """Merge clicked landmarks with the detector's suggestions for the same image.

    Parameters
    ----------
    clicked : dict of str to (x, y)
        The person's clicks (pixels of the image, our convention).
    suggested : dict of str to (x, y)
        The detector's points on the same image.
    confidence : dict of str to float, optional
        The detector's confidence per point (default 1).
    extrapolated : sequence of str
        Suggested points that are extrapolations, not detections (:data:`EXTRAPOLATED`): they
        take no part in fitting the warp.

    Returns
    -------
    points : dict of str to (x, y)
        Every clicked point as clicked, every other suggested point warped onto the clicks.
    source : dict of str to str
        ``"clicked"`` or ``"suggested"`` per point.
    point_confidence : dict of str to float
        1 for a click, the detector's confidence for the others.
    """
    confidence = confidence or {}
    common = [n for n in clicked if n in suggested and n not in extrapolated]
    src = np.array([suggested[n] for n in common], float).reshape(-1, 2)
    dst = np.array([clicked[n] for n in common], float).reshape(-1, 2)
    others = [n for n in suggested if n not in clicked]
    points = {n: (float(x), float(y)) for n, (x, y) in clicked.items()}
    source = {n: "clicked" for n in clicked}
    point_confidence = {n: 1.0 for n in clicked}
    if others:
        p = np.array([suggested[n] for n in others], float)
        moved = p + _warp(src, dst)(p)
        for n, (x, y) in zip(others, moved):
            points[n] = (float(x), float(y))
            source[n] = "suggested"
            point_confidence[n] = float(confidence.get(n, 1.0))
    return points, source, point_confidence
