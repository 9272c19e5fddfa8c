"""Encoding of the images headfit writes: glb textures, the OBJ's texture, previews.

The skin's atlas (2048² by default) is a JPEG (:func:`skin_jpeg`): glTF takes ``image/jpeg``
as it takes PNG, Blender, three.js and OBJ tools read it, and a 2048² photographic atlas
encodes in about 0.02 s as JPEG against 0.27 s as PNG, 16 times smaller. The prototype's small
part textures (the eyes' iris and pupil: flat colours, exact edges) stay PNG, and being the same
for every head their encodings are kept (:data:`_TEXTURE_PNGS`, keyed by content).
"""

from __future__ import annotations

import cv2
import numpy as np

from headfit.atomic import mark_jpeg
from headfit.memo import LRU, content_key

#: Images up to this size are small enough to keep the encoding of (the part textures: the
#: eyeballs' 512² float iris is 3 MB).
_CACHED_MAX_BYTES = 4 << 20
_TEXTURE_PNGS = LRU(8)  # content_key of a small image -> its PNG bytes


#: JPEG quality of the skin atlas (with full-resolution colour, 4:4:4: the lips' and brows'
#: colour edges are as sharp as their lightness). At 92 the atlas round-trips within about
#: 1 CIE ΔE of its pixels.
SKIN_JPEG_QUALITY = 92


def skin_jpeg(image) -> bytes:
    """The JPEG bytes of a skin atlas (float [0, 1] or uint8 RGB), marked as headfit's
    (:func:`headfit.atomic.mark_jpeg`), what the glb embeds and ``head_texture.jpg`` holds."""
    img = np.asarray(image)
    bgr = bgr8(img) if img.dtype != np.uint8 else np.ascontiguousarray(img[..., 2::-1])
    ok, buf = cv2.imencode(".jpg", bgr, [cv2.IMWRITE_JPEG_QUALITY, SKIN_JPEG_QUALITY,
                                         cv2.IMWRITE_JPEG_SAMPLING_FACTOR, cv2.IMWRITE_JPEG_SAMPLING_FACTOR_444])
    if not ok:  # pragma: no cover - cv2 fails only on absurd input
        raise ValueError("JPEG encoding failed")
    return mark_jpeg(buf.tobytes())


def texture_png(image) -> bytes:
    """The PNG bytes a glb embeds for a texture (float [0, 1] or uint8 RGB): :func:`encode_png`,
    kept for small images."""
    img = np.asarray(image)
    if img.nbytes > _CACHED_MAX_BYTES:
        return encode_png(img)
    return _TEXTURE_PNGS.get(content_key(img), lambda: encode_png(img))


def encode_png(img) -> bytes:
    """PNG bytes of a float [0, 1] or uint8 image (grey, RGB or RGBA; alpha dropped), each
    float channel rounded to the nearest of 0 … 255."""
    if img.dtype != np.uint8 and img.ndim == 3 and img.shape[2] >= 3:
        bgr = bgr8(img)
    else:
        if img.dtype != np.uint8:
            x = np.multiply(img, 255, dtype=float)  # = np.asarray(img, float) * 255, one pass
            img = np.clip(np.rint(x, out=x), 0, 255, out=x).astype(np.uint8)
        if img.ndim == 2:
            img = np.repeat(img[..., None], 3, axis=2)
        bgr = np.ascontiguousarray(img[..., 2::-1])
    ok, buf = cv2.imencode(".png", bgr)
    if not ok:  # pragma: no cover - cv2 fails only on absurd input
        raise ValueError("PNG encoding failed")
    return buf.tobytes()


def bgr8(img, rows: int = 32) -> np.ndarray:
    """``uint8(clip(rint(255 · img), 0, 255))`` of a float RGB(A) image as contiguous BGR, a band
    of rows at a time: the double-precision band stays in cache where the whole image's would
    be a large temporary, and the channel swap is part of the final cast."""
    h, w = img.shape[:2]
    out = np.empty((h, w, 3), np.uint8)
    buf = np.empty((min(rows, h), w, 3), float)
    for r in range(0, h, rows):
        x = buf[:min(rows, h - r)]
        np.multiply(img[r:r + rows, :, 2::-1], 255, out=x, dtype=float)
        np.rint(x, out=x)
        np.clip(x, 0, 255, out=x)
        np.copyto(out[r:r + rows], x, casting="unsafe")
    return out


def image_png(image, fast: bool = False) -> bytes:
    """PNG bytes of an RGB image (float [0, 1] or uint8; floats as ``uint8(255 x + 0.5)``).

    ``fast``: no row filter and zlib level 1, for shaded renders (the preview), which compress
    well without a filter, so the file stays small and the encoding is quick.
    """
    img = np.asarray(image)
    if img.dtype != np.uint8:
        img = (np.clip(img, 0, 1) * 255 + 0.5).astype(np.uint8)
    opts = [cv2.IMWRITE_PNG_FILTER, cv2.IMWRITE_PNG_FILTER_NONE, cv2.IMWRITE_PNG_COMPRESSION, 1] if fast else []
    ok, buf = cv2.imencode(".png", cv2.cvtColor(img, cv2.COLOR_RGB2BGR), opts)
    if not ok:  # pragma: no cover
        raise RuntimeError("PNG encoding failed")
    return buf.tobytes()
