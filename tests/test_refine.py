"""The dense refinement (adapt/fit/refine.py) and the brows from colour (adapt/fit/brows.py)."""

import numpy as np
import pytest

from adapt.fit import brows, refine
from adapt.pipeline import load_prototype
from landmarks.checks import eye_centres


@pytest.fixture(scope="module")
def proto():
    return load_prototype()


def _eye_distance(proto, V):
    e = eye_centres(proto.landmarks(V))
    return float(np.linalg.norm(e[0] - e[1]))


def _bumped(V, centre, height=4.0, radius=15.0):
    """The skin with a smooth bump pushed out along +z around ``centre`` (a nose that is not the prototype's)."""
    r2 = ((V[:, :2] - centre[:2]) ** 2).sum(1)
    return V + np.c_[np.zeros((len(V), 2)), height * np.exp(-r2 / radius**2)]


def test_scan_equal_to_prototype_gives_it_back(proto):
    V = np.asarray(proto.vertices, float)
    r = refine.refine(V, proto.faces, V, proto.faces, _eye_distance(proto, V))
    assert np.abs(r.vertices - V).max() < 1e-6
    assert r.counts["push"] > 0.3 * len(V)


def test_similarity_transformed_scan_gives_transformed_result(proto):
    V = np.asarray(proto.vertices, float)
    lm = proto.landmarks()
    target = _bumped(V, lm["ibug31"])
    start = V + np.array([0.0, 1.5, 0.0])  # the aligned prototype a little off
    r1 = refine.refine(start, proto.faces, target, proto.faces, _eye_distance(proto, start))
    a = np.radians(20.0)
    R = np.array([[np.cos(a), 0, np.sin(a)], [0, 1, 0], [-np.sin(a), 0, np.cos(a)]])
    s, t = 1.3, np.array([5.0, -20.0, 300.0])

    def T(X):
        return s * X @ R.T + t

    r2 = refine.refine(T(start), proto.faces, T(target), proto.faces, _eye_distance(proto, T(start)))
    err = np.linalg.norm(r2.vertices - T(r1.vertices), axis=1)
    # equal up to rounding: a correspondence exactly at the reach or normal limit may flip
    assert np.median(err) < 1e-4 * s and err.max() < 0.05 * s, (np.median(err), err.max())


def test_refinement_moves_onto_the_scan_and_keeps_clicks(proto):
    V = np.asarray(proto.vertices, float)
    lm = proto.landmarks()
    target = _bumped(V, lm["ibug31"], height=5.0)
    start = V + np.array([0.0, 2.0, 0.0])
    names = ["right_eye_outer", "left_eye_outer", "upper_lip_top"]
    rows = refine.landmark_rows(proto.faces, len(V), proto.landmark_tri, names)
    goals = np.array([lm[n] for n in names])  # the clicks: where the target has them
    r = refine.refine(start, proto.faces, target, proto.faces, _eye_distance(proto, start), landmarks=(rows, goals))
    held = np.asarray(rows @ r.vertices)
    assert np.linalg.norm(held - goals, axis=1).max() < 0.5
    # the skin around the bump comes towards the target's surface (the ray cast that follows
    # the refinement places it; the refinement stays stiff enough to keep the skin's relief)
    from scipy.spatial import cKDTree

    near = ((V[:, :2] - lm["ibug31"][:2]) ** 2).sum(1) < 15.0**2
    tree = cKDTree(target)
    before = tree.query(start[near])[0].mean()
    after = tree.query(r.vertices[near])[0].mean()
    assert after < 0.6 * before, (before, after)


def test_border_vertices():
    faces = np.array([[0, 1, 2], [0, 2, 3]])
    assert refine.border_vertices(faces, 5).tolist() == [True, True, True, True, False]


# ------------------------------------------------------------------------------ brows


def _forehead(brow_top=None, contrast=0.5, size=120.0, step=1.0):
    """A flat textured forehead in the head frame (z = 0): the texture's row is the height, a dark
    band (the brow) 8 mm high whose upper margin lies at ``brow_top`` mm."""
    n = int(size / step) + 1
    xs = np.linspace(-size / 2, size / 2, n)
    ys = np.linspace(-size / 2, size / 2, n)
    X, Y = np.meshgrid(xs, ys)
    V = np.c_[X.ravel(), Y.ravel(), np.zeros(X.size)]
    idx = np.arange(X.size).reshape(X.shape)
    a, b, c, d = idx[:-1, :-1].ravel(), idx[:-1, 1:].ravel(), idx[1:, :-1].ravel(), idx[1:, 1:].ravel()
    F = np.r_[np.c_[a, b, d], np.c_[a, d, c]]
    H = 1024
    tex = np.full((H, 8, 3), 0.7, np.float32)
    if brow_top is not None:
        row = lambda y: int(round((1 - (y + size / 2) / size) * H))  # noqa: E731  (v = 1 − y/H)
        tex[row(brow_top):row(brow_top - 8.0)] = 0.7 * (1 - contrast)
    uv = np.c_[np.full(len(V), 0.5), (V[:, 1] + size / 2) / size]
    return V, F, uv, tex


LM = {"right_eye_outer": np.array([-45.0, 0.0, 0.0]), "right_eye_inner": np.array([-15.0, 0.0, 0.0]),
      "left_eye_inner": np.array([15.0, 0.0, 0.0]), "left_eye_outer": np.array([45.0, 0.0, 0.0]),
      "upper_lip_top": np.array([0.0, -55.0, 0.0])}
PROTO_BROWS = {f"ibug{18 + k}": np.array([x, 24.0, 0.0]) for k, x in enumerate((-50, -40, -30, -20, -10, 10, 20, 30, 40, 50))}


def test_brows_found_at_the_upper_margin():
    V, F, uv, tex = _forehead(brow_top=17.0)
    found = brows.brow_points(V, F, uv, tex, LM, PROTO_BROWS)
    pts = {n: p for n, p in found.items() if n.startswith("ibug")}
    assert len(pts) == 10
    assert all(abs(p[1] - 17.0) < 0.8 for p in pts.values())


def test_no_brows_on_a_plain_or_faint_forehead():
    for V, F, uv, tex in (_forehead(None), _forehead(17.0, contrast=0.05)):
        found = brows.brow_points(V, F, uv, tex, LM, PROTO_BROWS)
        assert not [n for n in found if n.startswith("ibug")]


def test_a_brow_beyond_reach_is_not_taken():
    # a dark edge 20 mm below the prototype's brows (an eyelid's, say) is out of the search's reach
    V, F, uv, tex = _forehead(brow_top=4.0)
    found = brows.brow_points(V, F, uv, tex, LM, PROTO_BROWS)
    assert not [n for n in found if n.startswith("ibug")]



def test_brows_the_colour_does_not_show_go_to_the_real_faces_height():
    """The prior: at BROW_PRIOR_MM above the eye-corner midpoint (scaled by the outer eye
    corners' distance / 90 mm), lateral to medial on either side, on the surface."""
    from adapt.fit.intersect import TargetIntersector

    V, F, uv, tex = _forehead(None)
    lm = {k: v * 1.1 for k, v in LM.items()}  # a head 10 % larger than the 90 mm reference
    got = brows.prior_points(lm, PROTO_BROWS, TargetIntersector(V, F, uv))
    assert set(got) == set(PROTO_BROWS)
    h = {**dict(zip(brows.BROW_POINTS[:5], brows.BROW_PRIOR_MM)), **dict(zip(brows.BROW_POINTS[5:], brows.BROW_PRIOR_MM[::-1]))}
    for n, p in got.items():
        assert p[1] == pytest.approx(1.1 * h[n], abs=1e-6) and p[0] == pytest.approx(PROTO_BROWS[n][0])
        assert abs(p[2]) < 1e-6  # on the surface
    assert h["ibug20"] == h["ibug25"] == max(brows.BROW_PRIOR_MM)  # the peaks mirror
    # without the eyes there is no reference: nothing
    assert brows.prior_points({"upper_lip_top": LM["upper_lip_top"]}, PROTO_BROWS, TargetIntersector(V, F, uv)) == {}
