"""2D -> 3D lifting: the paper's cylindrical method (eqs 1-2) and the texture lookup agree."""

from types import SimpleNamespace

import numpy as np
import pytest

from headfit.errors import HeadfitError
from landmarks.io import Landmarks
from landmarks.lift import Lifter, estimate_cylinder, lift_landmarks, mark_from_render
from landmarks.names import PAPER_SIX

W, H = 400, 500
X0, X1, Y0, Y1 = -70.0, 70.0, -90.0, 90.0


def height(x, y):
    """A face-like height field (mm): an ellipsoid with a nose bump."""
    e = 95 * np.sqrt(np.clip(1 - (x / 85) ** 2 - (y / 115) ** 2, 0.05, None))
    return e + 18 * np.exp(-((x / 9) ** 2 + ((y + 5) / 20) ** 2))


def pixel_to_xy(p):
    p = np.asarray(p, float)
    return X0 + p[..., 0] / W * (X1 - X0), Y0 + (1 - p[..., 1] / H) * (Y1 - Y0)


def synthetic_target(step=2.0, hole=None, fill=False, rotation=None, shift=(0, 0, 0)):
    """A registered TargetMesh-like object: orthographic uv, known 3D for every pixel."""
    xs = np.arange(X0, X1 + 1e-9, step)
    ys = np.arange(Y0, Y1 + 1e-9, step)
    gx, gy = np.meshgrid(xs, ys)
    v = np.column_stack([gx.ravel(), gy.ravel(), height(gx, gy).ravel()])
    nx = len(xs)
    i, j = np.meshgrid(np.arange(len(ys) - 1), np.arange(nx - 1), indexing="ij")
    a = (i * nx + j).ravel()
    # counter-clockwise seen from +z, so the normals point towards the scanner at +z
    f = np.concatenate([np.column_stack([a, a + 1, a + nx + 1]), np.column_stack([a, a + nx + 1, a + nx])])
    uv = np.column_stack([(v[:, 0] - X0) / (X1 - X0), (v[:, 1] - Y0) / (Y1 - Y0)])
    synthetic = np.zeros(len(v), bool)
    if hole is not None:
        cx, cy, r = hole
        inside = np.hypot(v[:, 0] - cx, v[:, 1] - cy) < r
        if fill:
            synthetic = inside
        else:
            f = f[~inside[f].any(axis=1)]
    if rotation is not None:
        v = v @ np.asarray(rotation).T + shift
    return SimpleNamespace(vertices=v, faces=f, uv=uv, texture=np.zeros((H, W, 3), np.float32),
                           synthetic=synthetic, units="mm")


def truth(p, rotation=None, shift=(0, 0, 0)):
    x, y = pixel_to_xy(p)
    P = np.array([x, y, height(x, y)])
    return P if rotation is None else np.asarray(rotation) @ P + shift


CLICKS = {"right_eye_outer": (140.3, 228.7), "right_eye_inner": (183.1, 230.2), "left_eye_inner": (217.77, 230.0),
          "left_eye_outer": (260.5, 229.1), "upper_lip_top": (200.2, 320.6), "hairline": (199.9, 95.25),
          "ibug34": (200.0, 290.4), "tip": (200.4, 265.3)}


def rot(yaw, pitch):
    a, b = np.radians(yaw), np.radians(pitch)
    ry = np.array([[np.cos(a), 0, np.sin(a)], [0, 1, 0], [-np.sin(a), 0, np.cos(a)]])
    rx = np.array([[1, 0, 0], [0, np.cos(b), -np.sin(b)], [0, np.sin(b), np.cos(b)]])
    return rx @ ry


@pytest.mark.parametrize("rotation", [None, rot(25, -10)])
def test_methods_agree_and_match_truth(rotation):
    shift = (0, 0, 0) if rotation is None else (12.0, -300.0, 850.0)
    tgt = synthetic_target(rotation=rotation, shift=shift)
    lm = Landmarks(points=CLICKS)
    cyl, w1 = lift_landmarks(tgt, lm, method="cylindrical")
    tex, w2 = lift_landmarks(tgt, lm, method="texture")
    assert w1 == [] and w2 == []
    for k in CLICKS:
        assert np.linalg.norm(cyl[k] - tex[k]) < 0.1, k
        # triangle linearisation error of a 2 mm grid on this surface is well under 0.25 mm
        assert np.linalg.norm(cyl[k] - truth(CLICKS[k], rotation, shift)) < 0.25, k


def test_cylinder_axis_estimate():
    c = estimate_cylinder(*(lambda t: (t.vertices, t.faces, t.uv))(synthetic_target()))
    # (the least-squares fit of xyz against uv tilts by the surface's asymmetry: < 0.1 degree)
    assert np.allclose(c.up, [0, 1, 0], atol=2e-3) and np.allclose(c.front, [0, 0, 1], atol=2e-3)
    assert np.allclose(c.right, [1, 0, 0], atol=2e-3)
    # the axis sits behind the face by the nominal head radius, centred horizontally
    assert abs(c.origin[0]) < 1e-6 and -20 < c.origin[2] < 20
    R = rot(40, 15)
    t = synthetic_target(rotation=R)
    c2 = estimate_cylinder(t.vertices, t.faces, t.uv)
    assert np.allclose(c2.up, R @ [0, 1, 0], atol=2e-3) and np.allclose(c2.front, R @ [0, 0, 1], atol=2e-3)


def test_cylindrical_image_shows_the_texture():
    lf = Lifter(synthetic_target())
    grid, pix, tri = lf.cylindrical_image(64)
    hit = tri >= 0
    assert hit.mean() > 0.5
    # the pixel seen at each cylindrical pixel maps back (texture lookup) to the same 3D point
    k = np.argwhere(hit)[::37]
    for r, c in k:
        P = lf.lift_texture("x", pix[r, c])
        s, h = lf.cyl.project(P[None])[0][0]
        # (the projected mesh has straight edges, the projected surface curved ones: a small
        # fraction of a cylindrical pixel)
        assert np.allclose([s, h], grid[r, c], atol=0.05 * lf.cyl_step)


def test_hole_snap_and_fail():
    # a 6 mm-radius hole under the right eye's outer corner (pixel 140.3, 228.7 -> x=-20.9, y=7.7)
    x, y = pixel_to_xy(np.array(CLICKS["right_eye_outer"]))
    tgt = synthetic_target(hole=(x + 4.5, y, 6.0))
    pts, warns = lift_landmarks(tgt, Landmarks(points=CLICKS), snap_mm=3.0)
    assert len(warns) == 1 and "right_eye_outer" in warns[0] and "hole" in warns[0]
    assert "snapped" in warns[0]
    # the snapped point is on the hole's rim, about 1.5-2 mm from the click's true position
    d = np.linalg.norm(pts["right_eye_outer"] - truth(CLICKS["right_eye_outer"]))
    assert 0.5 < d < 3.5
    tgt = synthetic_target(hole=(x, y, 10.0))
    with pytest.raises(HeadfitError) as e:
        lift_landmarks(tgt, Landmarks(points=CLICKS, path="scan/landmarks.json"), snap_mm=3.0)
    msg = str(e.value)
    assert msg.startswith("scan/landmarks.json: landmark right_eye_outer") and "hole" in msg and "\n" not in msg


def test_filled_hole_counts_as_hole():
    x, y = pixel_to_xy(np.array(CLICKS["upper_lip_top"]))
    tgt = synthetic_target(hole=(x, y, 1.5), fill=True)  # hole-fill vertices are not measurements
    _, warns = lift_landmarks(tgt, Landmarks(points=CLICKS), method="texture")
    assert any("upper_lip_top" in w and "snapped" in w for w in warns)


def test_errors_missing_outside_method():
    tgt = synthetic_target(step=5.0)
    pts = {k: v for k, v in CLICKS.items() if k != "upper_lip_top"}
    with pytest.raises(HeadfitError, match="required landmark upper_lip_top is missing"):
        lift_landmarks(tgt, Landmarks(points=pts, path="a.json"))
    # the hairline is not required: adaptation estimates it from the eyes and the lip
    pts = {k: v for k, v in CLICKS.items() if k != "hairline"}
    assert "hairline" not in lift_landmarks(tgt, Landmarks(points=pts, path="a.json"))[0]
    # an optional point outside the image is left out with a warning; a required one stops the run
    got, warns = lift_landmarks(tgt, Landmarks(points={**CLICKS, "hairline": (10, 600)}, path="a.json"))
    assert "hairline" not in got and any("hairline (outside the image)" in w for w in warns)
    with pytest.raises(HeadfitError, match=r"a.json: landmark upper_lip_top at \(10, 600\) is outside"):
        lift_landmarks(tgt, Landmarks(points={**CLICKS, "upper_lip_top": (10, 600)}, path="a.json"))
    with pytest.raises(HeadfitError, match="unknown lifting method"):
        lift_landmarks(tgt, Landmarks(points=CLICKS), method="ortho")
    # nothing required: any subset lifts
    out, _ = lift_landmarks(tgt, Landmarks(points={"tip": CLICKS["tip"]}), required=())
    assert set(out) == {"tip"}


def test_swapped_sides_warn():
    sw = dict(CLICKS)
    sw["right_eye_outer"], sw["left_eye_outer"] = CLICKS["left_eye_outer"], CLICKS["right_eye_outer"]
    _, warns = lift_landmarks(synthetic_target(step=5.0), Landmarks(points=sw), method="texture")
    assert any("swapped" in w for w in warns)


def test_mark_from_render_sphere():
    """A closed mesh rendered by the project's renderer: clicks lift to the visible front."""
    import trimesh

    from prototype.render import orbit_camera

    s = trimesh.creation.icosphere(5, radius=80.0)
    for view in ("front", "three_quarter"):
        cam = orbit_camera(s.vertices, view=view)
        size = (320, 320)
        # points on the visible hemisphere, projected with the same camera
        eye_dir = (cam.eye - cam.target) / np.linalg.norm(cam.eye - cam.target)
        want = {}
        for k, (dx, dy) in enumerate([(0, 0), (0.3, 0.2), (-0.4, -0.1), (0.1, -0.5)]):
            d = eye_dir + dx * np.cross([0, 1, 0], eye_dir) + dy * np.array([0, 1, 0])
            want[f"p{k}"] = 80.0 * d / np.linalg.norm(d)
        xy, _ = cam.project(np.array(list(want.values())), *size)
        clicks = {k: tuple(p) for k, p in zip(want, xy)}
        for method in ("cylindrical", "texture"):
            got, warns = mark_from_render(s.vertices, s.faces, clicks, cam, size, method=method)
            for k in want:
                # icosphere(5) chords deviate from the sphere by < 0.05 mm
                assert np.linalg.norm(got[k] - want[k]) < 0.1, (view, method, k)


def test_required_default_is_paper_six():
    tgt = synthetic_target(step=5.0)
    with pytest.raises(HeadfitError, match="missing"):
        lift_landmarks(tgt, Landmarks(points={"tip": CLICKS["tip"]}))
    assert len(PAPER_SIX) == 6


def test_simulated_scan_both_methods_agree_and_hit_truth(tmp_path):
    """A registered scan from the project's simulator: clicks at the exact 2D projections."""
    import json

    from adapt.scan.meshing import build_target
    from adapt.scan.folder import load_scan
    from adapt.scan.simulate import simulate_scan
    from adapt.testdata import face_mesh
    from landmarks.io import read_landmarks

    fm = face_mesh()
    d = simulate_scan(fm.vertices, fm.faces, tmp_path / "scan", uv=fm.uv, texture=fm.texture,
                      landmarks=fm.landmarks, seed=3, noise=0.0, click_jitter=0.0, pose=(15, -5, 3),
                      dropouts=False)
    target = build_target(load_scan(d))
    lm = read_landmarks(d)
    gt = json.loads((d / "gt.json").read_text())["points"]
    cyl, w1 = lift_landmarks(target, lm, method="cylindrical")
    tex, w2 = lift_landmarks(target, lm, method="texture")
    assert set(PAPER_SIX) <= set(cyl)
    for k in cyl:
        assert np.linalg.norm(cyl[k] - tex[k]) < 0.1, k
        # noise-free range: the scan's sampling (~1 mm grid) and the mesher's smoothing limit
        # the lifted point; the inner eye corners sit in a crease (measured 0.9 mm off)
        assert np.linalg.norm(cyl[k] - np.asarray(gt[k])) < 1.5, k


def test_mark_default_prototype_from_its_render():
    """Bring-your-own path on the real prototype: its own landmarks, clicked on a front view
    (projected with the rendering camera), lift back onto its skin."""
    prototype = pytest.importorskip("prototype")
    from prototype.render import orbit_camera

    try:
        proto = prototype.load_default()
    except Exception as e:  # noqa: BLE001 - prototype assets not built in this checkout
        pytest.skip(f"no default prototype: {e}")
    lms = proto.landmarks()
    names = [n for n in PAPER_SIX if n in lms]
    cam = orbit_camera(proto.vertices, view="front")
    size = (512, 512)
    xy, _ = cam.project(np.array([lms[n] for n in names]), *size)
    clicks = {n: tuple(p) for n, p in zip(names, xy)}
    got, _ = mark_from_render(proto.vertices, proto.faces, clicks, cam, size)
    for n in names:
        assert np.linalg.norm(got[n] - lms[n]) < 0.1, n
    # the paper's cylindrical method agrees (the eye corners sit where the lids overlap the
    # socket in the image: the mark shows in several places, the layer nearest the viewer wins)
    cyl, _ = mark_from_render(proto.vertices, proto.faces, clicks, cam, size, method="cylindrical")
    for n in names:
        assert np.linalg.norm(cyl[n] - lms[n]) < 0.1, n
    # an oblique view: both methods give the same visible point (the far inner eye corner is
    # hidden by the nose there, so both land on the nose: what the image shows)
    cam = orbit_camera(proto.vertices, view="three_quarter")
    xy, _ = cam.project(np.array([lms[n] for n in names]), *size)
    clicks = {n: tuple(p) for n, p in zip(names, xy)}
    tex, _ = mark_from_render(proto.vertices, proto.faces, clicks, cam, size)
    cyl, _ = mark_from_render(proto.vertices, proto.faces, clicks, cam, size, method="cylindrical")
    for n in names:
        assert np.linalg.norm(cyl[n] - tex[n]) < 0.1, n


def _two_sheets(z_left, z_right, gap=(0.0, 1.0)):
    """Two flat sheets side by side in the image with a gap between them (mm; uv orthographic)."""
    def sheet(x0, x1, z):
        xs, ys = np.linspace(x0, x1, 6), np.linspace(-20, 20, 21)
        gx, gy = np.meshgrid(xs, ys)
        v = np.column_stack([gx.ravel(), gy.ravel(), np.full(gx.size, z)])
        i, j = np.meshgrid(np.arange(len(ys) - 1), np.arange(len(xs) - 1), indexing="ij")
        a = (i * len(xs) + j).ravel()
        nx = len(xs)
        return v, np.concatenate([np.column_stack([a, a + 1, a + nx + 1]), np.column_stack([a, a + nx + 1, a + nx])])
    v1, f1 = sheet(-20, gap[0], z_left)
    v2, f2 = sheet(gap[1], 20, z_right)
    v = np.vstack([v1, v2])
    f = np.vstack([f1, f2 + len(v1)])
    uv = np.column_stack([(v[:, 0] + 20) / 40, (v[:, 1] + 20) / 40])  # 1 px = 0.1 mm at 400 px
    return SimpleNamespace(vertices=v, faces=f, uv=uv, texture=np.zeros((400, 400, 3), np.float32), units="mm")


def test_snap_refused_at_a_depth_edge():
    """A click in the gap at a silhouette (face in front, something 60 mm behind) is refused;
    the same gap between two surfaces at about the same depth snaps with a warning."""
    click = {"p": (205.0, 200.0)}  # x = 0.5 mm: in the 1 mm gap, 0.5 mm from both sheets
    with pytest.raises(HeadfitError, match="depth edge"):
        lift_landmarks(_two_sheets(60.0, 0.0), Landmarks(points=click), required=("p",))
    # not required: left out with a warning naming it, the run goes on (issue 17)
    pts, warns = lift_landmarks(_two_sheets(60.0, 0.0), Landmarks(points=click), required=())
    assert pts == {} and len(warns) == 1 and "left out: p (" in warns[0] and "depth edge" in warns[0]
    pts, warns = lift_landmarks(_two_sheets(60.0, 59.0), Landmarks(points=click), required=())
    assert len(warns) == 1 and "snapped" in warns[0] and abs(pts["p"][2] - 59.5) <= 0.5
