"""The rig's placement from landmarks: Waters' muscles, jaw, eyelids and eyes on one skin.

:func:`rig_from_landmarks` places everything from the 68 iBUG landmarks (and optional masks),
so the default prototype and a user's own head (:mod:`prototype.byo`) are rigged by the same
code. Positions are chosen in the head's local frame (:class:`_Placer`: origin at the nasion,
unit = the distance between the outer eye corners, axes from :func:`prototype.rig.head_frame`)
and attached to the skin as :class:`~prototype.surface_points.SurfacePoint`\\ s; the jaw, lip-side and
eyelid zones are per-vertex weights found in the same frame.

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
    mentalis                                   5    in front of the lips (the push's direction) → chin
    orbicularis_oculi                          5    below the lower lid → lateral cheek (cheek raise)
    depressor_supercilii                       5    nasal bone by the inner canthus → inner brow
    buccinator                                 5    deep posterior cheek → lip corner
    procerus (midline)                         5    nasal bone → glabella
    orbicularis_oris (sphincter)               2    ellipse around the mouth
"""

from __future__ import annotations

import numpy as np

from headfit.errors import HeadfitError
from headfit.rays import RayScene
from prototype import muscles as M
from prototype.muscles import LinearMuscle, SphincterMuscle
from prototype.surface_points import embed_points
from prototype.rig import EXTRA_LOD, TANGUY_LOD, Eye, Eyelid, Jaw, Rig, head_frame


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
        import trimesh  # lazy: trimesh is heavy and only placing a rig needs its proximity index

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

    def landmark(self, i, side="R"):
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
        return embed_points(target[None], self.v, self.f, depths=[depth], scale=self.u, mesh=self.mesh)[0]

    def exact(self, q_local):
        return embed_points(self.world(q_local)[None], self.v, self.f, scale=self.u, mesh=self.mesh)[0]


#: the brow muscles, whose fields spare the eyelids (``LinearMuscle.spare_lids``, :func:`_lid_guard`)
BROW_MUSCLES = ("frontalis_inner", "frontalis_major", "frontalis_outer", "secondary_frontalis",
                "lateral_corrugator", "depressor_supercilii", "procerus")


#: the lip-corner muscles whose fields stop at the midline (``LinearMuscle.own_side``)
OWN_SIDE_MUSCLES = ("zygomatic_major",)


def _muscle_table(placer: _Placer, side: str) -> list:
    """The linear muscles of one side, placed from the landmarks (local coordinates, R numbering)."""
    s = -1.0 if side == "R" else 1.0  # lateral direction of this side
    L = lambda i: placer.landmark(i, side)  # noqa: E731
    hair = placer.lm.get("hairline")
    n_sn = L(28)[1] - L(34)[1]
    top = ((hair - placer.origin) @ placer.R[1] / placer.u) if hair is not None else 1.1 * n_sn
    brow_in, brow_21, brow_mid, brow_19, brow_out = L(22), L(21), L(20), L(19), L(18)
    e_out, e_in, e_low = L(37), L(40), 0.5 * (L(41) + L(42))
    corner, ala, lip50, lip51 = L(49), L(32), L(50), L(51)
    sfx = f"_{side}"

    def mk(name, att, att_d, ins, ins_d, angle, rs, rf, e, lip=None):
        lod = TANGUY_LOD.get(name, EXTRA_LOD)
        return LinearMuscle(name + sfx, placer.skin(att, att_d), placer.skin(ins, ins_d), angle, rs, rf, e, lod, lip,
                            name in BROW_MUSCLES, name in OWN_SIDE_MUSCLES)

    xy = lambda p, dx=0.0, dy=0.0: (p[0] + s * dx, p[1] + dy)  # noqa: E731
    return [
        # brows: the frontalis fibres run up from the brow to the galea near the hairline
        # (attached above the hairline so that the pull near the attachment, which Waters' model
        # directs into the head, happens under the hair rather than denting the forehead)
        # frontalis_inner: a wide, low-peaked fan (tuned against ICT's browInnerUp with
        # benchmarks/bench_ict_expressions.py: the scan-derived AU1 lifts the whole medial
        # forehead, the inner brow and the skin just below it, right up to the midline; made
        # stronger, 0.152 -> 0.2, when the lid guard took away the lids' share of its motion)
        mk("frontalis_inner", (1.1 * brow_21[0], 0.95 * top), 0.02, (0.5 * (brow_21[0] + brow_in[0]),
           brow_21[1] - 0.07), 0.015, 52, 0.65, 2.2, 0.2),
        mk("frontalis_major", (brow_mid[0], 1.3 * top), 0.05, xy(brow_mid, dy=0.02), 0.015, 30, 1.0, 1.35, 0.16),
        mk("frontalis_outer", (0.5 * (brow_out[0] + brow_19[0]), 1.25 * top), 0.05, xy(brow_out, dx=-0.02, dy=0.02),
           0.015, 30, 1.0, 1.35, 0.18),
        mk("secondary_frontalis", (brow_19[0], 1.1 * top), 0.05, xy(brow_19, dy=0.02), 0.015, 22, 1.0, 1.3, 0.14),
        # corrugator: from the medial brow ridge, pulls the brow in and down (AU4)
        # (attached low by the nasal root and inserted between the middle and outer brow, with its
        # fall-off reaching past the insertion: ICT's browDown moves the whole brow, most at its
        # middle, medially, down and — sliding over the brow ridge — forwards; tuned with
        # benchmarks/bench_ict_expressions.py)
        mk("lateral_corrugator", (0.5 * brow_in[0], 0.3 * brow_in[1]), 0.02,
           (0.5 * (brow_19[0] + brow_mid[0]), brow_mid[1] + 0.02), 0.01, 38, 1.25, 2.2, 0.21),
        # depressor supercilii: from the nasal bone by the inner eye corner, pulls the brow down (AU4)
        mk("depressor_supercilii", (0.7 * e_in[0], e_in[1] + 0.02), 0.05, xy(brow_21, dy=0.0), 0.01, 35, 1.0, 1.5,
           0.2),
        # upper lip elevators
        mk("levator_labii_superioris", xy(e_low, dx=-0.02, dy=-0.12), 0.06, (0.5 * (lip50[0] + lip51[0]),
           lip50[1] + 0.04), 0.015, 22, 1.0, 1.3, 0.11, "upper"),
        mk("levator_labii_superioris_alaeque_nasi", (0.55 * e_in[0], e_in[1] - 0.03), 0.05, xy(ala, dx=0.02, dy=-0.03),
           0.015, 25, 1.0, 1.6, 0.16, "upper"),
        # zygomatic major: from the zygomatic bone, lateral and below the outer eye corner, to the
        # modiolus. Its radial fall-off (Tanguy Eq. 1) peaks half way down (rs 0.51) and fades
        # well past the corner (rf 2.1), over a 26° cone: ICT's mouthSmile lifts the whole cheek
        # 5 mm (the skin between origin and insertion, which rs = 1 had left at a third of that)
        # and draws both lips and the chin after the corner; tuned with
        # benchmarks/bench_arkit_shapes.py. Between V1 and Rs the pull grows with the distance,
        # so the skin there is squeezed towards V1 by e·π/(2·rs) of its spacing on the axis:
        # kept below muscles.FOLD_LIMIT (rs 0.32 with e 0.36, a squeeze of 1.8, folded the cheek).
        # Its field stops at the midline (OWN_SIDE_MUSCLES): rf reaches past the mouth's middle.
        mk("zygomatic_major", xy(e_out, dx=0.187, dy=-0.185), 0.05, xy(corner, dx=0.015), 0.02, 26, 0.51, 2.1,
           0.225),
        mk("zygomatic_minor", xy(e_low, dx=0.04, dy=-0.16), 0.07, xy(lip50, dy=0.03), 0.015, 20, 1.0, 1.3, 0.16,
           "upper"),
        # risorius: from the masseter's fascia a little below the corner's height, so its pull
        # draws the corner out and slightly down (ICT's mouthStretch); rf 2.0 carries both lips
        # with the corner (rf 1.5, e 0.2 moved them 0.2x ICT, the corner 0.55-0.66x); tuned with
        # bench_arkit_shapes.py (3 of 5 regions each side; the cheek and chin remain)
        mk("risorius", (0.82 * L(4)[0], corner[1] - 0.035), 0.05, xy(corner, dx=0.01), 0.02, 25, 1.0, 2.0, 0.26),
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
        # mentalis: from the incisive fossa to the skin of the chin, it raises the chin's soft
        # tissue, which pushes the lower lip up and everts it forwards (ICT's mouthShrugLower:
        # lower lip 5 mm up and 4 forwards, chin 8.5 up). Waters' muscle can only pull towards
        # V1 (Tanguy Eq. 1), so V1 stands where that push leads: in front of the lips (depth
        # -0.23), 0.19 above the lower lip's lowest point, the axis running down to the chin's
        # lowest point; the wide cone (71°) covers the lower lip, the chin and the skin just
        # under it, the lip-side weight keeps the upper lip out, and the lip's rim, near V1
        # where the radial fall-off starts from zero, rises least, so the lower lip stays
        # under the upper one (V1 higher up lifted the lip 7 mm but through the upper lip).
        # Attached at the fossa itself, the pull drew the under-chin skin up 8.5 mm and left the
        # lower lip, behind V1, unmoved. Tuned with benchmarks/bench_arkit_shapes.py.
        mk("mentalis", (s * 0.06, L(58)[1] + 0.19), -0.23, (s * 0.013, L(9)[1]), 0.015, 71, 0.69, 1.6, 0.09, "lower"),
        # (orbital part as one linear pull: from just below the lower lid, lateral, it draws the
        # cheek up towards the eye over a wide fan — ICT's cheekSquint moves the whole cheek up
        # and forwards, centred well below the eye; tuned with bench_ict_expressions.py; its
        # fall-off ends at 1.235 of its length (was 1.675, which reached the mouth corner, the
        # lips and the jaw line: 2.2x ICT's corner, 5 mm on the jaw; tuned with
        # bench_arkit_shapes.py)
        mk("orbicularis_oculi", xy(e_low, dx=0.107, dy=-0.032), 0.017, (0.863 * L(4)[0], L(4)[1] - 0.052), 0.015,
           51, 0.54, 1.235, 0.235),
        # buccinator: attached a little above the corner's height (the dimple draws the corner
        # back and up), rf 1.7 so the lips follow the corner (at rf 1.25 they moved 0.1-0.2x
        # ICT's mouthDimple); tuned with bench_arkit_shapes.py (3 of 5 regions each side)
        mk("buccinator", (0.88 * L(3)[0], corner[1] + 0.05), 0.15, xy(corner, dx=0.01), 0.03, 22, 1.0, 1.7, 0.14),
    ]


def _interp_poly(x, px, py):
    o = np.argsort(px)
    return np.interp(x, np.asarray(px)[o], np.asarray(py)[o])


#: Edge's corner blend in :func:`_lip_side`: both lips' weights are 1/2 within the first fraction
#: of the mouth's width from a corner and their own beyond the second. The inner lips' triangles
#: beside the corners are 0.3-0.6 mm across the slit; with the blend from 0 to 0.22 their
#: weights jumped 0.1-0.2 and jawOpen turned 1-6 of them over on adapted ICT heads (their
#: corners 3-5 mm apart at 18°); (0.08, 0.35) folds none (benchmarks/bench_arkit_shapes.py)
CORNER_BLEND = (0.08, 0.35)
#: the lip zone of :func:`_lip_side` is whole inside this fraction of its semi-axes
ZONE_FULL = 0.85


def _lip_side(placer: _Placer, masks, pivot_local):
    """Per-vertex weight of the lower side of the mouth (1 = moves with the lower lip / jaw).

    Inside an elliptic zone around the lips the split is sharp along the mouth line (the lips
    are separate edge rows: Edge's discontinuity); outside it follows, softly, the ray from the
    jaw pivot through the lip corner. Near the corners Edge's cosine coefficient blends both
    sides to 1/2 so that the corners stay joined when the jaw turns (Tanguy section 4).
    """
    q = placer.local
    xs, ys = [], []
    for a, b in ((49, 49), (61, 61), (62, 68), (63, 67), (64, 66), (65, 65), (55, 55)):
        m = 0.5 * (placer.landmark(a) + placer.landmark(b))
        xs.append(m[0])
        ys.append(m[1])
    cR, cL = placer.landmark(49), placer.landmark(55)
    width = float(np.hypot(*(cL - cR)[:2]))
    centre = 0.5 * (placer.landmark(63) + placer.landmark(67))
    hard_front = (q[:, 1] < _interp_poly(q[:, 0], xs, ys)).astype(float)
    corner = np.where((q[:, 0] < centre[0])[:, None], cR, cL)
    ang_c = np.arctan2(corner[:, 1] - pivot_local[1], corner[:, 2] - pivot_local[2])
    ang = np.arctan2(q[:, 1] - pivot_local[1], q[:, 2] - pivot_local[2])
    soft = 1.0 - M.cosine_ramp(ang - ang_c, np.radians(-14.0), np.radians(3.0))
    ax = 0.5 * width + 0.1
    ay = 1.15 * max(abs(placer.landmark(52)[1] - centre[1]), abs(placer.landmark(58)[1] - centre[1]))
    # Below the mouth the zone reaches the chin: the skin between the lower lip and the chin lies
    # on the mandible and turns with it whole. Left to the soft weight, which is whole only 14°
    # below the corners' ray, the weight dipped from 1 on the lower lip to ~0.4 just under it
    # and climbed back to 1 on the chin; a weight that grows upwards faster than 1/Θ per
    # radian folds the skin (see _jaw_weights): a band of flipped triangles under the lower lip.
    ay_low = max(ay, abs(centre[1] - placer.landmark(9)[1]) / ZONE_FULL)
    rho = np.hypot((q[:, 0] - centre[0]) / ax, (q[:, 1] - centre[1]) / np.where(q[:, 1] < centre[1], ay_low, ay))
    zone = (1.0 - M.cosine_ramp(rho, ZONE_FULL, 1.25)) * (q[:, 2] > min(cR[2], cL[2]) - 0.2)
    # the lips' inner surfaces curl into the mouth and may overlap in height: vertices near the
    # mouth line take the side of the lip they are connected to (nearest along the mesh edges)
    y_line = _interp_poly(q[:, 0], xs, ys)
    near = (zone > 0) & (np.abs(q[:, 1] - y_line) < 0.06) & (q[:, 0] > cR[0] - 0.02) & (q[:, 0] < cL[0] + 0.02)
    ring = (zone > 0) & ~near & (np.abs(q[:, 1] - y_line) < 0.12)
    if near.any() and ring.any():
        hard_front[near] = _nearest_seed_label(placer, np.flatnonzero(ring), hard_front, np.flatnonzero(near))
    hard = zone * hard_front + (1.0 - zone) * soft
    if masks is not None:
        if "lower_lip" in masks:
            hard[np.asarray(masks["lower_lip"], bool)] = 1.0
        if "upper_lip" in masks:
            hard[np.asarray(masks["upper_lip"], bool)] = 0.0
    d = np.minimum(np.hypot(q[:, 0] - cR[0], q[:, 1] - cR[1]), np.hypot(q[:, 0] - cL[0], q[:, 1] - cL[1]))
    c = np.where(zone > 0, 1.0 - M.cosine_ramp(d, CORNER_BLEND[0] * width, CORNER_BLEND[1] * width), 0.0)
    return hard * (1.0 - 0.5 * c) + (1.0 - hard) * 0.5 * c


def _nearest_seed_label(placer, seeds, labels, targets):
    """Label of the nearest seed vertex (graph distance along edges) for each target vertex."""
    import scipy.sparse as sp  # lazy: scipy is heavy and only the lip split needs a graph search
    from scipy.sparse.csgraph import dijkstra  # lazy: as above

    f = placer.f
    e = np.concatenate([f[:, [0, 1]], f[:, [1, 2]], f[:, [2, 0]]])
    length = np.linalg.norm(placer.v[e[:, 0]] - placer.v[e[:, 1]], axis=1) + 1e-9
    n = len(placer.v)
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


#: the jaw weights' angular ramp below the chin, degrees (:func:`_jaw_weights`)
JAW_RAMP_DEG = 44.0  # 42 folded one under-jaw triangle of an adapted ICT head (weights 0.79-0.87)


def _jaw_weights(placer: _Placer, lower, pivot_local, masks):
    q = placer.local
    rel_y = q[:, 1] - pivot_local[1]
    rel_z = q[:, 2] - pivot_local[2]
    r = np.hypot(rel_y, rel_z)
    ang = np.arctan2(rel_y, rel_z)
    # The mandible reaches no further from the condyles than the chin: beyond that (the neck
    # below the chin) the skin only stretches.
    chin = placer.landmark(9)
    r_chin = float(np.hypot(chin[1] - pivot_local[1], chin[2] - pivot_local[2]))
    w_rad = 1.0 - M.cosine_ramp(r, r_chin + 0.05, r_chin + 0.45)
    a_chin = np.arctan2(chin[1] - pivot_local[1], chin[2] - pivot_local[2])
    # The chin itself turns fully. A vertex at angle a ends at a - w(a)·Θ: the skin's angular
    # spacing is scaled by 1 - Θ·dw/da, which folds it where dw/da > 1/Θ. With a cosine ramp
    # (max slope π/2 / span) a span of Θ·π/2 (28° at 18°) is the bare limit; the skin under the
    # jaw runs along the rotation, and at 32° it was squeezed to an eighth: a bright crease
    # along the under-chin outline, ~100 flipped triangles on adapted heads. JAW_RAMP_DEG keeps
    # a third of every spacing; the ramp then reaches 10° behind the vertical below the pivot,
    # under the ramus (the skin behind and below the ear moves 0.2 mm on average at jaw_open 1;
    # ICT-FaceKit's jawOpen moves it 1.3 mm).
    hi = a_chin - np.radians(3)
    lo = hi - np.radians(JAW_RAMP_DEG)
    w_ang = M.cosine_ramp(ang, lo, hi)
    w_piv = M.cosine_ramp(r, 0.04, 0.14)  # at the condyle itself nothing turns (ear lobes nearby)
    w = lower * w_rad * w_ang * w_piv
    if masks is not None and "ear" in masks:
        w[np.asarray(masks["ear"], bool)] = 0.0
    if masks is not None and "scalp" in masks:
        w[np.asarray(masks["scalp"], bool)] = 0.0
    return w


def _eyelid(placer: _Placer, side, centre_local, masks):
    q = placer.local
    if side == "R":
        up_ids, low_ids, brow_ids = (37, 38, 39, 40), (37, 42, 41, 40), (18, 19, 20, 21, 22)
    else:
        up_ids, low_ids, brow_ids = (46, 45, 44, 43), (46, 47, 48, 43), (27, 26, 25, 24, 23)
    up = np.array([placer.lm[f"ibug{i:02d}"] for i in up_ids])
    low = np.array([placer.lm[f"ibug{i:02d}"] for i in low_ids])
    brow = np.array([placer.lm[f"ibug{i:02d}"] for i in brow_ids])
    up, low, brow = [(p - placer.origin) @ placer.R.T / placer.u for p in (up, low, brow)]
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


#: the lid guard (:func:`_lid_guard`): it rises from 0 to 1 between these fractions of the height
#: from the upper lid margin to the brow (the default head's lid crease is at ~0.3: guard 0.1
#: there), and back to 1 below the lower margin, beside the corners and behind the eye over
#: these distances (head units)
GUARD_RISE = (0.22, 0.65)
GUARD_BELOW = (0.08, 0.25)
GUARD_SIDE = 0.1
GUARD_BACK = 0.1


def _lid_guard(placer: _Placer, centres: dict, masks):
    """Per-vertex share of the brow muscles' fields: 0 on the eyelids, 1 above the crease.

    Waters' linear muscle (Tanguy Eq. 1) has no notion of the orbit: a frontalis or
    corrugator cone long enough to carry the whole brow (``Rf`` twice the muscle's length)
    reaches over the upper lid down to the lower one, and its pull towards the attachment,
    deep under the forehead or the nasal root, drives the lid margin into the eyeball. The
    lids hang from the levator and the orbicularis's palpebral part, not from the brow, so
    the brow muscles' fields are multiplied by this guard: 0 from the lower lid's margin up
    to the upper lid's (the eye opening) and on the margin's side of the upper lid, rising
    with a cosine (the shape of Waters' own fall-offs) over :data:`GUARD_RISE` of the height
    from the margin to the brow (a few tenths at the crease, nearly 1 at the brow's lower
    edge), and back to 1 below the lower lid, past the eye corners (the lid masks' extent,
    when given) and behind the eyeball.
    """
    q = placer.local
    guard = np.ones(len(q))
    for side, c in centres.items():
        if side == "R":
            up_ids, low_ids, brow_ids = (37, 38, 39, 40), (37, 42, 41, 40), (18, 19, 20, 21, 22)
        else:
            up_ids, low_ids, brow_ids = (46, 45, 44, 43), (46, 47, 48, 43), (27, 26, 25, 24, 23)
        up, low, brow = [np.array([(placer.lm[f"ibug{i:02d}"] - placer.origin) @ placer.R.T / placer.u for i in ids])
                         for ids in (up_ids, low_ids, brow_ids)]
        x = q[:, 0]
        y_up = _interp_poly(x, up[:, 0], up[:, 1])
        y_low = _interp_poly(x, low[:, 0], low[:, 1])
        h = np.maximum(_interp_poly(x, brow[:, 0], brow[:, 1]) - y_up, 1e-3)
        rise = M.cosine_ramp((q[:, 1] - y_up) / h, *GUARD_RISE)
        below = M.cosine_ramp(y_low - q[:, 1], *GUARD_BELOW)
        g_vert = np.where(q[:, 1] >= y_up, rise, np.where(q[:, 1] <= y_low, below, 0.0))
        lids = np.zeros(len(q), bool)
        if masks is not None:
            for key in (f"upper_eyelid_{side}", f"lower_eyelid_{side}"):
                if key in masks:
                    lids |= np.asarray(masks[key], bool)
        x0, x1 = sorted([up[0, 0], up[-1, 0]])
        if lids.any():  # the lids' own extent, past the corners
            x0, x1 = min(x0, q[lids, 0].min()), max(x1, q[lids, 0].max())
        g_side = M.cosine_ramp(np.maximum(x0 - x, x - x1), 0.0, GUARD_SIDE)
        g_back = M.cosine_ramp(c[2] - q[:, 2], 0.0, GUARD_BACK)
        g = 1.0 - (1.0 - g_vert) * (1.0 - g_side) * (1.0 - g_back)
        guard = np.minimum(guard, g)
    i = np.flatnonzero(guard < 1.0 - 1e-9)
    return i, guard[i]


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
    placer = _Placer(v, f, landmarks)
    frame = {k: embed_points(placer.lm[i][None], v, f, depths=[0.0], scale=placer.u, mesh=placer.mesh)[0]
             for k, i in (("right_eye_outer", "ibug37"), ("left_eye_outer", "ibug46"),
                          ("nasion", "ibug28"), ("chin", "ibug09"))}
    muscles = []
    for side in ("R", "L"):
        muscles += _muscle_table(placer, side)
    # orbicularis oris: ellipse around the mouth, its size from the subject's left corner. A
    # pucker (AU18) carries lips and corners forwards together (plateau 0.55: ICT's mouthPucker
    # moves both 9-10 mm) and draws the corners in without pressing the lips (vertical 0.2: ICT
    # moves the corners 4.5 mm in, the lips' middles not down); the zone reaches past the
    # corners onto the cheeks and chin (lx 2.1, ly 1.1), which ICT carries 2-3 mm. Tuned with
    # benchmarks/bench_arkit_shapes.py (mouthPucker, mouthFunnel).
    centre = 0.5 * (placer.landmark(63) + placer.landmark(67))
    muscles.append(SphincterMuscle("orbicularis_oris", placer.exact(centre), placer.exact(placer.landmark(55)), placer.exact(placer.landmark(52)),
                                   lx=2.1, ly=1.1, r0=0.45, forward=0.3, strength=1.15, depth_zone=0.8,
                                   lod=TANGUY_LOD["orbicularis_oris"], vertical=0.2, plateau=0.55))
    # procerus (one, on the midline): pulls the skin between the brows down (AU4, AU9)
    muscles.append(LinearMuscle("procerus", placer.skin((0.0, placer.landmark(29)[1]), 0.04),
                                placer.skin((0.0, 0.5 * (placer.landmark(22)[1] + placer.landmark(23)[1]) + 0.06), 0.01),
                                22, 1.0, 1.3, 0.2, EXTRA_LOD, spare_lids=True))
    # jaw pivots: below the ears, inside the head (the condyles)
    pivots = {}
    for side in ("R", "L"):
        e = placer.landmark(1, side)
        pivots[side] = np.array([0.8 * e[0], e[1] - 0.1, e[2] - 0.04])
    pivot_mid = 0.5 * (pivots["R"] + pivots["L"])
    lower = _lip_side(placer, masks, pivot_mid)
    jw = _jaw_weights(placer, lower, pivot_mid, masks)
    ji = np.flatnonzero(jw > 1e-3)  # below that a vertex moves < 0.1 µm per mm of lever
    jaw = Jaw(placer.exact(pivots["R"]), placer.exact(pivots["L"]), ji, jw[ji])
    eyes, lids, centres = {}, {}, {}
    for side, ids in (("R", (37, 38, 39, 40, 41, 42)), ("L", (43, 44, 45, 46, 47, 48))):
        pts = np.array([(placer.lm[f"ibug{i:02d}"] - placer.origin) @ placer.R.T / placer.u for i in ids])
        if eye_centres is not None and side in eye_centres:
            c = (np.asarray(eye_centres[side], float) - placer.origin) @ placer.R.T / placer.u
        else:  # eyeball centre about 11 mm behind the middle of the eye opening
            c = np.array([0.5 * (pts[0, 0] + pts[3, 0]), pts[:, 1].mean(), pts[[0, 3], 2].mean() - 0.11])
        eyes[side] = Eye(side, placer.exact(c))
        lids[side] = _eyelid(placer, side, c, masks)
        centres[side] = c
    li = np.flatnonzero(lower > 1e-6)
    return Rig(len(v), frame, muscles, jaw, lids, eyes, (li, lower[li]), _lid_guard(placer, centres, masks))
