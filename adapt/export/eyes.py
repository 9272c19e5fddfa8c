"""The eyes' iris coloured from the scan, where the scanner saw the eyes open (issue 19).

The prototype's eyeballs carry a procedural iris (:func:`prototype.eyeball.eye_texture`:
grey-brown streaks, a darker limbus, a black pupil) in polar texture coordinates round the gaze
axis. For each adapted eyeball:

1. its sphere and gaze are read off its vertices (:func:`eyeball_frame`), and the eyeball must
   follow the parametric UV convention (texture radius proportional to the angle from the front
   pole): a bring-your-own eye with other UVs is left as it is;
2. rays from in front of the iris annulus (between the pupil and the limbus, where the colour is
   the iris's own) and of the sclera beside it are cast back along the gaze onto F*, and the
   reflectance is read at the hits on measured surface (not a hole fill), near the eyeball, on
   valid pixels (:func:`seen_colours`);
3. the eye counts as seen open when enough of both are found, the iris samples are mostly *not*
   of the skin's colour (:func:`adapt.export.scalp.skin_like`: a closed eye shows its lid there)
   and the sclera is much lighter than the iris (a narrowed eye shows lids and lashes there);
   the iris colour is then the median without the brightest fifth (the cornea's highlights),
   pooled over the eyes seen open (:func:`iris_colour`);
4. the procedural iris is redrawn at :data:`IRIS_TEXTURE` texels and tone-matched to that colour
   channel by channel, so its streaks and limbus stay and its colour becomes the person's; both
   eyes get it.

Otherwise the prototype's iris stays, and ``report.json`` ``texture.iris`` says why.
"""

from __future__ import annotations

import dataclasses

import numpy as np

from adapt.export.colour import to_lab
from adapt.export.scalp import skin_like
from adapt.export.texture import sample, skin_pixels
from adapt.fit.global_align import apply
from adapt.scan.meshing import texture_at_hits
from prototype import eyeball as eb

#: The side of the redrawn eye texture (the prototype's own eye texture's, prototype.eyeball).
IRIS_TEXTURE = 512
#: The annulus sampled, as fractions of the iris's angular radius: past the pupil (dilated in a
#: dim scanner room) and short of the limbus's dark ring.
ANNULUS = (0.45, 0.8)
#: Samples needed per eye, and the share of them that may be skin-coloured (a closed eye: all).
MIN_SAMPLES, MAX_SKIN_SHARE = 12, 0.5
#: A hit counts when it lies within this of the eyeball's surface (mm): the cornea bulges about
#: 2.5 mm in front of the sphere, and the fit may sit the ball a little off the scan's.
NEAR_MM = 6.0
#: The sclera sampled beside the iris, as fractions of the iris's angular radius (about 34–45°
#: from the gaze: between the lids of an open eye, towards its corners).
SCLERA = (1.15, 1.5)
#: How much lighter (CIE L*) the sclera must look than the iris for the eye to count as open.
SCLERA_LIGHTER = 15.0


def eyeball_frame(vertices, uv):
    """``(centre, gaze, radius)`` of an eyeball part (its front pole at texture (0.5, 0.5)), or
    None when its texture coordinates are not polar round the gaze axis as the parametric
    eyeball's are (:func:`prototype.parametric_parts.eyeball`).

    >>> from prototype.parametric_parts import eyeball
    >>> V, F, uv = eyeball("R")
    >>> c, g, r = eyeball_frame(V, uv)
    >>> bool(np.allclose(g, [0, 0, 1])), bool(np.isclose(r, eb.EYE_RADIUS))
    (True, True)
    """
    V = np.asarray(vertices, float)
    if uv is None or len(V) < 10:
        return None
    uv = np.asarray(uv, float)
    # the sphere through the vertices: |v|² = 2 c·v + (r² − |c|²), linear in c and the constant
    A = np.column_stack([2 * V, np.ones(len(V))])
    sol, *_ = np.linalg.lstsq(A, (V ** 2).sum(1), rcond=None)
    centre = sol[:3]
    radius = float(np.sqrt(max(sol[3] + centre @ centre, 0.0)))
    pole = int(np.argmin(np.hypot(uv[:, 0] - 0.5, uv[:, 1] - 0.5)))
    gaze = V[pole] - centre
    gaze /= np.linalg.norm(gaze) or 1.0
    d = (V - centre) / np.maximum(np.linalg.norm(V - centre, axis=1, keepdims=True), 1e-9)
    angle = np.arccos(np.clip(d @ gaze, -1, 1))
    from_uv = np.hypot(uv[:, 0] - 0.5, uv[:, 1] - 0.5) / 0.5 * eb.EYE_BACK
    if radius <= 0 or np.abs(angle - from_uv).max() > 0.02:
        return None
    return centre, gaze, radius


def eye_points(centre, gaze, radius, across, band, azimuths) -> np.ndarray:
    """Points on the eyeball between the angles ``band`` (fractions of the iris's angular
    radius) from the gaze, at ``azimuths`` (radians, 0 along ``across``: the head's left-right)."""
    gaze = np.asarray(gaze, float)
    a = np.asarray(across, float) - (np.asarray(across, float) @ gaze) * gaze
    a /= np.linalg.norm(a)
    b = np.cross(gaze, a)
    T, P = np.meshgrid(eb.IRIS_ANGLE * np.linspace(*band, 3), np.asarray(azimuths, float), indexing="ij")
    d = (np.sin(T) * np.cos(P))[..., None] * a + (np.sin(T) * np.sin(P))[..., None] * b + np.cos(T)[..., None] * gaze
    return np.asarray(centre, float) + radius * d.reshape(-1, 3)


def iris_points(centre, gaze, radius, across) -> np.ndarray:
    """The iris annulus (:data:`ANNULUS`) all round."""
    return eye_points(centre, gaze, radius, across, ANNULUS, np.linspace(0, 2 * np.pi, 24, endpoint=False))


def sclera_points(centre, gaze, radius, across) -> np.ndarray:
    """The sclera beside the iris (:data:`SCLERA`), towards both eye corners, where an open eye
    shows it between the lids."""
    az = np.radians(np.concatenate([np.linspace(-20, 20, 5), 180 + np.linspace(-20, 20, 5)]))
    return eye_points(centre, gaze, radius, across, SCLERA, az)


def seen_colours(points, gaze, intersector, texture, synthetic=None, valid=None) -> np.ndarray:
    """(k, 3) float32: the reflectance where the scan saw ``points`` (rays cast back along
    ``gaze`` from in front of them onto F*; hits on measured surface, within :data:`NEAR_MM`,
    on valid pixels)."""
    P = np.asarray(points, float)
    g = np.asarray(gaze, float)
    tri, loc = intersector.first_hits(P + 15.0 * g, np.repeat(-g[None], len(P), axis=0))
    ok = tri >= 0
    ok[ok] &= np.linalg.norm(loc[ok] - P[ok], axis=1) <= NEAR_MM
    if synthetic is not None and ok.any():
        ok[ok] &= ~np.asarray(synthetic, bool)[intersector.faces[tri[ok]]].any(1)
    if intersector.uv is None or not ok.any():
        return np.zeros((0, 3), np.float32)
    hits = (intersector.vertices, intersector.faces, intersector.uv)
    rgb = texture_at_hits(*hits, texture, tri[ok], loc[ok])
    if valid is not None:  # the validity mask read at the hits as the colour is
        rgb = rgb[texture_at_hits(*hits, np.asarray(valid, np.float32)[..., None], tri[ok], loc[ok])[:, 0] >= 0.999]
    return rgb


def iris_colour(iris_rgb, sclera_rgb, tone):
    """The iris's colour from the colours seen over it and beside it, and what was found.

    An open eye shows its iris and, beside it, the sclera much lighter than the iris: fewer than
    :data:`MIN_SAMPLES` of either, mostly skin-coloured samples over the iris (a closed eye's
    lid), or a "sclera" not :data:`SCLERA_LIGHTER` lighter than the iris (lids and lashes of a
    narrowed eye) give no colour.

    Parameters
    ----------
    iris_rgb, sclera_rgb : (k, 3)   colours seen (:func:`seen_colours`)
    tone : (3,)                     the person's skin tone (RGB in [0, 1])

    Returns
    -------
    rgb : (3,) float32 or None
    info : dict                     ``samples``, ``skin_share``, ``sclera_lighter`` and, without a
                                    colour, ``reason``

    Examples
    --------
    >>> blue, white, skin = [0.2, 0.3, 0.5], [0.85, 0.83, 0.8], [0.8, 0.6, 0.5]
    >>> rgb, info = iris_colour(np.tile(blue, (40, 1)), np.tile(white, (20, 1)), skin)
    >>> [round(float(x), 2) for x in rgb]
    [0.2, 0.3, 0.5]
    >>> iris_colour(np.tile(skin, (40, 1)), np.tile(skin, (20, 1)), skin)[1]["reason"]
    'the eye is closed or covered (skin-coloured)'
    """
    iris_rgb, sclera_rgb = np.asarray(iris_rgb, np.float32), np.asarray(sclera_rgb, np.float32)
    info = {"samples": int(len(iris_rgb)), "sclera_samples": int(len(sclera_rgb))}
    if len(iris_rgb) < MIN_SAMPLES or len(sclera_rgb) < MIN_SAMPLES // 2:
        return None, {**info, "reason": "too little of the eye seen"}
    skin = skin_like(iris_rgb, tone)
    info["skin_share"] = float(skin.mean())
    if info["skin_share"] > MAX_SKIN_SHARE:
        return None, {**info, "reason": "the eye is closed or covered (skin-coloured)"}
    iris_rgb = iris_rgb[~skin]
    L = to_lab(iris_rgb)[:, 0]
    keep = iris_rgb[L <= np.percentile(L, 80)]  # the cornea's highlights out
    info["sclera_lighter"] = float(np.median(to_lab(sclera_rgb)[:, 0]) - np.median(L))
    if info["sclera_lighter"] < SCLERA_LIGHTER:
        return None, {**info, "reason": "no sclera seen beside the iris (a narrowed or shadowed eye)"}
    return np.median(keep, axis=0).astype(np.float32), info


def iris_texture(rgb, size: int = IRIS_TEXTURE) -> np.ndarray:
    """(size, size, 3) float32: the procedural eye texture with its iris tone-matched to ``rgb``
    (per channel, on the iris's median: its streaks and limbus kept; sclera and pupil as they were).

    >>> t = iris_texture((0.2, 0.35, 0.5), 128)
    >>> c = t[64 - 8, 64]  # inside the iris, above the pupil
    >>> bool(c[2] > c[0])  # blue eyes
    True
    """
    img = eb.eye_texture(size)
    r, _ = eb.texel_angles(size)
    iris = (r < eb.IRIS_ANGLE) & (r >= eb.PUPIL_ANGLE)
    gain = np.asarray(rgb, np.float32) / np.maximum(np.median(img[iris], axis=0), 1e-3)
    img[iris] = np.clip(img[iris] * gain, 0, 1)
    return img


def paint_irises(parts: dict, to_frame, intersector, target, tone):
    """The eyeballs of ``parts`` with the iris the scan shows (the module's steps; one colour for
    both eyes), and per eye what was found.

    Parameters
    ----------
    parts : dict[str, prototype.model.Part]   the adapted head's parts (head frame)
    to_frame : (4, 4)                         head frame → F*'s frame (the intersector's)
    intersector : adapt.fit.intersect.TargetIntersector   F* with its texture coordinates
    target : adapt.scan.meshing.TargetMesh    its ``texture``, ``synthetic``, ``texture_valid``
    tone : (3,)                               the person's skin tone

    Returns
    -------
    parts : dict     a new dict; the eyeballs replaced when a colour was found
    info : dict      per eyeball: :func:`iris_colour`'s info, ``open``, ``coloured``, ``colour``
    """
    to_frame = np.asarray(to_frame, float)
    across = to_frame[:3, :3] @ np.array([1.0, 0.0, 0.0])  # the head's left-right, in F*'s frame
    out, found = {}, []
    for name, part in parts.items():
        if part.attach != name or not name.startswith("eye") or part.texture is None:
            continue
        frame = eyeball_frame(apply(to_frame, part.vertices), part.uv)
        if frame is None:
            out[name] = {"reason": "not the parametric eyeball's texture layout"}
            continue
        seen = [seen_colours(points(*frame, across), frame[1], intersector, target.texture,
                             getattr(target, "synthetic", None), getattr(target, "texture_valid", None))
                for points in (iris_points, sclera_points)]
        rgb, out[name] = iris_colour(*seen, tone)
        if rgb is not None:
            found.append((rgb, out[name]["samples"]))
    parts = dict(parts)
    if found:  # one person, one iris colour: the eyes seen open pooled, both eyes painted
        rgb = np.average([c for c, _ in found], axis=0, weights=[n for _, n in found]).astype(np.float32)
        texture = iris_texture(rgb)
        for name in out:
            parts[name] = dataclasses.replace(parts[name], texture=texture)
    for info in out.values():
        info.update(open="reason" not in info, coloured=bool(found))
        if found:
            info["colour"] = [float(x) for x in rgb]
    return parts, out


#: The skin the scan shows over a closed eye (its lids, the lid margins, the opening itself): on
#: a head whose eyes are open its colour would be the closed lids' — a lash line across the
#: eyeball's place — so a closed-eyed scan's colour is not baked there.
LID_MASKS = ("upper_eyelid_L", "upper_eyelid_R", "lower_eyelid_L", "lower_eyelid_R", "eyelid_rim", "eye_opening")
#: ...grown by this many rings of neighbours: the closed lids' crease and lash line reach past
#: the open lids' masks, at the inner corner most.
LID_RINGS = 1


def seen_skin_tone(scan_uv, texture, skin) -> np.ndarray | None:
    """(3,) the median colour of the skin vertices' scan colours that look like skin
    (:func:`adapt.export.texture.skin_pixels`), before any bake; None without any."""
    uv = np.asarray(scan_uv, float)
    ok = np.isfinite(uv).all(1) & np.asarray(skin, bool)
    if not ok.any():
        return None
    rgb = sample(texture, uv[ok])
    rgb = rgb[skin_pixels(rgb)]
    return np.median(rgb, axis=0).astype(np.float32) if len(rgb) else None


def closed_eyes(info: dict) -> bool:
    """Whether :func:`paint_irises` found every eyeball it looked at closed: enough samples,
    mostly of the skin's colour over the iris (:func:`iris_colour`'s test)."""
    return bool(info) and all(i.get("skin_share", 0.0) > MAX_SKIN_SHARE for i in info.values())


def lid_vertices(masks: dict, faces, n: int, rings: int = LID_RINGS) -> np.ndarray:
    """(n,) bool: the skin :data:`LID_MASKS` covers, grown by ``rings`` rings of neighbours."""
    f = np.asarray(faces, np.int64)
    out = np.zeros(n, bool)
    for k in LID_MASKS:
        if k in masks:
            out |= np.asarray(masks[k], bool)
    for _ in range(rings):
        out[f[out[f].any(1)].ravel()] = True
    return out
