"""Apple ARKit's 52 face blendshapes, each mapped to the rig (muscles, jaw, eyelids, eye gaze).

ARKit names follow the *subject's* sides (``eyeBlinkLeft`` closes the subject's left eye), and
in the head frame the subject's left is +x. Each shape is resolved, in order, from:

1. a FACS action unit of the prototype's table (``mouthSmileLeft`` = AU12 on the left), split
   by side: a control whose displacement lies on one side goes to that side whole, a midline
   control (orbicularis oris, the jaw) goes to both at half weight — so Left + Right = the AU;
2. rig controls found by name (e.g. an ``orbicularis_oris`` sphincter for ``mouthPucker``);
3. the eye controls' measured directions (gaze: ``eyeLook*`` rotate the eye nodes);
4. a geometric approximation for what Waters' muscles cannot make (kind ``"synthetic"``):
   ``cheekPuff`` (cheeks pushed out along their normals — no air pressure in the model),
   ``tongueOut`` (the tongue mesh pushed out, the jaw dropped a little to let it through),
   ``mouthClose`` (lips together against an open jaw), ``mouthRoll*`` (lips rolled in),
   ``jawLeft``/``jawRight``/``jawForward`` when the rig's jaw only rotates open.

Every shape gets a ``note`` saying which of these it is; none is silently missing.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from adapt.export.poses import RigPoses
from adapt.export.rotations import quat_from_matrix
from prototype.muscles import rotate_about_axis

ARKIT_NAMES = [
    "eyeBlinkLeft", "eyeLookDownLeft", "eyeLookInLeft", "eyeLookOutLeft", "eyeLookUpLeft",
    "eyeSquintLeft", "eyeWideLeft",
    "eyeBlinkRight", "eyeLookDownRight", "eyeLookInRight", "eyeLookOutRight", "eyeLookUpRight",
    "eyeSquintRight", "eyeWideRight",
    "jawForward", "jawLeft", "jawRight", "jawOpen",
    "mouthClose", "mouthFunnel", "mouthPucker", "mouthLeft", "mouthRight",
    "mouthSmileLeft", "mouthSmileRight", "mouthFrownLeft", "mouthFrownRight",
    "mouthDimpleLeft", "mouthDimpleRight", "mouthStretchLeft", "mouthStretchRight",
    "mouthRollLower", "mouthRollUpper", "mouthShrugLower", "mouthShrugUpper",
    "mouthPressLeft", "mouthPressRight", "mouthLowerDownLeft", "mouthLowerDownRight",
    "mouthUpperUpLeft", "mouthUpperUpRight",
    "browDownLeft", "browDownRight", "browInnerUp", "browOuterUpLeft", "browOuterUpRight",
    "cheekPuff", "cheekSquintLeft", "cheekSquintRight",
    "noseSneerLeft", "noseSneerRight",
    "tongueOut",
]
assert len(ARKIT_NAMES) == 52 and len(set(ARKIT_NAMES)) == 52

# name -> (candidate AUs with weights, control-name keywords with weights, synthetic fallback)
# Sides are taken from the name's Left/Right suffix.
_SPEC = {
    "eyeBlink": ([("AU45", 1.0), ("AU43", 1.0), ("AU46", 1.0)], [("blink", 1.0)], None),
    "eyeSquint": ([("AU07", 1.0)], [("orbicularis_oculi", 0.6)], None),
    "eyeWide": ([("AU05", 1.0)], [("levator", 1.0), ("wide", 1.0)], None),
    "jawForward": ([("AU29", 1.0)], [("jaw_forward", 1.0), ("jaw_thrust", 1.0)], "jaw_shift_z"),
    "jawLeft": ([], [("jaw_left", 1.0)], "jaw_shift_x+"),
    "jawRight": ([], [("jaw_right", 1.0)], "jaw_shift_x-"),
    "jawOpen": ([("AU27", 1.0), ("AU26", 1.0)], [("jaw_open", 1.0), ("jaw", 1.0)], None),
    "mouthClose": ([], [], "mouth_close"),
    "mouthFunnel": ([("AU22", 1.0)], [("orbicularis_oris", 0.6)], None),
    "mouthPucker": ([("AU18", 1.0)], [("orbicularis_oris", 1.0)], None),
    "mouthSide": ([], [], "mouth_slide"),
    "mouthSmile": ([("AU12", 1.0)], [("zygomatic_major", 1.0)], None),
    "mouthFrown": ([("AU15", 1.0)], [("depressor_anguli", 1.0), ("triangularis", 1.0)], None),
    "mouthDimple": ([("AU14", 1.0)], [("buccinator", 1.0)], None),
    "mouthStretch": ([("AU20", 1.0)], [("risorius", 1.0)], None),
    "mouthRollLower": ([("AU28", 1.0)], [], "roll_lower"),
    "mouthRollUpper": ([("AU28", 1.0)], [], "roll_upper"),
    "mouthShrugLower": ([("AU17", 1.0)], [("mentalis", 1.0)], None),
    "mouthShrugUpper": ([("AU10", 0.5)], [("levator_labii", 0.5)], None),
    "mouthPress": ([("AU24", 1.0), ("AU23", 1.0)], [("orbicularis_oris", 0.4)], None),
    "mouthLowerDown": ([("AU16", 1.0)], [("depressor_labii", 1.0)], None),
    "mouthUpperUp": ([("AU10", 1.0)], [("levator_labii", 1.0)], None),
    "browDown": ([("AU04", 1.0)], [("corrugator", 1.0)], None),
    "browInnerUp": ([("AU01", 1.0)], [("frontalis_inner", 1.0), ("frontalis_medial", 1.0)], None),
    "browOuterUp": ([("AU02", 1.0)], [("frontalis_outer", 1.0), ("frontalis_lateral", 1.0)], None),
    "cheekPuff": ([("AU34", 1.0)], [], "cheek_puff"),
    "cheekSquint": ([("AU06", 1.0)], [("orbicularis_oculi", 1.0)], None),
    "noseSneer": ([("AU09", 1.0)], [("levator_labii_alaeque", 1.0), ("nasalis", 1.0)], None),
    "tongueOut": ([("AU19", 1.0)], [], "tongue_out"),
}
GAZE = {"Down": (0.0, -1.0), "Up": (0.0, 1.0), "In": None, "Out": None}
GAZE_DEG = 20.0  # synthetic gaze amplitude when the rig has no eye controls


@dataclass
class Shape:
    """One ARKit shape: the controls it stands for, its skin delta (mm) and a note."""

    name: str
    controls: dict
    delta: np.ndarray
    kind: str                       # "au" | "controls" | "gaze" | "synthetic" | "unavailable"
    note: str
    eye_rotation: dict = field(default_factory=dict)   # eye node -> quaternion (x, y, z, w)
    #: a synthetic shape's motion of the jaw (4x4, head frame, mm), which the parts on the jaw
    #: follow as the jaw-weighted skin does (a jaw shift, the tongue's quarter jaw drop); None:
    #: the jaw moves only as the shape's controls move it
    jaw: np.ndarray | None = None
    #: a synthetic shape's own motion of a part (part name -> 4x4, head frame, mm), after the
    #: jaw's: the tongue pushed out for ``tongueOut``
    parts: dict = field(default_factory=dict)


def split_name(name: str):
    """``"mouthSmileLeft"`` → (``"mouthSmile"``, ``"L"``); ``"mouthLeft"`` → (``"mouthSide"``, ``"L"``)."""
    if name in ("mouthLeft", "mouthRight"):
        return "mouthSide", name[5]
    for suffix, side in (("Left", "L"), ("Right", "R")):
        if name.endswith(suffix) and name not in ("jawLeft", "jawRight"):
            return name[: -len(suffix)], side
    return name, None


def control_sides(head, bound, rx) -> dict:
    """Control → +1 (subject's left, +x), −1 (right) or 0 (midline): from the ``_L``/``_R``
    suffix, else from where its displacement lies."""
    rest = np.asarray(head.vertices, float)
    scale = float(np.ptp(rest[:, 0])) or 1.0
    sides = {}
    x = rest[:, 0]
    half = {1: (x > 0, x < 0), -1: (-x > 0, -x < 0)}  # (own side, other side) masks
    for c in rx.deltas_by_control:
        v = rx.deltas_by_control[c]
        v0, v1, v2 = v[:, 0], v[:, 1], v[:, 2]
        d = np.sqrt(v0 * v0 + v1 * v1 + v2 * v2)  # np.linalg.norm(v, axis=1), the same sums
        if c.endswith(("_L", "_R")):
            s = 1 if c.endswith("_L") else -1
            own, other = (d * half[s][0]).sum(), (d * half[s][1]).sum()
            # the suffix decides, unless the field straddles the midline (mentalis pulls the
            # whole chin): then it is split by the smooth left/right mask like a midline muscle
            sides[c] = s if own > 3 * other else 0
            continue
        if d.sum() <= 0:
            sides[c] = 0
            continue
        cx = float((d * rest[:, 0]).sum() / d.sum())
        sides[c] = 0 if abs(cx) < 0.04 * scale else int(np.sign(cx))
    for c in rx.jaw_controls:
        sides[c] = 0
    return sides


def _sided(weights: dict, side, sides: dict) -> dict:
    if side is None:
        return dict(weights)
    want = 1 if side == "L" else -1
    out = {}
    for c, w in weights.items():
        s = sides.get(c, 0)
        if s == want:
            out[c] = w
        elif s == 0:
            out[c] = 0.5 * w
    return out


def side_mask(head, side, width: float | None = None) -> np.ndarray:
    """Per-vertex share of the subject's ``side`` ("L" = +x): 1 on that side, 0 on the other, a
    smoothstep across ``|x| < width`` (default 8% of the eye span); the two sides sum to 1."""
    x = np.asarray(head.vertices, float)[:, 0]
    w = width if width is not None else side_width(head)
    t = np.clip((x / w + 1.0) / 2.0, 0.0, 1.0)
    s = t * t * (3.0 - 2.0 * t)
    return s if side == "L" else 1.0 - s


def side_width(head, geo=None) -> float:
    """:func:`side_mask`'s default width: 8% of the eye span."""
    return 0.08 * (geo or _face_geometry(head))["size"]


def _scale_add(acc: dict, weights: dict, k: float):
    for c, w in weights.items():
        acc[c] = acc.get(c, 0.0) + k * float(w)


def _gaussian(head, centre, radius):
    """Gaussian fall-off cut to zero beyond 3σ, so the synthetic targets stay sparse."""
    v = np.asarray(head.vertices, float)
    g = np.exp(-np.sum((v - centre) ** 2, axis=1) / (2 * radius ** 2))
    g[g < np.exp(-4.5)] = 0.0
    return g


def _lm(head, name, default):
    p = head.landmarks.get(name) if head.landmarks else None
    return np.asarray(p, float) if p is not None else np.asarray(default, float)


def _face_geometry(head):
    """Landmark-based sizes: mouth corners, eye corners, lips; with bounding-box defaults."""
    v = np.asarray(head.vertices, float)
    lo = np.array([v[:, k].min() for k in range(3)])  # = v.min(0), without the short-axis reduction
    hi = np.array([v[:, k].max() for k in range(3)])
    c, size = (lo + hi) / 2, hi - lo
    front = hi[2]
    g = {
        "eye_L": _lm(head, "ibug46", [c[0] + 0.2 * size[0], c[1] + 0.1 * size[1], front]),
        "eye_R": _lm(head, "ibug37", [c[0] - 0.2 * size[0], c[1] + 0.1 * size[1], front]),
        "mouth_L": _lm(head, "ibug55", [c[0] + 0.1 * size[0], c[1] - 0.2 * size[1], front]),
        "mouth_R": _lm(head, "ibug49", [c[0] - 0.1 * size[0], c[1] - 0.2 * size[1], front]),
        "upper_lip": _lm(head, "ibug52", [c[0], c[1] - 0.17 * size[1], front]),
        "lower_lip": _lm(head, "ibug58", [c[0], c[1] - 0.23 * size[1], front]),
    }
    g["size"] = float(np.linalg.norm(g["eye_L"] - g["eye_R"])) or float(size[0] * 0.5)
    return g


def _lip_weight(head, which, geo):
    m = head.masks.get(f"{which}_lip") if head.masks else None
    w = _gaussian(head, geo[f"{which}_lip"], 0.12 * geo["size"])
    if m is not None and np.asarray(m).any():
        w = np.maximum(w * 0.5, np.asarray(m, float))
    return w


def _soft_edge(head, w, rings: int = 3) -> np.ndarray:
    """``w`` (per vertex) kept where it is, and continued outwards over ``rings`` rings of the
    mesh (each pass a vertex takes the mean of itself and its neighbours when that is more):
    a weight that ends at a mask's edge would crease the skin there. (The mean is over the
    corners of the vertex's triangles, so a neighbour shared by two triangles counts twice.)

    >>> from types import SimpleNamespace
    >>> strip = SimpleNamespace(faces=np.array([[0, 1, 2], [1, 3, 2], [2, 3, 4], [3, 5, 4]]))
    >>> _soft_edge(strip, np.array([1.0, 1, 0, 0, 0, 0]), rings=1).round(2).tolist()
    [1.0, 1.0, 0.33, 0.11, 0.0, 0.0]
    """
    f = np.asarray(head.faces, np.int64)
    n = len(w)
    keep = np.asarray(w, float)
    out = keep.copy()
    cnt = np.bincount(f.ravel(), np.full(f.size, 3.0), n)
    for _ in range(rings):
        acc = np.bincount(f.ravel(), np.repeat(out[f].sum(1), 3), n)
        out = np.maximum(keep, np.where(cnt > 0, acc / np.maximum(cnt, 1), out))
    return out


def _not_interior(head):
    m = head.masks.get("interior") if head.masks else None
    return 1.0 if m is None else (~np.asarray(m, bool)).astype(float)


#: A synthetic jaw shift (``jawLeft``/``jawRight``, and ``jawForward`` when the rig's jaw only
#: rotates), in eye spans: about 8.5 mm for a 90 mm eye span (ICT-FaceKit's average head moves
#: its chin 8.6 mm sideways).
JAW_SHIFT = 0.095


def _jaw_shift(kind, size) -> np.ndarray:
    """The translation (mm) of a synthetic jaw shift ``jaw_shift_{z,x+,x-}`` for an eye span
    of ``size``: what the jaw-weighted skin and the parts on the jaw both move by."""
    axis = {"z": [0, 0, 1.0], "x+": [1.0, 0, 0], "x-": [-1.0, 0, 0]}[kind.split("_")[-1]]
    return np.asarray(axis) * JAW_SHIFT * size


def _synthetic(kind, head, rx, jaw_open_delta, geo=None):
    """Geometric approximations for shapes outside the muscle model (mm deltas); ``geo`` is
    :func:`_face_geometry` when the caller has it."""
    geo = geo or _face_geometry(head)
    n = len(head.vertices)
    s = geo["size"]
    jw = np.asarray(rx.jaw_weights, float) if rx.jaw_weights is not None else np.zeros(n)
    if kind == "cheek_puff":
        return _cheek_puff(head, geo), (
            "synthetic: air behind closed lips — the lips pushed forward and a little together, the "
            "cheeks beside and below the mouth corners pushed out along their normals (air pressure is "
            "outside the muscle model)")
    if kind == "tongue_out":
        return 0.25 * jaw_open_delta, ("synthetic: the tongue pushed out between the lips (its own target on "
                                       "the tongue mesh), the jaw dropped by 25% to let it through")
    if kind == "mouth_close":
        # both lips back by what the jaw moved them: the lower lip wholly, the corners (whose
        # jaw weight both lips share half and half) with the upper lip beside them — returning
        # the lower lip alone folded the corners under an open jaw — and the upper lip's middle,
        # which the jaw does not move, not at all; the skin around less and less over a few
        # rings: a weight that stopped at the lips' edge left a crease beside each corner
        lips = np.maximum(_lip_weight(head, "lower", geo), _lip_weight(head, "upper", geo))
        w = _soft_edge(head, np.clip(lips, 0, 1), rings=6)
        d = -jaw_open_delta * w[:, None]
        return d, "synthetic: the lower lip returns towards the upper lip against jawOpen (use with jawOpen)"
    if kind in ("roll_lower", "roll_upper"):
        which = kind.split("_")[1]
        return _lip_roll(head, geo, which), (f"synthetic: the {which} lip rolled in over its root (its front "
                                             "turning back towards the teeth, its rim into the mouth)")
    if kind.startswith("mouth_slide"):
        return _mouth_slide(head, geo, 1.0 if kind.endswith("_L") else -1.0), (
            "synthetic: the mouth slides to the subject's " + ("left" if kind.endswith("_L") else "right")
            + " along the face (a turn about a vertical axis behind it), the far corner most (no Waters "
            "muscle carries both lips sideways)")
    if kind.startswith("jaw_shift"):
        return np.outer(jw, _jaw_shift(kind, s)), \
            "synthetic: jaw-weighted skin translated (the rig's jaw has no sideways motion)"
    raise KeyError(kind)


def _gaze_controls(poses, rx):
    """For each eye: (control, sign) → ((dx, dy) of the forward direction, 4x4) at ``sign``."""
    out = {"eye_L": {}, "eye_R": {}}
    poses.prefetch_parts([{c: sign} for c in rx.eye_controls for sign in (1.0, -1.0)])
    for c in rx.eye_controls:
        for sign in (1.0, -1.0):
            T = poses.parts({c: sign})
            for eye in out:
                if eye in T:
                    f = T[eye][:3, :3] @ np.array([0.0, 0.0, 1.0])
                    if abs(f[0]) > 1e-6 or abs(f[1]) > 1e-6:
                        out[eye][(c, sign)] = ((f[0], f[1]), T[eye])
    return out


def _rot(axis, deg):
    h = np.radians(deg) / 2
    a = np.asarray(axis, float)
    return np.concatenate([a * np.sin(h), [np.cos(h)]])


#: ``mouthRoll*``: the lip turns about a horizontal axis at its root — below and behind the
#: lower lip's middle (above and behind the upper's), in eye spans — by up to this angle
#: (degrees), each vertex by its share of the lip (:func:`_lip_weight`). ICT-FaceKit's average
#: head: the lower lip's front 9 mm up and 5 back, its rim 4 up and 13 back (into the mouth).
LIP_ROLL = {"root": (0.10, 0.14), "degrees": 35.0}


def _lip_roll(head, geo, which: str) -> np.ndarray:
    """The skin's displacement for the ``which`` ("lower"/"upper") lip rolled in: the lower
    lip's front turns up and back and its rim back into the mouth (the upper lip's front down
    and back), so the rims part rather than cross; the corners stay."""
    v = np.asarray(head.vertices, float)
    s = geo["size"]
    w = _lip_weight(head, which, geo)
    lip = np.asarray(geo[f"{which}_lip"], float)
    # the roll fades towards the corners, which stay where the lips meet (a smooth bump across)
    half = 0.5 * abs(float(geo["mouth_L"][0]) - float(geo["mouth_R"][0])) or 0.28 * s
    w = w * np.clip(1.0 - ((v[:, 0] - lip[0]) / (1.15 * half)) ** 2, 0.0, 1.0) ** 2
    up = 1.0 if which == "lower" else -1.0  # the root lies below the lower lip, above the upper
    ay, az = lip[1] - up * LIP_ROLL["root"][0] * s, lip[2] - LIP_ROLL["root"][1] * s
    phi = up * np.radians(LIP_ROLL["degrees"]) * w  # + turns the front (+z) towards +y
    # about −x: a positive angle turns the front (+z) towards +y
    return rotate_about_axis(v, np.array([0.0, ay, az]), (-1.0, 0.0, 0.0), phi) - v


#: ``mouthLeft``/``mouthRight``: how far the middle of the lips slides (mm, for an eye span of
#: 90 mm; ICT-FaceKit's average head slides its lips 14 mm, its far corner 17, its near one 9),
#: the fall-off of the slide around the mouth (standard deviations across, up and down, in eye
#: spans: the nose above hardly goes along, the chin below about half as far, the cheeks a
#: third), and how much more the far corner travels than the near one.
MOUTH_SLIDE_MM = 16.0
MOUTH_SLIDE_SIGMA = (0.42, 0.22, 0.33)
MOUTH_SLIDE_SKEW = 0.45


#: ``cheekPuff`` (mm for an eye span of 90 mm): how far the lips go forward, how far the
#: corners come together, and how far the cheeks beside the mouth bulge out (ICT-FaceKit's
#: average head: lips 8–9 mm forward, corners 14 forward and 3 inwards, cheeks about 5).
PUFF_MM = {"lips_forward": 16.0, "corners_in": 0.0, "cheeks_out": 9.0}


def _cheek_puff(head, geo) -> np.ndarray:
    """The skin's displacement for cheeks puffed with air behind closed lips (:data:`PUFF_MM`):
    the mouth region pushed forward (a Gaussian about the mouth, wider across than up, reaching
    the chin below), the corners drawn a little towards the midline, and a bulge outwards
    centred beside each corner (the buccal cheek, not the cheekbone)."""
    v = np.asarray(head.vertices, float)
    s = geo["size"]
    k = s / 90.0
    mL, mR = np.asarray(geo["mouth_L"], float), np.asarray(geo["mouth_R"], float)
    m = 0.5 * (mL + mR)
    dx, dy = v[:, 0] - m[0], v[:, 1] - m[1]
    sy = 0.21 * s
    lips = np.exp(-0.5 * ((dx / (0.4 * s)) ** 2 + (dy / sy) ** 2))
    lips[lips < np.exp(-4.5)] = 0.0
    d = np.zeros_like(v)
    d[:, 2] = PUFF_MM["lips_forward"] * k * lips
    half = 0.5 * abs(mL[0] - mR[0]) or 0.25 * s
    d[:, 0] = -PUFF_MM["corners_in"] * k * lips * np.tanh(dx / half)  # the corners come together
    bulge = np.zeros(len(v))
    for c in (mL, mR):
        centre = c + np.array([np.sign(c[0] - m[0] or 1) * 0.16 * s, 0.04 * s, 0.0])
        bulge = np.maximum(bulge, _gaussian(head, centre, 0.22 * s))
    # out from a vertical axis behind the mouth, not along the skin's normals: those turn
    # sharply at the mouth corners' crease, and pushing along them folds the corners
    out = np.c_[v[:, 0] - m[0], np.zeros(len(v)), v[:, 2] - (m[2] - 0.9 * s)]
    out /= np.maximum(np.linalg.norm(out, axis=1, keepdims=True), 1e-9)
    return (d + out * (PUFF_MM["cheeks_out"] * k * bulge)[:, None]) * np.reshape(_not_interior(head), (-1, 1))


def _mouth_slide(head, geo, sgn: float) -> np.ndarray:
    """The skin's displacement for the mouth sliding towards ``sgn`` x (+1: the subject's left).

    Each vertex turns about a vertical axis 0.9 eye spans behind the mouth by an angle that
    falls off with its distance from the mouth (a Gaussian, :data:`MOUTH_SLIDE_SIGMA`; the
    inside of the lips goes along, so the slit keeps its shape), so the
    lips move along the face's curve instead of through it; the far corner (the one the mouth
    slides towards the midline) a little more than the near one (:data:`MOUTH_SLIDE_SKEW`).
    """
    v = np.asarray(head.vertices, float)
    s = geo["size"]
    m = 0.5 * (np.asarray(geo["mouth_L"], float) + np.asarray(geo["mouth_R"], float))
    dx, dy = v[:, 0] - m[0], v[:, 1] - m[1]
    sx = MOUTH_SLIDE_SIGMA[0] * s
    sy = np.where(dy > 0, MOUTH_SLIDE_SIGMA[1], MOUTH_SLIDE_SIGMA[2]) * s
    w = np.exp(-0.5 * ((dx / sx) ** 2 + (dy / sy) ** 2))
    w *= 1.0 - MOUTH_SLIDE_SKEW * np.tanh(sgn * dx / (0.3 * s))
    w[w < np.exp(-4.5)] = 0.0
    radius = 0.9 * s
    a = sgn * (MOUTH_SLIDE_MM * s / 90.0) / radius * w  # radians: the middle's arc = the slide
    # about +y: a positive angle turns the front (+z) towards +x
    return rotate_about_axis(v, np.array([m[0], 0.0, m[2] - radius]), (0.0, 1.0, 0.0), a) - v


def arkit_shapes(head, bound, rx, poses=None) -> dict:
    """Resolve all 52 ARKit shapes for ``head`` (see the module docstring).

    ``rx`` is the partly built :class:`adapt.export.rig_targets.RigExport` (control targets, AU
    table, jaw controls and weights); control deltas are read from ``rx`` or recomputed from
    ``bound``. ``poses`` (a :class:`adapt.export.poses.RigPoses` of ``bound``) shares evaluated
    poses with the caller.
    """
    rest = np.asarray(head.vertices, float)
    n = len(rest)
    poses = RigPoses(bound, rest) if poses is None else poses

    def deform(w):
        return poses.delta(w) if w else np.zeros((n, 3))

    sides = control_sides(head, bound, rx)
    controls = list(getattr(head.rig, "controls", []))
    jaw_open_w = {}
    shapes = {}
    gaze = _gaze_controls(poses, rx)
    poses.prefetch([{c: sign} for c in rx.eye_controls for sign in (1.0, -1.0)])
    pending = {}  # name -> (weights, lateral, mid, side, kind, note): deformed below, in one batch
    geo = _face_geometry(head)
    width = side_width(head, geo)

    for name in ARKIT_NAMES:
        base, side = split_name(name)
        if base.startswith("eyeLook"):
            shapes[name] = _gaze_shape(name, base[7:], side, gaze, deform)
            _lids_follow(head, shapes[name], base[7:], side, rx.pivots.get(f"eye_{side}"))
            continue
        aus, keywords, synth = _SPEC[base]
        weights, how = {}, None
        found = [(au, k) for au, k in aus if au in rx.action_units]
        if found:
            for au, k in found[:1] if base != "mouthSide" else found:
                _scale_add(weights, rx.action_units[au], k)
            weights = {c: w for c, w in weights.items() if c in controls}
            how = "au", "from " + " + ".join(f"{k:g}×{au}" for au, k in (found if base == "mouthSide" else found[:1]))
        if not weights:
            for kw, k in keywords:
                hits = [c for c in controls if kw in c.lower()]
                if hits:
                    _scale_add(weights, {c: 1.0 for c in hits}, k)
                    how = "controls", f"from rig controls matching '{kw}'"
                    break
        mid = {}
        if weights and side is not None:
            mid = {c: w for c, w in weights.items() if sides.get(c, 0) == 0}
            weights = _sided(weights, side, sides)
        if base == "jawOpen" and weights:
            jaw_open_w = weights
        if weights:
            side_txt = {None: "", "L": ", subject's left side", "R": ", subject's right side"}[side]
            lateral = None
            if mid:
                # Midline controls (orbicularis oris, procerus) have no sides: their displacement
                # is split by a smooth mask across the midline, so Left + Right = the AU.
                lateral = {c: w for c, w in weights.items() if c not in mid}
                side_txt += (f"; midline {', '.join(sorted(mid))} split by a smooth left/right mask "
                             "(listed at half weight)")
            pending[name] = (weights, lateral, mid, side, how[0], how[1] + side_txt)
            shapes[name] = None
        elif synth:
            # resolved below, once jawOpen is known; a sided synthetic shape knows its side
            shapes[name] = ("synthetic", f"{synth}_{side}" if synth == "mouth_slide" else synth)
        else:
            shapes[name] = Shape(name, {}, np.zeros((n, 3)), "unavailable",
                                 f"unavailable: the rig has no control or AU for {base}; zero shape")
    poses.prefetch([w for p in pending.values() for w in ((p[1], p[2]) if p[1] is not None else (p[0],))]
                   + [jaw_open_w])
    for name, (weights, lateral, mid, side, kind, note) in pending.items():
        if lateral is not None:
            d = deform(lateral) + side_mask(head, side, width)[:, None] * deform(mid)
        else:
            d = deform(weights)
        shapes[name] = Shape(name, weights, d, kind, note)
    jaw_open_delta = deform(jaw_open_w)
    for name, s in list(shapes.items()):
        if isinstance(s, tuple):
            d, note = _synthetic(s[1], head, rx, jaw_open_delta, geo)
            # no rig controls reproduce a synthetic shape: clients set its target directly
            shapes[name] = Shape(name, {}, d, "synthetic", note, jaw=_synthetic_jaw(s[1], geo, jaw_open_w, poses),
                                 parts=_synthetic_parts(s[1], geo))
    for name, s in shapes.items():
        if name.startswith(LID_GUARDED):
            _clear_eyeball(head, s, split_name(name)[1], rx.pivots)
    return shapes


#: shapes whose lids :func:`_clear_eyeball` keeps outside the eyeball, and by how much (mm)
LID_GUARDED = ("eye", "cheekSquint")
LID_CLEARANCE_MM = 0.25
LID_LIFT_MAX_MM = 1.5
#: t samples along a target's straight path (0 … 1) on which the clearance is checked
_PATH_T = np.linspace(0.0, 1.0, 17)


#: Bisection steps for a lid vertex's lift: the cap over 2^16, well under a micrometre.
LIFT_BISECTIONS = 16


def _clear_eyeball(head, shape, side, pivots) -> None:
    """Keep the skin of ``shape`` outside the ``side`` eyeball all along the glb's straight path.

    A glTF morph target is linear: at weight t a vertex sits at ``rest + t·delta``, on the
    chord from rest to the shape's pose, and glTF has no in-between shapes. The lids' poses
    are rotations about the eye centre, so the chord of a turn by θ dips r(1 − cos θ/2)
    towards the centre (~1 mm for a blink's 45° at 12 mm) and cut into the eyeball at
    half weight. Each vertex near the eye whose path comes closer to the centre than the
    eyeball's surface (its radius in that direction, from the eye mesh) plus
    :data:`LID_CLEARANCE_MM` — or than it is at rest, for skin that starts closer — has its
    posed position carried radially out, by the least scale (bisection) that clears the
    whole path, at most :data:`LID_LIFT_MAX_MM`; the lift is then spread over four rings of
    moving neighbours (never lowered). So the lid at 1 rests just off the eyeball, and the
    path does not enter it (unless the skin starts inside it and turns too far).
    """
    part = (head.parts or {}).get(f"eye_{side}") if side else None
    centre = pivots.get(f"eye_{side}") if side else None
    if part is None or centre is None:
        return
    from scipy.spatial import cKDTree  # lazy: only the eye shapes need a direction lookup

    centre = np.asarray(centre, float)
    e = np.asarray(part.vertices, float) - centre
    er = np.linalg.norm(e, axis=1)
    tree = cKDTree(e / np.maximum(er, 1e-9)[:, None])
    rest = np.asarray(head.vertices, float)
    d = np.asarray(shape.delta, float)
    p0 = rest - centre
    r0 = np.linalg.norm(p0, axis=1)
    near = np.flatnonzero((np.abs(d).max(1) > 1e-6) & (r0 < er.max() + 8.0))
    if not len(near):
        return
    p0, p1, r0 = p0[near], p0[near] + d[near], r0[near]
    path = p0[None] + _PATH_T[:, None, None] * (p1 - p0)[None]  # (T, n, 3)
    pr = np.linalg.norm(path, axis=2)
    _, j = tree.query((path / np.maximum(pr, 1e-9)[..., None]).reshape(-1, 3))
    need = np.minimum(er[j].reshape(pr.shape) + LID_CLEARANCE_MM, r0[None])

    def clear(k, b=slice(None)):  # does the path with the pose scaled by k clear (vertices b)?
        q = p0[b][None] + _PATH_T[:, None, None] * (p1[b] * k[:, None] - p0[b])[None]
        return (np.linalg.norm(q, axis=2) >= need[:, b] - 1e-6).all(0)

    bad = np.flatnonzero(~clear(np.ones(len(near))))
    if not len(bad):
        return
    # skin that starts inside the eyeball (an adapted lid sunk into it) and turns far cannot
    # clear it on a chord without a bulge: the lift is capped, the rest of the dip stays
    r1 = np.linalg.norm(p1[bad], axis=1)
    lo, hi = np.ones(len(bad)), 1.0 + LID_LIFT_MAX_MM / np.maximum(r1, 1e-9)
    for _ in range(LIFT_BISECTIONS):
        mid = 0.5 * (lo + hi)
        ok = clear(mid, bad)
        hi, lo = np.where(ok, mid, hi), np.where(ok, lo, mid)
    lift = np.zeros(len(rest))
    lift[near[bad]] = (hi - 1.0) * r1
    # carried out with its neighbours (four rings, never less than it needs): a lone vertex
    # lifted off its ring folded the triangles between them
    moving = np.abs(d).max(1) > 1e-6
    lift = np.where(moving, _soft_edge(head, lift, rings=4), 0.0)
    on = np.flatnonzero(lift > 0)
    q1 = rest[on] - centre + d[on]
    out = d.copy()
    out[on] += q1 * (lift[on] / np.maximum(np.linalg.norm(q1, axis=1), 1e-9))[:, None]
    shape.delta = out
    shape.note += (f"; {len(on)} vertices carried out by up to {lift.max():.2f} mm so the straight "
                   f"path stays {LID_CLEARANCE_MM:g} mm outside the eyeball")


#: ``tongueOut``'s push of the tongue (mm forward and down for an eye span of 90 mm): its tip
#: ends about 20 mm in front of the lower front teeth, over the lower lip.
TONGUE_OUT_MM = (24.0, 5.0)


def _synthetic_parts(kind, geo) -> dict:
    """The parts a synthetic shape moves itself (:attr:`Shape.parts`)."""
    if kind != "tongue_out":
        return {}
    T = np.eye(4)
    k = geo["size"] / 90.0
    T[1, 3], T[2, 3] = TONGUE_OUT_MM[1] * k, TONGUE_OUT_MM[0] * k
    return {"tongue": T}


def _synthetic_jaw(kind, geo, jaw_open_w, poses):
    """The jaw motion a synthetic shape implies (:attr:`Shape.jaw`), for the parts it carries:
    a jaw shift's translation (as :func:`_synthetic` moves the jaw-weighted skin), the tongue's
    quarter of ``jawOpen`` (its skin is 0.25 × jawOpen's delta); None for the others."""
    if kind.startswith("jaw_shift"):
        T = np.eye(4)
        T[:3, 3] = _jaw_shift(kind, geo["size"])
        return T
    if kind == "tongue_out" and jaw_open_w:
        return poses.parts({c: 0.25 * w for c, w in jaw_open_w.items()}).get("jaw")
    return None


#: How far the lids follow the eyeball in an ``eyeLook*`` shape (a fraction of its turn, at the
#: lid's margin): the upper lid rides down with a lowered gaze and up with a raised one (less:
#: the levator is already up), both lids slide a little with a sideways one. ICT-FaceKit's
#: shapes move the upper lid 4.4 mm looking down, 2.1 up, 1.8 sideways, the lower 1.1–1.7.
LID_FOLLOW = {"Down": (0.9, 0.3), "Up": (0.45, 0.3), "In": (0.25, 0.25), "Out": (0.25, 0.25)}


def _lids_follow(head, shape, direction, side, centre) -> None:
    """Add to an ``eyeLook*`` shape's skin delta the lids turning with the eyeball about its
    centre (:data:`LID_FOLLOW`), the share falling smoothly from the lid's margin to nothing
    beyond the lid (its masks, the inside of the lid included, with a soft edge three rings
    wide outside them so no crease shows)."""
    q = shape.eye_rotation.get(f"eye_{side}")
    masks = head.masks or {}
    up, low = masks.get(f"upper_eyelid_{side}"), masks.get(f"lower_eyelid_{side}")
    if q is None or centre is None or up is None or low is None:
        return
    fu, fl = LID_FOLLOW[direction]
    w = np.where(np.asarray(up, bool), fu, 0.0) + np.where(np.asarray(low, bool), fl, 0.0)
    w = _soft_edge(head, w, rings=3)
    on = np.flatnonzero(w > 1e-4)
    if not len(on):
        return
    q = np.asarray(q, float)
    angle = 2.0 * np.arctan2(np.linalg.norm(q[:3]), q[3])
    axis = q[:3] / max(np.linalg.norm(q[:3]), 1e-12)
    p = np.asarray(head.vertices, float)[on]
    d = np.array(shape.delta, float)
    d[on] += rotate_about_axis(p, np.asarray(centre, float), axis, angle * w[on]) - p  # a share of the turn
    shape.delta = d
    shape.note += f"; the lids follow the eye ({fu:g} of its turn at the upper margin, {fl:g} at the lower)"


def _gaze_shape(name, direction, side, gaze, deform):
    """``eyeLook*``: the eye node's rotation (from the rig's gaze control when it has one)."""
    eye = f"eye_{side}"
    if direction in ("In", "Out"):
        # The left eye looks in (towards the nose) along −x; the right eye along +x.
        want = (-1.0 if (direction == "In") == (side == "L") else 1.0, 0.0)
    else:
        want = GAZE[direction]
    best, score = None, 0.0
    for key, ((dx, dy), T) in gaze.get(eye, {}).items():
        sc = dx * want[0] + dy * want[1]
        if sc > score and sc > 0.5 * np.hypot(dx, dy):
            best, score = key, sc
    if best is not None:
        c, sign = best
        T = gaze[eye][best][1]
        return Shape(name, {}, deform({c: sign}), "gaze",
                     f"gaze: {eye} node rotated as rig control {c} = {sign:+g} (the rig's control turns "
                     f"both eyes; this shape turns {eye} only); skin unchanged",
                     {eye: quat_from_matrix(T[:3, :3])})
    axis, deg = ((0.0, 1.0, 0.0), GAZE_DEG * want[0]) if want[1] == 0 else ((1.0, 0.0, 0.0), -GAZE_DEG * want[1])
    return Shape(name, {}, deform({}), "gaze",
                 f"gaze: {eye} node rotated {GAZE_DEG:g}° (no eye control in the rig); skin unchanged",
                 {eye: _rot(axis, deg)})
