"""A denser skin level of detail: the adapted skin split 1-to-4 once or twice, rig carried over.

The Tanguy seed (section 8, "The Skin object", and section 9, "LoD management for the
muscles") keeps one skin and switches muscles on by level, and notes that a level-of-detail
algorithm changing the polygon mesh would have to redo each muscle's vertex list
(``InitVertexVec``). We go the other way: the rig stays on the coarse skin (the prototype's
topology, where it is bound and sampled), and everything it gives the glb is carried to the
fine skin by one sparse linear operator ``S`` (n_fine × n_coarse) per level:

* positions before the scan's detail, UVs, the jaw weights, the masks (as fractions) and every
  morph target's deltas: ``x_fine = S x_coarse``;
* each level is the 1-to-4 split (:func:`headfit.triangles.split_faces`): an old vertex keeps
  its value, an edge's new vertex takes the mean of the edge's ends (rows of ``S`` are convex:
  they sum to 1, affine fields are reproduced, a flat patch stays flat). Level 2 is level 1
  twice, ``S = S₂ S₁``.

The fine rest skin is then ``S v + d``, ``d`` a fixed per-vertex offset (zero at the coarse
vertices) that gives the fine skin the scan's shape: a new vertex whose edge joins two vertices
the local fit held on F* moves onto F* along the smooth (welded) normal, within
:data:`MAX_MOVE_MM`; elsewhere (the scan did not see the skin) it takes the modified butterfly
rule (:func:`_butterfly`: interpolating, so the coarse vertices stay), which rounds the unseen
skin instead of leaving it faceted. New vertices on an open border (the mouth slit, the eye
openings, the neck) stay at the border's midpoint, those beside a slit's rim or on the interior
skin are not cast, so no fine vertex is moved across a slit and borders stay borders. A fine
triangle turned against its parent by the offset has its new vertices put back at the midpoint.

What is exact: every morph target of the fine glb is ``S`` times the coarse one (float64, then
the writer's float32), so a morph-only pose of the fine skin is ``S (coarse pose) + d``; the
jaw weights are ``S w``. Linear-blend skinning multiplies weight and position, so a jaw-skinned
fine vertex differs from ``S`` of the skinned coarse ones by ``¼ (R − I)(w_a − w_b)(p_a − p_b)``
for an edge ``ab`` (its weights' step times its length) plus the rigid turn of ``d`` it should
have: a fraction of a millimetre for most vertices at a wide-open jaw, about a millimetre at
worst where the jaw weight steps across one edge (figures in ``docs/lod.md``). UV seams: where a skin duplicates vertices along a seam, a
fine vertex gets an id of its position (:attr:`SkinLod.weld`) shared by its copies across the
seam, the butterfly's stencil and the normal are taken on the welded mesh and the offset is computed
once per id, so both sides lie at the same point bit for bit.

Fine vertex order: the coarse vertices first (same index, position, UV), then level 1's edge
vertices, then level 2's. Fine face ``4^L t + j`` lies in coarse face ``t``; coarse face ``t`` is
``(F[4^L t, 0], F[4^L t + 4^(L-1), 0], F[4^L t + 2·4^(L-1), 0])``.

Example
-------
>>> import numpy as np
>>> v = np.array([[0., 0, 0], [1, 0, 0], [0, 1, 0]]); f = np.array([[0, 1, 2]])
>>> S, fine = subdivision(f, 3, 2)
>>> S.shape, fine.shape, bool(np.allclose(S.sum(1), 1))
((15, 3), (16, 3), True)
>>> (S @ v)[3].tolist()  # the midpoint of edge (0, 1)
[0.5, 0.0, 0.0]
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field

import numpy as np
import scipy.sparse as sp

from headfit.errors import HeadfitError
from headfit.triangles import edge_faces, split_faces, unit_face_normals, vertex_normals

#: the levels ``--lod`` takes: 0 the prototype's skin, 1 each triangle into 4, 2 into 16
LEVELS = (0, 1, 2)
#: a new vertex moves at most this far (mm) onto F* along its normal: the scan's relief
#: between two fitted vertices, not another surface (a lip across the slit, an ear's back)
MAX_MOVE_MM = 3.0
#: masks whose vertices are not cast onto F*: the slits' rims and the skin the scan cannot see
_NOT_CAST = ("interior", "mouth_slit", "eye_opening")


def check_lod(level) -> int:
    """``level`` as an int of :data:`LEVELS`, else a one-line :class:`HeadfitError` (exit 2)."""
    try:
        lv = int(str(level).strip())
    except ValueError:
        lv = None
    if lv not in LEVELS or (not isinstance(level, str) and lv != level):
        raise HeadfitError(f"the level of detail must be one of {', '.join(map(str, LEVELS))}, not {level!r}",
                           options=("lod",))
    return lv


def split_operator(faces, n_vertices: int):
    """One 1-to-4 split as ``(S, fine faces, edges)``: ``S`` the (n + E, n) CSR operator (identity
    on the old vertices, ½ ½ on each edge's new vertex)."""
    edges, fine = split_faces(faces, n_vertices)
    e = len(edges)
    rows = np.concatenate([np.arange(n_vertices), np.repeat(np.arange(n_vertices, n_vertices + e), 2)])
    cols = np.concatenate([np.arange(n_vertices), edges.reshape(-1)])
    vals = np.concatenate([np.ones(n_vertices), np.full(2 * e, 0.5)])
    S = sp.csr_matrix((vals, (rows, cols)), shape=(n_vertices + e, n_vertices))
    return S, fine, edges


def subdivision(faces, n_vertices: int, level: int):
    """``(S, fine faces)`` of ``level`` splits (``S``: (n_fine, n_vertices) CSR, rows summing to 1)."""
    S = sp.identity(n_vertices, format="csr")
    fine = np.asarray(faces, np.int64)
    for _ in range(level):
        S1, fine, _ = split_operator(fine, S.shape[0])
        S = (S1 @ S).tocsr()
    return S, fine


def weld_ids(vertices) -> np.ndarray:
    """(n,) int: one id per distinct position (bit for bit), shared by a seam's copies."""
    v = np.ascontiguousarray(vertices, float)
    _, ids = np.unique(v.view(np.dtype((np.void, v.dtype.itemsize * 3))).reshape(-1), return_inverse=True)
    return ids.reshape(-1).astype(np.int64)


def refine_masks(S, masks: dict) -> dict:
    """Boolean masks on the fine skin: a fine vertex is in where ``S m > ½`` (the ½-superlevel set
    of the mask's piecewise-linear interpolant, the same stretch of surface at every level). A
    tie (an edge between a vertex in and one out) goes out, so one-vertex-wide masks (a slit's
    rim) do not spread along the edges leaving them."""
    return {k: np.asarray(S @ np.asarray(m, float)) > 0.5 for k, m in masks.items()}


@dataclass
class SkinLod:
    """A head's skin at a finer level (head frame, mm); see the module docstring.

    Attributes
    ----------
    level : int
    S : scipy.sparse.csr_matrix
        (n_fine, n_coarse): what maps every per-vertex quantity of the coarse skin to the fine.
    faces : (M_fine, 3) int64
    uv : (n_fine, 2)
        ``S uv``: on the coarse atlas (texture and normal map are baked on the coarse skin).
    vertices : (n_fine, 3)
        The fine rest skin ``S v + offset``.
    offset : (n_fine, 3)
        ``vertices − S v``: the scan's detail (zero at the coarse vertices).
    weld : (n_fine,) int64
        An id per position: a seam's copies share it.
    masks : dict[str, (n_fine,) bool]
    coarse : (n_coarse, 3)
        The coarse skin the level was made from.
    info : dict
        Counts for report.json.
    """

    level: int
    S: object
    faces: np.ndarray
    uv: np.ndarray
    vertices: np.ndarray
    offset: np.ndarray
    weld: np.ndarray
    masks: dict = field(default_factory=dict)
    coarse: np.ndarray = None
    info: dict = field(default_factory=dict)

    def refine(self, values) -> np.ndarray:
        """``S values`` for (n_coarse,) or (n_coarse, k) values (deltas, weights, colours)."""
        return np.asarray(self.S @ np.asarray(values, float))

    def positions(self, coarse=None) -> np.ndarray:
        """The fine rest skin for ``coarse`` (default: :attr:`vertices`, the skin it was made
        from): ``S coarse + offset``, equal positions across seams."""
        if coarse is None or coarse is self.coarse:
            return self.vertices
        p = self.refine(coarse) + self.offset
        first = np.full(self.weld.max() + 1, -1)
        first[self.weld[::-1]] = np.arange(len(p))[::-1]
        return p[first[self.weld]]


def _cast(points, normals, intersector, to_frame, max_move):
    """The nearest F* hit along ±normal within ``max_move`` of each point (NaN where none);
    rays cast in the intersector's frame (``to_frame``: head → that frame, rigid)."""
    R, t = to_frame[:3, :3], to_frame[:3, 3]
    o = points @ R.T + t
    best = np.full(len(points), np.inf)
    hit = np.full(points.shape, np.nan)
    for sign in (1.0, -1.0):
        d = sign * normals @ R.T
        tri, loc = intersector.first_hits(o, d)
        dist = np.linalg.norm(loc - o, axis=1)
        ok = (tri >= 0) & (dist <= max_move) & (dist < best)
        best[ok] = dist[ok]
        hit[ok] = loc[ok]
    back = np.linalg.inv(to_frame)
    return hit @ back[:3, :3].T + back[:3, 3]


def _one_level(V, F, weld, cast_ok, intersector, to_frame, max_move):
    """One split of the skin ``V``/``F``: ``(S1, fine faces, fine positions, fine weld ids,
    fine castable flags, counts)``."""
    n = len(V)
    S1, fine, edges = split_operator(F, n)
    mid = np.asarray(S1[n:] @ V)
    # the welded mesh (seam copies joined): its edges, normals and butterfly stencils are the same
    # on both sides of a seam
    nw = int(weld.max()) + 1
    rep = np.zeros(nw, np.int64)
    rep[weld] = np.arange(n)
    Vw, Fw = V[rep], weld[F]
    wedges, count, opp = edge_faces(Fw)
    ekey = np.sort(weld[edges], axis=1)
    widx = np.searchsorted(wedges[:, 0] * nw + wedges[:, 1], ekey[:, 0] * nw + ekey[:, 1])
    inner = count[widx] == 2
    smooth = mid + _butterfly(Vw, wedges, count, opp, nw)[widx]  # where the surface is unmeasured
    new = smooth.copy()
    cast = inner & cast_ok[edges[:, 0]] & cast_ok[edges[:, 1]]
    moved = np.zeros(len(edges), bool)
    if intersector is not None and cast.any():
        vn = vertex_normals(Vw, Fw)
        nrm = vn[weld[edges[:, 0]]] + vn[weld[edges[:, 1]]]
        nrm /= np.maximum(np.linalg.norm(nrm, axis=1, keepdims=True), 1e-12)
        # one ray per welded edge: a seam's copies get the same hit
        uw, first, back = np.unique(widx, return_index=True, return_inverse=True)
        pick = cast[first]
        hits = np.full((len(uw), 3), np.nan)
        hits[pick] = _cast(smooth[first[pick]], nrm[first[pick]], intersector, to_frame, max_move)
        h = hits[back.reshape(-1)]
        moved = cast & np.isfinite(h[:, 0])
        new[moved] = h[moved]
    fine_weld = np.concatenate([weld, nw + widx])
    P = np.concatenate([V, new])
    reverted = _unflip(P, fine, F, n, mid, fine_weld)
    moved &= ~reverted
    fine_cast = np.concatenate([cast_ok, moved])
    counts = {"cast": int(cast.sum()), "moved_onto_scan": int(moved.sum()),
              "smoothed": int((inner & ~moved & ~reverted).sum()), "border_midpoints": int((~inner).sum()),
              "reverted": int(reverted.sum())}
    return S1, fine, P, fine_weld, fine_cast, counts


def _butterfly(Vw, wedges, count, opp, nw) -> np.ndarray:
    """Per welded edge ``ab``, the offset from its midpoint of the modified butterfly rule (Zorin,
    Schröder & Sweldens 1996, regular case): ``1/8 (c + d) − 1/16 (e + f + g + h)``, ``c``, ``d``
    opposite the edge, ``e`` … ``h`` opposite the four wing edges ``ac``, ``bc``, ``ad``, ``bd``. It
    interpolates (the old vertices stay) and is smooth where the mesh is regular, where Loop's
    edge mask without its vertex rule leaves a lump at every old vertex. An edge with a wing on a
    border takes Loop's edge rule ``1/8 (c + d) − 1/8 (a + b)``; a border edge none (midpoint)."""
    a, b = wedges[:, 0], wedges[:, 1]
    c, d = opp[:, 0], opp[:, 1]
    keys = wedges[:, 0] * nw + wedges[:, 1]

    def across(p, q, other):
        """The vertex opposite edge pq in its face without ``other`` (-1: pq is a border)."""
        k = np.minimum(p, q) * nw + np.maximum(p, q)
        i = np.minimum(np.searchsorted(keys, k), len(keys) - 1)
        ok = (keys[i] == k) & (count[i] == 2)
        o = np.where(opp[i, 0] == other, opp[i, 1], opp[i, 0])
        return np.where(ok & (o != other), o, -1)

    wings = np.stack([across(a, c, b), across(b, c, a), across(a, d, b), across(b, d, a)], axis=1)
    inner = count == 2
    full = inner & (wings >= 0).all(axis=1)
    off = np.zeros((len(wedges), 3))
    cd = Vw[c] + Vw[d]
    off[inner] = 0.125 * (cd[inner] - Vw[a[inner]] - Vw[b[inner]])  # Loop's edge rule
    w = np.where(wings >= 0, wings, 0)
    off[full] = 0.125 * cd[full] - 0.0625 * Vw[w[full]].sum(axis=1)
    return off


def _unflip(P, fine, F, n, mid, fine_weld, rounds: int = 4) -> np.ndarray:
    """Put the new vertices of fine triangles turned against their parent back at their edge's
    midpoint (all copies of a position together), in place; returns the (E,) reverted flags.
    Midpoints alone never turn a triangle: the four lie in their parent's plane."""
    parent = np.repeat(unit_face_normals(P[:n], F), 4, axis=0)
    reverted = np.zeros(len(P) - n, bool)
    for _ in range(rounds):
        bad = np.einsum("ij,ij->i", unit_face_normals(P, fine), parent) <= 0
        ids = np.unique(fine_weld[np.unique(fine[bad])])
        back = np.flatnonzero(np.isin(fine_weld[n:], ids) & ~reverted)
        if not len(back):
            break
        reverted[back] = True
        P[n + back] = mid[back]
    return reverted


def skin_lod(vertices, faces, uv, level: int, masks: dict | None = None, fitted=None, intersector=None,
             to_frame=None, max_move: float = MAX_MOVE_MM) -> SkinLod:
    """The skin at ``level`` (1 or 2; 0 gives the skin itself).

    Parameters
    ----------
    vertices, faces, uv : arrays
        The coarse skin (head frame, mm) and its atlas.
    level : int
    masks : dict, optional
        Per-vertex bool masks, carried by :func:`refine_masks`; ``interior``, ``mouth_slit`` and
        ``eye_opening`` also keep their vertices' edges from being cast onto F*.
    fitted : (n,) bool, optional
        Vertices the local fit held on F* (``Head.fitted``); edges between two of them are cast.
    intersector : adapt.fit.intersect.TargetIntersector, optional
        F*; None: no vertex is cast (the butterfly rule everywhere inside, midpoints on borders).
    to_frame : (4, 4), optional
        Head frame → the intersector's frame (rigid); identity by default.
    max_move : float
        The farthest a new vertex moves onto F* (mm).
    """
    level = check_lod(level)
    V = np.asarray(vertices, float)
    F = np.asarray(faces, np.int64)
    masks = dict(masks or {})
    n = len(V)
    cast_ok = np.zeros(n, bool) if fitted is None else np.asarray(fitted, bool).copy()
    for k in _NOT_CAST:
        if k in masks:
            cast_ok &= ~np.asarray(masks[k], bool)
    to_frame = np.eye(4) if to_frame is None else np.asarray(to_frame, float)
    weld = weld_ids(V)
    S = sp.identity(n, format="csr")
    P, fine, info = V, F, {"levels": []}
    for _ in range(level):
        S1, fine, P, weld, cast_ok, counts = _one_level(P, fine, weld, cast_ok, intersector, to_frame, max_move)
        S = (S1 @ S).tocsr()
        info["levels"].append(counts)
    offset = P - np.asarray(S @ V)
    offset[:n] = 0.0
    info.update(level=level, vertices={"coarse": n, "fine": len(P)}, faces={"coarse": len(F), "fine": len(fine)},
                offset_mm={"max": float(np.abs(offset).max(initial=0.0)),
                           "mean": float(np.linalg.norm(offset, axis=1).mean()) if len(offset) else 0.0})
    return SkinLod(level=level, S=S, faces=fine, uv=np.asarray(S @ np.asarray(uv, float)), vertices=P,
                   offset=offset, weld=weld, masks=refine_masks(S, masks), coarse=V, info=info)


def head_lod(head, level: int, intersector=None, head_to_frame=None, timings: dict | None = None) -> SkinLod | None:
    """The pipeline's ``lod`` stage: :func:`skin_lod` of an adapted :class:`adapt.head.Head`
    (None at level 0), F* as the fit's intersector, ``head_to_frame`` the head → fit frame map.
    Adds its seconds to ``timings["lod"]`` and, above level 0, :func:`lod_info` to
    ``head.report["lod"]``."""
    t0 = time.perf_counter()
    lod = None
    if check_lod(level):
        lod = skin_lod(head.vertices, head.faces, head.uv, level, masks=head.masks, fitted=head.fitted,
                       intersector=intersector, to_frame=head_to_frame)
        head.report["lod"] = lod_info(lod)
    if timings is not None:
        timings["lod"] = timings.get("lod", 0.0) + time.perf_counter() - t0
    return lod


def lod_info(lod: SkinLod) -> dict:
    """What report.json and rig.json say about the level: the counts and how indices relate."""
    return {**lod.info, "index_relation": (
        "fine vertices 0..n_coarse-1 are the coarse skin's (same index, position and UV; rig.json's "
        "vertex indices and triangles refer to the coarse skin); fine face 4^L t + j lies in coarse face t")}
