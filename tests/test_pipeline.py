"""The adaptation pipeline: similarity recovery, simulated scans with holes, bad input."""

from dataclasses import dataclass, field

import numpy as np
import pytest

from adapt.fit import local
from adapt import testdata
from headfit.errors import HeadfitError
from adapt.fit.global_align import apply


def standin(nose=1.0):
    import trimesh

    fm = testdata.face_mesh(80, 50, nose=nose)
    m = trimesh.Trimesh(fm.vertices, fm.faces, process=False)
    lt = {}
    for k, p in fm.landmarks.items():
        cp, _, t = trimesh.proximity.closest_point(m, p[None])
        lt[k] = (int(t[0]), tuple(local.barycentric(cp, fm.vertices[fm.faces[t]])[0]))
    interior = np.zeros(len(fm.vertices), bool)
    from prototype.model import Prototype

    # a prototype-like head without rig or parts
    return Prototype("standin", fm.vertices, fm.faces, fm.uv, {"interior": interior}, lt, texture=fm.texture), fm


@dataclass
class Target:
    vertices: np.ndarray
    faces: np.ndarray
    uv: np.ndarray
    texture: np.ndarray
    units: str = "mm"
    synthetic: np.ndarray = None
    report: dict = field(default_factory=dict)


def rotation(rng):
    from scipy.spatial.transform import Rotation

    return Rotation.random(random_state=rng).as_matrix()


@pytest.fixture(scope="module")
def proto():
    return standin()[0]


@pytest.mark.parametrize("method", ["similarity", "rbf"])
@pytest.mark.parametrize("units", ["mm", "m"])
def test_similarity_copy_recovered(proto, method, units):
    """Adapting the prototype to a transformed copy of itself recovers the copy (1e-6 relative)."""
    from adapt.pipeline import adapt_target

    rng = np.random.default_rng(1)
    R = rotation(rng)
    s, t = 1.08, np.array([20.0, -400.0, -900.0])
    k = 1000.0 if units == "m" else 1.0
    V = (s * proto.vertices @ R.T + t) / k
    pts = {n: (s * R @ p + t) / k for n, p in proto.landmarks().items()}
    tgt = Target(V, proto.faces, proto.uv, proto.texture, units=units)
    head = adapt_target(tgt, pts, proto, method)
    back = apply(np.linalg.inv(head.scan_to_head), head.vertices)
    rel = np.abs(back - V).max() / np.ptp(V)
    assert rel < 1e-6, rel
    assert head.report["counts"]["flipped"] == 0
    for n, p in head.landmarks.items():
        np.testing.assert_allclose(apply(np.linalg.inv(head.scan_to_head), p[None])[0], pts[n], atol=1e-6 * np.ptp(V))
    # head frame: the prototype's frame at the subject's size
    np.testing.assert_allclose(head.vertices, s * proto.vertices, atol=1e-6 * np.ptp(head.vertices))


def _simulated(tmp_path, proto_fm, nose=1.25, pose=None, holes=True):
    from adapt.scan.simulate import simulate_scan

    _, fm2 = standin(nose)
    S = np.array([1.05, 0.97, 1.02])
    lm = {k: v * S for k, v in fm2.landmarks.items()}
    return simulate_scan(fm2.vertices * S, fm2.faces, tmp_path / "scan", uv=fm2.uv, texture=fm2.texture,
                         landmarks=lm, pose=pose or {"yaw": 5, "pitch": 3, "roll": 2}, seed=1, dropouts=holes)


@pytest.mark.parametrize("method", ["paper", "rbf"])
def test_simulated_scan_with_holes_no_flip_no_seam(tmp_path, proto, method):
    import trimesh

    from adapt.scan.meshing import build_target
    from adapt.pipeline import adapt_target, read_points
    from adapt.scan.folder import load_scan

    scan = load_scan(_simulated(tmp_path, proto))
    # punch an unfilled hole into the cheek of F*
    tg = build_target(scan, fill_holes=False)
    pts, _ = read_points(scan, tg)
    c = pts["right_eye_outer"] + (pts["upper_lip_top"] - pts["right_eye_outer"]) * 0.5
    d = np.linalg.norm(tg.vertices[tg.faces].mean(1) - c, axis=1)
    tg.faces = tg.faces[d > 8.0]
    head = adapt_target(tg, pts, proto, method)
    cnt = head.report["counts"]
    assert cnt["flipped"] == 0
    assert cnt["fitted"] > 500 and cnt["blended"] > 0
    assert head.report["landmark_residual_mean_mm"] < 3.0
    # no seam: the local displacement from the aligned prototype is smooth across every edge
    from adapt.fit.global_align import align

    al = align(proto.landmarks(), pts, proto.vertices, method=method)
    aligned = apply(al.frame_to_head, al.prototype_in_frame(proto.vertices))
    D = head.vertices - aligned
    e = trimesh.Trimesh(proto.vertices, proto.faces, process=False).edges_unique
    jump = np.linalg.norm(D[e[:, 0]] - D[e[:, 1]], axis=1)
    f = head.fitted
    border = f[e[:, 0]] != f[e[:, 1]]
    inside = f[e[:, 0]] & f[e[:, 1]]
    # a step at the border of coverage would make the displacement change there larger than
    # anywhere the scan itself is followed
    assert border.sum() > 20
    assert jump[border].max() <= jump[inside].max(), (jump[border].max(), jump[inside].max())
    el = np.median(np.linalg.norm(aligned[e[:, 0]] - aligned[e[:, 1]], axis=1))
    assert np.percentile(jump[border], 95) < 0.4 * el
    # texture: eq-20 coordinates for fitted vertices, a baked atlas of the prototype's layout
    assert np.isfinite(head.scan_uv[f]).all() and np.isnan(head.scan_uv[~f]).all()
    assert head.texture.shape[2] == 3 and np.isfinite(head.texture).all()


def test_metres_given_as_mm(proto):
    from adapt.pipeline import adapt_target

    pts = {n: p / 1000.0 for n, p in proto.landmarks().items()}
    tgt = Target(proto.vertices / 1000.0, proto.faces, proto.uv, proto.texture, units="mm")
    with pytest.raises(HeadfitError, match="'m'"):
        adapt_target(tgt, pts, proto)


def test_unknown_method(proto):
    from adapt.pipeline import adapt_target

    tgt = Target(proto.vertices, proto.faces, proto.uv, proto.texture)
    with pytest.raises(HeadfitError, match="unknown method"):
        adapt_target(tgt, proto.landmarks(), proto, "magic")


def test_paper_needs_six(proto):
    from adapt.pipeline import adapt_target

    tgt = Target(proto.vertices, proto.faces, proto.uv, proto.texture)
    pts = {k: v for k, v in proto.landmarks().items() if k != "hairline"}
    with pytest.raises(HeadfitError, match="hairline"):
        adapt_target(tgt, pts, proto, "paper")


# --------------------------------------------------------------------------- texture bake
def test_texel_map_locates_texels(proto):
    from adapt.export import texture

    H, W = 128, 256
    tri, bary, _ = texture.texel_map(proto.uv, proto.faces, (H, W))
    k = tri >= 0
    assert k.mean() > 0.5
    uv = np.einsum("ij,ijk->ik", bary[k], proto.uv[proto.faces[tri[k]]])
    ys, xs = np.nonzero(k)
    # the interpolated uv of a texel is its own centre (to within a pixel at triangle edges)
    assert np.abs(uv[:, 0] * W - (xs + 0.5)).max() < 1.0
    assert np.abs((1 - uv[:, 1]) * H - (ys + 0.5)).max() < 1.0


def test_bake_identity_and_seamless_fill(proto):
    from adapt.export import texture

    tex = proto.texture
    # identity: the scan texture is the prototype's own, through its own uv
    atlas, info = texture.bake(proto.uv, proto.faces, proto.uv, tex, tex, size=tex.shape[:2])
    tri, _, _ = texture.texel_map(proto.uv, proto.faces, tex.shape[:2])
    k = tri >= 0
    assert info["seen_fraction"] > 0.99
    assert np.median(np.abs(atlas[k] - tex[k])) < 0.02
    # half the head unseen, scan of one flat colour: the fill takes its tone, without a step
    scan_uv = proto.uv.copy()
    scan_uv[proto.vertices[:, 0] < 0] = np.nan
    flat = np.zeros((32, 32, 3), np.float32) + (0.6, 0.4, 0.3)
    atlas, info = texture.bake(proto.uv, proto.faces, scan_uv, flat, None, size=(256, 512))
    assert 0.3 < info["seen_fraction"] < 0.7
    np.testing.assert_allclose(info["skin_tone"], (0.6, 0.4, 0.3), atol=1e-3)
    np.testing.assert_allclose(atlas.reshape(-1, 3).mean(0), (0.6, 0.4, 0.3), atol=0.01)


def test_report_residuals_finite(tmp_path, proto):
    """Fit residual statistics are finite numbers (anchored vertices without a hit excluded)."""
    from adapt.scan.meshing import build_target
    from adapt.pipeline import adapt_target, read_points
    from adapt.scan.folder import load_scan

    scan = load_scan(_simulated(tmp_path, proto))
    tg = build_target(scan)
    pts, _ = read_points(scan, tg)
    head = adapt_target(tg, pts, proto, "rbf", texture=False)
    r = head.report
    assert all(np.isfinite(v) for v in r["fit_residual_mm"].values())
    assert all(np.isfinite(v) for v in r["landmark_residuals_mm"].values())
    assert np.isfinite(head.scan_uv[head.fitted]).all()


def test_bake_ramps_across_the_border_with_inpainted_band(proto):
    """The blend from scan to prototype skin is centred on the border of what the scan saw: just
    outside it the (inpainted) scan colour still dominates, far outside only the base is left."""
    import cv2

    from adapt.export import texture

    size = (256, 512)
    scan_uv = proto.uv.copy()
    scan_uv[proto.vertices[:, 0] < 0] = np.nan
    flat = np.zeros((32, 32, 3), np.float32) + (0.6, 0.4, 0.3)
    checker = (np.indices((64, 128)).sum(0) // 8 % 2).astype(np.float32)[..., None] * [0.5, 0.3, 0.6] + 0.2
    checker = checker.astype(np.float32)
    atlas, _ = texture.bake(proto.uv, proto.faces, scan_uv, flat, checker, size=size, feather=24)
    tri, bary, _ = texture.texel_map(proto.uv, proto.faces, size)
    ok_v = np.isfinite(scan_uv).all(1)
    seen = (tri >= 0) & ok_v[proto.faces[np.maximum(tri, 0)]].all(-1)
    d_out = cv2.distanceTransform((~seen).astype(np.uint8), cv2.DIST_L2, 3)
    d_in = cv2.distanceTransform(seen.astype(np.uint8), cv2.DIST_L2, 3)
    covered = tri >= 0
    err = np.abs(atlas - np.array([0.6, 0.4, 0.3], np.float32)).sum(-1)
    assert err[seen & (d_in > 14)].max() < 1e-3  # well inside: the scan
    near_out = covered & ~seen & (d_out >= 1) & (d_out <= 5)
    far_out = covered & ~seen & (d_out > 16)
    assert near_out.sum() > 50 and far_out.sum() > 50
    # just outside the border the scan colour is continued (much closer than the base there)
    assert err[near_out].mean() < 0.75 * err[far_out].mean()


def test_relief_points_without_an_eye_corner(tmp_path, proto):
    """An eye corner that was not clicked: the aligned prototype's stands in as the relief
    rules' reference, so the scan's relief points are still found (they were all dropped)."""
    from adapt.scan.meshing import build_target
    from adapt.pipeline import adapt_target, read_points
    from adapt.scan.folder import load_scan

    scan = load_scan(_simulated(tmp_path, proto))
    tg = build_target(scan)
    pts, _ = read_points(scan, tg)
    six = {n: p for n, p in pts.items() if not n.startswith("ibug")}
    full = adapt_target(tg, six, proto, "rbf", texture=False).report["alignment"]["profile_points"]
    five = {n: p for n, p in six.items() if n != "left_eye_inner"}
    got = adapt_target(tg, five, proto, "rbf", texture=False).report["alignment"]["profile_points"]
    assert full and set(got) == set(full), (full, got)


def test_a_receding_hairline_click_leaves_the_scale_to_the_eyes_and_lip(tmp_path):
    """A hairline clicked high on the scalp (receding, or a bald head) used to rescale the head;
    now the facial-thirds estimate stands in for it, with a warning that says so."""
    import json

    from adapt.demo import make_demo_scan
    from adapt.pipeline import adapt_scan

    scan = make_demo_scan(tmp_path / "scan")
    base = adapt_scan(scan, tmp_path / "out0", preview=False)
    lm_file = scan / "landmarks.json"
    lm = json.loads(lm_file.read_text())
    x, y = lm["points"]["hairline"]
    for up_px in (14.0, 28.0):  # ~1 and ~2 cm higher up the head (the old rule rescaled by 6% at 14)
        lm["points"]["hairline"] = [x, y - up_px]
        lm_file.write_text(json.dumps(lm))
        moved = adapt_scan(scan, tmp_path / f"out{up_px:.0f}", preview=False)
        ratio = moved["alignment"]["scale"] / base["alignment"]["scale"]
        assert abs(ratio - 1) <= 0.03, (up_px, ratio)
    h = moved["alignment"]["hairline"]
    assert h["used"] == "estimate" and base["alignment"]["hairline"]["used"] == "clicked"
    assert moved["alignment"]["scale"] == pytest.approx(base["alignment"]["scale"], rel=0.01)
    assert any("facial-thirds estimate" in w for w in moved["warnings"])
    assert not any("facial-thirds" in w for w in base["warnings"])


def test_colourless_texels_are_not_baked_as_skin(tmp_path, proto):
    """A depth camera's black, unregistered colour pixels (TargetMesh.texture_valid False) are
    unseen for the bake: they neither darken the skin tone nor paint the head."""
    from adapt.pipeline import adapt_target, read_points
    from adapt.scan.folder import load_scan
    from adapt.scan.meshing import build_target

    scan = load_scan(_simulated(tmp_path, proto))
    tones = {}
    for masked in (False, True):
        tg = build_target(scan)
        pts, _ = read_points(scan, tg)
        tg.texture = tg.texture.copy()
        H, W = tg.texture.shape[:2]
        tg.texture[:, : W // 2] = 0.0  # the image's left half lost
        if masked:
            tg.texture_valid = np.ones((H, W), bool)
            tg.texture_valid[:, : W // 2] = False
        tones[masked] = np.array(adapt_target(tg, pts, proto, "rbf").report["texture"]["skin_tone"])
    # black pixels never set the tone (texture.skin_pixels), masked or not; that the mask keeps
    # them out of the atlas is tests/test_texture.py's
    assert tones[True].mean() > 0.35 and np.abs(tones[True] - tones[False]).max() < 0.05, tones
