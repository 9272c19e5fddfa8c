"""The muscle rig: Waters' muscles, jaw, eyelids and eyes placed from landmarks, bound to a skin.

A :class:`Rig` is the serialisable description (``to_json``/``from_json``, format
``headfit-rig`` version :data:`VERSION`): every point is a :class:`~prototype.muscles.SurfacePoint`
(triangle + barycentric + depth along the normal, in units of the head's size) and every zone is
relative to the muscle's own length, so the rig follows any deformation of the skin it was
made on (same topology). :meth:`Rig.bind` evaluates it on a skin and precomputes, per muscle,
the vertices in its influence zone and their displacement for unit contraction (Tanguy's
``InitVertexVec``); :meth:`BoundRig.deform` is then a sparse product plus the jaw and eyelid
rotations.

:func:`rig_from_landmarks` places everything from the 68 iBUG landmarks (and optional masks),
so the default prototype and a user's own head (:mod:`prototype.byo`) are rigged by the same
code.

Muscles (``_L``/``_R`` for the subject's left/right; LoD level after Tanguy's table)::

    name                                       LoD  attachment → insertion (from the landmarks)
    frontalis_inner / _major / _outer          4/1/4  above the hairline → inner / middle / outer brow
    secondary_frontalis                        3    upper forehead → brow between middle and outer
    lateral_corrugator                         4    nasal root → between middle and outer brow (in, down)
    levator_labii_superioris (labii nasi)      3    infraorbital rim → upper lip (upper side only)
    levator_labii_superioris_alaeque_nasi      4    side of the nasal bridge → nose wing (inner labii nasi)
    zygomatic_major                            2    zygomatic bone → modiolus beside the lip corner
    zygomatic_minor                            3    below the eye → lateral upper lip
    risorius                                   3    lateral cheek at mouth height → lip corner
    depressor_anguli_oris (major ang. depr.)   2    mandible below the corner → lip corner
    minor_angular_depressor                    3    mandible near the chin → lateral lower lip
    depressor_labii_inferioris                 5    mandible → lower lip (lower side only)
    mentalis                                   5    incisive fossa (under the lower lip) → under the chin
    orbicularis_oculi                          5    below the lower lid → lateral cheek (cheek raise)
    depressor_supercilii                       5    nasal bone by the inner canthus → inner brow
    buccinator                                 5    deep posterior cheek → lip corner
    procerus (midline)                         5    nasal bone → glabella
    orbicularis_oris (sphincter)               2    ellipse around the mouth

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
from prototype.muscles import LinearMuscle, SphincterMuscle, SurfacePoint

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
            return cls(int(d["n_vertices"]), {k: sp(p) for k, p in d["frame"].items()},
                       [M.muscle_from_json(m) for m in d["muscles"]], jaw, lids, eyes, lip)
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
        fp = M.evaluate_points([rig.frame[k] for k in names], v, f, 1.0, self.normals)
        self.frame_points = dict(zip(names, fp))
        self.scale, self.frame = head_frame(self.frame_points)
        self._ctrl = {c: i for i, c in enumerate(rig.controls)}
        n = len(v)
        lower = np.zeros(n)
        if rig.lip_side is not None:
            lower[rig.lip_side[0]] = rig.lip_side[1]
        self._lower = lower
        self.points = {}  # muscle name -> dict of evaluated points (mm)
        self.fields = {}  # muscle name -> (index, disp) at contraction 1
        for m in rig.muscles:
            if m.type == "linear":
                v1, v2 = self._eval([m.attachment, m.insertion])
                length = float(np.linalg.norm(v2 - v1))
                idx, d = M.linear_field(v, v1, v2, m.angle, m.rs * length, m.rf * length, m.elasticity * length)
                if m.lip == "upper":  # Edge's discontinuity: upper-lip muscles leave the lower lip alone
                    d *= (1.0 - lower[idx])[:, None]
                elif m.lip == "lower":
                    d *= lower[idx][:, None]
                self.points[m.name] = {"attachment": v1, "insertion": v2}
            else:
                c, xr, yr = self._eval([m.centre, m.x_ref, m.y_ref])
                frame = self._sphincter_frame(c, xr, yr)
                hw = float(np.linalg.norm(xr - c))
                idx, d = M.sphincter_field(v, c, frame, m.lx * hw, m.ly * hw, m.r0 * hw, m.forward,
                                           m.strength * hw, m.depth_zone * hw)
                self.points[m.name] = {"centre": c, "x_ref": xr, "y_ref": yr, "frame": frame,
                                       "lx": m.lx * hw, "ly": m.ly * hw, "r0": m.r0 * hw}
            keep = np.abs(d).max(1) > 0 if len(d) else np.zeros(0, bool)
            self.fields[m.name] = (idx[keep], d[keep])
        # Per-LoD sparse operators (3N x muscles): a frame is one product (Tanguy's LoD table).
        # Each is made the first time a frame at its level is asked for (nearly every caller
        # uses LOD_MAX only: building all six cost ~2 ms a binding).
        self._muscle_cols = {m.name: k for k, m in enumerate(rig.muscles)}
        self._lod_ops = _LodOps(self._lod_op)
        # jaw
        pr, pl = self._eval([rig.jaw.pivot_R, rig.jaw.pivot_L])
        self.jaw_pivot = 0.5 * (pr + pl)
        ax = pl - pr
        self.jaw_axis = ax / np.linalg.norm(ax)  # +x: positive angle moves the chin down
        self.eye_centres = {s: self._eval([e.centre])[0] for s, e in rig.eyes.items()}

    # ---- helpers ----------------------------------------------------------------------------
    def _lod_op(self, lod: int):
        """The (3N x muscles) operator of the muscles at level ``lod`` or below."""
        import scipy.sparse as sp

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
        return M.evaluate_points(pts, self.rest, self.faces, self.scale if hasattr(self, "scale") else 1.0,
                                 self.normals)

    def _sphincter_frame(self, c, xr, yr):
        x = xr - c
        x /= np.linalg.norm(x)
        y = yr - c
        y = y - (y @ x) * x
        y /= np.linalg.norm(y)
        return np.stack([x, y, np.cross(x, y)])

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
            up = float(np.clip(b - LID_RAISE * r + TIGHTEN_UPPER * t, -1.0, 1.0))
            if up:
                ui = rows(lid.upper_index)
                out[ui] = M.rotate_about_axis(out[ui], centre, self.frame[0], lid.upper_angle * up)
            if t:
                li = rows(lid.lower_index)
                out[li] = M.rotate_about_axis(out[li], centre, self.frame[0], -lid.lower_angle * TIGHTEN_LOWER * t)
        return out

    def deform_direct(self, weights: dict, lod: int = LOD_MAX) -> np.ndarray:
        """As :meth:`deform`, but re-evaluating Waters' equations over each muscle's influence
        vertices every call instead of using the precomputed fields (for checks and benchmarks)."""
        a = self._vector(weights)
        out = self.rest.copy()
        lower = self._lower
        for k, m in enumerate(self.rig.muscles):
            if not a[k] or m.lod > lod:
                continue
            idx0 = self.fields[m.name][0]
            p = self.rest[idx0]
            pts = self.points[m.name]
            if m.type == "linear":
                length = float(np.linalg.norm(pts["insertion"] - pts["attachment"]))
                sub, d = M.linear_field(p, pts["attachment"], pts["insertion"], m.angle, m.rs * length,
                                        m.rf * length, m.elasticity * length)
                gi = idx0[sub]
                if m.lip == "upper":
                    d = d * (1.0 - lower[gi])[:, None]
                elif m.lip == "lower":
                    d = d * lower[gi][:, None]
            else:
                hw = float(np.linalg.norm(pts["x_ref"] - pts["centre"]))
                sub, d = M.sphincter_field(p, pts["centre"], pts["frame"], pts["lx"], pts["ly"], pts["r0"],
                                           m.forward, m.strength * hw, m.depth_zone * hw)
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


# ------------------------------------------------------------------------------------------------
# Placement from landmarks
# ------------------------------------------------------------------------------------------------
def _mirror(i: int) -> int:
    """iBUG index of the same feature on the other side (1-based)."""
    if 1 <= i <= 17:
        return 18 - i
    if 18 <= i <= 27:
        return 45 - i
    if 28 <= i <= 31:
        return i
    if 32 <= i <= 36:
        return 68 - i
    table = {37: 46, 38: 45, 39: 44, 40: 43, 41: 48, 42: 47}
    table.update({v: k for k, v in table.items()})
    if i in table:
        return table[i]
    if 49 <= i <= 55:
        return 104 - i
    if 56 <= i <= 60:
        return 116 - i
    if 61 <= i <= 65:
        return 126 - i
    return {66: 68, 67: 67, 68: 66}[i]


class _Placer:
    """Landmark-relative placement in the head frame (origin at the nasion, unit = ex–ex)."""

    def __init__(self, vertices, faces, landmarks):
        import trimesh

        from headfit.rays import RayScene

        self.v = np.asarray(vertices, float)
        self.f = np.asarray(faces, np.int64)
        missing = [f"ibug{i:02d}" for i in range(1, 69) if f"ibug{i:02d}" not in landmarks]
        if missing:
            raise HeadfitError(f"rig needs the 68 iBUG landmarks; missing {', '.join(missing[:6])}"
                               + (" …" if len(missing) > 6 else ""))
        self.lm = {k: np.asarray(p, float) for k, p in landmarks.items()}
        pts = {"left_eye_outer": self.lm["ibug46"], "right_eye_outer": self.lm["ibug37"],
               "nasion": self.lm["ibug28"], "chin": self.lm["ibug09"]}
        self.u, self.R = head_frame(pts)
        self.origin = self.lm["ibug28"]
        if (self.lm["ibug31"] - 0.5 * (self.lm["ibug37"] + self.lm["ibug46"])) @ self.R[2] <= 0:
            raise HeadfitError("landmarks look mirrored: the nose tip is not in front of the eyes "
                               "(ibug37 must be the subject's right eye, at -x)")
        self.local = (self.v - self.origin) @ self.R.T / self.u
        self.mesh = trimesh.Trimesh(self.v, self.f, process=False)
        self.rays = RayScene(self.v, self.f)

    def L(self, i, side="R"):
        """Landmark ``i`` (R-side numbering) in local coordinates, mirrored for side L."""
        j = i if side == "R" else _mirror(i)
        return (self.lm[f"ibug{j:02d}"] - self.origin) @ self.R.T / self.u

    def world(self, q):
        return self.origin + self.u * (np.asarray(q, float) @ self.R)

    def skin(self, xy, depth):
        """SurfacePoint under the skin seen from the front at local (x, y), ``depth`` head units deep."""
        x, y = xy
        o = self.world([x, y, 3.0])
        d = -self.R[2]
        tri, loc = self.rays.hits(o[None], d[None])
        target = loc[0] if tri[0] >= 0 else self.world([x, y, 0.0])
        return M.embed_points(target[None], self.v, self.f, depths=[depth], scale=self.u, mesh=self.mesh)[0]

    def exact(self, q_local):
        return M.embed_points(self.world(q_local)[None], self.v, self.f, scale=self.u, mesh=self.mesh)[0]


def _muscle_table(pl: _Placer, side: str) -> list:
    """The linear muscles of one side, placed from the landmarks (local coordinates, R numbering)."""
    s = -1.0 if side == "R" else 1.0  # lateral direction of this side
    L = lambda i: pl.L(i, side)  # noqa: E731
    hair = pl.lm.get("hairline")
    n_sn = L(28)[1] - L(34)[1]
    top = ((hair - pl.origin) @ pl.R[1] / pl.u) if hair is not None else 1.1 * n_sn
    brow_in, brow_21, brow_mid, brow_19, brow_out = L(22), L(21), L(20), L(19), L(18)
    e_out, e_in = L(37), L(40)
    e_low = 0.5 * (L(41) + L(42))
    corner = L(49)
    ala = L(32)
    lip50, lip51 = L(50), L(51)
    sfx = f"_{side}"

    def mk(name, att, att_d, ins, ins_d, angle, rs, rf, e, lip=None):
        lod = TANGUY_LOD.get(name, EXTRA_LOD)
        return LinearMuscle(name + sfx, pl.skin(att, att_d), pl.skin(ins, ins_d), angle, rs, rf, e, lod, lip)

    xy = lambda p, dx=0.0, dy=0.0: (p[0] + s * dx, p[1] + dy)  # noqa: E731
    out = [
        # brows: the frontalis fibres run up from the brow to the galea near the hairline
        # (attached above the hairline so that the pull near the attachment, which Waters' model
        # directs into the head, happens under the hair rather than denting the forehead)
        # frontalis_inner: a wide, low-peaked fan (tuned against ICT's browInnerUp with
        # benchmarks/bench_ict_expressions.py: the scan-derived AU1 lifts the whole medial
        # forehead, the inner brow and the skin just below it, right up to the midline)
        mk("frontalis_inner", (1.1 * brow_21[0], 0.95 * top), 0.02, (0.5 * (brow_21[0] + brow_in[0]),
           brow_21[1] - 0.07), 0.015, 52, 0.65, 2.2, 0.152),
        mk("frontalis_major", (brow_mid[0], 1.3 * top), 0.05, xy(brow_mid, dy=0.02), 0.015, 30, 1.0, 1.35, 0.16),
        mk("frontalis_outer", (0.5 * (brow_out[0] + brow_19[0]), 1.25 * top), 0.05, xy(brow_out, dx=-0.02, dy=0.02),
           0.015, 30, 1.0, 1.35, 0.16),
        mk("secondary_frontalis", (brow_19[0], 1.1 * top), 0.05, xy(brow_19, dy=0.02), 0.015, 22, 1.0, 1.3, 0.14),
        # corrugator: from the medial brow ridge, pulls the brow in and down (AU4)
        # (attached low by the nasal root and inserted between the middle and outer brow, with its
        # fall-off reaching past the insertion: ICT's browDown moves the whole brow, most at its
        # middle, medially, down and — sliding over the brow ridge — forwards; tuned with
        # benchmarks/bench_ict_expressions.py)
        mk("lateral_corrugator", (0.5 * brow_in[0], 0.3 * brow_in[1]), 0.02,
           (0.5 * (brow_19[0] + brow_mid[0]), brow_mid[1] + 0.02), 0.01, 38, 1.25, 2.2, 0.228),
        # depressor supercilii: from the nasal bone by the inner eye corner, pulls the brow down (AU4)
        mk("depressor_supercilii", (0.7 * e_in[0], e_in[1] + 0.02), 0.05, xy(brow_21, dy=0.0), 0.01, 35, 1.0, 1.5,
           0.2),
        # upper lip elevators
        mk("levator_labii_superioris", xy(e_low, dx=-0.02, dy=-0.12), 0.06, (0.5 * (lip50[0] + lip51[0]),
           lip50[1] + 0.04), 0.015, 22, 1.0, 1.3, 0.11, "upper"),
        mk("levator_labii_superioris_alaeque_nasi", (0.55 * e_in[0], e_in[1] - 0.03), 0.05, xy(ala, dx=0.02, dy=-0.03),
           0.015, 25, 1.0, 1.6, 0.16, "upper"),
        mk("zygomatic_major", xy(e_out, dx=0.08, dy=-0.22), 0.08, xy(corner, dx=0.02), 0.02, 30, 1.0, 1.5, 0.2),
        mk("zygomatic_minor", xy(e_low, dx=0.04, dy=-0.16), 0.07, xy(lip50, dy=0.03), 0.015, 20, 1.0, 1.3, 0.16,
           "upper"),
        mk("risorius", (0.82 * L(4)[0], corner[1] + 0.02), 0.05, xy(corner, dx=0.01), 0.02, 25, 1.0, 1.5, 0.2),
        # lower lip and corner depressors from the mandible
        # (a wider fan with its fall-off reaching past the corner, as ICT's mouthFrown moves the
        # corner and the lower lip beside it; tuned with benchmarks/bench_ict_expressions.py)
        mk("depressor_anguli_oris", (0.88 * L(7)[0], L(7)[1] + 0.033), 0.02, xy(corner, dy=-0.01), 0.02, 38, 1.26,
           2.2, 0.18),
        mk("minor_angular_depressor", (L(8)[0], L(8)[1] + 0.05), 0.05, xy(L(60), dy=-0.01), 0.015, 20, 1.0, 1.3,
           0.18, "lower"),
        # extras the FACS table needs
        mk("depressor_labii_inferioris", (0.6 * L(8)[0], L(8)[1] + 0.05), 0.05, xy(L(59), dy=-0.01), 0.015, 30,
           1.0, 1.6, 0.25, "lower"),
        # (from the incisive fossa, under the lower lip, down to the skin under the chin: a
        # wide fan that raises the whole chin boss and the lower lip, as ICT's mouthShrugLower;
        # tuned with bench_ict_expressions.py)
        mk("mentalis", (s * 0.08, L(58)[1] - 0.015), 0.04, (s * 0.16, L(9)[1] - 0.195), 0.015, 60, 0.5, 2.2,
           0.115, "lower"),
        # (orbital part as one linear pull: from just below the lower lid, lateral, it draws the
        # cheek up towards the eye over a wide fan — ICT's cheekSquint moves the whole cheek up
        # and forwards, centred well below the eye; tuned with bench_ict_expressions.py)
        mk("orbicularis_oculi", xy(e_low, dx=0.105, dy=-0.0325), 0.017, (0.88 * L(4)[0], L(4)[1] - 0.055), 0.015,
           60, 0.56, 1.675, 0.18),
        mk("buccinator", (0.88 * L(3)[0], corner[1]), 0.15, xy(corner, dx=0.01), 0.03, 18, 1.0, 1.25, 0.14),
    ]
    return out


def _interp_poly(x, px, py):
    o = np.argsort(px)
    return np.interp(x, np.asarray(px)[o], np.asarray(py)[o])


def _lip_side(pl: _Placer, masks, pivot_local):
    """Per-vertex weight of the lower side of the mouth (1 = moves with the lower lip / jaw).

    Inside an elliptic zone around the lips the split is sharp along the mouth line (the lips
    are separate edge rows: Edge's discontinuity); outside it follows, softly, the ray from the
    jaw pivot through the lip corner. Near the corners Edge's cosine coefficient blends both
    sides to 1/2 so that the corners stay joined when the jaw turns (Tanguy section 4).
    """
    q = pl.local
    xs, ys = [], []
    for a, b in ((49, 49), (61, 61), (62, 68), (63, 67), (64, 66), (65, 65), (55, 55)):
        m = 0.5 * (pl.L(a) + pl.L(b))
        xs.append(m[0])
        ys.append(m[1])
    cR, cL = pl.L(49), pl.L(55)
    width = float(np.hypot(*(cL - cR)[:2]))
    centre = 0.5 * (pl.L(63) + pl.L(67))
    hard_front = (q[:, 1] < _interp_poly(q[:, 0], xs, ys)).astype(float)
    corner = np.where((q[:, 0] < centre[0])[:, None], cR, cL)
    ang_c = np.arctan2(corner[:, 1] - pivot_local[1], corner[:, 2] - pivot_local[2])
    ang = np.arctan2(q[:, 1] - pivot_local[1], q[:, 2] - pivot_local[2])
    soft = 1.0 - M.cosine_ramp(ang - ang_c, np.radians(-14.0), np.radians(3.0))
    ax = 0.5 * width + 0.1
    ay = 1.15 * max(abs(pl.L(52)[1] - centre[1]), abs(pl.L(58)[1] - centre[1]))
    rho = np.hypot((q[:, 0] - centre[0]) / ax, (q[:, 1] - centre[1]) / ay)
    zone = (1.0 - M.cosine_ramp(rho, 0.85, 1.25)) * (q[:, 2] > min(cR[2], cL[2]) - 0.2)
    # the lips' inner surfaces curl into the mouth and may overlap in height: vertices near the
    # mouth line take the side of the lip they are connected to (nearest along the mesh edges)
    y_line = _interp_poly(q[:, 0], xs, ys)
    near = (zone > 0) & (np.abs(q[:, 1] - y_line) < 0.06) & (q[:, 0] > cR[0] - 0.02) & (q[:, 0] < cL[0] + 0.02)
    ring = (zone > 0) & ~near & (np.abs(q[:, 1] - y_line) < 0.12)
    if near.any() and ring.any():
        hard_front[near] = _nearest_seed_label(pl, np.flatnonzero(ring), hard_front, np.flatnonzero(near))
    hard = zone * hard_front + (1.0 - zone) * soft
    if masks is not None:
        if "lower_lip" in masks:
            hard[np.asarray(masks["lower_lip"], bool)] = 1.0
        if "upper_lip" in masks:
            hard[np.asarray(masks["upper_lip"], bool)] = 0.0
    d = np.minimum(np.hypot(q[:, 0] - cR[0], q[:, 1] - cR[1]), np.hypot(q[:, 0] - cL[0], q[:, 1] - cL[1]))
    c = np.where(zone > 0, 1.0 - M.cosine_ramp(d, 0.0, 0.22 * width), 0.0)
    return hard * (1.0 - 0.5 * c) + (1.0 - hard) * 0.5 * c


def _nearest_seed_label(pl, seeds, labels, targets):
    """Label of the nearest seed vertex (graph distance along edges) for each target vertex."""
    import scipy.sparse as sp
    from scipy.sparse.csgraph import dijkstra

    f = pl.f
    e = np.concatenate([f[:, [0, 1]], f[:, [1, 2]], f[:, [2, 0]]])
    length = np.linalg.norm(pl.v[e[:, 0]] - pl.v[e[:, 1]], axis=1) + 1e-9
    n = len(pl.v)
    g = sp.coo_matrix((length, (e[:, 0], e[:, 1])), shape=(n, n)).tocsr()
    g = g.maximum(g.T)
    # restrict the graph to the mouth neighbourhood so the search stays cheap
    keep = np.zeros(n, bool)
    keep[seeds] = True
    keep[targets] = True
    sub = np.flatnonzero(keep)
    pos = -np.ones(n, np.int64)
    pos[sub] = np.arange(len(sub))
    gs = g[sub][:, sub]
    _, _, src = dijkstra(gs, directed=False, indices=pos[seeds], min_only=True, return_predecessors=True)
    lab = np.full(len(targets), 0.5)
    s = src[pos[targets]]
    ok = s >= 0
    lab[ok] = labels[sub[s[ok]]]
    return lab


def _jaw_weights(pl: _Placer, lower, pivot_local, masks):
    q = pl.local
    rel_y = q[:, 1] - pivot_local[1]
    rel_z = q[:, 2] - pivot_local[2]
    r = np.hypot(rel_y, rel_z)
    ang = np.arctan2(rel_y, rel_z)
    # The mandible reaches no further from the condyles than the chin: beyond that (the neck
    # below the chin) the skin only stretches.
    chin = pl.L(9)
    r_chin = float(np.hypot(chin[1] - pivot_local[1], chin[2] - pivot_local[2]))
    w_rad = 1.0 - M.cosine_ramp(r, r_chin + 0.05, r_chin + 0.45)
    a_chin = np.arctan2(chin[1] - pivot_local[1], chin[2] - pivot_local[2])
    # The chin itself turns fully. A vertex at angle a ends at a - w(a)·Θ, which folds the skin
    # where dw/da > 1/Θ: with a cosine ramp (max slope π/2 / span) the ramp must span more than
    # Θ·π/2 (28° at 18°), so it starts 32° below the chin (behind it: the neck).
    hi = a_chin - np.radians(3)
    lo = hi - np.radians(32)
    w_ang = M.cosine_ramp(ang, lo, hi)
    w_piv = M.cosine_ramp(r, 0.04, 0.14)  # at the condyle itself nothing turns (ear lobes nearby)
    w = lower * w_rad * w_ang * w_piv
    if masks is not None and "ear" in masks:
        w[np.asarray(masks["ear"], bool)] = 0.0
    if masks is not None and "scalp" in masks:
        w[np.asarray(masks["scalp"], bool)] = 0.0
    return w


def _eyelid(pl: _Placer, side, centre_local, masks):
    q = pl.local
    if side == "R":
        up_ids, low_ids, brow_ids = (37, 38, 39, 40), (37, 42, 41, 40), (18, 19, 20, 21, 22)
    else:
        up_ids, low_ids, brow_ids = (46, 45, 44, 43), (46, 47, 48, 43), (27, 26, 25, 24, 23)
    up = np.array([pl.lm[f"ibug{i:02d}"] for i in up_ids])
    low = np.array([pl.lm[f"ibug{i:02d}"] for i in low_ids])
    brow = np.array([pl.lm[f"ibug{i:02d}"] for i in brow_ids])
    up, low, brow = [(p - pl.origin) @ pl.R.T / pl.u for p in (up, low, brow)]
    x0, x1 = sorted([up[0, 0], up[-1, 0]])
    x = q[:, 0]
    in_x = (x > x0) & (x < x1)
    y_up = _interp_poly(x, up[:, 0], up[:, 1])
    z_up = _interp_poly(x, up[:, 0], up[:, 2])
    y_low = _interp_poly(x, low[:, 0], low[:, 1])
    z_low = _interp_poly(x, low[:, 0], low[:, 2])
    y_brow = _interp_poly(x, brow[:, 0], brow[:, 1])
    c = centre_local
    phi_up = np.arctan2(y_up - c[1], z_up - c[2])
    phi_low = np.arctan2(y_low - c[1], z_low - c[2])
    close = np.clip(phi_up - phi_low, 0.0, None)  # angle that brings the upper margin down (0 at corners)
    front = q[:, 2] > c[2]
    mid = 0.5 * (y_up + y_low)
    h = 0.55 * np.maximum(y_brow - y_up, 1e-3)
    du = q[:, 1] - y_up
    w_up = np.where(in_x & front & (q[:, 1] > mid), 1.0 - M.cosine_ramp(du, 0.35 * h, h), 0.0)
    key = f"upper_eyelid_{side}"
    if masks is not None and key in masks:
        w_up = np.maximum(w_up, np.asarray(masks[key], bool) * 1.0)
    hl = 0.22
    dl = y_low - q[:, 1]
    w_low = np.where(in_x & front & (q[:, 1] <= mid), 1.0 - M.cosine_ramp(dl, 0.25 * hl, hl), 0.0)
    key = f"lower_eyelid_{side}"
    if masks is not None and key in masks:
        w_low = np.maximum(w_low, np.asarray(masks[key], bool) * 1.0)
    ui = np.flatnonzero((w_up > 0) & (close > 0))
    li = np.flatnonzero((w_low > 0) & (close > 0))
    return Eyelid(side, ui, 0.97 * w_up[ui] * close[ui], li, w_low[li] * close[li])


def rig_from_landmarks(vertices, faces, landmarks: dict, masks=None, eye_centres=None) -> Rig:
    """Place Waters' muscles, the jaw, eyelids and eyes on a skin from its iBUG landmarks.

    Parameters
    ----------
    vertices : (N, 3) float
        Skin in the head frame (mm; +y up, looking along +z; the axes are re-derived from the
        landmarks, so any similarity of the head works).
    faces : (M, 3) int
    landmarks : dict
        ``ibug01`` … ``ibug68`` → (3,) positions on (or near) the skin; ``hairline`` optional.
    masks : dict, optional
        Per-vertex bool masks; uses ``upper_lip``/``lower_lip`` (lip split),
        ``upper_eyelid_L/R``/``lower_eyelid_L/R`` (lids), ``ear``/``scalp`` (never jaw).
    eye_centres : dict, optional
        ``"L"``/``"R"`` → eyeball centres; estimated from the eye corners when omitted.

    Returns
    -------
    Rig
    """
    v = np.asarray(vertices, float)
    f = np.asarray(faces, np.int64)
    if v.ndim != 2 or v.shape[1] != 3 or f.ndim != 2 or f.shape[1] != 3 or len(f) == 0:
        raise HeadfitError("rig needs (N, 3) vertices and (M, 3) triangles")
    pl = _Placer(v, f, landmarks)
    frame = {k: M.embed_points(pl.lm[i][None], v, f, depths=[0.0], scale=pl.u, mesh=pl.mesh)[0]
             for k, i in (("right_eye_outer", "ibug37"), ("left_eye_outer", "ibug46"),
                          ("nasion", "ibug28"), ("chin", "ibug09"))}
    muscles = []
    for side in ("R", "L"):
        muscles += _muscle_table(pl, side)
    # orbicularis oris: ellipse around the mouth, x towards the subject's left corner
    centre = 0.5 * (pl.L(63) + pl.L(67))
    muscles.append(SphincterMuscle("orbicularis_oris", pl.exact(centre), pl.exact(pl.L(55)), pl.exact(pl.L(52)),
                                   lx=1.45, ly=0.75, r0=0.45, forward=0.2, strength=1.5, depth_zone=0.8,
                                   lod=TANGUY_LOD["orbicularis_oris"]))
    # procerus (one, on the midline): pulls the skin between the brows down (AU4, AU9)
    muscles.append(LinearMuscle("procerus", pl.skin((0.0, pl.L(29)[1]), 0.04),
                                pl.skin((0.0, 0.5 * (pl.L(22)[1] + pl.L(23)[1]) + 0.06), 0.01),
                                22, 1.0, 1.3, 0.2, EXTRA_LOD))
    # jaw pivots: below the ears, inside the head (the condyles)
    pivots = {}
    for side in ("R", "L"):
        e = pl.L(1, side)
        pivots[side] = np.array([0.8 * e[0], e[1] - 0.1, e[2] - 0.04])
    pivot_mid = 0.5 * (pivots["R"] + pivots["L"])
    lower = _lip_side(pl, masks, pivot_mid)
    jw = _jaw_weights(pl, lower, pivot_mid, masks)
    ji = np.flatnonzero(jw > 1e-3)  # below that a vertex moves < 0.1 µm per mm of lever
    jaw = Jaw(pl.exact(pivots["R"]), pl.exact(pivots["L"]), ji, jw[ji])
    eyes, lids = {}, {}
    for side, ids in (("R", (37, 38, 39, 40, 41, 42)), ("L", (43, 44, 45, 46, 47, 48))):
        pts = np.array([(pl.lm[f"ibug{i:02d}"] - pl.origin) @ pl.R.T / pl.u for i in ids])
        if eye_centres is not None and side in eye_centres:
            c = (np.asarray(eye_centres[side], float) - pl.origin) @ pl.R.T / pl.u
        else:  # eyeball centre about 11 mm behind the middle of the eye opening
            c = np.array([0.5 * (pts[0, 0] + pts[3, 0]), pts[:, 1].mean(), pts[[0, 3], 2].mean() - 0.11])
        eyes[side] = Eye(side, pl.exact(c))
        lids[side] = _eyelid(pl, side, c, masks)
    li = np.flatnonzero(lower > 1e-6)
    return Rig(len(v), frame, muscles, jaw, lids, eyes, (li, lower[li]))
