"""Parts of the parametric head: eyeballs, teeth rows, mouth socket, and default textures."""

from __future__ import annotations

import numpy as np
from scipy import ndimage

from headfit.triangles import face_normals
from prototype import parametric as pm
from prototype.eyeball import EYE_BACK, EYE_RADIUS, IRIS_ANGLE, PUPIL_ANGLE
from prototype.parametric import (BROW_IBUG, EN, EX, MOUTH_HALF, _smooth, axis_z, mouth_line, vermilion_lower,
                                  vermilion_upper)
from prototype.parametric_mesh import HAIR_A, HAIR_Y



def eyeball(side: str, n_polar: int = 14, n_az: int = 24):
    """Eyeball sphere looking along +z; UVs are polar around the gaze axis so the iris and the
    pupil are concentric disks round (0.5, 0.5): uv radius ``0.5 * angle / EYE_BACK``."""
    ex, ey = pm.EYE_CENTRE
    cx = ex if side == "R" else -ex
    centre = np.array([cx, ey, pm.EYE_Z])
    # polar angles: dense over the cornea, one ring exactly on the iris and pupil edges
    th = np.unique(np.concatenate([np.linspace(0, IRIS_ANGLE, 5)[1:], [PUPIL_ANGLE],
                                   np.linspace(IRIS_ANGLE, EYE_BACK, n_polar)[1:]]))
    ph = np.linspace(0, 2 * np.pi, n_az, endpoint=False)
    T, P = np.meshgrid(th, ph, indexing="ij")
    d = np.stack([np.sin(T) * np.cos(P), np.sin(T) * np.sin(P), np.cos(T)], -1).reshape(-1, 3)
    V = np.concatenate([[[0, 0, 1.0]], d]) * EYE_RADIUS + centre
    r = np.concatenate([[0.0], (T / EYE_BACK).ravel()]) * 0.5
    uv = np.column_stack([0.5 + r * np.cos(np.concatenate([[0.0], P.ravel()])),
                          0.5 + r * np.sin(np.concatenate([[0.0], P.ravel()]))])
    F = []
    for j in range(n_az):
        F.append([0, 1 + j, 1 + (j + 1) % n_az])
    for i in range(len(th) - 1):
        for j in range(n_az):
            a = 1 + i * n_az + j
            b = 1 + i * n_az + (j + 1) % n_az
            c = a + n_az
            dd = b + n_az
            F += [[a, c, dd], [a, dd, b]]
    return V, np.array(F, np.int64), uv


def _arch(half_width, depth, z_front, n=17):
    s = np.linspace(-1.0, 1.0, n)
    x = half_width * np.sin(s * np.pi / 2)
    z = z_front - depth * (1 - np.cos(s * np.pi / 2)) ** 1.2
    t = np.stack([np.gradient(x), np.gradient(z)], 1)
    t /= np.linalg.norm(t, axis=1, keepdims=True)
    nrm = np.stack([-t[:, 1], t[:, 0]], 1)              # outward (towards the lips)
    return x, z, nrm, s


#: Mesiodistal crown widths (mm), central incisor to second molar, of one quadrant (upper and
#: lower; an adult's mean, rounded), scaled along the arch so a row fills it.
TOOTH_WIDTHS = {True: (8.6, 6.6, 7.6, 7.0, 6.6, 10.0, 9.0), False: (5.4, 5.9, 6.9, 7.0, 7.1, 11.0, 10.5)}
#: Texture coordinates of the teeth rows' two materials in :func:`teeth_texture`: enamel on
#: the left half (v from the biting edge, 0, to the gum, 1), gum on the right.
ENAMEL_U, GUM_U = 0.25, 0.75


def teeth_row(upper: bool):
    """A row of shaped crowns along the dental arch behind the lips, set in a gum band.

    Each crown is a rounded box (a superellipsoid) as wide as its tooth (:data:`TOOTH_WIDTHS`),
    its labial face on the arch, thinning towards the biting edge for the incisors and canines;
    the biting edges follow the mouth slit's curve. A gum band with papillae between the teeth
    covers the crowns' roots. Returns ``(V, F, uv)``; ``uv`` into :func:`teeth_texture`.
    """
    ys = pm.Y_STOMION
    if upper:
        y_edge, y_root, zf, hw = ys - 0.8, ys + 9.0, 15.0, 25.0   # the edge shows when the lips part
    else:
        y_edge, y_root, zf, hw = ys - 1.3, ys - 8.5, 10.6, 23.0   # behind the upper row (overbite)
    x, z, nrm, _ = _arch(hw, 30.0, zf, n=201)
    arc = np.concatenate([[0.0], np.cumsum(np.hypot(np.diff(x), np.diff(z)))])
    mid = arc[-1] / 2
    widths = np.asarray(TOOTH_WIDTHS[upper]) * (0.98 * mid / sum(TOOTH_WIDTHS[upper]))
    Vs, Fs, UVs, n = [], [], [], 0
    for side in (-1, 1):
        edges = mid + side * np.concatenate([[0.0], np.cumsum(widths)])
        for k in range(len(widths)):
            t0, t1 = sorted((edges[k], edges[k + 1]))  # along the arch: one winding on both sides
            V, F, uv = _crown(x, z, nrm, arc, t0, t1, k, y_edge, y_root)
            Vs.append(V)
            Fs.append(F + n)
            UVs.append(uv)
            n += len(V)
    V, F, uv = _gum_band(x, z, nrm, arc, mid, widths, y_edge, y_root)
    Vs.append(V)
    Fs.append(F + n)
    UVs.append(uv)
    return np.concatenate(Vs), np.concatenate(Fs).astype(np.int64), np.concatenate(UVs)


def _on_arch(x, z, nrm, arc, t):
    """Point, outward normal and tangent of the arch at arc length(s) ``t``."""
    px, pz = np.interp(t, arc, x), np.interp(t, arc, z)
    nx, nz = np.interp(t, arc, nrm[:, 0]), np.interp(t, arc, nrm[:, 1])
    ln = np.hypot(nx, nz)
    nx, nz = nx / ln, nz / ln
    return px, pz, nx, nz, nz, -nx  # tangent = normal turned a quarter (towards +x on the front)


def _crown(x, z, nrm, arc, t0, t1, k, y_edge, y_root, n_u=12, n_v=9):
    """One crown between arc lengths ``t0`` and ``t1`` (``k``: 0 the central incisor)."""
    front = k < 3                                   # incisors and canine: blades, edges thin
    depth = (6.5 if front else 9.5) / 2             # labio-lingual half-thickness at the root
    h = y_root - y_edge
    u = np.linspace(-np.pi / 2, np.pi / 2, n_v)     # latitude: biting edge (-) to root (+)
    w = np.linspace(-np.pi, np.pi, n_u, endpoint=False)
    U, W = np.meshgrid(u, w, indexing="ij")
    p = 0.35                                        # superellipse exponent 2/p: a rounded box

    def se(a):
        return np.sign(a) * np.abs(a) ** p

    ca, sa, cw, sw = se(np.cos(U)), se(np.sin(U)), se(np.cos(W)), se(np.sin(W))
    along = 0.47 * (t1 - t0) * ca * cw             # mesiodistal, a gap of 3 % between crowns
    up = 0.5 * sa                                   # 0 mid-crown; -0.5 the edge, +0.5 the root
    frac = np.clip(up + 0.5, 0, 1)
    thick = depth * ((0.35 + 0.65 * frac) if front else (0.8 + 0.2 * frac)) * ca * sw
    tc = 0.5 * (t0 + t1) + along
    px, pz, nx, nz, tx, tz = _on_arch(x, z, nrm, arc, tc.ravel())
    off = thick.ravel() - depth                    # the labial face on the arch, inclined inwards to the edge
    follow = pm.mouth_line(px) - pm.Y_STOMION
    y = y_edge + (up.ravel() + 0.5) * h + follow
    V = np.column_stack([px + nx * off, y, pz + nz * off])
    uv = np.column_stack([np.full(len(V), ENAMEL_U), 0.02 + 0.96 * frac.ravel()])
    F = []
    for i in range(n_v - 1):
        for j in range(n_u):
            a, b = i * n_u + j, i * n_u + (j + 1) % n_u
            F += [[a, b, b + n_u], [a, b + n_u, a + n_u]]
    F = np.array(F, np.int64)
    # outward when the edge is below the root (the lower row's crowns run the other way up)
    return V, (F[:, ::-1] if y_root > y_edge else F), uv


def _gum_band(x, z, nrm, arc, mid, widths, y_edge, y_root):
    """The gum over the crowns' roots: a closed band along the arch whose free edge rises over
    each crown and drops to a papilla between neighbours."""
    up = 1.0 if y_root > y_edge else -1.0
    h = abs(y_root - y_edge)
    t = np.linspace(arc[0] + 0.5, arc[-1] - 0.5, 161)
    px, pz, nx, nz, _, _ = _on_arch(x, z, nrm, arc, t)
    bounds = np.sort(np.concatenate([mid - np.cumsum(widths), [mid], mid + np.cumsum(widths)]))
    seg = np.clip(np.searchsorted(bounds, t) - 1, 0, len(bounds) - 2)
    phase = (t - bounds[seg]) / (bounds[seg + 1] - bounds[seg])      # 0..1 across each crown
    free = y_root - up * h * (0.22 + 0.12 * np.sin(np.pi * phase))   # arcs over the crowns
    follow = pm.mouth_line(px) - pm.Y_STOMION
    rows = [(free, 0.2), (y_root - up * 0.12 * h, 0.4), (y_root + up * 0.06 * h, 0.0)]  # mm labial of the arch
    outer = [np.column_stack([px + nx * o, yy + follow, pz + nz * o]) for yy, o in rows]
    depth = 10.0
    inner = [np.column_stack([px - nx * depth, yy + follow, pz - nz * depth]) for yy, _ in rows[::-1]]
    ring = outer + inner                                             # a closed section
    m = len(t)
    V = np.concatenate(ring)
    F = []
    for r in range(len(ring)):
        r2 = (r + 1) % len(ring)
        for i in range(m - 1):
            a, b, c, d = r * m + i, r * m + i + 1, r2 * m + i, r2 * m + i + 1
            F += [[a, b, d], [a, d, c]]
    for end in (0, m - 1):  # close the band's ends
        q = [r * m + end for r in range(len(ring))]
        F += [[q[0], q[i], q[i + 1]] for i in range(1, len(q) - 1)]
    F = np.array(F, np.int64)
    V, F = _orient_closed(V, F)
    uv = np.column_stack([np.full(len(V), GUM_U), np.full(len(V), 0.5)])
    return V, F, uv


def teeth_texture(size: int = 64) -> np.ndarray:
    """(size, size, 3) float32 for :func:`teeth_row`'s ``uv``: enamel (greyer and more
    translucent at the biting edge, warmer towards the gum) on the left half, gum on the right."""
    v = 1.0 - (np.arange(size) + 0.5) / size                       # image rows: v from the top
    edge, neck = np.array([0.86, 0.87, 0.88]), np.array([0.93, 0.88, 0.76])
    t = np.clip(v, 0, 1)[:, None]
    enamel = edge + (neck - edge) * np.sqrt(t)
    img = np.empty((size, size, 3), np.float32)
    img[:, : size // 2] = enamel[:, None, :]
    img[:, size // 2:] = (0.80, 0.46, 0.47)
    return img


def _orient_closed(V, F):
    import trimesh  # lazy: trimesh is heavy and only the eyeball's orientation check needs it

    m = trimesh.Trimesh(V, F, process=False)
    trimesh.repair.fix_normals(m)
    return np.asarray(m.vertices), np.asarray(m.faces, np.int64)


#: The tongue at rest (mm, head frame): the centre of its body, its half-width, half-height
#: and half-length. It lies on the mouth's floor behind the lower front teeth (their front at
#: z = 10.6, their top 1.3 mm below the slit), its top 3 mm below the slit, its root at the
#: socket's back wall.
TONGUE = {"centre": (0.0, pm.Y_STOMION - 9.0, -15.0), "axes": (17.0, 6.0, 20.0)}


def tongue(n_u=20, n_v=12):
    """A closed, outward-wound body lying on the mouth's floor, narrowing to a rounded tip
    towards the front (+z): an ellipsoid whose width falls to 55 % at the tip."""
    c = np.asarray(TONGUE["centre"], float)
    ax = np.asarray(TONGUE["axes"], float)
    th = np.linspace(0.0, np.pi, n_v)  # from the tip (+z) to the root
    ph = np.linspace(0, 2 * np.pi, n_u, endpoint=False)
    T, P = np.meshgrid(th[1:-1], ph, indexing="ij")
    d = np.stack([np.sin(T) * np.cos(P), np.sin(T) * np.sin(P), np.cos(T)], -1).reshape(-1, 3)
    d = np.concatenate([[[0, 0, 1.0]], d, [[0, 0, -1.0]]])
    taper = 1.0 - 0.45 * np.clip(d[:, 2], 0, 1) ** 2  # narrower towards the tip
    V = d * ax * np.c_[taper, np.ones(len(d)), np.ones(len(d))] + c
    F = []
    rows = n_v - 2
    for j in range(n_u):  # the tip's cap
        F.append([0, 1 + (j + 1) % n_u, 1 + j])
    for i in range(rows - 1):
        for j in range(n_u):
            a, b = 1 + i * n_u + j, 1 + i * n_u + (j + 1) % n_u
            F += [[a, b, b + n_u], [a, b + n_u, a + n_u]]
    last = len(V) - 1
    for j in range(n_u):  # the root's cap
        a, b = 1 + (rows - 1) * n_u + j, 1 + (rows - 1) * n_u + (j + 1) % n_u
        F.append([a, b, last])
    return _orient_closed(V, np.array(F, np.int64))


def mouth_socket_jaw_weight(V) -> np.ndarray:
    """The socket's share of the jaw's motion per vertex: its floor (below the mouth slit) goes
    with the jaw, its roof (above it) stays with the skull, with a smooth band of 8 mm between,
    so the open mouth shows a cavity that opens with it, not a fixed cup behind moving lips.

    >>> w = mouth_socket_jaw_weight(np.array([[0, pm.Y_STOMION + 5, 0], [0, pm.Y_STOMION - 10, 0]]))
    >>> w.round(2).tolist()
    [0.0, 1.0]
    """
    s = np.clip((pm.Y_STOMION + 2.0 - np.asarray(V, float)[:, 1]) / 8.0, 0.0, 1.0)
    return s * s * (3.0 - 2.0 * s)


def mouth_socket(n_u=18, n_v=10):
    """Back half of an ellipsoid behind the mouth, open towards the lips, normals facing into the
    cup (towards a viewer looking into the open mouth)."""
    c = np.array([0.0, pm.Y_STOMION - 2.0, 8.0])
    ax = np.array([26.0, 17.0, 42.0])
    th = np.linspace(np.pi / 2, np.pi, n_v)           # from the rim (equator) to the back pole
    ph = np.linspace(0, 2 * np.pi, n_u, endpoint=False)
    T, P = np.meshgrid(th[:-1], ph, indexing="ij")
    d = np.stack([np.sin(T) * np.cos(P), np.sin(T) * np.sin(P), np.cos(T)], -1).reshape(-1, 3)
    V = np.concatenate([d, [[0, 0, -1.0]]]) * ax + c
    F = []
    nr = len(th) - 1
    for i in range(nr - 1):
        for j in range(n_u):
            a = i * n_u + j
            b = i * n_u + (j + 1) % n_u
            F += [[a, b + n_u, a + n_u], [a, b, b + n_u]]
    pole = nr * n_u
    for j in range(n_u):
        a = (nr - 1) * n_u + j
        b = (nr - 1) * n_u + (j + 1) % n_u
        F.append([a, b, pole])
    F = np.array(F, np.int64)
    # make normals point to the inside of the cup (towards +z at the back pole)
    n = face_normals(V, F)
    inward = c - V[F].mean(axis=1)
    if np.sum(np.einsum("ij,ij->i", n, inward)) < 0:
        F = F[:, ::-1]
    return V, F


def skin_texture(uv, faces, vertices, masks, size=512):
    """Paint the default skin into the atlas: every texel gets the 3D point it shows (barycentric
    rasterisation of the UV triangles), coloured by smooth functions of that point, so brows and
    hairline are not limited by the mesh resolution. Empty texels copy their nearest painted one."""
    import cv2  # lazy: cv2 is heavy and only painting the skin texture needs it

    H = W = size
    tri = np.full((H, W), -1, np.int32)
    pix = np.column_stack([uv[:, 0] * W, (1.0 - uv[:, 1]) * H])
    for i, f in enumerate(faces):
        poly = np.round(pix[f] * 16).astype(np.int32)
        cv2.fillConvexPoly(tri, poly, int(i), lineType=cv2.LINE_8, shift=4)
    yy, xx = np.mgrid[0:H, 0:W]
    valid = tri >= 0
    t = tri[valid]
    a, b, c = pix[faces[t, 0]], pix[faces[t, 1]], pix[faces[t, 2]]
    p = np.column_stack([xx[valid] + 0.5, yy[valid] + 0.5])
    v0, v1, v2 = b - a, c - a, p - a
    den = v0[:, 0] * v1[:, 1] - v1[:, 0] * v0[:, 1]
    den = np.where(np.abs(den) < 1e-12, 1e-12, den)
    l1 = (v2[:, 0] * v1[:, 1] - v1[:, 0] * v2[:, 1]) / den
    l2 = (v0[:, 0] * v2[:, 1] - v2[:, 0] * v0[:, 1]) / den
    w = np.clip(np.column_stack([1 - l1 - l2, l1, l2]), 0, 1)
    w /= w.sum(1, keepdims=True)
    P = (vertices[faces[t]] * w[:, :, None]).sum(1)
    soft = {k: (masks[k][faces[t]].astype(float) * w).sum(1) for k in ("vermilion", "interior", "eyelid_rim")}
    img = np.zeros((H, W, 3), np.float32)
    img[valid] = skin_colors(P, soft)
    _, (iy, ix) = ndimage.distance_transform_edt(~valid, return_indices=True)
    return img[iy, ix]


def skin_colors(P, soft):
    """Default colours at skin points ``P``: skin, darker lips and brows, short dark hair.

    ``soft`` holds interpolated (0..1) ``vermilion``, ``interior`` and ``eyelid_rim`` weights."""
    skin = np.array([0.80, 0.62, 0.52])
    col = np.tile(skin, (len(P), 1))
    x, y, z = np.abs(P[:, 0]), P[:, 1], P[:, 2]
    # a little colour variation: rosier cheeks and nose, paler forehead
    cheek = np.exp(-(((x - 40) / 16) ** 2 + ((y + 30) / 14) ** 2)) + 0.6 * np.exp(-((x / 10) ** 2 + ((y + 32) / 10) ** 2))
    col = col + 0.05 * cheek[:, None] * np.array([0.6, -0.4, -0.3])
    # brows: a tapering band along the brow arc, only on the front
    # (its upper margin through the iBUG brow points, BROW_IBUG, as the iBUG convention puts them)
    thick = 4.4 * (1.0 - 0.5 * _smooth((x - 20.0) / 36.0))
    lat, h = np.array(BROW_IBUG).T
    yb = np.interp(x, lat[::-1], h[::-1]) + 0.5 * (EX[1] + EN[1]) - 0.75 * thick
    brow = np.exp(-(((y - yb) / thick) ** 4)) * _smooth((x - 10.0) / 4.0) * _smooth((60.0 - x) / 5.0)
    brow = brow * (z > -30)
    col = col * (1 - 0.6 * brow[:, None]) + np.array([0.28, 0.20, 0.15]) * 0.6 * brow[:, None]
    # vermilion: analytic, from the lip outline, so its border is as sharp as the texture allows
    u = P[:, 0] / (MOUTH_HALF + 1.0)
    v = y - mouth_line(P[:, 0])
    bu = vermilion_upper(np.clip(u, -1, 1))
    bl = vermilion_lower(np.clip(u, -1, 1))
    lips = np.where(v >= 0, _smooth((bu + 0.4 - v) / 0.9), _smooth((bl + 0.4 + v) / 0.9))
    lips = lips * _smooth((1.04 - np.abs(u)) / 0.06) * (z > 0)
    col = col * (1 - lips[:, None]) + np.array([0.72, 0.42, 0.40]) * lips[:, None]
    inn = np.clip(soft["interior"] - soft["eyelid_rim"], 0, 1)
    col = col * (1 - inn[:, None]) + np.array([0.42, 0.20, 0.20]) * inn[:, None]
    rim = np.clip(soft["eyelid_rim"], 0, 1)
    col = col * (1 - rim[:, None]) + np.array([0.74, 0.50, 0.46]) * rim[:, None]
    # short hair above the hairline (soft 4 mm edge), never on the ears
    alpha = np.arctan2(x, z - axis_z(y))
    yh = np.interp(alpha, HAIR_A, HAIR_Y)
    hair = _smooth((y - yh + 2.0) / 5.0)
    ear = np.exp(-(((alpha - 1.71) * 80 / 20) ** 2 + ((y + 16) / 34) ** 2) * 4)
    hair = hair * (1 - ear)
    col = col * (1 - hair[:, None]) + np.array([0.22, 0.16, 0.12]) * hair[:, None]
    return np.clip(col, 0, 1)
