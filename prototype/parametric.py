"""The project's own parametric head (Parke's parametric face lineage).

The head is described by a few anthropometric curves, not by any scanned vertices:

* **horizontal cross-sections** ``R(y, alpha)``: at every height ``y`` a closed curve around a
  vertical axis ``(0, y, Z0(y))``, two half-superellipses (front and back) with half-width
  ``W(y)``, front and back semi-axes and exponents that vary with height, a dome above the
  forehead, and a blend into an elliptic neck section below the jaw line;
* **feature offsets** ``dz(x, y)`` added along +z on the face (nose, alae, nostrils, brows,
  orbits, cheeks, lips, chin), plus an ear relief added to ``R`` on the sides;
* the eye and mouth regions are laid out as concentric rings (see ``parametric_mesh``).

Frame: +y up, looking along +z, millimetres, the subject's right is -x. The origin is the
midpoint between the outer eye corners; z = 0 is their depth.

Calibration. Target distances are Farkas' adult norms (ex-ex 90, en-en 33, ch-ch 52,
n-gn 118, al-al 34 mm). Head outline numbers (midline profile depths, half-widths
and section exponents at a dozen heights, marked "ICT" below) are our own measurements of
the ICT-FaceKit generic neutral head (../shared/data/ict/generic_neutral_mesh.obj, converted
to mm and re-centred on its outer eye corners): a few dozen numbers read off horizontal slices,
rounded. The same head's iBUG landmark vertices (vertex_indices.json; left/right averaged,
relative to the four eye corners, lateral distances scaled by our ex-ex / its 89.2) give the
brows, lids, nose ridge, nose base and lips (BROW_IBUG, IBUG_LID_T, IBUG_RIDGE_T,
IBUG_NOSE_BASE, IBUG_LIP_X), the lid margin (parametric_mesh), the nose length (n-sn 50.5
rather than Farkas' 52: its 49.4 at our scale, rounded up) and the lip heights (upper 8.9,
lower 10.1 mm from the slit); its midline profile below the mouth (a nearly flat chin, no
pogonion bump) sets the chin, and its lateral forehead, which recedes faster than our sections
give, the temple recess. No vertex of that mesh is used and nothing is fitted to it; the build
never reads ../shared. The trichion (hairline) is one nasion-subnasale length above the nasion
(facial thirds), the same rule as the ICT hairline vertex of benchmarks/README.md.
"""

from __future__ import annotations

import numpy as np
from scipy.interpolate import PchipInterpolator

from headfit.memo import LRU, content_key

# ----------------------------------------------------------------------------- landmarks
# Farkas-derived key positions (x, y) in the frontal plane, mm.
EX = (-45.0, 0.0)            # exocanthion (right); ex-ex = 90
EN = (-16.5, -1.2)           # endocanthion (right); en-en = 33
EYE_CENTRE = (-31.2, 0.6)    # eyeball centre (x, y); pupils ~62 mm apart
EYE_Z = -2.0                 # eyeball centre depth; cornea apex at z = +10
# EYE_RADIUS (24 mm diameter) lives with the eyeball's texture layout, in prototype.eyeball
Y_NASION = 4.0               # n
Y_SUBNASALE = -46.5          # sn; n-sn = 50.5 (ICT's average head; Farkas 52)
Y_STOMION = -68.0            # sto (centre of the mouth slit)
MOUTH_HALF = 25.0            # half-width of the slit; the visible corners (ring 3) at +-26
Y_GNATHION = -113.5          # gn, lowest midline chin point; n-gn ~ 118
ALARE_X = 17.0               # al-al = 34
Y_ALARE = -41.0
Y_TOP = 110.0                # vertex of the head (ICT: 111 above the eye line)
Y_NECK = -188.0              # bottom cut of the neck
Y_HAIRLINE = Y_NASION + 1.0 * (Y_NASION - Y_SUBNASALE)   # trichion, facial thirds

# Brows, iBUG 18..22 (subject's right, lateral -> medial) on the upper margin of the eyebrow:
# (distance from the midline, height above the eye-corner midpoint), mm. Our own measurement of
# the ICT-FaceKit generic neutral head (its iBUG landmark vertices, vertex_indices.json, cm -> mm,
# left and right averaged, relative to the mean of the four eye corners), lateral distances
# scaled by our ex-ex / ICT's (90 / 89.2). The same measurement gives their depth in front of
# the outer eye corners (22: 21.3, 21: 18.8, 20: 12.3, 19: 3.9, 18: -6.9 mm), which the brow
# ridge in face_offset is set to.
BROW_IBUG = ((58.7, 18.6), (49.7, 26.3), (38.2, 29.1), (24.3, 28.5), (11.8, 25.7))

# Lids, nose base and lips: where ICT's generic neutral head puts the other iBUG points, by the
# same measurement as BROW_IBUG (cm -> mm, left/right averaged, lateral scaled by 90 / 89.2).
# Lids 38/39 (upper) and 42/41 (lower): lateral position as the fraction of the way from the
# outer to the inner eye corner (a proportion, so it holds for our narrower en-en).
IBUG_LID_T = {"ibug38": 0.23, "ibug39": 0.64, "ibug42": 0.23, "ibug41": 0.66}
# Nose ridge 29/30: fraction of the way from the nasion (28) down to the tip (31).
IBUG_RIDGE_T = {"ibug29": 0.33, "ibug30": 0.64}
# Nose base 32/33 (subject's right; 36/35 mirrored): (distance from the midline, height above
# the subnasale). ICT puts 32 at the alar base where the ala meets the lip, level with the
# subnasale, not on the ala; 33 halfway along the nostril sill.
IBUG_NOSE_BASE = {"ibug32": (12.6, 0.6), "ibug33": (6.1, 0.7)}
# Lips: distance from the midline of the outer (50/51, 59/60) and inner (62, 68) lip points,
# and of the inner mouth corner 61 (3.3 mm medial of the outer corner 49 at 25.6).
IBUG_LIP_X = {"ibug50": 17.2, "ibug51": 7.3, "ibug60": 18.2, "ibug59": 10.4, "ibug62": 10.1,
              "ibug68": 10.8, "ibug61": 22.3}

# ----------------------------------------------------------------------------- sections
# ICT measurements (mm, relative to the outer-eye-corner midpoint): midline front depth of the
# smooth face (no nose/lips/chin), back depth, half-width, depth of the widest point and the
# superellipse exponents of the front and back halves.
_Y = np.array([-120, -110, -100, -80, -60, -40, -20, 0, 20, 40, 50], float)
_ZF = np.array([15.0, 18.0, 20.5, 22.5, 23.5, 21.0, 18.0, 16.5, 21.5, 18.0, 14.5])
_ZB = np.array([-145, -145, -144, -143, -147, -155, -165, -171, -173, -171.7, -168.5], float)
_W = np.array([53, 55, 57, 60.5, 66, 71, 74, 76, 79, 78.5, 76.5], float)
_Z0 = np.array([-85, -85, -85, -85, -85, -85, -86, -88, -87, -88, -88], float)
_NF = np.array([3.4, 3.6, 3.8, 3.8, 3.3, 3.0, 3.0, 2.8, 2.5, 2.4, 2.3])
_NB = np.full(_Y.shape, 2.2)
Y_DOME = 50.0                # above: every semi-axis scales by sqrt(1 - ((y - 50) / 60)^2)

# neck section (ICT slices below the jaw): half-width, front and back depth
_YN = np.array([-200, -188, -160, -135, -110, -80, -50], float)
_WN = np.array([61, 60, 57, 55, 55, 58, 62], float)
_ZFN = np.array([-44, -42, -38, -33, -30, -30, -30], float)
_ZBN = np.array([-152, -151, -150, -148, -146, -144, -147], float)

# jaw line: the height below which the face section gives way to the neck, per angle
_JAW_A = np.radians([0, 20, 40, 60, 80, 95, 120, 180])
_JAW_Y = np.array([-112.0, -110, -104, -96, -86, -72, -64, -62])
_JAW_W = np.array([24.0, 22, 17, 12, 10, 14, 22, 25])


#: The profile tables' interpolators, by the tables' values (a few dozen small tables).
_PCHIP = LRU(64)


def _interp(y, ys, vs):
    """Shape-preserving C1 interpolation of a profile table (no creases at the knots), held
    constant beyond its ends."""
    ys = np.asarray(ys, float)
    vs = np.asarray(vs, float)
    f = _PCHIP.get(content_key(ys, vs), lambda: PchipInterpolator(ys, vs))
    return f(np.clip(y, ys[0], ys[-1]))


def _superellipse(alpha, w, a, n):
    s = np.abs(np.sin(alpha)) / np.maximum(w, 1e-9)
    c = np.abs(np.cos(alpha)) / np.maximum(a, 1e-9)
    return 1.0 / np.maximum((s**n + c**n), 1e-300) ** (1.0 / n)


def axis_z(y):
    """Depth of the vertical axis the sections are polar around (mm)."""
    return _interp(np.minimum(y, Y_DOME), _Y, _Z0)


def _face_section(y, alpha):
    yc = np.clip(y, _Y[0], Y_DOME)
    z0 = _interp(yc, _Y, _Z0)
    af = _interp(yc, _Y, _ZF) - z0
    ab = z0 - _interp(yc, _Y, _ZB)
    w = _interp(yc, _Y, _W)
    nf = _interp(yc, _Y, _NF)
    nb = _interp(yc, _Y, _NB)
    # dome: an ellipse in every vertical plane through the axis above the forehead
    t = np.clip((y - Y_DOME) / (Y_TOP - Y_DOME), 0.0, 1.0)
    k = np.sqrt(np.maximum(1.0 - t * t, 0.0))
    front = alpha <= np.pi / 2
    a = np.where(front, af, ab)
    n = np.where(front, nf, nb)
    return k * _superellipse(alpha, w, a, n)


def _neck_section(y, alpha):
    z0 = axis_z(y)
    w = _interp(y, _YN, _WN)
    af = _interp(y, _YN, _ZFN) - z0
    ab = z0 - _interp(y, _YN, _ZBN)
    front = alpha <= np.pi / 2
    return _superellipse(alpha, w, np.where(front, af, ab), 2.2)


def base_radius(y, alpha):
    """Horizontal radius of the smooth head (no features) at height ``y``, angle ``alpha``.

    ``alpha`` is measured around the section axis from the front (+z, 0) to the back (pi);
    both halves are the same (mirror symmetry).
    """
    y = np.asarray(y, float)
    alpha = np.abs(np.asarray(alpha, float))
    rf = _face_section(y, alpha)
    rn = _neck_section(y, alpha)
    yj = _interp(alpha, _JAW_A, _JAW_Y)
    wj = _interp(alpha, _JAW_A, _JAW_W)
    s = np.clip((y - (yj - wj)) / wj, 0.0, 1.0)
    b = _smooth(s) ** 0.7                # rounds under the chin, meets the neck without a crease
    r = rn + (rf - rn) * b
    return np.where(y > Y_DOME, rf, r)


# ----------------------------------------------------------------------------- ears
EAR_ALPHA = np.radians(98.0)   # tragion a little behind the widest point of the head
EAR_Y = -16.0                  # ear centre height: top at the brow, lobe at the nose base
EAR_A, EAR_B = 15.0, 30.0      # half-width (front-back) and half-height, Farkas ~33 x 60 mm
EAR_TILT = np.radians(12.0)    # long axis leans back


def ear_relief(y, alpha, radius):
    """Lateral relief of the (simplified) ear, mm along the horizontal radius.

    In the ear's own frame (u front -> back, v bottom -> top, both ~[-1, 1]) the relief is a
    plate that stands out more at the back, with a C-shaped helix rim open at the front-bottom,
    the scapha groove and antihelix ridge inside it, the concha bowl in front of the centre, a
    fleshy lobe below and the tragus at the front."""
    a = (np.abs(alpha) - EAR_ALPHA) * radius         # along the surface, + backwards
    b = y - EAR_Y
    ca, sa = np.cos(EAR_TILT), np.sin(EAR_TILT)
    v = (a * sa + b * ca) / EAR_B
    u = (a * ca - b * sa) / (EAR_A * (1.0 + 0.15 * np.clip(v, -1, 1)))   # wider at the top
    e = np.sqrt(u * u + v * v)
    ang = np.arctan2(v, u)                            # 0 = back, pi/2 = top, pi = front
    back = np.clip((u + 1.0) / 2.0, 0.0, 1.0)
    height = 6.0 + 11.0 * back ** 1.3
    # helix: a rim from the back-bottom (-60 deg) over the top to the front-top (150 deg)
    helix_on = _smooth((ang + np.radians(70)) / 0.5) * _smooth((np.radians(160) - ang) / 0.4)
    helix = helix_on * np.exp(-(((e - 0.86) / 0.11) ** 2))
    antihelix = 0.75 * np.exp(-(((e - 0.56) / 0.12) ** 2)) * _smooth((ang + np.radians(40)) / 0.5) \
        * _smooth((np.radians(120) - ang) / 0.5)
    plate = 0.55 + 0.45 * np.maximum(helix, antihelix)
    concha = np.exp(-(((u + 0.2) / 0.36) ** 2 + ((v + 0.08) / 0.42) ** 2))
    plate = plate * (1.0 - 0.7 * concha)
    lobe = _smooth((-v - 0.5) / 0.3)
    plate = plate * (1.0 - lobe) + 0.65 * lobe
    rim = 1.0 - _smooth((e - 0.88) / (0.22 + 0.2 * back))   # no cliffs the sampling would notch
    tragus = 4.0 * np.exp(-(((u + 0.92) / 0.2) ** 2 + ((v + 0.02) / 0.17) ** 2))
    out = height * plate * rim + tragus
    return np.where(e < 1.4, out, 0.0)


def _smooth(t):
    t = np.clip(t, 0.0, 1.0)
    return t * t * (3.0 - 2.0 * t)


def head_radius(y, alpha):
    """Full horizontal radius: smooth head plus ears."""
    r = base_radius(y, alpha)
    return r + ear_relief(y, alpha, r)


def section_point(alpha, y, with_ears=True):
    """3D points on the sectioned head (before face offsets); right half for alpha >= 0."""
    alpha = np.asarray(alpha, float)
    y = np.asarray(y, float)
    r = head_radius(y, alpha) if with_ears else base_radius(y, alpha)
    x = -r * np.sin(alpha)
    x = np.where(np.abs(alpha) < 1e-12, 0.0, x)
    x = np.where(np.abs(alpha - np.pi) < 1e-12, 0.0, x)
    z = axis_z(y) + r * np.cos(alpha)
    return np.stack([x, y, z], axis=-1)


def alpha_for_x(x, y, iters=48):
    """Angle whose section point has lateral coordinate ``x`` (front half, |x| small enough)."""
    x = np.abs(np.asarray(x, float))
    y = np.asarray(y, float)
    lo = np.zeros(np.broadcast(x, y).shape)
    hi = np.full(lo.shape, np.pi / 2)
    for _ in range(iters):
        mid = 0.5 * (lo + hi)
        f = head_radius(y, mid) * np.sin(mid) - x
        lo = np.where(f < 0, mid, lo)
        hi = np.where(f < 0, hi, mid)
    return 0.5 * (lo + hi)


# ----------------------------------------------------------------------------- face offsets
def _gauss(x, y, cx, cy, sx, sy):
    return np.exp(-(((x - cx) / sx) ** 2 + ((y - cy) / sy) ** 2))


def mouth_line(x):
    """Height of the mouth slit at lateral position x (slight upward-open curve)."""
    return Y_STOMION - 1.5 * (np.asarray(x, float) / MOUTH_HALF) ** 2


def vermilion_upper(u):
    """Height of the upper vermilion border above the slit at u = x / half-width (Cupid's bow)."""
    # 9.4: ICT's average head has the top of the upper lip (iBUG 52) 8.9 mm above the slit
    u = np.abs(u)
    base = 9.4 * np.clip(1.0 - u * u, 0.0, None) ** 0.95
    bow = 1.0 + 0.12 * np.exp(-(((u - 0.22) / 0.12) ** 2)) - 0.07 * np.exp(-((u / 0.07) ** 2))
    return base * bow


def vermilion_lower(u):
    u = np.abs(u)
    return 10.1 * np.clip(1.0 - u * u, 0.0, None) ** 0.85   # ICT: lower lip (58) 10.1 below the slit


_NOSE_Y = np.array([10.0, 4.0, -5.0, -15.0, -25.0, -31.0, -35.6, -39.2, -42.8, -45.6, -47.4])
_NOSE_H = np.array([0.0, 2.5, 6.5, 13.0, 19.5, 23.0, 21.5, 17.0, 10.0, 3.5, 0.0])
_NOSE_W = np.array([6.0, 8.5, 9.0, 10.0, 11.5, 13.5, 14.0, 14.0, 12.5, 10.0, 8.5])
_NOSE_NY = -_NOSE_Y
NOSTRIL = (5.8, -43.8, 3.6, 2.0, 4.5)     # centre x, y, semi-axes, depth


def nose_offset(x, y):
    ax = np.abs(x)
    h = _interp(-y, _NOSE_NY, _NOSE_H)
    w = _interp(-y, _NOSE_NY, _NOSE_W)
    u = np.clip(ax / w, 0.0, 1.0)
    p = np.interp(-y, [-10.0, 5.0, 25.0, 33.0, 45.0], [2.2, 2.2, 1.6, 1.25, 1.4])   # rounder tip
    ridge = h * (1.0 - u * u) ** p + 2.5 * _gauss(x, y, 0.0, -32.0, 7.0, 5.0)
    # alae: rounded wings whose lateral edge is the alare
    r = np.sqrt(((ax - 11.0) / 6.5) ** 2 + ((y - Y_ALARE) / 5.0) ** 2)
    ala = 9.5 * np.clip(1.0 - r * r, 0.0, None) ** 1.0
    ridge = np.maximum(ridge, 0.0)                 # (the table's interpolant may dip to -1e-16)
    return (ridge**3 + ala**3) ** (1.0 / 3.0)      # smooth union of ridge and wings


def nostril_depth(x, y):
    cx, cy, sx, sy, d = NOSTRIL
    r2 = ((np.abs(x) - cx) / sx) ** 2 + ((y - cy) / sy) ** 2
    return d * np.clip(1.0 - r2, 0.0, None) ** 2


def lips_offset(x, y):
    u = np.asarray(x, float) / (MOUTH_HALF + 2.0)
    v = y - mouth_line(x)
    fade = np.clip(1.0 - u * u, 0.0, None) ** 0.55
    bu = np.maximum(vermilion_upper(u), 0.4)
    bl = np.maximum(vermilion_lower(u), 0.4)
    su = np.clip(v, 0, None) / bu * 8.5
    sl = np.clip(-v, 0, None) / bl * 9.5
    up = np.interp(su, [0, 3, 6, 8.5, 12, 16, 20, 24], [1.8, 4.4, 5.6, 5.8, 3.8, 1.7, 0.4, 0.0])
    lo = np.interp(sl, [0, 3, 6, 9.5, 13, 17, 20], [1.8, 4.8, 6.2, 5.6, 2.2, 0.3, 0.0])
    out = np.where(v >= 0, up, lo) * fade
    # philtrum: a shallow groove between two low columns, from the bow to the nose
    ph = (np.exp(-((x / 2.8) ** 2)) * -0.8 + 0.4 * np.exp(-(((np.abs(x) - 5.0) / 1.8) ** 2)))
    ph = ph * _smooth((v - 8.0) / 3.0) * (1 - _smooth((y - (Y_SUBNASALE - 2.0)) / 2.0))
    # the mouth follows the dental arch: corners set back, a small dimple (modiolus) beside them
    arch = -4.5 * (np.clip(np.abs(x) / 27.0, 0.0, 1.3) ** 2) * np.exp(-(((y - Y_STOMION) / 16.0) ** 2))
    modiolus = -1.0 * _gauss(np.abs(x), y, 30.0, Y_STOMION - 2.0, 3.5, 5.0)
    return out + ph + arch + modiolus


def face_offset(x, y):
    """Forward (+z) offsets of the facial features, mm. Mirror-symmetric in x."""
    x = np.asarray(x, float)
    y = np.asarray(y, float)
    ax = np.abs(x)
    dz = nose_offset(x, y) - nostril_depth(x, y)
    dz = dz + lips_offset(x, y)
    # chin and mentolabial sulcus: ICT's average chin is nearly flat from the sulcus to the
    # chin's front (midline depth within 1.2 mm from 28 to 43 mm below the top of the upper lip)
    dz = dz + 3.0 * _gauss(x, y, 0, -97, 17, 9) - 1.5 * _gauss(x, y, 0, -87, 15, 4.0)
    # orbits: the eyes sit in a socket under the brow
    rr = ((ax - 31.0) / 14.0) ** 2 + ((y - 1.0) / 10.0) ** 2
    dz = dz - 8.2 * np.exp(-(rr ** 1.3)) * (1.0 - 0.3 * _smooth(-y / 9.0))
    # brow ridge along the brow arc, glabella
    # (the ridge runs a few mm below the brows' upper margin, BROW_IBUG; the midline profile
    # _ZF already holds the glabella, so only a small ridge is added, and laterally the brow
    # is set back: ICT's lateral brow points lie 5-6 mm further back than our sections give)
    yb = 20.0 + 7.0 * np.clip(1.0 - ((ax - 35.0) / 30.0) ** 2, 0.0, None)
    brow = 1.2 * np.exp(-(((y - yb) / 5.5) ** 2)) * _smooth((60.0 - ax) / 8.0)
    dz = dz + brow - 3.0 * _gauss(ax, y, 56, 22, 11, 11) - 2.5 * _gauss(x, y, 0, 25, 30, 10)
    # (the last: ICT's forehead beside the brow tail lies 6-10 mm further back than our sections)
    dz = dz - 3.0 * _gauss(ax, y, 42, 27, 14, 9) - 5.0 * _gauss(ax, y, 66, 22, 8, 14)
    # cheekbones, cheeks, nasolabial fold, temples
    dz = dz + 4.5 * _gauss(ax, y, 46, -18, 14, 10) + 3.0 * _gauss(ax, y, 40, -50, 14, 13)
    dz = dz - 1.2 * _fold(ax, y) - 1.5 * _gauss(ax, y, 64, 22, 10, 14)
    return dz


def _fold(ax, y):
    # nasolabial fold: a groove on the segment from beside the ala to beside the mouth corner
    p0 = np.array([19.0, -43.0])
    p1 = np.array([31.0, -74.0])
    d = p1 - p0
    t = np.clip(((ax - p0[0]) * d[0] + (y - p0[1]) * d[1]) / (d @ d), 0.0, 1.0)
    px = p0[0] + t * d[0]
    py = p0[1] + t * d[1]
    dist = np.hypot(ax - px, y - py)
    return np.exp(-((dist / 2.5) ** 2)) * np.sin(np.pi * np.clip(t, 0.05, 0.95))


def surface_point(alpha, y):
    """Point of the finished skin (sections + ears + face offsets) at (alpha, y)."""
    p = section_point(alpha, y)
    p[..., 2] += face_offset(p[..., 0], p[..., 1])
    return p


def frontal_surface_z(x, y):
    """Depth of the finished skin at frontal position (x, y) (face region only)."""
    a = alpha_for_x(x, y)
    p = section_point(a, np.asarray(y, float) + 0 * a)
    return p[..., 2] + face_offset(x, y)
