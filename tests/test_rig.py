"""The rig: placement from landmarks, similarity-follow, JSON, linearity, LoD, jaw, lids, eyes."""

import json
import sys
from pathlib import Path

import numpy as np
import pytest

from headfit.errors import HeadfitError
from prototype import rig as R
from prototype.rig_placement import rig_from_landmarks

sys.path.insert(0, str(Path(__file__).parent))
from test_lod import adapted  # noqa: E402,F401  (the adapted synthetic scan, a module fixture)

# A canonical frontal iBUG-68 layout in mm (x, y), nasion at the origin, subject's right at -x.
_IBUG_XY = {
    **{i + 1: (68 * np.cos(np.radians(190 + i * 10)), -10 + 108 * np.sin(np.radians(190 + i * 10)))
       for i in range(17)},
    18: (-40, 8), 19: (-32, 12), 20: (-22, 13), 21: (-14, 12), 22: (-6, 9),
    23: (6, 9), 24: (14, 12), 25: (22, 13), 26: (32, 12), 27: (40, 8),
    28: (0, 0), 29: (0, -12), 30: (0, -24), 31: (0, -36), 32: (-12, -46), 33: (-6, -48), 34: (0, -50),
    35: (6, -48), 36: (12, -46),
    37: (-45, -5), 38: (-38, 0), 39: (-28, 0), 40: (-16, -5), 41: (-28, -9), 42: (-38, -9),
    43: (16, -5), 44: (28, 0), 45: (38, 0), 46: (45, -5), 47: (38, -9), 48: (28, -9),
    49: (-26, -75), 50: (-16, -70), 51: (-6, -67), 52: (0, -68), 53: (6, -67), 54: (16, -70), 55: (26, -75),
    56: (16, -81), 57: (7, -84), 58: (0, -85), 59: (-7, -84), 60: (-16, -81),
    61: (-20, -75), 62: (-8, -74), 63: (0, -74.5), 64: (8, -74), 65: (20, -75), 66: (8, -76), 67: (0, -76.5),
    68: (-8, -76),
}


def synthetic_face(subdiv: int = 5):
    """An ellipsoid 'head' (mm) with the canonical landmarks projected onto its front."""
    import trimesh

    s = trimesh.creation.icosphere(subdiv, radius=1.0)
    a, b, c, y0 = 75.0, 125.0, 95.0, -45.0
    v = s.vertices * [a, b, c] + [0, y0, 0]
    lm = {}
    for i, (x, y) in _IBUG_XY.items():
        z = c * np.sqrt(max(1 - (x / a) ** 2 - ((y - y0) / b) ** 2, 0.0))
        lm[f"ibug{i:02d}"] = np.array([x, y, z])
    return v, np.asarray(s.faces, np.int64), lm


@pytest.fixture(scope="module")
def face():
    v, f, lm = synthetic_face()
    rig = rig_from_landmarks(v, f, lm)
    return v, f, lm, rig, rig.bind(v, f)


WATERS = ["frontalis_inner", "frontalis_major", "frontalis_outer", "secondary_frontalis", "lateral_corrugator",
          "levator_labii_superioris", "levator_labii_superioris_alaeque_nasi", "zygomatic_major",
          "zygomatic_minor", "risorius", "depressor_anguli_oris", "minor_angular_depressor"]


def test_muscle_list(face):
    rig = face[3]
    names = {m.name for m in rig.muscles}
    for base in WATERS:
        assert {f"{base}_L", f"{base}_R"} <= names
    assert sum(m.type == "linear" for m in rig.muscles) >= 24
    assert [m.name for m in rig.muscles if m.type == "sphincter"] == ["orbicularis_oris"]
    for c in ("jaw_open", "blink_L", "blink_R", "gaze_yaw", "gaze_pitch"):
        assert c in rig.controls
    bound = face[4]
    for m in rig.muscles:  # every muscle reaches some skin
        assert len(bound.fields[m.name][0]) > 0, m.name


def _random_similarity(seed):
    rng = np.random.default_rng(seed)
    q, _ = np.linalg.qr(rng.normal(size=(3, 3)))
    if np.linalg.det(q) < 0:
        q[:, 0] *= -1
    return float(rng.uniform(0.5, 2.0)), q, rng.normal(size=3) * 100


@pytest.mark.parametrize("seed", [0, 1])
def test_similarity_follow(face, seed):
    v, f, lm, rig, b0 = face
    s, q, t = _random_similarity(seed)
    sim = lambda p: s * np.asarray(p) @ q.T + t  # noqa: E731
    b1 = rig.bind(sim(v), f)
    size = np.abs(v).max() * s
    worst = 0.0
    for name, pts in b0.points.items():
        for k, p in pts.items():
            if k in ("attachment", "insertion", "centre", "x_ref", "y_ref"):
                worst = max(worst, np.abs(b1.points[name][k] - sim(p)).max() / size)
    for name in ("jaw_pivot",):
        worst = max(worst, np.abs(getattr(b1, name) - sim(getattr(b0, name))).max() / size)
    for side in ("L", "R"):
        worst = max(worst, np.abs(b1.eye_centres[side] - sim(b0.eye_centres[side])).max() / size)
    assert worst < 1e-9
    w = {c: 0.6 for c in rig.controls if not c.startswith("gaze")}
    w["gaze_yaw"] = 0.5
    d0, d1 = b0.deform(w), b1.deform(w)
    assert np.abs(d1 - sim(d0)).max() / size < 1e-9
    # displacement fields scale and rotate; part transforms conjugate by the similarity
    for m in ("zygomatic_major_L", "orbicularis_oris"):
        assert np.abs(b1.displacement(m) - s * b0.displacement(m) @ q.T).max() / size < 1e-9
    S = np.eye(4)
    S[:3, :3] = s * q
    S[:3, 3] = t
    for k, T0 in b0.part_transforms(w).items():
        T1 = b1.part_transforms(w)[k]
        np.testing.assert_allclose(T1, S @ T0 @ np.linalg.inv(S), atol=1e-9 * size)


def test_json_roundtrip(face):
    v, f, lm, rig, b0 = face
    text = json.dumps(rig.to_json())
    back = R.Rig.from_json(json.loads(text))
    assert back.controls == rig.controls
    w = {"zygomatic_major_L": 0.7, "orbicularis_oris": 0.4, "jaw_open": 0.5, "blink_R": 1.0}
    np.testing.assert_allclose(back.bind(v, f).deform(w), b0.deform(w), atol=1e-4)
    d = json.loads(text)
    d["version"] = R.VERSION + 1
    with pytest.raises(HeadfitError, match="newer"):
        R.Rig.from_json(d, path="x.json")
    d = json.loads(text)
    del d["jaw"]
    with pytest.raises(HeadfitError, match="x.json"):
        R.Rig.from_json(d, path="x.json")
    with pytest.raises(HeadfitError, match="vertices"):
        rig.bind(v[:-1], f)


def test_linear_in_contraction(face):
    v, f, lm, rig, b = face
    for m in ("zygomatic_major_R", "frontalis_inner_L", "orbicularis_oris", "mentalis_L"):
        assert b.is_linear(m)
        for a in (0.3, 1.0, 1.7):
            np.testing.assert_allclose(b.deform({m: a}), v + a * b.displacement(m), atol=1e-12)
    assert np.abs(b.displacement("orbicularis_oris")).max() > 1.0
    # the jaw is a rotation: half the control is not half the displacement
    assert not b.is_linear("jaw_open")
    half = b.deform({"jaw_open": 0.5}) - v
    assert np.abs(half - 0.5 * b.displacement("jaw_open")).max() > 0.05


def test_direct_evaluation_matches_fields(face):
    v, f, lm, rig, b = face
    w = {m.name: 0.5 + 0.01 * k for k, m in enumerate(rig.muscles)}
    w["jaw_open"] = 0.4
    np.testing.assert_allclose(b.deform_direct(w), b.deform(w), atol=1e-10)


def test_lod_levels(face):
    v, f, lm, rig, b = face
    w = {m.name: 1.0 for m in rig.muscles}
    np.testing.assert_array_equal(b.deform(w, lod=0), v)
    moved = [int((np.abs(b.deform(w, lod=k) - v).max(1) > 1e-9).sum()) for k in range(6)]
    assert moved[0] == 0 and moved[1] > 0 and moved[1] < moved[3] < moved[5]
    assert b._lod_ops[1].nnz < b._lod_ops[5].nnz  # fewer vertices touched at low LoD
    one = {m.name for m in rig.muscles if m.lod <= 1}
    assert one == {"frontalis_major_L", "frontalis_major_R"}


def _nearest(v, p):
    return int(np.argmin(np.linalg.norm(v - p, axis=1)))


def test_jaw_opens_mouth_and_keeps_corners(face):
    v, f, lm, rig, b = face
    out = b.deform({"jaw_open": 1.0})
    chin, upper, nose = (_nearest(v, lm[k]) for k in ("ibug09", "ibug52", "ibug31"))
    assert out[chin, 1] < v[chin, 1] - 5  # chin drops
    assert np.linalg.norm(out[upper] - v[upper]) < 0.5  # upper lip stays
    assert np.linalg.norm(out[nose] - v[nose]) < 1e-9
    w = np.zeros(len(v))
    w[rig.jaw.index] = rig.jaw.weight
    corner = _nearest(v, lm["ibug49"])
    assert 0.3 < w[corner] < 0.7  # Edge's blend: corners half-way between the lips
    assert w[_nearest(v, lm["ibug58"])] > 0.95
    # the part transform is the full rotation: a vertex with weight 1 follows it exactly
    k = int(rig.jaw.index[np.argmax(rig.jaw.weight)])
    T = b.part_transforms({"jaw_open": 1.0})["jaw"]
    np.testing.assert_allclose(T[:3, :3] @ v[k] + T[:3, 3], out[k], atol=1e-9)


def test_blink_and_gaze(face):
    v, f, lm, rig, b = face
    lid = rig.eyelids["R"]
    out = b.deform({"blink_R": 1.0})
    assert len(lid.upper_index) > 5
    assert (out[lid.upper_index, 1] < v[lid.upper_index, 1] + 1e-9).all()
    assert np.allclose(out[rig.eyelids["L"].upper_index], v[rig.eyelids["L"].upper_index])
    up = b.deform({"lid_raise_R": 1.0})
    assert up[lid.upper_index, 1].mean() > v[lid.upper_index, 1].mean()
    T = b.part_transforms({"gaze_yaw": 1.0, "gaze_pitch": 0.0})["eye_L"]
    fwd = T[:3, :3] @ np.array([0, 0, 1.0])
    assert fwd[0] > 0.4  # looks towards the subject's left
    T = b.part_transforms({"gaze_pitch": 1.0})["eye_R"]
    assert (T[:3, :3] @ np.array([0, 0, 1.0]))[1] > 0.3
    c = b.eye_centres["R"]
    np.testing.assert_allclose(T[:3, :3] @ c + T[:3, 3], c, atol=1e-9)


def test_bad_input(face):
    v, f, lm, rig, b = face
    with pytest.raises(HeadfitError, match="missing ibug05"):
        rig_from_landmarks(v, f, {k: p for k, p in lm.items() if k != "ibug05"})
    mirrored = {k: p * [1, 1, -1] for k, p in lm.items()}
    with pytest.raises(HeadfitError, match="mirrored"):
        rig_from_landmarks(v * [1, 1, -1], f[:, ::-1], mirrored)
    with pytest.raises(HeadfitError, match="unknown rig control"):
        b.deform({"smile": 1.0})


def test_mass_spring_relaxation(face):
    v, f, lm, rig, b = face
    np.testing.assert_array_equal(b.relax(v.copy(), 10), v)  # the rest pose is a fixed point
    w = {"zygomatic_major_L": 1.5, "zygomatic_major_R": 1.5, "orbicularis_oris": 1.0}
    x = b.deform(w)
    y = b.relax(x, 30)
    e = b._edges

    def energy(p):
        length = np.linalg.norm(p[e[:, 0]] - p[e[:, 1]], axis=1)
        return float(((length - b._rest_len) ** 2).sum())

    assert energy(y) < 0.9 * energy(x)
    still = np.linalg.norm(x - v, axis=1) == 0
    ring = np.zeros(len(v), bool)
    moved = ~still
    ring[e[moved[e[:, 0]], 1]] = True
    ring[e[moved[e[:, 1]], 0]] = True
    fixed = still & ~ring
    np.testing.assert_array_equal(y[fixed], v[fixed])  # bone-fixed skin does not drift
    assert np.abs(y - x).max() < np.abs(x - v).max()  # relaxation adjusts, it does not undo


# ---- the default prototype: what the animator sees (issue 18) ---------------------------------
@pytest.fixture(scope="module")
def proto():
    import prototype

    p = prototype.load_default()
    return p, p.rig.bind(p.vertices, p.faces)


def _brow_weights(au, side):
    from prototype.facs import ACTION_UNITS

    return {k: w for k, w in ACTION_UNITS[au].items() if k.endswith("_" + side) or k == "procerus"}


def _lid_depth(p, v, side):
    """How deep (mm) each lid-mask vertex lies inside the side's eyeball (a sphere)."""
    eye = np.asarray(p.parts[f"eye_{side}"].vertices, float)
    c = eye.mean(0)
    r = np.linalg.norm(eye - c, axis=1).mean()
    lids = p.masks[f"upper_eyelid_{side}"] | p.masks[f"lower_eyelid_{side}"]
    return r - np.linalg.norm(v[lids] - c, axis=1)


@pytest.mark.parametrize("au", ["AU1", "AU2", "AU4"])
def test_brow_muscles_leave_the_upper_lid(proto, au):
    """Brow raisers and lowerers move the brow, not the lids (ICT's brow shapes move the upper
    lid 0.2-0.8 mm; Waters' frontalis and corrugator cones alone moved it 3-6 mm and pushed the
    margin into the eyeball)."""
    p, b = proto
    for side in "LR":
        w = _brow_weights(au, side)
        d = np.linalg.norm(b.deform(w) - p.vertices, axis=1)
        brow = np.linalg.norm(p.vertices - p.landmarks()["ibug25" if side == "L" else "ibug20"], axis=1) < 8
        assert d[brow].mean() > 2.0  # the brow still moves
        assert d[p.masks[f"upper_eyelid_{side}"]].max() < 1.0
        assert d[p.masks[f"lower_eyelid_{side}"]].max() < 0.5
        rest = np.maximum(_lid_depth(p, p.vertices, side), 0.0)
        for k in (0.5, 1.0):  # the glb's linear target at half and full weight
            v = p.vertices + k * (b.deform(w) - p.vertices)
            assert (_lid_depth(p, v, side) - rest).max() < 0.1


def test_lid_guard_in_json_and_bind(face):
    v, f, lm, rig, b = face
    assert rig.lid_guard is not None and len(rig.lid_guard[0]) > 0
    assert 0.0 <= rig.lid_guard[1].min() and rig.lid_guard[1].max() < 1.0
    spare = {m.name for m in rig.muscles if getattr(m, "spare_lids", False)}
    assert "frontalis_inner_L" in spare and "lateral_corrugator_R" in spare and "procerus" in spare
    assert "zygomatic_major_L" not in spare
    back = R.Rig.from_json(json.loads(json.dumps(rig.to_json())))
    np.testing.assert_array_equal(back.lid_guard[0], rig.lid_guard[0])
    assert {m.name for m in back.muscles if getattr(m, "spare_lids", False)} == spare
    w = {"frontalis_inner_L": 1.0, "lateral_corrugator_R": 0.6}
    np.testing.assert_allclose(back.bind(v, f).deform(w), b.deform(w), atol=1e-4)
    # the guard really scales the field: without it the same muscles move the guarded vertices
    d = json.loads(json.dumps(rig.to_json()))
    d["lid_guard"] = None
    free = R.Rig.from_json(d).bind(v, f)
    g = rig.lid_guard[0][rig.lid_guard[1] < 0.05]
    assert np.abs(free.deform(w) - v)[g].max() > 10 * np.abs(b.deform(w) - v)[g].max()


def _flips(v0, v1, f):
    from headfit.triangles import unit_face_normals

    return int((np.einsum("ij,ij->i", unit_face_normals(v1, f), unit_face_normals(v0, f)) < 0).sum())


def test_jaw_open_folds_no_skin(proto):
    """jaw_open turns the skin without folding it, as the rig's pose and as the glb's linear
    morph at half weight (the under-lip band and the under-chin outline had folded)."""
    p, b = proto
    v, f = p.vertices, p.faces
    full = b.deform({"jaw_open": 1.0})
    assert np.linalg.norm(full - v, axis=1).max() > 20.0  # the jaw really opens
    assert _flips(v, full, f) == 0
    assert _flips(v, v + 0.5 * (full - v), f) == 0
    assert _flips(v, b.deform({"jaw_open": 0.5}), f) == 0


def test_jaw_open_folds_no_skin_of_an_adapted_scan(adapted):
    """jawOpen at 0.5 (the glb's linear morph) and 1 turns over no skin triangle of the default
    prototype adapted to a simulated scan of the synthetic face: just beside the mouth corners
    the lips' weights had jumped 0.1-0.2 across the inner lips' 0.3-0.6 mm triangles (Edge's
    blend to 1/2 only at the corner itself), which folded 1-6 of them on adapted heads."""
    head = adapted[0]  # test_lod's head: its coarse skin is the one the rig is bound to
    v, f = np.asarray(head.vertices, float), head.faces
    full = head.bound_rig().deform({"jaw_open": 1.0})
    assert np.linalg.norm(full - v, axis=1).max() > 20.0
    assert _flips(v, full, f) == 0
    assert _flips(v, v + 0.5 * (full - v), f) == 0


def test_mouth_corners_share_one_jaw_weight(proto):
    """Within 4 mm of a mouth corner (where the inner lips' triangles join both lips) the jaw
    weights differ by less than 0.1: the lips' split starts only past the corner's skin."""
    p, _ = proto
    v, lm = p.vertices, p.landmarks()
    w = np.zeros(len(v))
    w[p.rig.jaw.index] = p.rig.jaw.weight
    for c in ("ibug49", "ibug55"):
        near = np.linalg.norm(v - lm[c], axis=1) < 4.0
        assert near.sum() >= 6
        assert np.ptp(w[near]) < 0.1, np.ptp(w[near])


def test_jaw_weight_whole_from_lower_lip_to_chin(proto):
    """The skin on the mandible between the lower lip and the chin turns whole with the jaw:
    no dip under the lower lip (it was ~0.4 there, 1 on the lip and on the chin)."""
    p, b = proto
    v = p.vertices
    lm = p.landmarks()
    w = np.zeros(len(v))
    w[p.rig.jaw.index] = p.rig.jaw.weight
    lip, chin = lm["ibug58"], lm["ibug09"]
    mid = (np.abs(v[:, 0]) < 1.5) & (v[:, 1] < lip[1]) & (v[:, 1] > chin[1]) & (v[:, 2] > chin[2] - 5)
    mid &= ~p.masks["interior"]
    assert mid.sum() >= 4
    assert w[mid].min() > 0.95


def test_default_muscles_do_not_fold_their_axis(proto):
    """Every linear muscle of the default rig squeezes the skin on its axis by less than
    muscles.FOLD_LIMIT (Tanguy Eq. 1: a short rs with a strong pull folds the skin near V1)."""
    from prototype import muscles as M

    p, _ = proto
    for m in p.rig.muscles:
        if m.type == "linear":
            assert M.linear_squeeze(m.rs, m.elasticity) < M.FOLD_LIMIT, m.name


def _inside(xy, poly):
    """Points (n, 2) inside the polygon (k, 2), by the crossing count."""
    x, y = xy[:, 0], xy[:, 1]
    inside = np.zeros(len(xy), bool)
    for (x0, y0), (x1, y1) in zip(poly, np.roll(poly, -1, axis=0)):
        cross = (y0 > y) != (y1 > y)
        inside ^= cross & (x < x0 + (y - y0) * (x1 - x0) / (y1 - y0 if y1 != y0 else 1.0))
    return inside


def _cheek(p, side):
    """bench_arkit_shapes' cheek region: between the eye, the nose wing and the mouth corner."""
    from headfit.triangles import vertex_normals

    v, lm, s = p.vertices, p.landmarks(), (1 if side == "L" else -1)
    ei, eo, c = (lm[f"ibug{i:02d}"] for i in ((43, 46, 55) if side == "L" else (40, 37, 49)))
    wing = lm[f"alare_{side}"]
    poly = np.array([[ei[0], ei[1] - 10], [eo[0] + 5 * s, eo[1] - 6], [eo[0], c[1]], [c[0] + 6 * s, c[1]],
                     [wing[0] + 4 * s, wing[1]]])
    front = vertex_normals(v, p.faces)[:, 2] > 0.2
    return (s * v[:, 0] > 0) & front & ~p.masks["interior"] & _inside(v[:, :2], poly)


def test_smile_lifts_the_cheek_and_both_lips(proto):
    """AU12 (zygomatic major) on one side moves the cheek > 3 mm on average (ICT's smile: 5 mm;
    the muscle's cone, its fall-off whole only at the insertion, moved it 2.4 mm) and both lips
    > 4.5 mm (3.7 before), folding no skin, and leaves the other half of the face alone (its
    fall-off reaches past the mouth's middle: the field stops at the midline)."""
    from prototype.facs import ACTION_UNITS

    p, b = proto
    v = p.vertices
    far = R.MIDLINE_FADE[0] * b.scale  # mm from the midline, on the other side
    for side, sign in (("L", 1), ("R", -1)):
        w = {k: x for k, x in ACTION_UNITS["AU12"].items() if k.endswith("_" + side)}
        d = np.linalg.norm(b.deform(w) - v, axis=1)
        assert d[sign * v[:, 0] < far - 0.5].max() == 0.0
        assert d[np.abs(v[:, 0]) < 2.0].max() > 1.0  # the middle of the lips follows half way
        cheek = _cheek(p, side)
        assert cheek.sum() > 30
        assert d[cheek].mean() > 3.0
        for lip in ("upper_lip", "lower_lip"):
            assert d[p.masks[lip]].mean() > 4.5
        assert _flips(v, b.deform(w), p.faces) == 0


def test_chin_raiser_lifts_the_lower_lip(proto):
    """AU17 (mentalis) raises the lower lip and pushes it forwards (ICT's mouthShrugLower: 5 mm
    up, 4 forwards; on the prototype 1.6 up and 3.8 forwards; the muscle attached at the
    incisive fossa left it unmoved) and the chin more than the skin under it (it had lifted
    the under-chin skin 14 mm), folding no skin; AU24 (lip pressor) raises the lower lip too,
    less."""
    p, b = proto
    v, lm = p.vertices, p.landmarks()
    lip = p.masks["lower_lip"] & ~p.masks["interior"]
    chin = ((np.abs(v[:, 0]) < 12) & (v[:, 1] < lm["ibug58"][1] - 3) & (v[:, 1] > lm["ibug09"][1] + 4)
            & (v[:, 2] > lm["ibug09"][2] - 10))
    under = (np.abs(v[:, 0]) < 25) & (v[:, 1] < lm["ibug09"][1] - 8)
    assert chin.sum() > 5 and under.sum() > 20
    d = b.deform({"mentalis_L": 1.0, "mentalis_R": 1.0}) - v
    assert d[lip, 1].mean() > 1.0 and d[lip, 2].mean() > 2.0
    assert d[chin, 1].mean() > np.linalg.norm(d[under], axis=1).max()
    assert _flips(v, v + d, p.faces) == 0
    from prototype.facs import ACTION_UNITS

    press = b.deform(ACTION_UNITS["AU24"]) - v
    assert 0.5 < press[lip, 1].mean() < d[lip, 1].mean()


def test_cheek_raiser_stays_off_the_jaw_and_lips(proto):
    """AU6 (orbicularis oculi's orbital part) raises the cheek and leaves the jaw line (< 1 mm,
    its fall-off had reached it: 4.7 mm) and the lips (< 2.5 mm, 4.4 before) nearly still."""
    from prototype.facs import ACTION_UNITS

    p, b = proto
    v, lm = p.vertices, p.landmarks()
    line = np.array([lm[f"ibug{i:02d}"] for i in range(4, 15)])
    near_line = np.min(np.linalg.norm(v[:, None] - line[None], axis=2), axis=1) < 12
    for side in "LR":
        w = {k: x for k, x in ACTION_UNITS["AU6"].items() if k.endswith("_" + side)}
        d = np.linalg.norm(b.deform(w) - v, axis=1)
        assert d[_cheek(p, side)].mean() > 1.5
        assert d[near_line].max() < 1.0
        assert d[p.masks["lower_lip"] | p.masks["upper_lip"]].max() < 2.5
