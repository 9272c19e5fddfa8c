"""Topology of the parametric head: charts, feature rings, triangulation, UVs, masks.

Construction (one half, x <= 0, then mirrored about x = 0):

* a **cylinder chart** ``(sigma, t)``: ``sigma`` is the normalised arc length of the
  horizontal section from the front midline (0) to the back midline (``L_REF``), ``t`` the arc
  length of the front midline profile from the neck cut; it covers the head from the neck cut
  up to ``Y_CAP``;
* a **cap chart**, a half disk around the vertex of the head, for everything above ``Y_CAP``;
* **rings**: concentric edge loops around the eye opening (9 rings; the two inner ones are the
  lid rims rolling onto the eyeball) and around the mouth slit (10 rings; the three inner ones
  roll into the mouth, the upper and lower rows are separate vertices that meet only at the
  corners). Their 3D positions come from the ring design; their chart positions are blended
  between the hole and the outermost ring so the chart triangulation is well shaped;
* the rest is sampled with a deterministic Poisson-disk pass whose spacing is measured on the
  3D surface (dense on the face, nose and ears, coarse on the scalp and neck);
* the charts are Delaunay-triangulated (scipy), triangles inside the holes removed.

The skin is the graph of a star-shaped function in every horizontal plane (sections) plus
frontal height offsets on the face, so it does not fold; ``tests/test_prototype_geometry.py``
checks it with a triangle-triangle intersection test anyway.
"""

from __future__ import annotations

import numpy as np
import scipy.sparse as sp
from scipy.spatial import Delaunay

from headfit.triangles import face_normals

from prototype import parametric as pm
from prototype.eyeball import EYE_RADIUS
from prototype.parametric_charts import (L_REF, T_CAP, T_TOP, Y_CAP, alpha_of, chart_of, params_of_chart,
                                         spacing, t_of_y, y_of_t)

# ----------------------------------------------------------------------------- eye rings
EYE_Q = np.array([0.0, 0.7, 1.6, 2.8, 4.3, 6.1, 8.3, 11.0, 14.0])
EYE_R = np.array([12.35, 12.95, 13.6, 13.95, 14.1, 14.1, 14.1, 14.1, 14.1])
EYE_M = np.array([2.0, 2.4, 2.9, 3.1, 3.2, 3.2, 3.2, 3.2, 3.2])
EYE_W = np.array([1.0, 1.0, 1.0, 1.0, 0.85, 0.6, 0.35, 0.15, 0.0])
EYE_HALF = 14                       # segments per lid (upper and lower) on every ring
EYE_INTERIOR = 2                    # rings 0, 1 are the lid rims (interior)
EYE_UPPER_LID = 6                   # rings 0..5 form the eyelids
EYE_LOWER_LID = 5


def _eye_frame():
    en, ex = np.array(pm.EN), np.array(pm.EX)
    xi = (ex - en) / np.linalg.norm(ex - en)
    eta = np.array([-xi[1], xi[0]])
    if eta[1] < 0:
        eta = -eta
    return 0.5 * (en + ex), xi, eta, 0.5 * np.linalg.norm(ex - en)


def _eye_ring_curve(k, n=801):
    """Dense closed curve of eye ring k in the local frame: (xi, eta), upper then lower."""
    _, _, _, a0 = _eye_frame()
    q = EYE_Q[k]
    p = 1.0 - 0.5 * min(1.0, q / 7.0)
    u = np.linspace(1.0, -1.0, n)                        # lateral -> medial
    scale = a0 + q * np.where(u > 0, 1.0, 0.55)
    xi = u * scale
    base = np.clip(1.0 - u * u, 0.0, None) ** p
    up = (5.2 + q) * base * (1.0 - 0.18 * u)
    lo = (4.6 + 0.9 * q) * base * (1.0 + 0.15 * u)
    upper = np.stack([xi, up], 1)
    lower = np.stack([xi[::-1], -lo[::-1]], 1)
    return upper, lower


def _resample(curve, m):
    d = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(curve, axis=0), axis=1))])
    s = np.linspace(0.0, d[-1], m + 1)
    return np.stack([np.interp(s, d, curve[:, 0]), np.interp(s, d, curve[:, 1])], 1)


def _polar_sample(curve, angles):
    ang = np.arctan2(curve[:, 1], curve[:, 0])
    rad = np.hypot(curve[:, 0], curve[:, 1])
    order = np.argsort(ang)
    ang, rad = ang[order], rad[order]
    ang = np.concatenate([ang - 2 * np.pi, ang, ang + 2 * np.pi])
    rad = np.concatenate([rad, rad, rad])
    r = np.interp(angles, ang, rad)
    return np.stack([r * np.cos(angles), r * np.sin(angles)], 1)


def eye_lid_z(x, y, k):
    """Depth of eye ring k at frontal (x, y): lid shell around the eyeball blended to the face."""
    ex, ey = pm.EYE_CENTRE
    rho = np.hypot(x - ex, y - ey)
    shell = pm.EYE_Z + np.sqrt(np.maximum(EYE_R[k] ** 2 - rho**2, 0.0) + EYE_M[k] ** 2)
    shell = shell + 0.15 * (abs(ex) - np.abs(x))
    face = pm.frontal_surface_z(x, y)
    z = EYE_W[k] * shell + (1.0 - EYE_W[k]) * face
    ball = pm.EYE_Z + np.sqrt(np.maximum(EYE_RADIUS**2 - rho**2, 0.0)) + 0.45
    return np.where(rho < EYE_RADIUS, np.maximum(z, ball), z)


def _blend_rings(C2, P3):
    """Chart positions of the inner rings: evenly blended between the hole and the outer ring
    (well-shaped chart triangles whatever the 3D spacing); the outer ring is an ordinary
    surface point of the chart, so it matches the sampled skin around it."""
    nk = len(C2)
    for k in range(1, nk - 1):
        lam = k / (nk - 1)
        C2[k] = (1 - lam) * C2[0] + lam * C2[-1]
    a, y = params_of_chart(C2[-1][:, 0], C2[-1][:, 1])
    P3[-1] = pm.surface_point(a, y)


def eye_rings():
    """Right-eye ring vertices: dict with 3D points, chart points, ring index, branch."""
    c, xi, eta, _ = _eye_frame()
    up0, lo0 = _eye_ring_curve(0)
    pts0 = np.concatenate([_resample(up0, EYE_HALF), _resample(lo0, EYE_HALF)[1:-1]])
    angles = np.arctan2(pts0[:, 1], pts0[:, 0])
    branch = np.concatenate([np.ones(EYE_HALF + 1), -np.ones(EYE_HALF - 1)])
    branch[0] = branch[EYE_HALF] = 0                     # the corners belong to both lids
    nk = len(EYE_Q)
    P3, C2, K, B, J = [], [], [], [], []
    for k in range(nk):
        up, lo = _eye_ring_curve(k)
        loc = pts0 if k == 0 else _polar_sample(np.concatenate([up, lo]), angles)
        if k == 0:
            loc = pts0
        xy = c + loc[:, :1] * xi + loc[:, 1:] * eta
        z = eye_lid_z(xy[:, 0], xy[:, 1], k)
        P3.append(np.column_stack([xy, z]))
        a = pm.alpha_for_x(xy[:, 0], xy[:, 1])
        C2.append(chart_of(a, xy[:, 1]))
        K.append(np.full(len(loc), k))
        B.append(branch)
        J.append(np.arange(len(loc)))
    _blend_rings(C2, P3)
    return dict(p3=np.concatenate(P3), c2=np.concatenate(C2), ring=np.concatenate(K),
                branch=np.concatenate(B), j=np.concatenate(J), hole=C2[0], outer=C2[-1])


# ----------------------------------------------------------------------------- mouth rings
MOUTH_X = np.array([25.0, 25.3, 25.65, 26.0, 26.6, 27.3, 28.1, 29.5, 31.5, 34.0])
MOUTH_INNER_Q = np.array([0.3, 0.6, 1.0])
MOUTH_LIP_F = np.array([0.18, 0.45, 0.75, 1.0])
MOUTH_OUT_UP = np.array([2.2, 5.0, 8.0])
MOUTH_OUT_LO = np.array([2.5, 6.0, 10.0])
MOUTH_ROLL = np.array([7.0, 4.2, 1.6])
MOUTH_HALF_N = 11                    # segments from a corner to the midline
MOUTH_INTERIOR = 3                   # rings 0, 1, 2 roll into the mouth (interior)
MOUTH_VERMILION = 6                  # ring 6 is the vermilion border
MOUTH_LIP_RINGS = 8                  # rings 0..7 are masked as lips
CHART_SLIT = 2.6                     # half-height of the slit in the chart (topology only)


def mouth_q(k, u, upper):
    """Height of mouth ring k above (upper) or below the slit at u = x / X_k."""
    u = np.abs(u)
    if k < 3:
        return MOUTH_INNER_Q[k] * np.clip(1 - u * u, 0, None) ** 0.6
    if k < 7:
        b = pm.vermilion_upper(u) if upper else pm.vermilion_lower(u)
        return MOUTH_LIP_F[k - 3] * b
    extra = (MOUTH_OUT_UP if upper else MOUTH_OUT_LO)[k - 7]
    h0 = (pm.vermilion_upper(0.0) if upper else pm.vermilion_lower(0.0)) + extra
    return h0 * np.clip(1 - u * u, 0, None) ** 0.5


def mouth_point(k, u, upper):
    """3D point of mouth ring k at u in [-1, 1] on the upper or lower branch."""
    u = np.asarray(u, float)
    x = u * MOUTH_X[k]
    q = mouth_q(k, u, upper)
    y = pm.mouth_line(x) + (q if upper else -q)
    z = pm.frontal_surface_z(x, y)
    if k < 3:
        z = z - MOUTH_ROLL[k] * (0.25 + 0.75 * np.clip(1 - u * u, 0, None) ** 0.4)
    x = np.where(np.abs(u) < 1e-12, 0.0, x)
    return np.column_stack([x, y, z])


def mouth_rings():
    """Right half of the mouth rings (corner to midline), upper and lower branches."""
    uu = -1.0 + np.arange(MOUTH_HALF_N + 1) / MOUTH_HALF_N
    uu[-1] = 0.0
    nk = len(MOUTH_X)
    P3, C2, K, B, U = [], [], [], [], []
    for k in range(nk):
        pu = mouth_point(k, uu, True)
        pl = mouth_point(k, uu[1:], False)
        p = np.concatenate([pu, pl])
        br = np.concatenate([np.ones(len(uu)), -np.ones(len(uu) - 1)])
        br[0] = 0
        P3.append(p)
        a = pm.alpha_for_x(p[:, 0], p[:, 1])
        C2.append(chart_of(a, p[:, 1]))
        K.append(np.full(len(p), k))
        B.append(br)
        U.append(np.concatenate([uu, uu[1:]]))
    # the slit as the chart sees it: a lens CHART_SLIT high, so the rows triangulate well
    uall = U[0]
    lens = C2[0].copy()
    ys = pm.mouth_line(uall * MOUTH_X[0])
    lens[:, 1] = chart_of(pm.alpha_for_x(uall * MOUTH_X[0], ys), ys)[:, 1] + B[0] * CHART_SLIT * np.clip(1 - uall**2, 0, None) ** 0.35
    C2[0] = lens
    _blend_rings(C2, P3)
    P3[-1][np.abs(U[-1]) < 1e-12, 0] = 0.0
    return dict(p3=np.concatenate(P3), c2=np.concatenate(C2), ring=np.concatenate(K),
                branch=np.concatenate(B), u=np.concatenate(U), hole=C2[0], outer=C2[-1])


# ----------------------------------------------------------------------------- sampling
def _points_in_polygon(pts, poly):
    """Even-odd test of (N, 2) points against a closed polygon (M, 2)."""
    x, y = pts[:, 0][:, None], pts[:, 1][:, None]
    x0, y0 = poly[:, 0][None], poly[:, 1][None]
    x1, y1 = np.roll(poly[:, 0], -1)[None], np.roll(poly[:, 1], -1)[None]
    cond = (y0 > y) != (y1 > y)
    xint = x0 + (y - y0) * (x1 - x0) / np.where(y1 == y0, 1e-30, y1 - y0)
    return (np.sum(cond & (x < xint), axis=1) % 2) == 1


def _half_polygon(ring_c2):
    """Closed chart polygon of a half mouth ring (corner -> upper midline, lower midline ->
    corner), closed a little beyond the midline so points on sigma = 0 test inside."""
    up = ring_c2[: MOUTH_HALF_N + 1]
    lo = ring_c2[MOUTH_HALF_N + 1:]
    return np.concatenate([up, [[-1.0, up[-1, 1]], [-1.0, lo[-1, 1]]], lo[::-1]])


def _poisson(cand3, cand_h, fixed3, fixed_h, cell=6.0):
    """Deterministic greedy Poisson-disk acceptance in 3D (fine spacing first)."""
    grid: dict = {}
    pts = []
    hs = []

    def add(p, h):
        key = tuple(np.floor(p / cell).astype(int))
        grid.setdefault(key, []).append(len(pts))
        pts.append(p)
        hs.append(h)

    for p, h in zip(fixed3, fixed_h):
        add(p, h)
    order = np.lexsort((np.arange(len(cand_h)), np.round(cand_h, 3)))
    accepted = []
    reach = 2
    for i in order:
        p = cand3[i]
        h = cand_h[i]
        key = np.floor(p / cell).astype(int)
        ok = True
        for dx in range(-reach, reach + 1):
            for dy in range(-reach, reach + 1):
                for dz in range(-reach, reach + 1):
                    lst = grid.get((key[0] + dx, key[1] + dy, key[2] + dz))
                    if not lst:
                        continue
                    for j in lst:
                        r = 0.88 * min(h, hs[j]) if j >= len(fixed3) else 0.88 * h
                        d = pts[j] - p
                        if d @ d < r * r:
                            ok = False
                            break
                    if not ok:
                        break
                if not ok:
                    break
            if not ok:
                break
        if ok:
            add(p, h)
            accepted.append(i)
    return np.array(accepted, int)


def _curve_samples(points, hfun):
    """Resample a dense 3D polyline at the local target spacing; keeps both ends."""
    d = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(points, axis=0), axis=1))])
    h = hfun(points)
    # integrate 1/h to place samples uniformly in "spacing units"
    g = np.concatenate([[0.0], np.cumsum(np.diff(d) / (0.5 * (h[1:] + h[:-1])))])
    n = max(1, int(round(g[-1])))
    s = np.linspace(0.0, g[-1], n + 1)
    return np.interp(s, g, np.arange(len(points)))


def build_half():
    """Vertices, faces of the right half (x <= 0) and per-vertex bookkeeping."""
    eye = eye_rings()
    mouth = mouth_rings()
    groups = _structural_groups(mouth)
    cand, cand3, capc, cap3, acc_cyl, acc_cap, rho_cap = _poisson_candidates(eye, mouth, groups)
    V, kind, offs, cyl_grid, cap_grid = _assemble_vertices(eye, mouth, groups, cand3, cap3, acc_cyl, acc_cap)
    n_eye, n_mouth = len(eye["p3"]), len(mouth["p3"])
    F1, c2, cyl_idx = _triangulate_cylinder(V, eye, mouth, groups, offs, cand, acc_cyl, cyl_grid)
    F2, cc, cap_idx = _triangulate_cap(V, groups, offs, capc, acc_cap, cap_grid, rho_cap)
    # chart position of every vertex as (fraction of the half section, distance from the vertex)
    cf = np.zeros(len(V))
    crho = np.zeros(len(V))
    cf[cyl_idx] = c2[:, 0] / L_REF
    crho[cyl_idx] = T_TOP - c2[:, 1]
    cf[cap_idx] = np.arctan2(np.abs(cc[:, 0]), cc[:, 1]) / np.pi   # abs: no -0.0 on the seam
    crho[cap_idx] = np.hypot(cc[:, 0], cc[:, 1])
    cf[offs["apex"]] = 0.0
    info = dict(eye=eye, mouth=mouth, n_eye=n_eye, n_mouth=n_mouth, offs=offs,
                kind=np.concatenate(kind), chart_f=np.clip(cf, 0, 1), chart_rho=crho)
    F1 = _orient_out(V, F1)
    F2 = _orient_out(V, F2)
    return V, np.concatenate([F1, F2]), info


def _structural_groups(mouth) -> dict:
    """Parameters (alpha, y) of the structural points, by group: the boundary rows (``top`` at
    the cap's edge, ``bottom`` at the neck), the midline columns (``front``, ``back``; the
    mouth rings own the front midline between their outer upper and lower points), the cap's
    midline columns (``capf``, ``capb``) and its ``apex``, shared with the mirror and the cap."""
    # -- boundary rows and midline columns (shared with the mirror / the cap)
    dense = np.linspace(0.0, np.pi, 2001)
    top_a_idx = _curve_samples(pm.surface_point(dense, np.full_like(dense, Y_CAP)), spacing)
    top_a = np.interp(top_a_idx, np.arange(len(dense)), dense)
    top_a[0], top_a[-1] = 0.0, np.pi
    bot_a_idx = _curve_samples(pm.surface_point(dense, np.full_like(dense, pm.Y_NECK)), spacing)
    bot_a = np.interp(bot_a_idx, np.arange(len(dense)), dense)
    bot_a[0], bot_a[-1] = 0.0, np.pi
    ys = np.linspace(pm.Y_NECK, Y_CAP, 3001)
    front_idx = _curve_samples(pm.surface_point(np.zeros_like(ys), ys), spacing)
    front_y = np.interp(front_idx, np.arange(len(ys)), ys)[1:-1]
    # the mouth rings own the midline between their outer upper and lower points
    mo_mid = mouth["p3"][(mouth["u"] == 0) & (mouth["ring"] == len(MOUTH_X) - 1), 1]
    lo_m, hi_m = mo_mid.min(), mo_mid.max()
    gap = 0.6 * spacing(pm.surface_point(np.zeros(1), np.array([hi_m])))[0]
    front_y = front_y[(front_y < lo_m - gap) | (front_y > hi_m + gap)]
    back_idx = _curve_samples(pm.surface_point(np.full_like(ys, np.pi), ys), spacing)
    back_y = np.interp(back_idx, np.arange(len(ys)), ys)[1:-1]
    yc = np.linspace(Y_CAP, pm.Y_TOP, 801)
    capf_idx = _curve_samples(pm.surface_point(np.zeros_like(yc), yc), spacing)
    capf_y = np.interp(capf_idx, np.arange(len(yc)), yc)[1:-1]
    capb_idx = _curve_samples(pm.surface_point(np.full_like(yc, np.pi), yc), spacing)
    capb_y = np.interp(capb_idx, np.arange(len(yc)), yc)[1:-1]

    groups = {}
    groups["top"] = (top_a, np.full_like(top_a, Y_CAP))
    groups["bottom"] = (bot_a, np.full_like(bot_a, pm.Y_NECK))
    groups["front"] = (np.zeros_like(front_y), front_y)
    groups["back"] = (np.full_like(back_y, np.pi), back_y)
    groups["capf"] = (np.zeros_like(capf_y), capf_y)
    groups["capb"] = (np.full_like(capb_y, np.pi), capb_y)
    groups["apex"] = (np.zeros(1), np.array([pm.Y_TOP]))
    return groups


def _poisson_candidates(eye, mouth, groups):
    """Poisson-disk samples on both charts (the cylinder's, outside the eye and mouth rings,
    and the cap's): ``(cylinder chart candidates, their 3D points, cap chart candidates, their
    3D points, accepted cylinder candidates, accepted cap candidates, the cap chart's radius)``."""
    rng = np.random.default_rng(20240607)
    step = 1.7
    sg, tg = np.meshgrid(np.arange(step, L_REF - step * 0.5, step),
                         np.arange(step, T_CAP - step * 0.5, step), indexing="ij")
    cand = np.column_stack([sg.ravel(), tg.ravel()]) + rng.uniform(-0.35, 0.35, (sg.size, 2)) * step
    cand = cand[(cand[:, 0] > 0.8) & (cand[:, 0] < L_REF - 0.8) & (cand[:, 1] > 0.8) & (cand[:, 1] < T_CAP - 0.8)]
    excl = _points_in_polygon(cand, eye["outer"])
    excl |= _points_in_polygon(cand, _half_polygon(mouth["outer"]))
    cand = cand[~excl]
    ca, cy = params_of_chart(cand[:, 0], cand[:, 1])
    cand3 = pm.surface_point(ca, cy)
    rho_cap = T_TOP - T_CAP
    xg, yg = np.meshgrid(np.arange(-rho_cap + step, 0.0, step), np.arange(-rho_cap, rho_cap, step), indexing="ij")
    capc = np.column_stack([xg.ravel(), yg.ravel()]) + rng.uniform(-0.35, 0.35, (xg.size, 2)) * step
    rr = np.hypot(capc[:, 0], capc[:, 1])
    capc = capc[(rr < rho_cap - 0.8) & (capc[:, 0] < -0.8)]
    rr = np.hypot(capc[:, 0], capc[:, 1])
    beta = np.arctan2(-capc[:, 0], capc[:, 1])
    cap_y = y_of_t(T_TOP - rr)
    cap_a = alpha_of(beta / np.pi * L_REF, cap_y)
    cap3 = pm.surface_point(cap_a, cap_y)

    fixed_p = [eye["p3"], mouth["p3"]] + [pm.surface_point(*groups[g]) for g in groups]
    fixed_p = np.concatenate(fixed_p)
    fixed_h = spacing(fixed_p)
    all_c3 = np.concatenate([cand3, cap3])
    all_h = spacing(all_c3)
    acc = _poisson(all_c3, all_h, fixed_p, fixed_h)
    acc_cyl = acc[acc < len(cand3)]
    acc_cap = acc[acc >= len(cand3)] - len(cand3)
    return cand, cand3, capc, cap3, acc_cyl, acc_cap, rho_cap


def _assemble_vertices(eye, mouth, groups, cand3, cap3, acc_cyl, acc_cap):
    """The vertex list [eye rings, mouth rings, groups..., cylinder grid, cap grid], each
    vertex's kind (1 … 5 in that order), each group's vertex numbers and the two grids'."""
    verts = [eye["p3"], mouth["p3"]]
    kind = [np.full(len(eye["p3"]), 1), np.full(len(mouth["p3"]), 2)]
    for g in groups:
        a, y = groups[g]
        verts.append(pm.surface_point(a, y))
        kind.append(np.full(len(a), 3))
    verts.append(cand3[acc_cyl])
    kind.append(np.full(len(acc_cyl), 4))
    verts.append(cap3[acc_cap])
    kind.append(np.full(len(acc_cap), 5))
    V = np.concatenate(verts)
    n_eye, n_mouth = len(eye["p3"]), len(mouth["p3"])
    offs = {}
    o = n_eye + n_mouth
    for g in groups:
        offs[g] = np.arange(o, o + len(groups[g][0]))
        o += len(groups[g][0])
    cyl_grid = np.arange(o, o + len(acc_cyl))
    o += len(acc_cyl)
    cap_grid = np.arange(o, o + len(acc_cap))
    return V, kind, offs, cyl_grid, cap_grid


def _triangulate_cylinder(V, eye, mouth, groups, offs, cand, acc_cyl, cyl_grid):
    """Triangles of the cylinder chart (the face and the sides up to the cap): Delaunay
    outside the rings, strips across them; the grid vertices are relaxed on the chart and
    moved in ``V``. Returns the triangles, the chart coordinates and their vertex numbers."""
    n_eye, n_mouth = len(eye["p3"]), len(mouth["p3"])
    # chart coordinates for the cylinder triangulation
    cyl_idx = np.concatenate([np.arange(n_eye + n_mouth), offs["top"], offs["bottom"], offs["front"],
                              offs["back"], cyl_grid])
    c2 = np.concatenate([eye["c2"], mouth["c2"],
                         chart_of(*groups["top"]), chart_of(*groups["bottom"]),
                         chart_of(*groups["front"]), chart_of(*groups["back"]),
                         cand[acc_cyl]])
    c2[len(eye["c2"]) + len(mouth["c2"]):][:, 0] = np.clip(
        c2[len(eye["c2"]) + len(mouth["c2"]):][:, 0], 0, L_REF)
    nf = len(eye["c2"]) + len(mouth["c2"])
    # exact boundary coordinates (collinear hull edges)
    seg = nf
    c2[seg:seg + len(offs["top"]), 1] = T_CAP
    seg += len(offs["top"])
    c2[seg:seg + len(offs["bottom"]), 1] = 0.0
    seg += len(offs["bottom"])
    c2[seg:seg + len(offs["front"]), 0] = 0.0
    seg += len(offs["front"])
    c2[seg:seg + len(offs["back"]), 0] = L_REF
    # Delaunay outside the ring zones; the rings are stitched as strips so every ring is a
    # closed edge loop (eyes) or an edge chain from midline to midline (mouth halves)
    n_rings = n_eye + n_mouth
    inner = np.zeros(len(c2), bool)
    inner[:n_eye] = eye["ring"] < len(EYE_Q) - 1
    inner[n_eye:n_rings] = mouth["ring"] < len(MOUTH_X) - 1
    keep = np.flatnonzero(~inner)
    Fd = keep[_delaunay(c2[keep])]
    cen = c2[Fd].mean(axis=1)
    bad = _points_in_polygon(cen, eye["outer"])
    bad |= _points_in_polygon(cen, _half_polygon(mouth["outer"]))
    Fd = Fd[~bad]
    strips = []
    m_eye = 2 * EYE_HALF
    for k in range(len(EYE_Q) - 1):
        a = np.arange(k * m_eye, (k + 1) * m_eye)
        strips.append(_strip(V, a, a + m_eye, closed=True))
    m_mo = 2 * MOUTH_HALF_N + 1
    local = np.concatenate([MOUTH_HALF_N + 1 + np.arange(MOUTH_HALF_N)[::-1], np.arange(MOUTH_HALF_N + 1)])
    for k in range(len(MOUTH_X) - 1):
        a = n_eye + k * m_mo + local
        strips.append(_strip(V, a, a + m_mo, closed=False))
    Fs = np.concatenate(strips)
    Fs = _orient_chart(c2, Fs)
    Floc = np.concatenate([Fd, Fs])
    movable = np.arange(len(c2) - len(acc_cyl), len(c2))
    c2 = _relax_chart(c2, Floc, movable)
    ca, cy = params_of_chart(c2[movable, 0], c2[movable, 1])
    V[cyl_grid] = pm.surface_point(ca, cy)
    F1 = cyl_idx[Floc]
    return F1, c2, cyl_idx


def _triangulate_cap(V, groups, offs, capc, acc_cap, cap_grid, rho_cap):
    """Triangles of the cap chart (a disc around the apex); the grid vertices are relaxed on
    the chart and moved in ``V``. Returns the triangles, the chart coordinates and their
    vertex numbers."""
    capf_y = groups["capf"][1]
    capb_y = groups["capb"][1]
    # cap triangulation
    cap_idx = np.concatenate([offs["top"], offs["capf"], offs["capb"], offs["apex"], cap_grid])
    a_top, _ = groups["top"]
    cc = np.concatenate([
        np.column_stack([-rho_cap * np.sin(np.pi * chart_of(a_top, np.full_like(a_top, Y_CAP))[:, 0] / L_REF),
                         rho_cap * np.cos(np.pi * chart_of(a_top, np.full_like(a_top, Y_CAP))[:, 0] / L_REF)]),
        np.column_stack([np.zeros_like(capf_y), T_TOP - t_of_y(capf_y)]),
        np.column_stack([np.zeros_like(capb_y), -(T_TOP - t_of_y(capb_y))]),
        np.zeros((1, 2)),
        capc[acc_cap],
    ])
    Fc = _delaunay(cc)
    movable = np.arange(len(cc) - len(acc_cap), len(cc))
    cc = _relax_chart(cc, Fc, movable)
    rr = np.hypot(cc[movable, 0], cc[movable, 1])
    beta = np.arctan2(np.abs(cc[movable, 0]), cc[movable, 1])
    cap_y = y_of_t(T_TOP - rr)
    V[cap_grid] = pm.surface_point(alpha_of(beta / np.pi * L_REF, cap_y), cap_y)
    F2 = cap_idx[Fc]
    return F2, cc, cap_idx


def _relax_chart(c2, F, movable, iters=3, step=0.5):
    """A few damped Laplacian steps of the sampled (non-structural) vertices in the chart: evens
    out the Poisson scatter so shading is less noisy. Steps that would turn a triangle over are
    undone for the vertices of that triangle."""
    n = len(c2)
    e = np.concatenate([F[:, [0, 1]], F[:, [1, 2]], F[:, [2, 0]]])
    A = sp.coo_matrix((np.ones(len(e)), (e[:, 0], e[:, 1])), shape=(n, n)).tocsr()
    A = ((A + A.T) > 0).astype(float)
    deg = np.asarray(A.sum(axis=1)).ravel()
    mov = np.zeros(n, bool)
    mov[movable] = True
    ref = _signed_area(c2, F)
    c = c2.copy()
    for _ in range(iters):
        mean = (A @ c) / np.maximum(deg, 1)[:, None]
        new = c.copy()
        new[mov] = c[mov] + step * (mean[mov] - c[mov])
        for _ in range(8):
            area = _signed_area(new, F)
            bad = (area * np.sign(ref) <= 0.05 * np.abs(ref))
            if not bad.any():
                break
            vb = np.unique(F[bad])
            new[vb] = c[vb]
        c = new
    return c


def _delaunay(c2):
    tri = Delaunay(c2, qhull_options="Qbb Qc Qz Q12")
    F = tri.simplices
    a = c2[F]
    area = 0.5 * ((a[:, 1, 0] - a[:, 0, 0]) * (a[:, 2, 1] - a[:, 0, 1])
                  - (a[:, 1, 1] - a[:, 0, 1]) * (a[:, 2, 0] - a[:, 0, 0]))
    F = np.where((area < 0)[:, None], F[:, ::-1], F)
    return F[np.abs(area) > 1e-9]


def _strip(V, a, b, closed):
    """Triangles between two vertex chains of equal length (inner ``a``, outer ``b``)."""
    n = len(a)
    segs = range(n) if closed else range(n - 1)
    out = []
    for i in segs:
        i2 = (i + 1) % n
        if np.linalg.norm(V[a[i]] - V[b[i2]]) < np.linalg.norm(V[a[i2]] - V[b[i]]):
            out += [[a[i], a[i2], b[i2]], [a[i], b[i2], b[i]]]
        else:
            out += [[a[i], a[i2], b[i]], [a[i2], b[i2], b[i]]]
    return np.array(out, np.int64)


def _orient_chart(c2, F):
    """Make triangles counter-clockwise in the chart, like the Delaunay ones."""
    a = c2[F]
    area = ((a[:, 1, 0] - a[:, 0, 0]) * (a[:, 2, 1] - a[:, 0, 1])
            - (a[:, 1, 1] - a[:, 0, 1]) * (a[:, 2, 0] - a[:, 0, 0]))
    return np.where((area < 0)[:, None], F[:, ::-1], F)


def _orient_out(V, F):
    n = face_normals(V, F)
    c = V[F].mean(axis=1)
    ref = c - np.array([0.0, c[:, 1].mean() * 0 + 0.0, -80.0])
    ref[:, 1] = c[:, 1] - np.clip(c[:, 1], -120.0, 40.0)
    if np.sum(np.einsum("ij,ij->i", n, ref)) < 0:
        F = F[:, ::-1]
    return F


def _signed_area(p, F):
    a = p[F]
    return ((a[:, 1, 0] - a[:, 0, 0]) * (a[:, 2, 1] - a[:, 0, 1])
            - (a[:, 1, 1] - a[:, 0, 1]) * (a[:, 2, 0] - a[:, 0, 0]))


def fix_uv_flips(F, uv, max_rounds=20):
    """Flip the edges of the few chart slivers that the (nonlinear) atlas map turns over.

    The atlas is a smooth orientation-preserving map of the charts, so only near-degenerate chart
    triangles can flip; an edge flip with a neighbour whose quad is convex in UV fixes them.
    """
    F = F.copy()
    ref = np.sign(np.median(_signed_area(uv, F)))
    for _ in range(max_rounds):
        area = _signed_area(uv, F) * ref
        bad = np.flatnonzero(area <= 0)
        if len(bad) == 0:
            return F
        edge_face = {}
        for t, f in enumerate(F):
            for i in range(3):
                edge_face.setdefault((f[i], f[(i + 1) % 3]), t)
        for t in bad:
            f = F[t]
            done = False
            for i in range(3):
                a, b, c = f[i], f[(i + 1) % 3], f[(i + 2) % 3]
                u = edge_face.get((b, a))
                if u is None or u == t:
                    continue
                g = F[u]
                d = [v for v in g if v != a and v != b][0]
                n1 = np.array([[c, a, d], [d, b, c]])
                if (_signed_area(uv, n1) * ref > 0).all():
                    F[t], F[u] = n1[0], n1[1]
                    done = True
                    break
            if done:
                break
    return F


def mirror(V, F):
    """Mirror the right half about x = 0; vertices with x == 0 are shared (the seam)."""
    mid = V[:, 0] == 0.0
    n = len(V)
    other = np.flatnonzero(~mid)
    idx = np.arange(n)
    idx[other] = n + np.arange(len(other))
    W = V[other].copy()
    W[:, 0] = -W[:, 0]
    V2 = np.concatenate([V, W])
    F2 = idx[F][:, ::-1]
    return V2, np.concatenate([F, F2]), idx


# ----------------------------------------------------------------------------- whole skin
HAIR_A = np.radians([0, 30, 50, 70, 85, 100, 115, 130, 150, 180])
HAIR_Y = np.array([pm.Y_HAIRLINE, 58, 50, 38, 26, 20, 8, -20, -55, -72])


def uv_of(f, rho):
    """Atlas coordinates from the chart: one disk, the vertex of the head at the centre, the
    neck cut on the rim, the face upright in the lower half and the subject's right on the left
    (like a photo). ``f`` is the fraction of the half section from the front (0) to the back
    (1); ``rho`` the chart distance from the vertex. The radius is piecewise linear in ``rho``
    and gives the face band (y from -125 to +75 mm) 70 % of it, so face texels are only ~1.7x
    wider than tall; monotone maps, so nothing flips or overlaps."""
    t_face_lo = T_TOP - t_of_y(-125.0)
    t_face_hi = T_TOP - t_of_y(75.0)
    r = np.interp(rho, [0.0, t_face_hi, t_face_lo, T_TOP], [0.0, 0.16, 0.86, 1.0])
    beta = np.pi * f
    return np.stack([0.5 - 0.49 * r * np.sin(beta), 0.5 - 0.49 * r * np.cos(beta)], -1)


def _params_of_points(P):
    """(alpha, y) of skin points (approximate inverse for mask and UV purposes)."""
    y = P[:, 1]
    alpha = np.arctan2(np.abs(P[:, 0]), P[:, 2] - pm.axis_z(y))
    return alpha, y


def build_skin():
    """The finished skin: vertices, faces, uv, masks and bookkeeping for landmarks."""
    Vh, Fh, info = build_half()
    eye, mouth = info["eye"], info["mouth"]
    n_eye, n_mouth = info["n_eye"], info["n_mouth"]
    uvh = uv_of(info["chart_f"], info["chart_rho"])
    Fh = fix_uv_flips(Fh, uvh)
    V, F, idx = mirror(Vh, Fh)
    n = len(Vh)
    other = np.flatnonzero(Vh[:, 0] != 0.0)
    uv = np.concatenate([uvh, uvh[other] * [-1, 1] + [1, 0]])

    def full(mask_h):
        return np.concatenate([mask_h, mask_h[other]])

    def side(mask_h):
        """(right, left) versions of a half mask of the right eye."""
        r = np.concatenate([mask_h, np.zeros(len(other), bool)])
        lft = np.zeros(len(V), bool)
        lft[idx[np.flatnonzero(mask_h)]] = True
        return r, lft

    ring = np.full(n, -1)
    ring[:n_eye] = eye["ring"]
    mring = np.full(n, -1)
    mring[n_eye:n_eye + n_mouth] = mouth["ring"]
    ebr = np.zeros(n)
    ebr[:n_eye] = eye["branch"]
    mbr = np.zeros(n)
    mbr[n_eye:n_eye + n_mouth] = mouth["branch"]
    is_eye = ring >= 0
    is_mouth = mring >= 0
    rim = is_eye & (ring < EYE_INTERIOR)
    inner_lip = is_mouth & (mring < MOUTH_INTERIOR)
    ah, yh = _params_of_points(Vh)
    nostril = pm.nostril_depth(Vh[:, 0], Vh[:, 1]) > 0.8
    nostril &= (np.abs(Vh[:, 0]) < 12) & (Vh[:, 1] > -50) & (Vh[:, 1] < -38)
    ear = pm.ear_relief(yh, ah, pm.base_radius(yh, ah)) > 0.6
    yhair = np.interp(ah, HAIR_A, HAIR_Y)
    scalp = (yh > yhair) & ~ear
    yj = np.interp(ah, pm._JAW_A, pm._JAW_Y)
    wj = np.interp(ah, pm._JAW_A, pm._JAW_W)
    neck = (yh < yj - 0.35 * wj) & ~scalp & ~ear
    face = ~scalp & ~neck & ~ear
    masks = {}
    masks["interior"] = full(rim | inner_lip | nostril)
    masks["eyelid_rim"] = full(rim)
    masks["inner_lips"] = full(inner_lip)
    masks["nostril"] = full(nostril)
    masks["upper_lip"] = full(is_mouth & (mring < MOUTH_LIP_RINGS) & (mbr >= 0))
    masks["lower_lip"] = full(is_mouth & (mring < MOUTH_LIP_RINGS) & (mbr <= 0))
    masks["vermilion"] = full(is_mouth & (mring <= MOUTH_VERMILION))
    ur, ul = side(is_eye & (ring < EYE_UPPER_LID) & (ebr >= 0))
    lr, ll = side(is_eye & (ring < EYE_LOWER_LID) & (ebr <= 0))
    masks["upper_eyelid_R"], masks["upper_eyelid_L"] = ur, ul
    masks["lower_eyelid_R"], masks["lower_eyelid_L"] = lr, ll
    masks["ear"] = full(ear)
    masks["scalp"] = full(scalp)
    masks["neck"] = full(neck)
    masks["face"] = full(face)
    masks["mouth_slit"] = full(is_mouth & (mring == 0))
    masks["eye_opening"] = full(is_eye & (ring == 0))
    return dict(vertices=V, faces=F.astype(np.int64), uv=uv, masks=masks, half=info, n_half=n,
                mirror_index=idx)
