"""Scan folders: discovery, registration, loading (adapt.scan.folder)."""

from __future__ import annotations

import json

import numpy as np
import pytest

from adapt.scan.rangeio import write_abs, write_image
from adapt.scan.folder import default_range_to_image, load_scan
from adapt.scan.simulate import simulate_scan
from adapt.testdata import face_mesh, height_field


@pytest.fixture(scope="module")
def face():
    return face_mesh()


@pytest.fixture(scope="module")
def sim_dir(tmp_path_factory, face):
    out = tmp_path_factory.mktemp("scan") / "vivid"
    return simulate_scan(face.vertices, face.faces, out, uv=face.uv, texture=face.texture, seed=3)


def test_load_simulated_scan(sim_dir):
    s = load_scan(sim_dir)
    assert s.points.shape == (200, 200, 3) and s.valid.shape == (200, 200)
    assert s.reflectance.shape == (400, 400, 3) and s.reflectance.dtype == np.float32
    assert 5000 < s.valid.sum() < 40000
    assert np.isnan(s.points[~s.valid]).all() and np.isfinite(s.points[s.valid]).all()
    assert s.files["range"].name == "range.abs" and s.files["reflectance"].name == "reflectance.png"
    assert s.units == "mm" and s.meta["scanner"].startswith("Minolta VIVID 700")
    np.testing.assert_allclose(s.range_to_image, [[2, 0, 0], [0, 2, 0]])


def test_default_registration_pixel_centres():
    A = default_range_to_image(200, 200, 400, 400)
    # range pixel (r=0, c=0) centre -> reflectance point (1, 1); (r=199, c=10) -> (21, 399)
    np.testing.assert_allclose(A @ [0.5, 0.5, 1], [1.0, 1.0])
    np.testing.assert_allclose(A @ [10.5, 199.5, 1], [21.0, 399.0])


def test_folder_without_scan_json_uses_default_mapping(tmp_path):
    P = height_field(30, 40, spacing=3.0)  # a head-sized grid (~120 mm): no units to guess
    write_abs(tmp_path / "face.abs", P)
    write_image(tmp_path / "photo.png", np.full((60, 80, 3), 0.5, np.float32))
    s = load_scan(tmp_path)
    assert s.units == "mm" and not s.meta.get("_warnings")  # head-sized in mm: nothing to warn
    np.testing.assert_allclose(s.range_to_image, [[2, 0, 0], [0, 2, 0]])
    np.testing.assert_allclose(s.points, P, atol=1e-4)


def test_scan_json_mapping_and_units(tmp_path):
    P = height_field(30, 40)
    write_abs(tmp_path / "face.abs", P)
    write_image(tmp_path / "photo.png", np.full((100, 80, 3), 0.5, np.float32))  # other aspect
    (tmp_path / "scan.json").write_text(json.dumps({"units": "cm", "range_to_image": [[2, 0, 0], [0, 2, 10]]}))
    s = load_scan(tmp_path)
    assert s.units == "cm"
    np.testing.assert_allclose(s.pixel_coords([0], [0]), [[1.0, 11.0]])


def _img(path, shape=(60, 80)):
    write_image(path, np.full(shape + (3,), 0.5, np.float32))


def test_exr_tiff_roles_from_names_and_scan_json(tmp_path):
    from adapt.scan.rangeio import write_range_image

    P = height_field(30, 40)
    P[..., 2] -= 500
    d = tmp_path / "a"
    d.mkdir()
    write_range_image(d / "xyz_range.exr", P)
    write_image(d / "texture.exr", np.full((60, 80, 3), 0.25, np.float32))
    s = load_scan(d)
    assert s.files["range"].name == "xyz_range.exr" and s.files["reflectance"].name == "texture.exr"
    np.testing.assert_allclose(s.reflectance, 0.25)
    # unhinted names: scan.json decides
    d2 = tmp_path / "b"
    d2.mkdir()
    write_range_image(d2 / "one.tif", P)
    write_image(d2 / "two.tif", np.full((60, 80, 3), 0.75, np.float32))
    (d2 / "scan.json").write_text(json.dumps({"range": "one.tif", "reflectance": "two.tif"}))
    s2 = load_scan(d2)
    np.testing.assert_allclose(s2.points, P, rtol=1e-6, atol=1e-3)
    np.testing.assert_allclose(s2.reflectance, 0.75)


def test_several_reflectance_images_need_a_choice(tmp_path):
    from headfit.errors import HeadfitError

    write_abs(tmp_path / "face.abs", height_field(30, 40))
    _img(tmp_path / "a.png")
    _img(tmp_path / "b.png")
    with pytest.raises(HeadfitError, match="several candidate reflectance images"):
        load_scan(tmp_path)
    (tmp_path / "scan.json").write_text(json.dumps({"reflectance": "b.png"}))
    assert load_scan(tmp_path).files["reflectance"].name == "b.png"


def test_landmarks_json_is_found_and_other_files_ignored(tmp_path):
    write_abs(tmp_path / "face.abs", height_field(30, 40))
    _img(tmp_path / "reflectance.png")
    (tmp_path / "landmarks.json").write_text('{"image": "reflectance.png", "points": {}}')
    (tmp_path / "notes.txt").write_text("scanned on Tuesday")
    (tmp_path / ".hidden.abs").write_text("junk")
    s = load_scan(tmp_path)
    assert s.files["landmarks"].name == "landmarks.json" and s.files["scan_json"] is None


def test_textured_obj_mesh_scan_folder(tmp_path, face):
    from adapt.scan.rangeio import write_mesh_obj

    write_mesh_obj(tmp_path / "head.obj", face.vertices, face.faces, uv=face.uv, texture=face.texture)
    s = load_scan(tmp_path)  # head.png (the OBJ's texture) is the reflectance
    assert s.mesh is not None and s.points is None and s.valid is None
    assert s.files["range"].name == "head.obj" and s.files["reflectance"].name == "head.png"
    np.testing.assert_allclose(s.reflectance, face.texture, atol=0.5 / 255 + 1e-6)
