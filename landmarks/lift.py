"""Lift 2D landmark clicks on the reflectance image to 3D points on the target mesh F*.

Two methods, which must agree (``tests/test_lift.py`` checks within 0.1 mm):

``"cylindrical"`` — the paper's method (Zhang, Sim & Tan, section 4.1, eqs 1–2). The
reflectance (with the landmarks marked on it) is mapped onto F* through its texture
coordinates; the textured mesh is projected onto a cylinder around a vertical axis through the
head; the landmark is found in that *cylindrical landmark image* and located inside a triangle
of the projected mesh with barycentric coordinates ``alpha`` (eq 1); its 3D position is the
same combination of the triangle's 3D vertices (eq 2). We render the cylindrical image by ray
casting (Embree) from the cylinder towards its axis, find the pixels showing the landmark (the
paper detects a coloured mark), zoom in with a finer local ray-cast patch, then refine to
sub-pixel precision by damped Newton steps inside the projected triangle so the result does not
depend on the image resolution. If the mark shows in several places (overlapping layers, e.g. a
rendered closed head) the point nearest the viewer (along ``front``) is kept.

``"texture"`` — a direct lookup in texture space: the triangle whose uv triangle contains the
landmark's uv, interpolated in 3D with the uv barycentric coordinates.

The cylinder axis is parallel to the scan's *up* direction, estimated as the direction in which
the texture's v grows (a least-squares fit of the vertices against their uv: for a scanner's
reflectance image that is the image's up), with *front* the direction towards the scanner
(perpendicular to up, signed by the mesh normals). The axis passes through the vertices'
median horizontally and lies a typical head radius (:data:`HEAD_RADIUS_MM`, 80 mm) behind the
surface's median depth, i.e. roughly through the middle of the head. Objects that carry ``up``,
``front`` or ``axis_point`` attributes override the estimate.

Landmarks on a hole of the scan (no measured triangle under the point, or only hole-fill
triangles) are snapped to the nearest measured surface within ``snap_mm`` with a warning; farther
away they fail naming the landmark and the file. On a filled hole the distance is measured in
3D from the fill surface; off the scan, a click whose nearest surfaces differ in depth by more
than :data:`EDGE_MM` (a silhouette) fails instead of snapping onto the wrong surface. A
*required* landmark (:meth:`Lifter.lift_required`) over a hole is placed instead: on the hole's
fill, or on the measured surface within :data:`REQUIRED_SNAP_FACTOR` times ``snap_mm``.
Landmarks read in 3D are not lifted, only checked to lie on F* (:func:`check_points3d`).
"""

from __future__ import annotations

import functools
from dataclasses import dataclass

import numpy as np

from headfit.errors import HeadfitError
from headfit.rays import RayScene
from headfit.triangles import face_normals  # (M, 3) unnormalised, area-weighted
from headfit.units import mm_per_unit, mm_to_units
from landmarks.checks import check_landmarks, in_image
from landmarks.io import Landmarks
from landmarks.names import REQUIRED
from prototype.model import closest_surface_points

#: Typical distance from the face surface to the head's vertical axis (mm); see module docstring.
HEAD_RADIUS_MM = 80.0
#: Default snapping tolerance for landmarks on holes, in millimetres.
SNAP_MM = 3.0
#: A required landmark over an unfilled hole is placed on the nearest measured surface up to this
#: many times the snapping tolerance away (an eye corner at the edge of the eye's dropout).
REQUIRED_SNAP_FACTOR = 3.0
#: Depth jump (mm) beside a landmark off the scan above which snapping is refused (silhouette).
EDGE_MM = 10.0
#: Resolution of the cylindrical landmark image (the paper uses 512 x 512). It only has to show
#: where each mark is; Newton's refinement then finds the point exactly: 128, 96 and 64 gave
#: the same 3856 lifted points (to the last bit) and the same 293 refusals on 60 simulated ICT
#: scans' 74 clicks each. 96: a little margin for small marks, 45% fewer rays than 128.
CYL_IMAGE_SIZE = 96

# --------------------------------------------------------------------------- geometry helpers


def barycentric_2d(p, a, b, c):
    """Barycentric coordinates of 2D points ``p`` in triangles ``(a, b, c)`` (broadcasting).

    Zhang eq. 1: ``p = sum_i alpha_i w_i`` with ``sum alpha = 1``. Degenerate triangles give NaN.
    """
    p, a, b, c = (np.asarray(x, float) for x in (p, a, b, c))
    v0, v1, v2 = b - a, c - a, p - a
    den = v0[..., 0] * v1[..., 1] - v1[..., 0] * v0[..., 1]
    with np.errstate(divide="ignore", invalid="ignore"):
        l1 = (v2[..., 0] * v1[..., 1] - v1[..., 0] * v2[..., 1]) / den
        l2 = (v0[..., 0] * v2[..., 1] - v2[..., 0] * v0[..., 1]) / den
    return np.stack([1 - l1 - l2, l1, l2], axis=-1)


def closest_point_on_triangle_2d(p, a, b, c):
    """Closest point to ``p`` on each 2D triangle (arrays (K, 2)); returns points and distances."""
    p = np.asarray(p, float)
    inside = barycentric_2d(p, a, b, c)
    ins = np.all(inside >= 0, axis=-1)
    cands = []
    for s, e in ((a, b), (b, c), (c, a)):
        d = e - s
        t = np.clip(np.einsum("ij,ij->i", p - s, d) / np.maximum(np.einsum("ij,ij->i", d, d), 1e-300), 0, 1)
        cands.append(s + t[:, None] * d)
    cands = np.stack(cands, 1)  # (K, 3, 2)
    dist = np.linalg.norm(cands - p[:, None, :], axis=-1)
    k = np.argmin(dist, axis=1)
    best = cands[np.arange(len(k)), k]
    bd = dist[np.arange(len(k)), k]
    best[ins] = p[ins]
    bd[ins] = 0.0
    return best, bd


def _fit_linear(uv, xyz):
    """Least-squares ``xyz ≈ A @ [u, v, 1]``; returns A (3, 3)."""
    m = np.column_stack([uv, np.ones(len(uv))])
    a, *_ = np.linalg.lstsq(m, xyz, rcond=None)
    return a.T


@dataclass
class Cylinder:
    """Vertical projection cylinder: axis through ``origin`` along ``up``; ``front`` faces the scanner.

    Cylindrical image coordinates of a point are ``(s, h)``: ``s = radius * theta`` the arc length
    at the nominal radius (theta = 0 straight ahead, growing towards the image's right) and
    ``h`` the height along ``up``; ``s`` grows to the image's right and ``h`` up, like the image.
    """

    origin: np.ndarray
    up: np.ndarray
    front: np.ndarray
    right: np.ndarray
    radius: float

    def project(self, points):
        """Cylindrical coordinates ``(s, h)`` (N, 2) and radial distance r (N,) of 3D points."""
        p = np.asarray(points, float) - self.origin
        x, z, h = p @ self.right, p @ self.front, p @ self.up
        theta = np.arctan2(x, z)
        return np.stack([self.radius * theta, h], axis=-1), np.hypot(x, z)

    def rays(self, sh, outside: float):
        """Rays from radius ``outside`` radially towards the axis at cylindrical coords ``sh``."""
        sh = np.atleast_2d(np.asarray(sh, float))
        theta = sh[:, 0] / self.radius
        d = np.cos(theta)[:, None] * self.front + np.sin(theta)[:, None] * self.right
        o = self.origin + sh[:, 1:2] * self.up + outside * d
        return np.ascontiguousarray(o), np.ascontiguousarray(-d)


def _unit(v):
    n = np.linalg.norm(v)
    if not np.isfinite(n) or n < 1e-12:
        raise HeadfitError("cannot estimate the scan's orientation: degenerate texture coordinates")
    return v / n


def estimate_cylinder(vertices, faces, uv, units="mm", up=None, front=None, axis_point=None,
                      radius_mm: float = HEAD_RADIUS_MM, normals=None) -> Cylinder:
    """Estimate the projection cylinder of a scan (see the module docstring for the choice).

    Parameters
    ----------
    vertices, faces, uv : arrays
        The mesh and its texture coordinates (uv convention of DEVELOPERS.md).
    units : str
        Length unit of ``vertices`` (``radius_mm`` is converted to it).
    up, front : array_like, optional
        Override the estimated up and towards-the-scanner directions.
    axis_point : array_like, optional
        Override the point the axis passes through.
    normals : (M, 3) array, optional
        :func:`face_normals` of the mesh, when the caller has them.
    """
    v = np.asarray(vertices, float)
    f = np.asarray(faces, np.int64)
    used = np.flatnonzero(np.bincount(f.ravel(), minlength=len(v)))  # np.unique(f), faster
    a = _fit_linear(np.asarray(uv, float)[used], v[used])
    u_dir, v_dir = a[:, 0], a[:, 1]
    up = _unit(np.asarray(up, float) if up is not None else v_dir)
    if front is None:
        fr = np.cross(u_dir, up)  # image right x up points out of the image, towards the viewer
        n = (face_normals(v, f) if normals is None else normals).sum(0)
        if np.dot(fr, n) < 0:  # normals point towards the scanner; trust them for the sign
            fr = -fr
    else:
        fr = np.asarray(front, float)
    fr = _unit(fr - np.dot(fr, up) * up)
    right = np.cross(up, fr)
    radius = mm_to_units(radius_mm, units)
    if axis_point is None:
        vu = v[used]
        c = np.median(vu @ right) * right + np.median(vu @ up) * up
        depth = np.median(vu @ fr) - radius
        axis_point = c + depth * fr
    return Cylinder(origin=np.asarray(axis_point, float), up=up, front=fr, right=right, radius=radius)


# --------------------------------------------------------------------------- the lifter


class Lifter:
    """Per-mesh precomputation for lifting many landmarks (used by :func:`lift_landmarks` and the
    clicking session's live endpoint).

    Parameters
    ----------
    target : TargetMesh-like
        Anything with ``vertices``, ``faces``, ``uv``, ``texture`` (or ``image_size``), and
        optionally ``synthetic`` (hole-fill vertices), ``units``, ``up``, ``front``,
        ``axis_point``.
    snap_mm : float
        Tolerance for snapping landmarks on holes to the measured surface (millimetres).
    where : str
        Name used in messages (the landmark file).
    """

    def __init__(self, target, snap_mm: float = SNAP_MM, where: str | None = None,
                 image_size: tuple[int, int] | None = None):
        self._target = target
        self.v = np.asarray(target.vertices, float)
        self.f = np.asarray(target.faces, np.int64)
        self.uv = np.asarray(target.uv, float)
        if self.v.ndim != 2 or self.v.shape[1] != 3 or self.f.ndim != 2 or self.f.shape[1] != 3 or not len(self.f):
            raise HeadfitError("target mesh has no triangles", path=where)
        if image_size is None:
            image_size = getattr(target, "image_size", None)
        if image_size is None:
            h, w = np.asarray(target.texture).shape[:2]
        else:
            w, h = image_size
        self.width, self.height = int(w), int(h)
        self.units = getattr(target, "units", "mm") or "mm"
        self.where = where
        syn = getattr(target, "synthetic", None)
        syn = np.zeros(len(self.v), bool) if syn is None else np.asarray(syn, bool)
        self.measured = ~(syn[self.f[:, 0]] | syn[self.f[:, 1]] | syn[self.f[:, 2]])
        # triangles in pixel coordinates of the landmark image
        self.px = np.column_stack([self.uv[:, 0] * self.width, (1 - self.uv[:, 1]) * self.height])
        self.tri_px = self.px[self.f]  # (M, 3, 2)
        n = face_normals(self.v, self.f)
        self.snap = mm_to_units(snap_mm, self.units)
        self.snap_mm = snap_mm
        # a depth jump this large beside a landmark off the scan is a silhouette, not a hole's rim
        # (an eye socket's rim varies by ~5 mm within the tolerance disc; jaw over ear by 30-100)
        self.edge = mm_to_units(max(EDGE_MM, 3 * snap_mm), self.units)
        self.cyl = estimate_cylinder(self.v, self.f, self.uv, self.units,
                                     up=getattr(target, "up", None), front=getattr(target, "front", None),
                                     axis_point=getattr(target, "axis_point", None), normals=n)
        self.normals = n
        # the pixel triangles' bounding boxes, coordinate by coordinate (contiguous columns)
        c = [self.tri_px[:, j] for j in range(3)]
        self._lo = [np.ascontiguousarray(np.minimum(np.minimum(c[0][:, i], c[1][:, i]), c[2][:, i])) for i in range(2)]
        self._hi = [np.ascontiguousarray(np.maximum(np.maximum(c[0][:, i], c[1][:, i]), c[2][:, i])) for i in range(2)]
        self._cyl_image = None
        self._ray = None
        self._centres = None

    @functools.cached_property
    def units_per_px(self) -> float:
        """Scan units per landmark-image pixel (for the snapping tolerance in mm): the median
        over measured triangles of sqrt(3D area / pixel area). Only snapping needs it."""
        e1, e2 = self.tri_px[:, 1] - self.tri_px[:, 0], self.tri_px[:, 2] - self.tri_px[:, 0]
        area_px = 0.5 * np.abs(e1[:, 0] * e2[:, 1] - e1[:, 1] * e2[:, 0])
        area3 = 0.5 * np.linalg.norm(self.normals, axis=1)
        ok = (area_px > 1e-12) & self.measured
        return float(np.median(np.sqrt(area3[ok] / area_px[ok]))) if ok.any() else 1.0

    # ------------------------------------------------------------------ texture space
    def _containing(self, p, faces_mask=None):
        """Indices of triangles whose pixel-space triangle contains ``p``, and their barycentrics."""
        (lx, ly), (hx, hy) = self._lo, self._hi
        x, y = float(p[0]), float(p[1])
        inside = lx <= x + 1e-9
        inside &= ly <= y + 1e-9
        inside &= hx >= x - 1e-9
        inside &= hy >= y - 1e-9
        cand = np.flatnonzero(inside)
        if faces_mask is not None:
            cand = cand[faces_mask[cand]]
        if not len(cand):
            return cand, np.zeros((0, 3))
        t = self.tri_px[cand]
        b = barycentric_2d(p, t[:, 0], t[:, 1], t[:, 2])
        ok = np.all(b >= -1e-9, axis=1) & np.isfinite(b).all(axis=1)
        return cand[ok], b[ok]

    def _pick_front(self, cand, bary):
        """Among several triangles under a uv point pick the one facing and nearest the scanner."""
        pts = np.einsum("ki,kij->kj", bary, self.v[self.f[cand]])
        facing = self.normals[cand] @ self.cyl.front > 0
        score = pts @ self.cyl.front + np.where(facing, 0, -1e12)
        k = int(np.argmax(score))
        return int(cand[k]), bary[k], pts[k]

    def resolve(self, name, xy, snap_mm: float | None = None):
        """Check a landmark against the surface; returns ``(pixel point, warning or None)``.

        A landmark whose pixel lies on no measured triangle is snapped to the nearest measured
        surface if that is within ``snap_mm`` (default: the lifter's); otherwise a
        :class:`HeadfitError` names it.
        """
        p = np.asarray(xy, float)
        cand, _ = self._containing(p, self.measured)
        if len(cand):
            return p, None
        tol_mm = self.snap_mm if snap_mm is None else snap_mm
        tol = mm_to_units(tol_mm, self.units)
        if self._centres is None:
            self._mi = np.nonzero(self.measured)[0]
            if not len(self._mi):
                raise HeadfitError("the target mesh has no measured triangles", path=self.where)
            t = self.tri_px[self._mi]
            self._centres = [(t[:, 0, i] + t[:, 1, i] + t[:, 2, i]) / 3 for i in range(2)]  # = t.mean(1)
        # the 64 measured triangles with the nearest centres, nearest first (brute force: one
        # query does not pay for building a k-d tree)
        k = min(64, len(self._mi))
        d2 = (self._centres[0] - p[0]) ** 2 + (self._centres[1] - p[1]) ** 2
        near = np.argpartition(d2, k - 1)[:k] if k < len(d2) else np.arange(len(d2))
        idx = self._mi[near[np.lexsort((near, d2[near]))]]
        t = self.tri_px[idx]
        q, d = closest_point_on_triangle_2d(np.broadcast_to(p, (len(idx), 2)), t[:, 0], t[:, 1], t[:, 2])
        j = int(np.argmin(d))
        mm = mm_per_unit(self.units)
        where = f"landmark {name} at ({p[0]:.1f}, {p[1]:.1f})"
        img_dist = float(d[j]) * self.units_per_px
        if img_dist > tol:
            raise HeadfitError(
                f"{where} lies on a hole of the scan, {img_dist * mm:.1f} mm from the nearest measured surface "
                f"(tolerance {tol_mm:g} mm): move it onto the face", path=self.where)
        # nudge a hair inside the triangle so the point location below is unambiguous
        qj = q[j] + 1e-6 * (t[j].mean(0) - q[j])
        Q = self.lift_texture(name, qj)
        # judge the jump in 3D, not only in the image: at a silhouette a small step in the image
        # can land on a surface far behind (the ear behind the jaw line)
        allc, allb = self._containing(p)
        if len(allc):  # on a filled hole: the fill surface says where the point would be
            _, _, F = self._pick_front(allc, allb)
            dist = float(np.linalg.norm(Q - F))
        else:  # off the scan: refuse where surfaces about as near in the image differ in depth
            sel = d <= d[j] + mm_to_units(1.0, self.units) / self.units_per_px
            ts = idx[sel]
            b = barycentric_2d(q[sel], t[sel, 0], t[sel, 1], t[sel, 2])
            depth = np.einsum("ki,kij->kj", np.clip(b, 0, 1), self.v[self.f[ts]]) @ self.cyl.front
            spread = float(np.ptp(depth)) if len(depth) else 0.0
            if spread > self.edge:
                raise HeadfitError(
                    f"{where} lies off the scan at a depth edge (the nearest surfaces are {spread * mm:.0f} mm "
                    "apart in depth): move it onto the face", path=self.where)
            dist = img_dist
        if dist > tol:
            raise HeadfitError(
                f"{where} lies on a hole of the scan; the nearest measured surface is {dist * mm:.1f} mm away "
                f"in 3D (tolerance {tol_mm:g} mm): move it onto the face", path=self.where)
        warn = (f"{name} at ({p[0]:.1f}, {p[1]:.1f}) lies on a hole of the scan; snapped {dist * mm:.2f} mm "
                f"({d[j]:.1f} px) to the nearest measured surface")
        return qj, warn

    def lift_texture(self, name, p):
        """Direct lookup in texture space: 3D point of pixel ``p`` (already resolved)."""
        cand, bary = self._containing(np.asarray(p, float), self.measured)
        if not len(cand):
            raise HeadfitError(f"landmark {name} is not on the scan's surface", path=self.where)
        _, _, P = self._pick_front(cand, bary)
        return P

    # ------------------------------------------------------------------ cylindrical (eqs 1-2)
    def _raycaster(self):
        if self._ray is None:
            own = getattr(self._target, "ray_scene", None)
            same = own is not None and self.v is self._target.vertices and np.array_equal(self.f, self._target.faces)
            self._ray = own() if same else RayScene(self.v, self.f)
            sh, r = self.cyl.project(self.v)
            self.sh = sh
            self.outside = float(r.max()) * 1.5 + self.cyl.radius
        return self._ray

    def _cast(self, sh):
        """First hit (outermost surface) of radial rays at cylindrical coords ``sh`` -> triangle ids."""
        ray = self._raycaster()
        o, d = self.cyl.rays(sh, self.outside)
        return ray.first(o, d, barycentric=False)[0]

    def cylindrical_image(self, size: int = CYL_IMAGE_SIZE):
        """The cylindrical landmark image as texture coordinates (paper Fig. 3 (f)).

        Returns
        -------
        grid : (size, size, 2) array
            Cylindrical coordinates ``(s, h)`` of every pixel centre (row 0 at the top).
        pix : (size, size, 2) array
            Landmark-image pixel coordinates seen at each cylindrical pixel (NaN where no surface).
        tri : (size, size) int array
            Triangle seen at each pixel (-1 for none).
        """
        if self._cyl_image is not None and self._cyl_image[0].shape[0] == size:
            return self._cyl_image
        self._raycaster()
        lo, hi = self.sh.min(0), self.sh.max(0)
        ext = float((hi - lo).max()) * 1.02
        c = (lo + hi) / 2
        step = ext / size
        xs = c[0] - ext / 2 + (np.arange(size) + 0.5) * step
        ys = c[1] + ext / 2 - (np.arange(size) + 0.5) * step
        gx, gy = np.meshgrid(xs, ys)
        grid = np.stack([gx, gy], -1)
        tri = self._cast(grid.reshape(-1, 2)).reshape(size, size)
        pix = np.full((size, size, 2), np.nan)
        hit = tri >= 0
        w = self.sh[self.f[tri[hit]]]
        b = barycentric_2d(grid[hit], w[:, 0], w[:, 1], w[:, 2])
        pix[hit] = np.einsum("ki,kij->kj", b, self.px[self.f[tri[hit]]])
        self._cyl_image = (grid, pix, tri)
        self.cyl_step = step
        return self._cyl_image

    def _one_ring(self, t):
        if not hasattr(self, "_vf"):
            # vertex -> faces (CSR) to search the neighbours of a triangle
            keys = self.f.ravel()
            # stable: 16-bit keys take numpy's radix sort (the same order, linear time)
            order = np.argsort(keys.astype(np.uint16) if len(self.v) <= 1 << 16 else keys, kind="stable")
            self._vf_faces = order // 3
            self._vf_ptr = np.searchsorted(self.f.ravel()[order], np.arange(len(self.v) + 1))
            self._vf = True
        out = [self._vf_faces[self._vf_ptr[i]:self._vf_ptr[i + 1]] for i in self.f[t]]
        return np.unique(np.concatenate(out))

    def _locate_projected(self, q, t):
        """Triangle of the projected mesh containing cylindrical point ``q`` near triangle ``t``
        (the ray cast can land on a neighbour near edges: the cylindrical map is not linear)."""
        # the seen triangle first, its one ring only when the point is not inside it (most
        # calls: making the ring each time cost more than the rest of the lifting)
        for ring in (False, True):
            cand = self._one_ring(t) if ring else np.array([t])
            w = self.sh[self.f[cand]]
            b = barycentric_2d(q, w[:, 0], w[:, 1], w[:, 2])
            ok = np.all(b >= -1e-9, axis=1)
            if ok.any():
                k = int(np.argmax(b.min(1) * ok - (~ok)))
                return int(cand[k]), b[k]
        w = self.sh[self.f[t]]
        return int(t), barycentric_2d(q, w[0], w[1], w[2])

    def _newton(self, p, q, t, iterations=30):
        """Refine cylindrical point ``q`` (seen triangle ``t``) until the texture-mapped projection
        shows landmark pixel ``p`` there; returns (triangle, alpha, residual in pixels)."""
        for _ in range(iterations):
            t, alpha = self._locate_projected(q, t)
            fv = self.f[t]
            w, uvp = self.sh[fv], self.px[fv]
            res = p - alpha @ uvp  # the landmark image pixel seen at q (texture-mapped projection)
            if np.linalg.norm(res) < 1e-7:
                break
            jq = np.column_stack([w[1] - w[0], w[2] - w[0]])
            ju = np.column_stack([uvp[1] - uvp[0], uvp[2] - uvp[0]])
            try:
                dq = jq @ np.linalg.solve(ju, res)
            except np.linalg.LinAlgError:
                break
            # damped: where the texture map folds, a full step can jump to another layer
            for _ in range(6):
                hit = int(self._cast((q + dq)[None])[0])
                if hit >= 0:
                    t2, a2 = self._locate_projected(q + dq, hit)
                    if np.linalg.norm(p - a2 @ self.px[self.f[t2]]) < np.linalg.norm(res):
                        break
                dq = dq / 2
            else:
                break  # no step improves: the last point is kept
            q, t = q + dq, hit
        t, alpha = self._locate_projected(q, t)
        if not np.all(alpha >= -1e-6):  # not inside any projected triangle: no valid point
            return t, alpha, np.inf
        return t, alpha, float(np.linalg.norm(p - alpha @ self.px[self.f[t]]))

    def lift_cylindrical(self, name, p, iterations: int = 30):
        """The paper's lifting (eqs 1–2) of resolved pixel ``p`` through the cylindrical image."""
        from scipy import ndimage  # lazy: scipy is heavy and only the cylindrical lift's gap filling needs it

        grid, pix, tri = self.cylindrical_image()
        p = np.asarray(p, float)
        d = np.linalg.norm(pix - p, axis=-1)
        if not np.isfinite(d).any():
            raise HeadfitError(f"landmark {name}: the cylindrical projection shows no surface", path=self.where)
        # "detect the mark": cylindrical pixels whose texture lookup is near the landmark. Where
        # layers overlap in the landmark image (a rendered closed head: lids over the socket) the
        # mark shows in several places; each is refined and the one nearest the viewer is kept,
        # as the image showed it. A range scan has one layer, so one mark.
        dmin = float(np.nanmin(d))
        near = np.nan_to_num(d, nan=np.inf) <= dmin + 2.0 * max(self._cyl_px_footprint(), 1e-9)
        labels, nlab = ndimage.label(near)
        seeds = [np.unravel_index(np.nanargmin(np.where(labels == k, d, np.nan)), d.shape) for k in range(1, nlab + 1)]
        best, tol = None, max(0.05, 1e-3 * self.width)
        for r, c in seeds[:8]:
            q0, t0 = self._zoom_mark(p, grid[r, c])
            if t0 < 0:
                continue
            t, alpha, res = self._newton(p, q0, t0, iterations)
            if res > tol:
                continue
            # Zhang eq. 2: P = sum_i alpha_i W_i
            P = alpha @ self.v[self.f[t]]
            if best is None or P @ self.cyl.front > best @ self.cyl.front:
                best = P
        if best is None:
            # the surface under the landmark is hidden behind another layer in the cylinder
            raise HeadfitError(
                f"landmark {name} at ({p[0]:.1f}, {p[1]:.1f}) is not visible in the cylindrical projection "
                "(occluded surface)", path=self.where)
        return best

    def _zoom_mark(self, p, q, n: int = 24, span: float = 2.0):
        """A finer cylindrical image (n x n pixels over +-span coarse pixels) around ``q``: the
        pixel showing the mark there, so that Newton starts close where the map folds."""
        step = self.cyl_step
        off = (np.arange(n) + 0.5) / n * 2 * span * step - span * step
        gx, gy = np.meshgrid(q[0] + off, q[1] - off)
        g = np.stack([gx, gy], -1).reshape(-1, 2)
        tri = self._cast(g)
        hit = tri >= 0
        if not hit.any():
            return q, -1
        w = self.sh[self.f[tri[hit]]]
        b = barycentric_2d(g[hit], w[:, 0], w[:, 1], w[:, 2])
        pix = np.einsum("ki,kij->kj", b, self.px[self.f[tri[hit]]])
        k = int(np.argmin(np.linalg.norm(pix - p, axis=1)))
        return g[hit][k].copy(), int(tri[hit][k])

    def _cyl_px_footprint(self):
        """Typical size, in landmark-image pixels, of one cylindrical image pixel."""
        if not hasattr(self, "_footprint"):
            grid, pix, tri = self.cylindrical_image()
            dx = np.linalg.norm(np.diff(pix, axis=1), axis=-1)
            self._footprint = float(np.nanmedian(dx)) if np.isfinite(dx).any() else 1.0
        return self._footprint

    def lift(self, name, xy, method="cylindrical"):
        """Lift one landmark: returns ``(point3d, warning or None)``."""
        p, warn = self.resolve(name, xy)
        if method == "cylindrical":
            P = self.lift_cylindrical(name, p)
        elif method == "texture":
            P = self.lift_texture(name, p)
        else:
            raise HeadfitError(f"unknown lifting method {method!r} (expected 'cylindrical' or 'texture')")
        return P, warn

    def lift_required(self, name, xy, method="cylindrical"):
        """Lift a landmark the run cannot do without: as :meth:`lift`, and over a hole placed
        rather than refused. Returns ``(point3d, warning or None)``.

        Scanners lose the eyes (dark, specular), so an eye corner often sits at a hole's edge,
        beyond the snapping tolerance. Such a point goes onto the hole's fill where F* has one
        under it (its synthetic vertices: F*'s own estimate of the surface there), else onto the
        nearest measured surface if that is within :data:`REQUIRED_SNAP_FACTOR` times the
        tolerance, with a warning naming it and the distance. Beyond that, or when
        :meth:`lift` refused it for another reason (a depth edge, a measured surface the
        cylinder cannot see), its error stands.
        """
        try:
            return self.lift(name, xy, method)
        except HeadfitError as e:
            refused = e
        p = np.asarray(xy, float)
        allc, allb = self._containing(p)
        if len(allc) and self.measured[allc].any():
            raise refused  # not a hole: measured triangles are under it
        mm = mm_per_unit(self.units)
        if len(allc):  # a filled hole
            P = self.lift_cylindrical(name, p) if method == "cylindrical" else self._pick_front(allc, allb)[2]
            d = self.distance_to_measured(P) * mm
            return P, (f"required landmark {name} at ({p[0]:.1f}, {p[1]:.1f}) lies on a filled hole of the scan, "
                       f"{d:.1f} mm from the nearest measured surface (snap tolerance {self.snap_mm:g} mm): "
                       "placed on the hole's fill")
        wide = REQUIRED_SNAP_FACTOR * self.snap_mm
        try:
            q, warn = self.resolve(name, p, snap_mm=wide)
        except HeadfitError as e:
            tol = f"(tolerance {wide:g} mm)"
            if tol not in e.message:  # a depth edge: no surface to place it on
                raise
            raise HeadfitError(e.message.replace(tol, f"(tolerance {wide:g} mm for a required landmark)"),
                               path=self.where) from None
        P = self.lift_cylindrical(name, q) if method == "cylindrical" else self.lift_texture(name, q)
        return P, (f"required landmark {warn} (beyond the {self.snap_mm:g} mm snap tolerance; a required "
                   f"landmark is placed up to {wide:g} mm away)")

    def distance_to_measured(self, P) -> float:
        """Distance (scan units) in 3D from ``P`` to the nearest measured (not hole-fill) triangle."""
        if not self.measured.any():
            raise HeadfitError("the target mesh has no measured triangles", path=self.where)
        q, _ = closest_surface_points(self.v, self.f[self.measured], np.asarray(P, float)[None])
        return float(np.linalg.norm(q[0] - P))


def lift_landmarks(target, lm, method: str = "cylindrical", required=REQUIRED, snap_mm: float = SNAP_MM,
                   lifter: Lifter | None = None):
    """Lift 2D landmarks on the reflectance image to 3D points on the target mesh.

    Parameters
    ----------
    target : TargetMesh-like
        ``vertices``, ``faces``, ``uv``, ``texture`` (optional ``synthetic``, ``units``).
    lm : Landmarks
        The clicks (pixel convention of DEVELOPERS.md, in the image that ``target.uv`` maps).
    method : {"cylindrical", "texture"}
        The paper's cylindrical projection (eqs 1–2) or the direct texture-space lookup.
    required : sequence of str
        Landmarks that must be present (by default the eye corners and the upper lip,
        :data:`landmarks.names.REQUIRED`: a missing hairline is estimated at adaptation).
    snap_mm : float
        Tolerance for snapping landmarks that fall on holes.

    Returns
    -------
    points3d : dict of str to (3,) ndarray
        In the target's frame and units.
    warnings : list of str
        Snapped landmarks, suspected left/right swaps, and the optional landmarks dropped:
        a landmark not in ``required`` that does not lift (on a hole, off the scan, beyond the
        silhouette — a jaw-contour point, say) is left out with a warning naming it; only the
        required ones can stop a run.

    Raises
    ------
    HeadfitError
        A required landmark missing, outside the image or on a hole beyond the tolerance; one
        line naming the landmark and the file.
    """
    if method not in ("cylindrical", "texture"):
        raise HeadfitError(f"unknown lifting method {method!r} (expected 'cylindrical' or 'texture')")
    where = lm.where() if hasattr(lm, "where") else None
    if lifter is None:
        lifter = Lifter(target, snap_mm=snap_mm, where=where)
    warnings = check_landmarks(lm, lifter.width, lifter.height, required=required, optional_outside_ok=True)
    out, dropped = {}, []
    for name, xy in lm.points.items():
        if not in_image(xy, lifter.width, lifter.height):  # an optional one (required ones were checked)
            dropped.append(f"{name} (outside the image)")
            continue
        try:
            P, w = lifter.lift_required(name, xy, method) if name in required else lifter.lift(name, xy, method)
        except HeadfitError as e:
            if name in required:
                raise
            dropped.append(f"{name} ({e.message.rsplit(': ', 1)[0]})")  # without the advice to move it
            continue
        out[name] = P
        if w:
            warnings.append(w)
    if dropped:
        warnings.append(f"{len(dropped)} optional landmarks that do not lift were left out: {'; '.join(dropped)}")
    return out, warnings


def check_points3d(target, points: dict, required=REQUIRED, snap_mm: float = SNAP_MM, where=None):
    """Check 3D landmarks (a 3D landmark file, already in the target's units) against F*.

    Nothing is lifted or moved: each point is kept as given if it lies within ``snap_mm`` of F*
    (hole fills included, measured in 3D to the closest surface point).

    Parameters
    ----------
    target : TargetMesh-like
        ``vertices``, ``faces`` and optionally ``units``.
    points : dict of str to (3,) array
        In the target's frame and units.
    required : sequence of str
        Names that must be present and on the scan.
    snap_mm : float
        How far from F* a point may be (millimetres).
    where : str, optional
        The landmark file, for messages.

    Returns
    -------
    points3d : dict of str to (3,) ndarray
        The points on the scan, unchanged.
    warnings : list of str
        One naming the optional points left out and their distances, if any.

    Raises
    ------
    HeadfitError
        A required point missing, or farther than ``snap_mm`` from F* (naming it and the distance).
    """
    missing = [n for n in required if n not in points]
    if missing:
        more = f" (and {len(missing) - 1} more: {', '.join(missing[1:])})" if len(missing) > 1 else ""
        raise HeadfitError(f"required landmark {missing[0]} is missing{more}", path=where)
    if not points:
        return {}, []
    units = getattr(target, "units", "mm") or "mm"
    names = list(points)
    x = np.array([np.asarray(points[n], float) for n in names])
    q, _ = closest_surface_points(target.vertices, target.faces, x)
    dist = np.linalg.norm(q - x, axis=1) * mm_per_unit(units)
    out, dropped = {}, []
    for n, p, d in zip(names, x, dist):
        if d <= snap_mm:
            out[n] = p
        elif n in required:
            raise HeadfitError(f"landmark {n} is {d:.1f} mm from the scan's surface (tolerance {snap_mm:g} mm): "
                               "is the file in the scan's frame and units?", path=where)
        else:
            dropped.append(f"{n} ({d:.1f} mm)")
    warnings = []
    if dropped:
        warnings.append(f"{len(dropped)} 3D landmarks farther than {snap_mm:g} mm from the scan were "
                        f"left out: {', '.join(dropped)}")
    return out, warnings


# --------------------------------------------------------------------------- prototypes


@dataclass
class _Projected:
    vertices: np.ndarray
    faces: np.ndarray
    uv: np.ndarray
    image_size: tuple
    front: np.ndarray
    up: np.ndarray
    units: str = "mm"
    texture: None = None
    synthetic: None = None


def mark_from_render(vertices, faces, points2d, camera, size, method: str = "texture",
                     required=(), units: str = "mm"):
    """Lift landmarks clicked on a rendered image of a mesh (a bring-your-own prototype).

    As the paper does for the prototype F (section 4.1): the texture coordinates of every vertex
    in the landmark image come from the projection that rendered it, then the same lifting
    (cylindrical projection + barycentric interpolation, eqs 1–2) gives the 3D points. Only the
    triangles facing the camera and in front are considered (the hidden back of the head also
    projects onto the image).

    The default ``method="texture"`` looks the click up in the camera's own projection, which is
    what the image shows. ``"cylindrical"`` (the paper's eqs 1–2) gives the same points (tested
    on the default prototype from the front and at 35°); where layers overlap in the image (lids
    over the eye socket) the mark shows several times in the cylinder and the layer nearest the
    viewer wins, as the image showed it.

    Parameters
    ----------
    vertices, faces : arrays
        The mesh that was rendered.
    points2d : dict of str to (x, y)
        Pixel positions in the rendered image.
    camera : object with ``project(points, width, height) -> (xy, depth)`` and ``basis()``
        ``prototype.render.Camera`` (``render(..., return_camera=True)`` returns it).
    size : (width, height)
        Size of the rendered image.

    Returns
    -------
    points3d, warnings : as :func:`lift_landmarks`.
    """
    v = np.asarray(vertices, float)
    f = np.asarray(faces, np.int64)
    w, h = size
    xy, depth = camera.project(v, w, h)
    r, u, fwd = camera.basis()
    # keep the layer the image shows: faces towards the camera that a pixel ray of the image
    # hits first, or whose centre the camera sees (triangles smaller than a pixel), so the uv
    # map is one-to-one where we look (the hidden back of the head projects there too)
    to_cam = -np.asarray(fwd, float)
    n = face_normals(v, f)
    cen = v[f].mean(1)
    eye = np.asarray(camera.eye, float)
    facing = np.einsum("ij,ij->i", n, eye - cen) > 0
    keep = facing & _seen_faces(v, f, camera, w, h)
    uv = np.column_stack([xy[:, 0] / w, 1 - xy[:, 1] / h])
    proj = _Projected(vertices=v, faces=f[keep], uv=uv, image_size=(w, h), front=to_cam, up=np.asarray(u, float),
                      units=units)
    return lift_landmarks(proj, Landmarks(image="render.png", points=dict(points2d)), method=method,
                          required=required)


def _seen_faces(v, f, camera, w, h):
    """Faces hit first by a pixel ray of the camera, or whose centre the camera sees."""
    scene = RayScene(v, f)
    seen = np.zeros(len(f), bool)
    o, d = camera.rays(int(w), int(h))
    tri = scene.first(o, d, barycentric=False)[0]
    seen[tri[tri >= 0]] = True
    eye = np.asarray(camera.eye, float)
    dc = v[f].mean(1) - eye
    dc /= np.linalg.norm(dc, axis=1, keepdims=True)
    tri = scene.first(np.broadcast_to(eye, dc.shape), dc, barycentric=False)[0]
    seen[tri == np.arange(len(f))] = True
    return seen
