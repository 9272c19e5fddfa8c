"""Depth cameras' captures (Kinect v2, RealSense, TrueDepth): 16-bit depth PNGs, mirrored frames,
colour-to-depth registration, quantisation-aware smoothing, masked colour (issue 17).

Every fixture is made here with numpy: a pinhole camera looking at an analytic sphere."""

from __future__ import annotations

import json

import cv2
import numpy as np
import pytest

from adapt.scan import rangeio
from adapt.scan.folder import find_scan_files, load_scan
from headfit.errors import HeadfitError

FX = 365.0  # Kinect v2's depth camera (about)
R_, C_ = 96, 112


def _pinhole(fx=FX, cx=C_ / 2 + 3.25, cy=R_ / 2 - 2.5):
    return {"type": "pinhole", "fx": fx, "fy": fx, "cx": cx, "cy": cy}


def _sphere_depth(proj=None, rows=R_, cols=C_, centre=(10.0, -5.0, 700.0), radius=90.0, background=1500.0):
    """Depth (mm along the optical axis) of a sphere in front of a wall, seen by ``proj``."""
    proj = proj or _pinhole()
    cc, rr = np.meshgrid(np.arange(cols) + 0.5, np.arange(rows) + 0.5)
    # rays in the computer-vision frame (x right, y down, z forward)
    d = np.stack([(cc - proj["cx"]) / proj["fx"], (rr - proj["cy"]) / proj["fy"], np.ones_like(cc)], -1)
    c = np.array([centre[0], -centre[1], centre[2]])
    b = d @ c
    a = (d * d).sum(-1)
    disc = b * b - a * (c @ c - radius * radius)
    t = np.where(disc > 0, (b - np.sqrt(np.maximum(disc, 0))) / a, np.inf)
    depth = np.minimum(t, background)  # t is the depth itself: the ray's z component is 1
    return depth, disc > 0


def _write(folder, depth_u16, colour, meta, depth_name="depth.png", colour_name="color.png"):
    folder.mkdir(parents=True, exist_ok=True)
    assert cv2.imwrite(str(folder / depth_name), np.asarray(depth_u16, np.uint16))
    assert cv2.imwrite(str(folder / colour_name), cv2.cvtColor((np.clip(colour, 0, 1) * 255).astype(np.uint8),
                                                                cv2.COLOR_RGB2BGR))
    if meta is not None:
        (folder / "scan.json").write_text(json.dumps({"range": depth_name, "reflectance": colour_name, **meta}))
    return folder


def _grey(rows=R_, cols=C_):
    return np.full((rows, cols, 3), 0.6)


def test_16bit_png_and_intrinsics_give_the_right_points(tmp_path):
    depth, _ = _sphere_depth()
    raw = np.round(depth).astype(np.uint16)
    raw[5:9, 7:12] = 0  # no return
    proj = _pinhole()
    d = _write(tmp_path / "s", raw, _grey(), {"projection": proj, "quantization_mm": 0})
    scan = load_scan(d)
    assert scan.units == "mm" and scan.points.shape == (R_, C_, 3)
    assert not scan.valid[5:9, 7:12].any() and scan.valid.sum() == (raw > 0).sum()
    for r, c in [(0, 0), (40, 60), (95, 111), (50, 20)]:
        z = float(raw[r, c])
        want = [(c + 0.5 - proj["cx"]) / FX * z, -(r + 0.5 - proj["cy"]) / FX * z, -z]
        np.testing.assert_allclose(scan.points[r, c], want, atol=1e-9)
    # depth_scale: metres per unit (here 0.1 mm units), and the scan stated in cm
    d2 = _write(tmp_path / "s2", raw, _grey(), {"projection": proj, "quantization_mm": 0, "depth_scale": 0.0001,
                                                 "units": "cm"})
    s2 = load_scan(d2)
    np.testing.assert_allclose(s2.points[40, 60], scan.points[40, 60] / 100.0, rtol=1e-12)


def test_depth_png_found_by_name_and_must_be_16bit(tmp_path):
    depth, _ = _sphere_depth()
    d = _write(tmp_path / "s", np.round(depth), _grey(), None, depth_name="depth_0001.png", colour_name="rgb.png")
    f = find_scan_files(d)
    assert f["range"].name == "depth_0001.png" and f["reflectance"].name == "rgb.png"
    with pytest.raises(HeadfitError, match="projection"):
        load_scan(d)
    cv2.imwrite(str(d / "depth_0001.png"), np.full((R_, C_), 80, np.uint8))
    (d / "scan.json").write_text(json.dumps({"projection": _pinhole()}))
    with pytest.raises(HeadfitError, match="16-bit"):
        load_scan(d)


def test_mirrored_flips_both_images_and_cx(tmp_path):
    depth, _ = _sphere_depth()
    raw = np.round(depth).astype(np.uint16)
    colour = _grey()
    colour[10:14, 3:6] = (1.0, 0.0, 0.0)  # a red marker near the left edge of the stored image
    meta = {"projection": _pinhole(), "quantization_mm": 0}
    plain = load_scan(_write(tmp_path / "a", raw, colour, meta))
    flip = load_scan(_write(tmp_path / "b", raw, colour, {**meta, "mirrored": True}))
    assert flip.meta["_depth"]["mirrored"]
    np.testing.assert_array_equal(flip.reflectance, plain.reflectance[:, ::-1])
    assert flip.reflectance[11, C_ - 5, 0] > 0.95 and flip.reflectance[11, C_ - 5, 1] < 0.05
    np.testing.assert_array_equal(flip.valid, plain.valid[:, ::-1])
    # the mirror image of the stored scene: x negated, y and z kept
    Q = plain.points[:, ::-1]
    np.testing.assert_allclose(flip.points[..., 0], -Q[..., 0], atol=1e-9)
    np.testing.assert_allclose(flip.points[..., 1:], Q[..., 1:], atol=1e-9)


def _colour_camera():
    proj = {"type": "pinhole", "fx": 1.9 * FX, "fy": 1.9 * FX, "cx": 121.0, "cy": 95.5}
    T = np.eye(4)
    a = np.radians(3.0)
    T[:3, :3] = [[np.cos(a), 0, np.sin(a)], [0, 1, 0], [-np.sin(a), 0, np.cos(a)]]
    T[:3, 3] = [-0.052, 0.004, 0.001]  # metres: Kinect v2's colour camera sits ~5 cm beside the depth one
    return proj, T, (192, 240)


def _project(depth, proj, cproj, T, r, c):
    z = depth[r, c] / 1000.0
    p = np.array([(c + 0.5 - proj["cx"]) / proj["fx"] * z, (r + 0.5 - proj["cy"]) / proj["fy"] * z, z])
    q = T[:3, :3] @ p + T[:3, 3]
    return cproj["fx"] * q[0] / q[2] + cproj["cx"], cproj["fy"] * q[1] / q[2] + cproj["cy"]


def test_registration_maps_a_colour_marker_onto_its_depth_pixel(tmp_path):
    depth, hit = _sphere_depth()
    raw = np.round(depth).astype(np.uint16)
    proj = _pinhole()
    cproj, T, (H, W) = _colour_camera()
    r0, c0 = 45, 62
    assert hit[r0, c0]
    u, v = _project(raw.astype(float), proj, cproj, T, r0, c0)
    colour = _grey(H, W)
    colour[int(v) - 1: int(v) + 2, int(u) - 1: int(u) + 2] = (0.0, 0.0, 1.0)  # a blue marker
    meta = {"projection": proj, "color_projection": cproj, "depth_to_color": T.tolist(), "quantization_mm": 0}
    scan = load_scan(_write(tmp_path / "s", raw, colour, meta))
    assert scan.reflectance.shape == (R_, C_, 3) and np.allclose(scan.range_to_image, np.eye(2, 3))
    blue = scan.reflectance[..., 2] - scan.reflectance[..., 0]
    r, c = np.unravel_index(np.argmax(blue), blue.shape)
    assert (r, c) == (r0, c0) and blue[r0, c0] > 0.5
    # points whose colour falls outside the colour image carry no colour
    assert scan.reflectance_valid.shape == (R_, C_) and not scan.reflectance_valid.all()
    assert scan.reflectance_valid[r0, c0]

    # the same capture stored mirrored (libfreenect2): intrinsics and transform as calibrated on
    # the stored images; flipped back, it is the capture above
    cx_s = {**proj, "cx": C_ - proj["cx"]}
    ccx_s = {**cproj, "cx": W - cproj["cx"]}
    M = np.diag([-1.0, 1, 1, 1])
    meta_m = {"projection": cx_s, "color_projection": ccx_s, "depth_to_color": (M @ T @ M).tolist(),
              "quantization_mm": 0, "mirrored": True}
    mirrored = load_scan(_write(tmp_path / "m", raw[:, ::-1], colour[:, ::-1], meta_m))
    np.testing.assert_allclose(mirrored.points[scan.valid], scan.points[scan.valid], atol=1e-9)
    np.testing.assert_allclose(mirrored.reflectance, scan.reflectance, atol=2e-3)


def test_registration_needs_both_keys(tmp_path):
    depth, _ = _sphere_depth()
    cproj, _, _ = _colour_camera()
    d = _write(tmp_path / "s", np.round(depth), _grey(), {"projection": _pinhole(), "color_projection": cproj})
    with pytest.raises(HeadfitError, match="both"):
        load_scan(d)


def _terraced(step=4.0):
    depth, hit = _sphere_depth()
    raw = (np.round(depth / step) * step).astype(np.uint16)
    return depth, hit, raw


def test_smoothing_removes_terraces_and_keeps_the_edge(tmp_path):
    truth, hit, raw = _terraced(4.0)
    proj = _pinhole()
    smooth = load_scan(_write(tmp_path / "s", raw, _grey(), {"projection": proj, "quantization_mm": 4}))
    rough = load_scan(_write(tmp_path / "r", raw, _grey(), {"projection": proj, "quantization_mm": 0}))
    # the sphere's front (not its grazing rim, where a pixel spans tens of mm of depth)
    inner = cv2.erode(hit.astype(np.uint8), np.ones((9, 9), np.uint8)).astype(bool)
    err_s = np.sqrt(np.mean((-smooth.points[..., 2][inner] - truth[inner]) ** 2))
    err_r = np.sqrt(np.mean((-rough.points[..., 2][inner] - truth[inner]) ** 2))
    assert err_r > 0.9 and err_s < err_r / 2, (err_r, err_s)
    # the depth edge: the wall stays where it is and the sphere does not bleed into it
    wall = ~hit
    np.testing.assert_allclose(-smooth.points[..., 2][wall], raw[wall].astype(float), atol=1e-6)
    # (no sphere sample pulled towards the wall; the steep rim, smoothed from one side only, within 2 steps)
    z = -smooth.points[..., 2]
    assert (z - truth)[hit].max() <= 4.0 and np.abs(z - truth)[hit].max() <= 8.0
    # the step inferred from the depth differences when scan.json does not give it
    inferred = load_scan(_write(tmp_path / "i", raw, _grey(), {"projection": proj}))
    assert inferred.meta["_depth"]["quantization_from"] == "inferred"
    assert inferred.meta["_depth"]["quantization"] == pytest.approx(4.0, rel=0.05)
    np.testing.assert_allclose(inferred.points[inner], smooth.points[inner], atol=0.3)


def test_quantization_step_is_not_found_in_continuous_depth():
    truth, hit = _sphere_depth()
    noisy = truth + np.random.default_rng(0).normal(0, 0.7, truth.shape)
    assert rangeio.quantization_step(noisy, hit) is None
    assert rangeio.quantization_step(np.round(truth / 2.5) * 2.5, hit) == pytest.approx(2.5, rel=0.05)


def test_laser_range_data_is_never_smoothed(tmp_path):
    # a 1-channel float depth image without any depth-camera key: a range scanner's, as it was
    _, _, raw = _terraced(4.0)
    d = tmp_path / "laser"
    d.mkdir()
    rangeio.write_image(d / "range.exr", raw.astype(np.float32)[..., None])
    rangeio.write_image(d / "reflectance.png", _grey())
    (d / "scan.json").write_text(json.dumps({"units": "mm", "projection": _pinhole()}))
    scan = load_scan(d)
    assert "_depth" not in scan.meta and scan.reflectance_valid is None
    np.testing.assert_array_equal(-scan.points[..., 2], raw.astype(float))


def test_black_colour_pixels_are_flagged(tmp_path):
    depth, _ = _sphere_depth()
    colour = _grey()
    colour[20:30, 40:55] = 0.005  # what a registration left black
    colour[60:64, 10:14] = (0.0, 0.3, 0.0)  # dark, but colour
    scan = load_scan(_write(tmp_path / "s", np.round(depth), colour, {"projection": _pinhole(),
                                                                       "quantization_mm": 0}))
    bad = ~scan.reflectance_valid
    assert bad[20:30, 40:55].all() and bad.sum() == 10 * 15


@pytest.mark.parametrize("key, value, match", [("quantization_mm", -1, "quantization_mm"),
                                               ("depth_scale", "mm", "depth_scale"),
                                               ("mirrored", "yes", "mirrored")])
def test_bad_depth_keys_are_one_line_errors(tmp_path, key, value, match):
    depth, _ = _sphere_depth()
    d = _write(tmp_path / "s", np.round(depth), _grey(), {"projection": _pinhole(), key: value})
    with pytest.raises(HeadfitError, match=match) as e:
        load_scan(d)
    assert "\n" not in str(e.value)


def test_depth_capture_folders_are_found_by_batch_discovery(tmp_path):
    from adapt.scan.discovery import find_scans

    a, b, c = tmp_path / "a", tmp_path / "b", tmp_path / "c"
    for d in (a, b, c):
        d.mkdir()
    (a / "depth_0001.png").write_bytes(b"")
    (b / "scan.json").write_text('{"range": "frame.png"}')
    (c / "notes.txt").write_text("not a scan")
    assert find_scans(tmp_path) == [a, b]
