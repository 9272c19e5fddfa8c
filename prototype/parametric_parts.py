"""Parts of the parametric head: eyeballs, teeth rows, mouth socket, and default textures."""

from __future__ import annotations

import numpy as np

from prototype import parametric as pm

IRIS_ANGLE = np.arcsin(6.0 / pm.EYE_RADIUS)      # iris ~12 mm across
PUPIL_ANGLE = np.arcsin(2.0 / pm.EYE_RADIUS)     # pupil ~4 mm across (rest, room light)
EYE_BACK = np.radians(170.0)                     # the sphere stops short of its back pole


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
    V = np.concatenate([[[0, 0, 1.0]], d]) * pm.EYE_RADIUS + centre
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


def teeth_row(upper: bool):
    """A closed band of crowns following the dental arch behind the lips."""
    ys = pm.Y_STOMION
    if upper:
        y0, y1, zf, hw = ys + 0.8, ys + 9.0, 15.0, 25.0
    else:
        y0, y1, zf, hw = ys - 8.5, ys - 1.3, 13.2, 23.0
    x, z, nrm, s = _arch(hw, 30.0, zf)
    thick = 6.0 + 3.5 * np.abs(s) ** 2
    # scallop the biting edge a little per tooth so the row does not read as a plank
    k = np.linspace(0, 1, len(s))
    edge = 0.6 * np.abs(np.sin(np.pi * 6 * k))
    bottom = np.full_like(s, y0) + (edge if upper else -edge) * 0
    rings = []
    for yy in (bottom, np.full_like(s, y1)):
        outer = np.column_stack([x, yy, z])
        inner = np.column_stack([x - nrm[:, 0] * thick, yy, z - nrm[:, 1] * thick])
        rings.append((outer, inner))
    (ob, ib), (ot, it) = rings
    n = len(s)
    V = np.concatenate([ob, ot, it, ib])      # 4 rows -> closed tube section (rectangle)
    F = []
    for r in range(4):
        r2 = (r + 1) % 4
        for i in range(n - 1):
            a, b = r * n + i, r * n + i + 1
            c, d = r2 * n + i, r2 * n + i + 1
            F += [[a, b, d], [a, d, c]]
    for end in (0, n - 1):
        q = [r * n + end for r in range(4)]
        if end == 0:
            F += [[q[0], q[2], q[1]], [q[0], q[3], q[2]]]
        else:
            F += [[q[0], q[1], q[2]], [q[0], q[2], q[3]]]
    F = np.array(F, np.int64)
    V, F = _orient_closed(V, F)
    return V, F


def _orient_closed(V, F):
    import trimesh

    m = trimesh.Trimesh(V, F, process=False)
    trimesh.repair.fix_normals(m)
    return np.asarray(m.vertices), np.asarray(m.faces, np.int64)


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
    n = np.cross(V[F[:, 1]] - V[F[:, 0]], V[F[:, 2]] - V[F[:, 0]])
    inward = c - V[F].mean(axis=1)
    if np.sum(np.einsum("ij,ij->i", n, inward)) < 0:
        F = F[:, ::-1]
    return V, F


def eye_texture(size=128):
    """Sclera, iris (grey-brown, darker limbus) and black pupil in the eyeball UVs."""
    yy, xx = np.mgrid[0:size, 0:size]
    u = (xx + 0.5) / size
    v = 1.0 - (yy + 0.5) / size
    r = np.hypot(u - 0.5, v - 0.5) / 0.5 * EYE_BACK          # polar angle on the ball
    img = np.empty((size, size, 3), np.float32)
    img[:] = (0.93, 0.91, 0.88)
    iris = r < IRIS_ANGLE
    ang = np.arctan2(v - 0.5, u - 0.5)
    streak = 0.06 * np.sin(ang * 23.0)
    t = np.clip(r / IRIS_ANGLE, 0, 1)
    col = np.stack([0.36 + streak - 0.15 * t, 0.27 + streak - 0.12 * t, 0.18 - 0.06 * t], -1)
    img[iris] = col[iris]
    img[r < PUPIL_ANGLE] = (0.03, 0.03, 0.03)
    return np.clip(img, 0, 1)


def skin_texture(uv, faces, colors, size=512):
    """Rasterise per-vertex colours into the atlas (barycentric), then bleed into empty texels."""
    import cv2
    from scipy import ndimage

    H = W = size
    tri = np.full((H, W), -1, np.int32)
    pix = np.column_stack([uv[:, 0] * W, (1.0 - uv[:, 1]) * H])
    for i, f in enumerate(faces):
        poly = np.round(pix[f] * 16).astype(np.int32)
        cv2.fillConvexPoly(tri, poly, int(i), lineType=cv2.LINE_8, shift=4)
    yy, xx = np.mgrid[0:H, 0:W]
    px = xx + 0.5
    py = yy + 0.5
    valid = tri >= 0
    t = tri[valid]
    a, b, c = pix[faces[t, 0]], pix[faces[t, 1]], pix[faces[t, 2]]
    p = np.column_stack([px[valid], py[valid]])
    v0, v1, v2 = b - a, c - a, p - a
    den = v0[:, 0] * v1[:, 1] - v1[:, 0] * v0[:, 1]
    den = np.where(np.abs(den) < 1e-12, 1e-12, den)
    l1 = (v2[:, 0] * v1[:, 1] - v1[:, 0] * v2[:, 1]) / den
    l2 = (v0[:, 0] * v2[:, 1] - v2[:, 0] * v0[:, 1]) / den
    l0 = 1 - l1 - l2
    w = np.clip(np.column_stack([l0, l1, l2]), 0, 1)
    w /= w.sum(1, keepdims=True)
    img = np.zeros((H, W, 3), np.float32)
    img[valid] = (colors[faces[t]] * w[:, :, None]).sum(1)
    _, (iy, ix) = ndimage.distance_transform_edt(~valid, return_indices=True)
    img = img[iy, ix]
    return img


def skin_colors(V, masks):
    """Per-vertex default colours: skin, darker lips and brows, dark hair on the scalp."""
    from prototype.parametric import _smooth

    skin = np.array([0.80, 0.62, 0.52])
    col = np.tile(skin, (len(V), 1))
    x, y = np.abs(V[:, 0]), V[:, 1]
    # brows: a band along the brow arc
    yb = 19.0 + 5.0 * np.clip(1.0 - ((x - 30.0) / 26.0) ** 2, 0.0, None) + 2.0
    brow = np.exp(-(((y - yb) / 3.2) ** 4)) * _smooth((x - 12.0) / 4.0) * _smooth((57.0 - x) / 6.0)
    brow *= V[:, 2] > -30
    col = col * (1 - 0.55 * brow[:, None]) + np.array([0.30, 0.22, 0.16]) * 0.55 * brow[:, None]
    lips = masks["vermilion"].astype(float)
    col[lips > 0] = [0.70, 0.42, 0.40]
    col[masks["interior"]] = [0.45, 0.22, 0.22]
    col[masks["eyelid_rim"]] = [0.72, 0.48, 0.45]
    hair = masks["scalp"].astype(float)
    col = col * (1 - hair[:, None]) + np.array([0.22, 0.16, 0.12]) * hair[:, None]
    return col
