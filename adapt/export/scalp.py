"""The scalp of an adapted head, decided from what the scan saw of it (issue 19).

The region is the prototype texture's painted hair (:func:`hair_region`). Its seen texels'
upper half (farther from the region's border) mostly skin-coloured (:func:`skin_like`) →
``"bald"``: the region is repainted in the person's skin; else ``"hair from the scan"``: its
unseen part takes the median colour of the seen hair (the prototype's hair detail tone-matched
to it); too little seen → ``"generated"``: the colour of hair seen next to the region, else
:data:`HAIR_TONE`. Hair meets skin through a soft hairline (:data:`HAIRLINE`). The texture bake
(:func:`adapt.export.texture.bake`) calls :func:`decide` and repaints with :meth:`Scalp.repaint`.
"""

from __future__ import annotations

import cv2
import numpy as np

from adapt.export.colour import to_lab
from headfit.memo import LRU, content_key

#: Painted hair in the prototype's texture: this much darker (CIE L*) than its median skin (the
#: brows are 25 darker, the hair 50) and less colourful (CIE76 chroma) than the mouth's inside
#: and the nostrils, as dark but red (25-27; painted hair is brown, about 11).
HAIR_DARKER, HAIR_CHROMA = 30.0, 18.0
#: The share of the scalp region the scan must see for the head to be judged from it.
SCALP_SEEN_MIN = 0.02
#: The share of the seen scalp's upper half that must be skin-coloured for a bald (shaved) head.
BALD_SHARE = 0.5
#: Skin-coloured: chromaticity (r, g)/(r + g + b) within this of the tone's (shading leaves it;
#: dark, blond and grey hair sit farther) and brightness at least this share of the tone's (a
#: bald crown seen at a grazing angle is darker than the de-shaded tone, dark hair a fifth).
SKIN_CHROMA_TOL, SKIN_LIGHT = 0.03, 0.45
#: Hair of a scan that shows none: a neutral dark brown (RGB in [0, 1]).
HAIR_TONE = (0.22, 0.16, 0.12)
#: The soft hairline's width in texels of a 512 atlas (about 8 mm of the default prototype).
HAIRLINE = 6.0
#: The paint's blurred edge in texels of a 512 atlas: repainted whole, then faded over as much.
PAINT_EDGE = 3.0
#: Seen hair this near the region (texels of a 512 atlas: temples, not brows) colours a generated one.
HAIR_NEAR = 12.0


class Scalp:
    """The scalp decision of one bake: ``kind`` (the module's docstring), ``colour`` (the hair's
    RGB, None when bald), ``sd`` (:func:`hair_region`), ``info`` and ``bald_skin`` (the seen
    scalp texels of skin colour: they join the seen skin whose colour the fill continues)."""

    def __init__(self, kind, colour, sd, info, bald_skin=None):
        self.kind, self.colour, self.sd, self.info, self.bald_skin = kind, colour, sd, info, bald_skin

    def repaint(self, base, ref, tint) -> None:
        """Repaint ``base`` (the prototype's texture at work size, before the tint; in place):
        the painted hair and its edge become the plain skin ``ref``; with a hair colour, the
        painted hair's detail tone-matched to it (flat past the paint) is laid over that skin
        through the soft hairline (a smoothstep :data:`HAIRLINE` wide)."""
        s = max(base.shape[:2]) / 512.0
        if self.colour is not None:
            inside = self.sd > HAIRLINE * s
            med = np.median(base[inside][::7], axis=0) if inside.sum() >= 20 else ref
            flat = (self.colour / np.maximum(tint, 1e-3)).astype(np.float32)
            inner = np.clip(self.sd / (PAINT_EDGE * s), 0, 1)[..., None]
            hair = inner * base * (flat / np.maximum(med, 1e-3)) + (1 - inner) * flat
        gone = np.clip((self.sd + 2 * PAINT_EDGE * s) / (PAINT_EDGE * s), 0, 1)[..., None]
        base += gone * (np.asarray(ref, np.float32) - base)
        if self.colour is not None:
            a = np.clip(0.5 + self.sd / (HAIRLINE * s), 0, 1)[..., None]
            base += a * a * (3 - 2 * a) * (hair - base)  # smoothstep: no kink at either end


_REGION = LRU(4)  # (content of a prototype texture, atlas size) -> its hair region


def hair_region(proto_texture, shape) -> np.ndarray | None:
    """(H, W) float32: the signed distance (texels of ``shape``, positive inside) to the border
    of the prototype texture's painted hair (:data:`HAIR_DARKER`, :data:`HAIR_CHROMA`; blobs of
    at least 0.2 % of the atlas: no specks), or None without a texture or painted hair. Worked
    out at 256² at most and interpolated: the region is large and its border smooth. Kept per
    texture and size (every head of a prototype has the same region): do not write into it."""
    if proto_texture is None:
        return None
    return _REGION.get((content_key(proto_texture), tuple(shape)), lambda: _hair_region(proto_texture, shape))


def _hair_region(proto_texture, shape):
    """:func:`hair_region`, worked out."""
    H, W = shape
    k = max(1, max(H, W) // 256)
    small = cv2.resize(np.asarray(proto_texture, np.float32), (W // k, H // k), interpolation=cv2.INTER_AREA)
    lab = to_lab(small)
    ref = np.median(lab.reshape(-1, 3), axis=0)
    core = (lab[..., 0] < ref[0] - HAIR_DARKER) & (np.hypot(lab[..., 1], lab[..., 2]) < HAIR_CHROMA)
    _, labels, stats, _ = cv2.connectedComponentsWithStats(core.astype(np.uint8), connectivity=8)
    keep = np.flatnonzero(stats[:, cv2.CC_STAT_AREA] >= 0.002 * core.size)
    core = np.isin(labels, keep[keep > 0])
    if not core.any():
        return None
    c8 = core.astype(np.uint8)  # the border lies half a texel past either side's outermost centres
    sd = np.where(core, cv2.distanceTransform(c8, cv2.DIST_L2, 3) - 0.5,
                  0.5 - cv2.distanceTransform(1 - c8, cv2.DIST_L2, 3)).astype(np.float32)
    out = cv2.resize(sd * k, (W, H), interpolation=cv2.INTER_LINEAR)
    out.flags.writeable = False  # shared by every head of the prototype
    return out


def skin_like(rgb, tone) -> np.ndarray:
    """(n,) bool: the colours ``rgb`` (n, 3) of the skin ``tone``'s colour (:data:`SKIN_LIGHT`)."""
    rgb, tone = np.asarray(rgb, np.float32).reshape(-1, 3), np.asarray(tone, np.float32)
    s, ts = rgb.sum(1), max(float(tone.sum()), 1e-6)
    near = (np.abs(rgb[:, :2] / np.maximum(s, 1e-6)[:, None] - tone[:2] / ts) <= SKIN_CHROMA_TOL).all(1)
    return near & (s >= SKIN_LIGHT * ts)


def decide(proto_texture, seen, scan_flat, tone, skin_t) -> Scalp | None:
    """Decide the scalp from what the scan saw of it (the module's docstring).

    Parameters
    ----------
    proto_texture : (h, w, 3) float, optional   the prototype's texture (its painted hair)
    seen : (H, W) bool                          atlas texels the scan's colour reaches
    scan_flat : (H·W, 3) float32                the scan's colour at them
    tone : (3,)                                 the person's skin tone (RGB in [0, 1])
    skin_t : (H, W) bool                        texels of the face's skin

    Returns
    -------
    Scalp or None
        None without a painted hair region in the prototype's texture.
    """
    H, W = seen.shape
    sd = hair_region(proto_texture, (H, W))
    if sd is None:
        return None
    region = sd > 0
    look = seen & region
    info = {"region_texels": int(region.sum()), "seen_share": float(look.sum() / max(region.sum(), 1))}
    if info["seen_share"] >= SCALP_SEEN_MIN and look.sum() >= 20:
        rgb = scan_flat.reshape(H, W, 3)[look]
        like = skin_like(rgb, tone)
        info["skin_share"] = float(like[sd[look] >= np.median(sd[look])].mean())  # the upper half
        if info["skin_share"] >= BALD_SHARE:
            bald = np.zeros((H, W), bool)
            bald[look] = like
            return Scalp("bald", None, sd, info, bald_skin=bald & ~skin_t)
        info["hair_texels"] = int((~like).sum())
        return Scalp("hair from the scan", np.median(rgb[~like], axis=0).astype(np.float32), sd, info)
    rgb = scan_flat.reshape(H, W, 3)[seen & ~region & ~skin_t & (sd > -HAIR_NEAR * max(H, W) / 512.0)]
    hair = rgb[~skin_like(rgb, tone)]
    info["hair_texels"], enough = int(len(hair)), len(hair) >= 50
    colour = np.median(hair, axis=0).astype(np.float32) if enough else np.array(HAIR_TONE, np.float32)
    info["hair_from"] = "the scan, next to the scalp" if enough else "default dark brown"
    return Scalp("generated", colour, sd, info)
