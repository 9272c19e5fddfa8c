"""Animation clips of the rig: control-weight tracks and what they become in a glb.

A clip is a list of frames (control-weight dicts). The glb animates the skin's morph weights
(the per-control targets, their in-betweens and cross terms) and the jaw and eye nodes'
translations and rotations; :func:`frame_arrays` turns frames into both. The tracks themselves
(the six universal expressions, the demo sequence) depend on the expression table and the frame
rate only, so they are made once per process (:func:`clip_track`).
"""

from __future__ import annotations

import numpy as np

from adapt.export.glb import MM_TO_M
from adapt.export.poses import RigPoses, part_transforms
from adapt.export.rotations import quats_from_matrices
from adapt.export.rig_targets import RigExport
from headfit.memo import LRU
from prototype import keyframes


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


def demo_track(fps: float = 30.0):
    """The demo sequence (:data:`DEMO_KEYS`) sampled at ``fps``, as (times, [control weights per frame])."""
    kf = keyframes.parse_keyframes(DEMO_KEYS)
    times = np.arange(0.0, DEMO_KEYS[-1]["t"] + 1e-9, 1.0 / fps)
    return times, [{k: float(v) for k, v in keyframes.sample(kf, float(t)).items()} for t in times]


#: The ARKit-only demo clip: ARKit weights by name over time, what a face tracker sends (jaw,
#: gaze, smile, blink), played on the targets of those names alone: no joint, no rig control.
ARKIT_DEMO_KEYS = [
    (0.0, {}),
    (0.5, {"jawOpen": 0.8}),
    (1.0, {"jawOpen": 0.8, "eyeLookUpLeft": 1.0, "eyeLookUpRight": 1.0}),
    (1.5, {"mouthSmileLeft": 0.8, "mouthSmileRight": 0.8, "eyeLookInLeft": 1.0, "eyeLookOutRight": 1.0}),
    (2.0, {"eyeBlinkLeft": 1.0, "eyeBlinkRight": 1.0}),
    (2.5, {}),
]


def named_track(keys, fps: float = 30.0):
    """Weights by target name, linear between ``keys`` ``[(t, {name: weight})]`` (a name a key
    leaves out is 0 there), sampled at ``fps``: ``(times, [{name: weight} per frame])``.

    >>> t, frames = named_track([(0.0, {}), (1.0, {"jawOpen": 1.0})], fps=2)
    >>> t.tolist(), [f["jawOpen"] for f in frames]
    ([0.0, 0.5, 1.0], [0.0, 0.5, 1.0])
    """
    ts = np.array([t for t, _ in keys], float)
    names = sorted({n for _, w in keys for n in w})
    times = np.arange(0.0, ts[-1] + 1e-9, 1.0 / fps)
    cols = {n: np.interp(times, ts, [w.get(n, 0.0) for _, w in keys]) for n in names}
    return times, [{n: float(cols[n][i]) for n in names} for i in range(len(times))]


def demo_key():
    """What :func:`demo_track` depends on: the resolved demo keys."""
    kf = keyframes.parse_keyframes(DEMO_KEYS)
    return tuple((k.t, k.ease, tuple(sorted(k.weights.items()))) for k in kf)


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
    mw, keys, tau, q = frame_arrays(bound, rx, frames, cache)
    return [(mw[f], {key: (tau[f, i], q[f, i]) for i, key in enumerate(keys)}) for f in range(len(frames))]


class FrameTable:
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


_TRACKS = LRU(16)  # clip tracks, the same for every head of a prototype: key -> (times, table)


def clip_track(key, make):
    """``make()``'s ``(times, frames)`` as ``(times, FrameTable)``, made once per ``key`` (what
    the track depends on: the expression's weights or :func:`demo_key`, and the frame rate)."""
    def table():
        times, frames = make()
        return times, FrameTable(frames)

    return _TRACKS.get(key, table)


def frame_arrays(bound, rx: RigExport, frames, cache: dict | None = None, table=None):
    """:func:`frame_states` as arrays: morph weights (F, K), the node keys, their translations
    (F, len(keys), 3) in metres and quaternions (F, len(keys), 4). ``table`` is the frames'
    :class:`FrameTable` when the caller has it."""
    table = FrameTable(frames) if table is None else table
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
            cache[ck] = part_transforms(bound, uniq[ck]) if bound is not None else {}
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

def jaw_samples(bound, rx: RigExport, steps: int = 11) -> list:
    """Jaw node pose (translation m, quaternion) for each jaw control at 0, 0.1, …, 1."""
    if not rx.jaw_controls:
        return []
    ws = [float(w) for w in np.linspace(0, 1, steps)]
    # every control's frames in one batch (each frame's pose is its own, bit for bit)
    _, keys, tau, q = frame_arrays(bound, rx, [{c: w} for c in rx.jaw_controls for w in ws])
    j = keys.index("jaw")
    t, q = tau[:, j].tolist(), q[:, j].tolist()
    return [{"control": c, "poses": [{"w": w, "t": t[i * steps + s], "q": q[i * steps + s]} for s, w in enumerate(ws)]}
            for i, c in enumerate(rx.jaw_controls)]


def eye_samples(bound, rx: RigExport, steps: int = 21) -> list:
    """Eye node quaternions for each eye control at −1 … 1 (for the viewer's sliders)."""
    out = []
    eyes = ("eye_L", "eye_R")
    ws = [float(w) for w in np.linspace(-1, 1, steps)]
    frames = [{c: w} for c in rx.eye_controls for w in ws]
    rig_poses = RigPoses(bound, None)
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
