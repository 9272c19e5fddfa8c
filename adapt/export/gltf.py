"""glTF 2.0 (GLB) export of a rigged head: skin, parts, morph targets, jaw joint, eyes, clips.

Layout of the file (metres, +Y up, looking along +Z — the head frame scaled by 0.001):

* ``skin`` — the textured skin mesh at the scene root, skinned to two joints (``skull`` and
  ``jaw``; weights from the rig's jaw weights) and carrying morph targets:

  - one per rig control at weight 1 (every Waters muscle: exact, since a muscle evaluated from
    the rest pose is linear in its contraction; eyelid rotations are not linear and are
    sampled at weight 1),
  - one per FACS action unit of the prototype's table (``AU01`` …, zero-padded),
  - Apple ARKit's 52 blendshapes (:mod:`adapt.export.arkit`), named exactly as ARKit spells them.

  AU and ARKit targets are the *whole* skin deformation of their controls at weight 1,
  including the jaw's share, so a morph-only client (ARKit-driven engines, Blender shape keys)
  opens the mouth with ``jawOpen``. The clips instead drive the per-control targets plus the
  jaw joint, which reproduces the rig; do not combine ``jawOpen`` with a rotated jaw joint.
  Target names are in ``mesh.extras.targetNames``.
* ``skull`` (joint, identity) → ``jaw`` (joint at the jaw pivot; ``teeth_lower`` and any part
  attached to the jaw are its children, so they follow it), ``eye_L``/``eye_R`` (nodes at the
  eye centres, rotate them for gaze), and the skull-fixed parts.
* Animations: the six universal expressions and a demo sequence, as morph weights of the
  control targets plus jaw/eye rotations and translations.
* ``extras.headfit`` on the skin node: controls, muscles (``to_json``), the rig itself, the
  AU/ARKit/expression → control tables, per-target kind, and notes. ``asset.extras`` records
  the unit conversion.

Morph deltas that touch few vertices are written as sparse accessors.
"""

from __future__ import annotations

import io
import itertools
import json
import struct
from dataclasses import dataclass, field

import numpy as np

from headfit.atomic import MARK
from headfit.jsonio import json_default, jsonable

MM_TO_M = 0.001
FLOAT, UINT, USHORT, UBYTE = 5126, 5125, 5123, 5121
ARRAY_BUFFER, ELEMENT_ARRAY_BUFFER = 34962, 34963
# Expressions exported as clips; the six universal ones (Ekman).
UNIVERSAL = ["happiness", "anger", "fear", "surprise", "disgust", "sadness"]


# --------------------------------------------------------------------------- rig queries

_EYE4 = np.eye(4)


def _absmax(x) -> float:
    """``np.abs(x).max(initial=0.0)`` as a float, without the temporary."""
    hi, lo = x.max(initial=0.0), x.min(initial=0.0)
    return float(max(hi, -lo))


def _identity_flags(Ts, tol=1e-9) -> np.ndarray:
    """For each 4x4 (or None) of ``Ts``: None or ``np.allclose(T, I, atol=tol)`` (rtol 1e-5),
    all in one comparison."""
    out = np.ones(len(Ts), bool)
    have = [i for i, T in enumerate(Ts) if T is not None]
    if have:
        M = np.stack([np.asarray(Ts[i], float) for i in have])
        out[have] = (np.abs(M - _EYE4) <= tol + 1e-5 * _EYE4).all(axis=(1, 2))
    return out


def _rig_controls(head) -> list[str]:
    rig = head.rig
    return list(getattr(rig, "controls", []) or []) if rig is not None else []


def _deform(bound, rest, weights):
    return rest if not weights else np.asarray(bound.deform(dict(weights)), float)


def _parts_T(bound, weights) -> dict:
    f = getattr(bound, "part_transforms", None)
    if f is None or not weights:
        return {}
    return {k: np.asarray(v, float) for k, v in (f(dict(weights)) or {}).items()}


class _Poses:
    """:func:`_deform` and :func:`_parts_T` of one bound rig, memoised by the weights.

    ``prefetch``/``prefetch_parts`` evaluate many weight dicts in one batch when the rig offers
    ``deform_many``/``part_transforms_many`` (:class:`prototype.rig.BoundRig`, bit for bit the
    same as one call per dict); other rigs are asked one dict at a time. Returned arrays are
    shared: callers must not modify them.
    """

    def __init__(self, bound, rest):
        self.bound, self.rest = bound, rest
        self._moved, self._delta, self._parts = {}, {}, {}

    @staticmethod
    def _todo(cache, weights_list):
        todo = {}
        for w in weights_list:
            if w:
                key = tuple(w.items())
                if key not in cache:
                    todo.setdefault(key, w)
        return todo

    def prefetch(self, weights_list, deltas: bool = True):
        many = getattr(self.bound, "deform_many", None)
        todo = self._todo(self._moved, weights_list)
        if many is not None and todo:
            moved = many([dict(w) for w in todo.values()])
            for key, v in zip(todo, moved):
                self._moved[key] = v
            if deltas:
                for key, d in zip(todo, moved - self.rest):
                    self._delta[key] = d

    def prefetch_parts(self, weights_list):
        many = getattr(self.bound, "part_transforms_many", None)
        todo = self._todo(self._parts, weights_list)
        if many is not None and todo:
            for key, T in zip(todo, many([dict(w) for w in todo.values()])):
                self._parts[key] = {k: np.asarray(v, float) for k, v in (T or {}).items()}

    def moved(self, weights):
        """``_deform(bound, rest, weights)``."""
        if not weights:
            return self.rest
        key = tuple(weights.items())
        v = self._moved.get(key)
        if v is None:
            v = self._moved[key] = _deform(self.bound, self.rest, weights)
        return v

    def delta(self, weights):
        """``moved(weights) − rest``."""
        d = self._delta.get(tuple(weights.items())) if weights else None
        return self.moved(weights) - self.rest if d is None else d

    def parts(self, weights):
        """``_parts_T(bound, weights)``."""
        if not weights:
            return {}
        key = tuple(weights.items())
        T = self._parts.get(key)
        if T is None:
            T = self._parts[key] = _parts_T(self.bound, weights)
        return T


def fixed_point(T, near) -> np.ndarray:
    """The point of a rigid motion's axis nearest ``near`` (the pivot of a rotation).

    Solves ``(I − R) p = t`` in the least-squares sense with a small pull towards ``near``,
    which picks the point of the rotation axis closest to ``near``.
    """
    T = np.asarray(T, float)
    R, t = T[:3, :3], T[:3, 3]
    A = np.eye(3) - R
    lam = 1e-6
    lhs = A.T @ A + lam * np.eye(3)
    rhs = A.T @ t + lam * np.asarray(near, float)
    return np.linalg.solve(lhs, rhs)


def rowmax_abs(d) -> np.ndarray:
    """``np.abs(d).max(1)`` for an (N, 3) array, without numpy's slow short-axis reduction."""
    a = np.abs(np.asarray(d))
    return np.maximum(np.maximum(a[:, 0], a[:, 1]), a[:, 2])


def quats_from_matrices(Rs) -> np.ndarray:
    """Unit quaternions (K, 4) (x, y, z, w) of K rotation matrices, batched (see
    :func:`quat_from_matrix`); exact identities skip the SVD and give (0, 0, 0, 1)."""
    Rs = np.asarray(Rs, float).reshape(-1, 3, 3)
    out = np.zeros((len(Rs), 4))
    out[:, 3] = 1.0
    todo = np.flatnonzero(~(Rs == np.eye(3)).all(axis=(1, 2)))
    if not len(todo):
        return out
    # Project to the nearest rotation first: a blended matrix may be slightly off.
    U, _, Vt = np.linalg.svd(Rs[todo])
    R = U @ Vt
    flip = np.linalg.det(R) < 0
    if flip.any():
        R[flip] = U[flip] @ np.diag([1.0, 1.0, -1.0]) @ Vt[flip]
    d0, d1, d2 = R[:, 0, 0], R[:, 1, 1], R[:, 2, 2]
    w = np.sqrt(np.maximum(0.0, 1 + d0 + d1 + d2)) / 2
    x = np.sqrt(np.maximum(0.0, 1 + d0 - d1 - d2)) / 2
    y = np.sqrt(np.maximum(0.0, 1 - d0 + d1 - d2)) / 2
    z = np.sqrt(np.maximum(0.0, 1 - d0 - d1 + d2)) / 2
    x = np.copysign(x, R[:, 2, 1] - R[:, 1, 2])
    y = np.copysign(y, R[:, 0, 2] - R[:, 2, 0])
    z = np.copysign(z, R[:, 1, 0] - R[:, 0, 1])
    q = np.stack([x, y, z, w], axis=1)
    out[todo] = q / np.linalg.norm(q, axis=1, keepdims=True)
    return out


def quat_from_matrix(R) -> np.ndarray:
    """Unit quaternion (x, y, z, w) of a rotation matrix (glTF order)."""
    return quats_from_matrices(R)[0]


def quat_to_matrix(q) -> np.ndarray:
    x, y, z, w = np.asarray(q, float)
    return np.array([
        [1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
        [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
        [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)],
    ])


@dataclass
class RigExport:
    """Everything the writer derives from a head's rig (head frame, millimetres).

    Attributes
    ----------
    names, kinds : list[str]
        Morph target names and kinds (``"control"``, ``"au"``, ``"arkit"``), in file order.
    deltas : (K, N, 3) float64
        Per-target vertex displacements (mm) at weight 1. Set it to an array or to a list of
        K (N, 3) arrays; read, it is stacked on first use (the writer reads
        :attr:`target_deltas` and never pays for the 15 MB copy).
    target_controls : list[dict]
        The control weights each target stands for.
    control_targets : dict[str, int]
        Control name → index of its per-control target (controls driven by joints have none).
    jaw_controls, eye_controls : list[str]
        Controls that move the jaw joint / the eye nodes.
    jaw_weights : (N,) float64
        Skin weight of the jaw joint (0 = skull).
    pivots : dict[str, (3,) array]
        Node pivots (mm) for ``"jaw"``, ``"eye_L"``, ``"eye_R"``.
    nonlinear : dict[str, float]
        Controls whose skin motion is not linear in the weight, with the largest deviation (mm)
        at weight 0.5 from half the weight-1 target.
    notes : dict[str, str]
        Per-target notes (approximations, synthetic shapes).
    """

    names: list = field(default_factory=list)
    kinds: list = field(default_factory=list)
    deltas: np.ndarray = None
    target_controls: list = field(default_factory=list)
    control_targets: dict = field(default_factory=dict)
    jaw_controls: list = field(default_factory=list)
    eye_controls: list = field(default_factory=list)
    jaw_weights: np.ndarray = None
    pivots: dict = field(default_factory=dict)
    nonlinear: dict = field(default_factory=dict)
    notes: dict = field(default_factory=dict)
    arkit: dict = field(default_factory=dict)
    action_units: dict = field(default_factory=dict)
    expressions: dict = field(default_factory=dict)
    deltas_by_control: dict = field(default_factory=dict)
    inbetween_targets: dict = field(default_factory=dict)
    cross_targets: dict = field(default_factory=dict)

    @property
    def target_deltas(self) -> list:
        """:attr:`deltas` as a list of K (N, 3) arrays (views when it was set as an array)."""
        return self._target_deltas


_UNSTACKED = object()  # RigExport.deltas was set as a list and not read yet


def _get_deltas(self):
    if self._stacked is _UNSTACKED:
        n = len(self.jaw_weights) if self.jaw_weights is not None else 0
        self._stacked = np.stack(self._target_deltas) if self._target_deltas else np.zeros((0, n, 3))
    return self._stacked


def _set_deltas(self, value):
    if value is None or isinstance(value, np.ndarray):
        self._stacked, self._target_deltas = value, [] if value is None else list(value)
    else:
        self._stacked, self._target_deltas = _UNSTACKED, list(value)


# After @dataclass (which keeps ``deltas`` as a constructor argument): a property, so that the
# stacked array is made only for callers that want it.
RigExport.deltas = property(_get_deltas, _set_deltas, doc="(K, N, 3) per-target displacements (mm).")


def _part_centroid(head, attach):
    pts = [np.asarray(p.vertices, float) for p in head.parts.values() if p.attach == attach]
    return np.concatenate(pts).mean(0) if pts else None


def _fit_jaw_weights(rest, moved, T):
    """Per-vertex w in [0, 1] with moved ≈ rest + w (T rest − rest), least squares."""
    full = rest @ T[:3, :3].T + T[:3, 3] - rest
    d = moved - rest
    den = np.einsum("ij,ij->i", full, full)
    w = np.where(den > 1e-12, np.einsum("ij,ij->i", d, full) / np.maximum(den, 1e-12), 0.0)
    return np.clip(w, 0.0, 1.0)


def facs_tables():
    """``(ACTION_UNITS, EXPRESSIONS, controls_for)`` from :mod:`prototype.facs`, or empties."""
    try:
        from prototype import facs
    except ImportError:
        return {}, {}, None
    return dict(facs.ACTION_UNITS), dict(facs.EXPRESSIONS), facs.controls_for


def au_name(name) -> str:
    """``"AU1"``/``"au_01"``/``1`` → ``"AU01"`` (zero-padded, as the file names targets)."""
    s = str(name).upper().replace("_", "")
    digits = "".join(c for c in s if c.isdigit())
    suffix = s[s.rfind(digits[-1]) + 1:] if digits else ""
    return f"AU{int(digits):02d}{suffix}" if digits else s


def rig_export(head, bound=None, eps: float = 1e-9, cross_tol: float = 0.05) -> RigExport:
    """Derive morph targets, jaw weights and pivots from ``head``'s rig.

    Parameters
    ----------
    head : adapt.head.Head
    bound : BoundRig, optional
        Defaults to ``head.bound_rig()``.
    eps : float
        Displacements (mm) below this are treated as zero.
    cross_tol : float
        Lid × muscle cross terms (mm) smaller than this get no target.
    """
    from adapt.export import arkit

    rest = np.asarray(head.vertices, float)
    n = len(rest)
    out = RigExport(deltas=np.zeros((0, n, 3)), jaw_weights=np.zeros(n))
    bound = bound if bound is not None else (head.bound_rig() if head.rig is not None else None)
    # Default pivots: part centroids (overridden by the rig's own rotation axes below).
    for key in ("jaw", "eye_L", "eye_R"):
        c = _part_centroid(head, key)
        if c is None and key == "jaw":
            c = rest.mean(0)
        if c is not None:
            out.pivots[key] = c
    if bound is None:
        return out

    deltas, names, kinds, tcs = [], [], [], []

    def add(name, kind, weights, delta):
        names.append(name)
        kinds.append(kind)
        tcs.append(weights)
        deltas.append(delta)

    controls = _rig_controls(head)
    # The rig's own pivots and jaw weights when it exposes them (prototype.rig.BoundRig).
    if getattr(bound, "jaw_pivot", None) is not None:
        out.pivots["jaw"] = np.asarray(bound.jaw_pivot, float)
    for s, ctr in (getattr(bound, "eye_centres", None) or {}).items():
        out.pivots[f"eye_{s}"] = np.asarray(ctr, float)
    jaw = getattr(getattr(bound, "rig", None), "jaw", None)
    rig_jw = None
    if jaw is not None and getattr(jaw, "index", None) is not None:
        rig_jw = np.zeros(n)
        rig_jw[np.asarray(jaw.index)] = np.asarray(jaw.weight, float)
    poses = _Poses(bound, rest)
    # Every control at 1 and at ½ (the linearity check, the in-betweens), in one batch. A
    # Waters muscle is linear (prototype.rig.BoundRig.is_linear): its ½ pose differs from half
    # its 1 pose by rounding only (~1e-14 mm, far below the 1e-6 mm test), so it is not asked.
    is_linear = getattr(bound, "is_linear", lambda c: False)
    ones, halves = [{c: 1.0} for c in controls], [{c: 0.5} for c in controls if not is_linear(c)]
    poses.prefetch(ones + halves)
    poses.prefetch_parts(ones + halves)
    jaw_moves = []
    Ts = [poses.parts(w) for w in ones]
    ident = {key: _identity_flags([T.get(key) for T in Ts]) for key in ("jaw", "eye_L", "eye_R")}
    for i, c in enumerate(controls):
        T = Ts[i]
        moved = poses.moved({c: 1.0})
        d = poses.delta({c: 1.0})
        if not ident["jaw"][i]:
            out.jaw_controls.append(c)
            jaw_moves.append((c, moved, T["jaw"]))
            if rig_jw is None and getattr(bound, "jaw_pivot", None) is None:
                out.pivots["jaw"] = fixed_point(T["jaw"], out.pivots["jaw"])
            out.jaw_weights = (rig_jw if rig_jw is not None
                               else np.maximum(out.jaw_weights, _fit_jaw_weights(rest, moved, T["jaw"])))
            continue
        for eye in ("eye_L", "eye_R"):
            if not ident[eye][i]:
                if c not in out.eye_controls:
                    out.eye_controls.append(c)
                if eye in out.pivots:
                    out.pivots[eye] = fixed_point(T[eye], out.pivots[eye])
        if _absmax(d) <= eps:
            continue
        if not is_linear(c):
            dev = 0.5 * d
            dev = _absmax(np.subtract(poses.delta({c: 0.5}), dev, out=dev))  # |half − d/2|
            if dev > 1e-6:
                out.nonlinear[c] = dev
        out.control_targets[c] = len(names)
        out.deltas_by_control[c] = d
        add(c, "control", {c: 1.0}, d)

    # Linear-blend skinning moves a jaw vertex along the chord of its arc, the rig along the
    # arc itself: a per-control corrective target (driven with the control's value) makes the
    # pose exact at 0 and 1.
    def bind_space(moved, T):
        # Morphs come before skinning, so a corrective x is skinned too:
        # (I + w (R − I)) x = moved − LBS(rest), one 3x3 solve per vertex.
        w = out.jaw_weights
        lbs = rest + w[:, None] * (rest @ T[:3, :3].T + T[:3, 3] - rest)
        x = moved - lbs
        on = np.flatnonzero(w)  # elsewhere the matrix is I (x stays): solve only the jaw's rows
        Mi = np.eye(3)[None] + w[on, None, None] * (T[:3, :3] - np.eye(3))[None]
        x[on] = np.linalg.solve(Mi, x[on][..., None])[..., 0]
        return x

    for c, moved, T in jaw_moves:
        r = bind_space(moved, T)
        if _absmax(r) > eps:
            out.control_targets[c] = len(names)
            add(f"{c}_corrective", "corrective", {c: 1.0}, r)
    # In-betweens for the rotations (lids, jaw): the residual at weight ½ of the linear scheme,
    # driven with 4w(1 − w) so poses are exact at 0, ½ and 1 (the chord-vs-arc error of a
    # rotation is close to that parabola in between).
    for c in list(out.nonlinear) + [c for c, _, _ in jaw_moves]:
        i = out.control_targets.get(c)
        lin = 0.5 * deltas[i] if i is not None else 0.0
        half = poses.moved({c: 0.5})
        if c in out.jaw_controls:
            r = bind_space(half, poses.parts({c: 0.5})["jaw"]) - lin
        else:
            r = half - rest - lin
        if _absmax(r) > eps:
            out.inbetween_targets[c] = len(names)
            add(f"{c}_inbetween", "inbetween", {c: 0.5}, r)

    # Cross terms: the rig turns the lids *after* the muscles moved them, so a lid rotation acts
    # on muscle displacements too: deform({lid, m}) = rest + D_lid + D_m + X. X is linear in the
    # muscle and close to linear in the lid weight: a target per overlapping pair, driven with
    # w_lid · w_m (exact at lid weight 1).
    lids = [c for c in out.nonlinear if c not in out.jaw_controls]
    movers = [c for c in out.deltas_by_control if c not in out.nonlinear]
    moves = {m: np.flatnonzero(rowmax_abs(out.deltas_by_control[m]) > eps) for m in movers}
    pairs = []
    for c in lids:
        touched = rowmax_abs(out.deltas_by_control[c]) > eps
        pairs += [(c, m) for m in movers if touched[moves[m]].any()]
    # Off the lid's own rows the pair's pose is the muscle's, so X is 0 there: evaluated on the
    # lid rows only when the rig says which they are (BoundRig.rotated_rows), and then only
    # those rows of the poses are made when it can (BoundRig.deform_rows).
    rotated = getattr(bound, "rotated_rows", None)
    lid_rows = {c: rotated({c: 1.0}) for c in lids} if rotated is not None else {}
    on_rows = getattr(bound, "deform_rows", None) if rotated is not None else None
    pair_rows = {}
    for c in lids:
        frames = [{c: 1.0, m: 1.0} for cc, m in pairs if cc == c]
        try:
            if on_rows is None:
                raise ValueError
            pair_rows.update(zip([(c, m) for cc, m in pairs if cc == c], on_rows(frames, lid_rows[c])))
        except ValueError:  # no such method, or the partner turns other rows: whole poses
            poses.prefetch(frames, deltas=False)
    for c, m in pairs:
        dc, dm = out.deltas_by_control[c], out.deltas_by_control[m]
        L = lid_rows.get(c)
        if L is None:
            x = poses.delta({c: 1.0, m: 1.0}) - dc
            x -= dm
            big = _absmax(x) > cross_tol
        else:
            xl = pair_rows[c, m] if (c, m) in pair_rows else poses.moved({c: 1.0, m: 1.0})[L]
            xl = xl - rest[L]
            xl -= dc[L]
            xl -= dm[L]
            big = _absmax(xl) > cross_tol  # = _absmax of the whole X (zero off the rows)
            if big:
                x = np.zeros_like(rest)
                x[L] = xl
        if big:
            out.cross_targets[len(names)] = (c, m)
            add(f"{c}_x_{m}", "cross", {c: 1.0, m: 1.0}, x)

    aus, exprs, controls_for = facs_tables()
    au_w = [{k: float(v) for k, v in dict(weights).items() if k in controls} for weights in aus.values()]
    poses.prefetch(au_w)
    for au, w in zip(aus, au_w):
        add(au_name(au), "au", w, poses.delta(w))
    out.action_units = {au_name(k): {c: float(x) for c, x in dict(v).items()} for k, v in aus.items()}
    for e in exprs:
        try:
            out.expressions[e] = {k: float(v) for k, v in controls_for(e).items() if k in controls}
        except Exception:  # an expression the table cannot resolve is left out, not fatal
            continue

    shapes = arkit.arkit_shapes(head, bound, out, poses)
    for name in arkit.ARKIT_NAMES:
        s = shapes[name]
        add(name, "arkit", s.controls, s.delta)
        out.notes[name] = s.note
        out.arkit[name] = {"controls": s.controls, "kind": s.kind, "note": s.note,
                           "eye_rotation": {k: list(map(float, q)) for k, q in s.eye_rotation.items()}}
    out.names, out.kinds, out.target_controls = names, kinds, tcs
    out.deltas = deltas if deltas else np.zeros((0, n, 3))  # stacked only if read (see RigExport)
    return out


class NormalDeltas:
    """``vertex_normals(rest + d) − vertex_normals(rest)`` for many morph deltas ``d``.

    Same area-weighted normals as :func:`prototype.muscles.vertex_normals`, but only the faces
    around the vertices a target moves are recomputed (most targets touch a few hundred of the
    skin's vertices), so a glb's ~180 normal morphs cost a fraction of full recomputations.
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
            moved = np.array([_rowmax_abs3(d) > 0 for d in D]).reshape(len(D), n)
        targets = np.arange(len(D)) if targets is None else np.asarray(targets, np.int64)
        K = len(targets)
        f = self.f
        # faces with a moved corner, per target: vertex-major, a face's corners are then
        # gathered as whole rows of K flags (3x faster than gathering along the target axis).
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


def _duplicates(D, moved, sums=None) -> np.ndarray:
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


def _moved_rows(D) -> np.ndarray:
    """``_rowmax_abs3(D) > 0`` for (K, N, 3) ``D``: rows with a nonzero component
    (:func:`_moved_rows_each`'s flags)."""
    return _moved_rows_each(list(D), D.shape[1])[1]


def _moved_rows_each(D, n: int):
    """The moved rows (``_rowmax_abs3(d) > 0``: a nonzero component) of each of a list of K
    (n, 3) arrays, target by target (no (K, n, 3) copy).

    Returns ``(sums, moved, k, v, values)``: the sum of each array's moved rows (equal arrays
    give equal sums, for :func:`_duplicates`), the (K, n) moved flags, and the moved rows as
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
            x = _rowmax_abs3(d) > 0
            r = np.flatnonzero(x)
            dr = np.take(d, r, axis=0)
        moved[t] = x
        rows.append(r)
        vals.append(dr)
    k = np.repeat(np.arange(K), [len(r) for r in rows])
    v = np.concatenate(rows) if rows else np.zeros(0, np.int64)
    return sums, moved, k, v, (np.concatenate(vals) if vals else np.zeros((0, 3)))


def _rowmax_abs3(d) -> np.ndarray:
    """:func:`rowmax_abs` over the last axis of a (..., 3) array."""
    a = np.abs(d)
    return np.maximum(np.maximum(a[..., 0], a[..., 1]), a[..., 2])


# --------------------------------------------------------------------------- GLB builder

class _Builder:
    """Accumulates the binary chunk and the JSON arrays of a glTF asset."""

    def __init__(self):
        self.bin = io.BytesIO()
        self.g = {"asset": {"version": "2.0", "generator": "headfit"}, "buffers": [],
                  "bufferViews": [], "accessors": []}

    def view(self, data: bytes, target=None) -> int:
        pad = (-self.bin.tell()) % 4
        self.bin.write(b"\0" * pad)
        bv = {"buffer": 0, "byteOffset": self.bin.tell(), "byteLength": len(data)}
        if target is not None:
            bv["target"] = target
        self.bin.write(data)
        self.g["bufferViews"].append(bv)
        return len(self.g["bufferViews"]) - 1

    def accessor(self, arr, ctype=FLOAT, atype=None, target=None, minmax=False, normalized=False) -> int:
        arr = np.ascontiguousarray(arr)
        dt = {FLOAT: np.float32, UINT: np.uint32, USHORT: np.uint16, UBYTE: np.uint8}[ctype]
        arr = arr.astype(dt)
        width = 1 if arr.ndim == 1 else arr.shape[1]
        atype = atype or {1: "SCALAR", 2: "VEC2", 3: "VEC3", 4: "VEC4", 16: "MAT4"}[width]
        acc = {"bufferView": self.view(arr.tobytes(), target), "componentType": ctype,
               "count": int(arr.shape[0]), "type": atype}
        if normalized:
            acc["normalized"] = True
        if minmax:
            a2 = arr.reshape(len(arr), -1)
            if len(a2) > 64:  # column by column: numpy's reduction down a long (N, 3) is ~7x slower
                lo = np.array([a2[:, i].min() for i in range(a2.shape[1])], dt)
                hi = np.array([a2[:, i].max() for i in range(a2.shape[1])], dt)
            else:
                lo, hi = a2.min(0), a2.max(0)
            if dt is np.float32:  # tolist() of float32 is _num's float(np.float32(x)), faster
                acc["min"], acc["max"] = lo.tolist(), hi.tolist()
            else:
                acc["min"], acc["max"] = [_num(x) for x in lo], [_num(x) for x in hi]
        self.g["accessors"].append(acc)
        return len(self.g["accessors"]) - 1

    def morph_rows(self, nz, vals, n: int, sparse: bool, vmin=None, vmax=None) -> tuple[int, bool]:
        """A VEC3 float accessor for one morph target that is zero but for rows ``nz``
        (ascending, each above the threshold) = ``vals`` (float32); sparse when that is
        smaller. ``vmin``/``vmax``: ``vals.min(0)``/``.max(0)`` when the caller has them."""
        if len(nz) == 0:
            # No bufferView and no sparse: glTF defines the accessor as all zeros.
            acc = {"componentType": FLOAT, "count": n, "type": "VEC3",
                   "min": [0.0, 0.0, 0.0], "max": [0.0, 0.0, 0.0]}
            self.g["accessors"].append(acc)
            return len(self.g["accessors"]) - 1, True
        if sparse and len(nz) * 16 < n * 12:
            lo = vals.min(0) if vmin is None else vmin
            hi = vals.max(0) if vmax is None else vmax
            if len(nz) < n:
                lo, hi = np.minimum(lo, 0), np.maximum(hi, 0)
            acc = {"componentType": FLOAT, "count": n, "type": "VEC3",
                   "min": lo.tolist(), "max": hi.tolist(),  # float32: exact, as _num
                   "sparse": {"count": int(len(nz)),
                              "indices": {"bufferView": self.view(np.asarray(nz, np.uint32).tobytes()),
                                          "componentType": UINT},
                              "values": {"bufferView": self.view(vals.tobytes())}}}
            self.g["accessors"].append(acc)
            return len(self.g["accessors"]) - 1, True
        d = np.zeros((n, 3), np.float32)
        d[nz] = vals
        return self.accessor(d, FLOAT, "VEC3", ARRAY_BUFFER, minmax=True), False

    def morph_many(self, rows, n: int, sparse: bool) -> list:
        """``[morph_rows(nz, vals, n, sparse, lo, hi) for nz, vals, lo, hi in rows]``, the same
        accessors and bytes: the sparse ones (nearly all) with their bounds clamped at 0 in one
        operation and their indices and values written straight from the arrays."""
        fast = [i for i, r in enumerate(rows) if len(r[0]) and sparse and len(r[0]) * 16 < n * 12]
        # len(nz) < n in every sparse one: the bounds always take in the implicit zeros
        lo = [rows[i][2] if rows[i][2] is not None else rows[i][1].min(0) for i in fast]
        hi = [rows[i][3] if rows[i][3] is not None else rows[i][1].max(0) for i in fast]
        lo = np.minimum(np.asarray(lo, np.float32).reshape(-1, 3), 0).tolist()
        hi = np.maximum(np.asarray(hi, np.float32).reshape(-1, 3), 0).tolist()
        bounds = dict(zip(fast, zip(lo, hi)))
        accessors, views, out = self.g["accessors"], self.g["bufferViews"], []
        for i, (nz, vals, vmin, vmax) in enumerate(rows):
            b = bounds.get(i)
            if b is None:
                out.append(self.morph_rows(nz, vals, n, sparse, vmin, vmax))
                continue
            nz = np.asarray(nz, np.uint32)
            iv = len(views)
            for data in (nz, vals):  # as view(): 4-byte aligned (both sizes are multiples of 4)
                pad = (-self.bin.tell()) % 4
                if pad:
                    self.bin.write(b"\0" * pad)
                views.append({"buffer": 0, "byteOffset": self.bin.tell(), "byteLength": data.nbytes})
                self.bin.write(np.ascontiguousarray(data).data)
            accessors.append({"componentType": FLOAT, "count": n, "type": "VEC3", "min": b[0], "max": b[1],
                              "sparse": {"count": int(len(nz)), "indices": {"bufferView": iv, "componentType": UINT},
                                         "values": {"bufferView": iv + 1}}})
            out.append((len(accessors) - 1, True))
        return out

    def glb(self) -> bytes:
        pad = (-self.bin.tell()) % 4
        self.bin.write(b"\0" * pad)
        size = self.bin.tell()
        self.g["buffers"] = [{"byteLength": size}]
        try:  # numpy values left in the JSON (rig extras) are converted as they are met
            js = json.dumps(self.g, separators=(",", ":"), check_circular=False, default=json_default)
        except TypeError:  # a key json cannot take (a numpy integer): convert the whole tree
            js = json.dumps(jsonable(self.g), separators=(",", ":"), check_circular=False)
        js = js.encode("utf-8")
        js += b" " * ((-len(js)) % 4)
        total = 12 + 8 + len(js) + 8 + size
        with self.bin.getbuffer() as data:  # the chunk joined straight from the buffer (one copy)
            return b"".join([struct.pack("<4sII", b"glTF", 2, total),
                             struct.pack("<I4s", len(js), b"JSON"), js,
                             struct.pack("<I4s", size, b"BIN\0"), data])


def _target_rows(k, v, values, eps: float, K: int) -> list:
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


def _num(x) -> float:
    return float(np.float32(x))


_PNG_CACHE: dict = {}  # small images (the prototype's eye textures): content → PNG bytes
_PNG_CACHE_MAX_BYTES, _PNG_CACHE_ENTRIES = 1 << 20, 8


def _png_bytes(image) -> bytes:
    img = np.asarray(image)
    if img.nbytes > _PNG_CACHE_MAX_BYTES:
        return _encode_png(img)
    key = (img.shape, img.dtype.str, img.tobytes())
    data = _PNG_CACHE.get(key)
    if data is None:
        if len(_PNG_CACHE) >= _PNG_CACHE_ENTRIES:
            _PNG_CACHE.clear()  # (one call: safe with threads)
        data = _PNG_CACHE[key] = _encode_png(img)
    return data


def _encode_png(img) -> bytes:
    import cv2

    if img.dtype != np.uint8 and img.ndim == 3 and img.shape[2] >= 3:
        bgr = _bgr8(img)
    else:
        if img.dtype != np.uint8:
            x = np.multiply(img, 255, dtype=float)  # = np.asarray(img, float) * 255, one pass
            img = np.clip(np.rint(x, out=x), 0, 255, out=x).astype(np.uint8)
        if img.ndim == 2:
            img = np.repeat(img[..., None], 3, axis=2)
        bgr = np.ascontiguousarray(img[..., 2::-1])
    ok, buf = cv2.imencode(".png", bgr)
    if not ok:  # pragma: no cover - cv2 fails only on absurd input
        raise ValueError("PNG encoding failed")
    return buf.tobytes()


def _bgr8(img, rows: int = 32) -> np.ndarray:
    """``uint8(clip(rint(255 · img), 0, 255))`` of a float RGB(A) image as contiguous BGR, a band
    of rows at a time: the double-precision band stays in cache (the whole image's would be a
    6 MB temporary for a 512² texture) and the channel swap is part of the final cast."""
    h, w = img.shape[:2]
    out = np.empty((h, w, 3), np.uint8)
    buf = np.empty((min(rows, h), w, 3), float)
    for r in range(0, h, rows):
        x = buf[:min(rows, h - r)]
        np.multiply(img[r:r + rows, :, 2::-1], 255, out=x, dtype=float)
        np.rint(x, out=x)
        np.clip(x, 0, 255, out=x)
        np.copyto(out[r:r + rows], x, casting="unsafe")
    return out


def _mat4(T) -> list:
    return [float(x) for x in np.asarray(T, float).T.reshape(-1)]  # column-major


# --------------------------------------------------------------------------- animation frames

def expression_track(weights: dict, seconds: float = 2.0, fps: float = 30.0):
    """Neutral → expression → hold → neutral, as (times, [control weights per frame])."""
    times = np.arange(0.0, seconds + 1e-9, 1.0 / fps)
    up, down = 0.3 * seconds, 0.75 * seconds
    env = np.clip(np.minimum(times / up, (seconds - times) / (seconds - down)), 0, 1)
    env = 0.5 - 0.5 * np.cos(np.pi * env)  # ease in/out
    return times, [{k: float(v) * e for k, v in weights.items()} for e in env]


DEMO_KEYS = [
    {"t": 0.0, "expression": "neutral"},
    {"t": 0.8, "expression": "happiness"},
    {"t": 1.6, "expression": "happiness"},
    {"t": 2.3, "expression": "surprise"},
    {"t": 3.0, "expression": "surprise"},
    {"t": 3.6, "expression": "anger"},
    {"t": 4.2, "expression": "neutral"},
]


def demo_track(head, rx: RigExport, fps: float = 30.0):
    """The demo sequence (:data:`DEMO_KEYS`) sampled at ``fps``, via prototype.keyframes."""
    try:
        from prototype import keyframes as kfm
        kf = kfm.parse_keyframes(DEMO_KEYS) if hasattr(kfm, "parse_keyframes") else DEMO_KEYS
        sample = kfm.sample
    except ImportError:
        kf, sample = DEMO_KEYS, None
    times = np.arange(0.0, DEMO_KEYS[-1]["t"] + 1e-9, 1.0 / fps)
    frames = []
    for t in times:
        if sample is not None:
            frames.append({k: float(v) for k, v in sample(kf, float(t)).items()})
        else:
            frames.append(_lerp_keys(rx, float(t)))
    return times, frames


def _demo_key(rx: RigExport):
    """What :func:`demo_track` depends on: the resolved demo keys (or, without
    prototype.keyframes, the expressions it interpolates)."""
    try:
        from prototype import keyframes as kfm
        kf = kfm.parse_keyframes(DEMO_KEYS)
        return tuple((k.t, k.ease, tuple(sorted(k.weights.items()))) for k in kf)
    except (ImportError, AttributeError):
        return tuple((e, tuple(sorted(w.items()))) for e, w in sorted(rx.expressions.items()))


def _lerp_keys(rx: RigExport, t: float) -> dict:
    """Local fallback: linear interpolation of expression keys (before prototype.keyframes)."""
    keys = DEMO_KEYS
    for a, b in zip(keys, keys[1:]):
        if a["t"] <= t <= b["t"]:
            s = (t - a["t"]) / (b["t"] - a["t"])
            wa = rx.expressions.get(a["expression"], {})
            wb = rx.expressions.get(b["expression"], {})
            return {k: (1 - s) * wa.get(k, 0.0) + s * wb.get(k, 0.0) for k in set(wa) | set(wb)}
    return {}


def inbetween_weight(w):
    """Weight of a control's in-between target: 4w(1 − w) on [0, 1], else 0."""
    return 4.0 * w * (1.0 - w) if 0.0 < w < 1.0 else 0.0


def frame_state(head, bound, rx: RigExport, weights: dict):
    """Morph weights (K,) and node (translation, rotation) in metres for one control-weight dict."""
    return frame_states(head, bound, rx, [weights])[0]


def frame_states(head, bound, rx: RigExport, frames, cache: dict | None = None) -> list:
    """:func:`frame_state` of many control-weight dicts (one batched quaternion conversion).

    ``cache`` (weights → node transforms) is shared between calls, so frames that repeat
    (holds, neutral ends of the clips) are evaluated once.
    """
    mw, keys, tau, q = _frame_arrays(bound, rx, frames, cache)
    return [(mw[f], {key: (tau[f, i], q[f, i]) for i, key in enumerate(keys)}) for f in range(len(frames))]


class _FrameTable:
    """What a list of frames (control-weight dicts) gives whatever the head: the weights as
    columns ``W`` (F, C) and, per set of pose-moving controls, each frame's pose key."""

    def __init__(self, frames):
        self.frames = frames
        cols = {}
        for weights in frames:
            for c in weights:
                cols.setdefault(c, len(cols))
        self.cols = cols
        self.W = np.zeros((len(frames), len(cols)))
        for f, weights in enumerate(frames):
            for c, w in weights.items():
                self.W[f, cols[c]] = w
        self._keys = {}

    def pose_keys(self, movers, known):
        """``(unique {key: part weights}, inverse)``: the frames' pose keys (see frame_states)."""
        memo = (frozenset(movers), frozenset(known))
        hit = self._keys.get(memo)
        if hit is None:
            uniq, index, inverse = {}, {}, []
            for weights in self.frames:
                part_w = ({c: w for c, w in weights.items() if w and (c in movers or c not in known)}
                          if known else weights)
                ck = tuple(part_w.items())
                if ck not in index:
                    index[ck] = len(index)
                    uniq[ck] = part_w
                inverse.append(index[ck])
            inverse = np.asarray(inverse, np.int64)
            hit = self._keys[memo] = (uniq, inverse)
        return hit


_TRACKS: dict = {}  # clip tracks, identical for every head of a prototype: key -> (times, table)


def _track(key, make):
    """``make()``'s ``(times, frames)`` as ``(times, _FrameTable)``, computed once per key."""
    hit = _TRACKS.get(key)
    if hit is None:
        if len(_TRACKS) >= 64:
            _TRACKS.clear()
        times, frames = make()
        hit = _TRACKS[key] = (times, _FrameTable(frames))
    return hit


def _frame_arrays(bound, rx: RigExport, frames, cache: dict | None = None, table=None):
    """:func:`frame_states` as arrays: morph weights (F, K), the node keys, their translations
    (F, len(keys), 3) in metres and quaternions (F, len(keys), 4). ``table`` is the frames'
    :class:`_FrameTable` when the caller has it."""
    table = _FrameTable(frames) if table is None else table
    frames = table.frames
    k, F = len(rx.names), len(frames)
    keys = [key for key in ("jaw", "eye_L", "eye_R") if key in rx.pivots]
    cache = {} if cache is None else cache
    # The frames' control weights as columns: morph weights are column copies and products.
    cols, W = table.cols, table.W
    mw = np.zeros((F, k))
    ct = [(i, cols[c]) for c, i in rx.control_targets.items() if c in cols]
    if ct:  # each column at once (as one loop over them, in the same order)
        mw[:, [i for i, _ in ct]] = W[:, [j for _, j in ct]]
    for c, i in rx.inbetween_targets.items():
        if c in cols:
            w = W[:, cols[c]]
            on = (w > 0.0) & (w < 1.0)
            mw[on, i] = 4.0 * w[on] * (1.0 - w[on])  # inbetween_weight
    if rx.cross_targets:  # products of two columns; a control no frame sets is a zero column
        Wz = np.concatenate([W, np.zeros((F, 1))], axis=1)
        z = W.shape[1]
        pairs = rx.cross_targets.items()
        mw[:, [i for i, _ in pairs]] = (Wz[:, [cols.get(c, z) for _, (c, _) in pairs]]
                                        * Wz[:, [cols.get(m, z) for _, (_, m) in pairs]])
    # Only the controls that move the jaw or the eyes (found by rig_export) reach the part
    # transforms: keying the cache on them makes every frame with the same jaw/gaze one call.
    # Names the rig does not list as controls (aliases such as "jaw") are kept, to be safe.
    movers = set(rx.jaw_controls) | set(rx.eye_controls)
    known = set(getattr(getattr(bound, "rig", None), "controls", None) or ())
    uniq, inverse = table.pose_keys(movers, known)
    todo = {ck: w for ck, w in uniq.items() if w and ck not in cache}
    many = getattr(bound, "part_transforms_many", None) if bound is not None else None
    if many is not None and todo:
        for ck, T in zip(todo, many(list(todo.values()))):
            cache[ck] = {name: np.asarray(v, float) for name, v in (T or {}).items()}
    for ck in uniq:
        if ck not in cache:
            cache[ck] = _parts_T(bound, uniq[ck]) if bound is not None else {}
    if not keys:
        return mw, keys, np.zeros((F, 0, 3)), np.zeros((F, 0, 4))
    # Each distinct pose once (frames repeat: holds, neutral ends, jaw-free frames).
    eye4 = np.eye(4)
    M = np.stack([cache[ck].get(key, eye4) for ck in uniq for key in keys])
    R, t = M[:, :3, :3], M[:, :3, 3]
    P = np.tile(np.stack([rx.pivots[key] for key in keys]), (len(uniq), 1))
    # Node matrix Trans(τ)·Rot(R) acting on pivot-relative vertices: τ = t + R p.
    tau = ((t + np.einsum("kij,kj->ki", R, P)) * MM_TO_M).reshape(len(uniq), len(keys), 3)
    q = quats_from_matrices(R).reshape(len(uniq), len(keys), 4)
    return mw, keys, tau[inverse], q[inverse]


# --------------------------------------------------------------------------- writer

def build_glb(head, morphs: bool = True, animations: bool = True, sparse: bool = True,
              eps: float = 1e-7, fps: float = 30.0, rx: RigExport | None = None,
              expressions: dict | None = None, normal_morphs: bool = True,
              texture_png: bytes | None = None) -> bytes:
    """The GLB bytes of ``head`` (see the module docstring for the layout).

    ``expressions`` (name → control weights) replaces :data:`prototype.facs.EXPRESSIONS`;
    ``normal_morphs`` adds NORMAL deltas to the targets (viewers shade the deformed skin);
    ``texture_png``: :func:`texture_png` of ``head.texture`` when the caller has it.
    """
    return _build(head, morphs, animations, sparse, eps, fps, rx, expressions, normal_morphs, texture_png).glb()


def texture_png(image) -> bytes:
    """The PNG bytes a glb embeds for a texture (float [0, 1] or uint8 RGB)."""
    return _png_bytes(image)


def _build(head, morphs: bool = True, animations: bool = True, sparse: bool = True,
           eps: float = 1e-7, fps: float = 30.0, rx: RigExport | None = None,
           expressions: dict | None = None, normal_morphs: bool = True,
           texture_png: bytes | None = None) -> _Builder:
    """:func:`build_glb` up to the GLB bytes: the filled :class:`_Builder`."""
    b = _Builder()
    g = b.g
    g["asset"]["extras"] = {
        "written_by": MARK, "units": "metres", "source_units": head.units, "scale_from_source": MM_TO_M,
        "note": "positions are the head frame (mm) scaled by 0.001; +Y up, face looks along +Z",
    }
    g.update(images=[], samplers=[], textures=[], materials=[], meshes=[], nodes=[], skins=[],
             animations=[])
    bound = head.bound_rig() if head.rig is not None and (morphs or animations) else None
    if rx is None:
        rx = rig_export(head, bound) if (morphs or animations) else RigExport(
            deltas=np.zeros((0, len(head.vertices), 3)), jaw_weights=np.zeros(len(head.vertices)),
            pivots={k: c for k in ("jaw", "eye_L", "eye_R")
                    if (c := _part_centroid(head, k)) is not None})
    if expressions is not None:
        rx.expressions = {k: dict(v) for k, v in expressions.items()}
    if not morphs:
        rx.names, rx.kinds, rx.target_controls, rx.control_targets = [], [], [], {}
        rx.inbetween_targets, rx.cross_targets = {}, {}
        rx.deltas = np.zeros((0, len(head.vertices), 3))
    rx.pivots.setdefault("jaw", np.asarray(head.vertices, float).mean(0))

    def material(name, color=(0.8, 0.8, 0.8), tex=None, rough=0.6, png=None):
        m = {"name": name, "pbrMetallicRoughness": {
            "baseColorFactor": [float(c) for c in (list(color)[:3] + [1.0])],
            "metallicFactor": 0.0, "roughnessFactor": rough}}
        if tex is not None:
            if not g["samplers"]:
                g["samplers"].append({"magFilter": 9729, "minFilter": 9987, "wrapS": 33071, "wrapT": 33071})
            g["images"].append({"bufferView": b.view(_png_bytes(tex) if png is None else png), "mimeType": "image/png",
                                "name": f"{name}_texture"})
            g["textures"].append({"sampler": 0, "source": len(g["images"]) - 1})
            m["pbrMetallicRoughness"]["baseColorTexture"] = {"index": len(g["textures"]) - 1}
            m["pbrMetallicRoughness"]["baseColorFactor"] = [1.0, 1.0, 1.0, 1.0]
        g["materials"].append(m)
        return len(g["materials"]) - 1

    def primitive(v_m, faces, uv, mat, normals=True):
        from headfit.triangles import vertex_normals

        attrs = {"POSITION": b.accessor(v_m, FLOAT, "VEC3", ARRAY_BUFFER, minmax=True)}
        if normals:
            nrm = vertex_normals(np.asarray(v_m, float), np.asarray(faces))
            attrs["NORMAL"] = b.accessor(nrm, FLOAT, "VEC3", ARRAY_BUFFER)
        if uv is not None and np.ndim(uv) == 2 and len(uv) == len(v_m):
            uv = np.asarray(uv, float)
            uvg = np.column_stack([uv[:, 0], 1.0 - uv[:, 1]])  # glTF's v points down the image
            attrs["TEXCOORD_0"] = b.accessor(uvg, FLOAT, "VEC2", ARRAY_BUFFER)
        idx = b.accessor(np.asarray(faces, np.int64).reshape(-1), UINT, "SCALAR", ELEMENT_ARRAY_BUFFER)
        return {"attributes": attrs, "indices": idx, "material": mat, "mode": 4}

    def node(**kw):
        g["nodes"].append({k: v for k, v in kw.items() if v is not None})
        return len(g["nodes"]) - 1

    # --- skin mesh
    rest = np.asarray(head.vertices, float)
    has_uv = head.uv is not None and np.ndim(head.uv) == 2 and len(head.uv) == len(rest)
    skin_mat = material("skin", (0.82, 0.66, 0.58), head.texture if has_uv else None, png=texture_png)
    prim = primitive(rest * MM_TO_M, head.faces, head.uv, skin_mat)
    n_sparse = 0
    if rx.names:
        targets = []
        D = [np.asarray(d, float) for d in rx.target_deltas]
        K, n = len(D), len(rest)
        sums, moved, k, v, vals = _moved_rows_each(D, n)
        # All targets' rows at once (a row that does not move is zero in every output).
        pos = _target_rows(k, v, vals * MM_TO_M, eps * MM_TO_M, K)
        # A target equal to an earlier one bit for bit (an AU that is one control, the eye
        # looks that move no skin) points to that one's accessors: glTF lets targets share them
        first = _duplicates(D, moved, sums)
        uniq = np.flatnonzero(first == np.arange(K))
        where = np.zeros(K, np.int64)
        where[uniq] = np.arange(len(uniq))
        # normal deltas, so viewers shade the deformed skin (a jaw drop, a puffed cheek)
        nrm = None
        if normal_morphs:
            nrm = _target_rows(*NormalDeltas(rest, head.faces).many(D, moved, uniq), 1e-4, len(uniq))
        # accessors in file order: POSITION then NORMAL of each distinct target
        accs = b.morph_many([r for j, k in enumerate(uniq) for r in ((pos[k], nrm[j]) if nrm is not None else (pos[k],))],
                            n, sparse)
        step = 1 if nrm is None else 2
        for k in range(K):
            j = step * where[first[k]]
            a, was_sparse = accs[j]
            n_sparse += was_sparse
            targets.append({"POSITION": a})
            if nrm is not None:
                targets[-1]["NORMAL"] = accs[j + 1][0]
        prim["targets"] = targets
    jw = np.clip(np.asarray(rx.jaw_weights, float), 0, 1)
    skinned = bool(jw.max(initial=0) > 0)
    if skinned:
        joints = np.zeros((len(rest), 4), np.uint8)
        joints[:, 1] = jw > 0  # a joint with zero weight must be index 0 (validator)
        wts = np.zeros((len(rest), 4), np.float32)
        wts[:, 1] = jw.astype(np.float32)
        wts[:, 0] = 1.0 - wts[:, 1]
        prim["attributes"]["JOINTS_0"] = b.accessor(joints, UBYTE, "VEC4", ARRAY_BUFFER)
        prim["attributes"]["WEIGHTS_0"] = b.accessor(wts, FLOAT, "VEC4", ARRAY_BUFFER)
    mesh = {"name": "skin", "primitives": [prim]}
    if rx.names:
        mesh["weights"] = [0.0] * len(rx.names)
        mesh["extras"] = {"targetNames": list(rx.names)}
    g["meshes"].append(mesh)
    skin_node = node(name="skin", mesh=0)

    # --- skeleton: skull → jaw, eyes
    skull = node(name="skull", children=[])
    pivots_m = {k: np.asarray(p, float) * MM_TO_M for k, p in rx.pivots.items()}
    jaw = node(name="jaw", translation=[float(x) for x in pivots_m["jaw"]], children=[])
    g["nodes"][skull]["children"].append(jaw)
    holders = {"skull": skull, "jaw": jaw}
    for eye in ("eye_L", "eye_R"):
        if eye in pivots_m:
            holders[eye] = node(name=eye, translation=[float(x) for x in pivots_m[eye]], children=[])
            g["nodes"][skull]["children"].append(holders[eye])
    for name, p in head.parts.items():
        attach = p.attach if p.attach in holders else "skull"
        origin = pivots_m.get(attach, np.zeros(3)) if attach != "skull" else np.zeros(3)
        tex = getattr(p, "texture", None)
        mat = material(name, p.color or (0.9, 0.9, 0.9), tex if p.uv is not None else None,
                       rough=0.25 if attach.startswith("eye") else 0.5)
        pv = np.asarray(p.vertices, float) * MM_TO_M - origin
        uv = np.asarray(p.uv, float) if (p.uv is not None and tex is not None) else None
        g["meshes"].append({"name": name, "primitives": [primitive(pv, p.faces, uv, mat)]})
        child = node(name=name if name not in holders else f"{name}_mesh", mesh=len(g["meshes"]) - 1)
        g["nodes"][holders[attach]]["children"].append(child)
    for nd in g["nodes"]:
        if nd.get("children") == []:
            del nd["children"]
    if skinned:
        ibm = np.stack([np.eye(4), np.eye(4)])
        ibm[1, :3, 3] = -pivots_m["jaw"]
        acc = b.accessor(np.stack([np.asarray(_mat4(m), np.float32) for m in ibm]), FLOAT, "MAT4")
        g["skins"].append({"name": "head_rig", "joints": [skull, jaw], "skeleton": skull,
                           "inverseBindMatrices": acc})
        g["nodes"][skin_node]["skin"] = 0
    g["scenes"] = [{"name": head.name, "nodes": [skin_node, skull]}]
    g["scene"] = 0

    # --- clips
    if animations and bound is not None:
        # The tracks depend only on the expression table and fps: made once per process.
        clips = [(e, *_track(("expression", tuple(rx.expressions[e].items()), fps),
                             lambda e=e: expression_track(rx.expressions[e], fps=fps)))
                 for e in UNIVERSAL if e in rx.expressions]
        if rx.expressions:
            clips.append(("demo", *_track(("demo", _demo_key(rx), fps), lambda: demo_track(head, rx, fps))))
        cache = {}
        for name, times, table in clips:
            _add_clip(b, head, bound, rx, name, times, table.frames, skin_node,
                      {k: holders[k] for k in ("jaw", "eye_L", "eye_R") if k in holders}, cache, table)

    # --- extras
    rig = head.rig
    # plain values already but for what rigs put in their JSON: numpy values there are
    # converted while the glb's JSON is encoded (json_default), not by a copy of the tree
    g["nodes"][skin_node]["extras"] = {"headfit": {
        "controls": _rig_controls(head),
        "muscles": [m.to_json() for m in getattr(rig, "muscles", [])] if rig is not None else [],
        "rig": rig.to_json() if rig is not None and hasattr(rig, "to_json") else None,
        "target_kinds": dict(zip(rx.names, rx.kinds)),
        "target_controls": dict(zip(rx.names, rx.target_controls)),
        "control_targets": rx.control_targets,
        "inbetween_targets": rx.inbetween_targets,
        "cross_targets": [[c, m, i] for i, (c, m) in rx.cross_targets.items()],
        "jaw_controls": rx.jaw_controls, "eye_controls": rx.eye_controls,
        "jaw_rotations": _jaw_samples(bound, rx) if bound is not None else [],
        "eye_rotations": _eye_samples(bound, rx) if bound is not None else [],
        "pivots_m": {k: [float(x) for x in v] for k, v in pivots_m.items()},
        "nonlinear_controls_mm": rx.nonlinear,
        "action_units": rx.action_units, "expressions": rx.expressions,
        "arkit": rx.arkit,
        "jaw": ("skin is skinned to joints skull/jaw (jaw weights from the rig); AU/ARKit targets "
                "include the jaw's skin motion at weight 1 for morph-only clients; clips drive "
                "the per-control targets + the jaw joint — do not use both at once"),
        "sparse_targets": n_sparse,
        # for re-export from the glb alone (headfit export/animate): landmarks and small masks
        "landmarks": {k: [float(x) for x in np.asarray(p, float)] for k, p in (head.landmarks or {}).items()},
        "masks": {k: np.flatnonzero(m).tolist() for k, m in (head.masks or {}).items()
                  if 0 < np.count_nonzero(m) < 0.2 * len(rest)},
    }}
    for key in [k for k, v in g.items() if isinstance(v, list) and not v]:
        del g[key]  # glTF forbids empty arrays
    return b


def _jaw_samples(bound, rx: RigExport, steps: int = 11) -> list:
    """Jaw node pose (translation m, quaternion) for each jaw control at 0, 0.1, …, 1."""
    if not rx.jaw_controls:
        return []
    ws = [float(w) for w in np.linspace(0, 1, steps)]
    # every control's frames in one batch (each frame's pose is its own, bit for bit)
    _, keys, tau, q = _frame_arrays(bound, rx, [{c: w} for c in rx.jaw_controls for w in ws])
    j = keys.index("jaw")
    t, q = tau[:, j].tolist(), q[:, j].tolist()
    return [{"control": c, "poses": [{"w": w, "t": t[i * steps + s], "q": q[i * steps + s]} for s, w in enumerate(ws)]}
            for i, c in enumerate(rx.jaw_controls)]


def _eye_samples(bound, rx: RigExport, steps: int = 21) -> list:
    """Eye node quaternions for each eye control at −1 … 1 (for the viewer's sliders)."""
    out = []
    eyes = ("eye_L", "eye_R")
    ws = [float(w) for w in np.linspace(-1, 1, steps)]
    frames = [{c: w} for c in rx.eye_controls for w in ws]
    rig_poses = _Poses(bound, None)
    rig_poses.prefetch_parts(frames)
    Ts = [rig_poses.parts(f) for f in frames]
    eye4 = np.eye(4)
    q = quats_from_matrices(np.stack([T.get(eye, eye4)[:3, :3] for T in Ts for eye in eyes])).tolist()
    for i, c in enumerate(rx.eye_controls):
        poses = []
        for j, w in enumerate(ws):
            f = 2 * (i * steps + j)
            poses.append({"w": w, "eye_L": q[f], "eye_R": q[f + 1]})
        out.append({"control": c, "poses": poses})
    return out


_QUAT_ID = np.array([0.0, 0.0, 0.0, 1.0])
_QUAT_TOL = 1e-08 + 1e-05 * np.abs(_QUAT_ID)  # np.isclose's default atol and rtol


def _add_clip(b, head, bound, rx, name, times, frames, skin_node, nodes, cache=None, table=None):
    g = b.g
    mws, keys, taus, qs = _frame_arrays(bound, rx, frames, cache, table)
    t_acc = b.accessor(np.asarray(times, np.float32), FLOAT, "SCALAR", minmax=True)
    samplers, channels = [], []
    if rx.names:
        samplers.append({"input": t_acc, "output": b.accessor(mws.reshape(-1), FLOAT, "SCALAR"),
                         "interpolation": "LINEAR"})
        channels.append({"sampler": 0, "target": {"node": skin_node, "path": "weights"}})
    # per node: every frame's quaternion np.isclose to the identity (finite (0, 0, 0, 1): the
    # test reduces to |q − id| <= atol + rtol |id|), all nodes at once
    still = (np.abs(qs - _QUAT_ID) <= _QUAT_TOL).all(axis=(0, 2)) if len(mws) else None
    for key, nd in nodes.items():
        if key not in keys or not len(mws):
            continue
        j = keys.index(key)
        if still[j]:
            continue
        tr = taus[:, j]
        q = qs[:, j].copy()
        q *= np.sign(q[:, 3:4] + 1e-12)  # keep quaternions in one hemisphere for LINEAR slerp
        for path, arr in (("translation", tr), ("rotation", q)):
            samplers.append({"input": t_acc, "output": b.accessor(arr, FLOAT, None),
                             "interpolation": "LINEAR"})
            channels.append({"sampler": len(samplers) - 1, "target": {"node": nd, "path": path}})
    if channels:
        g["animations"].append({"name": name, "samplers": samplers, "channels": channels})


def write_glb(head, path, morphs: bool = True, animations: bool = True, sparse: bool = True,
              **options) -> dict:
    """Write ``head`` as a binary glTF 2.0 file, atomically.

    Parameters
    ----------
    head : adapt.head.Head
    path : path-like
        Output ``.glb``.
    morphs : bool
        Write morph targets (per control, per AU, ARKit's 52).
    animations : bool
        Write the expression clips and the demo sequence.
    sparse : bool
        Store morph targets that touch few vertices as sparse accessors.

    Returns
    -------
    dict
        :func:`read_glb_summary` of the written file.
    """
    from headfit import atomic

    b = _build(head, morphs=morphs, animations=animations, sparse=sparse, **options)
    data = b.glb()
    atomic.write_bytes(path, data)
    return summarize(b.g, b.bin.getbuffer())  # what parse_glb(data) would give back, unparsed


# --------------------------------------------------------------------------- reading

def parse_glb(data: bytes, path=None):
    """``(gltf_json, bin_chunk)`` of GLB bytes; raises HeadfitError on a malformed file."""
    from headfit.errors import HeadfitError

    if len(data) < 20 or data[:4] != b"glTF":
        raise HeadfitError("not a GLB file (bad magic)", path=path)
    _, version, total = struct.unpack_from("<4sII", data, 0)
    if version != 2 or total > len(data):
        raise HeadfitError(f"unsupported or truncated GLB (version {version}, {len(data)}/{total} bytes)",
                           path=path)
    off, js, bin_ = 12, None, b""
    while off + 8 <= total:
        ln, kind = struct.unpack_from("<I4s", data, off)
        chunk = data[off + 8: off + 8 + ln]
        if kind == b"JSON":
            js = json.loads(chunk.decode("utf-8"))
        elif kind == b"BIN\0":
            bin_ = chunk
        off += 8 + ln
    if js is None:
        raise HeadfitError("GLB has no JSON chunk", path=path)
    return js, bin_


def read_glb(path):
    """``(gltf_json, bin_chunk)`` of a ``.glb`` file."""
    from pathlib import Path

    from headfit.errors import HeadfitError

    try:
        data = Path(path).read_bytes()
    except OSError as e:
        raise HeadfitError(f"cannot read: {e.strerror}", path=path) from None
    return parse_glb(data, path)


_NP = {FLOAT: np.float32, UINT: np.uint32, USHORT: np.uint16, UBYTE: np.uint8}
_WIDTH = {"SCALAR": 1, "VEC2": 2, "VEC3": 3, "VEC4": 4, "MAT4": 16}


def read_accessor(g, bin_, index) -> np.ndarray:
    """Decode accessor ``index`` (dense, sparse or implicit zeros) to a numpy array."""
    a = g["accessors"][index]
    dt, w, n = _NP[a["componentType"]], _WIDTH[a["type"]], a["count"]

    def from_view(bv_index, count, dtype, width, extra_offset=0):
        bv = g["bufferViews"][bv_index]
        start = bv.get("byteOffset", 0) + extra_offset
        return np.frombuffer(bin_, dtype=dtype, count=count * width, offset=start).reshape(count, width)

    out = (from_view(a["bufferView"], n, dt, w, a.get("byteOffset", 0)).copy()
           if "bufferView" in a else np.zeros((n, w), dt))
    sp = a.get("sparse")
    if sp:
        idx = from_view(sp["indices"]["bufferView"], sp["count"], _NP[sp["indices"]["componentType"]],
                        1, sp["indices"].get("byteOffset", 0))[:, 0]
        out[idx] = from_view(sp["values"]["bufferView"], sp["count"], dt, w, sp["values"].get("byteOffset", 0))
    return out[:, 0] if w == 1 else out


def summarize(g, bin_) -> dict:
    meshes = {}
    for m in g.get("meshes", []):
        p = m["primitives"][0]
        meshes[m["name"]] = {
            "vertices": g["accessors"][p["attributes"]["POSITION"]]["count"],
            "triangles": g["accessors"][p["indices"]]["count"] // 3,
            "targets": len(p.get("targets", [])),
            "target_names": (m.get("extras") or {}).get("targetNames", []),
            "sparse_targets": sum("sparse" in g["accessors"][t["POSITION"]] or
                                  "bufferView" not in g["accessors"][t["POSITION"]]
                                  for t in p.get("targets", [])),
            "textured": "baseColorTexture" in g["materials"][p["material"]]["pbrMetallicRoughness"],
            "skinned": "JOINTS_0" in p["attributes"],
        }
    return {
        "meshes": meshes,
        "nodes": [n.get("name") for n in g.get("nodes", [])],
        "animations": [a["name"] for a in g.get("animations", [])],
        "skins": len(g.get("skins", [])),
        "images": len(g.get("images", [])),
        "asset_extras": g["asset"].get("extras", {}),
        "bytes_bin": len(bin_),
    }


def read_glb_summary(path) -> dict:
    """Summary of a ``.glb``: meshes (vertices, triangles, targets, names), nodes, animations."""
    return summarize(*read_glb(path))
