"""Global shape adaptation (Zhang, Sim & Tan, section 4.2) and beyond-the-paper alternatives.

The paper's step (``method="paper"``) works in an *adaptation frame* A whose y axis is the axis of
the cylindrical projection used by local adaptation:

1. the target F* is rotated and translated so that its eye line is parallel to x and its
   sagittal plane is the y-z plane (eqs 4–10);
2. the prototype F is rotated, scaled (anisotropically, with the cylinder-aware ``s_x`` of
   eq 16) and translated onto it (eqs 11–17).

The equations in the seed text are partly garbled (eqs 8, 9, 13 lost symbols in extraction); they
are reconstructed below from the surrounding prose and the figure: each rotation angle is the
angle between a vector and its goal, its sign is the sign of ``(a × b) · axis`` (right-hand rule),
which is exactly the rotation taking ``a`` onto ``b``. Where we deviate we say so:

* Eq 13 measures the tilt in the y-z plane (the only plane a rotation about x can change); the
  paper's 3D angle is the same when the mid-face points have no x offset.
* The paper's scanner frame had its (cylindrical scanner's) axis through the head, so eq 16 can
  use the eye midpoint's depth ``p*c_z`` straight from the scan. For scans in an arbitrary frame
  ("no restriction on the position and orientation") we estimate that depth as
  ``s_y · p^c_z`` (the prototype's eye depth scaled by eq 17's ``s_y``) unless
  ``target_depth="scan"`` asks for the paper's literal value.
* Eqs 4–10 leave the target's tilt about x as scanned (an upright subject in a cylindrical
  scanner). With ``level=True`` (default) we also rotate F* about x so that its eye-centre→mouth
  direction matches the prototype's; then any pose works and eq 13's ``r_x`` is ~0. With
  ``level=False`` the step is the paper's verbatim.
* The prototype's own frame is first shifted so that its cylinder axis (the vertical line
  through the head's centre) is its y axis, so that ``p^c_z`` in eq 16 is a radius.

Beyond the paper (``method="similarity"`` / ``"rbf"``): a robust least-squares similarity
(Umeyama, iteratively re-weighted with outlier rejection) from the prototype's landmarks to every
landmark lifted on the scan, then (``"rbf"``) a Gaussian-RBF pre-warp of the prototype towards
the lifted landmarks, as in the "RBF dense correspondence, then cylindrical projection" recipe.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from adapt.fit.folds import flipped_triangles
from headfit.triangles import unit_face_normals
from headfit.errors import HeadfitError
from landmarks.checks import eye_centres  # section 4.1 reference points (also a landmark check's)
from landmarks.names import PAPER_SIX

METHODS = ("paper", "similarity", "rbf")
#: The default method (one constant; the benchmark decides which is best).
DEFAULT_METHOD = "rbf"

EYE_CORNERS = ("right_eye_outer", "right_eye_inner", "left_eye_inner", "left_eye_outer")
NX = np.array([1.0, 0.0, 0.0])
NY = np.array([0.0, 1.0, 0.0])
NZ = np.array([0.0, 0.0, 1.0])


# --------------------------------------------------------------------------- rotations
def rot_x(a: float) -> np.ndarray:
    """Right-handed rotation by ``a`` radians about +x."""
    c, s = np.cos(a), np.sin(a)
    return np.array([[1, 0, 0], [0, c, -s], [0, s, c]], float)


def rot_y(a: float) -> np.ndarray:
    """Right-handed rotation by ``a`` radians about +y."""
    c, s = np.cos(a), np.sin(a)
    return np.array([[c, 0, s], [0, 1, 0], [-s, 0, c]], float)


def rot_z(a: float) -> np.ndarray:
    """Right-handed rotation by ``a`` radians about +z."""
    c, s = np.cos(a), np.sin(a)
    return np.array([[c, -s, 0], [s, c, 0], [0, 0, 1]], float)


def _angle(a, b) -> float:
    a, b = np.asarray(a, float), np.asarray(b, float)
    c = a @ b / (np.linalg.norm(a) * np.linalg.norm(b))
    return float(np.arccos(np.clip(c, -1.0, 1.0)))


def homogeneous(M: np.ndarray, t) -> np.ndarray:
    """4×4 matrix ``[M t; 0 1]``."""
    H = np.eye(4)
    H[:3, :3] = M
    H[:3, 3] = t
    return H


def apply(H: np.ndarray, points) -> np.ndarray:
    """Apply a 4×4 affine ``H`` to (…, 3) points."""
    p = np.asarray(points, float)
    return p @ H[:3, :3].T + H[:3, 3]


# --------------------------------------------------------------------------- reference points
# --------------------------------------------------------------------------- eqs 8-10, 13
def angle_y(p_le, p_re) -> float:
    """Eq 8: rotation about y that makes the x-z projection of the eye line parallel to +x.

    ``v = p^le|xz − p^re|xz``; ``r_y = ±arccos(v·n_x / |v|)``, positive iff
    ``(v × n_x) · n_y > 0``.
    """
    v = np.asarray(p_le, float) - np.asarray(p_re, float)
    v = np.array([v[0], 0.0, v[2]])
    if np.linalg.norm(v) < 1e-12:
        raise HeadfitError("eye centres coincide in the x-z plane; cannot find the eye line")
    a = float(np.arccos(np.clip(v @ NX / np.linalg.norm(v), -1, 1)))
    return a if np.cross(v, NX) @ NY > 0 else -a


def angle_z_magnitude(p_le, p_re) -> float:
    """Eq 9: ``|r_z| = arccos(v · v|xz / (|v| |v|xz|))``, the eye line's elevation from x-z."""
    v = np.asarray(p_le, float) - np.asarray(p_re, float)
    vxz = np.array([v[0], 0.0, v[2]])
    return _angle(v, vxz)


def angle_z(p_le, p_re, r_y: float) -> float:
    """Eq 10: sign of ``r_z`` from the eye line after rotating it by ``r_y`` about y.

    ``r_z = |r_z|`` iff ``(v' × n_x) · n_z > 0`` with ``v' = R_y(r_y) v`` (in the x-y plane).
    """
    v = np.asarray(p_le, float) - np.asarray(p_re, float)
    vp = rot_y(r_y) @ v
    m = angle_z_magnitude(p_le, p_re)
    return m if np.cross(vp, NX) @ NZ > 0 else -m


def angle_x(pc, pm, pc_t, pm_t) -> float:
    """Eq 13: face tilt ``r_x``, the angle from ``p^m'p^c'`` (prototype) to ``p*m'p*c'`` (target).

    Positive iff ``(a × b) · n_x > 0``. Measured in the y-z plane (see the module notes).
    """
    a = np.asarray(pc, float) - np.asarray(pm, float)
    b = np.asarray(pc_t, float) - np.asarray(pm_t, float)
    a[0] = b[0] = 0.0
    if np.linalg.norm(a) < 1e-12 or np.linalg.norm(b) < 1e-12:
        raise HeadfitError("the mouth coincides with the eye midpoint; cannot find the face tilt")
    r = _angle(a, b)
    return r if np.cross(a, b) @ NX > 0 else -r


# --------------------------------------------------------------------------- eqs 4-7
@dataclass
class TargetTransform:
    """Eqs 4–7: ``x*' = R*(x* − C*0) + T*`` (scan mm → adaptation frame)."""

    R: np.ndarray
    C0: np.ndarray
    T: np.ndarray
    r_y: float
    r_z: float
    r_x: float = 0.0  # our levelling (0 in the paper)

    @property
    def matrix(self) -> np.ndarray:
        return homogeneous(self.R, self.T - self.R @ self.C0)


def target_transform(lm_t: dict, depth: float | None = None, level_to=None) -> TargetTransform:
    """Eqs 4–10 for the target landmarks ``lm_t`` (mm).

    Parameters
    ----------
    depth : float, optional
        ``T*_z``. The paper keeps the scan's own ``p*c_z`` (eqs 6–7, ``t*_z = 0``); pass a value
        to place the eye midpoint at that distance in front of the cylinder axis instead.
    level_to : (3,) array, optional
        Goal direction (y-z plane) of the eye-centre→mouth vector; ``None`` = the paper (no tilt).
    """
    p_le, p_re, p_c = eye_centres(lm_t)
    r_y = angle_y(p_le, p_re)  # eq 8
    r_z = angle_z(p_le, p_re, r_y)  # eqs 9-10
    R = rot_z(r_z) @ rot_y(r_y)  # first about y, then about z (section 4.2)
    r_x = 0.0
    if level_to is not None:
        m = R @ (np.asarray(lm_t["upper_lip_top"], float) - p_c)
        g = np.asarray(level_to, float)
        r_x = angle_x(np.zeros(3), m, np.zeros(3), g)  # rotate m onto g about x (eq 13's rule)
        R = rot_x(r_x) @ R
    C0 = p_c  # eq 5
    t = np.array([-p_c[0], 0.0, 0.0])  # eq 7
    T = p_c + t  # eq 6
    if depth is not None:
        T[2] = depth
    return TargetTransform(R=R, C0=C0, T=T, r_y=r_y, r_z=r_z, r_x=r_x)


# --------------------------------------------------------------------------- eqs 11-17
@dataclass
class PrototypeTransform:
    """Eqs 11–12: ``x' = S R (x − C0) + T``."""

    S: np.ndarray
    R: np.ndarray
    C0: np.ndarray
    T: np.ndarray
    angles: tuple

    @property
    def matrix(self) -> np.ndarray:
        M = self.S @ self.R
        return homogeneous(M, self.T - M @ self.C0)


def scale_factors(lm_p_rot: dict, lm_t_rot: dict, pc_z: float, pc_t_z: float):
    """Eqs 16–17: the scaling factors ``(s_x, s_y, s_z)``.

    Parameters
    ----------
    lm_p_rot, lm_t_rot : dict
        Prototype landmarks rotated by ``R`` and target landmarks transformed by eq 4.
    pc_z, pc_t_z : float
        Distances of ``p^c`` and ``p*c`` in front of the cylinder axis (the y axis).

    Eq 16: ``s_x = |p^c_z| |p*le − p*re| / (|p*c_z| |p^le − p^re|)`` makes the eyes coincide
    *after the cylindrical projection* (equal angles, not equal lengths). Eq 17:
    ``s_y = |p*c − p*m| / |p^c − p^m|``, ``s_z = |p*m_z − p*h_z| / |p^m_z − p^h_z|``.
    """
    p_le, p_re, p_c = eye_centres(lm_p_rot)
    q_le, q_re, q_c = eye_centres(lm_t_rot)
    if abs(pc_t_z) < 1e-9 or abs(pc_z) < 1e-9:
        raise HeadfitError("eye midpoint lies on the cylinder axis; cannot scale (eq 16)")
    s_x = abs(pc_z) * np.linalg.norm(q_le - q_re) / (abs(pc_t_z) * np.linalg.norm(p_le - p_re))
    s_y = np.linalg.norm(q_c - lm_t_rot["upper_lip_top"]) / np.linalg.norm(p_c - lm_p_rot["upper_lip_top"])
    dz_p = abs(lm_p_rot["upper_lip_top"][2] - lm_p_rot["hairline"][2])
    dz_t = abs(lm_t_rot["upper_lip_top"][2] - lm_t_rot["hairline"][2])
    s_z = dz_t / dz_p if dz_p > 1e-9 else s_y
    return float(s_x), float(s_y), float(s_z)


def prototype_transform(lm_p: dict, lm_t_aligned: dict, pc_t_z: float | None = None) -> PrototypeTransform:
    """Eqs 11–17: place the prototype (landmarks ``lm_p``, axis = its y axis) onto the aligned target.

    ``pc_t_z`` is the target eye midpoint's distance in front of the axis (``p*c_z`` of eq 16);
    by default taken from ``lm_t_aligned``.
    """
    p_le, p_re, p_c = eye_centres(lm_p)
    r_y = angle_y(p_le, p_re)
    r_z = angle_z(p_le, p_re, r_y)
    Ryz = rot_z(r_z) @ rot_y(r_y)
    rel = {k: Ryz @ (np.asarray(v, float) - p_c) + p_c for k, v in lm_p.items()}
    q_le, q_re, q_c = eye_centres(lm_t_aligned)
    r_x = angle_x(eye_centres(rel)[2], rel["upper_lip_top"], q_c, lm_t_aligned["upper_lip_top"])  # eq 13
    R = rot_x(r_x) @ Ryz
    rot = {k: R @ (np.asarray(v, float) - p_c) + p_c for k, v in lm_p.items()}
    s = scale_factors(rot, lm_t_aligned, p_c[2], q_c[2] if pc_t_z is None else pc_t_z)
    S = np.diag(s)  # eq 12
    t = np.array([-p_c[0], q_c[1] - p_c[1], 0.0])  # eq 15
    T = p_c + t  # eq 14
    return PrototypeTransform(S=S, R=R, C0=p_c, T=T, angles=(r_x, r_y, r_z))


# --------------------------------------------------------------------------- beyond the paper
def umeyama(src, dst, weights=None, scale=True):
    """Weighted least-squares similarity ``dst ≈ s R src + t`` (Umeyama 1991). Returns ``(s, R, t)``."""
    src, dst = np.asarray(src, float), np.asarray(dst, float)
    w = np.ones(len(src)) if weights is None else np.asarray(weights, float)
    w = w / w.sum()
    ms, md = w @ src, w @ dst
    a, b = src - ms, dst - md
    C = (b * w[:, None]).T @ a
    U, D, Vt = np.linalg.svd(C)
    E = np.eye(3)
    if np.linalg.det(U) * np.linalg.det(Vt) < 0:
        E[2, 2] = -1
    R = U @ E @ Vt
    var = (w * (a**2).sum(1)).sum()
    s = float(np.trace(np.diag(D) @ E) / var) if scale else 1.0
    t = md - s * R @ ms
    return s, R, t


#: no landmark within this distance (mm) of the similarity's prediction is an outlier: a generic
#: head differs from a person by several mm at the chin and the mouth corners (MeshMonk's SIMPOP
#: faces: up to 6.7 mm), and with a floor of 1.5 mm the MAD threshold shrank with every refit
#: until only the eye corners and the lip top were left; a wrong click is further off than this
OUTLIER_FLOOR_MM = 8.0


#: The hairline (trichion) is the least reliable of the six clicks: it recedes, hides under a
#: fringe, and on a bald head it is a guess. It counts this much of a click in the similarity...
HAIRLINE_WEIGHT = 0.5
#: ...and may change the head's scale against the eyes and the lip by at most this fraction;
#: beyond, it disagrees with the facial-thirds estimate (the prototype's forehead height carried
#: by the eyes and the lip) and is left out, with a warning.
HAIRLINE_MAX_SCALE_CHANGE = 0.03


def hairline_similarity(src, dst, names, floor: float = OUTLIER_FLOOR_MM):
    """The robust similarity with the hairline kept in its place (issue 16).

    The other clicks fix the similarity (:func:`robust_similarity`); the hairline then joins the
    inliers with :data:`HAIRLINE_WEIGHT` when that changes the scale by at most
    :data:`HAIRLINE_MAX_SCALE_CHANGE`, and is left out otherwise. Returns
    ``(s, R, t, inliers, report)``; ``report`` says which hairline was used (``"clicked"`` or
    ``"estimate"``), how far the click lies from the estimate (mm) and the scale it would have given.
    """
    names = list(names)
    h = names.index("hairline")
    rest = np.array([i for i in range(len(names)) if i != h])
    s0, R0, t0, inl_rest = robust_similarity(src[rest], dst[rest], floor=floor)
    estimate = s0 * R0 @ src[h] + t0  # the prototype's hairline carried by the eyes and the lip
    distance = float(np.linalg.norm(dst[h] - estimate))
    keep = rest[inl_rest]
    w = np.r_[np.ones(len(keep)), HAIRLINE_WEIGHT]
    s1, R1, t1 = umeyama(src[np.r_[keep, h]], dst[np.r_[keep, h]], weights=w)
    inl = np.zeros(len(names), bool)
    inl[keep] = True
    report = {"distance_mm": distance, "scale_with_click": float(s1), "scale_without": float(s0)}
    if abs(s1 / s0 - 1.0) <= HAIRLINE_MAX_SCALE_CHANGE:
        inl[h] = True
        return s1, R1, t1, inl, {**report, "used": "clicked"}
    return s0, R0, t0, inl, {**report, "used": "estimate"}


def robust_similarity(src, dst, iterations: int = 10, k: float = 3.0, floor: float = OUTLIER_FLOOR_MM):
    """Similarity with outlier rejection: refit on points within ``max(k·1.4826·MAD, floor)``.

    Returns ``(s, R, t, inliers)``; needs at least 4 points (at least 4 stay inliers). ``floor``
    is in the units of ``dst`` (mm in :func:`align`).
    """
    src, dst = np.asarray(src, float), np.asarray(dst, float)
    n = len(src)
    if n < 3:
        raise HeadfitError(f"need at least 3 landmarks for a similarity, found {n}")
    inl = np.ones(n, bool)
    for _ in range(iterations):
        s, R, t = umeyama(src[inl], dst[inl])
        r = np.linalg.norm(dst - (s * src @ R.T + t), axis=1)
        med = np.median(r[inl])
        thr = max(k * 1.4826 * np.median(np.abs(r[inl] - med)) + med, floor)
        new = r <= thr
        if new.sum() < min(4, n):
            new = r <= np.sort(r)[min(4, n) - 1]
        if np.array_equal(new, inl):
            break
        inl = new
    s, R, t = umeyama(src[inl], dst[inl])
    return s, R, t, inl


@dataclass
class RBFWarp:
    """Gaussian-RBF displacement field ``x + Σ w_j exp(−|x − c_j|² / 2σ²)``; zero far away."""

    centres: np.ndarray
    weights: np.ndarray
    sigma: float

    def __call__(self, points) -> np.ndarray:
        p = np.asarray(points, float)
        if len(self.centres) == 0:
            return p.copy()
        c = self.centres
        # |p − c|² expanded: one matrix product, no (N, K, 3) temporary
        d2 = np.einsum("ij,ij->i", p, p)[:, None] - 2.0 * (p @ c.T) + np.einsum("ij,ij->i", c, c)[None]
        return p + np.exp(np.maximum(d2, 0.0) * (-0.5 / self.sigma**2)) @ self.weights


def fit_rbf(src, dst, sigma: float, smoothing: float = 1e-3, soft=None) -> RBFWarp:
    """Interpolating RBF warp taking ``src`` to ``dst`` (ridge ``smoothing`` keeps it stable).

    ``soft`` : optional (n,) extra ridge per point: a point with a large value only nudges the
    warp instead of being interpolated."""
    src, dst = np.asarray(src, float), np.asarray(dst, float)
    d2 = ((src[:, None] - src[None]) ** 2).sum(-1)
    K = np.exp(-d2 / (2 * sigma**2))
    ridge = smoothing * np.ones(len(src)) + (0.0 if soft is None else np.asarray(soft, float))
    W = np.linalg.solve(K + np.diag(ridge), dst - src)
    return RBFWarp(src, W, float(sigma))


class RBFChain:
    """Warps applied one after the other (:func:`fit_rbf_levels`)."""

    def __init__(self, warps):
        self.warps = list(warps)

    def __call__(self, points) -> np.ndarray:
        p = np.asarray(points, float)
        for w in self.warps:
            p = w(p)
        return p


#: Coarse to fine: (width × σ, extra ridge on every point) of each level of the pre-warp. A
#: single Gaussian level that must move a point 8 mm beside a clicked one 11 mm away rings:
#: its opposite-signed weights drag what lies beyond (a nose 3–4 mm down with the lower lip
#: moved up). A wide, smoothed level first, then a narrower one for what is left, never
#: narrower than the floor of :func:`rbf_width` (below it 68 clicks pulled closed lips through
#: each other). Chosen with ``benchmarks/bench_adapt_accuracy.py`` on ICT identities 10–29 and
#: checked on unseen ones; nearby widths and ridges behave alike.
RBF_LEVELS = ((1.5, 1.0), (0.6, 0.0))


def fit_rbf_levels(src, dst, sigma: float, smoothing: float = 1e-3, soft=None, levels=None,
                   min_width: float = 0.0) -> RBFChain:
    """:func:`fit_rbf` level by level (``levels``: (width factor, extra ridge) pairs, default
    :data:`RBF_LEVELS`), each level fitted to what the previous ones left between their image
    of ``src`` and ``dst``; no level narrower than ``min_width``."""
    src, dst = np.asarray(src, float), np.asarray(dst, float)
    soft = np.zeros(len(src)) if soft is None else np.asarray(soft, float)
    warps, cur = [], src
    for width, ridge in RBF_LEVELS if levels is None else levels:
        w = fit_rbf(cur, dst, max(sigma * width, min_width), smoothing, soft + ridge)
        warps.append(w)
        cur = w(cur)
    return RBFChain(warps)


#: RBF width = RBF_SPACING × the landmarks' median nearest-neighbour distance, kept within
#: RBF_WIDTH_RANGE × the eye distance (tuned on ICT identities, not the benchmark's: the upper
#: end, which the paper's six reach, is narrow enough once the midline-profile points fill in
#: the middle of the face; 68 landmarks sit at the lower end)
RBF_SPACING = 2.0
RBF_WIDTH_RANGE = (0.3, 0.42)
#: landmarks named PROFILE_PREFIX… (the midline profile) or "lips_…" (:mod:`adapt.fit.lips`) are
#: geometric picks: extra RBF ridge (kernel value at 0 = 1)
PROFILE_PREFIX = "profile_"
GEOMETRIC_PREFIXES = (PROFILE_PREFIX, "lips_", "brows_")
PROFILE_RIDGE_DEFAULT = 3.0
#: the two corner picks (chord rules) are surer than the extremum picks and steer more; the
#: mouth corners (adapt.fit.lips) lie in between (ridges tuned on ICT identities 10–29)
PROFILE_RIDGE = {"profile_subnasale": 0.3, "profile_labrale_inferius": 0.3,
                 "lips_corner_right": 1.0, "lips_corner_left": 1.0,
                 # the brows' margins from colour (adapt.fit.brows), as sure as the corners
                 **{f"brows_ibug{i}": 1.0 for i in range(18, 28)}}


def _eye_distance(lm_proto, scale: float = 1.0, proto_vertices=None) -> float:
    """The prototype's eye distance at ``scale`` (a quarter of its size without eye landmarks)."""
    try:
        p_le, p_re, _ = eye_centres(lm_proto)
        return scale * float(np.linalg.norm(p_le - p_re))
    except (KeyError, TypeError):
        return 0.25 * scale * float(np.ptp(np.asarray(proto_vertices), axis=0).max())


def rbf_width(centres, lm_proto=None, scale: float = 1.0, proto_vertices=None) -> float:
    """Width σ of the Gaussian pre-warp for landmark ``centres`` (already scaled, mm).

    A few landmarks far apart (the paper's six, with the midline-profile points) need a wide
    kernel that reaches across a feature (0.42 × the eye distance); dense landmarks (68 iBUG
    points) are better served by a kernel about as wide as their spacing, which lets the warp
    follow each feature instead of averaging neighbouring ones (68 points: mean error 1.63 →
    1.40 mm on ICT identities 10–17; the floor of 0.3 × the eye distance keeps the closed-mouth
    inner-lip clicks from pulling the lips through each other).
    """
    c = np.asarray(centres, float)
    e = _eye_distance(lm_proto, scale, proto_vertices)
    lo, hi = RBF_WIDTH_RANGE[0] * e, RBF_WIDTH_RANGE[1] * e
    if len(c) < 2:
        return hi
    d = np.linalg.norm(c[:, None] - c[None], axis=-1)
    np.fill_diagonal(d, np.inf)
    return float(np.clip(RBF_SPACING * np.median(d.min(1)), lo, hi))


# --------------------------------------------------------------------------- the result
@dataclass
class Alignment:
    """Result of global adaptation.

    Frames: *scan* (scan units), *A* (the adaptation frame, mm, cylinder axis ``axis``), *head*
    (+y up, looking +z, mm; the prototype's frame at the subject's size).

    Attributes
    ----------
    scan_to_frame : (4, 4)   scan → A (rigid, times the unit scale)
    frame_to_head : (4, 4)   A → head (rigid)
    proto_to_frame : (4, 4)  prototype → A (affine; eq 11 for the paper)
    warp : callable or None  extra displacement in A applied after ``proto_to_frame`` (RBF)
    axis : ((3,), (3,))      point on and unit direction of the cylinder axis, in A
    """

    method: str
    scan_to_frame: np.ndarray
    frame_to_head: np.ndarray
    proto_to_frame: np.ndarray
    axis: tuple
    warp: object = None
    params: dict = field(default_factory=dict)
    inliers: list = field(default_factory=list)

    @property
    def scan_to_head(self) -> np.ndarray:
        return self.frame_to_head @ self.scan_to_frame

    def prototype_in_frame(self, points) -> np.ndarray:
        p = apply(self.proto_to_frame, points)
        return self.warp(p) if self.warp is not None else p

    def scan_in_frame(self, points) -> np.ndarray:
        return apply(self.scan_to_frame, points)


def prototype_axis(vertices) -> np.ndarray:
    """(x, z) of the prototype's cylinder axis: the centre of its bounding box in x and z."""
    v = np.asarray(vertices, float)
    lo, hi = v.min(0), v.max(0)
    return np.array([(lo[0] + hi[0]) / 2, 0.0, (lo[2] + hi[2]) / 2])


def _fold_free_prewarp(centres, goals, sigma, soft, lm_proto, s, proto_vertices, proto_faces):
    """The RBF pre-warp from ``centres`` to ``goals``, smoothed (ridge ×10 per try) until it
    folds no triangle of the prototype scaled by ``s``. Returns ``(warp, smoothing)``, or
    ``(None, None)`` when it would still fold."""
    smoothing = 1e-3
    # no level narrower than the floor of rbf_width: dense clicks of a closed mouth would
    # pull the lips through each other
    floor = RBF_WIDTH_RANGE[0] * _eye_distance(lm_proto, s, proto_vertices)
    warp = fit_rbf_levels(centres, goals, sigma, smoothing, soft, min_width=floor)
    if proto_faces is not None:
        P = s * np.asarray(proto_vertices, float)
        ref = unit_face_normals(P, proto_faces)
        while flipped_triangles(warp(P), proto_faces, ref).any():
            smoothing *= 10
            if smoothing > 10:
                return None, None
            warp = fit_rbf_levels(centres, goals, sigma, smoothing, soft, min_width=floor)
    return warp, smoothing


def check_landmarks(lm: dict, names, where="landmarks") -> None:
    """Degenerate sets: missing names, coinciding eyes, the mouth above the eyes."""
    missing = [n for n in names if n not in lm]
    if missing:
        raise HeadfitError(f"missing landmark(s) {', '.join(missing)}", path=where)
    p_le, p_re, p_c = eye_centres(lm)
    m = np.asarray(lm["upper_lip_top"], float)
    e = np.linalg.norm(p_le - p_re)
    if e < 1e-6 or e < 0.1 * np.linalg.norm(m - p_c):
        raise HeadfitError("the eye centres (nearly) coincide", path=where)
    if "hairline" in lm:
        h = np.asarray(lm["hairline"], float)
        up = h - p_c
        if np.linalg.norm(up) > 1e-9 and (m - p_c) @ up > 0:
            raise HeadfitError("the mouth is above the eyes (on the hairline's side)", path=where)


def align(lm_proto: dict, lm_target: dict, proto_vertices, method: str = DEFAULT_METHOD,
          mm_per_unit: float = 1.0, target_depth: str = "estimate", level: bool = True,
          rbf_sigma: float | None = None, proto_faces=None) -> Alignment:
    """Global adaptation of the prototype onto the target landmarks.

    Parameters
    ----------
    lm_proto : dict
        Prototype landmarks (head frame, mm).
    lm_target : dict
        Landmarks lifted onto the scan (scan frame, scan units).
    proto_vertices : (N, 3)
        Prototype skin, to place the cylinder axis.
    method : {"paper", "similarity", "rbf"}
    mm_per_unit : float
        Millimetres per scan unit.
    target_depth : {"estimate", "scan"}
        Paper only: eq 16's ``p*c_z`` estimated (any scan frame) or the scan's own (literal).
    level : bool
        Paper only: also level the target's tilt (module notes).
    rbf_sigma : float, optional
        Width σ of the RBF pre-warp (default :func:`rbf_width`: 0.42 × the eye distance for a
        few landmarks, down to 0.3 × for dense ones), fitted in the levels of
        :data:`RBF_LEVELS` (:func:`fit_rbf_levels`).
    proto_faces : (M, 3), optional
        Prototype triangles: the RBF pre-warp is then smoothed (ridge ×10 per try) until it
        folds no triangle — inconsistent landmarks (a wrong suggestion) cannot crumple the
        prototype — and dropped if it still would.

    Returns
    -------
    Alignment
    """
    if method not in METHODS:
        raise HeadfitError(f"unknown method {method!r}; choose one of {', '.join(METHODS)}")
    units = homogeneous(np.eye(3) * mm_per_unit, np.zeros(3))
    target_mm = {k: np.asarray(v, float) * mm_per_unit for k, v in lm_target.items()}
    if method == "paper":
        return _align_paper(lm_proto, target_mm, proto_vertices, units, target_depth, level)
    return _align_similarity(lm_proto, lm_target, target_mm, proto_vertices, units, method, rbf_sigma, proto_faces)


def _align_paper(lm_proto, lt, proto_vertices, U, target_depth, level) -> Alignment:
    """:func:`align`'s ``paper`` method: eqs 4–17 in the adaptation frame (``lt``: the target
    landmarks in mm, ``U``: scan units → mm)."""
    ax = prototype_axis(proto_vertices)
    lp = {k: np.asarray(v, float) - ax for k, v in lm_proto.items()}  # axis = y axis
    P0 = homogeneous(np.eye(3), -ax)
    check_landmarks(lt, PAPER_SIX)
    check_landmarks(lp, PAPER_SIX, where="prototype")
    p_le, p_re, p_c = eye_centres(lp)
    goal = None
    if level:  # the prototype's eye→mouth direction after its own eqs 8-10 rotation
        ry = angle_y(p_le, p_re)
        goal = rot_z(angle_z(p_le, p_re, ry)) @ rot_y(ry) @ (lp["upper_lip_top"] - p_c)
    tt = target_transform(lt, None, goal)
    lt_a = {k: tt.R @ (v - tt.C0) + tt.T for k, v in lt.items()}
    if target_depth == "estimate":
        # s_y (eq 17) is rotation-invariant, so it can size the target before eq 16 needs it.
        _, _, q_c = eye_centres(lt_a)
        s_y = np.linalg.norm(q_c - lt_a["upper_lip_top"]) / np.linalg.norm(p_c - lp["upper_lip_top"])
        depth = s_y * p_c[2]
        tt = target_transform(lt, depth, goal)
        lt_a = {k: tt.R @ (v - tt.C0) + tt.T for k, v in lt.items()}
    pt = prototype_transform(lp, lt_a)
    # A → head: undo the prototype's rigid part (R, C0 → T) and the axis shift; keep S.
    Hrig = homogeneous(pt.R, pt.T - pt.R @ pt.C0)
    frame_to_head = np.linalg.inv(P0) @ np.linalg.inv(Hrig)
    return Alignment(
        method="paper",
        scan_to_frame=tt.matrix @ U,
        frame_to_head=frame_to_head,
        proto_to_frame=pt.matrix @ P0,
        axis=(np.zeros(3), NY.copy()),
        params={"target": {"r_x": tt.r_x, "r_y": tt.r_y, "r_z": tt.r_z, "T": tt.T.tolist()},
                "prototype": {"r_x": pt.angles[0], "r_y": pt.angles[1], "r_z": pt.angles[2],
                              "scale": np.diag(pt.S).tolist(), "T": pt.T.tolist()}},
        inliers=sorted(lt),
    )


def _align_similarity(lm_proto, lm_target, lt, proto_vertices, U, method, rbf_sigma, proto_faces) -> Alignment:
    """:func:`align`'s ``similarity`` / ``rbf`` methods: in the head frame (A = head), the
    prototype scaled by s about its origin (``lt``: the target landmarks in mm)."""
    ax = prototype_axis(proto_vertices)
    lp = {k: np.asarray(v, float) - ax for k, v in lm_proto.items()}
    names = sorted(set(lt) & set(lp))
    if len(names) < 4:
        raise HeadfitError(f"need at least 4 landmarks shared with the prototype, found {len(names)}")
    if all(n in lt for n in EYE_CORNERS + ("upper_lip_top",)):
        check_landmarks(lt, EYE_CORNERS + ("upper_lip_top",))
    src = np.array([lm_proto[n] for n in names], float)
    dst = np.array([lt[n] for n in names], float)
    # points found by a geometric rule (profile_*, lips_*) are less certain than clicks: they
    # neither steer the similarity nor are interpolated, they only nudge the RBF warp
    # (interpolating them exactly would add their picking noise to the warp)
    geo = np.array([n.startswith(GEOMETRIC_PREFIXES) for n in names])
    hairline = None
    clicked = np.flatnonzero(~geo)
    if "hairline" in names and len(clicked) >= 5:
        s, R, t, inl0, hairline = hairline_similarity(src[clicked], dst[clicked],
                                                      [names[i] for i in clicked])
        inl = np.ones(len(names), bool)
        inl[clicked] = inl0
    elif geo.any() and (~geo).sum() >= 4:
        s, R, t, inl0 = robust_similarity(src[~geo], dst[~geo])
        inl = np.ones(len(names), bool)
        inl[~geo] = inl0
    else:
        s, R, t, inl = robust_similarity(src, dst)
    # scan(mm) = s R p + t  →  head = Rᵀ (scan_mm − t) puts the prototype at s·p
    scan_to_head = homogeneous(R.T, -R.T @ t) @ U
    proto = homogeneous(np.eye(3) * s, np.zeros(3))
    warp = rbf_smoothing = None
    if method == "rbf":
        centres = s * src[inl]
        goals = apply(scan_to_head, np.array([lm_target[n] for n in np.array(names)[inl]], float))
        if rbf_sigma is None:
            rbf_sigma = rbf_width(centres, lm_proto, s, proto_vertices)
        soft = np.array([PROFILE_RIDGE.get(n, PROFILE_RIDGE_DEFAULT) if g else 0.0
                         for n, g in zip(names, geo)])[inl]
        warp, rbf_smoothing = _fold_free_prewarp(centres, goals, rbf_sigma, soft, lm_proto, s, proto_vertices,
                                                 proto_faces)
    return Alignment(
        method=method,
        scan_to_frame=scan_to_head,
        frame_to_head=np.eye(4),
        proto_to_frame=proto,
        axis=(s * ax, NY.copy()),
        warp=warp,
        params={"scale": float(s), "rbf_sigma": rbf_sigma,
                "outliers": [n for n, i in zip(names, inl) if not i and n != "hairline"],
                **({"hairline": hairline} if hairline is not None else {}),
                **({"rbf_smoothing": rbf_smoothing,
                    "rbf_level_widths": [w.sigma for w in warp.warps] if warp is not None else []}
                   if method == "rbf" else {})},
        inliers=[n for n, i in zip(names, inl) if i],
    )
