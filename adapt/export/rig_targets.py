"""The morph targets, jaw weights and pivots a head's rig gives the glb (:func:`rig_export`).

Targets, in file order:

* one per rig control at weight 1 (every Waters muscle: exact, since a muscle evaluated from the
  rest pose is linear in its contraction; eyelid rotations are not linear and are sampled at
  weight 1);
* a corrective per jaw control (linear-blend skinning moves a vertex along the chord of the
  jaw's arc, the rig along the arc), in-betweens for the rotations (exact at weight ½), and lid
  × muscle cross terms (the rig turns the lids after the muscles moved them);
* one per FACS action unit of the prototype's table (``AU01`` …, zero-padded);
* Apple ARKit's 52 blendshapes (:mod:`adapt.export.arkit`).
"""

from __future__ import annotations

import copy
from dataclasses import dataclass, field

import numpy as np

from adapt.export import arkit
from adapt.export.morphs import absmax, rowmax_abs
from adapt.export.poses import RigPoses
from adapt.export.rotations import fixed_point, quat_to_matrix
from prototype import facs

_EYE4 = np.eye(4)


def _identity_flags(Ts, tol=1e-9) -> np.ndarray:
    """For each 4x4 (or None) of ``Ts``: None or ``np.allclose(T, I, atol=tol)`` (rtol 1e-5),
    all in one comparison."""
    out = np.ones(len(Ts), bool)
    have = [i for i, T in enumerate(Ts) if T is not None]
    if have:
        M = np.stack([np.asarray(Ts[i], float) for i in have])
        out[have] = (np.abs(M - _EYE4) <= tol + 1e-5 * _EYE4).all(axis=(1, 2))
    return out


def rig_controls(head) -> list[str]:
    """The names of the controls of ``head``'s rig (none without a rig)."""
    rig = head.rig
    return list(getattr(rig, "controls", []) or []) if rig is not None else []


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
        :attr:`target_deltas` and never makes the stacked copy).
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
    #: part name → ``[(target name, kind, (n, 3) delta mm)]``: the part's own targets, so that
    #: a client that drives morphs alone moves it (:func:`_part_targets`)
    part_targets: dict = field(default_factory=dict)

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


def at_level(rx: RigExport, lod) -> RigExport:
    """``rx`` for a finer skin (:class:`adapt.fit.lod.SkinLod`): every skin target's deltas and
    the jaw weights mapped by the level's operator, ``S Δ`` and ``S w`` (a copy; the parts'
    targets, pivots and tables are the coarse skin's, unchanged). Exact: a morph pose of the fine
    skin is ``S`` of the coarse one plus the level's fixed offset."""
    out = copy.copy(rx)
    out.deltas = [lod.refine(d) for d in rx.target_deltas]
    out.jaw_weights = lod.refine(rx.jaw_weights) if rx.jaw_weights is not None else None
    return out


def part_centroid(head, attach):
    """The mean of the vertices of the parts attached to ``attach`` (None without such parts)."""
    pts = [np.asarray(p.vertices, float) for p in head.parts.values() if p.attach == attach]
    return np.concatenate(pts).mean(0) if pts else None


def fit_jaw_weights(rest, moved, T):
    """Per-vertex w in [0, 1] with moved ≈ rest + w (T rest − rest), least squares."""
    full = rest @ T[:3, :3].T + T[:3, 3] - rest
    d = moved - rest
    den = np.einsum("ij,ij->i", full, full)
    w = np.where(den > 1e-12, np.einsum("ij,ij->i", d, full) / np.maximum(den, 1e-12), 0.0)
    return np.clip(w, 0.0, 1.0)


def facs_tables():
    """``(ACTION_UNITS, EXPRESSIONS, controls_for)`` from :mod:`prototype.facs`."""
    return dict(facs.ACTION_UNITS), dict(facs.EXPRESSIONS), facs.controls_for


def au_name(name) -> str:
    """``"AU1"``/``"au_01"``/``1`` → ``"AU01"`` (zero-padded, as the file names targets)."""
    s = str(name).upper().replace("_", "")
    digits = "".join(c for c in s if c.isdigit())
    suffix = s[s.rfind(digits[-1]) + 1:] if digits else ""
    return f"AU{int(digits):02d}{suffix}" if digits else s



@dataclass
class _TargetList:
    """The targets found so far, in file order: names, kinds, control weights, deltas."""

    names: list = field(default_factory=list)
    kinds: list = field(default_factory=list)
    controls: list = field(default_factory=list)
    deltas: list = field(default_factory=list)

    def add(self, name, kind, weights, delta):
        self.names.append(name)
        self.kinds.append(kind)
        self.controls.append(weights)
        self.deltas.append(delta)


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
    rest = np.asarray(head.vertices, float)
    n = len(rest)
    out = RigExport(deltas=np.zeros((0, n, 3)), jaw_weights=np.zeros(n))
    bound = bound if bound is not None else (head.bound_rig() if head.rig is not None else None)
    _default_pivots(out, head, rest)
    if bound is None:
        return out
    targets = _TargetList()
    controls = rig_controls(head)
    _rig_pivots(out, bound)
    poses = RigPoses(bound, rest)
    jaw_moves = _control_targets(out, targets, poses, bound, controls, eps)
    for c, moved, T in jaw_moves:
        r = _bind_space(rest, out.jaw_weights, moved, T)
        if absmax(r) > eps:
            out.control_targets[c] = len(targets.names)
            targets.add(f"{c}_corrective", "corrective", {c: 1.0}, r)
    _inbetween_targets(out, targets, poses, [c for c, _, _ in jaw_moves], eps)
    _cross_targets(out, targets, poses, bound, eps, cross_tol)
    _facs_targets(out, targets, poses, controls)
    _arkit_targets(out, targets, head, bound, poses)
    _part_targets(out, targets, head, poses, eps)
    out.names, out.kinds, out.target_controls = targets.names, targets.kinds, targets.controls
    out.deltas = targets.deltas if targets.deltas else np.zeros((0, n, 3))  # stacked only if read (see RigExport)
    return out


def _default_pivots(out: RigExport, head, rest):
    """Pivots at the part centroids (the jaw's at the skin's centroid without jaw parts); the
    rig's own rotation axes override them."""
    for key in ("jaw", "eye_L", "eye_R"):
        c = part_centroid(head, key)
        if c is None and key == "jaw":
            c = rest.mean(0)
        if c is not None:
            out.pivots[key] = c


def _rig_pivots(out: RigExport, bound):
    """The rig's own pivots when it exposes them (:class:`prototype.rig.BoundRig`)."""
    if getattr(bound, "jaw_pivot", None) is not None:
        out.pivots["jaw"] = np.asarray(bound.jaw_pivot, float)
    for s, ctr in (getattr(bound, "eye_centres", None) or {}).items():
        out.pivots[f"eye_{s}"] = np.asarray(ctr, float)


def _rig_jaw_weights(bound, n: int):
    """The rig's own jaw weights per skin vertex, or None when it does not expose them."""
    jaw = getattr(getattr(bound, "rig", None), "jaw", None)
    if jaw is None or getattr(jaw, "index", None) is None:
        return None
    rig_jw = np.zeros(n)
    rig_jw[np.asarray(jaw.index)] = np.asarray(jaw.weight, float)
    return rig_jw


def _control_targets(out: RigExport, targets: _TargetList, poses: RigPoses, bound, controls, eps) -> list:
    """One target per control that moves the skin; the jaw controls give the jaw weights and
    pivot instead, the eye controls the eye pivots. Returns the jaw controls' ``(control, skin at
    weight 1, jaw transform)``."""
    rest = poses.rest
    rig_jw = _rig_jaw_weights(bound, len(rest))
    # Every control at 1 and at ½ (the linearity check, the in-betweens), in one batch. A
    # Waters muscle is linear (prototype.rig.BoundRig.is_linear): its ½ pose differs from half
    # its 1 pose by rounding only, far below the 1e-6 mm test, so it is not asked.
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
                               else np.maximum(out.jaw_weights, fit_jaw_weights(rest, moved, T["jaw"])))
            continue
        for eye in ("eye_L", "eye_R"):
            if not ident[eye][i]:
                if c not in out.eye_controls:
                    out.eye_controls.append(c)
                if eye in out.pivots:
                    out.pivots[eye] = fixed_point(T[eye], out.pivots[eye])
        if absmax(d) <= eps:
            continue
        if not is_linear(c):
            dev = 0.5 * d
            dev = absmax(np.subtract(poses.delta({c: 0.5}), dev, out=dev))  # |half − d/2|
            if dev > 1e-6:
                out.nonlinear[c] = dev
        out.control_targets[c] = len(targets.names)
        out.deltas_by_control[c] = d
        targets.add(c, "control", {c: 1.0}, d)
    return jaw_moves


def _bind_space(rest, jaw_weights, moved, T):
    """The morph ``x`` that, skinned to the jaw transform ``T``, gives ``moved``.

    Linear-blend skinning moves a jaw vertex along the chord of its arc, the rig along the arc
    itself: a per-control corrective target (driven with the control's value) makes the pose
    exact at 0 and 1. Morphs come before skinning, so a corrective x is skinned too:
    (I + w (R − I)) x = moved − LBS(rest), one 3x3 solve per vertex.
    """
    w = jaw_weights
    lbs = rest + w[:, None] * (rest @ T[:3, :3].T + T[:3, 3] - rest)
    x = moved - lbs
    on = np.flatnonzero(w)  # elsewhere the matrix is I (x stays): solve only the jaw's rows
    Mi = np.eye(3)[None] + w[on, None, None] * (T[:3, :3] - np.eye(3))[None]
    x[on] = np.linalg.solve(Mi, x[on][..., None])[..., 0]
    return x


def _inbetween_targets(out: RigExport, targets: _TargetList, poses: RigPoses, jaw_moved, eps):
    """In-betweens for the rotations (lids, jaw): the residual at weight ½ of the linear scheme,
    driven with 4w(1 − w) so poses are exact at 0, ½ and 1 (the chord-vs-arc error of a
    rotation is close to that parabola in between)."""
    rest = poses.rest
    for c in list(out.nonlinear) + jaw_moved:
        i = out.control_targets.get(c)
        lin = 0.5 * targets.deltas[i] if i is not None else 0.0
        half = poses.moved({c: 0.5})
        if c in out.jaw_controls:
            r = _bind_space(rest, out.jaw_weights, half, poses.parts({c: 0.5})["jaw"]) - lin
        else:
            r = half - rest - lin
        if absmax(r) > eps:
            out.inbetween_targets[c] = len(targets.names)
            targets.add(f"{c}_inbetween", "inbetween", {c: 0.5}, r)


def _cross_targets(out: RigExport, targets: _TargetList, poses: RigPoses, bound, eps, cross_tol):
    """Lid × muscle cross terms.

    The rig turns the lids *after* the muscles moved them, so a lid rotation acts on muscle
    displacements too: deform({lid, m}) = rest + D_lid + D_m + X. X is linear in the muscle and
    close to linear in the lid weight: a target per overlapping pair, driven with w_lid · w_m
    (exact at lid weight 1).
    """
    rest = poses.rest
    lids = [c for c in out.nonlinear if c not in out.jaw_controls]
    movers = [c for c in out.deltas_by_control if c not in out.nonlinear]
    moves = {m: np.flatnonzero(rowmax_abs(out.deltas_by_control[m]) > eps) for m in movers}
    pairs = []
    for c in lids:
        touched = rowmax_abs(out.deltas_by_control[c]) > eps
        pairs += [(c, m) for m in movers if touched[moves[m]].any()]
    lid_rows, pair_rows = _lid_pair_rows(poses, bound, lids, pairs)
    for c, m in pairs:
        dc, dm = out.deltas_by_control[c], out.deltas_by_control[m]
        L = lid_rows.get(c)
        if L is None:
            x = poses.delta({c: 1.0, m: 1.0}) - dc
            x -= dm
            big = absmax(x) > cross_tol
        else:
            xl = pair_rows[c, m] if (c, m) in pair_rows else poses.moved({c: 1.0, m: 1.0})[L]
            xl = xl - rest[L]
            xl -= dc[L]
            xl -= dm[L]
            big = absmax(xl) > cross_tol  # = absmax of the whole X (zero off the rows)
            if big:
                x = np.zeros_like(rest)
                x[L] = xl
        if big:
            out.cross_targets[len(targets.names)] = (c, m)
            targets.add(f"{c}_x_{m}", "cross", {c: 1.0, m: 1.0}, x)


def _lid_pair_rows(poses: RigPoses, bound, lids, pairs):
    """``(lid rows, pair rows)``: the rows each lid turns, and each (lid, muscle) pair's pose on
    those rows, when the rig can say which they are.

    Off the lid's own rows the pair's pose is the muscle's, so X is 0 there: evaluated on the
    lid rows only when the rig says which they are (BoundRig.rotated_rows), and then only those
    rows of the poses are made when it can (BoundRig.deform_rows). Otherwise the whole poses are
    prefetched.
    """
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
    return lid_rows, pair_rows


def _facs_targets(out: RigExport, targets: _TargetList, poses: RigPoses, controls):
    """One target per FACS action unit (its controls' whole skin deformation at weight 1), and
    the AU and expression tables restricted to the rig's controls."""
    aus, exprs, controls_for = facs_tables()
    au_w = [{k: float(v) for k, v in dict(weights).items() if k in controls} for weights in aus.values()]
    poses.prefetch(au_w)
    for au, w in zip(aus, au_w):
        targets.add(au_name(au), "au", w, poses.delta(w))
    out.action_units = {au_name(k): {c: float(x) for c, x in dict(v).items()} for k, v in aus.items()}
    for e in exprs:
        try:
            out.expressions[e] = {k: float(v) for k, v in controls_for(e).items() if k in controls}
        except Exception:  # an expression the table cannot resolve is left out, not fatal
            continue


def _arkit_targets(out: RigExport, targets: _TargetList, head, bound, poses: RigPoses):
    """ARKit's 52 shapes (:func:`adapt.export.arkit.arkit_shapes`) as targets, with their notes."""
    shapes = arkit.arkit_shapes(head, bound, out, poses)
    for name in arkit.ARKIT_NAMES:
        s = shapes[name]
        targets.add(name, "arkit", s.controls, s.delta)
        out.notes[name] = s.note
        out.arkit[name] = {"controls": s.controls, "kind": s.kind, "note": s.note,
                           "eye_rotation": {k: list(map(float, q)) for k, q in s.eye_rotation.items()}}
        if s.jaw is not None:
            out.arkit[name]["jaw"] = np.asarray(s.jaw, float).tolist()
        if s.parts:
            out.arkit[name]["parts"] = {k: np.asarray(T, float).tolist() for k, T in s.parts.items()}


def _part_targets(out: RigExport, targets: _TargetList, head, poses: RigPoses, eps):
    """The moving parts' own morph targets (issue 18: every ARKit and AU target self-sufficient
    as a morph). A morph-only client (a face tracker driving ARKit weights by name, Blender shape
    keys) rotates no joint, so each part that moves gets the targets of the skin's that move it,
    under the same names: the lower teeth the jaw's, each eyeball its gaze (``eyeLook*``: the
    node rotation baked), the mouth socket its share of the jaw's (:attr:`prototype.model.Part.jaw_weight`).
    The socket hangs from the skull, so no joint carries it: it also gets one target per jaw
    control, which the clips drive along with the joint."""
    arkit_rot = {name: s.get("eye_rotation", {}) for name, s in out.arkit.items()}
    arkit_jaw = {name: np.asarray(s["jaw"], float) for name, s in out.arkit.items() if s.get("jaw") is not None}
    arkit_parts = {name: s.get("parts", {}) for name, s in out.arkit.items()}
    for pname, part in head.parts.items():
        if part.attach == "skull" and part.jaw_weight is None:
            continue
        rest = np.asarray(part.vertices, float)
        cands = [(c, "control", {c: 1.0}) for c in out.jaw_controls] if part.attach == "skull" else []
        cands += [(n, k, w) for n, k, w in zip(targets.names, targets.kinds, targets.controls) if k in ("au", "arkit")]
        poses.prefetch_parts([w for _, _, w in cands])
        items = []
        for name, kind, w in cands:
            T = poses.parts(w)
            if kind == "arkit" and name in arkit_jaw:  # a synthetic shape's own jaw motion
                T = {**T, "jaw": arkit_jaw[name]}
            moved = part.posed(T)
            own = arkit_parts.get(name, {}).get(pname) if kind == "arkit" else None
            if own is not None:  # a synthetic shape's own push of this part (the tongue out)
                own = np.asarray(own, float)
                moved = moved @ own[:3, :3].T + own[:3, 3]
            q = arkit_rot.get(name, {}).get(part.attach) if kind == "arkit" else None
            if q is not None:  # the eye's own turn of an eyeLook shape, about the eye's centre
                c = out.pivots.get(part.attach, rest.mean(0))
                moved = (moved - c) @ quat_to_matrix(q).T + c
            d = moved - rest
            if absmax(d) > eps:
                items.append((name, kind, d))
        out.part_targets[pname] = items

