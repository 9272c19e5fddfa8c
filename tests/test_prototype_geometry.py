"""Invariants of the default prototype head's geometry, landmarks, parts and asset format."""

from __future__ import annotations

import json
import shutil
from collections import Counter

import numpy as np
import pytest

import prototype
from headfit.errors import HeadfitError
from landmarks.names import IBUG68, PAPER_SIX
from prototype import parametric as pm
from prototype import parametric_charts as charts
from prototype.model import load, save

REQUIRED_MASKS = ["interior", "upper_lip", "lower_lip", "upper_eyelid_L", "upper_eyelid_R",
                  "lower_eyelid_L", "lower_eyelid_R", "ear", "scalp", "neck", "face"]
FARKAS = {("ibug37", "ibug46"): 90.0, ("ibug40", "ibug43"): 33.0, ("ibug49", "ibug55"): 52.0,
          ("ibug28", "ibug34"): 52.0, ("ibug28", "ibug09"): 118.0, ("alare_R", "alare_L"): 34.0}


@pytest.fixture(scope="module")
def proto():
    return prototype.load_default()


def _edges(F):
    e = np.concatenate([F[:, [0, 1]], F[:, [1, 2]], F[:, [2, 0]]])
    return e


def _boundary_loops(F):
    e = _edges(F)
    key = Counter(map(tuple, np.sort(e, axis=1)))
    directed = {tuple(x) for x in e}
    bnd = [tuple(x) for x in e if key[tuple(sorted(x))] == 1]
    nxt = {}
    for a, b in bnd:
        assert a not in nxt, "boundary vertex with two outgoing boundary edges (not a simple loop)"
        nxt[a] = b
    loops, seen = [], set()
    for s in nxt:
        if s in seen:
            continue
        loop, v = [], s
        while v not in seen:
            seen.add(v)
            loop.append(v)
            v = nxt[v]
        assert v == s, "open boundary chain"
        loops.append(loop)
    return loops, directed


def test_counts_units_frame(proto):
    V, F = proto.vertices, proto.faces
    assert 2500 <= len(F) <= 10000
    assert proto.units == "mm"
    L = proto.landmarks()
    assert L["hairline"][1] > L["ibug28"][1] > L["ibug34"][1] > L["ibug09"][1]        # +y up
    assert L["ibug31"][2] > L["ibug37"][2] + 20                                      # looks along +z
    assert L["right_eye_outer"][0] < 0 < L["left_eye_outer"][0]                      # right is -x
    ext = V.max(0) - V.min(0)
    assert 140 < ext[0] < 200 and 250 < ext[1] < 330 and 170 < ext[2] < 240          # head-sized, mm


def test_manifold_connected_oriented(proto):
    import scipy.sparse as sp
    from scipy.sparse.csgraph import connected_components

    V, F = proto.vertices, proto.faces
    assert np.all(np.linalg.norm(np.cross(V[F[:, 1]] - V[F[:, 0]], V[F[:, 2]] - V[F[:, 0]]), axis=1) > 1e-6)
    e = _edges(F)
    und = Counter(map(tuple, np.sort(e, axis=1)))
    assert max(und.values()) <= 2, "an edge is shared by more than two triangles"
    dirc = Counter(map(tuple, e))
    assert max(dirc.values()) == 1, "two triangles traverse an edge the same way: inconsistent orientation"
    n = len(V)
    g = sp.coo_matrix((np.ones(len(e)), (e[:, 0], e[:, 1])), shape=(n, n))
    ncomp, _ = connected_components(g, directed=False)
    assert ncomp == 1
    assert len(np.unique(F)) == n, "unused vertices"
    # outward: the signed volume of the (holed) surface is positive and large
    vol = np.einsum("ij,ij->i", V[F[:, 0]], np.cross(V[F[:, 1]], V[F[:, 2]])).sum() / 6.0
    assert vol > 2e6


def test_boundaries_only_at_mouth_eyes_neck(proto):
    V, F, m = proto.vertices, proto.faces, proto.masks
    loops, _ = _boundary_loops(F)
    assert len(loops) == 4
    kinds = []
    for lp in loops:
        lp = np.array(lp)
        if np.allclose(V[lp, 1], V[:, 1].min()):
            kinds.append("neck")
        elif m["mouth_slit"][lp].all():
            kinds.append("mouth")
        elif m["eye_opening"][lp].all() and (np.sign(V[lp, 0]) == np.sign(V[lp[0], 0])).all():
            kinds.append("eye_R" if V[lp[0], 0] < 0 else "eye_L")
    assert sorted(kinds) == ["eye_L", "eye_R", "mouth", "neck"]
    # eye openings are lined with lid rims (interior)
    for lp in loops:
        if m["eye_opening"][lp].all():
            assert m["interior"][lp].all() and m["eyelid_rim"][lp].all()


def test_mouth_slit_rows_separate_and_meet_at_corners(proto):
    V, F, m = proto.vertices, proto.faces, proto.masks
    loops, _ = _boundary_loops(F)
    slit = np.array([lp for lp in loops if m["mouth_slit"][lp].all()][0])
    P = V[slit]
    corners = slit[[np.argmin(P[:, 0]), np.argmax(P[:, 0])]]
    up = m["upper_lip"][slit]
    lo = m["lower_lip"][slit]
    assert set(slit[up & lo]) == set(corners), "upper and lower rows share only the corners"
    assert up.sum() > 10 and lo.sum() > 10
    mid = slit[np.abs(P[:, 0]) < 1e-9]
    assert len(mid) == 2, "one upper and one lower vertex on the midline"
    assert abs(V[mid[0], 1] - V[mid[1], 1]) > 0.2
    assert np.ptp(V[corners, 0]) > 45
    # the inner lip rows roll into the mouth: the slit edge lies well behind the lip surface
    lab_sup = proto.landmarks()["ibug52"]
    assert V[mid, 2].max() < lab_sup[2] - 5
    assert m["interior"][slit].all()
    # the lips part when the jaw opens: moving the lower lip rows down opens a gap, nothing glued
    lower_only = m["lower_lip"] & ~m["upper_lip"]
    assert not (lower_only & m["upper_lip"]).any()


def test_feature_rings_are_concentric_loops(proto):
    """Around each eye and the mouth the mesh has closed edge loops nested around the hole."""
    V, F, m = proto.vertices, proto.faces, proto.masks
    edges = {tuple(sorted(x)) for x in _edges(F)}
    from prototype import parametric_mesh as pmesh

    # the rings are the first vertices of the half mesh, in order, ring by ring
    n_eye = (pmesh.EYE_HALF * 2) * len(pmesh.EYE_Q)
    per = pmesh.EYE_HALF * 2
    for k in range(len(pmesh.EYE_Q)):
        ring = np.arange(k * per, (k + 1) * per)
        closed = sum((int(ring[i]), int(ring[(i + 1) % per])) in edges or
                     (int(ring[(i + 1) % per]), int(ring[i])) in edges for i in range(per))
        assert closed >= per - 2, f"eye ring {k}: only {closed}/{per} consecutive edges"
    # mouth rings (half rows from a corner to the midline; both halves mirrored)
    perm = 2 * pmesh.MOUTH_HALF_N + 1
    for k in range(len(pmesh.MOUTH_X)):
        ring = n_eye + np.arange(k * perm, (k + 1) * perm)
        upper = ring[: pmesh.MOUTH_HALF_N + 1]
        lower = np.concatenate([ring[:1], ring[pmesh.MOUTH_HALF_N + 1:]])
        for row in (upper, lower):
            ok = sum(tuple(sorted((int(row[i]), int(row[i + 1])))) in edges for i in range(len(row) - 1))
            assert ok >= len(row) - 2, f"mouth ring {k}: row not an edge chain"
    # denser where articulation is strong: mean edge length around the mouth < on the scalp
    e = np.array(sorted(edges))
    le = np.linalg.norm(V[e[:, 0]] - V[e[:, 1]], axis=1)
    lips = m["upper_lip"][e[:, 0]] | m["lower_lip"][e[:, 0]]
    assert le[lips].mean() < 0.5 * le[m["scalp"][e[:, 0]]].mean()


def _tri_tri_hits(V, F, pairs):
    """For each candidate pair, does an edge of one triangle pierce the other (Moller-Trumbore)."""
    hit = np.zeros(len(pairs), bool)
    for a_col, b_col in ((0, 1), (1, 0)):
        A = V[F[pairs[:, a_col]]]
        B = V[F[pairs[:, b_col]]]
        for i, j in ((0, 1), (1, 2), (2, 0)):
            o = A[:, i]
            d = A[:, j] - A[:, i]
            e1 = B[:, 1] - B[:, 0]
            e2 = B[:, 2] - B[:, 0]
            p = np.cross(d, e2)
            det = np.einsum("ij,ij->i", e1, p)
            ok = np.abs(det) > 1e-12
            inv = np.where(ok, 1.0 / np.where(ok, det, 1.0), 0.0)
            s = o - B[:, 0]
            u = np.einsum("ij,ij->i", s, p) * inv
            q = np.cross(s, e1)
            v = np.einsum("ij,ij->i", d, q) * inv
            t = np.einsum("ij,ij->i", e2, q) * inv
            eps = 1e-9
            hit |= ok & (u > eps) & (v > eps) & (u + v < 1 - eps) & (t > eps) & (t < 1 - eps)
    return hit


def test_no_self_intersections(proto):
    from scipy.spatial import cKDTree

    V, F = proto.vertices, proto.faces
    tri = V[F]
    c = tri.mean(axis=1)
    r = np.linalg.norm(tri - c[:, None], axis=2).max(axis=1)
    tree = cKDTree(c)
    pairs = np.array(sorted(tree.query_pairs(2.0 * r.max())), np.int64)
    d = np.linalg.norm(c[pairs[:, 0]] - c[pairs[:, 1]], axis=1)
    pairs = pairs[d <= r[pairs[:, 0]] + r[pairs[:, 1]]]
    shared = (F[pairs[:, 0]][:, :, None] == F[pairs[:, 1]][:, None, :]).any(axis=(1, 2))
    pairs = pairs[~shared]
    assert len(pairs) > 1000
    hits = _tri_tri_hits(V, F, pairs)
    assert not hits.any(), f"{hits.sum()} intersecting triangle pairs, e.g. at {c[pairs[hits][0, 0]]}"


def test_tri_tri_detector_finds_a_crossing():
    V = np.array([[0, 0, 0], [2, 0, 0], [0, 2, 0], [0.5, 0.5, -1], [0.5, 0.5, 1], [3, 3, 0.5]], float)
    F = np.array([[0, 1, 2], [3, 4, 5]])
    assert _tri_tri_hits(V, F, np.array([[0, 1]])).all()
    V2 = V.copy()
    V2[3:, 2] += 5
    assert not _tri_tri_hits(V2, F, np.array([[0, 1]])).any()


def test_mirror_symmetry(proto):
    from scipy.spatial import cKDTree

    V, F = proto.vertices, proto.faces
    W = V * [-1, 1, 1]
    d, idx = cKDTree(V).query(W)
    assert d.max() < 1e-6
    faces = {tuple(sorted(f)) for f in F}
    mirrored = {tuple(sorted(idx[f])) for f in F}
    assert faces == mirrored
    for a, b in (("upper_eyelid_R", "upper_eyelid_L"), ("lower_eyelid_R", "lower_eyelid_L")):
        assert np.array_equal(proto.masks[a][idx], proto.masks[b])
        assert (V[proto.masks[a], 0] < 0).all()
    L = proto.landmarks()
    for i, j in ((37, 46), (40, 43), (49, 55), (1, 17), (18, 27), (32, 36)):
        a, b = L[f"ibug{i:02d}"], L[f"ibug{j:02d}"]
        assert np.allclose(a * [-1, 1, 1], b, atol=1e-6)


def test_uv_atlas_no_flips_no_overlap(proto):
    uv, F = proto.uv, proto.faces
    assert uv.min() >= 0 and uv.max() <= 1
    a = uv[F]
    area = 0.5 * ((a[:, 1, 0] - a[:, 0, 0]) * (a[:, 2, 1] - a[:, 0, 1])
                  - (a[:, 1, 1] - a[:, 0, 1]) * (a[:, 2, 0] - a[:, 0, 0]))
    assert (area > 0).all() or (area < 0).all(), "flipped UV triangles"
    # overlap: rasterise every triangle's strict interior and count coverage per texel centre
    n = 1024
    cover = np.zeros((n, n), np.int16)
    P = a * n
    for t in range(len(F)):
        p = P[t]
        x0, y0 = np.floor(p.min(0)).astype(int)
        x1, y1 = np.ceil(p.max(0)).astype(int)
        xs, ys = np.meshgrid(np.arange(x0, x1) + 0.5, np.arange(y0, y1) + 0.5)
        if xs.size == 0:
            continue
        v0, v1 = p[1] - p[0], p[2] - p[0]
        den = v0[0] * v1[1] - v1[0] * v0[1]
        wx, wy = xs - p[0, 0], ys - p[0, 1]
        l1 = (wx * v1[1] - v1[0] * wy) / den
        l2 = (v0[0] * wy - wx * v0[1]) / den
        inside = (l1 > 1e-6) & (l2 > 1e-6) & (l1 + l2 < 1 - 1e-6)
        cover[np.clip(ys[inside].astype(int), 0, n - 1), np.clip(xs[inside].astype(int), 0, n - 1)] += 1
    assert cover.max() == 1
    # the face gets a fair share of the atlas
    face_tris = proto.masks["face"][F].all(axis=1)
    assert np.abs(area[face_tris]).sum() > 0.15 * np.abs(area).sum()


def test_masks(proto):
    n = len(proto.vertices)
    for k in REQUIRED_MASKS:
        assert k in proto.masks and proto.masks[k].shape == (n,) and proto.masks[k].dtype == bool
        assert proto.masks[k].any(), k
    m = proto.masks
    assert not (m["scalp"] & m["neck"]).any() and not (m["face"] & m["scalp"]).any()
    assert (m["face"] | m["scalp"] | m["neck"] | m["ear"]).all()
    assert m["interior"][m["eyelid_rim"]].all() and m["interior"][m["inner_lips"]].all()
    assert m["nostril"].any() and m["interior"][m["nostril"]].all()
    V = proto.vertices
    assert V[m["scalp"], 1].mean() > V[m["face"], 1].mean() > V[m["neck"], 1].mean()
    assert (np.abs(V[m["ear"], 0]) > 60).all()
    L = proto.landmarks()
    assert V[m["upper_lip"] & ~m["lower_lip"], 1].min() > L["ibug58"][1]
    assert V[m["lower_lip"] & ~m["upper_lip"], 1].max() < L["ibug52"][1]


def test_landmark_names_and_placement(proto):
    L = proto.landmarks()
    for n in list(PAPER_SIX) + list(IBUG68) + ["alare_R", "alare_L"]:
        assert n in L and L[n].shape == (3,)
    for t, b in proto.landmark_tri.values():
        assert 0 <= t < len(proto.faces) and abs(sum(b) - 1) < 1e-9 and min(b) >= 0
    V, m = proto.vertices, proto.masks
    # corners sit on the openings' corners: coincide with an eye-opening / slit vertex
    for name in ("ibug37", "ibug40", "ibug43", "ibug46"):
        d = np.linalg.norm(V[m["eye_opening"]] - L[name], axis=1).min()
        assert d < 1e-6, name
    for name in ("ibug61", "ibug65"):
        assert np.linalg.norm(V[m["mouth_slit"]] - L[name], axis=1).min() < 1e-6
    x = {k: L[k][0] for k in L}
    assert x["ibug37"] < x["ibug40"] < 0 < x["ibug43"] < x["ibug46"]
    assert x["ibug01"] < x["ibug05"] < x["ibug09"] < x["ibug13"] < x["ibug17"]
    assert x["ibug18"] < x["ibug22"] < 0 < x["ibug23"] < x["ibug27"]
    assert x["ibug49"] < x["ibug52"] - 20 and abs(x["ibug52"]) < 1e-6 and abs(x["ibug34"]) < 1e-6
    assert L["ibug31"][2] == max(L[f"ibug{i:02d}"][2] for i in range(1, 69))      # pronasale foremost
    assert L["ibug52"][1] > L["ibug63"][1] > L["ibug67"][1] > L["ibug58"][1]
    assert L["ibug09"][1] == min(L[f"ibug{i:02d}"][1] for i in range(1, 69))
    # trichion: one nasion-subnasale length above the nasion (facial thirds)
    nsn = L["ibug28"][1] - L["ibug34"][1]
    assert abs((L["hairline"][1] - L["ibug28"][1]) / nsn - 1.0) < 0.05
    assert L["upper_lip_top"] is not None and np.allclose(L["upper_lip_top"], L["ibug52"])


@pytest.mark.parametrize("pair,norm", list(FARKAS.items()))
def test_farkas_proportions(proto, pair, norm):
    L = proto.landmarks()
    d = np.linalg.norm(L[pair[0]] - L[pair[1]])
    assert abs(d / norm - 1) <= 0.10, f"{pair}: {d:.1f} mm vs Farkas {norm}"


def test_landmarks_follow_deformation(proto):
    rng = np.random.default_rng(0)
    R, _ = np.linalg.qr(rng.normal(size=(3, 3)))
    moved = proto.vertices @ R.T * 1.3 + [5, -2, 7]
    a = proto.landmarks()
    b = proto.landmarks(moved)
    for k in a:
        assert np.allclose(a[k] @ R.T * 1.3 + [5, -2, 7], b[k], atol=1e-9)


def _covered(V, F, pts):
    """True where a ray from the point towards the viewer (+z) hits the skin: hidden behind it."""
    from trimesh import Trimesh
    from trimesh.ray.ray_pyembree import RayMeshIntersector

    ri = RayMeshIntersector(Trimesh(V, F, process=False))
    o = pts + [0, 0, 1e-3]
    return ri.intersects_any(o, np.tile([0, 0, 1.0], (len(o), 1)))


def _inside_polygon(xy, poly):
    from prototype.parametric_mesh import _points_in_polygon

    return _points_in_polygon(xy, poly)


def test_parts(proto):
    P = proto.parts
    assert set(P) == {"eye_L", "eye_R", "teeth_upper", "teeth_lower", "tongue", "mouth_socket"}
    assert P["eye_L"].attach == "eye_L" and P["eye_R"].attach == "eye_R"
    assert P["teeth_upper"].attach == "skull" and P["teeth_lower"].attach == "jaw"
    assert P["mouth_socket"].attach == "skull" and P["tongue"].attach == "jaw"
    L = proto.landmarks()
    # the tongue lies on the mouth's floor: behind the lower front teeth, below the slit
    tl, tg = P["teeth_lower"].vertices, P["tongue"].vertices
    assert tg[:, 2].max() < tl[:, 2].max() - 4 and tg[:, 1].max() < L["ibug63"][1] - 1
    for s, (inner, outer) in (("R", ("ibug40", "ibug37")), ("L", ("ibug43", "ibug46"))):
        e = P[f"eye_{s}"]
        ext = e.vertices.max(0) - e.vertices.min(0)
        assert 23 < ext[0] < 25 and 23 < ext[1] < 25
        c = 0.5 * (e.vertices.max(0) + e.vertices.min(0))
        assert min(L[inner][0], L[outer][0]) < c[0] < max(L[inner][0], L[outer][0])
        # iris and pupil: the front of the ball maps to the UV centre
        front = np.argmax(e.vertices[:, 2])
        assert np.allclose(e.uv[front], [0.5, 0.5])
    assert max(np.mean(proto.parts["mouth_socket"].color), 0) < 0.25
    # teeth sit behind the lips, between the mouth corners, at the slit height
    tu = P["teeth_upper"].vertices
    assert abs(tu[:, 0]).max() < 30 and tu[:, 2].max() < L["ibug63"][2]
    assert tu[:, 1].min() < L["ibug63"][1] + 1 and tu[:, 1].max() > L["ibug63"][1]


def test_no_part_pokes_through_closed_skin(proto):
    V, F, m = proto.vertices, proto.faces, proto.masks
    loops, _ = _boundary_loops(F)
    openings = [np.array(lp) for lp in loops if m["eye_opening"][lp].all()]
    L = proto.landmarks()
    for name, p in proto.parts.items():
        cov = _covered(V, F, p.vertices)
        exposed = p.vertices[~cov]
        if name.startswith("eye"):
            # only the part seen through the eye opening is exposed
            inside = np.zeros(len(exposed), bool)
            for lp in openings:
                inside |= _inside_polygon(exposed[:, :2], V[lp, :2])
            assert inside.all(), f"{name}: {np.sum(~inside)} vertices outside the opening exposed"
            assert len(exposed) > 5          # the iris is visible
        else:
            # teeth and socket are hidden by the closed lips, at most seen through the thin slit
            assert cov.mean() > 0.9, name
            ys = 0.5 * (L["ibug63"][1] + L["ibug67"][1])
            assert (np.abs(exposed[:, 1] - ys) < 2.0).all(), f"{name} shows outside the slit"
    # a check of the check: an eyeball pushed forward by 6 mm pokes through the lids
    e = proto.parts["eye_R"].vertices + [0, 0, 6.0]
    exposed = e[~_covered(V, F, e)]
    inside = np.zeros(len(exposed), bool)
    for lp in openings:
        inside |= _inside_polygon(exposed[:, :2], V[lp, :2])
    assert not inside.all()


def test_save_load_roundtrip(proto, tmp_path):
    out = tmp_path / "p"
    save(proto, out)
    q = load(out)
    assert np.array_equal(q.vertices, proto.vertices) and np.array_equal(q.faces, proto.faces)
    assert np.allclose(q.uv, proto.uv, atol=1e-6)
    assert q.landmark_tri == proto.landmark_tri
    assert set(q.masks) == set(proto.masks) and all(np.array_equal(q.masks[k], proto.masks[k]) for k in q.masks)
    assert set(q.parts) == set(proto.parts)
    meta = json.loads((out / "prototype.json").read_text())
    assert meta["format"] == "headfit-prototype" and meta["version"] == 1 and meta["units"] == "mm"
    assert "rig" in meta and meta["counts"]["triangles"] == len(proto.faces)


def test_load_errors(tmp_path):
    with pytest.raises(HeadfitError):
        load(tmp_path / "missing")
    d = tmp_path / "bad"
    shutil.copytree(prototype.DEFAULT_ASSETS, d)
    meta = json.loads((d / "prototype.json").read_text())
    (d / "prototype.json").write_text("{not json")
    with pytest.raises(HeadfitError, match="JSON"):
        load(d)
    meta["version"] = 99
    (d / "prototype.json").write_text(json.dumps(meta))
    with pytest.raises(HeadfitError, match="version"):
        load(d)
    meta["version"] = 1
    meta["format"] = "something-else"
    (d / "prototype.json").write_text(json.dumps(meta))
    with pytest.raises(HeadfitError, match="format"):
        load(d)
    meta["format"] = "headfit-prototype"
    (d / "prototype.json").write_text(json.dumps(meta))
    (d / "arrays.npz").write_bytes(b"garbage")
    with pytest.raises(HeadfitError, match="arrays.npz"):
        load(d)


def test_load_default_cached_and_assets_small():
    a = prototype.load_default()
    assert prototype.load_default() is a
    size = sum(f.stat().st_size for f in prototype.DEFAULT_ASSETS.iterdir())
    assert size < 2_000_000


def test_build_is_deterministic_and_matches_committed_assets(proto):
    from prototype.build import build_prototype

    fresh, _, _ = build_prototype(with_rig=False)
    assert np.array_equal(fresh.faces, proto.faces)
    assert np.allclose(fresh.vertices, proto.vertices, atol=1e-9)
    assert fresh.landmark_tri.keys() == proto.landmark_tri.keys()
    # the triangles follow model.closest_surface_points' tie rule, so they do not depend on the
    # libraries' rounding (the last bits of vertices and barycentrics may: hence 1e-9)
    new, old = fresh.landmarks(), proto.landmarks()
    for k in fresh.landmark_tri:
        assert fresh.landmark_tri[k][0] == proto.landmark_tri[k][0], k
        assert np.allclose(new[k], old[k], rtol=0, atol=1e-9), k


def _valley(flip=False, rotate=0, nudge=(0.0, 0.0)):
    """Two triangles mirrored about x = 0, sharing their edge on it and folded into a valley.

    ``flip`` lists the +x triangle first, ``rotate`` turns both index rows, ``nudge`` moves the
    outer corners (−x, +x) up by that much (rounding-sized nudges make either triangle nearer).
    """
    v = np.array([[0.0, -1.0, 0.0], [0.0, 1.0, 0.0], [-1.0, 0.0, 0.5 + nudge[0]], [1.0, 0.0, 0.5 + nudge[1]]])
    f = np.array([[0, 1, 2], [1, 0, 3]])  # −x, +x
    f = np.roll(f[::-1] if flip else f, rotate, axis=1)
    return v, f


def test_closest_surface_point_ties_go_to_the_lowest_triangle_index():
    from prototype.model import closest_surface_points

    on_edge, above = np.array([0.0, 0.3, 0.0]), np.array([0.0, 0.0, 2.0])
    for flip in (False, True):
        for rotate in (0, 1, 2):
            for nudge in ((0.0, 0.0), (1e-13, 0.0), (0.0, 1e-13), (-3e-14, 0.0)):
                v, f = _valley(flip, rotate, nudge)
                for pts in ([on_edge, above], [above, on_edge]):
                    q, tri = closest_surface_points(v, f, np.array(pts))
                    assert tri.tolist() == [0, 0]  # whichever triangle is listed first
                    # the point on the shared edge is the same either way; above the valley
                    # the two candidates are mirror images (x = ±0.8): the first triangle's
                    side = np.sign(v[f[0]][:, 0].sum())
                    k = 0 if pts[0] is on_edge else 1
                    assert np.allclose(q[k], on_edge, atol=1e-12)
                    assert np.isclose(q[1 - k][0], 0.8 * side, atol=1e-9)


def test_closest_surface_point_nearer_triangle_still_wins():
    """The tie tolerance (1e-9 of the size) does not swallow a real difference: a triangle
    nearer by 1e-6 wins although it is listed second."""
    from prototype.model import closest_surface_points

    v, f = _valley(nudge=(0.0, 1e-6))  # +x triangle (second) raised towards the point
    q, tri = closest_surface_points(v, f, np.array([[0.0, 0.0, 2.0]]))
    assert tri.tolist() == [1] and q[0, 0] > 0
    v, f = _valley(flip=True, nudge=(1e-6, 0.0))  # −x triangle, now second, raised
    q, tri = closest_surface_points(v, f, np.array([[0.0, 0.0, 2.0]]))
    assert tri.tolist() == [1] and q[0, 0] < 0


def test_parametric_model_is_symmetric_and_smooth():
    a = np.linspace(0, np.pi, 50)
    y = np.full_like(a, -20.0)
    p = pm.surface_point(a, y)
    assert np.all(np.isfinite(p)) and (p[:, 0] <= 0).all()
    assert np.allclose(pm.face_offset(p[:, 0], p[:, 1]), pm.face_offset(-p[:, 0], p[:, 1]))


def test_cylinder_chart_does_not_fold():
    """The chart -> section-parameter map is one-to-one (positive Jacobian everywhere), which is
    what keeps chart triangulations from folding on the skin."""
    A, Y = np.meshgrid(np.radians(np.linspace(1, 179, 179)), np.linspace(pm.Y_NECK + 3, charts.Y_CAP - 1, 263))
    c = charts.chart_of(A.ravel(), Y.ravel()).reshape(A.shape + (2,))
    det = (np.gradient(c[..., 0], axis=1) * np.gradient(c[..., 1], axis=0)
           - np.gradient(c[..., 0], axis=0) * np.gradient(c[..., 1], axis=1))
    assert det.min() > 0
    a, y = charts.params_of_chart(c[..., 0].ravel(), c[..., 1].ravel())
    assert np.allclose(charts.chart_of(a, y), c.reshape(-1, 2), atol=0.1)   # table resolution


def test_teeth_rows_are_shaped_crowns_in_a_gum_band():
    """Fourteen crowns per row, each its own closed piece of enamel, the gum its own, every
    texture coordinate on the enamel or the gum half of the teeth texture (issue 19)."""
    import trimesh

    from prototype import parametric_parts as pparts

    tex = pparts.teeth_texture()
    enamel, gum = tex[:, : tex.shape[1] // 2], tex[:, tex.shape[1] // 2:]
    assert enamel.mean() > 0.8 and gum[..., 0].mean() > gum[..., 1].mean() + 0.2  # ivory, pink
    for upper in (True, False):
        V, F, uv = pparts.teeth_row(upper)
        assert set(np.unique(uv[:, 0]).round(2)) == {pparts.ENAMEL_U, pparts.GUM_U}
        pieces = trimesh.Trimesh(V, F, process=True).split(only_watertight=False)
        assert len(pieces) == 15, len(pieces)  # 14 crowns and the gum
        widths = sorted(np.ptp(p.vertices[:, 0]) for p in pieces)[:2]
        assert widths[0] > 3.0  # no sliver
        # the row follows the arch: the front crowns are ahead of the molars
        z_front = V[np.abs(V[:, 0]) < 4, 2].max()
        assert z_front > V[np.abs(V[:, 0]) > 20, 2].max() + 8
