"""Readers and writers of range grids, reflectance images and mesh scans (adapt.scan.rangeio)."""

from __future__ import annotations

import gzip

import cv2
import numpy as np
import pytest

from adapt.scan import rangeio
from adapt.testdata import height_field


def _grid(rows=12, cols=17, seed=0):
    rng = np.random.default_rng(seed)
    P = height_field(rows, cols, spacing=1.3) + rng.normal(0, 0.1, (rows, cols, 3))
    P[..., 2] -= 800.0
    valid = rng.random((rows, cols)) > 0.3
    P[~valid] = np.nan
    return P, valid


@pytest.mark.parametrize("name", ["r.abs", "r.abs.gz"])
def test_abs_round_trip(tmp_path, name):
    P, valid = _grid()
    rangeio.write_abs(tmp_path / name, P, valid)
    Q, v2 = rangeio.read_abs(tmp_path / name)
    assert np.array_equal(v2, valid)
    np.testing.assert_allclose(Q[valid], P[valid], atol=6e-5)
    assert np.isnan(Q[~valid]).all()
    if name.endswith(".gz"):
        assert (tmp_path / name).read_bytes()[:2] == b"\x1f\x8b"


def test_abs_text_layout(tmp_path):
    P, valid = _grid(3, 4)
    text = rangeio.format_abs(P, valid).decode()
    lines = text.splitlines()
    assert lines[:3] == ["3 rows", "4 columns", "pixels (flag X Y Z):"]
    assert lines[3].split() == ["1" if v else "0" for v in valid.ravel()]
    # invalid samples hold -999999 in the X, Y, Z lists
    xs = np.array(lines[4].split(), float)
    assert np.all(xs[~valid.ravel()] == -999999.0)


def test_abs_values_over_many_lines_and_flagged_invalid(tmp_path):
    # Some writers wrap the lists; a flag of 1 with -999999 values is still invalid.
    body = "2 rows\n2 columns\npixels (flag X Y Z):\n1 1\n1 0\n" "1 2 -999999 4\n5 6 -999999 8\n9 10 -999999 12\n"
    (tmp_path / "w.abs").write_text(body)
    P, valid = rangeio.read_abs(tmp_path / "w.abs")
    assert valid.tolist() == [[True, True], [False, False]]
    np.testing.assert_array_equal(P[0, 1], [2, 6, 10])


def test_abs_one_line_per_list_reads_as_the_general_path():
    # the fast reader (one line per list) and np.fromstring (any layout) give the same doubles
    P, valid = _grid(9, 11, seed=3)
    data = rangeio.format_abs(P, valid, fmt="%.9g")
    Q, v = rangeio.parse_abs(data)
    head, body = data.split(b"\n", 3)[:3], data.split(b"\n", 3)[3]
    wrapped = b"\n".join(head) + b"\n" + body.replace(b" ", b"\n", 7)  # not one line per list
    Q2, v2 = rangeio.parse_abs(wrapped)
    assert rangeio._four_lines(body, 99) is not None and rangeio._four_lines(body.replace(b" ", b"\n", 7), 99) is None
    assert np.array_equal(v, v2) and np.array_equal(Q, Q2, equal_nan=True)
    np.testing.assert_array_equal(Q[valid], np.array([float(f"{x:.9g}") for x in P[valid].ravel()]).reshape(-1, 3))
    # a bad token on the fast path still gets the general path's message
    bad = b"\n".join(head) + b"\n" + body.replace(b" ", b" x", 1)
    with pytest.raises(rangeio.HeadfitError, match="non-numeric value"):
        rangeio.parse_abs(bad)


def test_abs_gz_read_of_plain_gzip(tmp_path):
    P, valid = _grid(5, 6)
    (tmp_path / "x.abs.gz").write_bytes(gzip.compress(rangeio.format_abs(P, valid)))
    Q, v = rangeio.read_abs(tmp_path / "x.abs.gz")
    assert np.array_equal(v, valid)


@pytest.mark.parametrize("ext", [".exr", ".tif", ".pfm"])
def test_xyz_float_image_round_trip(tmp_path, ext):
    P, valid = _grid()
    rangeio.write_range_image(tmp_path / f"range{ext}", P, valid)
    Q, v = rangeio.read_range_image(tmp_path / f"range{ext}")
    assert np.array_equal(v, valid)
    np.testing.assert_allclose(Q[valid], P[valid], rtol=1e-6, atol=1e-3)  # float32 storage


def test_depth_image_pinhole_and_orthographic(tmp_path):
    R, C = 6, 8
    depth = np.full((R, C), 500.0, np.float32)
    depth[0, 0] = 0.0  # no return
    rangeio.write_image(tmp_path / "d.exr", depth[..., None])
    pin = {"type": "pinhole", "fx": 100.0, "fy": 100.0, "cx": 4.0, "cy": 3.0}
    P, v = rangeio.read_range_image(tmp_path / "d.exr", pin)
    assert not v[0, 0] and v.sum() == R * C - 1
    # pixel (r=3, c=4) centre is half a pixel right and below the principal point
    np.testing.assert_allclose(P[3, 4], [0.5 / 100 * 500, -0.5 / 100 * 500, -500.0])
    ortho = {"type": "orthographic", "spacing": [2.0, 3.0]}
    P, v = rangeio.read_range_image(tmp_path / "d.exr", ortho)
    np.testing.assert_allclose(P[0, 1], [(1.5 - 4) * 2.0, -(0.5 - 3) * 3.0, -500.0])


def test_reflectance_normalisation(tmp_path):
    rng = np.random.default_rng(1)
    rgb8 = rng.integers(0, 256, (10, 14, 3), dtype=np.uint8)
    cv2.imwrite(str(tmp_path / "rgb.png"), rgb8[:, :, ::-1])
    img = rangeio.read_image(tmp_path / "rgb.png")
    assert img.shape == (10, 14, 3) and img.dtype == np.float32
    np.testing.assert_allclose(img, rgb8 / 255.0, atol=1e-6)
    # grey 8-bit -> RGB
    cv2.imwrite(str(tmp_path / "grey.png"), rgb8[:, :, 0])
    g = rangeio.read_image(tmp_path / "grey.png")
    np.testing.assert_allclose(g, np.repeat(rgb8[:, :, :1] / 255.0, 3, axis=2), atol=1e-6)
    # RGBA -> alpha dropped
    rgba = np.dstack([rgb8[:, :, ::-1], np.full((10, 14), 7, np.uint8)])
    cv2.imwrite(str(tmp_path / "rgba.png"), rgba)
    np.testing.assert_allclose(rangeio.read_image(tmp_path / "rgba.png"), rgb8 / 255.0, atol=1e-6)
    # 16-bit TIFF
    rgb16 = (rgb8.astype(np.uint16) * 257)
    cv2.imwrite(str(tmp_path / "rgb16.tif"), rgb16[:, :, ::-1])
    np.testing.assert_allclose(rangeio.read_image(tmp_path / "rgb16.tif"), rgb8 / 255.0, atol=1e-5)
    # float EXR, clipped to [0, 1]
    f = (rgb8 / 255.0).astype(np.float32)
    f[0, 0] = [2.0, -1.0, 0.5]
    rangeio.write_image(tmp_path / "f.exr", f)
    e = rangeio.read_image(tmp_path / "f.exr")
    np.testing.assert_allclose(e[0, 0], [1.0, 0.0, 0.5], atol=1e-3)
    # PPM and JPEG
    cv2.imwrite(str(tmp_path / "p.ppm"), rgb8[:, :, ::-1])
    np.testing.assert_allclose(rangeio.read_image(tmp_path / "p.ppm"), rgb8 / 255.0, atol=1e-6)
    flat = np.full((16, 16, 3), (200, 100, 50), np.uint8)
    cv2.imwrite(str(tmp_path / "j.jpg"), flat[:, :, ::-1])
    np.testing.assert_allclose(rangeio.read_image(tmp_path / "j.jpg")[8, 8], np.array([200, 100, 50]) / 255, atol=0.02)


def test_png_writer_round_trip(tmp_path):
    img = np.random.default_rng(2).random((9, 11, 3)).astype(np.float32)
    rangeio.write_image(tmp_path / "o.png", img)
    back = rangeio.read_image(tmp_path / "o.png")
    np.testing.assert_allclose(back, np.round(img * 255) / 255, atol=1e-6)
    assert [p.name for p in tmp_path.iterdir()] == ["o.png"]  # no temporary left behind


def test_mesh_ply_round_trip_with_uv_and_colours(tmp_path):
    from adapt.testdata import sphere

    V, F = sphere(50, 2)
    uv = (V[:, :2] + 50) / 100
    col = (V + 50) / 100
    rangeio.write_mesh_ply(tmp_path / "m.ply", V, F, uv=uv, colors=col)
    m = rangeio.read_mesh(tmp_path / "m.ply")
    np.testing.assert_allclose(m.vertices, V, atol=1e-4)
    assert np.array_equal(m.faces, F)
    # trimesh keeps either UVs or colours as the visual; check the raw PLY properties too
    import trimesh

    raw = trimesh.load(tmp_path / "m.ply", process=False)
    ply = raw.metadata["_ply_raw"]["vertex"]["data"]
    np.testing.assert_allclose(np.stack([ply["s"], ply["t"]], 1), uv, atol=1e-6)
    np.testing.assert_allclose(np.stack([ply["red"], ply["green"], ply["blue"]], 1) / 255, col, atol=0.5 / 255 + 1e-6)


def test_mesh_obj_round_trip_with_texture(tmp_path):
    from adapt.testdata import sphere

    V, F = sphere(50, 2)
    uv = (V[:, :2] + 50) / 100
    tex = np.zeros((8, 8, 3), np.float32)
    tex[:, :4] = [1, 0, 0]
    rangeio.write_mesh_obj(tmp_path / "m.obj", V, F, uv=uv, texture=tex)
    assert (tmp_path / "m.mtl").is_file() and (tmp_path / "m.png").is_file()
    m = rangeio.read_mesh(tmp_path / "m.obj")
    assert len(m.faces) == len(F)
    np.testing.assert_allclose(m.texture, tex, atol=1e-6)
    # vertices may be reordered/split by the loader: compare per face corner
    np.testing.assert_allclose(m.vertices[m.faces], V[F], atol=1e-5)
    np.testing.assert_allclose(m.uv[m.faces], uv[F], atol=1e-5)


def test_vertex_coloured_obj(tmp_path):
    from adapt.testdata import sphere

    V, F = sphere(50, 1)
    col = np.tile([0.2, 0.4, 0.8], (len(V), 1))
    rangeio.write_mesh_obj(tmp_path / "c.obj", V, F, colors=col)
    m = rangeio.read_mesh(tmp_path / "c.obj")
    assert m.colors is not None
    np.testing.assert_allclose(m.colors, col, atol=1 / 255)
