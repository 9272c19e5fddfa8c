"""The muscle rig: Waters' muscles, jaw, eyelids and eyes placed from landmarks, bound to a skin.

A :class:`Rig` is the serialisable description (``to_json``/``from_json``, format
``headfit-rig`` version :data:`VERSION`): every point is a :class:`~prototype.surface_points.SurfacePoint`
(triangle + barycentric + depth along the normal, in units of the head's size) and every zone is
relative to the muscle's own length, so the rig follows any deformation of the skin it was
made on (same topology). :meth:`Rig.bind` evaluates it on a skin and precomputes, per muscle,
the vertices in its influence zone and their displacement for unit contraction (Tanguy's
``InitVertexVec``); :meth:`BoundRig.deform` is then a sparse product plus the jaw and eyelid
rotations.

:func:`prototype.rig_placement.rig_from_landmarks` places everything from the landmarks, so the
default prototype and a user's own head (:mod:`prototype.byo`) are rigged by the same code.

Controls (``Rig.controls``): one per muscle (contraction, 0 … 1, more exaggerates), and

===================  =====================================================================
``jaw_open``         jaw rotation about the pivot below the ears, 1 = :attr:`Jaw.max_angle`
``jaw_forward``      jaw thrust (AU29), 1 = :attr:`Jaw.thrust` × head size
``blink_L/R``        upper lid closes over the eyeball, 1 = closed
``lid_raise_L/R``    levator palpebrae: upper lid raised (AU5)
``lid_tighten_L/R``  orbicularis oculi, palpebral part: lower lid raised, upper lowered (AU7)
``gaze_yaw``         both eyes turn to the subject's left (+) / right (−), 1 = 30°
``gaze_pitch``       both eyes look up (+) / down (−), 1 = 25°
===================  =====================================================================

Muscle contractions are linear (``BoundRig.displacement``); the jaw, lids and eyes are
rotations and are not. ``BoundRig.relax`` optionally relaxes the displaced skin as the paper's
mass-spring system (a point mass per vertex, a nonlinear spring per edge).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from headfit.errors import HeadfitError
from headfit.triangles import vertex_normals
from prototype import muscles as M
from prototype.surface_points import SurfacePoint, evaluate_points

FORMAT = "headfit-rig"
VERSION = 1
LOD_MAX = 5

# Tanguy, chapter 3 section 9: the level from which each Waters muscle is active.
TANGUY_LOD = {
    "frontalis_major": 1,
    "orbicularis_oris": 2, "zygomatic_major": 2, "depressor_anguli_oris": 2,
    "risorius": 3, "zygomatic_minor": 3, "minor_angular_depressor": 3, "secondary_frontalis": 3,
    "levator_labii_superioris": 3,
    "frontalis_outer": 4, "lateral_corrugator": 4, "frontalis_inner": 4,
    "levator_labii_superioris_alaeque_nasi": 4,
}
EXTRA_LOD = 5  # muscles beyond Waters' 25
#: an ``own_side`` muscle's field fades from 0 to 1 between these signed distances (head sizes)
#: from the midline, its own side positive (:class:`prototype.muscles.LinearMuscle`)
MIDLINE_FADE = (-0.04, 0.04)


@dataclass
class Jaw:
    """Jaw rotation about the axis through two pivots below the ears (Tanguy section 4).

    ``index``/``weight``: the jaw vertices and their share of the rotation — 1 on the lower lip,
    chin and lower face, falling off smoothly towards the cheeks, neck and pivot, and blended
    with a cosine to ½ at the lip corners (Edge's coefficient) so the corners stay joined.
    """

    pivot_R: SurfacePoint
    pivot_L: SurfacePoint
    index: np.ndarray
    weight: np.ndarray
    max_angle: float = 18.0  # degrees at jaw_open = 1
    thrust: float = 0.07  # jaw_forward = 1 moves the chin this many head sizes forwards
    glide: float = 0.05  # condyle glide forwards at jaw_open = 1 (head sizes), as the real jaw does
    lod: int = 1


@dataclass
class Eyelid:
    """One eye's lids: per-vertex rotation angles (radians) about the eye centre's x axis.

    ``upper_angle`` brings the upper lid margin down onto the lower margin at ``blink = 1``;
    ``lower_angle`` is the lower lid's angle to the upper margin (its ``lid_tighten`` raise is
    a fraction of it).
    """

    side: str
    upper_index: np.ndarray
    upper_angle: np.ndarray
    lower_index: np.ndarray
    lower_angle: np.ndarray
    lod: int = 2


@dataclass
class Eye:
    """An eyeball's rotation centre (for gaze and for the lids)."""

    side: str
    centre: SurfacePoint
    max_yaw: float = 30.0
    max_pitch: float = 25.0


EYE_CONTROLS = ("gaze_yaw", "gaze_pitch")
LID_RAISE = 0.35  # AU5: upper lid raised by this fraction of the closing angle
TIGHTEN_LOWER = 0.35  # AU7: lower lid raised by this fraction of the eye opening
TIGHTEN_UPPER = 0.12
#: blink (:meth:`BoundRig._blink_lid`): the lower margin's rise (fraction of the opening's angle)
#: and slide (head sizes), the lower lid's share's fall-off below the margin (head sizes), the
#: upper margin's overlap (fraction of its turn), its distance in front of the lower margin and
#: the corners' zone (head sizes) and shortfall there (fraction)
BLINK_LOWER = 0.1
BLINK_MEDIAL = 0.05
BLINK_REACH = (0.03, 0.15)
BLINK_OVERLAP = 0.06
BLINK_RIM = 0.002
BLINK_TAPER = 0.03
BLINK_CORNER = 0.1


@dataclass
class Rig:
    """Muscles, jaw, eyelids and eyes of one skin topology, all attached to the skin."""

    n_vertices: int
    frame: dict  # name -> SurfacePoint: "right_eye_outer", "left_eye_outer", "chin", "nasion"
    muscles: list
    jaw: Jaw
    eyelids: dict  # "L"/"R" -> Eyelid
    eyes: dict  # "L"/"R" -> Eye
    lip_side: tuple = field(default=None)  # (index, weight): 1 = lower-lip side of the mouth
    #: (index, weight): the share of the ``spare_lids`` muscles' fields each vertex takes, 0 on
    #: the eyelids, 1 above the lid crease and away from the eyes (vertices not listed: 1)
    lid_guard: tuple = field(default=None)

    # ---- controls ---------------------------------------------------------------------------
    @property
    def controls(self) -> list:
        """Every control name :meth:`BoundRig.deform` accepts."""
        names = [m.name for m in self.muscles]
        names += ["jaw_open", "jaw_forward"]
        for s in ("L", "R"):
            names += [f"blink_{s}", f"lid_raise_{s}", f"lid_tighten_{s}"]
        return names + list(EYE_CONTROLS)

    def muscle(self, name):
        for m in self.muscles:
            if m.name == name:
                return m
        raise KeyError(name)

    # ---- serialisation ----------------------------------------------------------------------
    def to_json(self) -> dict:
        """A JSON-able dict (``format``, ``version`` and the whole rig)."""
        j = self.jaw
        return {
            "format": FORMAT,
            "version": VERSION,
            "n_vertices": int(self.n_vertices),
            "frame": {k: p.to_json() for k, p in self.frame.items()},
            "muscles": [m.to_json() for m in self.muscles],
            "jaw": {"pivot_R": j.pivot_R.to_json(), "pivot_L": j.pivot_L.to_json(), "max_angle": j.max_angle,
                    "thrust": j.thrust, "glide": j.glide, "lod": j.lod, "index": j.index.tolist(),
                    "weight": np.round(j.weight, 6).tolist()},
            "eyelids": {s: {"upper_index": e.upper_index.tolist(),
                            "upper_angle": np.round(e.upper_angle, 7).tolist(),
                            "lower_index": e.lower_index.tolist(),
                            "lower_angle": np.round(e.lower_angle, 7).tolist(), "lod": e.lod}
                        for s, e in self.eyelids.items()},
            "eyes": {s: {"centre": e.centre.to_json(), "max_yaw": e.max_yaw, "max_pitch": e.max_pitch}
                     for s, e in self.eyes.items()},
            "lip_side": None if self.lip_side is None else
            {"index": self.lip_side[0].tolist(), "weight": np.round(self.lip_side[1], 6).tolist()},
            "lid_guard": None if self.lid_guard is None else
            {"index": self.lid_guard[0].tolist(), "weight": np.round(self.lid_guard[1], 6).tolist()},
        }

    @classmethod
    def from_json(cls, d, path=None) -> "Rig":
        """Inverse of :meth:`to_json`; raises :class:`HeadfitError` naming ``path`` on bad input."""
        try:
            if d.get("format") != FORMAT:
                raise HeadfitError(f"not a headfit rig (format {d.get('format')!r})", path=path)
            if int(d.get("version", -1)) > VERSION:
                raise HeadfitError(f"rig format version {d['version']} is newer than supported {VERSION}",
                                   path=path)
            sp = SurfacePoint.from_json
            jd = d["jaw"]
            jaw = Jaw(sp(jd["pivot_R"]), sp(jd["pivot_L"]), np.asarray(jd["index"], np.int64),
                      np.asarray(jd["weight"], float), float(jd["max_angle"]), float(jd["thrust"]),
                      float(jd.get("glide", 0.0)), int(jd["lod"]))
            lids = {s: Eyelid(s, np.asarray(e["upper_index"], np.int64), np.asarray(e["upper_angle"], float),
                              np.asarray(e["lower_index"], np.int64), np.asarray(e["lower_angle"], float),
                              int(e.get("lod", 2))) for s, e in d["eyelids"].items()}
            eyes = {s: Eye(s, sp(e["centre"]), float(e["max_yaw"]), float(e["max_pitch"]))
                    for s, e in d["eyes"].items()}
            ls = d.get("lip_side")
            lip = None if ls is None else (np.asarray(ls["index"], np.int64), np.asarray(ls["weight"], float))
            lg = d.get("lid_guard")
            guard = None if lg is None else (np.asarray(lg["index"], np.int64), np.asarray(lg["weight"], float))
            return cls(int(d["n_vertices"]), {k: sp(p) for k, p in d["frame"].items()},
                       [M.muscle_from_json(m) for m in d["muscles"]], jaw, lids, eyes, lip, guard)
        except HeadfitError:
            raise
        except (KeyError, TypeError, ValueError, AttributeError) as e:
            raise HeadfitError(f"malformed rig: {type(e).__name__}: {e}", path=path) from None

    def bind(self, vertices, faces) -> "BoundRig":
        """Evaluate the rig on a skin of the same topology and precompute influence lists."""
        return BoundRig(self, vertices, faces)


# ------------------------------------------------------------------------------------------------
def head_frame(points: dict):
    """(scale, R) from the four frame points: R's rows are x (subject's left), y (up), z (forwards)."""
    x = points["left_eye_outer"] - points["right_eye_outer"]
    scale = float(np.linalg.norm(x))
    x = x / scale
    y = points["nasion"] - points["chin"]
    y = y - (y @ x) * x
    y /= np.linalg.norm(y)
    return scale, np.stack([x, y, np.cross(x, y)])


class _LodOps(dict):
    """``{lod: operator}`` filled on first use by ``make(lod)``."""

    def __init__(self, make):
        super().__init__()
        self._make = make

    def __missing__(self, lod):
        op = self[lod] = self._make(lod)
        return op


class BoundRig:
    """A :class:`Rig` evaluated on one skin: positions of every muscle point and, per muscle,
    its influence vertices and unit-contraction displacements (Tanguy's ``InitVertexVec``).

    Use :meth:`deform` for a frame, :meth:`displacement` for per-control morph targets and
    :meth:`part_transforms` for the jaw and eyeball parts.
    """

    def __init__(self, rig: Rig, vertices, faces):
        v = np.ascontiguousarray(vertices, float)
        f = np.asarray(faces, np.int64)
        if v.ndim != 2 or v.shape[1] != 3 or len(v) != rig.n_vertices:
            raise HeadfitError(f"rig made for {rig.n_vertices} vertices, skin has {len(v)}")
        self.rig, self.rest, self.faces = rig, v, f
        self.normals = vertex_normals(v, f)
        names = list(rig.frame)
        fp = evaluate_points([rig.frame[k] for k in names], v, f, 1.0, self.normals)
        self.frame_points = dict(zip(names, fp))
        self.scale, self.frame = head_frame(self.frame_points)
        self._ctrl = {c: i for i, c in enumerate(rig.controls)}
        n = len(v)
        lower = np.zeros(n)
        if rig.lip_side is not None:
            lower[rig.lip_side[0]] = rig.lip_side[1]
        self._lower = lower
        guard = np.ones(n)
        if rig.lid_guard is not None:
            guard[rig.lid_guard[0]] = rig.lid_guard[1]
        self._guard = guard
        # signed distance from the midline (head sizes, subject's left +), for own_side muscles
        self._side_x = (v - self.frame_points["nasion"]) @ self.frame[0] / self.scale
        self.points = {}  # muscle name -> dict of evaluated points (mm)
        self.fields = {}  # muscle name -> (index, disp) at contraction 1
        for m in rig.muscles:
            if m.type == "linear":
                v1, v2 = self._eval([m.attachment, m.insertion])
                idx, d = self.linear_muscle_field(m, v1, v2)
                self.points[m.name] = {"attachment": v1, "insertion": v2}
            else:
                c, xr, yr = self._eval([m.centre, m.x_ref, m.y_ref])
                frame = self._sphincter_frame(c, xr, yr)
                hw = float(abs((xr - c) @ frame[0]))  # the mouth's half width across the face
                idx, d = M.sphincter_field(v, c, frame, m.lx * hw, m.ly * hw, m.r0 * hw, m.forward,
                                           m.strength * hw, m.depth_zone * hw, m.vertical, m.plateau)
                self.points[m.name] = {"centre": c, "x_ref": xr, "y_ref": yr, "frame": frame, "hw": hw,
                                       "lx": m.lx * hw, "ly": m.ly * hw, "r0": m.r0 * hw}
            keep = np.abs(d).max(1) > 0 if len(d) else np.zeros(0, bool)
            self.fields[m.name] = (idx[keep], d[keep])
        # Per-LoD sparse operators (3N x muscles): a frame is one product (Tanguy's LoD table).
        # Each is made the first time a frame at its level is asked for: nearly every caller
        # uses LOD_MAX only.
        self._muscle_cols = {m.name: k for k, m in enumerate(rig.muscles)}
        self._lod_ops = _LodOps(self._lod_op)
        # jaw
        pr, pl = self._eval([rig.jaw.pivot_R, rig.jaw.pivot_L])
        self.jaw_pivot = 0.5 * (pr + pl)
        ax = pl - pr
        self.jaw_axis = ax / np.linalg.norm(ax)  # +x: positive angle moves the chin down
        self.eye_centres = {s: self._eval([e.centre])[0] for s, e in rig.eyes.items()}

    @property
    def blink(self) -> dict:
        """Side → :meth:`_blink_lid` of this skin, made on first use (so a binding pickled
        before it existed blinks too)."""
        if "_blink" not in self.__dict__:
            f = self.faces
            e, cnt = np.unique(np.sort(np.concatenate([f[:, [0, 1]], f[:, [1, 2]], f[:, [2, 0]]]), 1),
                               axis=0, return_counts=True)
            rim = np.zeros(len(self.rest), bool)  # the skin's boundary: the eye openings' margins among it
            rim[e[cnt == 1].ravel()] = True
            self._blink = {s: self._blink_lid(lid, self.eye_centres[s], rim)
                           for s, lid in self.rig.eyelids.items() if s in self.eye_centres}
        return self._blink

    def _blink_lid(self, lid: Eyelid, centre, rim):
        """``blink`` = 1 on this skin: per upper-lid vertex its angle (radians) and radial push
        (mm), per lower-lid vertex its rise (radians) and slide towards the nose (mm).

        The stored angles were measured on the skin the rig was placed on; an adapted head's
        eye opening is taller or shorter (they left a 2-5 mm slit). The margins are the eye
        opening's boundary (skin edges with one triangle) in the lids' vertex lists. The lower
        margin rises :data:`BLINK_LOWER` of the opening's angle about the eye centre and slides
        :data:`BLINK_MEDIAL` towards the nose over the eyeball (ICT-FaceKit's eyeBlink moves the
        lower lid 1.5-1.9 mm medially, 0.2 mm up); the upper margin turns onto where the lower
        one ends, :data:`BLINK_OVERLAP` further, and each upper vertex scales its stored angle
        by the margin's ratio at its x (so it keeps its share: Edge's coefficient, Tanguy
        section 4). Where the lower margin lies further from the eye centre, the upper lid is
        carried out to it (:data:`BLINK_RIM` in front) so it closes over it, not behind it.
        Without a boundary on both lids (a closed skin) the stored angles are kept.
        """
        x_ax, y_ax, z_ax = self.frame
        ui, li = lid.upper_index, lid.lower_index
        up_m, lo_m = ui[rim[ui]], li[rim[li]]
        if len(up_m) < 3 or len(lo_m) < 3:
            return lid.upper_angle, np.zeros(len(ui)), BLINK_LOWER * lid.lower_angle, np.zeros(len(li))

        def polar(idx):  # x across the eye, angle about the x axis, distance from it
            d = self.rest[idx] - centre
            return d @ x_ax, np.arctan2(d @ y_ax, d @ z_ax), np.hypot(d @ y_ax, d @ z_ax)

        def along(idx, values, x):  # a margin's values at positions x
            xs = polar(idx)[0]
            o = np.argsort(xs)
            return np.interp(x, xs[o], np.asarray(values, float)[o])

        (xu, phu, ru), (xl, phl, rl) = polar(up_m), polar(lo_m)
        x_up, x_lo = polar(ui)[0], polar(li)[0]
        stored = dict(zip(ui.tolist(), lid.upper_angle))
        s_m = np.array([stored[i] for i in up_m])

        def slide_at(x):
            # most in the middle, across the front of the eyeball; nothing at the corners,
            # which the canthal tendons hold (a uniform slide folded the lid at the inner one)
            t = np.clip((x - xl.min()) / max(np.ptp(xl), 1e-9), 0.0, 1.0)
            return np.sin(np.pi * t) ** 2 * BLINK_MEDIAL * self.scale

        # the lower margin's end, and the turn that takes each upper margin vertex onto it
        x_end = xl + (1.0 if lid.side == "R" else -1.0) * slide_at(xl)
        o = np.argsort(x_end)
        phi_end = phl + BLINK_LOWER * np.clip(along(up_m, phu, xl) - phl, 0.0, None)
        need = np.clip(phu - np.interp(xu, x_end[o], phi_end[o]), 0.0, None)
        ok = s_m > 0.05 * s_m.max(initial=0.0)
        k = np.argsort(xu[ok])
        q = np.clip(need[ok] / s_m[ok], 0.25, 4.0)[k]
        if len(q) > 2:  # smoothed along the margin: a jump between neighbours folded the rim
            q = np.convolve(np.pad(q, 1, mode="edge"), np.ones(3) / 3.0, mode="valid")
        r_up = np.interp(x_up, xu[ok][k], q) if ok.any() else np.ones(len(ui))
        # within BLINK_TAPER of a corner the opening narrows to nothing over a vertex or two:
        # there the margin stops BLINK_CORNER short and the lid above it keeps the stored
        # angles, never going further than the margin (a full turn folded the skin over the
        # corner vertex, which does not move)
        taper = M.cosine_ramp(np.minimum(x_up - xu.min(), xu.max() - x_up), 0.0, BLINK_TAPER * self.scale)
        k_margin = r_up * (1.0 - BLINK_CORNER * (1.0 - taper))
        k_up = np.where(rim[ui], k_margin, np.minimum(1.0 + (r_up - 1.0) * taper, k_margin))
        upper = lid.upper_angle * k_up * (1.0 + BLINK_OVERLAP * taper)
        # the lower lid's share falls off below the margin (BLINK_REACH), not with the stored
        # weight, whose mask reaches the cheek; the rise keeps closer to the margin (share²)
        below = along(lo_m, (self.rest[lo_m] - centre) @ y_ax, x_lo) - (self.rest[li] - centre) @ y_ax
        share_l = (1.0 - M.cosine_ramp(below, *(np.asarray(BLINK_REACH) * self.scale))) * (lid.lower_angle > 0)
        lower = share_l ** 2 * np.clip(along(up_m, phu, x_lo) - along(lo_m, phl, x_lo), 0.0, None) * BLINK_LOWER
        share_u = np.clip(lid.upper_angle / np.maximum(along(up_m, s_m, x_up), 1e-6), 0.0, 1.0)
        reach = along(lo_m, rl, x_up) + BLINK_RIM * self.scale - along(up_m, ru, x_up)
        return upper, share_u * np.clip(reach, 0.0, None), lower, share_l * slide_at(x_lo)

    # ---- helpers ----------------------------------------------------------------------------
    def linear_muscle_field(self, m, v1, v2, rows=None):
        """Linear muscle ``m`` (Tanguy Eq. 1) with attachment ``v1`` and insertion ``v2`` over the
        rest skin (or its ``rows``), scaled by the lip side, lid guard and midline as ``m`` asks.
        Returns ``(index, disp)``, the index into ``rows`` when given."""
        rows = np.arange(len(self.rest)) if rows is None else np.asarray(rows, np.int64)
        length = float(np.linalg.norm(v2 - v1))
        sub, d = M.linear_field(self.rest[rows], v1, v2, m.angle, m.rs * length, m.rf * length,
                                m.elasticity * length)
        gi = rows[sub]
        if m.lip == "upper":  # Edge's discontinuity: upper-lip muscles leave the lower lip alone
            d *= (1.0 - self._lower[gi])[:, None]
        elif m.lip == "lower":
            d *= self._lower[gi][:, None]
        if m.spare_lids:
            d *= self._guard[gi][:, None]
        if m.own_side:  # past the midline the other half's muscles act
            own = -1.0 if m.name.endswith("_R") else 1.0
            d *= M.cosine_ramp(own * self._side_x[gi], *MIDLINE_FADE)[:, None]
        return sub, d

    def _lod_op(self, lod: int):
        """The (3N x muscles) operator of the muscles at level ``lod`` or below."""
        import scipy.sparse as sp  # lazy: scipy is heavy; loading a prototype needs no operator

        rig, n = self.rig, len(self.rest)
        rows, cols, vals = [], [], []
        for k, m in enumerate(rig.muscles):
            if m.lod > lod:
                continue
            idx, d = self.fields[m.name]
            rows.append((3 * idx[:, None] + np.arange(3)).ravel())
            cols.append(np.full(3 * len(idx), k))
            vals.append(d.ravel())
        if rows:
            return sp.csr_matrix((np.concatenate(vals), (np.concatenate(rows), np.concatenate(cols))),
                                 shape=(3 * n, len(rig.muscles)))
        return sp.csr_matrix((3 * n, len(rig.muscles)))

    def _eval(self, pts):
        return evaluate_points(pts, self.rest, self.faces, self.scale if hasattr(self, "scale") else 1.0,
                                 self.normals)

    def _sphincter_frame(self, c, xr, yr):
        """The sphincter's axes: the head's (x across the face to the subject's left, y up, z
        forwards). Tanguy's ellipse lies in the face's x-y plane and Eq. 5 pulls along the
        face's forward axis (his Figure 9). Axes from the mouth's own points tilted it: x along
        ``xr − c`` with the mouth corner, which sits well behind the lips' middle (the forward
        pull leaned 2.5 mm to the subject's left, the right corner fell out of the zone), and y
        towards the upper lip's top, which sits in front of the mouth's centre (the forward
        pull leaned down). ``xr`` still sets the size (:meth:`__init__`), ``yr`` nothing."""
        return np.array(self.frame, float)

    def _vector(self, weights):
        a = np.zeros(len(self._ctrl))
        for k, w in weights.items():
            key = "jaw_open" if k == "jaw" else k
            i = self._ctrl.get(key)
            if i is None:
                raise HeadfitError(f"unknown rig control {k!r}")
            a[i] = float(w)
        return a

    # ---- evaluation -------------------------------------------------------------------------
    def deform(self, weights: dict, lod: int = LOD_MAX) -> np.ndarray:
        """Skin vertices (N, 3) for control ``weights`` (name → value; missing = 0).

        Muscles first (Tanguy: displacements from the rest pose, summed), then the jaw rotation
        is applied to the displaced jaw vertices, then the eyelids. Muscles, jaw and lids whose
        level is above ``lod`` are skipped (Tanguy's LoD levels 0–5).
        """
        a = self._vector(weights)
        nm = len(self.rig.muscles)
        out = self.rest + (self._lod_ops[lod] @ a[:nm]).reshape(-1, 3) if lod > 0 else self.rest.copy()
        return self._rotations(out, a, lod)

    def deform_many(self, weights_list, lod: int = LOD_MAX) -> np.ndarray:
        """``np.stack([deform(w) for w in weights_list])`` (K, N, 3), bit for bit, faster.

        The muscles' fields added into the frames that contract them (:meth:`_muscle_sums`: the
        terms of the sparse product, in its order), then the jaw and lid rotations of the frames
        that have them.
        """
        K, n = len(weights_list), len(self.rest)
        if K == 0:
            return np.zeros((0, n, 3))
        A = np.stack([self._vector(w) for w in weights_list])
        nm = len(self.rig.muscles)
        if lod > 0:
            out = self._muscle_sums(A, lod, n)
            if out is None:  # C order (the transposed product is a strided view otherwise)
                out = np.ascontiguousarray((self._lod_ops[lod] @ A[:, :nm].T).T).reshape(K, n, 3)
            out += self.rest
        else:
            out = np.repeat(self.rest[None], K, axis=0)
        rot = np.flatnonzero(A[:, nm:].any(axis=1))
        for k in rot:
            self._rotations(out[k], A[k], lod)  # in place on the frame's view
        return out

    def deform_rows(self, weights_list, rows, lod: int = LOD_MAX) -> np.ndarray:
        """``deform_many(weights_list, lod)[:, rows]`` (K, len(rows), 3), bit for bit, computing
        only those rows (the glb's lid × muscle cross terms need the lid rows alone).

        ``rows``: sorted vertex numbers, holding every vertex the frames' jaw and lid rotations
        move (:meth:`rotated_rows`); each row is the same sparse sum and the rotations act on
        the same points in the same order, so nothing differs.
        """
        rows = np.asarray(rows, np.int64)
        K, n = len(weights_list), len(self.rest)
        if K == 0:
            return np.zeros((0, len(rows), 3))
        A = np.stack([self._vector(w) for w in weights_list])
        nm = len(self.rig.muscles)
        rest = self.rest[rows]
        where = np.full(n, -1, np.int64)
        where[rows] = np.arange(len(rows))
        if lod > 0:
            out = self._muscle_sums(A, lod, len(rows), where)
            if out is None:  # the operator's own rows, each with its entries in their order
                op = self._lod_ops[lod][(3 * rows[:, None] + np.arange(3)).ravel()]
                out = np.ascontiguousarray((op @ A[:, :nm].T).T).reshape(K, len(rows), 3)
            out += rest
        else:
            out = np.repeat(rest[None], K, axis=0)
        rot = np.flatnonzero(A[:, nm:].any(axis=1))
        if len(rot):
            for k in rot:
                self._rotations(out[k], A[k], lod, where)
        return out

    def _muscle_sums(self, A, lod: int, size: int, where=None):
        """``(self._lod_ops[lod] @ A[:, :nm].T).T`` as (K, size, 3), bit for bit, or None.

        Each muscle's field is added, muscle by muscle in column order, into the frames that
        contract it: every row then gets the operator's terms in the operator's order
        (ascending column, from +0), as scipy's product sums them. The terms skipped, a
        finite field times weight 0, are ±0 and change no such sum (one that starts at +0
        never becomes −0), so the product is exact without them; with a non-finite field (
        inf · 0 is NaN) this returns None and the caller takes the product. Most frames
        contract one or a few muscles, so this does a fraction of the product's work.
        ``where``: vertex → row of the result (−1: left out), for :meth:`deform_rows`.
        """
        finite = getattr(self, "_fields_finite", None)
        if finite is None:
            finite = self._fields_finite = all(np.isfinite(d).all() for _, d in self.fields.values())
        if not finite:
            return None
        out = np.zeros((len(A), size, 3))
        for k, m in enumerate(self.rig.muscles):
            if m.lod > lod:
                continue
            ks = np.flatnonzero(A[:, k])
            if not len(ks):
                continue
            idx, d = self.fields[m.name]
            if where is not None:
                r = where[idx]
                on = r >= 0
                idx, d = r[on], d[on]
            if len(ks) == 1:
                out[ks[0], idx] += A[ks[0], k] * d
            else:
                out[ks[:, None], idx] += A[ks, k][:, None, None] * d
        return out

    def _rotations(self, out, a, lod, where=None):
        """The jaw and lid rotations of frame ``a``, in place on ``out``: the whole skin, or
        the rows ``where`` (vertex → row of ``out``, −1: absent) points to."""
        c = self._ctrl
        jaw = self.rig.jaw

        def rows(index):
            if where is None:
                return index
            r = where[index]
            if (r < 0).any():
                raise ValueError("deform_rows: the rows miss vertices a rotation moves")
            return r

        if jaw.lod <= lod and (a[c["jaw_open"]] or a[c["jaw_forward"]]):
            ji = rows(jaw.index)
            theta = np.radians(jaw.max_angle) * a[c["jaw_open"]]
            p = M.rotate_about_axis(out[ji], self.jaw_pivot, self.jaw_axis, jaw.weight * theta)
            fwd = a[c["jaw_forward"]] * jaw.thrust + a[c["jaw_open"]] * jaw.glide
            if fwd:
                p += (jaw.weight * fwd * self.scale)[:, None] * self.frame[2]
            out[ji] = p
        for s, lid in self.rig.eyelids.items():
            if lid.lod > lod:
                continue
            b, r, t = a[c[f"blink_{s}"]], a[c[f"lid_raise_{s}"]], a[c[f"lid_tighten_{s}"]]
            if not (b or r or t):
                continue
            centre = self.eye_centres[s]
            b_up, b_push, b_low, b_slide = self.blink[s]
            # blink: this skin's own closing angles (_blink_lid); raise and tighten: the stored
            up_other = float(-LID_RAISE * r + TIGHTEN_UPPER * t)
            b = float(np.clip(b, -1.0, 1.0))
            if b or up_other:
                ui = rows(lid.upper_index)
                angle = b_up * b + lid.upper_angle * up_other
                if b > 0 and b_push.any():  # carried out over the lower lid as it closes
                    d = out[ui] - centre
                    along_x = (d @ self.frame[0])[:, None] * self.frame[0]
                    radial = d - along_x
                    rad = np.linalg.norm(radial, axis=1)
                    out[ui] = centre + along_x + radial * (1.0 + b * b_push / np.maximum(rad, 1e-9))[:, None]
                out[ui] = M.rotate_about_axis(out[ui], centre, self.frame[0], angle)
            if t or b:
                li = rows(lid.lower_index)
                out[li] = M.rotate_about_axis(out[li], centre, self.frame[0],
                                              -(lid.lower_angle * TIGHTEN_LOWER * t + b_low * b))
                if b:  # towards the nose, over the eyeball: a turn about its vertical axis
                    d = out[li] - centre
                    arm = np.hypot(d @ self.frame[0], d @ self.frame[2])
                    turn = (1.0 if s == "R" else -1.0) * b * b_slide / np.maximum(arm, 1e-9)
                    out[li] = M.rotate_about_axis(out[li], centre, self.frame[1], turn)
        return out

    def deform_direct(self, weights: dict, lod: int = LOD_MAX) -> np.ndarray:
        """As :meth:`deform`, but re-evaluating Waters' equations over each muscle's influence
        vertices every call instead of using the precomputed fields (for checks and benchmarks)."""
        a = self._vector(weights)
        out = self.rest.copy()
        for k, m in enumerate(self.rig.muscles):
            if not a[k] or m.lod > lod:
                continue
            idx0 = self.fields[m.name][0]
            pts = self.points[m.name]
            if m.type == "linear":
                sub, d = self.linear_muscle_field(m, pts["attachment"], pts["insertion"], rows=idx0)
                gi = idx0[sub]
            else:
                hw = pts["hw"]
                sub, d = M.sphincter_field(self.rest[idx0], pts["centre"], pts["frame"], pts["lx"], pts["ly"], pts["r0"],
                                           m.forward, m.strength * hw, m.depth_zone * hw, m.vertical, m.plateau)
                gi = idx0[sub]
            out[gi] += a[k] * d
        return self._rotations(out, a, lod)

    def displacement(self, control: str) -> np.ndarray:
        """Displacement (N, 3) of ``control`` at value 1 from the rest pose.

        Exact morph target for the muscles (Waters' muscles are linear in the contraction at
        fixed rest geometry: ``deform({m: a}) == rest + a * displacement(m)``). For the jaw,
        lids and gaze it is only the value-1 pose minus rest: those are rotations, not linear.
        """
        if control in self.fields:
            out = np.zeros_like(self.rest)
            idx, d = self.fields[control]
            out[idx] = d
            return out
        return self.deform({control: 1.0}) - self.rest

    def relax(self, deformed, iterations: int = 20, stiffness: float = 0.5, nonlinear: float = 4.0,
              follow: float = 0.6) -> np.ndarray:
        """Mass-spring skin relaxation after the muscle displacement (Zhang et al., section 3).

        Each vertex is a point mass and each edge a nonlinear spring whose rest length is the
        rest-pose edge; its stiffness grows with the strain, ``k = stiffness · (1 + nonlinear ·
        strain²)``, as skin stiffens when stretched. Vertices moved by the rig are also pulled
        back towards their rig position with weight ``follow`` (the muscle forces), vertices
        the rig does not move are fixed (bone). Jacobi iterations of the quasi-static balance,
        vectorised over edges; the rest pose is a fixed point.
        """
        if iterations <= 0:
            return deformed
        if not hasattr(self, "_edges"):
            f = self.faces
            e = np.concatenate([f[:, [0, 1]], f[:, [1, 2]], f[:, [2, 0]]])
            e = np.unique(np.sort(e, axis=1), axis=0)
            self._edges = e
            self._rest_len = np.linalg.norm(self.rest[e[:, 0]] - self.rest[e[:, 1]], axis=1)
        e, l0 = self._edges, self._rest_len
        target = np.asarray(deformed, float)
        moved = np.linalg.norm(target - self.rest, axis=1) > 1e-9
        # free vertices: those the rig moves and their one-ring (so creases can spread)
        free = moved.copy()
        free[e[moved[e[:, 0]], 1]] = True
        free[e[moved[e[:, 1]], 0]] = True
        x = target.copy()
        n = len(x)
        deg = np.bincount(e.ravel(), minlength=n).astype(float)  # pull scales with the valence
        for _ in range(iterations):
            d = x[e[:, 1]] - x[e[:, 0]]
            length = np.maximum(np.linalg.norm(d, axis=1), 1e-12)
            strain = length / np.maximum(l0, 1e-12) - 1.0
            k = stiffness * (1.0 + nonlinear * strain ** 2)
            fvec = (k * (length - l0) / length)[:, None] * d  # pulls the ends together when stretched
            force = np.zeros_like(x)
            for c in range(3):
                force[:, c] = np.bincount(e[:, 0], fvec[:, c], n) - np.bincount(e[:, 1], fvec[:, c], n)
            pull = follow * stiffness * deg * moved
            force += pull[:, None] * (target - x)
            diag = np.bincount(e[:, 0], k, n) + np.bincount(e[:, 1], k, n) + pull  # Jacobi: own stiffness
            x[free] += 0.5 * (force / np.maximum(diag, 1e-12)[:, None])[free]
        return x

    def is_linear(self, control: str) -> bool:
        """True for muscle contractions (exact morph targets), False for rotations."""
        return control in self.fields

    def rotated_rows(self, weights: dict, lod: int = LOD_MAX) -> np.ndarray:
        """Sorted vertices that :meth:`deform`'s jaw and lid rotations move for ``weights``
        (the other vertices get the muscles' displacement only)."""
        a = self._vector(weights)
        c = self._ctrl
        jaw = self.rig.jaw
        parts = []
        if jaw.lod <= lod and (a[c["jaw_open"]] or a[c["jaw_forward"]]):
            parts.append(jaw.index)
        for s, lid in self.rig.eyelids.items():
            if lid.lod <= lod and (a[c[f"blink_{s}"]] or a[c[f"lid_raise_{s}"]] or a[c[f"lid_tighten_{s}"]]):
                parts += [lid.upper_index, lid.lower_index]
        return np.unique(np.concatenate(parts)) if parts else np.zeros(0, np.int64)

    def part_transforms(self, weights: dict) -> dict:
        """4x4 transforms (head frame, acting on column vectors) for ``"jaw"``, ``"eye_L"``, ``"eye_R"``."""
        a = self._vector(weights)
        c = self._ctrl
        jaw = self.rig.jaw
        out = {}
        r = M.rotation_matrix(self.jaw_axis, np.radians(jaw.max_angle) * a[c["jaw_open"]])
        fwd = a[c["jaw_forward"]] * jaw.thrust + a[c["jaw_open"]] * jaw.glide
        t = self.jaw_pivot - r @ self.jaw_pivot + fwd * self.scale * self.frame[2]
        out["jaw"] = _affine(r, t)
        for s, e in self.rig.eyes.items():
            yaw = np.radians(e.max_yaw) * a[c["gaze_yaw"]]
            pitch = np.radians(e.max_pitch) * a[c["gaze_pitch"]]
            # yaw about the head's y axis (+ turns towards +x); pitch about x (+ looks up)
            r = M.rotation_matrix(self.frame[1], yaw) @ M.rotation_matrix(self.frame[0], -pitch)
            ctr = self.eye_centres[s]
            out[f"eye_{s}"] = _affine(r, ctr - r @ ctr)
        return out

    def part_transforms_many(self, weights_list) -> list:
        """``[part_transforms(w) for w in weights_list]``, bit for bit, as stacked products."""
        K = len(weights_list)
        if K == 0:
            return []
        A = np.stack([self._vector(w) for w in weights_list])
        c = self._ctrl
        jaw = self.rig.jaw
        eye3 = np.eye(3)

        def rotations(axis, angles):  # rotation_matrix for many angles about one axis
            k = np.asarray(axis, float)
            kx = np.array([[0, -k[2], k[1]], [k[2], 0, -k[0]], [-k[1], k[0], 0]])
            return eye3 + np.sin(angles)[:, None, None] * kx + (1 - np.cos(angles))[:, None, None] * (kx @ kx)

        a_open, a_fwd = A[:, c["jaw_open"]], A[:, c["jaw_forward"]]
        r = rotations(self.jaw_axis, np.radians(jaw.max_angle) * a_open)
        fwd = a_fwd * jaw.thrust + a_open * jaw.glide
        t = self.jaw_pivot - r @ self.jaw_pivot + (fwd * self.scale)[:, None] * self.frame[2]
        mats = {"jaw": _affines(r, t)}
        for s, e in self.rig.eyes.items():
            yaw = np.radians(e.max_yaw) * A[:, c["gaze_yaw"]]
            pitch = np.radians(e.max_pitch) * A[:, c["gaze_pitch"]]
            r = rotations(self.frame[1], yaw) @ rotations(self.frame[0], -pitch)
            ctr = self.eye_centres[s]
            mats[f"eye_{s}"] = _affines(r, ctr - r @ ctr)
        return [{k: m[i] for k, m in mats.items()} for i in range(K)]

    def muscle_summary(self) -> list:
        """One dict per muscle with its evaluated points in mm (for ``headfit prototype --json``)."""
        out = []
        for m in self.rig.muscles:
            p = self.points[m.name]
            idx = self.fields[m.name][0]
            if m.type == "linear":
                length = float(np.linalg.norm(p["insertion"] - p["attachment"]))
                out.append({"name": m.name, "type": "linear", "lod": m.lod, "lip": m.lip,
                            "attachment": p["attachment"].round(4).tolist(),
                            "insertion": p["insertion"].round(4).tolist(), "angle_deg": m.angle,
                            "rs_mm": round(m.rs * length, 4), "rf_mm": round(m.rf * length, 4),
                            "elasticity": m.elasticity, "vertices": int(len(idx))})
            else:
                out.append({"name": m.name, "type": "sphincter", "lod": m.lod,
                            "centre": p["centre"].round(4).tolist(), "axes": p["frame"].round(6).tolist(),
                            "lx_mm": round(p["lx"], 4), "ly_mm": round(p["ly"], 4), "r0_mm": round(p["r0"], 4),
                            "forward": m.forward, "strength": m.strength, "vertices": int(len(idx))})
        return out


def _affines(r, t):
    a = np.zeros((len(r), 4, 4))
    a[:, :3, :3] = r
    a[:, :3, 3] = t
    a[:, 3, 3] = 1.0
    return a


def _affine(r, t):
    a = np.eye(4)
    a[:3, :3] = r
    a[:3, 3] = t
    return a
