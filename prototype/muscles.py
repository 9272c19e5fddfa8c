"""Waters' abstract muscles (1987) as Tanguy (2001) describes them, evaluated vectorised.

Two muscle types deform the skin (Tanguy, chapter 1 section 4):

* the **linear** (vector) muscle: an attachment point on the bone ``V1`` and an insertion point
  ``V2``; every vertex inside the cone of half-angle ``Ω`` around ``V1 → V2`` and closer to ``V1``
  than the finish radius ``Rf`` is pulled towards ``V1`` (Tanguy Equation 1 — Waters' equation,
  whose image is missing from the text, written here as commonly published)::

      P' = P + k · A · R · e · (V1 − P) / |V1 − P|
      A  = cos(α / Ω · π/2)                       angular fall-off, α = ∠(P − V1, V2 − V1)
      R  = cos((1 − D / Rs) · π/2)        D < Rs  (zero at the attachment, 1 at Rs)
      R  = cos((D − Rs) / (Rf − Rs) · π/2)  Rs ≤ D ≤ Rf   (1 at Rs, zero at Rf)

  ``k`` is the contraction and ``e`` the muscle's elasticity expressed as a length: here a
  fraction of the muscle's own length ``|V2 − V1|``, so the pull scales with the head.
* the **sphincter** (orbicularis oris): an elliptic zone of semi-axes ``lx, ly`` around a centre
  ``C`` in the mouth's own frame. Tanguy Equations 2–5 (images missing; our reading)::

      ρ = sqrt((x/lx)² + (y/ly)²),  f = 1 − ρ                 (Eq. 2, inside the ellipse only)
      g = max(0, r − r0) / (lx − r0),  r = sqrt(x² + y²)        (Eq. 3: grows with the distance
                                                                  from the centre, null inside r0)
      P'_xy = P_xy + k · s · f · g · (C − P)_xy / r             (Eq. 4: towards the centre)
      P'_z  = P_z  + k · s · c · f                              (Eq. 5: lips pulled forward)

  ``r0`` is the small radius inside which there is no in-plane motion (so vertices do not pile
  up at the centre), ``c`` Tanguy's constant ``C`` (10 on Edge's mesh) made relative to ``lx``.
  Two optional departures, both off by default (``vertical = 1``, ``plateau = 0``: Eqs. 4–5 as
  written): ``vertical`` scales Eq. 4's pull across the mouth line (the y part), so the
  sphincter can purse the lips (corners drawn in) without pressing them together; ``plateau``
  replaces Eq. 5's ``f`` by a cosine ramp of ``f`` that reaches 1 at ``ρ = plateau`` — a
  pucker carries the whole mouth forwards, its corners as far as its middle (ICT-FaceKit's
  mouthPucker: lips and corners 9–10 mm), where ``f`` left the corners a third of the middle.

Both are linear in ``k`` when evaluated from the rest pose, which is how Tanguy's
implementation works (displacements are computed from the original vertex list and summed),
so :func:`linear_field` / :func:`sphincter_field` give the displacement for unit contraction
and a frame is ``rest + Σ k_m · field_m``. The jaw and eyelids are rotations
(:func:`rotate_about_axis`) and are *not* linear in their control.

Muscle points are :class:`~prototype.surface_points.SurfacePoint`\\ s — a triangle, barycentric
coordinates and a depth along the interpolated normal in units of the head's size — so they
follow any deformation of the skin (:func:`prototype.surface_points.evaluate_points`).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from headfit.triangles import row_norms
from prototype.surface_points import SurfacePoint

HALF_PI = np.pi / 2


# --------------------------------------------------------------------------------------------
# Muscle descriptions (what the rig stores)
# --------------------------------------------------------------------------------------------
@dataclass
class LinearMuscle:
    """Waters' linear muscle, its points attached to the skin.

    Parameters
    ----------
    name : str
        Anatomical name with side suffix, e.g. ``"zygomatic_major_L"``.
    attachment, insertion : SurfacePoint
        ``V1`` (bone) and ``V2`` (skin end of the muscle vector).
    angle : float
        Half-angle ``Ω`` of the influence cone, degrees.
    rs, rf : float
        Start and finish radii of the radial fall-off, as multiples of ``|V2 − V1|``.
    elasticity : float
        Displacement at full contraction where ``A·R = 1``, as a fraction of ``|V2 − V1|``.
    lod : int
        Tanguy's level of detail from which the muscle is active (1 = most important).
    lip : str or None
        ``"upper"``/``"lower"``: the muscle acts on that side of the mouth only (Edge's skin
        discontinuity between the lips, Tanguy chapter 2 section 6); ``None``: both.
    spare_lids : bool
        The muscle's field is scaled by the rig's lid guard (:attr:`prototype.rig.Rig.lid_guard`):
        zero on the eyelids, rising to one above the lid crease. For the brow muscles, whose
        cones and fall-offs (Tanguy Eq. 1) reach down over the orbit: the lids slide over the
        eyeball on their own (levator, orbicularis) and are not dragged by the brow.
    own_side : bool
        The field fades to zero across the face's midline (:data:`prototype.rig.MIDLINE_FADE`)
        towards the side the name's ``_L``/``_R`` suffix does not name: for the lip-corner
        muscles whose fall-off reaches past the mouth's middle, where the other half's muscles
        act (the orbicularis oris fibres of each half meet there).
    """

    name: str
    attachment: SurfacePoint
    insertion: SurfacePoint
    angle: float = 25.0
    rs: float = 0.9
    rf: float = 1.4
    elasticity: float = 0.2
    lod: int = 3
    lip: str | None = None
    spare_lids: bool = False
    own_side: bool = False
    type: str = field(default="linear", init=False)

    def to_json(self) -> dict:
        return {"name": self.name, "type": "linear", "attachment": self.attachment.to_json(),
                "insertion": self.insertion.to_json(), "angle": self.angle, "rs": self.rs, "rf": self.rf,
                "elasticity": self.elasticity, "lod": self.lod, "lip": self.lip,
                "spare_lids": self.spare_lids, "own_side": self.own_side}


@dataclass
class SphincterMuscle:
    """Waters' sphincter (orbicularis oris) in the mouth frame given by three skin points.

    ``centre`` is ``C``; the frame's x axis points from ``C`` towards ``x_ref`` (the subject's
    left mouth corner), y towards ``y_ref`` (top of the upper lip) made orthogonal, z = x × y
    (forwards). ``lx``, ``ly`` and ``r0`` are multiples of ``|x_ref − C|``; ``forward`` is
    Tanguy's constant of Eq. 5 relative to the in-plane pull; ``strength`` the in-plane pull at
    unit contraction as a fraction of ``|x_ref − C|``; ``depth_zone`` limits the zone to vertices
    within that distance (same unit) in front of or behind the lip plane. ``vertical`` and
    ``plateau``: the module docstring's departures from Eqs. 4–5 (1 and 0: none). When bound,
    the frame's x axis is the head's (:meth:`prototype.rig.BoundRig._sphincter_frame`) and
    ``|x_ref − C|`` is measured along it.
    """

    name: str
    centre: SurfacePoint
    x_ref: SurfacePoint
    y_ref: SurfacePoint
    lx: float = 1.5
    ly: float = 1.0
    r0: float = 0.6
    forward: float = 0.5
    strength: float = 0.35
    depth_zone: float = 1.0
    lod: int = 2
    vertical: float = 1.0
    plateau: float = 0.0
    type: str = field(default="sphincter", init=False)

    def to_json(self) -> dict:
        return {"name": self.name, "type": "sphincter", "centre": self.centre.to_json(),
                "x_ref": self.x_ref.to_json(), "y_ref": self.y_ref.to_json(), "lx": self.lx, "ly": self.ly,
                "r0": self.r0, "forward": self.forward, "strength": self.strength,
                "depth_zone": self.depth_zone, "lod": self.lod, "vertical": self.vertical,
                "plateau": self.plateau}


def muscle_from_json(d):
    """Inverse of ``to_json`` for either muscle type."""
    sp = SurfacePoint.from_json
    if d["type"] == "linear":
        return LinearMuscle(d["name"], sp(d["attachment"]), sp(d["insertion"]), float(d["angle"]), float(d["rs"]),
                            float(d["rf"]), float(d["elasticity"]), int(d["lod"]), d.get("lip"),
                            bool(d.get("spare_lids", False)), bool(d.get("own_side", False)))
    if d["type"] == "sphincter":
        return SphincterMuscle(d["name"], sp(d["centre"]), sp(d["x_ref"]), sp(d["y_ref"]), float(d["lx"]),
                               float(d["ly"]), float(d["r0"]), float(d["forward"]), float(d["strength"]),
                               float(d["depth_zone"]), int(d["lod"]), float(d.get("vertical", 1.0)),
                               float(d.get("plateau", 0.0)))
    raise ValueError(f"unknown muscle type {d['type']!r}")


# --------------------------------------------------------------------------------------------
# The equations, vectorised over vertices
# --------------------------------------------------------------------------------------------
def linear_field(points, v1, v2, angle_deg, rs, rf, elasticity):
    """Waters' linear muscle (Tanguy Eq. 1) for unit contraction, over ``points`` (n, 3).

    ``rs``, ``rf`` and ``elasticity`` are absolute here (lengths in the units of ``points``).

    Returns
    -------
    index : (m,) int
        The points inside the influence zone (Tanguy's per-muscle vertex index vector).
    disp : (m, 3)
        Their displacement at contraction 1.
    """
    p = np.asarray(points, float)
    v1 = np.asarray(v1, float)
    axis = np.asarray(v2, float) - v1
    axis = axis / np.linalg.norm(axis)
    rel = p - v1
    dist = row_norms(rel)
    cos_a = (rel @ axis) / np.maximum(dist, 1e-300)
    omega = np.radians(angle_deg)
    # inside the cone and the finish radius; the attachment itself (D = 0) moves by zero anyway
    inside = (dist > 0) & (dist < rf) & (cos_a > np.cos(omega))
    idx = np.flatnonzero(inside)
    d = dist[idx]
    alpha = np.arccos(np.clip(cos_a[idx], -1.0, 1.0))
    a = np.cos(alpha / omega * HALF_PI)  # angular fall-off
    r = np.where(d < rs, np.cos((1.0 - d / rs) * HALF_PI), np.cos((d - rs) / (rf - rs) * HALF_PI))  # radial
    direction = -rel[idx] / d[:, None]  # towards the attachment
    return idx, (elasticity * a * r)[:, None] * direction


#: the largest share of its spacing the skin on a linear muscle's axis may lose (:func:`linear_squeeze`)
FOLD_LIMIT = 0.7


def linear_squeeze(rs, elasticity):
    """How much of its spacing the skin on a linear muscle's axis loses between ``V1`` and ``Rs``.

    On the axis (``A = 1``) Tanguy Eq. 1 moves a point at distance ``D < Rs`` towards ``V1`` by
    ``u = e·cos((1 − D/Rs)·π/2)``, which grows with ``D``: the skin's spacing along the axis is
    scaled by ``1 − du/dD``, least at ``D = Rs``, where ``du/dD = e·π/(2·Rs)``. At 1 the skin
    folds over itself; ``rs`` and ``elasticity`` as in :class:`LinearMuscle` (both relative to the
    muscle's length, so the ratio is too).
    """
    return float(elasticity) * HALF_PI / float(rs)


def sphincter_field(points, centre, frame, lx, ly, r0, forward, strength, depth_zone, vertical=1.0,
                    plateau=0.0):
    """Waters' sphincter (Tanguy Eqs. 2–5) for unit contraction over ``points`` (n, 3).

    ``frame`` is (3, 3) with rows x (across the mouth), y (up), z (forwards); lengths absolute.
    ``vertical`` scales Eq. 4's y part, ``plateau`` (0 … 1) flattens Eq. 5's profile (module
    docstring). Returns ``(index, disp)`` as :func:`linear_field`.
    """
    p = np.asarray(points, float)
    q = (p - np.asarray(centre, float)) @ np.asarray(frame, float).T  # local coordinates
    rho = np.sqrt((q[:, 0] / lx) ** 2 + (q[:, 1] / ly) ** 2)
    inside = (rho < 1.0) & (np.abs(q[:, 2]) < depth_zone)
    idx = np.flatnonzero(inside)
    ql = q[idx]
    f = 1.0 - rho[idx]  # Eq. 2
    r = np.hypot(ql[:, 0], ql[:, 1])
    g = np.clip((r - r0) / (lx - r0), 0.0, None)  # Eq. 3: no in-plane motion inside r0
    inward = -ql[:, :2] / np.maximum(r, 1e-300)[:, None]
    local = np.zeros((len(idx), 3))
    local[:, :2] = (strength * f * g)[:, None] * inward  # Eq. 4
    local[:, 1] *= vertical  # pursing without pressing: less of Eq. 4 across the mouth line
    # Eq. 5: forward pull, largest at the centre; with a plateau the same f through a cosine
    # ramp that is 1 from rho = plateau inwards and 0 with zero slope at the ellipse
    h = f if plateau <= 0.0 else cosine_ramp(f, 0.0, 1.0 - plateau)
    local[:, 2] = strength * forward * h
    return idx, local @ np.asarray(frame, float)


def rotate_about_axis(points, origin, axis, angles):
    """Rotate each point about the line (``origin``, unit ``axis``) by its own angle (radians).

    Rodrigues' formula, vectorised; used for the jaw and the eyelids, whose per-vertex angle is
    the control's angle times the vertex weight (Edge's cosine coefficient, Tanguy section 4).
    """
    v = np.asarray(points, float) - origin
    c = np.cos(angles)[:, None]
    s = np.sin(angles)[:, None]
    k = np.asarray(axis, float)
    skew = np.array([[0.0, -k[2], k[1]], [k[2], 0.0, -k[0]], [-k[1], k[0], 0.0]])
    kv = v @ skew.T  # k × v as one small product (np.cross is slower here)
    kd = (v @ k)[:, None]
    return origin + v * c + kv * s + kd * (1.0 - c) * k


def rotation_matrix(axis, angle) -> np.ndarray:
    """3x3 rotation about unit ``axis`` by ``angle`` radians (right-handed)."""
    k = np.asarray(axis, float)
    kx = np.array([[0, -k[2], k[1]], [k[2], 0, -k[0]], [-k[1], k[0], 0]])
    return np.eye(3) + np.sin(angle) * kx + (1 - np.cos(angle)) * (kx @ kx)


def cosine_ramp(x, x0, x1):
    """0 for x ≤ x0, 1 for x ≥ x1, half a cosine in between (smooth, like Waters' fall-offs)."""
    t = np.clip((np.asarray(x, float) - x0) / (x1 - x0), 0.0, 1.0)
    return 0.5 - 0.5 * np.cos(np.pi * t)
