"""The parametric head's two charts and the mesh density on it.

The **cylinder chart** ``(sigma, t)``: ``sigma`` is the normalised arc length of the horizontal
section from the front midline (0) to the back midline (``L_REF``), ``t`` the arc length up
the columns of fixed section angle, scaled so that every column reaches ``T_CAP`` at ``Y_CAP``;
it covers the head from the neck cut up to ``Y_CAP``. The **cap chart** is a half disk around
the vertex of the head, for everything above ``Y_CAP``. :func:`spacing` is the target edge
length on the 3D surface that the triangulation (:mod:`prototype.parametric_mesh`) follows.
"""

from __future__ import annotations

import numpy as np
from scipy.interpolate import RegularGridInterpolator

from prototype import parametric as pm

Y_CAP = 78.0

# ----------------------------------------------------------------------------- chart tables
_TY = np.linspace(pm.Y_NECK, pm.Y_TOP, 1197)
_TA = np.linspace(0.0, np.pi, 721)


def _tables():
    yy, aa = np.meshgrid(_TY, _TA, indexing="ij")
    p = pm.section_point(aa, yy, with_ears=True)      # ears in the metric: no slivers on them
    seg = np.linalg.norm(np.diff(p, axis=1), axis=-1)
    s = np.concatenate([np.zeros((len(_TY), 1)), np.cumsum(seg, axis=1)], axis=1)
    length = s[:, -1]
    frac = s / np.maximum(length[:, None], 1e-9)
    frac[length < 1e-6] = _TA / np.pi
    # front midline profile arc length (t) from the neck cut up to the vertex
    prof = p[:, 0, :]
    t = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(prof, axis=0), axis=1))])
    fgrid = np.linspace(0.0, 1.0, 721)
    inv = np.empty((len(_TY), len(fgrid)))
    for i in range(len(_TY)):
        f = np.maximum.accumulate(frac[i])
        f = f + np.arange(len(f)) * 1e-12
        inv[i] = np.interp(fgrid, f, _TA)
    # vertical chart coordinate: arc length up every column (fixed alpha), scaled so that every
    # column reaches T_CAP at Y_CAP; this keeps the steep parts (under the jaw) unsquashed
    # (columns without the ears: a column through an ear would be longer than its neighbours
    # and, scaled to the common top, shear the chart below the ear)
    q = pm.section_point(aa, yy, with_ears=False)
    col = np.concatenate([np.zeros((1, len(_TA))),
                          np.cumsum(np.linalg.norm(np.diff(q, axis=0), axis=-1), axis=0)], axis=0)
    return frac, length, t, fgrid, inv, col


_FRAC, _LEN, _T, _FG, _INV, _COL = _tables()
L_REF = float(np.interp(0.0, _TY, _LEN))
_frac_i = RegularGridInterpolator((_TY, _TA), _FRAC, bounds_error=False, fill_value=None)
_inv_i = RegularGridInterpolator((_TY, _FG), _INV, bounds_error=False, fill_value=None)
T_TOP = float(_T[-1])
T_CAP = float(np.interp(Y_CAP, _TY, _T))
_COL = _COL / np.array([np.interp(Y_CAP, _TY, _COL[:, j]) for j in range(len(_TA))])[None] * T_CAP
_col_i = RegularGridInterpolator((_TY, _TA), _COL, bounds_error=False, fill_value=None)
_TG = np.linspace(0.0, T_CAP, 1201)
_YCOL = np.stack([np.interp(_TG, _COL[:, j], _TY) for j in range(len(_TA))])
_ycol_i = RegularGridInterpolator((_TA, _TG), _YCOL, bounds_error=False, fill_value=None)


def t_of_y(y):
    return np.interp(y, _TY, _T)


def y_of_t(t):
    return np.interp(t, _T, _TY)


def chart_of(alpha, y):
    """Cylinder-chart coordinates (sigma, t) of section parameters (alpha, y)."""
    alpha = np.clip(np.abs(alpha), 0.0, np.pi)
    y = np.clip(y, pm.Y_NECK, pm.Y_TOP)
    q = np.stack([y, alpha], -1)
    f = np.clip(_frac_i(q), 0.0, 1.0)
    return np.stack([f * L_REF, _col_i(q)], -1)


def params_of_chart(sigma, t, iters=6):
    """Inverse of :func:`chart_of`: section parameters (alpha, y) of cylinder-chart points."""
    sigma = np.asarray(sigma, float)
    t = np.clip(np.asarray(t, float), 0.0, T_CAP)
    y = y_of_t(t)
    for _ in range(iters):
        a = alpha_of(sigma, y)
        y = np.clip(_ycol_i(np.stack([a, t], -1)), pm.Y_NECK, Y_CAP)
    return alpha_of(sigma, y), y


def alpha_of(sigma, y):
    f = np.clip(np.asarray(sigma) / L_REF, 0.0, 1.0)
    return np.clip(_inv_i(np.stack([np.clip(y, pm.Y_NECK, pm.Y_TOP), f], -1)), 0.0, np.pi)


def cap_chart(alpha, y):
    """Cap chart (half disk around the vertex): X = -rho sin(beta), Y = rho cos(beta)."""
    f = chart_of(alpha, y)[..., 0] / L_REF
    beta = np.pi * f
    rho = T_TOP - t_of_y(y)
    return np.stack([-rho * np.sin(beta), rho * np.cos(beta)], -1)


# ----------------------------------------------------------------------------- density
def spacing(p):
    """Target edge length (mm) at 3D points ``p``: fine where the face articulates."""
    x, y, z = p[..., 0], p[..., 1], p[..., 2]
    ax = np.abs(x)
    front = pm._smooth((z + 45.0) / 35.0) * pm._smooth((y + 130.0) / 15.0) * pm._smooth((90.0 - y) / 25.0)
    h = 12.0 - 6.0 * front
    nose = np.exp(-((x / 13.0) ** 2 + ((y + 30.0) / 20.0) ** 2))
    h = h * (1.0 - nose) + 3.6 * nose
    nostril = np.exp(-(((ax - pm.NOSTRIL[0]) / 5.0) ** 2 + ((y - pm.NOSTRIL[1]) / 3.5) ** 2))
    h = h * (1.0 - nostril) + 2.2 * nostril
    chin = np.exp(-((x / 45.0) ** 2 + ((y + 118.0) / 16.0) ** 2)) * pm._smooth((z + 50.0) / 20.0)
    h = h * (1.0 - chin) + 5.0 * chin
    # under the jaw the skin turns sharply from face to neck: keep triangles short there
    alpha = np.arctan2(ax, z - pm.axis_z(y))
    yj = pm._interp(alpha, pm._JAW_A, pm._JAW_Y)
    wj = pm._interp(alpha, pm._JAW_A, pm._JAW_W)
    jaw = np.exp(-(((y - (yj - 0.5 * wj)) / (0.8 * wj)) ** 2)) * pm._smooth((np.radians(100.0) - alpha) / 0.3)
    h = np.minimum(h, h * (1.0 - jaw) + 4.2 * jaw)
    # the neck bends into the jaw: medium triangles all round it (long chords would cut through)
    neck = pm._smooth((-95.0 - y) / 15.0)
    h = np.minimum(h, h * (1.0 - neck) + 8.0 * neck)
    lips = np.exp(-((x / 34.0) ** 2 + ((y + 70.0) / 22.0) ** 2))
    h = h * (1.0 - lips) + 4.4 * lips
    ear = np.exp(-((((alpha - pm.EAR_ALPHA) * 80.0 / 24.0) ** 2 + ((y - pm.EAR_Y) / 38.0) ** 2) ** 2))
    h = h * (1.0 - ear) + 3.2 * ear
    return h
