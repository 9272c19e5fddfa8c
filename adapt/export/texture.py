"""Texture carry-over: the scan's reflectance through the eq-20 coordinates, baked into the atlas.

Zhang eq 20 gives every fitted vertex texture coordinates into the scan's reflectance image.
Beyond the paper we bake that into the *prototype's own UV atlas*, so every adapted head shares
one UV layout: each atlas texel is located in its prototype triangle (barycentric, via a
rasterisation of the UV layout that is cached per prototype), its scan coordinates are the
barycentric mix of the three vertices' eq-20 coordinates, and the reflectance is sampled there
(never where the scan's validity mask says a pixel holds no colour).

The atlas is :data:`DEFAULT_ATLAS` square unless asked otherwise; the bake runs at the size the
reflectance needs (a texel per reflectance pixel over the seen skin, :func:`work_size`) and is
upsampled to the atlas size.

Texels no scan pixel reaches are filled with the person's own skin: the tone is estimated from
skin texels only (the face's skin vertices, then a test in CIE Lab that drops hair, beard, brows
and dark or black pixels: :func:`skin_pixels`), the prototype's texture supplies the detail
(tone-matched per channel), and the seen skin's low-frequency colour (its shading and local
tone) continues a short way past the border of what the scan saw and fades to the de-shaded
tone, so filled and seen skin meet without a step. A feathered blend across that border (the
scan layer continued past it by OpenCV inpainting) removes what is left of the seam, and the
atlas gutters are dilated so filtering does not bleed.

The scalp is decided per head from what the scan saw of it (:mod:`adapt.export.scalp`): a bald
head stays bald, seen hair keeps its colour; ``info["scalp"]`` / ``info["hair"]`` report it.
"""

from __future__ import annotations

import cv2
import numpy as np

from adapt.export.colour import to_lab
from adapt.export.scalp import decide as decide_scalp
from headfit.errors import HeadfitError
from headfit.memo import LRU, content_key

_TEXEL_CACHE = LRU(5)  # per (uv, faces, size): one per prototype and atlas size
#: The atlas side by default (``--texture-size``).
DEFAULT_ATLAS = 2048
#: The smallest and largest atlas side accepted (powers of two between).
MIN_ATLAS, MAX_ATLAS = 256, 8192
#: The side of the grid the fill's low-frequency colour is worked out on.
_FILL_GRID = 256


def texel_map(uv, faces, size: tuple[int, int]):
    """For every texel centre of an ``(H, W)`` atlas: the UV triangle containing it and ``β``.

    Returns ``(tri, bary, gutter)`` with ``tri`` (H, W) int (−1 outside every triangle),
    ``bary`` (H, W, 3) and ``gutter`` (:func:`gutter_source`). Cached per (uv, faces, size).
    """
    return _texel_entry(uv, faces, size)[:3]


def _texel_entry(uv, faces, size):
    """:func:`texel_map`'s ``(tri, bary, gutter)`` followed by the same compactly, for
    :func:`bake`: the covered texels' flat indices, triangles and barycentrics (3, K), and the
    gutter texels with their source texels."""
    H, W = size
    uv = np.asarray(uv, float)
    faces = np.asarray(faces, np.int64)
    return _TEXEL_CACHE.get(content_key(uv, faces, np.array(size)), lambda: _build_texels(uv, faces, H, W))


def _build_texels(uv, faces, H, W):
    # Rasterise the UV layout: each triangle writes its index into an int32 image (texel
    # centres at integer coordinates after the −0.5 shift; 4 bits of sub-pixel precision).
    # A texel on an edge goes to one of its triangles; its barycentrics are clipped to it.
    P = np.column_stack([uv[:, 0] * W - 0.5, (1 - uv[:, 1]) * H - 0.5])
    pts = np.round(P[faces] * 16).astype(np.int32)
    img = np.full((H, W), -1, np.int32)
    fill = cv2.fillConvexPoly
    for k, q in enumerate(list(pts)):  # (a list of row views: no array indexing per triangle)
        fill(img, q, k, cv2.LINE_8, 4)
    tri = img.ravel().astype(np.int64)
    bary = np.zeros((H * W, 3))
    k = tri >= 0
    ft = faces[tri[k]]
    a, b, c = (P[ft[:, j]] for j in range(3))
    flat = np.flatnonzero(k)
    p = np.column_stack([flat % W, flat // W]).astype(float)  # texel centres (x, y)
    v0, v1, v2 = b - a, c - a, p - a
    den = v0[:, 0] * v1[:, 1] - v1[:, 0] * v0[:, 1]
    den = np.where(np.abs(den) < 1e-20, 1e-20, den)
    bv = (v2[:, 0] * v1[:, 1] - v1[:, 0] * v2[:, 1]) / den
    bw = (v0[:, 0] * v2[:, 1] - v2[:, 0] * v0[:, 1]) / den
    bb = np.clip(np.column_stack([1 - bv - bw, bv, bw]), 0, None)
    bary[k] = bb / np.maximum(bb.sum(1, keepdims=True), 1e-12)
    tri = tri.reshape(H, W)
    src = gutter_source(tri >= 0)
    gut = np.flatnonzero(src != np.arange(H * W))
    out = (tri, bary.reshape(H, W, 3), src,
           flat, tri.ravel()[flat], np.ascontiguousarray(bary[flat].T), gut, src[gut])
    return out


def sample(image, uv) -> np.ndarray:
    """Bilinear samples of ``image`` at texture coordinates ``uv`` (…, 2) (v = 1 − y/H)."""
    img = np.asarray(image, np.float32)
    H, W = img.shape[:2]
    uv = np.asarray(uv, np.float32)
    shp = uv.shape[:-1]
    u = uv.reshape(-1, 2)
    n = len(u)
    if n == 0:
        return np.zeros((*shp, img.shape[2]), np.float32)
    cols = 1024  # cv2.remap wants maps smaller than 32767 in each dimension
    rows = -(-n // cols)
    mx = np.zeros(rows * cols, np.float32)
    my = np.zeros(rows * cols, np.float32)
    mx[:n] = u[:, 0] * W - 0.5
    my[:n] = (1 - u[:, 1]) * H - 0.5
    out = cv2.remap(img, mx.reshape(rows, cols), my.reshape(rows, cols), cv2.INTER_LINEAR,
                    borderMode=cv2.BORDER_REPLICATE)
    return out.reshape(-1, img.shape[2])[:n].reshape(*shp, img.shape[2])


def gutter_source(covered) -> np.ndarray:
    """For every texel, the flat index of the nearest covered texel (itself when covered)."""
    cov = np.asarray(covered, bool)
    H, W = cov.shape
    if cov.all() or not cov.any():
        return np.arange(H * W)
    _, labels = cv2.distanceTransformWithLabels((~cov).astype(np.uint8), cv2.DIST_L2, 3,
                                                labelType=cv2.DIST_LABEL_PIXEL)
    # labels number the zero (covered) pixels in raster order, from 1
    order = np.flatnonzero(cov.ravel())
    src = order[np.clip(labels.ravel() - 1, 0, len(order) - 1)]
    src[order] = order
    return src


def dilate_gutters(image, covered, source=None) -> np.ndarray:
    """Fill the empty gutters between charts with the nearest chart colour (no bleeding when
    the texture is filtered or mip-mapped)."""
    img = np.asarray(image, np.float32)
    H, W = img.shape[:2]
    src = gutter_source(covered) if source is None else source
    return img.reshape(H * W, -1)[src].reshape(img.shape)


def _items(rows) -> np.ndarray:
    """A C-contiguous (n, c) array as n opaque items of one row each: gathers and scatters of
    whole rows (texels) then copy one item per row rather than index the (k, c) elements one by
    one; the same bytes."""
    rows = np.asarray(rows)
    assert rows.ndim == 2 and rows.flags.c_contiguous
    return rows.view(f"V{rows.shape[1] * rows.itemsize}").reshape(-1)


_RESIZED = LRU(4)  # (content of a prototype texture, size) -> the texture area-resized to it


def _resized(image, wh) -> np.ndarray:
    """``image`` area-resized to ``wh`` as float32 — a fresh copy; the resize is kept per image
    content (the prototype's texture is resized for every head)."""
    def resize():
        return cv2.resize(np.asarray(image, np.float32), wh, interpolation=cv2.INTER_AREA)

    return _RESIZED.get((content_key(image), tuple(wh)), resize).copy()


def check_texture_size(n) -> int:
    """``n`` as an atlas side: a power of two from :data:`MIN_ATLAS` to :data:`MAX_ATLAS`.

    Raises
    ------
    HeadfitError
        Anything else (one line).
    """
    try:
        k = int(n)
        ok = k == n if not isinstance(n, str) else str(k) == n.strip()
    except (TypeError, ValueError):
        k, ok = 0, False
    if not ok or k < MIN_ATLAS or k > MAX_ATLAS or k & (k - 1):
        raise HeadfitError(f"texture size must be a power of two from {MIN_ATLAS} to {MAX_ATLAS} "
                           f"(256, 512, 1024, 2048, 4096, 8192), not {n!r}")
    return k


def bake(proto_uv, faces, scan_uv, scan_texture, proto_texture=None, size=None, feather: int = 24,
         skin=None, confidence=None, valid=None, colour_correct: bool = False, eyes=None):
    """Bake the scan's reflectance into the prototype's atlas.

    Parameters
    ----------
    proto_uv : (N, 2)         prototype atlas coordinates
    faces : (M, 3)
    scan_uv : (N, 2)          eq-20 coordinates into ``scan_texture`` (NaN where not fitted)
    scan_texture : (h, w, 3)  float32 reflectance
    proto_texture : (H, W, 3), optional
        The prototype's skin texture: its detail, tone-matched to the scan's skin, fills what
        the scan does not see.
    size : (H, W), optional   atlas size (default :data:`DEFAULT_ATLAS` square). The bake runs
                              at the smallest power-of-two fraction of it that still has a texel
                              per reflectance pixel over the seen skin (:func:`work_size`) and
                              is upsampled to ``size``: more texels would hold no more detail.
    feather : int             width of the blend from scan to fill, in texels of a 512-wide atlas
    skin : (N,) bool, optional
        Vertices whose colour may count as skin (default: all fitted ones); the texels there
        are tested for skin colour too (:func:`skin_pixels`).
    confidence : (N,) float in [0, 1], optional
        Per-vertex trust in the scan colour (e.g. low where the scanner saw the skin at a
        grazing angle and the reflectance is dark); multiplies the blend weight.
    valid : (h, w) bool, optional
        Reflectance pixels that hold a colour; a texel whose sample touches any other is unseen.
    colour_correct : bool
        Exposure / white balance of the scan's colour (:func:`colour_gain`), off by default.
    eyes : (N,) bool, optional
        Vertices around the eye openings (the sclera for ``colour_correct``).

    Returns
    -------
    atlas : (H, W, 3) float32
    info : dict               ``seen_fraction``, ``skin_tone``, ``size``, ``work_size``,
                              ``skin_texels``, ``border_delta_e``, ``colour_correct``, ``scalp``
                              and ``hair`` (the module's docstring)
    """
    size = (DEFAULT_ATLAS, DEFAULT_ATLAS) if size is None else tuple(int(s) for s in size)
    faces = np.asarray(faces, np.int64)
    scan_uv = np.asarray(scan_uv, float)
    ok_v = np.isfinite(scan_uv).all(1)
    work = work_size(proto_uv, faces, scan_uv, scan_texture.shape[:2], size, skin)
    H, W = work
    tri, _, _, flat, ftri, fbary, gut, gsrc = _texel_entry(proto_uv, faces, work)
    covered = tri >= 0
    seen_texels = _SeenTexels(faces, ok_v, flat, ftri, fbary, H, W)
    scan_flat = seen_texels.scan_layer(scan_uv, scan_texture, valid)
    seen = seen_texels.seen
    skin_t = _skin_texels(seen_texels, scan_flat, skin)  # chromaticity: the same after an exposure
    gain = (colour_gain(scan_texture, scan_uv, scan_flat[skin_t.ravel()], eyes, valid)
            if colour_correct else None)
    if gain is not None:
        scan_flat *= gain["gain"]
        np.clip(scan_flat, 0, 1, out=scan_flat)
    trusted = _trusted(seen_texels, skin_t, confidence)
    grid = _skin_grid(scan_flat, trusted)
    tone = _skin_tone(scan_flat, skin_t, grid)
    scalp = decide_scalp(proto_texture, seen, scan_flat, tone, skin_t)
    if scalp is not None and scalp.bald_skin is not None and scalp.bald_skin.any():
        # a bald scalp's seen skin: its shading carries into the fill as the face's does
        grid = _skin_grid(scan_flat, trusted + _trusted(seen_texels, scalp.bald_skin, confidence))
    fill = _fill(proto_texture, tone, grid, covered, H, W, scalp)
    f = feather * max(H, W) / 512.0
    if seen.any() and not seen.all():
        out = _feathered_blend(fill, scan_flat, seen_texels, f, confidence)
    elif seen.all():
        out = scan_flat.reshape(H, W, 3)
    else:
        out = fill
    seam = border_delta_e(out, seen, skin_t, _fill_skin(fill, tone, covered), f) if seen.any() else None
    # dilate the gutters (dilate_gutters, in place: only the gutter texels change)
    o = out.reshape(H * W, -1)
    np.put(_items(o), gut, np.take(_items(o), gsrc))
    np.clip(out, 0, 1, out=out)
    if work != size:  # at least a texel per reflectance pixel already: the rest is interpolation
        out = cv2.resize(out, (size[1], size[0]), interpolation=cv2.INTER_LINEAR)
    info = {"seen_fraction": float(seen[covered].mean()) if covered.any() else 0.0,
            "skin_tone": [float(x) for x in tone], "size": list(size), "work_size": list(work),
            "skin_texels": int(skin_t.sum()), "border_delta_e": seam,
            "scalp": scalp and scalp.kind, "hair": scalp and {
                **scalp.info, "colour": None if scalp.colour is None else [float(x) for x in scalp.colour]}}
    if colour_correct:
        info["colour_correct"] = ({"applied": False, "reason": "no skin seen"} if gain is None else
                                  {"applied": True, **{k: v for k, v in gain.items() if k != "gain"},
                                   "gain": [float(x) for x in gain["gain"]]})
    return out, info


def work_size(proto_uv, faces, scan_uv, image_hw, size, skin=None) -> tuple[int, int]:
    """The size the bake needs: ``size`` halved while a texel still covers no more than one
    reflectance pixel over the seen skin triangles (their summed areas in pixels and in texels;
    the face's when ``skin`` is given), and at least 256 a side (the fill's detail)."""
    H, W = size
    faces = np.asarray(faces, np.int64)
    ok_f = np.isfinite(scan_uv).all(1)[faces].all(1)
    if skin is not None:
        sk = np.asarray(skin, bool)[faces].all(1)
        ok_f = ok_f & sk if (ok_f & sk).sum() >= 20 else ok_f
    if not ok_f.any():
        return (H, W)
    h, w = image_hw
    px = _areas(np.asarray(scan_uv, float)[faces[ok_f]] * (w, h))
    tx = _areas(np.asarray(proto_uv, float)[faces[ok_f]] * (W, H))
    density = np.sqrt(px.sum() / max(tx.sum(), 1e-12))  # reflectance pixels per texel, linear
    k = 1
    while (H % (2 * k) == 0 and W % (2 * k) == 0 and min(H, W) // (2 * k) >= min(256, min(H, W))
           and density * 2 * k <= 1.0):
        k *= 2
    return (H // k, W // k)


def _areas(tri2d) -> np.ndarray:
    """Areas of (n, 3, 2) triangles."""
    a, b, c = tri2d[:, 0], tri2d[:, 1], tri2d[:, 2]
    return 0.5 * np.abs((b[:, 0] - a[:, 0]) * (c[:, 1] - a[:, 1]) - (c[:, 0] - a[:, 0]) * (b[:, 1] - a[:, 1]))


class _SeenTexels:
    """The atlas texels the scan reaches (their triangle's three vertices all fitted), with
    their triangle's corners and barycentrics as columns (1-D gathers)."""

    def __init__(self, faces, ok_v, flat, ftri, fbary, H, W):
        self.H, self.W = H, W
        ok_f = ok_v[faces].all(1)  # per face first: far fewer lookups than one per texel corner
        sel = ok_f[ftri]
        self.index = flat[sel]  # the texels the scan reaches (flat indices, ascending)
        ok_t = np.zeros(H * W, bool)
        ok_t[self.index] = True
        self.seen = ok_t.reshape(H, W)
        ts = ftri[sel]
        self.corners = [np.take(faces[:, j], ts) for j in range(3)]
        self.bary = [row[sel] for row in fbary]

    def interpolate(self, per_vertex) -> np.ndarray:
        """A per-vertex value at each seen texel (the barycentric mix of its corners')."""
        b, tv = self.bary, self.corners
        return b[0] * np.take(per_vertex, tv[0]) + b[1] * np.take(per_vertex, tv[1]) + b[2] * np.take(per_vertex, tv[2])

    def scan_layer(self, scan_uv, scan_texture, valid=None) -> np.ndarray:
        """(H·W, 3) float32: the scan's reflectance at the seen texels (Zhang eq. 20's
        coordinates mixed across the texel's triangle), 0 elsewhere. With ``valid`` (the
        reflectance's pixels that hold a colour) a texel whose bilinear sample would touch any
        other pixel is dropped from the seen ones: black, unregistered pixels never count."""
        suv0 = np.ascontiguousarray(np.nan_to_num(scan_uv).T)
        suv = np.column_stack([self.interpolate(x) for x in suv0])
        if valid is not None:
            keep = sample(np.asarray(valid, np.float32)[..., None], suv)[:, 0] >= 0.999
            if not keep.all():
                self._keep(keep)
                suv = suv[keep]
        layer = np.zeros((self.H * self.W, 3), np.float32)
        np.put(_items(layer), self.index, _items(np.ascontiguousarray(sample(scan_texture, suv), np.float32)))
        return layer

    def _keep(self, keep) -> None:
        """Only the seen texels ``keep`` says stay seen."""
        self.index = self.index[keep]
        self.seen = np.zeros(self.H * self.W, bool)
        self.seen[self.index] = True
        self.seen = self.seen.reshape(self.H, self.W)
        self.corners = [c[keep] for c in self.corners]
        self.bary = [b[keep] for b in self.bary]


#: The skin of a head the scan gives no colour for (RGB in [0, 1]; the prototype's painted skin).
SKIN_TONE = (0.80, 0.62, 0.52)


#: Prototype masks that are not skin (lips, lids, the eye and mouth openings, nostrils).
NOT_SKIN = ("interior", "eyelid_rim", "inner_lips", "nostril", "upper_lip", "lower_lip", "vermilion",
            "upper_eyelid_R", "upper_eyelid_L", "lower_eyelid_R", "lower_eyelid_L", "mouth_slit", "eye_opening")


def skin_vertices(masks: dict, n: int):
    """(n,) bool: the prototype's face vertices that are plain skin (not :data:`NOT_SKIN`), the
    ones whose scan colour may count for the skin tone; None without a ``"face"`` mask."""
    if "face" not in masks:
        return None
    out = np.asarray(masks["face"], bool).copy()
    for name in NOT_SKIN:
        if name in masks:
            out &= ~np.asarray(masks[name], bool)
    return out


def skin_pixels(rgb) -> np.ndarray:
    """Which of the colours ``rgb`` (n, 3) in [0, 1] are skin: the robust majority of a face's
    pixels in chromaticity, without hair, beard, brows or black pixels.

    Not black (brightest channel above 0.1, CIE L* of about 10) nor clipped; within a few
    median absolute deviations of the median chromaticity ``(r, g) / (r + g + b)`` (shading
    changes brightness, not chromaticity); and not much darker than the median (dark hair and
    stubble share skin's hue but not its lightness). The first round's statistics come from the
    brighter class of the colours (Otsu's threshold on brightness: skin is lighter than hair
    and beard, even where they cover most of the face), the second's from the first's skin; at
    most 20 000 colours (evenly spaced) enter the statistics.
    """
    rgb = np.asarray(rgb, np.float32).reshape(-1, 3)
    if not len(rgb):
        return np.zeros(0, bool)
    s = rgb.sum(1)
    lum = s / 3
    chrom = rgb[:, :2] / np.maximum(s, 1e-6)[:, None]
    base = (rgb.max(1) > 0.1) & (rgb.max(1) < 0.995)
    step = max(1, len(rgb) // 20000)
    ok = base & (lum >= _otsu(lum[base][::step])) if base.sum() >= 10 else base
    for _ in range(2):
        sub = ok[::step]
        if sub.sum() < 10:
            return base
        c, l_ = chrom[::step][sub], lum[::step][sub]
        med = np.median(c, axis=0)
        tol = np.maximum(3 * 1.4826 * np.median(np.abs(c - med), axis=0), 0.015)
        ok = base & (np.abs(chrom - med) <= tol).all(1) & (lum >= 0.6 * np.median(l_))
    return ok


def _otsu(values) -> float:
    """Otsu's threshold of values in [0, 1] (the split of their histogram into two classes)."""
    v8 = np.clip(np.asarray(values, np.float32) * 255, 0, 255).astype(np.uint8).reshape(-1, 1)
    thr, _ = cv2.threshold(v8, 0, 255, cv2.THRESH_BINARY + cv2.THRESH_OTSU)
    return float(thr) / 255.0


def _skin_texels(seen_texels: _SeenTexels, scan_flat, skin) -> np.ndarray:
    """(H, W) bool: the seen texels of skin vertices whose colour is skin (:func:`skin_pixels`)."""
    H, W = seen_texels.H, seen_texels.W
    idx = seen_texels.index
    if skin is not None and len(idx):
        on = seen_texels.interpolate(np.asarray(skin, float)) >= 0.999
        if on.sum() >= 50:
            idx = idx[on]
    out = np.zeros(H * W, bool)
    out[idx[skin_pixels(scan_flat[idx])]] = True
    return out.reshape(H, W)


def _fill(proto_texture, tone, grid, covered, H, W, scalp=None) -> np.ndarray:
    """The colour of texels the scan does not reach: the prototype's texture tone-matched per
    channel to ``tone`` (its median over the atlas becomes the tone; a flat tone without one)
    times the seen skin's low-frequency colour relative to the tone (:func:`_skin_gain`), which
    is 1 away from the seen skin. ``grid``: :func:`_skin_grid` of the seen skin; ``scalp``
    (:class:`~adapt.export.scalp.Scalp`) repaints the scalp region before the tint."""
    gain = cv2.resize(_skin_gain(grid, tone), (W, H), interpolation=cv2.INTER_LINEAR)
    if proto_texture is None:  # (and no scalp: its region is the texture's painted hair)
        gain *= tone.astype(np.float32)
        return gain
    tex = np.asarray(proto_texture, np.float32)  # resized afresh: cheaper than hashing it for a kept one
    shrink = W * H <= tex.shape[0] * tex.shape[1]
    base = cv2.resize(tex, (W, H), interpolation=cv2.INTER_AREA if shrink else cv2.INTER_LINEAR)
    ref = np.median((base[covered] if covered.any() else base.reshape(-1, 3))[::7], axis=0)
    tint = (tone / np.maximum(ref, 1e-3)).astype(np.float32)
    if scalp is not None:
        scalp.repaint(base, ref, tint)
    cv2.multiply(base, tuple(float(x) for x in tint) + (0.0,), dst=base)  # = base * tint, float32
    base *= gain
    np.clip(base, 0, 1, out=base)
    return base


def _trusted(seen_texels: _SeenTexels, skin_t, confidence) -> np.ndarray:
    """(H, W) float32: the skin texels weighted by the confidence in their colour (grazing
    views are dark with the scanner's shading: they must not set the fill's colour)."""
    wt = skin_t.astype(np.float32)
    if confidence is not None:
        ct = np.zeros(wt.size, np.float32)
        ct[seen_texels.index] = seen_texels.interpolate(np.nan_to_num(np.asarray(confidence, float)))
        wt *= ct.reshape(wt.shape) ** 2
    return wt


def _skin_grid(scan_flat, weight):
    """The skin texels' colour area-averaged onto the fill's grid: ``(colour sum, weight)``,
    (h, w, 3) and (h, w) float32, a side of at most :data:`_FILL_GRID`; ``weight`` (H, W) is
    each texel's share (:func:`_trusted`)."""
    H, W = weight.shape
    f = max(1, max(H, W) // _FILL_GRID)
    wt = np.asarray(weight, np.float32)
    col = scan_flat.reshape(H, W, 3) * wt[..., None]
    if f > 1:
        wh = (W // f, H // f)
        col = cv2.resize(col, wh, interpolation=cv2.INTER_AREA)
        wt = cv2.resize(wt, wh, interpolation=cv2.INTER_AREA)
    return col, wt


def _skin_tone(scan_flat, skin_t, grid=None) -> np.ndarray:
    """The person's skin tone, shading removed: the per-channel median over the skin cells of
    the fill's grid of each cell's colour divided by the local shading (the brightness of the
    skin's low-frequency colour around it relative to the median brightness). Without skin
    texels, :data:`SKIN_TONE`. ``grid``: :func:`_skin_grid`'s answer when the caller has it."""
    col, wt = _skin_grid(scan_flat, skin_t.astype(np.float32)) if grid is None else grid
    cells = wt > 0.5
    if cells.sum() < 5:
        return np.array(SKIN_TONE, np.float32) if not skin_t.any() else \
            np.median(scan_flat[skin_t.ravel()], axis=0).astype(np.float32)
    c = col[cells] / wt[cells][:, None]
    local = _local_colour(col, wt)[cells]
    lum_local = local.mean(1)
    shade = lum_local / max(float(np.median(c.mean(1))), 1e-4)
    return np.median(c / np.maximum(shade, 1e-3)[:, None], axis=0).astype(np.float32)


def _local_colour(col, wt, sigma: float = 3.0) -> np.ndarray:
    """The skin's low-frequency colour on the fill's grid (normalised convolution)."""
    num = cv2.GaussianBlur(col, (0, 0), sigma)
    den = cv2.GaussianBlur(wt, (0, 0), sigma)
    return num / np.maximum(den, 1e-6)[..., None]


def _skin_gain(grid, tone, reach: float = 6.0) -> np.ndarray:
    """(h, w, 3) on the fill's grid: the seen skin's low-frequency colour over ``tone``, per
    channel, where the skin is seen; continued past it (a wider normalised convolution) and
    faded to 1 over ``reach`` cells (a Gaussian in the distance): the shading and local tone of
    the seen border carry into the fill and die away, so the fill meets the seen skin.
    ``grid``: :func:`_skin_grid`'s ``(colour sum, weight)``."""
    col, wt = grid
    h, w = wt.shape
    den = cv2.GaussianBlur(wt, (0, 0), 3.0)
    support = den > 0.2
    if not support.any():
        return np.ones((h, w, 3), np.float32)
    g = _local_colour(col, wt) / np.maximum(tone, 1e-3).astype(np.float32)
    m = support.astype(np.float32)
    g_ext = cv2.GaussianBlur(g * m[..., None], (0, 0), reach / 2) / \
        np.maximum(cv2.GaussianBlur(m, (0, 0), reach / 2), 1e-6)[..., None]
    d = cv2.distanceTransform((~support).astype(np.uint8), cv2.DIST_L2, 3)
    fade = np.exp(-(d / reach) ** 2)[..., None]
    out = np.where(support[..., None], g, 1 + (g_ext - 1) * fade)
    return np.clip(out, 0.2, 3.0).astype(np.float32)


def colour_gain(scan_texture, scan_uv, skin_rgb, eyes=None, valid=None) -> dict | None:
    """An exposure / white-balance gain for a dim or tinted colour image (``--colour-correct``).

    With the eyes open and seen (``eyes``: the vertices around the eye openings; the pixels
    inside each opening's outline that are light and nearly grey in CIE Lab), the sclera's median
    colour is made a light neutral grey (0.85): white balance and exposure. Otherwise exposure
    only, from the skin: the 90th percentile of the skin's brightest channel raised to 0.75 when
    it is darker (never darkened, never more than 3×).

    Returns
    -------
    dict or None
        ``{"gain": (3,) float32, "from": "sclera" | "skin", "sclera_pixels": n}``; None without
        skin or sclera.
    """
    scl = _sclera(scan_texture, scan_uv, eyes, valid) if eyes is not None else None
    if scl is not None:
        colour, n = scl
        gain = np.clip(0.85 / np.maximum(colour, 1e-3), 0.5, 4.0).astype(np.float32)
        return {"gain": gain, "from": "sclera", "sclera_pixels": int(n)}
    if skin_rgb is None or len(skin_rgb) < 10:
        return None
    p = float(np.percentile(np.asarray(skin_rgb).max(1), 90))
    k = float(np.clip(0.75 / max(p, 1e-3), 1.0, 3.0))
    return {"gain": np.full(3, k, np.float32), "from": "skin", "sclera_pixels": 0}


def _sclera(scan_texture, scan_uv, eyes, valid):
    """``(median colour, pixel count)`` of the sclera seen inside the two eye openings, or None."""
    img = np.asarray(scan_texture, np.float32)
    h, w = img.shape[:2]
    ring = np.asarray(eyes, bool) & np.isfinite(scan_uv).all(1)
    if ring.sum() < 10:
        return None
    px = np.column_stack([scan_uv[ring, 0] * w, (1 - scan_uv[ring, 1]) * h])
    mid = 0.5 * (px[:, 0].min() + px[:, 0].max())
    mask = np.zeros((h, w), np.uint8)
    for side in (px[:, 0] < mid, px[:, 0] >= mid):
        if side.sum() >= 5:
            cv2.fillConvexPoly(mask, cv2.convexHull(np.round(px[side]).astype(np.int32)), 1)
    inside = mask.astype(bool) if valid is None else mask.astype(bool) & np.asarray(valid, bool)
    if inside.sum() < 20:
        return None
    rgb = img[inside]
    lab = cv2.cvtColor(rgb.reshape(-1, 1, 3), cv2.COLOR_RGB2Lab).reshape(-1, 3)
    chroma = np.hypot(lab[:, 1], lab[:, 2])
    light = (lab[:, 0] >= np.percentile(lab[:, 0], 60)) & (chroma < 12) & (lab[:, 0] > 30)
    if light.sum() < 10:
        return None
    return np.median(rgb[light], axis=0), int(light.sum())


def tinted(proto_texture, tone, size=None) -> np.ndarray:
    """The prototype's texture tinted so that its median becomes ``tone`` (RGB in [0, 1]): the
    head of a scan with no colour of its own; resized to ``size`` (H, W) when given."""
    tex = np.ascontiguousarray(proto_texture, np.float32)
    if size is not None and tuple(size) != tex.shape[:2]:
        tex = _resized(tex, (int(size[1]), int(size[0])))
    tint = np.asarray(tone, np.float32) / np.maximum(np.median(tex.reshape(-1, 3), axis=0), 1e-3)
    return np.clip(tex * tint.astype(np.float32), 0, 1)


def _fill_skin(fill, tone, covered) -> np.ndarray:
    """(H, W) bool: fill texels of skin colour (within CIE76 ΔE 15 of the tone, or of the local
    skin colour the fill carries), not the prototype's painted features (hair, lips, brows)."""
    H, W = covered.shape
    small = max(1, max(H, W) // 128)
    lab = to_lab(cv2.resize(fill, (W // small, H // small), interpolation=cv2.INTER_AREA))
    near = np.linalg.norm(lab - to_lab(tone), axis=-1) < 15
    return cv2.resize(near.astype(np.uint8), (W, H), interpolation=cv2.INTER_NEAREST).astype(bool) & covered


def border_delta_e(atlas, seen, skin, fill_skin, feather: float, width: float | None = None) -> dict | None:
    """How well the fill meets the seen skin: CIE76 ΔE between the local mean colour of the
    filled skin just past the blend (``feather / 2`` to ``feather / 2 + width`` texels
    outside the border of what the scan saw) and the local mean of the seen skin as far inside
    it; the local means are Gaussian-weighted over about twice that distance.

    Returns ``{"median", "p90", "max", "texels"}`` over the filled skin texels of that band, or
    None when either side has too few texels.
    """
    H, W = seen.shape
    width = feather if width is None else width
    a = feather / 2 + 1
    d_in = cv2.distanceTransform(seen.astype(np.uint8), cv2.DIST_L2, 3)
    d_out = cv2.distanceTransform((~seen).astype(np.uint8), cv2.DIST_L2, 3)
    inner = seen & skin & (d_in > a) & (d_in <= a + width)
    outer = ~seen & fill_skin & (d_out > a) & (d_out <= a + width)
    if inner.sum() < 20 or outer.sum() < 20:
        return None
    f = max(1, max(H, W) // 64)  # a coarse grid: the local means are wide
    wh = (W // f, H // f)
    rgb = np.asarray(atlas, np.float32)
    sigma = 2 * (a + width) / f

    def local(mask):  # the local mean colour (in RGB, then Lab: the grid's cells only)
        m = mask.astype(np.float32)
        num = cv2.GaussianBlur(cv2.resize(rgb * m[..., None], wh, interpolation=cv2.INTER_AREA), (0, 0), sigma)
        den = cv2.GaussianBlur(cv2.resize(m, wh, interpolation=cv2.INTER_AREA), (0, 0), sigma)
        return num / np.maximum(den, 1e-6)[..., None], den

    li, di = local(inner)
    lo, do = local(outer)
    cells = (cv2.resize(outer.astype(np.float32), wh, interpolation=cv2.INTER_AREA) > 0.25) & (di > 1e-3) & (do > 1e-3)
    if cells.sum() < 3:
        return None
    de = np.linalg.norm(to_lab(li[cells]) - to_lab(lo[cells]), axis=-1)
    return {"median": float(np.median(de)), "p90": float(np.percentile(de, 90)), "max": float(de.max()),
            "texels": int(outer.sum())}


def _feathered_blend(base, scan_flat, seen_texels: _SeenTexels, feather, confidence) -> np.ndarray:
    """The scan blended into ``base`` (modified) across the border of what it saw.

    The blend ramps from the tinted prototype skin to the scan over ``feather`` texels centred
    on the border of what the scan saw; the outer half of the ramp lies where the scan shows
    nothing, so the scan layer is continued there by OpenCV inpainting (Telea) — only in that
    band, the rest of the atlas held at the base skin, so the inpainting blends the scan's
    border colour into the base rather than smearing it across the unseen head.
    """
    seen, seen_idx = seen_texels.seen, seen_texels.index
    H, W = seen.shape
    d_in = cv2.distanceTransform(seen.astype(np.uint8), cv2.DIST_L2, 3)
    d_out = cv2.distanceTransform((~seen).astype(np.uint8), cv2.DIST_L2, 3)
    band = ~seen & (d_out <= feather / 2)
    f = max(1, int(np.ceil(max(H, W) / 128)))
    known = base.copy()  # the scan where it is seen, the base elsewhere
    seen_rows = np.take(_items(scan_flat), seen_idx)
    np.put(_items(known.reshape(-1, 3)), seen_idx, seen_rows)
    small = cv2.resize(known, (W // f, H // f), interpolation=cv2.INTER_AREA)
    smask = cv2.resize(band.astype(np.float32), (W // f, H // f), interpolation=cv2.INTER_AREA) > 0
    fill = cv2.inpaint((np.clip(small, 0, 1) * 255).astype(np.uint8), smask.astype(np.uint8),
                       3, cv2.INPAINT_TELEA).astype(np.float32) / 255
    ext = cv2.resize(fill, (W, H), interpolation=cv2.INTER_LINEAR)  # continued past the border
    np.put(_items(ext.reshape(-1, 3)), seen_idx, seen_rows)
    alpha = np.clip((d_in - d_out + feather / 2) / float(feather), 0, 1)
    if confidence is not None:
        alpha = alpha * _blurred_confidence(seen_texels, confidence, feather, f)
    alpha = alpha[..., None]
    out = alpha * ext
    base *= 1 - alpha
    out += base
    return out


def _blurred_confidence(seen_texels: _SeenTexels, confidence, feather, f) -> np.ndarray:
    """(H, W) the per-vertex confidence at the seen texels, spread by normalised convolution.

    The band outside the seen region takes the confidence of the border it continues, not a
    fade to the zero of "unseen". The blur is wide (feather / 3 texels), so it is taken at the
    inpainting's 1/``f`` resolution and interpolated back: a wide blur loses nothing there.
    """
    seen = seen_texels.seen
    H, W = seen.shape
    cv = np.nan_to_num(np.asarray(confidence, float))
    ct = np.zeros(H * W)
    ct[seen_texels.index] = seen_texels.interpolate(cv)
    ct = ct.reshape(H, W).astype(np.float32)
    both = cv2.resize(np.dstack([seen.astype(np.float32), ct]), (W // f, H // f),
                      interpolation=cv2.INTER_AREA)
    both = cv2.resize(cv2.GaussianBlur(both, (0, 0), feather / 3 / f), (W, H),
                      interpolation=cv2.INTER_LINEAR)
    cblur = both[..., 1] / np.maximum(both[..., 0], 1e-3)
    return np.clip(cblur, 0, 1)
