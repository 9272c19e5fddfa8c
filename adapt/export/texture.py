"""Texture carry-over: the scan's reflectance through the eq-20 coordinates, baked into the atlas.

Zhang eq 20 gives every fitted vertex texture coordinates into the scan's reflectance image.
Beyond the paper we bake that into the *prototype's own UV atlas*, so every adapted head shares
one UV layout: each atlas texel is located in its prototype triangle (barycentric, via a
rasterisation of the UV layout that is cached per prototype), its scan coordinates are the
barycentric mix of the three vertices' eq-20 coordinates, and the reflectance is sampled there.
Texels no scan pixel reaches get the prototype's skin texture tinted to the scan's mean skin
tone; a feathered blend across the border of what the scan saw (the scan layer continued past
it by OpenCV inpainting) keeps the transition free of seams, and the atlas gutters are dilated so filtering does not bleed.
"""

from __future__ import annotations

import cv2
import numpy as np

from headfit.memo import LRU, content_key

_TEXEL_CACHE = LRU(5)  # per (uv, faces, size): one per prototype and atlas size
#: Largest side of the baked atlas (a 400×400 reflectance has less detail than this).
MAX_ATLAS = 512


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


def bake(proto_uv, faces, scan_uv, scan_texture, proto_texture=None, size=None, feather: int = 24,
         skin=None, confidence=None):
    """Bake the scan's reflectance into the prototype's atlas.

    Parameters
    ----------
    proto_uv : (N, 2)         prototype atlas coordinates
    faces : (M, 3)
    scan_uv : (N, 2)          eq-20 coordinates into ``scan_texture`` (NaN where not fitted)
    scan_texture : (h, w, 3)  float32 reflectance
    proto_texture : (H, W, 3), optional
        The prototype's skin texture (the fallback, tinted to the scan's skin tone).
    size : (H, W), optional   atlas size (default: the prototype texture's, at most
                              :data:`MAX_ATLAS` — the scan's reflectance rarely has more detail)
    feather : int             width in texels of the blend from scan to fallback
    skin : (N,) bool, optional
        Vertices whose colour counts for the skin tone (default: all fitted ones).
    confidence : (N,) float in [0, 1], optional
        Per-vertex trust in the scan colour (e.g. low where the scanner saw the skin at a
        grazing angle and the reflectance is dark); multiplies the blend weight.

    Returns
    -------
    atlas : (H, W, 3) float32
    info : dict               ``seen_fraction``, ``skin_tone``
    """
    size = _atlas_size(proto_texture) if size is None else size
    H, W = size
    faces = np.asarray(faces, np.int64)
    scan_uv = np.asarray(scan_uv, float)
    tri, _, _, flat, ftri, fbary, gut, gsrc = _texel_entry(proto_uv, faces, size)
    covered = tri >= 0
    ok_v = np.isfinite(scan_uv).all(1)
    seen_texels = _SeenTexels(faces, ok_v, flat, ftri, fbary, H, W)
    scan_flat = seen_texels.scan_layer(scan_uv, scan_texture)
    seen, seen_idx = seen_texels.seen, seen_texels.index
    tone = _skin_tone(scan_texture, scan_uv, ok_v, skin)
    base = _tinted_base(proto_texture, tone, seen_idx, covered, H, W)
    if seen.any() and not seen.all():
        out = _feathered_blend(base, scan_flat, seen_texels, feather, confidence)
    elif seen.all():
        out = scan_flat.reshape(H, W, 3)
    else:
        out = base
    # dilate the gutters (dilate_gutters, in place: only the gutter texels change)
    o = out.reshape(H * W, -1)
    np.put(_items(o), gut, np.take(_items(o), gsrc))
    np.clip(out, 0, 1, out=out)
    return out, {"seen_fraction": float(seen[covered].mean()) if covered.any() else 0.0,
                 "skin_tone": [float(x) for x in tone]}


def _atlas_size(proto_texture) -> tuple[int, int]:
    """The prototype texture's size, at most :data:`MAX_ATLAS` a side (512² without one)."""
    if proto_texture is None:
        return (512, 512)
    H, W = proto_texture.shape[:2]
    f = min(1.0, MAX_ATLAS / max(H, W))
    return (int(round(H * f)), int(round(W * f)))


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

    def scan_layer(self, scan_uv, scan_texture) -> np.ndarray:
        """(H·W, 3) float32: the scan's reflectance at the seen texels (Zhang eq. 20's
        coordinates mixed across the texel's triangle), 0 elsewhere."""
        suv0 = np.ascontiguousarray(np.nan_to_num(scan_uv).T)
        suv = np.column_stack([self.interpolate(x) for x in suv0])
        layer = np.zeros((self.H * self.W, 3), np.float32)
        np.put(_items(layer), self.index, _items(np.ascontiguousarray(sample(scan_texture, suv), np.float32)))
        return layer


#: The skin of a head the scan gives no colour for (RGB in [0, 1]; the prototype's painted skin).
SKIN_TONE = (0.80, 0.62, 0.52)


def _skin_tone(scan_texture, scan_uv, ok_v, skin) -> np.ndarray:
    """The scan's skin tone: the median of the fitted (skin) vertices' scan colours (robust to
    hair, brows and lips)."""
    vm = ok_v if skin is None else ok_v & np.asarray(skin, bool)
    if vm.sum() < 10:
        vm = ok_v
    return np.median(sample(scan_texture, scan_uv[vm]), axis=0) if vm.any() else np.array(SKIN_TONE)


def _tinted_base(proto_texture, tone, seen_idx, covered, H, W) -> np.ndarray:
    """The colour of texels the scan does not reach: the prototype's skin texture tinted so that
    its median where the scan is seen becomes the scan's tone (a flat tone without one)."""
    if proto_texture is None:
        return np.broadcast_to(tone.astype(np.float32), (H, W, 3)).copy()
    base = _resized(proto_texture, (W, H))
    ref = (np.median(np.take(_items(base.reshape(-1, 3)), seen_idx).view(np.float32).reshape(-1, 3), axis=0)
           if len(seen_idx) else np.median(base[covered], axis=0))
    tint = (tone / np.maximum(ref, 1e-3)).astype(np.float32)
    cv2.multiply(base, tuple(float(x) for x in tint) + (0.0,), dst=base)  # = base * tint, float32
    np.clip(base, 0, 1, out=base)
    return base


def tinted(proto_texture, tone) -> np.ndarray:
    """The prototype's texture tinted so that its median becomes ``tone`` (RGB in [0, 1]): the
    head of a scan with no colour of its own."""
    tex = np.ascontiguousarray(proto_texture, np.float32)
    H, W = tex.shape[:2]
    return _tinted_base(tex, np.asarray(tone, np.float32), np.zeros(0, np.int64), np.ones((H, W), bool), H, W)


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
