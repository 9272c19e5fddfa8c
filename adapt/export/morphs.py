"""Morph target arrays as a glb stores them: the rows each target moves, targets equal to an
earlier one, and the normal deltas that let viewers shade a deformed skin.

A target is an (N, 3) displacement of the skin; most move a few hundred of its vertices, so the
writer keeps only the moved rows (sparse accessors) and points a target equal to an earlier one
bit for bit at that one's accessors.
"""

from __future__ import annotations

import itertools

import numpy as np


def absmax(x) -> float:
    """``np.abs(x).max(initial=0.0)`` as a float, without the temporary."""
    hi, lo = x.max(initial=0.0), x.min(initial=0.0)
    return float(max(hi, -lo))


def rowmax_abs(d) -> np.ndarray:
    """``np.abs(d).max(1)`` for an (N, 3) array, as two elementwise maxima (numpy reduces a
    short axis element by element)."""
    a = np.abs(np.asarray(d))
    return np.maximum(np.maximum(a[:, 0], a[:, 1]), a[:, 2])


class NormalDeltas:
    """``vertex_normals(rest + d) − vertex_normals(rest)`` for many morph deltas ``d``.

    Same area-weighted normals as :func:`headfit.triangles.vertex_normals`, but only the faces
    around the vertices a target moves are recomputed: most targets touch a few hundred of the
    skin's vertices, so a full recomputation per target would redo the same faces every time.
    """

    def __init__(self, rest, faces):
        self.v = np.asarray(rest, float)
        self.f = np.asarray(faces, np.int64)
        self.fT = np.ascontiguousarray(self.f.T)
        f, v = self.f, self.v
        self.fn = np.cross(v[f[:, 1]] - v[f[:, 0]], v[f[:, 2]] - v[f[:, 0]])
        self.vn = self._scatter(np.arange(len(f)), self.fn)
        self.n0 = self.vn / np.maximum(np.linalg.norm(self.vn, axis=1, keepdims=True), 1e-300)
        # coordinate-major copies for many()
        self.vT, self.fnT, self.vnT = (np.ascontiguousarray(a.T) for a in (self.v, self.fn, self.vn))

    def _scatter(self, fi, fn):
        idx = self.f[fi].reshape(-1)
        vals = np.repeat(fn, 3, axis=0)
        n = len(self.v)
        return np.stack([np.bincount(idx, vals[:, c], n) for c in range(3)], axis=1)

    def __call__(self, d) -> np.ndarray:
        d = np.asarray(d, float)
        out = np.zeros_like(self.v)
        _, vi, vals = self.many(d[None])
        out[vi] = vals
        return out

    def many(self, deltas, moved=None, targets=None):
        """The normal deltas of morph deltas (K, N, 3) (an array or a list of (N, 3) arrays)
        at once, as rows.

        Returns ``(k, v, values)``: position in ``targets`` (default: all K) and vertex of each
        row that may be nonzero (sorted by target, then vertex) and its normal delta. Bit for
        bit what one call per target gives: each target's faces and corners are summed in the
        same order. ``moved`` is ``rowmax_abs(deltas) > 0`` when the caller has it.
        """
        D = np.asarray(deltas, float) if isinstance(deltas, np.ndarray) else [np.asarray(d, float) for d in deltas]
        n = len(self.v)
        if moved is None:
            moved = np.array([rowmax_abs3(d) > 0 for d in D]).reshape(len(D), n)
        targets = np.arange(len(D)) if targets is None else np.asarray(targets, np.int64)
        K = len(targets)
        f = self.f
        # faces with a moved corner, per target: vertex-major, a face's corners are then
        # gathered as whole rows of K flags (contiguous, unlike a gather along the target axis).
        # The (face, target) rows come face-major: each (target, vertex) row below still gets
        # its faces' changes in ascending face order, as one target at a time adds them.
        mT = np.ascontiguousarray(moved[targets].T)
        touched = np.take(mT, f[:, 0], axis=0)
        touched |= np.take(mT, f[:, 1], axis=0)
        touched |= np.take(mT, f[:, 2], axis=0)
        fi, kf = np.divmod(np.flatnonzero(touched), K)
        # (self.v + d)[corner] of each (target, face) row, coordinate by coordinate (1-D
        # gathers and products are numpy's fastest; np.cross does these same operations)
        kb = kf * n
        keys = [kb + np.take(self.fT[c], fi) for c in range(3)]  # (target, vertex) of each corner
        mark = np.zeros(K * n, bool)
        for kc in keys:
            mark[kc] = True
        rows = np.flatnonzero(mark)
        pos = np.empty(K * n, np.int64)  # row number of each marked (target, vertex); only those are read
        pos[rows] = np.arange(len(rows))
        lc = [np.take(pos, kc) for kc in keys]
        local = np.stack(lc, axis=1).reshape(-1)
        kr, vi = np.divmod(rows, n)
        # (self.v + d) of each marked (target, vertex) once, then at each (target, face) corner,
        # coordinate by coordinate (1-D gathers and products are numpy's fastest; np.cross
        # does these same operations)
        cut = np.searchsorted(kr, np.arange(K + 1)).tolist()
        Dr = np.concatenate([np.take(D[t], vi[a:b], axis=0) for t, a, b in zip(targets.tolist(), cut, cut[1:])]
                            or [np.zeros((0, 3))])
        P = [np.take(self.vT[x], vi) + Dr[:, x] for x in range(3)]
        p = [[np.take(P[x], lc[c]) for x in range(3)] for c in range(3)]
        e1 = [p[1][x] - p[0][x] for x in range(3)]
        e2 = [p[2][x] - p[0][x] for x in range(3)]
        fn = [e1[1] * e2[2] - e1[2] * e2[1], e1[2] * e2[0] - e1[0] * e2[2], e1[0] * e2[1] - e1[1] * e2[0]]
        # each face's change goes to its three corners, in the order one target's scatter adds them
        vn = [np.take(self.vnT[x], vi) + np.bincount(local, np.repeat(fn[x] - np.take(self.fnT[x], fi), 3), len(rows))
              for x in range(3)]
        norm = np.maximum(np.sqrt(vn[0] * vn[0] + vn[1] * vn[1] + vn[2] * vn[2]), 1e-300)  # np.linalg.norm's sums
        out = np.stack([vn[x] / norm for x in range(3)], axis=1) - np.take(self.n0, vi, axis=0)
        return kr, vi, out


def first_duplicates(D, moved, sums=None) -> np.ndarray:
    """For each of K arrays ``D[k]`` (an array or a list), the first ``j <= k`` with ``D[j]``
    equal to it bit for bit (AU and ARKit targets often repeat a control's); ``sums``: each
    ``D[k]``'s sum when the caller has them."""
    K = len(D)
    sig = np.array([np.sum(d) for d in D]) if sums is None else sums  # equal arrays: equal sums
    count = moved.sum(1)
    first = np.arange(K)
    seen = {}
    for k in range(K):
        for j in seen.get((count[k], sig[k]), ()):
            if np.array_equal(D[j], D[k]):
                first[k] = j
                break
        else:
            seen.setdefault((count[k], sig[k]), []).append(k)
    return first


def moved_rows(D) -> np.ndarray:
    """``rowmax_abs3(D) > 0`` for (K, N, 3) ``D``: rows with a nonzero component
    (:func:`moved_rows_each`'s flags)."""
    return moved_rows_each(list(D), D.shape[1])[1]


def moved_rows_each(D, n: int):
    """The moved rows (``rowmax_abs3(d) > 0``: a nonzero component) of each of a list of K
    (n, 3) arrays, target by target (no (K, n, 3) copy).

    Returns ``(sums, moved, k, v, values)``: the sum of each array's moved rows (equal arrays
    give equal sums, for :func:`first_duplicates`), the (K, n) moved flags, and the moved rows as
    target and vertex numbers (sorted) with their (R, 3) values."""
    K = len(D)
    moved = np.zeros((K, n), bool)
    sums = np.empty(K)
    rows, vals = [], []
    for t, d in enumerate(D):
        # without NaN, rowmax_abs > 0 ⇔ some component != 0 (−0.0 included)
        nz = np.not_equal(d, 0)
        x = nz[:, 0] | nz[:, 1]
        x |= nz[:, 2]
        r = np.flatnonzero(x)
        dr = np.take(d, r, axis=0)
        s = sums[t] = dr.sum()
        if s != s:  # a NaN (it is != 0, so among these rows): rowmax_abs(NaN) > 0 is False
            x = rowmax_abs3(d) > 0
            r = np.flatnonzero(x)
            dr = np.take(d, r, axis=0)
        moved[t] = x
        rows.append(r)
        vals.append(dr)
    k = np.repeat(np.arange(K), [len(r) for r in rows])
    v = np.concatenate(rows) if rows else np.zeros(0, np.int64)
    return sums, moved, k, v, (np.concatenate(vals) if vals else np.zeros((0, 3)))


def rowmax_abs3(d) -> np.ndarray:
    """:func:`rowmax_abs` over the last axis of a (..., 3) array."""
    a = np.abs(d)
    return np.maximum(np.maximum(a[..., 0], a[..., 1]), a[..., 2])


def target_rows(k, v, values, eps: float, K: int) -> list:
    """Per target ``(rows, float32 values, column min, column max)`` of the rows above ``eps``
    (what a morph accessor keeps; min/max None for none), from rows ``(k, v)`` sorted by target
    then vertex and their (R, 3) ``values``."""
    vals = np.asarray(values, np.float32)
    keep = rowmax_abs(vals) > eps
    k, v, vals = k[keep], v[keep].astype(np.uint32), vals[keep]
    cut = np.searchsorted(k, np.arange(K + 1))
    # Each target's column minima and maxima at once. min/max are exact, but which zero a
    # tie of +0 and −0 gives may depend on the order: zeros are taken again target by target.
    full = np.flatnonzero(cut[1:] > cut[:-1])
    lo = hi = None
    if len(full):
        lo = np.minimum.reduceat(vals, cut[full], axis=0)
        hi = np.maximum.reduceat(vals, cut[full], axis=0)
    out = [(v[a:b], vals[a:b], None, None) for a, b in itertools.pairwise(cut.tolist())]
    if len(full):
        again = ~(lo.all(1) & hi.all(1))  # a zero column: min/max target by target
        for i, t in enumerate(full.tolist()):
            nz, x, _, _ = out[t]
            out[t] = (nz, x, x.min(0), x.max(0)) if again[i] else (nz, x, lo[i], hi[i])
    return out
