"""Range scan → target mesh F* (Zhang, Sim & Tan, section 3 and Fig. 1).

"The range map can be transformed into a set of 3D points. After Delaunay triangulation of the
point set and [...] post-processing to fill holes and to remove noise, a triangular mesh
representing the facial surface is generated." The paper's post-processing was interactive;
here it is automatic:

1. drop spikes (samples far from every neighbour) and isolated samples;
2. optional light smoothing along the view ray that keeps detail (bilateral weights);
3. fill interior holes up to a size limit (biharmonic, :mod:`adapt.scan.holes`);
4. triangulate the samples in the grid's 2D domain — ``method="delaunay"`` runs scipy's
   Delaunay on the pixel positions and drops triangles that are not lattice cells (they span
   missing data); ``method="grid"`` (default) produces the same lattice triangulation directly,
   two triangles per cell of four valid samples (one for three), which is much faster;
5. remove triangles that span depth discontinuities (an edge much longer than the sampling
   spacing) or graze the view direction, then small components (joined by edges: an island
   touching the surface at one vertex is still an island);
6. texture coordinates of every vertex from the range↔reflectance registration;
7. fill in 3D the interior holes the grid fill left open or had to undo (a laser's shadow
   round the side of the nose, whose grid patch would be steep): a fair mesh-space fill,
   :func:`adapt.scan.holes.fill_interior_holes`.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from headfit.errors import HeadfitError
from headfit.units import mm_per_unit
from adapt.scan.holes import (HoleReport, face_components, fill_grid_holes, fill_interior_holes, fill_mesh_holes,
                              interior_loops)
from adapt.scan.folder import Scan
from adapt.scan.rangeio import write_mesh_obj, write_mesh_ply
from headfit.rays import RayScene
from headfit.triangles import barycentric, centroid_columns, corner_columns, corner_normals, face_normals, row_norms


@dataclass
class TargetMesh:
    """F* of the paper: the clean, textured scan mesh (scan frame and units)."""

    vertices: np.ndarray  # (N, 3) float64
    faces: np.ndarray  # (M, 3) int64, consistently oriented, normals towards the scanner
    uv: np.ndarray  # (N, 2) texture coords into `texture`
    texture: np.ndarray  # (H, W, 3) float32 = the reflectance
    synthetic: np.ndarray  # (N,) bool, True for hole-fill vertices
    units: str = "mm"
    report: dict = field(default_factory=dict)
    grid_index: np.ndarray | None = None  # (N, 2) int (row, col) of each vertex in the range grid; -1 for 3D fills
    texture_valid: np.ndarray | None = None  # (H, W) bool: texels with a colour (a depth camera's registered pixels)

    def ray_scene(self):
        """Embree scene of this mesh (scan frame), built on first use and kept: landmark lifting
        and the local fit cast against the same F* (:class:`headfit.rays.RayScene`)."""
        s = self.__dict__.get("_ray_scene")
        if s is None or s[0] is not self.vertices or s[1] is not self.faces:
            s = (self.vertices, self.faces, RayScene(self.vertices, self.faces, robust=True))
            self.__dict__["_ray_scene"] = s
        return s[2]

    def __getstate__(self):  # the Embree scene is rebuilt on demand, never pickled
        state = dict(self.__dict__)
        state.pop("_ray_scene", None)
        return state

    def unit_normals(self) -> np.ndarray:
        """Unit triangle normals (M, 3), towards the scanner."""
        n = face_normals(self.vertices, self.faces)
        return n / np.maximum(row_norms(n, keepdims=True), 1e-300)


DEFAULTS = dict(
    method="grid",  # "grid" | "delaunay"
    max_edge=6.0,  # discontinuity: longest edge > max_edge × sampling spacing
    max_angle=80.0,  # grazing: angle between the triangle normal and the view ray, degrees
    spike=4.0,  # spike: farther than spike × spacing from every neighbouring sample
    min_component=0.01,  # drop components with fewer than this fraction of the largest one's triangles
    min_component_triangles=200,  # ... or fewer triangles than this (the largest is always kept)
    fill_holes=True,
    max_hole_area=2500.0,  # mm² — larger interior holes stay open (eyes, nostrils fit)
    max_fill_diameter=60.0,  # mm — extent of the largest interior hole filled in 3D
    smooth=0,  # bilateral smoothing iterations along the view ray
    smooth_sigma=1.0,  # × spacing: depth differences well above this are detail, not noise
    camera=None,  # scanner position (scan frame); None = from scan.json or guessed
)


def _neighbour_shifts(P: np.ndarray, dr: int, dc: int) -> np.ndarray:
    """P shifted so out[r, c] = P[r + dr, c + dc] (NaN outside)."""
    R, C = P.shape[:2]
    out = np.full_like(P, np.nan)

    def span(d, n):  # (destination, source) slices along one axis
        return (slice(0, n - d), slice(d, n)) if d >= 0 else (slice(-d, n), slice(0, n + d))

    (rd, rs), (cd, cs) = span(dr, R), span(dc, C)
    out[rd, cd] = P[rs, cs]
    return out


_N8 = [(-1, -1), (-1, 0), (-1, 1), (0, -1), (0, 1), (1, -1), (1, 0), (1, 1)]


def _grid_edges_sq(points: np.ndarray):
    """Squared lengths of the 4 forward lattice edges: (dr, dc) -> (R', C') arrays (NaN if invalid)."""
    out = {}
    for dr, dc in ((0, 1), (1, 0), (1, 1), (1, -1)):
        a = points[: points.shape[0] - dr, max(0, -dc) : points.shape[1] - max(0, dc)]
        b = points[dr:, max(0, dc) : points.shape[1] - max(0, -dc) if dc < 0 else None]
        d = a - b
        out[(dr, dc)] = np.einsum("rck,rck->rc", d, d)
    return out


def grid_spacing(points: np.ndarray, edges_sq=None) -> float:
    """Median distance between horizontally/vertically adjacent valid samples."""
    e = edges_sq or _grid_edges_sq(points)
    d = np.concatenate([e[(0, 1)][::2].ravel(), e[(1, 0)][::2].ravel()])
    d = d[np.isfinite(d)]
    if d.size == 0:
        return 1.0
    s = float(np.sqrt(np.median(d)))
    return s if s > 0 else 1.0


def remove_spikes(points: np.ndarray, valid: np.ndarray, threshold: float, edges_sq=None) -> np.ndarray:
    """Valid mask without spikes: samples farther than ``threshold`` from all 8 neighbours.

    Isolated samples (no valid neighbour) go too. A sample on the edge of a depth jump keeps
    its neighbours on its own side, so real discontinuities survive.
    """
    e = edges_sq or _grid_edges_sq(points)
    R, C = valid.shape
    best = np.full((R, C), np.inf)
    for (dr, dc), d in e.items():
        d = np.where(np.isnan(d), np.inf, d)
        c0, c1 = max(0, -dc), C - max(0, dc)  # columns of the first end
        np.fmin(best[: R - dr, c0:c1], d, out=best[: R - dr, c0:c1])
        np.fmin(best[dr:, c0 + dc : c1 + dc], d, out=best[dr:, c0 + dc : c1 + dc])
    return valid & (best <= threshold * threshold)


def smooth_along_rays(points, valid, view_dirs, sigma, iterations=1):
    """Bilateral smoothing of the range along the view ray: keeps edges and fine detail."""
    P = points.copy()
    for _ in range(iterations):
        acc = np.zeros(valid.shape)
        wsum = np.zeros(valid.shape)
        for dr, dc in _N8:
            Q = _neighbour_shifts(P, dr, dc)
            d = np.einsum("rck,rck->rc", Q - P, view_dirs)
            ok = np.isfinite(d)
            w = np.where(ok, np.exp(-0.5 * (np.where(ok, d, 0) / sigma) ** 2), 0.0)
            acc += w * np.where(ok, d, 0)
            wsum += w
        step = acc / (1.0 + wsum)  # the sample itself has weight 1
        P = P + view_dirs * step[..., None]
        P[~valid] = np.nan
    return P


def _camera_position(scan: Scan, points: np.ndarray, valid: np.ndarray, given):
    """Scanner position in the scan frame, or None for an orthographic view along +z."""
    if given is not None:
        return np.asarray(given, dtype=np.float64)
    cam = scan.meta.get("camera", {}) if isinstance(scan.meta.get("camera"), dict) else {}
    if "position" in cam:
        return np.asarray(cam["position"], dtype=np.float64)
    if cam.get("model") == "pinhole" or str(scan.meta.get("projection", {}).get("type", "")) == "pinhole":
        return np.zeros(3)
    p = points[valid]
    c = p.mean(axis=0)
    ext = np.linalg.norm(p.max(axis=0) - p.min(axis=0))
    # Scanners put the origin at the optical centre: then the points lie far from it.
    return np.zeros(3) if np.linalg.norm(c) > 1.5 * ext else None


def _lattice_faces(ok: np.ndarray, P: np.ndarray) -> np.ndarray:
    """Two triangles per 2x2 cell of valid samples (shorter 3D diagonal), one for three.

    Winding: counter-clockwise in (column, −row), i.e. facing a camera that looks along −z
    with +y up.
    """
    R, C = ok.shape
    idx = np.arange(R * C).reshape(R, C)
    a, b, c, d = idx[:-1, :-1], idx[:-1, 1:], idx[1:, :-1], idx[1:, 1:]  # a b / c d
    oa, ob, oc, od = ok[:-1, :-1], ok[:-1, 1:], ok[1:, :-1], ok[1:, 1:]
    full = oa & ob & oc & od
    Pf = P.reshape(-1, 3)
    # choose the shorter diagonal for full cells (better triangles on curved surfaces)
    dad = row_norms(Pf[a[full]] - Pf[d[full]])
    dbc = row_norms(Pf[b[full]] - Pf[c[full]])
    use_ad = dad <= dbc
    fa, fb, fc, fd = a[full], b[full], c[full], d[full]
    t1 = np.where(use_ad[:, None], np.stack([fa, fc, fd], 1), np.stack([fa, fc, fb], 1))
    t2 = np.where(use_ad[:, None], np.stack([fa, fd, fb], 1), np.stack([fb, fc, fd], 1))
    tris = [t1, t2]
    three = (oa.astype(int) + ob + oc + od == 3)
    for miss, tri in (
        (~oa, (b, c, d)),
        (~ob, (a, c, d)),
        (~oc, (a, d, b)),
        (~od, (a, c, b)),
    ):
        m = three & miss
        tris.append(np.stack([t[m] for t in tri], 1))
    return np.concatenate(tris).astype(np.int64)


def _delaunay_faces(ok: np.ndarray) -> np.ndarray:
    """scipy Delaunay of the valid samples' pixel positions; only lattice-sized triangles kept."""
    from scipy.spatial import Delaunay  # lazy: scipy.spatial is heavy and only the delaunay method needs it

    R, C = ok.shape
    rr, cc = np.nonzero(ok)
    if len(rr) < 3:
        return np.zeros((0, 3), np.int64)
    # a tiny deterministic jitter breaks the lattice's co-circular degeneracy
    rng = np.random.default_rng(0)
    xy = np.stack([cc, -rr], 1).astype(np.float64) + rng.uniform(-1e-4, 1e-4, (len(rr), 2))
    tri = Delaunay(xy)
    s = tri.simplices
    q = xy[s]
    e = np.stack([q[:, 1] - q[:, 0], q[:, 2] - q[:, 1], q[:, 0] - q[:, 2]], 1)
    longest = np.abs(e).max(axis=(1, 2))
    s = s[longest < 1.5]  # a lattice cell's triangle spans at most one step in x and y
    q = xy[s]
    a, b = q[:, 1] - q[:, 0], q[:, 2] - q[:, 0]
    cw = a[:, 0] * b[:, 1] - a[:, 1] * b[:, 0] < 0
    s[cw] = s[cw][:, [0, 2, 1]]
    flat = rr * C + cc
    return flat[s].astype(np.int64)


def bad_triangles(P: np.ndarray, faces: np.ndarray, spacing: float, max_edge: float, max_angle: float, camera):
    """Mask of triangles spanning a depth discontinuity or grazing the view ray."""
    # coordinate by coordinate (contiguous 1-D arrays; the same sums, in the same order, as
    # the row-wise .sum(1) / np.linalg.norm they replace)
    a, b, c = corner_columns(P, faces)

    def sq(x, y):
        d = [y[k] - x[k] for k in range(3)]
        return d[0] * d[0] + d[1] * d[1] + d[2] * d[2]

    longest = np.sqrt(np.maximum(np.maximum(sq(a, b), sq(b, c)), sq(c, a)))
    n = corner_normals(a, b, c)
    if camera is None:
        view = [np.zeros(len(faces)), np.zeros(len(faces)), np.ones(len(faces))]
    else:
        view = [camera[k] - (a[k] + b[k] + c[k]) / 3.0 for k in range(3)]
    dot = n[0] * view[0] + n[1] * view[1] + n[2] * view[2]
    nn = np.sqrt(n[0] * n[0] + n[1] * n[1] + n[2] * n[2])
    nv = np.sqrt(view[0] * view[0] + view[1] * view[1] + view[2] * view[2])
    cosang = np.abs(dot) / np.maximum(nn * nv, 1e-300)
    return (longest > max_edge * spacing) | (cosang < np.cos(np.radians(max_angle)))


def drop_small_components(faces: np.ndarray, min_fraction: float, min_triangles: int = 0):
    """Faces of the components (joined through shared edges) holding at least ``min_fraction``
    of the largest component's faces and at least ``min_triangles``; and #removed components.

    Components are edge-connected: through shared vertices, the 2–25-triangle islands a range
    grid leaves beside its dropouts hang on to the surface by a corner and were kept.
    """
    if len(faces) == 0:
        return faces, 0
    lab = face_components(faces)
    counts = np.bincount(lab)
    keep_comp = (counts >= min_fraction * counts.max()) & (counts >= min_triangles)
    keep_comp[np.argmax(counts)] = True
    removed = int((~keep_comp).sum())
    return faces[keep_comp[lab]], removed


def uv_from_pixels(xy: np.ndarray, width: int, height: int) -> np.ndarray:
    """Pixel coordinates → texture coordinates (u = x/W, v = 1 − y/H)."""
    return np.stack([xy[:, 0] / width, 1.0 - xy[:, 1] / height], axis=1)


def build_target(scan: Scan, **options) -> TargetMesh:
    """Mesh a scan into the clean, textured target mesh F*.

    Parameters
    ----------
    scan : Scan
        From :func:`adapt.scan.folder.load_scan`.
    **options
        ``method`` ("grid" default, or "delaunay"), ``max_edge`` (× spacing, 6), ``max_angle``
        (degrees, 80), ``spike`` (× spacing, 4), ``min_component`` (fraction of the largest
        component's triangles, 0.01), ``min_component_triangles`` (200), ``fill_holes`` (True),
        ``max_hole_area`` (mm², 2500), ``max_fill_diameter`` (mm, 60: interior holes filled in
        3D), ``smooth`` (iterations, 0), ``smooth_sigma`` (× spacing, 1), ``camera`` (scanner
        position or None).

    Returns
    -------
    TargetMesh
    """
    unknown = set(options) - set(DEFAULTS)
    if unknown:
        raise TypeError(f"unknown build_target options: {', '.join(sorted(unknown))}")
    opt = {**DEFAULTS, **options}
    t0 = time.perf_counter()
    if scan.mesh is not None:
        return _build_from_mesh(scan, opt, t0)
    R, C = scan.valid.shape
    samples_in = int(scan.valid.sum())
    edges_sq = _grid_edges_sq(scan.points)
    spacing = grid_spacing(scan.points, edges_sq)
    P, valid, camera = _clean_samples(scan, opt, spacing, edges_sq)
    holes = _fill_holes(P, valid, opt, spacing, mm_per_unit(scan.units))
    P = holes.points
    faces = _triangulate(valid | holes.synthetic, P, opt["method"])
    Pf = P.reshape(-1, 3)
    bad = bad_triangles(Pf, faces, spacing, opt["max_edge"], opt["max_angle"], camera)
    bad = _reopen_bad_fills(holes, faces, bad)
    n_tri_all = len(faces)
    faces = faces[~bad]
    removed_tri = n_tri_all - len(faces)
    faces, removed_comp = drop_small_components(faces, opt["min_component"], opt["min_component_triangles"])
    removed_comp_tri = n_tri_all - removed_tri - len(faces)
    used, faces = _used_vertices(R * C, faces, scan)
    V = Pf[used]
    rr, cc = np.divmod(used, C)
    H, W = scan.reflectance.shape[:2]
    uv = uv_from_pixels(scan.pixel_coords(rr, cc), W, H)
    faces = _orient_towards_scanner(V, faces, camera)
    synthetic = holes.synthetic.ravel()[used]
    filled_sizes = [int(s) for s in holes.sizes]
    grid_index = np.stack([rr, cc], 1)
    n_grid = len(V)
    V, faces, uv, synthetic, fills = _fill_in_3d(V, faces, uv, synthetic, opt, camera, mm_per_unit(scan.units), spacing)
    grid_index = np.vstack([grid_index, np.full((len(V) - n_grid, 2), -1, grid_index.dtype)])
    report = {
        "samples_in": samples_in,
        "grid": [R, C],
        "vertices": int(len(V)),
        "triangles": int(len(faces)),
        "holes_filled": len(filled_sizes) + fills.count,
        "holes_filled_3d": fills.count,
        "largest_hole": max(filled_sizes) if filled_sizes else 0,
        "largest_hole_area": max([float(n * spacing * spacing) for n in filled_sizes] + fills.areas + [0.0]),
        "holes_left_open": int(fills.skipped),
        "synthetic_vertices": int(synthetic.sum()),
        "removed_spikes": int(samples_in - int(valid.sum())),
        "removed_triangles": int(removed_tri),
        "removed_components": int(removed_comp),
        "removed_component_triangles": int(removed_comp_tri),
        "spacing": spacing,
        "method": opt["method"],
        "units": scan.units,
        "seconds": time.perf_counter() - t0,
    }
    return TargetMesh(V.astype(np.float64), faces, uv, scan.reflectance, synthetic, scan.units, report, grid_index,
                      getattr(scan, "reflectance_valid", None))


def _fill_in_3d(V, faces, uv, synthetic, opt: dict, camera, mm: float, spacing: float):
    """F* with its interior holes up to ``max_fill_diameter`` filled in 3D (the patches'
    vertices synthetic), and the HoleReport.

    A patch is refused when it is larger than ``max_hole_area``, or when, as a whole, it grazes
    the view ray (its area-weighted mean cosine to the ray below cos(``max_angle`` − 5°); parts
    turned away from the scanner count negative) while its loop spans more
    depth than the discontinuity limit (``max_edge`` × spacing): that is a curtain across a
    depth jump (the cheek behind a nose), not skin the scanner failed to record. A small steep
    slit, where only grazing triangles were dropped, is filled. ``faces`` must already face the
    scanner.
    """
    if not opt["fill_holes"]:
        chosen, skipped = interior_loops(V, faces, np.inf)
        return V, faces, uv, synthetic, HoleReport(skipped=len(chosen) + skipped)
    max_area = opt["max_hole_area"] / (mm * mm)
    # a patch must be seen, on the whole, well inside the angle at which single triangles are
    # dropped: a fair fill of a deep fold seen edge-on (an eye socket in a profile scan) is off
    # the skin by millimetres, and so is a curtain across a jump
    cos_fill = np.cos(np.radians(opt["max_angle"] - 5.0))

    def accept(P, T, n_loop):  # P: the loop's n_loop vertices first, then the patch's new ones
        n = face_normals(P, T)
        cen = P[T].mean(axis=1)
        view = np.broadcast_to([0.0, 0.0, 1.0], cen.shape) if camera is None else camera - cen
        area2 = row_norms(n)
        cos = np.einsum("ij,ij->i", n, view) / np.maximum(area2 * row_norms(view), 1e-300)
        total = 0.5 * float(area2.sum())
        if total > max_area:
            return False
        if float(np.sum(area2 * cos)) >= cos_fill * 2.0 * total:
            return True
        loop = P[:n_loop]
        depth = loop[:, 2] if camera is None else row_norms(loop - camera)
        return float(depth.max() - depth.min()) <= opt["max_edge"] * spacing

    V2, F2, uv2, synth, rep = fill_interior_holes(V, faces, opt["max_fill_diameter"] / mm, uv=uv, accept=accept)
    synth[: len(V)] = synthetic
    return V2, F2, uv2, synth, rep


def _clean_samples(scan: Scan, opt: dict, spacing: float, edges_sq):
    """The range grid without its spikes (NaN there), smoothed along the view rays when asked:
    ``(points, valid, camera)``."""
    P0, valid0 = scan.points, scan.valid
    valid = remove_spikes(P0, valid0, opt["spike"] * spacing, edges_sq)
    P = P0
    if int(valid0.sum()) - int(valid.sum()):
        P = P0.copy()
        P[~valid] = np.nan
    camera = _camera_position(scan, P0, valid0, opt["camera"])
    if opt["smooth"]:
        if camera is None:
            view_dirs = np.broadcast_to([0.0, 0.0, 1.0], P.shape)
        else:
            view_dirs = camera - np.nan_to_num(P)
            view_dirs = view_dirs / np.maximum(np.linalg.norm(view_dirs, axis=-1, keepdims=True), 1e-300)
        P = smooth_along_rays(P, valid, view_dirs, opt["smooth_sigma"] * spacing, int(opt["smooth"]))
    return P, valid, camera


@dataclass
class _GridHoles:
    """The range grid after hole filling: its points, which samples are fills (``synthetic``),
    each fill's hole label (0: a scanned sample; None when nothing was filled), the filled
    holes' sizes in samples and how many holes were left open."""

    points: np.ndarray
    synthetic: np.ndarray
    labels: np.ndarray | None
    sizes: list
    skipped: int


def _fill_holes(P, valid, opt: dict, spacing: float, mm: float) -> _GridHoles:
    """Fill the grid's interior holes up to ``max_hole_area`` (mm², ``mm`` = mm per scan unit)."""
    if not opt["fill_holes"]:
        return _GridHoles(P, np.zeros(valid.shape, bool), None, [], 0)
    max_px = int(opt["max_hole_area"] / (mm * mm) / (spacing * spacing))
    P, labels, hrep = fill_grid_holes(P, valid, max_px)
    return _GridHoles(P, labels > 0, labels, list(hrep.filled), hrep.skipped)


def _triangulate(ok, P, method: str) -> np.ndarray:
    """Triangles over the grid samples ``ok`` by ``method`` ("grid" or "delaunay")."""
    if method == "grid":
        return _lattice_faces(ok, P)
    if method == "delaunay":
        return _delaunay_faces(ok)
    raise HeadfitError(f"unknown meshing method {method!r} (grid or delaunay)")


def _reopen_bad_fills(holes: _GridHoles, faces, bad):
    """``bad`` with every triangle touching a fill that made discontinuity or grazing triangles:
    such a fill interpolated across a jump (e.g. behind the nose in a profile scan), so its
    hole is put back (``holes`` updated in place)."""
    labels, synth = holes.labels, holes.synthetic
    if labels is None or not synth.any():
        return bad
    label_of_face = labels.ravel()[faces]
    rejected = np.unique(label_of_face[bad[:, None] & (label_of_face > 0)])
    rejected = rejected[rejected > 0]
    if len(rejected):
        back = np.isin(labels, rejected)
        synth &= ~back
        touch = back.ravel()[faces].any(axis=1)
        bad |= touch
        counts = np.bincount(labels.ravel())
        counts[rejected] = 0
        holes.sizes = [int(c) for c in counts[1:] if c > 0]
        holes.skipped += len(rejected)
    return bad


def _used_vertices(n_samples: int, faces, scan: Scan):
    """The grid samples the triangles use (sorted) and the triangles renumbered onto them."""
    in_use = np.zeros(n_samples, bool)
    in_use[faces.ravel()] = True
    used = np.flatnonzero(in_use)
    if len(used) == 0:
        raise HeadfitError("no triangles left after cleaning (scan too sparse or too noisy)", path=scan.files.get("range"))
    remap = np.full(n_samples, -1, np.int64)
    remap[used] = np.arange(len(used))
    return used, remap[faces]


def _orient_towards_scanner(V, faces, camera):
    """``faces``, flipped whole when their normals look away from the scanner: the lattice
    winding faces +z in a y-up frame, a mirrored frame or one looking the other way flips it."""
    n = face_normals(V, faces)
    if camera is None:
        view = np.array([0.0, 0.0, 1.0])
    else:  # camera − centroids (the same values as from V[faces])
        cen = centroid_columns(corner_columns(V, faces))
        view = np.column_stack([camera[k] - cen[k] for k in range(3)])
    if np.sum(n * view) < 0:
        faces = faces[:, [0, 2, 1]]
    return faces


def _build_from_mesh(scan: Scan, opt: dict, t0: float) -> TargetMesh:
    """Mesh scans: clean (degenerate/duplicate faces, unused vertices, small parts), fill holes."""
    m = scan.mesh
    V = np.asarray(m.vertices, dtype=np.float64)
    F = np.asarray(m.faces, dtype=np.int64)
    uv = np.asarray(m.uv, dtype=np.float64)
    n_in = len(F)
    if F.min() < 0 or F.max() >= len(V):
        raise HeadfitError("face indices out of range", path=scan.files.get("range"))
    degenerate = (F[:, 0] == F[:, 1]) | (F[:, 1] == F[:, 2]) | (F[:, 0] == F[:, 2])
    area2 = row_norms(face_normals(V, F))
    degenerate |= area2 <= 1e-12 * max(float(np.median(area2)), 1e-300)
    F = F[~degenerate]
    srt = np.sort(F, axis=1)
    _, first = np.unique(srt, axis=0, return_index=True)
    F = F[np.sort(first)]
    removed_tri = n_in - len(F)
    F, removed_comp = drop_small_components(F, opt["min_component"], opt["min_component_triangles"])
    removed_comp_tri = n_in - removed_tri - len(F)
    used = np.unique(F)
    remap = np.full(len(V), -1, np.int64)
    remap[used] = np.arange(len(used))
    V, F, uv = V[used], remap[F], uv[used]
    synthetic = np.zeros(len(V), bool)
    sizes: list[int] = []
    areas: list[float] = []
    skipped = 0
    if opt["fill_holes"] and len(F):
        mm = mm_per_unit(scan.units)
        # a hole of area A has a perimeter of about 2·sqrt(pi·A)
        max_per = 2.0 * np.sqrt(np.pi * opt["max_hole_area"]) / mm
        V, F, uv, synthetic, hrep = fill_mesh_holes(V, F, max_per, uv=uv)
        sizes, skipped, areas = hrep.filled, hrep.skipped, hrep.areas
    report = {
        "samples_in": int(len(m.vertices)),
        "vertices": int(len(V)),
        "triangles": int(len(F)),
        "holes_filled": len(sizes),
        "largest_hole": max(sizes) if sizes else 0,
        "largest_hole_area": max(areas) if areas else 0.0,
        "holes_left_open": int(skipped),
        "synthetic_vertices": int(synthetic.sum()),
        "removed_spikes": 0,
        "removed_triangles": int(removed_tri),
        "removed_components": int(removed_comp),
        "removed_component_triangles": int(removed_comp_tri),
        "method": "mesh",
        "units": scan.units,
        "seconds": time.perf_counter() - t0,
    }
    return TargetMesh(V, F, uv, scan.reflectance, synthetic, scan.units, report)


def write_target(target: TargetMesh, path) -> None:
    """Write F* as ``.ply`` (binary, per-vertex s, t and colours) or ``.obj`` (+ .mtl + .png)."""
    path = Path(path)
    ext = path.suffix.lower()
    if ext == ".ply":
        write_mesh_ply(path, target.vertices, target.faces, uv=target.uv, colors=sample_texture(target.texture, target.uv))
    elif ext == ".obj":
        write_mesh_obj(path, target.vertices, target.faces, uv=target.uv, texture=target.texture)
    else:
        raise HeadfitError("output must be .ply or .obj", path=path)


def sample_texture(texture: np.ndarray, uv: np.ndarray) -> np.ndarray:
    """Bilinear texture lookup at texture coordinates (u = x/W, v = 1 − y/H)."""
    H, W = texture.shape[:2]
    x = np.clip(uv[:, 0] * W - 0.5, 0, W - 1)
    y = np.clip((1.0 - uv[:, 1]) * H - 0.5, 0, H - 1)
    x0 = np.minimum(np.floor(x).astype(np.int64), W - 2 if W > 1 else 0)
    y0 = np.minimum(np.floor(y).astype(np.int64), H - 2 if H > 1 else 0)
    x1, y1 = np.minimum(x0 + 1, W - 1), np.minimum(y0 + 1, H - 1)
    fx, fy = (x - x0)[:, None], (y - y0)[:, None]
    t = texture
    return (
        t[y0, x0] * (1 - fx) * (1 - fy) + t[y0, x1] * fx * (1 - fy) + t[y1, x0] * (1 - fx) * fy + t[y1, x1] * fx * fy
    ).astype(np.float32)


def texture_at_hits(vertices, faces, uv, texture, tri, loc) -> np.ndarray:
    """(n, 3) float32 colour of ``texture`` where rays hit a mesh (``tri``, ``loc``: the
    triangle and point of each first hit, as :meth:`adapt.fit.intersect.TargetIntersector.first_hits`
    gives them): each hit's texture coordinates by its barycentrics in its triangle, then
    :func:`sample_texture`. A miss (``tri`` −1) gets some colour: mask it with ``tri >= 0``."""
    f = np.asarray(faces, np.int64)[np.maximum(tri, 0)]
    bary = barycentric(np.nan_to_num(loc), np.asarray(vertices, float)[f])
    st = np.einsum("nk,nkc->nc", bary, np.asarray(uv, float)[f])
    return sample_texture(np.asarray(texture, np.float32), st)


__all__ = ["TargetMesh", "build_target", "write_target", "sample_texture", "texture_at_hits", "DEFAULTS", "grid_spacing",
           "bad_triangles"]
