"""Mesh scans in more formats (issue 17): STL, OFF, glb/glTF through trimesh, legacy VTK through
VTK (the vtk extra) when it is installed. Fixtures: our own face_mesh(), written by trimesh."""

from __future__ import annotations

import json

import cv2
import numpy as np
import pytest

from adapt.scan import discovery, views
from adapt.scan.folder import find_scan_files, load_scan
from adapt.testdata import face_mesh
from headfit.errors import HeadfitError


@pytest.fixture(scope="module")
def face():
    return face_mesh()


def _trimesh(face, textured=True):
    import trimesh
    from PIL import Image

    visual = None
    if textured:
        img = Image.fromarray(np.round(face.texture * 255).astype(np.uint8))
        visual = trimesh.visual.TextureVisuals(uv=face.uv, image=img)
    return trimesh.Trimesh(face.vertices, face.faces, visual=visual, process=False)


def _folder(tmp_path, name, write, units="mm"):
    d = tmp_path / name.replace(".", "_")
    d.mkdir()
    write(d / name)
    if units:
        (d / "scan.json").write_text(json.dumps({"units": units}))
    return d


def test_stl_mesh_scan_loads_without_colour(tmp_path, face):
    d = _folder(tmp_path, "head.stl", lambda p: _trimesh(face, False).export(p))
    assert discovery.is_scan_folder(d) and find_scan_files(d)["range"].name == "head.stl"
    scan = load_scan(d)
    assert scan.mesh is not None and len(scan.mesh.faces) == len(face.faces)
    # STL stores each triangle's corners apart: merged back into one surface
    assert len(scan.mesh.vertices) <= len(face.vertices) < 3 * len(face.faces)
    tri = scan.mesh.vertices[scan.mesh.faces]
    np.testing.assert_allclose(np.sort(tri.reshape(-1, 3), axis=0), np.sort(face.vertices[face.faces].reshape(-1, 3),
                                                                              axis=0), atol=1e-4)
    assert scan.mesh.colors is None and scan.mesh.texture is None and "no colour" in scan.meta["_texture"]
    assert views.clicked_on_view(d)


def test_off_keeps_the_vertex_order(tmp_path, face):
    d = _folder(tmp_path, "head.off", lambda p: _trimesh(face, False).export(p))
    scan = load_scan(d)
    np.testing.assert_allclose(scan.mesh.vertices, face.vertices, atol=1e-6)
    np.testing.assert_array_equal(scan.mesh.faces, face.faces)


def test_glb_mesh_scan_keeps_order_texture_and_uv(tmp_path, face):
    d = _folder(tmp_path, "head.glb", lambda p: _trimesh(face).export(p))
    assert discovery.is_scan_folder(d)
    scan = load_scan(d)
    np.testing.assert_allclose(scan.mesh.vertices, face.vertices, atol=1e-4)  # glTF stores float32
    np.testing.assert_array_equal(scan.mesh.faces, face.faces)
    np.testing.assert_allclose(scan.mesh.uv, face.uv, atol=1e-6)
    assert scan.reflectance.shape == face.texture.shape
    assert np.abs(scan.reflectance - face.texture).max() < 1.0 / 255 + 1e-6


def test_glb_scene_geometries_merged_with_their_transforms(tmp_path, face):
    import trimesh

    T = np.eye(4)
    T[:3, 3] = [300.0, 0.0, -50.0]
    scene = trimesh.Scene()
    scene.add_geometry(_trimesh(face), node_name="a")
    scene.add_geometry(_trimesh(face), node_name="b", transform=T)
    d = _folder(tmp_path, "two.glb", lambda p: scene.export(p))
    m = load_scan(d).mesh
    n = len(face.vertices)
    assert len(m.vertices) == 2 * n and len(m.faces) == 2 * len(face.faces) and m.uv.shape == (2 * n, 2)
    xs = sorted([m.vertices[:n, 0].mean(), m.vertices[n:, 0].mean()])
    np.testing.assert_allclose(np.diff(xs), 300.0, atol=1e-3)
    assert m.texture is not None


def _vtk_polydata(path, face, tcoords=True):
    """Our face as a legacy ASCII VTK POLYDATA file (the format VTK's own writers and VTKData's
    scans such as fran_cut.vtk use), with TEXTURE_COORDINATES."""
    lines = ["# vtk DataFile Version 3.0", "head", "ASCII", "DATASET POLYDATA", f"POINTS {len(face.vertices)} float"]
    lines += [" ".join(f"{x:.5f}" for x in v) for v in face.vertices]
    lines += [f"POLYGONS {len(face.faces)} {4 * len(face.faces)}"] + [f"3 {a} {b} {c}" for a, b, c in face.faces]
    if tcoords:
        uv = (face.vertices[:, :2] - face.vertices[:, :2].min(0)) / np.ptp(face.vertices[:, :2], 0)
        lines += [f"POINT_DATA {len(face.vertices)}", "TEXTURE_COORDINATES tcoords 2 float"]
        lines += [f"{u:.5f} {v:.5f}" for u, v in uv]
    path.write_text("\n".join(lines) + "\n")
    return uv if tcoords else None


def test_vtk_polydata_is_read_with_its_texture_coordinates(tmp_path, face):
    pytest.importorskip("vtkmodules")
    d = tmp_path / "vtk"
    d.mkdir()
    uv = _vtk_polydata(d / "head.vtk", face)
    cv2.imwrite(str(d / "head.png"), np.full((16, 16, 3), 128, np.uint8))
    assert discovery.is_scan_folder(d)
    s = load_scan(d)
    np.testing.assert_allclose(s.mesh.vertices, face.vertices, atol=1e-4)
    assert len(s.mesh.faces) == len(face.faces)
    np.testing.assert_allclose(s.mesh.uv, uv, atol=1e-4)
    assert s.reflectance.shape[:2] == (16, 16)


def test_flip_v_turns_the_texture_coordinates(tmp_path, face):
    """scan.json "flip_v": a mesh whose texture image follows the other v convention."""
    pytest.importorskip("trimesh")
    d = _folder(tmp_path, "head.obj", lambda p: _trimesh(face).export(p))
    plain = load_scan(d).mesh.uv
    (d / "scan.json").write_text('{"units": "mm", "flip_v": true}')
    np.testing.assert_allclose(load_scan(d).mesh.uv, np.c_[plain[:, 0], 1.0 - plain[:, 1]])
    (d / "scan.json").write_text('{"units": "mm", "flip_v": "yes"}')
    with pytest.raises(HeadfitError, match="flip_v"):
        load_scan(d)


def test_vtk_without_the_extra_or_garbage_is_one_line(tmp_path, face, monkeypatch):
    d = tmp_path / "vtk"
    d.mkdir()
    _vtk_polydata(d / "head.vtk", face, tcoords=False)
    import builtins

    real_import = builtins.__import__

    def no_vtk(name, *a, **k):
        if name.startswith("vtkmodules"):
            raise ImportError(name)
        return real_import(name, *a, **k)

    monkeypatch.setattr(builtins, "__import__", no_vtk)
    with pytest.raises(HeadfitError, match=r"pip install \"headfit\[vtk\]\"") as e:
        load_scan(d)
    assert "\n" not in str(e.value) and "head.vtk" in str(e.value)
    monkeypatch.undo()
    pytest.importorskip("vtkmodules")
    (d / "head.vtk").write_text("# vtk DataFile Version 3.0\nhead\nASCII\nDATASET POLYDATA\nPOINTS 3 float\n1 2\n")
    with pytest.raises(HeadfitError) as e:
        load_scan(d)
    assert "\n" not in str(e.value) and "head.vtk" in str(e.value)


def test_headfit_adapt_works_on_a_glb_scan(tmp_path, face):
    from adapt.cli import main
    from landmarks.names import REQUIRED

    d = _folder(tmp_path, "head.glb", lambda p: _trimesh(face).export(p))
    lm = tmp_path / "points.json"
    lm.write_text(json.dumps({"units": "mm", "points": {n: list(map(float, face.landmarks[n])) for n in REQUIRED}}))
    out = tmp_path / "out"
    assert main(["adapt", str(d), "-o", str(out), "--landmarks", str(lm), "--no-preview"]) == 0
    rep = json.loads((out / "report.json").read_text())
    assert (out / "head.glb").is_file()
    assert rep["counts"]["target_triangles"] > 0.9 * len(face.faces)
    assert rep["landmark_residual_mean_mm"] < 3.0 and rep["fit_residual_mm"]["median"] < 0.5
    assert rep["texture"]["seen_fraction"] > 0.2  # the glb's own texture baked
