"""Automatic hole filling for the target mesh (the paper, section 3, did it interactively).

Two variants, both faired with a biharmonic (thin-plate) fill so a patch meets the surrounding
surface with matching slope rather than as a flat lid:

* :func:`fill_grid_holes` — range grids: interior connected components of invalid samples (not
  touching the grid border, so the outer border stays open) up to a size limit get their X, Y, Z
  from minimising the squared discrete Laplacian over the hole and its first ring, with the known
  samples fixed. The filled samples are then meshed like the measured ones.
* :func:`fill_mesh_holes` — mesh scans: boundary loops other than each component's outer border
  up to a perimeter limit are triangulated (Delaunay of the loop plus interior points in the loop's
  best-fit plane) and the new interior vertices are faired the same way.
"""

from __future__ import annotations

import functools
from dataclasses import dataclass, field

import numpy as np
import scipy.linalg
import scipy.sparse as sp
from scipy import ndimage
from scipy.sparse.csgraph import connected_components

from headfit.laplacian import splu_spd


@dataclass
class HoleReport:
    """What hole filling did."""

    filled: list = field(default_factory=list)  # sizes: missing samples (grids), boundary vertices (meshes)
    skipped: int = 0  # interior holes left open (too large, or rejected afterwards)
    areas: list = field(default_factory=list)  # areas of the filled holes, scan units²

    @property
    def count(self) -> int:
        return len(self.filled)

    @property
    def largest(self) -> int:
        return max(self.filled) if self.filled else 0


_CROSS = ((0, 1), (0, -1), (1, 0), (-1, 0))


def _grid_laplacian(usable: np.ndarray, rows_mask: np.ndarray) -> sp.csr_matrix:
    """Graph Laplacian rows (for pixels in ``rows_mask``) over the 4-neighbour grid of ``usable``."""
    R, C = usable.shape
    rr, cc = np.nonzero(rows_mask)
    row_id = np.arange(len(rr))
    me = rr * C + cc
    ii, jj, vv = [], [], []
    deg = np.zeros(len(rr))
    for dr, dc in _CROSS:
        r2, c2 = rr + dr, cc + dc
        inb = (r2 >= 0) & (r2 < R) & (c2 >= 0) & (c2 < C)
        ok = inb.copy()
        ok[inb] = usable[r2[inb], c2[inb]]
        ii.append(row_id[ok])
        jj.append(r2[ok] * C + c2[ok])
        vv.append(np.ones(ok.sum()))
        deg += ok
    ii.append(row_id)
    jj.append(me)
    vv.append(-deg)
    return sp.csr_matrix(
        (np.concatenate(vv), (np.concatenate(ii), np.concatenate(jj))), shape=(len(rr), R * C)
    )


def grid_hole_labels(valid: np.ndarray, max_samples: int) -> tuple[np.ndarray, np.ndarray, int]:
    """Label the interior holes of a range grid.

    Returns
    -------
    labels : (R, C) int, hole id (1…) on pixels of holes to fill, 0 elsewhere
    sizes : (n + 1,) int, pixel count per hole id
    skipped : int, interior holes larger than ``max_samples``
    """
    lab, n = ndimage.label(~valid)  # 4-connectivity: a hole's 4-neighbours are all valid
    if n == 0:
        return np.zeros(valid.shape, np.int32), np.zeros(1, np.int64), 0
    sizes = np.bincount(lab.ravel(), minlength=n + 1)
    interior = np.ones(n + 1, bool)
    interior[0] = False
    interior[np.unique(np.concatenate([lab[0], lab[-1], lab[:, 0], lab[:, -1]]))] = False
    keep = interior & (sizes <= max_samples)
    skipped = int((interior & ~keep).sum())
    # renumber kept holes 1..k
    new_id = np.zeros(n + 1, np.int32)
    new_id[keep] = np.arange(1, keep.sum() + 1)
    labels = new_id[lab]
    return labels, np.concatenate([[0], sizes[keep]]), skipped


def fill_grid_holes(points: np.ndarray, valid: np.ndarray, max_samples: int, rings: int = 3, data_weight: float = 3.0):
    """Fill interior holes of a range grid by a biharmonic (thin-plate) fill.

    Minimises ``sum (L x)^2`` over the holes and ``rings`` rings of measured samples around
    them, plus ``data_weight · sum (x - measured)^2`` on those rings: a smoothing thin-plate
    spline through the hole's surroundings, so the noise of the few samples next to the hole
    does not tilt the patch. Only the hole samples are replaced; measured ones are kept.

    Parameters
    ----------
    points : (R, C, 3) float
        Range samples, NaN where invalid.
    valid : (R, C) bool
    max_samples : int
        Largest hole (in samples) to fill; larger interior holes stay open.
    rings : int
        Rings of measured samples the fill fits to (softly).
    data_weight : float
        Weight of the measured samples against smoothness.

    Returns
    -------
    filled : (R, C, 3) float64, ``points`` with the holes filled
    labels : (R, C) int, hole id on filled samples (0 elsewhere)
    report : HoleReport
    """
    labels, sizes, skipped = grid_hole_labels(valid, max_samples)
    filled = np.array(points, dtype=np.float64)
    if sizes.size <= 1:
        return filled, labels, HoleReport([], skipped)
    U = labels > 0
    usable = valid | U
    ring = ndimage.binary_dilation(U, iterations=max(int(rings), 1)) & valid
    X_ = U | ring  # unknowns: the holes and the rings they are fitted to
    D = ndimage.binary_dilation(X_) & usable  # where the Laplacian must be small
    L = _grid_laplacian(usable, D).tocsc()
    x_idx = np.flatnonzero(X_.ravel())
    X0 = np.nan_to_num(filled.reshape(-1, 3), nan=0.0)
    X0[np.flatnonzero(U.ravel())] = 0.0
    Xk = X0.copy()
    Xk[x_idx] = 0.0
    rhs = -(L @ Xk)
    Lx = L[:, x_idx]
    w = data_weight * ring.ravel()[x_idx].astype(np.float64)  # soft data term on ring samples
    A = (Lx.T @ Lx + sp.diags(w)).tocsc()
    b = np.asarray(Lx.T @ rhs) + w[:, None] * X0[x_idx]
    # the rings' data terms tie every hole to measured samples, so A is SPD
    x = splu_spd(A).solve(b)  # A is SPD: the symmetric-mode factor, ~25% faster
    hole_in_x = U.ravel()[x_idx]
    filled.reshape(-1, 3)[x_idx[hole_in_x]] = x[hole_in_x]
    return filled, labels, HoleReport([int(s) for s in sizes[1:]], skipped)


# --------------------------------------------------------------------------------------------
# mesh holes
# --------------------------------------------------------------------------------------------
def boundary_loops(faces: np.ndarray) -> list[np.ndarray]:
    """Boundary loops of a triangle mesh as ordered vertex index arrays.

    Boundary edges are directed edges whose reverse is absent. Vertices where several loops meet
    (non-manifold boundary) are resolved by following the first unused outgoing edge.
    """
    f = np.asarray(faces, dtype=np.int64)
    e = np.concatenate([f[:, [0, 1]], f[:, [1, 2]], f[:, [2, 0]]])
    n = int(f.max()) + 1 if len(f) else 0
    key = e[:, 0] * n + e[:, 1]
    rkey = e[:, 1] * n + e[:, 0]
    # one sort finds the reverse of every edge (np.isin sorts both arrays: twice the time)
    order = np.argsort(key, kind="stable")
    pos = np.minimum(np.searchsorted(key[order], rkey), len(key) - 1)
    b = e[key[order][pos] != rkey]
    if len(b) == 0:
        return []
    # follow edges: boundary loops run opposite to the faces' winding, so walk b[:,1] -> b[:,0]
    nxt = {}
    for a, c in b.tolist():
        nxt.setdefault(c, []).append(a)
    loops = []
    used = set()
    for a, c in b.tolist():
        if (a, c) in used:
            continue
        loop = [c]
        cur_a, cur_c = a, c
        used.add((cur_a, cur_c))
        while True:
            loop.append(cur_a)
            cands = [x for x in nxt.get(cur_a, []) if (x, cur_a) not in used]
            if not cands:
                break
            nx = cands[0]
            used.add((nx, cur_a))
            if nx == loop[0]:
                break
            cur_a = nx
        if len(loop) >= 3:
            loops.append(np.array(loop, dtype=np.int64))
    return loops


def _mesh_laplacian(n: int, faces: np.ndarray, dense: bool = False):
    """Uniform graph Laplacian of a triangle mesh (sparse CSR, or ``dense`` (n, n))."""
    f = np.asarray(faces)
    i = np.concatenate([f[:, 0], f[:, 1], f[:, 2], f[:, 1], f[:, 2], f[:, 0]])
    j = np.concatenate([f[:, 1], f[:, 2], f[:, 0], f[:, 0], f[:, 1], f[:, 2]])
    if dense:
        W = np.zeros((n, n))
        W[i, j] = 1.0
        return W - np.diag(W.sum(axis=1))
    W = sp.csr_matrix((np.ones(len(i)), (i, j)), shape=(n, n))
    W.sum_duplicates()
    W.data[:] = 1.0  # duplicates summed: back to adjacency
    return (W - sp.diags(np.asarray(W.sum(axis=1)).ravel())).tocsr()


def _inside_polygon(pts: np.ndarray, poly: np.ndarray) -> np.ndarray:
    """Even-odd test of 2D points against a closed polygon (vectorised over the points)."""
    x, y = pts[:, 0:1], pts[:, 1:2]
    x0, y0 = poly[:, 0][None], poly[:, 1][None]
    x1, y1 = np.roll(poly[:, 0], -1)[None], np.roll(poly[:, 1], -1)[None]
    cross = (y0 > y) != (y1 > y)
    with np.errstate(divide="ignore", invalid="ignore"):
        xi = x0 + (y - y0) * (x1 - x0) / (y1 - y0)
    return (cross & (x < xi)).sum(axis=1) % 2 == 1


def _close_slivers(F: np.ndarray, outer_loops: int) -> np.ndarray:
    """Close 3- and 4-edge gaps a patch leaves where Delaunay missed a loop edge.

    The unconstrained Delaunay of a non-convex loop can miss a boundary edge; the centroid test
    then leaves a tiny gap next to it. Loops are walked against the faces, so a fan in loop
    order has the right orientation.
    """
    loops = [lp for lp in boundary_loops(F) if len(lp) <= 4]
    if not loops or len(boundary_loops(F)) <= outer_loops:
        return F
    extra = []
    edges = None
    for lp in loops:
        if len(set(lp.tolist())) < len(lp):
            continue
        if len(lp) == 4:
            if edges is None:
                e = np.concatenate([F[:, [0, 1]], F[:, [1, 2]], F[:, [2, 0]]])
                edges = set(map(tuple, np.sort(e, axis=1).tolist()))
            if tuple(sorted((int(lp[0]), int(lp[2])))) in edges:  # the diagonal exists elsewhere
                continue
            extra.append([lp[0], lp[2], lp[3]])
        extra.append([lp[0], lp[1], lp[2]])
    if not extra:
        return F
    return np.vstack([F, np.asarray(extra, dtype=np.int64)])


def fill_mesh_holes(vertices, faces, max_perimeter: float, uv=None):
    """Fill small holes of a mesh scan (loops other than each component's outer border).

    Parameters
    ----------
    vertices : (N, 3) float
    faces : (M, 3) int
    max_perimeter : float
        Loops with a longer perimeter (scan units) stay open.
    uv : (N, 2) float, optional
        Texture coordinates, extended to the new vertices by the same fairing.

    Returns
    -------
    vertices, faces, uv, synthetic (N', ) bool, HoleReport
    """
    V = np.asarray(vertices, dtype=np.float64)
    F = np.asarray(faces, dtype=np.int64)
    loops = boundary_loops(F)
    rep = HoleReport()
    n0 = len(V)
    if not loops:
        return V, F, uv, np.zeros(n0, bool), rep
    perimeters = [float(np.linalg.norm(V[lp] - V[np.roll(lp, -1)], axis=1).sum()) for lp in loops]
    outer_ids = _outer_loops(n0, F, loops, perimeters)
    e = np.concatenate([F[:, [0, 1]], F[:, [1, 2]], F[:, [2, 0]]])
    mean_edge = float(np.linalg.norm(V[e[:, 0]] - V[e[:, 1]], axis=1).mean())
    newV, newF, newUV = [V], [F], [None if uv is None else np.asarray(uv, dtype=np.float64)]
    nV = n0
    existing = set(map(tuple, e.tolist()))  # directed edges already in the mesh
    for k, lp in enumerate(loops):
        if k in outer_ids:
            continue
        if perimeters[k] > max_perimeter or len(set(lp.tolist())) < len(lp):  # too big, or pinched
            rep.skipped += 1
            continue
        patch = _hole_patch(V, lp, nV, mean_edge, existing)
        if patch is None:
            rep.skipped += 1
            continue
        points, fs, area = patch
        newV.append(points)
        newF.append(fs)
        if uv is not None:
            newUV.append(np.zeros((len(points), 2)))
        nV += len(points)
        rep.filled.append(len(lp))
        rep.areas.append(float(abs(area)))
    if not rep.filled:
        return V, F, uv, np.zeros(n0, bool), rep
    V2 = np.vstack(newV)
    F2 = _close_slivers(np.vstack(newF), outer_loops=len(outer_ids))
    synth = np.zeros(len(V2), bool)
    synth[n0:] = True
    if synth.any():
        V2, UV2 = _fair_new_vertices(V2, F2, synth, np.vstack(newUV) if uv is not None else None)
        return V2, F2, UV2, synth, rep
    return V2, F2, (np.vstack(newUV) if uv is not None else None), synth, rep


def _outer_loops(n: int, F, loops, perimeters) -> set:
    """The loops that are a component's outer border: each component's longest loop."""
    _, comp = connected_components(_mesh_laplacian(n, F) != 0, directed=False)
    outer = {}
    for k, lp in enumerate(loops):
        c = comp[lp[0]]
        if c not in outer or perimeters[k] > perimeters[outer[c]]:
            outer[c] = k
    return set(outer.values())


def _hole_patch(V, lp, first_new: int, mean_edge: float, existing: set):
    """A patch closing the hole bounded by loop ``lp``: ``(new points, triangles, signed area)``
    or None when the loop cannot be patched.

    The loop is projected onto its best-fit plane, filled with lattice points at the mesh's
    edge length and Delaunay-triangulated; the new points are numbered from ``first_new``.
    ``existing``: the mesh's directed edges, extended with the patch's when it is accepted.
    """
    from scipy.spatial import Delaunay  # lazy: scipy.spatial is heavy and only mesh scans' holes need it

    P = V[lp]
    c = P.mean(axis=0)
    _, _, vt = np.linalg.svd(P - c)
    ax = vt[:2]
    q = (P - c) @ ax.T  # loop in its best-fit plane
    # interior lattice points at the mesh's edge length, kept well inside the loop
    lo, hi = q.min(axis=0), q.max(axis=0)
    gx, gy = np.meshgrid(np.arange(lo[0], hi[0], mean_edge), np.arange(lo[1], hi[1], mean_edge))
    g = np.stack([gx.ravel(), gy.ravel()], axis=1)
    if len(g):
        inside = _inside_polygon(g, q)
        g = g[inside]
        if len(g):
            d = np.min(np.linalg.norm(g[:, None, :] - q[None, :, :], axis=2), axis=1)
            g = g[d > 0.5 * mean_edge]
    pts2 = np.vstack([q, g])
    try:
        tri = Delaunay(pts2)
    except Exception:
        return None
    s = tri.simplices
    cen = pts2[s].mean(axis=1)
    s = s[_inside_polygon(cen, q)]
    if len(s) == 0:
        return None
    idx = np.concatenate([lp, first_new + np.arange(len(g))])
    fs = idx[s]
    # orient like the surrounding faces: the loop runs opposite to the faces' winding
    a, b = pts2[s[:, 1]] - pts2[s[:, 0]], pts2[s[:, 2]] - pts2[s[:, 0]]
    ccw = (a[:, 0] * b[:, 1] - a[:, 1] * b[:, 0]) > 0
    fs[~ccw] = fs[~ccw][:, [0, 2, 1]]
    # boundary_loops walks each loop against the surrounding faces' edges, so the patch must
    # traverse the loop in loop order: CCW triangles when the loop is CCW in this plane
    area = 0.5 * np.sum(q[:, 0] * np.roll(q[:, 1], -1) - np.roll(q[:, 0], -1) * q[:, 1])
    if area < 0:
        fs = fs[:, [0, 2, 1]]
    # a patch must only add edges: in a non-simple projection (noisy borders, pinched
    # loops) a triangle could reuse an existing edge and make the mesh non-manifold
    loop_edges = set(zip(lp.tolist(), np.roll(lp, -1).tolist()))
    pe = [(int(a), int(b)) for a, b in np.concatenate([fs[:, [0, 1]], fs[:, [1, 2]], fs[:, [2, 0]]]).tolist()]
    if any(ed in existing or ((ed[1], ed[0]) in existing and ed not in loop_edges) for ed in pe):
        return None
    existing.update(pe)
    return c + g @ ax, fs, area


#: Systems of at most this many vertices (one hole's patch and its ring, as a range scan's
#: holes are: tens to a few hundred) are faired with dense algebra, where scipy's sparse
#: set-up would cost more than the solve.
DENSE_MAX = 600


def _fair_new_vertices(V2, F2, synth, uv):
    """Biharmonic fairing of the new vertices (``synth``) with everything else fixed: their
    positions and, when given, their texture coordinates ``uv`` (new rows ignored)."""
    u = np.flatnonzero(synth)
    if len(V2) <= DENSE_MAX:
        L = _mesh_laplacian(len(V2), F2, dense=True)
        Lr = L[np.flatnonzero(L[:, u].any(axis=1))]
        Lu = Lr[:, u]
        solve = functools.partial(scipy.linalg.solve, Lu.T @ Lu, assume_a="pos")
    else:
        L = _mesh_laplacian(len(V2), F2).tocsc()
        Lr = L[np.unique(sp.csr_matrix(L[:, u]).nonzero()[0])]
        Lu = Lr[:, u]
        solve = splu_spd((Lu.T @ Lu).tocsc()).solve
    X0 = V2.copy()
    X0[u] = 0
    V2[u] = solve(np.asarray(Lu.T @ (-(Lr @ X0))))
    UV2 = None
    if uv is not None:
        U0 = uv
        U0[u] = 0
        U0[u] = solve(np.asarray(Lu.T @ (-(Lr @ U0))))
        UV2 = U0
    return V2, UV2


# --------------------------------------------------------------------------------------------
# interior holes of a meshed range scan, filled in 3D
# --------------------------------------------------------------------------------------------
def face_components(faces: np.ndarray) -> np.ndarray:
    """Edge-connected component label of each face.

    Faces join only through a shared edge: a patch hanging off the surface by one vertex (what a
    range grid leaves where a few triangles survive beside a dropout) is a component of its own.
    """
    f = np.asarray(faces, dtype=np.int64)
    if len(f) == 0:
        return np.zeros(0, np.int64)
    e = np.sort(np.concatenate([f[:, [0, 1]], f[:, [1, 2]], f[:, [2, 0]]]), axis=1)
    key = e[:, 0] * (int(f.max()) + 1) + e[:, 1]
    fid = np.tile(np.arange(len(f)), 3)
    order = np.argsort(key, kind="stable")
    k, fo = key[order], fid[order]
    same = k[1:] == k[:-1]  # consecutive copies of one edge: the faces on either side
    m = len(f)
    g = sp.coo_matrix((np.ones(int(same.sum()), np.int8), (fo[:-1][same], fo[1:][same])), shape=(m, m))
    _, lab = connected_components(g, directed=False)
    return lab


def interior_loops(vertices, faces, max_diameter: float, outer_fraction: float = 0.5):
    """The boundary loops of a mesh that are holes inside its surface, not its border.

    Each edge-connected component's longest loop is its outer border (the silhouette of the
    scan, which must stay open); another loop is an interior hole when it is a simple loop whose
    extent (largest distance between two of its vertices) is at most ``max_diameter`` and at most
    ``outer_fraction`` of its component's border extent (a small part's holes stay small).

    Returns
    -------
    loops : list of ordered vertex index arrays
    skipped : int, interior loops left out (too large or pinched)
    """
    V = np.asarray(vertices, dtype=np.float64)
    F = np.asarray(faces, dtype=np.int64)
    loops = boundary_loops(F)
    if len(loops) < 2:
        return [], 0
    comp_of_face = face_components(F)
    comp_of_vertex = np.full(len(V), -1, np.int64)
    comp_of_vertex[F.ravel()] = np.repeat(comp_of_face, 3)
    perim = [float(np.linalg.norm(V[lp] - V[np.roll(lp, -1)], axis=1).sum()) for lp in loops]
    outer = {}
    for k, lp in enumerate(loops):
        c = int(comp_of_vertex[lp[0]])
        if c not in outer or perim[k] > perim[outer[c]]:
            outer[c] = k
    chosen, skipped, border_extent = [], 0, {}
    for k, lp in enumerate(loops):
        c = int(comp_of_vertex[lp[0]])
        if outer[c] == k:
            continue
        if c not in border_extent:
            border_extent[c] = _extent(V[loops[outer[c]]])
        limit = min(max_diameter, outer_fraction * border_extent[c])
        # a loop's extent is at most half its perimeter: most need no pairwise distances
        ok = perim[k] / 2 <= limit or _extent(V[lp]) <= limit
        if ok and len(set(lp.tolist())) == len(lp):
            chosen.append(lp)
        else:
            skipped += 1
    return chosen, skipped


def _extent(P: np.ndarray) -> float:
    """Largest distance between two of the points (in blocks: a scan's border has thousands)."""
    best = 0.0
    for i in range(0, len(P), 256):
        d = P[i : i + 256, None, :] - P[None, :, :]
        best = max(best, float(np.einsum("ijk,ijk->ij", d, d).max()))
    return float(np.sqrt(best))


def _disk_patch(V, lp, first_new: int, edge: float, existing: set):
    """Triangles closing the loop ``lp``, built on a disk: ``(number of new points, triangles)``
    or None.

    The loop is laid out on a circle by arc length and the circle filled with lattice points at
    the surrounding edge length; their Delaunay triangulation has every loop edge on its convex
    hull, so it closes any simple loop, however it folds in 3D (a plane projection of a loop
    round the side of a nose is not simple). Where the new points go in 3D is the fairing's job
    (:func:`_fair_new_vertices`), as in Liepa's fill: triangulate, refine to the surrounding
    density, fair.
    """
    from scipy.spatial import Delaunay  # lazy: scipy.spatial is heavy and only holes need it

    P = V[lp]
    seg = np.linalg.norm(P - np.roll(P, -1, axis=0), axis=1)
    perim = float(seg.sum())
    if perim <= 0 or (seg <= 1e-9 * perim).any():
        return None
    theta = 2.0 * np.pi * np.concatenate([[0.0], np.cumsum(seg)[:-1]]) / perim
    radius = perim / (2.0 * np.pi)
    q = radius * np.stack([np.cos(theta), np.sin(theta)], axis=1)  # counter-clockwise, loop order
    # an elongated loop spans less than its disk: the lattice is spread by the ratio of the
    # disk's area to the loop's vector area (at most 3x), so the patch keeps about the
    # surrounding density instead of crowding its middle
    vec_area = 0.5 * np.linalg.norm(np.cross(P, np.roll(P, -1, axis=0)).sum(axis=0))
    edge = edge * float(np.clip(np.sqrt(np.pi * radius**2 / max(vec_area, 1e-300)), 1.0, 3.0))
    # interior lattice (rows offset by half a step: near-equilateral triangles)
    h = edge * np.sqrt(3.0) / 2.0
    ys = np.arange(-radius, radius + h, h)
    rows = []
    for i, y in enumerate(ys):
        x = np.arange(-radius, radius + edge, edge) + (i % 2) * edge / 2
        rows.append(np.stack([x, np.full(len(x), y)], axis=1))
    g = np.vstack(rows) if rows else np.zeros((0, 2))
    g = g[np.linalg.norm(g, axis=1) < radius - 0.5 * edge]
    pts2 = np.vstack([q, g])
    try:
        s = Delaunay(pts2).simplices
    except Exception:  # qhull refuses degenerate input: leave the hole open
        return None
    if len(np.unique(s)) != len(pts2):  # a point Delaunay dropped: no valid patch
        return None
    a, b = pts2[s[:, 1]] - pts2[s[:, 0]], pts2[s[:, 2]] - pts2[s[:, 0]]
    cw = (a[:, 0] * b[:, 1] - a[:, 1] * b[:, 0]) < 0
    s[cw] = s[cw][:, [0, 2, 1]]
    # boundary_loops walks a loop against its faces' edges: triangles counter-clockwise in
    # loop order on the disk take each loop edge in the opposite direction to its face
    idx = np.concatenate([lp, first_new + np.arange(len(g))])
    fs = idx[s]
    pe = [(int(x), int(y)) for x, y in np.concatenate([fs[:, [0, 1]], fs[:, [1, 2]], fs[:, [2, 0]]]).tolist()]
    # a chord between two loop vertices that the mesh already has would make it non-manifold
    loop_edges = set(zip(lp.tolist(), np.roll(lp, -1).tolist()))
    if any(ed in existing or ((ed[1], ed[0]) in existing and ed not in loop_edges) for ed in pe):
        return None
    return len(g), fs


def fill_interior_holes(vertices, faces, max_diameter: float, uv=None, accept=None):
    """Fill the interior holes of a mesh in 3D (loops chosen by :func:`interior_loops`).

    Each hole is closed by :func:`_disk_patch` at the mesh's mean edge length around it and its
    new vertices faired with the loop and the surface around it fixed (minimal squared umbrella
    Laplacian, so the patch continues the surrounding slope, as Liepa's fairing does).

    Parameters
    ----------
    vertices : (N, 3) float
    faces : (M, 3) int
    max_diameter : float
        Largest hole extent to fill (scan units).
    uv : (N, 2) float, optional
        Texture coordinates, extended to the new vertices by the same fairing.
    accept : callable, optional
        ``accept(points, triangles, n_loop) -> bool`` on a faired patch (local indices: the
        loop's ``n_loop`` vertices first, then the new points): a patch it refuses is left out
        and its hole stays open.

    Returns
    -------
    vertices, faces, uv, synthetic (N',) bool, HoleReport
        ``HoleReport.filled`` holds the loops' vertex counts, ``areas`` the patches' areas.
    """
    V = np.asarray(vertices, dtype=np.float64)
    F = np.asarray(faces, dtype=np.int64)
    UV = None if uv is None else np.asarray(uv, dtype=np.float64)
    rep = HoleReport()
    chosen, rep.skipped = interior_loops(V, F, max_diameter)
    if not chosen:
        return V, F, UV, np.zeros(len(V), bool), rep
    e = np.concatenate([F[:, [0, 1]], F[:, [1, 2]], F[:, [2, 0]]])
    # a patch's edge can only clash with an edge between two loop vertices (its other vertices
    # are new): those are the directed edges kept
    on_loop = np.zeros(len(V), bool)
    on_loop[np.concatenate(chosen)] = True
    existing = set(map(tuple, e[on_loop[e[:, 0]] & on_loop[e[:, 1]]].tolist()))
    incidence = sp.csr_matrix((np.ones(3 * len(F)), (F.ravel(), np.repeat(np.arange(len(F)), 3))),
                              shape=(len(V), len(F)))
    newV, newF, newUV, nV = [V], [F], [UV], len(V)
    for lp in chosen:
        ring = F[np.unique(incidence[lp].indices)]  # the faces round the loop: its vertices' rows
        closed = _close_loop(V, UV, ring, lp, nV, existing)
        if closed is None or (accept is not None and not accept(*_local(V, closed[0], closed[2], lp, nV), len(lp))):
            rep.skipped += 1
            continue
        pts, puv, fs, area = closed
        n_new = len(pts)
        existing.update(map(tuple, np.concatenate([fs[:, [0, 1]], fs[:, [1, 2]], fs[:, [2, 0]]]).tolist()))
        newV.append(pts)
        newF.append(fs)
        newUV.append(puv)
        nV += n_new
        rep.filled.append(len(lp))
        rep.areas.append(area)
    V2 = np.vstack(newV)
    synth = np.zeros(len(V2), bool)
    synth[len(V):] = True
    return V2, np.vstack(newF), (None if UV is None else np.vstack(newUV)), synth, rep


def _close_loop(V, UV, ring, lp, first_new: int, existing: set):
    """One hole's patch, faired: ``(new points, their uv or None, triangles, area)`` or None.

    Liepa's three steps: triangulate (:func:`_disk_patch`, refined to the mean edge length of
    the faces ``ring`` round the loop), fair, then relax (flip to Delaunay in 3D) and fair again.
    """
    re = np.concatenate([ring[:, [0, 1]], ring[:, [1, 2]], ring[:, [2, 0]]])
    edge = float(np.linalg.norm(V[re[:, 0]] - V[re[:, 1]], axis=1).mean())
    patch = _disk_patch(V, lp, first_new, edge, existing)
    if patch is None:
        return None
    n_new, fs = patch
    pts, puv, area = _fair_patch(V, UV, ring, fs, lp, first_new, n_new)

    def is_mesh_edge(i, j):  # local loop vertices i, j already joined in the mesh
        return (int(lp[i]), int(lp[j])) in existing or (int(lp[j]), int(lp[i])) in existing

    for _ in range(2):
        T = _flip_to_delaunay(*_local(V, pts, fs, lp, first_new), is_mesh_edge, len(lp))
        if T is None:
            break
        fs = np.where(T < len(lp), lp[np.minimum(T, len(lp) - 1)], first_new + T - len(lp))
        pts, puv, area = _fair_patch(V, UV, ring, fs, lp, first_new, n_new)
    return pts, puv, fs, area


def _flip_to_delaunay(P, T, is_mesh_edge, n_loop: int):
    """The patch ``T`` (local indices, loop vertices ``< n_loop``) with its inner edges flipped
    until the angles opposite each sum to at most pi (the intrinsic Delaunay condition), or None
    when nothing flips. A flip that would duplicate an edge (of the patch, or a chord the mesh
    already has between two loop vertices) is skipped."""
    T = T.copy()
    changed = False
    for _ in range(10):
        flips = 0
        e = np.concatenate([T[:, [0, 1]], T[:, [1, 2]], T[:, [2, 0]]])
        opp = np.concatenate([T[:, 2], T[:, 0], T[:, 1]])
        ang = _corner_angles(P, T)
        opp_angle = np.concatenate([ang[:, 2], ang[:, 0], ang[:, 1]]).tolist()
        fid = np.tile(np.arange(len(T)), 3)
        half = {(a, b): (f, o, w) for (a, b), f, o, w in zip(e.tolist(), fid.tolist(), opp.tolist(), opp_angle)}
        edges = {frozenset(k) for k in half}
        done = set()
        for (a, b), (f1, c, w1) in list(half.items()):
            if (b, a) not in half or frozenset((a, b)) in done:
                continue
            f2, d, w2 = half[(b, a)]
            if w1 + w2 <= np.pi + 1e-9:
                continue
            if c == d or frozenset((c, d)) in edges or (c < n_loop and d < n_loop and is_mesh_edge(c, d)):
                continue
            if set(T[f1].tolist()) != {a, b, c} or set(T[f2].tolist()) != {a, b, d}:
                continue  # a face changed by an earlier flip in this pass
            T[f1], T[f2] = (a, d, c), (d, b, c)
            edges.discard(frozenset((a, b)))
            edges.add(frozenset((c, d)))
            done.update({frozenset((c, d)), frozenset((a, d)), frozenset((d, b)), frozenset((b, c)), frozenset((c, a))})
            flips += 1
        changed |= flips > 0
        if not flips:
            break
    return T if changed else None


def _corner_angles(P, T) -> np.ndarray:
    """(k, 3) angles of the triangles ``T`` at their three corners."""
    out = np.empty(T.shape)
    for k in range(3):
        x = P[T[:, (k + 1) % 3]] - P[T[:, k]]
        y = P[T[:, (k + 2) % 3]] - P[T[:, k]]
        out[:, k] = np.arctan2(np.linalg.norm(np.cross(x, y), axis=1), np.einsum("ij,ij->i", x, y))
    return out


def _local(V, pts, fs, lp, first_new):
    """A patch in local indices: ``(points, triangles)`` with the loop's vertices first."""
    P = np.vstack([V[lp], pts])
    remap = {int(v): i for i, v in enumerate(lp)}
    loc = np.where(fs >= first_new, fs - first_new + len(lp), 0)
    old = fs < first_new
    loc[old] = [remap[int(v)] for v in fs[old]]
    return P, loc


def _fair_patch(V, UV, ring, fs, lp, first_new: int, n_new: int):
    """Faired positions (and texture coordinates) of one patch's new vertices, and its area.

    Solved on the patch and the faces round its loop only: the Laplacian rows that involve the
    new vertices are theirs and the loop's, and the loop vertices' neighbours are all in ``ring``.
    """
    ids = np.unique(np.concatenate([ring.ravel(), lp]))
    n_old = len(ids)
    local = np.zeros(first_new, np.int64)
    local[ids] = np.arange(n_old)

    def lf(f):  # mesh indices -> local: the ring's vertices first, then the new ones
        return np.where(f < first_new, local[np.minimum(f, first_new - 1)], n_old + f - first_new)
    Floc = np.vstack([lf(ring), lf(fs)])
    Vloc = np.vstack([V[ids], np.repeat(V[lp].mean(axis=0, keepdims=True), n_new, axis=0)])
    synth = np.zeros(n_old + n_new, bool)
    synth[n_old:] = True
    UVloc = None if UV is None else np.vstack([UV[ids], np.zeros((n_new, 2))])
    if n_new:
        Vloc, UVloc = _fair_new_vertices(Vloc, Floc, synth, UVloc)
    T = Vloc[lf(fs)]
    area = 0.5 * float(np.linalg.norm(np.cross(T[:, 1] - T[:, 0], T[:, 2] - T[:, 0]), axis=1).sum())
    return Vloc[n_old:], (None if UVloc is None else UVloc[n_old:]), area


__all__ = ["HoleReport", "fill_grid_holes", "grid_hole_labels", "fill_mesh_holes", "boundary_loops",
           "face_components", "interior_loops", "fill_interior_holes"]
