"""The brows from the scan's colour: the upper margin of each eyebrow above the clicked eyes.

Six clicks say nothing about the brows, and brows differ between people by more than any other
feature near the eyes: on a real scan (Lee Perry-Smith, eyes closed) the prototype's brows,
placed by the eye corners alone, sat 7–8 mm above the person's (issue 16). The relief hardly
shows a brow; its colour does: brow hair is darker than the forehead skin above it. So, in the
head frame (+y up, +z forwards), for each of the prototype's brow points (iBUG 18–27, on the
upper margin of the eyebrow):

1. frontal rays down a vertical strip of F* at the point's lateral position, from just above the
   eye corners up the forehead, and the reflectance's luminance at every hit;
2. the scanner's shading taken out: the luminance over the whole brow region is fitted as
   ``a + b·n`` (first-order shading in the surface normal, a light from any direction), robustly
   (the brows and the hair are the outliers), and divided out;
3. the upper margin: the strongest step along the strip from dark below to light above
   (:func:`upper_margin`), its contrast a fraction of the skin's luminance above;
4. a point counts only when its margin is contrasted enough (:data:`CONTRAST_MIN`) and moves with
   its brow's other points (:data:`ARC_TOL`, :func:`_agreeing`); a brow needs two of its five,
   and its other points (a faint end, a gap in the hair) move as the found ones do
   (:func:`_carried`).

A brow the colour does not show (a blond brow, a colourless scan, a fringe over the forehead)
is placed at the height real faces' brows have above the eyes (:func:`prior_points`,
:data:`BROW_PRIOR_MM`), not left at the prototype's, which is 6–10 mm higher.
"""

from __future__ import annotations

import numpy as np
from scipy.ndimage import gaussian_filter1d

from adapt.fit.intersect import TargetIntersector
from adapt.fit.profile import eyes_and_lip
from adapt.scan.meshing import texture_at_hits
from headfit.triangles import barycentric, vertex_normals

#: The brow points, subject's right (18–22) then left (23–27).
BROW_POINTS = tuple(f"ibug{i}" for i in range(18, 28))
#: Contrast of the brow's margin against the forehead (a fraction of the skin's luminance) below
#: which no brow is seen: skin texture and freckles stay under 0.05.
CONTRAST_MIN = 0.12
#: Largest difference (in eye–lip heights ``d``) between a brow point's shift from the
#: prototype's brow and its brow's median shift.
ARC_TOL = 0.05
#: The search strip above the eye-corner line, in eye–lip heights ``d``: brows' upper margins
#: lie 0.15–0.45 d above it (ICT's generic head: 0.26–0.41 d).
STRIP = (0.06, 0.62)
#: How far (eye–lip heights ``d``) below and above the prototype's brow point its margin is
#: sought: about 14 mm down, 10 mm up; lower lies the upper lid's edge.
REACH = (0.2, 0.15)
#: The width of the brow band and of the skin above it that the margin's step compares, in
#: eye–lip heights ``d`` (about 4 mm).
EDGE = 0.06
#: Where a brow's upper margin lies when the colour shows none (a colourless scan, blond or
#: faint brows): the height (mm) above the eye-corner midpoint of each brow point, lateral to
#: medial, for outer eye corners 90 mm apart. The mean of two real faces' annotations
#: (benchmarks/data/realscan_landmarks: Lee Perry-Smith, fran) and of iBUG's own annotation of
#: a frontal photograph (../shared/data/photos/takeo.pts), each within 3 mm of it; a third real
#: face left out of the mean (DemoFace) lies within 0.8 mm. The default prototype's brows
#: (ICT-FaceKit's brow vertices: 18.6, 26.3, 29.1, 28.5, 25.7) sit 6–10 mm higher (issue 16).
BROW_PRIOR_MM = (12.1, 17.8, 20.1, 19.3, 15.2)


def _luminance(rgb) -> np.ndarray:
    rgb = np.asarray(rgb, float)
    return rgb @ np.array([0.2126, 0.7152, 0.0722])


def _shading_removed(L, normals, ok) -> np.ndarray:
    """``L / (a + b·n)`` with the first-order shading fitted robustly over ``ok`` samples."""
    A = np.column_stack([np.ones(len(L)), normals])
    w = ok.astype(float)
    coef = None
    for _ in range(4):
        if w.sum() < 20:
            return L
        coef, *_ = np.linalg.lstsq(A * w[:, None], L * w, rcond=None)
        r = L - A @ coef
        s = 1.4826 * np.median(np.abs(r[w > 0])) + 1e-6
        w = ok * (np.abs(r) < 2.5 * s)
    shade = A @ coef
    return L / np.maximum(shade, 1e-3 * max(float(np.median(shade[ok])), 1e-6))


def upper_margin(L, ys, d: float):
    """``(y of the upper margin, contrast)`` of the brow in a luminance strip, or None.

    The margin is the strongest step from dark below to light above: the mean luminance over
    :data:`EDGE` d above a height minus the mean below it, over the luminance above (so the
    contrast is a fraction of the forehead's skin).

    Examples
    --------
    >>> ys = np.linspace(0.0, 40.0, 161)
    >>> L = np.where((ys > 12) & (ys < 20), 0.3, 0.7)
    >>> y, contrast = upper_margin(L, ys, d=70.0)
    >>> round(y, 1), round(contrast, 2)
    (19.9, 0.57)
    """
    h = ys[1] - ys[0]
    w = max(2, int(round(EDGE * d / h)))
    if len(L) < 2 * w + 1:
        return None
    c = np.concatenate([[0.0], np.cumsum(L)])
    k = np.arange(w, len(L) - w + 1)  # the step between samples k - 1 and k
    above = (c[k + w] - c[k]) / w
    below = (c[k] - c[k - w]) / w
    score = (above - below) / np.maximum(above, 1e-6)
    i = int(np.argmax(score))
    return float(0.5 * (ys[k[i] - 1] + ys[k[i]])), float(score[i])


def _carried(side, out: dict, proto_brows: dict) -> dict:
    """The points of one brow that no margin was found for, moved as the found ones moved: the
    found points' vertical shift from the prototype's brow, interpolated along the brow and held
    constant beyond its found ends (a brow keeps its arc, step 4). ``{name: (x, y)}``.

    >>> proto = {"a": (0.0, 20.0), "b": (10.0, 22.0), "c": (20.0, 24.0)}
    >>> _carried(("a", "b", "c"), {"a": (0.0, 12.0), "b": (10.0, 15.0)}, proto)
    {'c': (20.0, 17.0)}
    """
    found = sorted((proto_brows[n][0], out[n][1] - proto_brows[n][1]) for n in side if n in out)
    if len(found) < 2:
        return {}
    x, shift = np.array(found).T
    return {n: (proto_brows[n][0], float(proto_brows[n][1] + np.interp(proto_brows[n][0], x, shift)))
            for n in side if n not in out and n in proto_brows}


def _agreeing(shift, d: float) -> np.ndarray:
    """(n,) bool: the points of one brow whose shift from the prototype's brow (found height minus
    the prototype's) lies within :data:`ARC_TOL` d of the brow's median shift: a person's brow
    sits higher or lower and tilts, its arc keeps its shape; a point off it caught another edge.

    >>> _agreeing(np.array([-6.0, -5.5, -7.0, 4.0]), d=70.0).tolist()
    [True, True, True, False]
    """
    return np.abs(shift - np.median(shift)) <= ARC_TOL * d


def brow_points(vertices, faces, uv, texture, lm: dict, proto_brows: dict, intersector=None,
                step: float | None = None) -> dict:
    """The upper margins of the brows on a textured surface, in the head frame.

    Parameters
    ----------
    vertices, faces, uv, texture
        The scan's F* in the head frame with its texture coordinates (v = 1 − y/H) and
        reflectance.
    lm : dict
        At least the four eye corners and ``upper_lip_top`` (head frame).
    proto_brows : dict
        The prototype's brow points (``ibug18`` … ``ibug27``) where the similarity puts them: the
        lateral position of each strip.
    intersector : TargetIntersector, optional
        Of the same mesh, to reuse its Embree scene.

    Returns
    -------
    dict
        ``ibugNN`` → (3,) point on F* for every brow point that passed, and ``"contrast"`` →
        {name: peak darkness} for every strip that had a band (passed or not).
    """
    ref = eyes_and_lip(lm)
    if ref is None or texture is None or uv is None or not proto_brows:
        return {}
    le, re, c, m, d = ref
    h = step or d / 200
    eye_y = 0.5 * (le[1] + re[1])
    ys = eye_y + STRIP[0] * d + h * np.arange(int((STRIP[1] - STRIP[0]) * d / h) + 1)
    names = [n for n in BROW_POINTS if n in proto_brows]
    xs = np.array([proto_brows[n][0] for n in names])
    offsets = np.array([-0.01, 0.0, 0.01]) * d  # three columns per strip, averaged
    gx = (xs[:, None, None] + offsets[None, None, :]) * np.ones((1, len(ys), 1))
    gy = np.broadcast_to(ys[None, :, None], gx.shape)
    V = np.asarray(vertices, float)
    o = np.column_stack([gx.ravel(), gy.ravel(), np.full(gx.size, V[:, 2].max() + 10.0)])
    target = intersector or TargetIntersector(V, faces, uv)
    tri, loc = target.first_hits(o, np.tile([0.0, 0.0, -1.0], (len(o), 1)), exact=False)
    hit = tri >= 0
    if hit.mean() < 0.5:
        return {}
    f = np.asarray(faces, np.int64)
    t = np.maximum(tri, 0)
    bary = barycentric(np.nan_to_num(loc), V[f[t]])
    L = _luminance(texture_at_hits(V, f, uv, texture, tri, loc))
    normals = np.einsum("nk,nkc->nc", bary, vertex_normals(V, f)[f[t]])  # smooth: facets would show
    L = np.where(hit, _shading_removed(L, normals, hit & np.isfinite(L)), np.nan)
    L = L.reshape(gx.shape)
    seen = np.isfinite(L)
    L = np.where(seen, L, 0.0).sum(axis=2) / np.where(seen.any(axis=2), seen.sum(axis=2), np.nan)  # mean of the seen
    out, contrast = {}, {}
    found = []
    for i, name in enumerate(names):
        col = L[i]
        ok = np.isfinite(col)
        if ok.sum() < 0.8 * len(col):
            continue
        col = np.interp(ys, ys[ok], col[ok])
        yp = proto_brows[name][1]
        near = (ys >= yp - REACH[0] * d - EDGE * d) & (ys <= yp + REACH[1] * d + EDGE * d)
        res = upper_margin(gaussian_filter1d(col, sigma=max(1.0, 0.01 * d / h))[near], ys[near], d)
        if res is None:
            continue
        y, peak = res
        contrast[name] = round(peak, 3)
        if peak >= CONTRAST_MIN:
            found.append((name, xs[i], y))
    for side in (BROW_POINTS[:5], BROW_POINTS[5:]):
        pts = [p for p in found if p[0] in side]
        if len(pts) < 2:
            continue
        shift = np.array([p[2] - proto_brows[p[0]][1] for p in pts])
        keep = _agreeing(shift, d)
        if keep.sum() < 2:
            continue
        for (name, xi, yi), k in zip(pts, keep):
            if k:
                out[name] = (xi, yi)
        out.update(_carried(side, out, proto_brows))
    if not out:
        return {"contrast": contrast} if contrast else {}
    names_out = list(out)
    o = np.array([[out[n][0], out[n][1], V[:, 2].max() + 10.0] for n in names_out])
    tri, loc = target.first_hits(o, np.tile([0.0, 0.0, -1.0], (len(o), 1)))
    res = {n: loc[i] for i, n in enumerate(names_out) if tri[i] >= 0}
    res["contrast"] = contrast
    return res


def prior_points(lm: dict, proto_brows: dict, intersector) -> dict:
    """The brow points ``proto_brows`` (name → point; only its lateral position counts) at the
    height :data:`BROW_PRIOR_MM` gives above the eyes, on the surface (frontal rays), head frame.

    For the brows :func:`brow_points` cannot see: a prior from real faces rather than the
    prototype's own brow height. ``lm`` needs the four eye corners and ``upper_lip_top``.
    """
    ref = eyes_and_lip(lm)
    if ref is None or not proto_brows or "right_eye_outer" not in lm or "left_eye_outer" not in lm:
        return {}
    scale = float(np.linalg.norm(np.asarray(lm["left_eye_outer"], float) - np.asarray(lm["right_eye_outer"], float))) / 90.0
    height = {**dict(zip(BROW_POINTS[:5], BROW_PRIOR_MM)), **dict(zip(BROW_POINTS[5:], BROW_PRIOR_MM[::-1]))}
    names = [n for n in proto_brows if n in height]
    if not names:
        return {}
    top = float(np.asarray(intersector.vertices)[:, 2].max()) + 10.0
    o = np.array([[proto_brows[n][0], ref[2][1] + height[n] * scale, top] for n in names])
    tri, loc = intersector.first_hits(o, np.tile([0.0, 0.0, -1.0], (len(o), 1)))
    return {n: loc[i] for i, n in enumerate(names) if tri[i] >= 0}
