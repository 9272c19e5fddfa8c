"""The scan's relief as a tangent-space normal map on the head's skin atlas (issue 19, item 4).

The adapted skin has the prototype's few thousand vertices: the scan's lip and lid creases,
folds and wrinkles are lost in the geometry. They are baked instead: for every atlas texel a
skin triangle covers, the texel's point and interpolated normal on the adapted skin cast a ray
along ±normal onto the scan's F* (:class:`adapt.fit.intersect.TargetIntersector`, the scene the
fit used), and the scan's smooth-shaded normal at the hit is written in the skin's per-texel
tangent frame.

The tangent frame is MikkTSpace-compatible enough for Blender and three.js: per-triangle
tangents and bitangents from the UV derivatives (u to the right, v up the image: the OBJ
convention, which is glTF's "+Y up" of a normal texture), summed per vertex (area weights),
Gram-Schmidt against the vertex normal, the bitangent's handedness in ``w`` (glTF's
``bitangent = cross(normal, tangent.xyz) * w``). :func:`tangents` is what the glb's ``TANGENT``
accessor holds, so the map and the file agree.

What the skin already has is taken out: the map's low frequencies (the fit's remaining tilt
against the scan, the scan's smooth shape) are its normalised Gaussian blur, and every texel is
rotated by the rotation taking that blurred normal to (0, 0, 1), so the map carries the detail
only (:data:`DETAIL_MM`). Texels without a trustworthy hit (no scan there, the hit farther than
:data:`MAX_DISTANCE_MM`, grazing, or on the scan's hole fills, which carry no relief) are flat,
(0, 0, 1), and the relief fades to flat over :data:`FEATHER_MM` inside what the scan saw, so no
seam shows.

The bake runs at the size the scan's sampling needs (:func:`work_size`: a texel per scan
sample, halving the atlas while it still has one), and the map keeps that size: an upsampled
map would hold no more relief.

Examples
--------
A flat scan a millimetre in front of a flat skin gives a flat map:

>>> import numpy as np
>>> from adapt.fit.intersect import TargetIntersector
>>> from adapt.export.normalmap import bake
>>> g = np.linspace(0.0, 1.0, 11)
>>> uv = np.column_stack([np.tile(g, 11), np.repeat(g, 11)])
>>> q = np.arange(110).reshape(10, 11)[:, :10].ravel()
>>> faces = np.concatenate([np.column_stack([q, q + 1, q + 12]), np.column_stack([q, q + 12, q + 11])])
>>> skin = np.column_stack([uv * 100.0, np.zeros(len(uv))])
>>> scan = TargetIntersector(skin + [0.0, 0.0, 1.0], faces)
>>> nmap, info = bake(skin, faces, uv, scan, (64, 64), spacing=2.0)
>>> bool(np.allclose(nmap[32, 32], [0, 0, 1], atol=1e-6)), info["hit_texels"] > 0
(True, True)
"""

from __future__ import annotations

import cv2
import numpy as np

from adapt.export.png import encode_png
from adapt.export.texture import texel_map
from headfit.atomic import mark_png
from headfit.triangles import row_norms, vertex_normals

#: Hits farther from the skin than this (mm) are not the skin's relief (hair, a misfit).
MAX_DISTANCE_MM = 4.0
#: Hits whose scan normal is within this cosine of the ray's perpendicular are grazing.
GRAZING_COS = 0.35
#: The scale (Gaussian sigma, mm) below which the relief is the map's: coarser is the skin's.
DETAIL_MM = 3.0
#: The fade from the relief to flat inside the border of what the scan saw (mm).
FEATHER_MM = 6.0
#: The smallest side the bake runs at.
MIN_WORK = 256


def tangents(vertices, faces, uv, normals=None) -> np.ndarray:
    """Per-vertex tangents (N, 4): ``xyz`` unit and orthogonal to the vertex normal, ``w = ±1``.

    Parameters
    ----------
    vertices : (N, 3)
    faces : (M, 3) int
    uv : (N, 2)       OBJ convention (v up the image)
    normals : (N, 3), optional
        The vertex normals the tangents are made orthogonal to (default
        :func:`headfit.triangles.vertex_normals`, what the glb writes).

    Returns
    -------
    (N, 4) float
        ``xyz`` along increasing u; ``w`` such that ``cross(normal, xyz) * w`` points along
        increasing v (mirrored charts get ``w = -1``).
    """
    V = np.asarray(vertices, float)
    F = np.asarray(faces, np.int64)
    T_uv = np.asarray(uv, float)
    N = vertex_normals(V, F) if normals is None else np.asarray(normals, float)
    e1, e2 = V[F[:, 1]] - V[F[:, 0]], V[F[:, 2]] - V[F[:, 0]]
    d1, d2 = T_uv[F[:, 1]] - T_uv[F[:, 0]], T_uv[F[:, 2]] - T_uv[F[:, 0]]
    r = d1[:, 0] * d2[:, 1] - d2[:, 0] * d1[:, 1]
    # dP/du and dP/dv times the UV area's |r| (a sign, not a division): area-weighted sums,
    # degenerate UV triangles weigh nothing
    s = np.sign(r)[:, None]
    tf = (e1 * d2[:, 1:2] - e2 * d1[:, 1:2]) * s
    bf = (e2 * d1[:, 0:1] - e1 * d2[:, 0:1]) * s
    n = len(V)
    t = np.zeros((n, 3))
    b = np.zeros((n, 3))
    for j in range(3):
        for k in range(3):
            t[:, k] += np.bincount(F[:, j], tf[:, k], n)
            b[:, k] += np.bincount(F[:, j], bf[:, k], n)
    t -= N * np.einsum("ij,ij->i", N, t)[:, None]  # Gram-Schmidt
    ln = row_norms(t, keepdims=True)
    bad = ln[:, 0] < 1e-12
    if bad.any():  # no UV derivative (an isolated vertex): any unit vector orthogonal to N
        alt = np.cross(N[bad], np.where(np.abs(N[bad, :1]) < 0.9, [[1.0, 0, 0]], [[0, 1.0, 0]]))
        t[bad] = alt
        ln[bad] = row_norms(alt, keepdims=True)
    t /= np.maximum(ln, 1e-12)
    w = np.where(np.einsum("ij,ij->i", np.cross(N, t), b) < 0, -1.0, 1.0)
    return np.column_stack([t, w])


def work_size(vertices, faces, uv, size, spacing: float, select=None) -> tuple[int, int]:
    """The atlas ``size`` halved while a texel stays no larger than the scan's ``spacing``
    (its sample distance, mm) over the selected triangles, and no side below :data:`MIN_WORK`."""
    H, W = size
    k = 1
    texel = _texel_mm(vertices, faces, uv, (H, W), select)
    while H % (2 * k) == 0 and W % (2 * k) == 0 and min(H, W) // (2 * k) >= MIN_WORK and texel * 2 * k <= spacing:
        k *= 2
    return H // k, W // k


def _texel_mm(vertices, faces, uv, size, select=None) -> float:
    """Millimetres per texel of an atlas of ``size`` over the selected triangles (their summed
    areas in 3D and in texels)."""
    H, W = size
    V = np.asarray(vertices, float)
    F = np.asarray(faces, np.int64)
    if select is not None and np.any(select):
        F = F[np.asarray(select, bool)]
    T_uv = np.asarray(uv, float) * (W, H)
    area3 = 0.5 * row_norms(np.cross(V[F[:, 1]] - V[F[:, 0]], V[F[:, 2]] - V[F[:, 0]])).sum()
    d1, d2 = T_uv[F[:, 1]] - T_uv[F[:, 0]], T_uv[F[:, 2]] - T_uv[F[:, 0]]
    area2 = 0.5 * np.abs(d1[:, 0] * d2[:, 1] - d2[:, 0] * d1[:, 1]).sum()
    return float(np.sqrt(area3 / max(area2, 1e-12)))


def bake(vertices, faces, uv, target, size, *, spacing: float | None = None, select=None, synthetic=None,
         max_distance: float = MAX_DISTANCE_MM, detail: float = DETAIL_MM, feather: float = FEATHER_MM):
    """Bake F*'s relief into the skin's atlas as a tangent-space normal map.

    Parameters
    ----------
    vertices : (N, 3)         the adapted skin, in ``target``'s frame (mm)
    faces : (M, 3) int
    uv : (N, 2)               the skin's atlas coordinates (OBJ convention)
    target : adapt.fit.intersect.TargetIntersector
        F* in the same frame (its ``vertices``, ``faces`` and Embree ``scene``).
    size : (H, W)             the atlas size (the bake runs at :func:`work_size` of it)
    spacing : float, optional
        The scan's sample distance (mm; default the median edge of F*): the bake's texel.
    select : (N,) bool, optional
        Skin vertices that may take relief (the fitted ones); triangles with another corner stay flat.
    synthetic : (len(target.vertices),) bool, optional
        F*'s hole-fill vertices: hits on their triangles stay flat.
    max_distance, detail, feather : float
        :data:`MAX_DISTANCE_MM`, :data:`DETAIL_MM`, :data:`FEATHER_MM`.

    Returns
    -------
    nmap : (h, w, 3) float32  unit tangent-space normals (flat = (0, 0, 1)) at the work size;
                              :func:`encode` gives the atlas's 8-bit texels
    info : dict               ``work_size``, ``texel_mm``, ``rays``, ``hit_texels``, ``relief_fraction``
                              (of the covered texels), ``tilt_p95_deg`` (the detail's tilt)
    """
    V = np.asarray(vertices, float)
    F = np.asarray(faces, np.int64)
    TV, TF = np.asarray(target.vertices, float), np.asarray(target.faces, np.int64)
    if spacing is None:
        spacing = float(np.median(row_norms(TV[TF[:, 1]] - TV[TF[:, 0]])))
    ok_f = np.ones(len(F), bool) if select is None else np.asarray(select, bool)[F].all(1)
    H, W = work_size(V, F, uv, size, spacing, ok_f)
    texel = _texel_mm(V, F, uv, (H, W), ok_f)
    tri, bary, _ = texel_map(uv, F, (H, W))
    flat_tri = tri.ravel()
    idx = np.flatnonzero(flat_tri >= 0)
    covered = len(idx)
    idx = idx[ok_f[flat_tri[idx]]]
    out = np.zeros((H * W, 3), np.float32)
    out[:, 2] = 1.0
    info = {"work_size": [H, W], "texel_mm": texel, "rays": int(len(idx)), "hit_texels": 0,
            "relief_fraction": 0.0, "tilt_p95_deg": 0.0}
    if not len(idx):
        return out.reshape(H, W, 3), info
    N = vertex_normals(V, F)
    # position, normal and tangent of every texel: one gather of the corners' 10 values
    # (single precision: Embree's own, and 1e-5 mm on a head)
    per_vertex = np.column_stack([V, N, tangents(V, F, uv, N)]).astype(np.float32)
    ft = F[flat_tri[idx]]
    b = bary.reshape(-1, 3)[idx].astype(np.float32)
    G = b[:, :1] * per_vertex[ft[:, 0]] + b[:, 1:2] * per_vertex[ft[:, 1]] + b[:, 2:] * per_vertex[ft[:, 2]]
    P, n = G[:, :3], _unit(G[:, 3:6])
    t = G[:, 6:9]
    t = _unit(t - n * _dot(n, t)[:, None])
    bt = _cross(n, t) * np.where(G[:, 9] < 0, -1.0, 1.0)[:, None]  # w is one sign per chart
    ns, ok = _scan_normals(target, TV, TF, P, n, max_distance, synthetic)
    hit = idx[ok]
    info["hit_texels"] = int(len(hit))
    if not len(hit):
        return out.reshape(H, W, 3), info
    ns = ns[ok]
    ts = np.column_stack([_dot(ns, t[ok]), _dot(ns, bt[ok]), _dot(ns, n[ok])]).astype(np.float32)
    seen = np.zeros(H * W, np.float32)
    seen[hit] = 1.0
    detail_n = _remove_low(ts, hit, seen.reshape(H, W), detail / texel)
    fade = _feather(seen.reshape(H, W) > 0, feather / texel).ravel()[hit]
    mixed = detail_n * fade[:, None]
    mixed[:, 2] += 1.0 - fade
    out[hit] = _unit(mixed)
    tilt = np.degrees(np.arccos(np.clip(out[hit, 2], -1, 1)))
    info.update(relief_fraction=float(len(hit) / max(covered, 1)), tilt_p95_deg=float(np.percentile(tilt, 95)))
    return out.reshape(H, W, 3), info


def _dot(a, b) -> np.ndarray:
    """Row-wise dot products of (n, 3) arrays, column by column."""
    return a[:, 0] * b[:, 0] + a[:, 1] * b[:, 1] + a[:, 2] * b[:, 2]


def _cross(a, b) -> np.ndarray:
    """Row-wise cross products of (n, 3) arrays, column by column (np.cross is slower here)."""
    return np.column_stack([a[:, 1] * b[:, 2] - a[:, 2] * b[:, 1], a[:, 2] * b[:, 0] - a[:, 0] * b[:, 2],
                            a[:, 0] * b[:, 1] - a[:, 1] * b[:, 0]])


def _unit(a) -> np.ndarray:
    """Rows of ``a`` scaled to unit length (zero rows stay zero)."""
    return a / np.maximum(row_norms(a, keepdims=True), 1e-12)


def _scan_normals(target, TV, TF, P, n, max_distance, synthetic):
    """The scan's smooth-shaded normal where the ray from ``P`` along ±``n`` meets F*, and which
    rays found a trustworthy hit (near, not grazing, not on a hole fill)."""
    # one segment per texel, from max_distance behind the skin to max_distance in front: its
    # first hit is the scan's surface there when there is one (the fit put the skin on it).
    # Embree's single-precision hit and barycentrics are plenty for a shading normal.
    o, d, M = P - max_distance * n, n, getattr(target, "to_scene", None)  # t carries over
    if M is not None:  # F*'s own scene in other coordinates (TargetIntersector): map the rays
        o, d = o @ M[:3, :3].T + M[:3, 3], d @ M[:3, :3].T
    tri, _, beta = target.scene.first(o, d, max_dist=2 * max_distance)
    ok = tri >= 0
    ns = np.zeros(P.shape, np.float32)
    if not ok.any():
        return ns, ok
    k = np.flatnonzero(ok)
    tf = TF[tri[k]]
    # F*'s smooth shading, from the intersector's face normals (the fit's, already made)
    fn = getattr(target, "normals", None)
    vn = vertex_normals(TV, TF, fn=fn).astype(np.float32)
    be = np.clip(beta[k], 0, None).astype(np.float32)
    s = _unit(be[:, :1] * vn[tf[:, 0]] + be[:, 1:2] * vn[tf[:, 1]] + be[:, 2:] * vn[tf[:, 2]])
    facing = _dot(s, n[k])
    if np.median(facing) < 0:  # F* wound the other way round
        s, facing = -s, -facing
    good = facing > GRAZING_COS
    if synthetic is not None:
        good &= ~np.asarray(synthetic, bool)[tf].any(1)
    ns[k] = s
    ok[k[~good]] = False
    return ns, ok


def _blur(img, sigma):
    """Gaussian blur (sigma in texels) of an image, edges reflected."""
    return cv2.GaussianBlur(img, (0, 0), sigmaX=max(float(sigma), 0.5), borderType=cv2.BORDER_REFLECT)


def _remove_low(ts, hit, seen, sigma) -> np.ndarray:
    """The seen texels' normals ``ts`` (at flat indices ``hit``) each rotated by the rotation
    taking the seen texels' normalised Gaussian mean around it to (0, 0, 1): what is left is
    the relief finer than ``sigma`` texels."""
    H, W = seen.shape
    layer = np.zeros((H * W, 3), np.float32)
    layer[hit] = ts
    wsum = _blur(seen, sigma).ravel()[hit]
    low = _blur(layer.reshape(H, W, 3), sigma).reshape(-1, 3)[hit] / np.maximum(wsum, 1e-6)[:, None]
    low = _unit(low)
    # the rotation taking unit ``low`` to z about low × z: R v = c v + a × v + a (a·v) / (1 + c)
    c = low[:, 2]
    a = np.column_stack([low[:, 1], -low[:, 0], np.zeros(len(low), low.dtype)])
    av = _dot(a, ts)
    return c[:, None] * ts + _cross(a, ts) + a * (av / np.maximum(1.0 + c, 1e-6))[:, None]


def _feather(seen, width) -> np.ndarray:
    """A weight rising smoothly from 0 at the border of ``seen`` to 1 at ``width`` texels inside it."""
    d = cv2.distanceTransform(seen.astype(np.uint8), cv2.DIST_L2, 3)
    x = np.clip(d / max(float(width), 1.0), 0.0, 1.0)
    return (x * x * (3 - 2 * x)).astype(np.float32)


def encode(nmap) -> np.ndarray:
    """A tangent-space normal map as 8-bit RGB (``(n + 1) / 2``, linear): what the PNG holds."""
    x = (np.asarray(nmap, np.float32) + 1.0) * 127.5
    return np.clip(np.rint(x), 0, 255).astype(np.uint8)


def decode(rgb8) -> np.ndarray:
    """Unit normals (…, 3) from an 8-bit normal map (:func:`encode`'s inverse, renormalised)."""
    n = np.asarray(rgb8, np.float32) / 127.5 - 1.0
    return n / np.maximum(np.linalg.norm(n, axis=-1, keepdims=True), 1e-6)


def normal_png(rgb8) -> bytes:
    """The PNG bytes of an 8-bit normal map (:func:`encode`), marked as headfit's
    (:func:`headfit.atomic.mark_png`): what the glb embeds and ``head_normal.png`` holds."""
    return mark_png(encode_png(np.asarray(rgb8, np.uint8)))
