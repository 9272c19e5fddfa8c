"""The scanner simulator (adapt.scan.simulate): geometry, registration, dropouts, landmarks, formats."""

from __future__ import annotations

import json
import subprocess
import sys

import numpy as np
import pytest
import trimesh

from adapt.scan.meshing import build_target
from adapt.scan.folder import load_scan
from adapt.scan.simulate import rotation, simulate, simulate_scan
from adapt.testdata import face_mesh, sphere


@pytest.fixture(scope="module")
def face():
    return face_mesh()


def _to_scan(sim, V):
    M = sim.mesh_to_scan
    return V @ M[:3, :3].T + M[:3, 3]


def test_samples_lie_on_the_sphere_exactly_without_noise():
    V, F = sphere(80, 5)
    sim = simulate(V, F, preset="vivid700", noise=0.0, dropouts=False)
    centre = sim.mesh_to_scan[:3, 3]  # the sphere's centre is the mesh origin
    r = np.linalg.norm(sim.points[sim.valid] - centre, axis=1)
    # the icosphere's flat facets sag inside the true sphere by < 0.1 mm at this resolution
    assert sim.valid.sum() > 10000
    assert np.all(np.abs(r - 80) < 0.15)


def test_samples_on_the_source_mesh_within_the_noise(face):
    noise = 0.3
    sim = simulate(face.vertices, face.faces, uv=face.uv, texture=face.texture, preset="vivid700", noise=noise, seed=4)
    src = trimesh.Trimesh(_to_scan(sim, face.vertices), face.faces, process=False)
    p = sim.points[sim.valid]
    _, d, _ = trimesh.proximity.closest_point(src, p)
    # distance to the surface is at most the noise along the ray: |N(0, 0.3)| < 5 sigma
    assert d.max() < 5 * noise
    assert 0.5 * noise < np.sqrt(np.mean(d**2)) < 1.1 * noise


def test_pose_and_camera_frame(face):
    a = simulate(face.vertices, face.faces, noise=0.0, landmarks=face.landmarks)
    b = simulate(face.vertices, face.faces, noise=0.0, landmarks=face.landmarks, pose=(30, 0, 0, 5, -3, 20))
    # frontal: the nose tip is on the camera side (closest), centred, looking along +z
    tip = a.landmarks_3d["nose_tip"]
    assert tip[2] < 0 and abs(tip[0]) < 1e-6
    assert np.linalg.norm(tip) < np.min(np.linalg.norm(a.points[a.valid], axis=1)) + 1.0
    # the mesh->scan transform is a rotation (yaw about +y) plus translation
    Ra = a.mesh_to_scan[:3, :3]
    Rb = b.mesh_to_scan[:3, :3]
    np.testing.assert_allclose(Rb @ Ra.T, rotation(30, 0, 0), atol=1e-12)
    # positive yaw turns the face towards +x (the subject's left)
    assert b.landmarks_3d["nose_tip"][0] > a.landmarks_3d["nose_tip"][0] + 20
    assert b.landmarks_3d["left_eye_outer"][2] < b.landmarks_3d["right_eye_outer"][2]


def test_units_cm_scales_to_mm(face):
    a = simulate(face.vertices, face.faces, noise=0.0, dropouts=False)
    b = simulate(face.vertices / 10.0, face.faces, noise=0.0, dropouts=False, units="cm")
    assert np.array_equal(a.valid, b.valid)
    np.testing.assert_allclose(a.points[a.valid], b.points[b.valid], atol=1e-6)


def test_dark_regions_drop_out(face):
    sim = simulate(face.vertices, face.faces, uv=face.uv, texture=face.texture, noise=0.0, blobs=0, grazing=(89, 90))
    # registration: range pixel (r, c) <-> reflectance ((c+.5)*2, (r+.5)*2)
    R, C = sim.valid.shape
    refl = sim.reflectance[1::2, 1::2]  # range pixel centre (r, c) -> reflectance pixel (2r+1, 2c+1)
    lum = refl @ [0.299, 0.587, 0.114]
    on_face = lum > 0.3
    dark = (lum < 0.05) & np.roll(on_face, 6, axis=0) & np.roll(on_face, -6, axis=0)  # brows/pupils inside the face
    assert dark.sum() > 20
    assert sim.valid[dark].mean() < 0.2  # dark texture -> no samples
    assert sim.valid[on_face].mean() > 0.97
    assert sim.dropped["dark"] > 20


def test_blobs_and_grazing_dropouts_are_seeded(face):
    a = simulate(face.vertices, face.faces, seed=1, blobs=5)
    b = simulate(face.vertices, face.faces, seed=1, blobs=5)
    c = simulate(face.vertices, face.faces, seed=2, blobs=5)
    assert np.array_equal(a.valid, b.valid) and np.array_equal(np.isnan(a.points), np.isnan(b.points))
    assert not np.array_equal(a.valid, c.valid)
    assert a.dropped["blobs"] > 0 and a.dropped["grazing"] > 0


def test_untextured_and_vertex_coloured_reflectance():
    V, F = sphere(80, 4)
    grey = simulate(V, F, noise=0.0)
    centre = grey.reflectance[200, 200]
    assert centre[0] > centre[1] > centre[2] > 0.3  # a lit skin tone
    red = simulate(V, F, colors=np.tile([0.9, 0.1, 0.1], (len(V), 1)), noise=0.0)
    c = red.reflectance[200, 200]
    assert c[0] > 0.6 and c[1] < 0.15 and c[2] < 0.15
    # background outside the head is dark
    assert grey.reflectance[2, 2].max() < 0.1


def test_landmarks_project_to_the_right_pixels(tmp_path, face):
    out = simulate_scan(face.vertices, face.faces, tmp_path / "s", uv=face.uv, texture=face.texture,
                        landmarks=face.landmarks, noise=0.0, seed=5)
    lm = json.loads((out / "landmarks.json").read_text())
    gt = json.loads((out / "gt.json").read_text())
    assert lm["image"] == "reflectance.png"
    assert set(lm["points"]) == set(face.landmarks)  # all visible in a frontal view
    cam = json.loads((out / "scan.json").read_text())["camera"]["reflectance"]
    for name, (x, y) in lm["points"].items():
        X, Y, Z = gt["points"][name]
        assert abs(x - (cam["fx"] * X / -Z + cam["cx"])) < 1e-6
        assert abs(y - (cam["cy"] - cam["fy"] * Y / -Z)) < 1e-6
    # the subject's right eye is on the image's left, the hairline above the lip
    p = lm["points"]
    assert p["right_eye_outer"][0] < p["right_eye_inner"][0] < p["left_eye_inner"][0] < p["left_eye_outer"][0]
    assert p["hairline"][1] < p["right_eye_inner"][1] < p["upper_lip_top"][1]
    # the mesh->scan transform in gt.json maps the mesh landmarks to the 3D ground truth
    M = np.array(gt["pose"]["mesh_to_scan"])
    for name, q in face.landmarks.items():
        np.testing.assert_allclose(M[:3, :3] @ q + M[:3, 3], gt["points"][name], atol=1e-9)
        np.testing.assert_allclose(gt["mesh_points"][name], q)
    # the texture under each clicked landmark: the pupils are dark in the reflectance
    from adapt.scan.rangeio import read_image

    img = read_image(out / "reflectance.png")
    nose = p["nose_tip"]
    assert img[int(nose[1]), int(nose[0])].mean() > 0.3


def test_ground_truth_lies_on_the_meshed_scan(tmp_path, face):
    # landmarks given as vertex indices: points of the scanned mesh itself
    idx = {"nose": int(np.argmax(face.vertices[:, 2])), "cheek": int(np.argmin(np.linalg.norm(face.vertices - [40, -20, 90], axis=1)))}
    out = simulate_scan(face.vertices, face.faces, tmp_path / "s", landmarks=idx, noise=0.0, seed=5)
    t = build_target(load_scan(out))
    gt = json.loads((out / "gt.json").read_text())
    m = trimesh.Trimesh(t.vertices, t.faces, process=False)
    _, d, _ = trimesh.proximity.closest_point(m, np.array([gt["points"][k] for k in idx]))
    # the sharp nose apex is cut by the 1.5 mm sampling (chord sag); the smooth cheek is not
    assert d[0] < 0.5 and d[1] < 0.1


def test_hidden_landmarks_are_not_clicked(face):
    # yaw +90: the face turns towards +x, the camera sees the subject's right side
    sim = simulate(face.vertices, face.faces, landmarks=face.landmarks, pose=(90, 0, 0), noise=0.0)
    assert not sim.visible["left_eye_outer"] and "left_eye_outer" not in sim.clicks
    assert sim.visible["right_eye_outer"] and "right_eye_outer" in sim.clicks


def test_click_jitter(face):
    sim = simulate(face.vertices, face.faces, landmarks=face.landmarks, click_jitter=1.5, seed=3)
    d = [np.hypot(*(np.subtract(sim.clicks[k], sim.landmarks_2d[k]))) for k in sim.clicks]
    assert 0 < np.mean(d) < 6


@pytest.mark.parametrize(
    "range_format,image_format",
    [("abs", "png"), ("abs.gz", "png"), ("exr", "png"), ("depth.exr", "png"), ("abs", "tif"), ("abs", "exr"), ("abs", "jpg")],
)
def test_round_trip_of_every_written_format(tmp_path, face, range_format, image_format):
    kw = dict(uv=face.uv, texture=face.texture, noise=0.2, seed=8)
    sim = simulate(face.vertices, face.faces, **kw)
    out = simulate_scan(face.vertices, face.faces, tmp_path / "s", range_format=range_format, image_format=image_format, **kw)
    s = load_scan(out)
    assert np.array_equal(s.valid, sim.valid)
    # .abs text keeps 4 decimals; EXR stores float32 (relative 6e-8, ~1e-4 mm at 1 m)
    tol = 1e-4 * 1.01 if range_format.startswith("abs") else 1e-6 * np.abs(sim.points[sim.valid]).max()
    np.testing.assert_allclose(s.points[s.valid], sim.points[sim.valid], atol=tol)
    itol = 0.05 if image_format == "jpg" else 0.5 / 255 + 1e-6
    assert np.abs(s.reflectance - sim.reflectance).mean() < (0.01 if image_format == "jpg" else itol)
    assert np.abs(s.reflectance - sim.reflectance).max() <= (0.5 if image_format == "jpg" else itol)
    np.testing.assert_allclose(s.range_to_image, [[2, 0, 0], [0, 2, 0]])


def test_trimesh_and_path_inputs(tmp_path):
    V, F = sphere(60, 3)
    m = trimesh.Trimesh(V, F, process=False)
    m.export(tmp_path / "s.ply")
    a = simulate(m, noise=0.0, seed=0)
    b = simulate(str(tmp_path / "s.ply"), noise=0.0, seed=0)
    assert np.array_equal(a.valid, b.valid)
    out = simulate_scan(tmp_path / "s.ply", tmp_path / "scan", noise=0.0)
    assert (out / "range.abs").is_file()


def test_cli_simulate_and_mesh(tmp_path, face):
    from adapt.scan.rangeio import write_mesh_obj

    write_mesh_obj(tmp_path / "face.obj", face.vertices, face.faces, uv=face.uv, texture=face.texture)
    idx = {"nose": int(np.argmax(face.vertices[:, 2]))}
    (tmp_path / "lm.json").write_text(json.dumps(idx))
    r = subprocess.run(
        [sys.executable, "-m", "adapt.cli", "simulate", str(tmp_path / "face.obj"), "-o", str(tmp_path / "scan"),
         "--preset", "frgc", "--pose", "20,5,0", "--noise", "0.1", "--seed", "3", "--landmarks", str(tmp_path / "lm.json")],
        capture_output=True, text=True, timeout=120,
    )
    assert r.returncode == 0, r.stderr
    # (dot files are the output rule's marker, not the scan's)
    written = {p.name for p in (tmp_path / "scan").iterdir() if not p.name.startswith(".")}
    assert written == {"range.abs", "reflectance.png", "scan.json", "landmarks.json", "gt.json"}
    s = load_scan(tmp_path / "scan")
    assert s.points.shape == (480, 640, 3) and s.reflectance.shape == (480, 640, 3)
    gt = json.loads((tmp_path / "scan" / "gt.json").read_text())
    assert gt["pose"]["yaw"] == 20 and gt["pose"]["pitch"] == 5
    # the textured face gives a real reflectance: the lips' red shows
    assert s.reflectance[..., 0].max() > 0.6
    r = subprocess.run([sys.executable, "-m", "adapt.cli", "mesh", str(tmp_path / "scan"), "-o", str(tmp_path / "t.obj")],
                       capture_output=True, text=True, timeout=120)
    assert r.returncode == 0, r.stderr
    assert "samples in" in r.stdout and "holes filled" in r.stdout and "removed" in r.stdout
    assert (tmp_path / "t.obj").is_file() and (tmp_path / "t.png").is_file() and (tmp_path / "t.mtl").is_file()


def test_demo_face_scan(shared_data, tmp_path):
    """A real scan (MeshMonk DemoFace, mm, no texture): simulate a scan of it and mesh it."""
    path = shared_data / "meshmonk" / "DemoFace_10K.obj"
    if not path.is_file():
        pytest.skip(f"{path} not present")
    src = trimesh.load(path, process=False, force="mesh")
    out = simulate_scan(path, tmp_path / "demo", preset="frgc", noise=0.2, seed=1)
    sim_json = json.loads((out / "scan.json").read_text())
    assert sim_json["units"] == "mm"
    t = build_target(load_scan(out))
    assert t.report["vertices"] > 20000 and t.report["triangles"] > 40000
    # back to the mesh frame: the meshed scan lies on the real scan
    sim = simulate(path, preset="frgc", noise=0.0, seed=1)
    M = sim.mesh_to_scan
    back = (t.vertices - M[:3, 3]) @ M[:3, :3]  # M[:3,:3] is a rotation (mm in, mm out)
    _, d, _ = trimesh.proximity.closest_point(src, back[~t.synthetic][::7])
    assert np.median(d) < 0.2 and np.percentile(d, 99) < 1.0


def test_bad_simulator_input(tmp_path, face):
    from headfit.errors import HeadfitError

    V, F = face.vertices, face.faces
    with pytest.raises(HeadfitError, match="unknown preset"):
        simulate(V, F, preset="kinect")
    with pytest.raises(HeadfitError, match="bad pose"):
        simulate(V, F, pose="ten,0,0")
    with pytest.raises(HeadfitError, match="out of range"):
        simulate(V, F, landmarks={"x": len(V) + 5})
    with pytest.raises(HeadfitError, match=r"\[x, y, z\]"):
        simulate(V, F, landmarks={"x": [1, 2]})
    with pytest.raises(HeadfitError, match="not found"):
        simulate_scan(tmp_path / "nope.obj", tmp_path / "out")
    (tmp_path / "lm.json").write_text("{oops")
    with pytest.raises(HeadfitError, match="invalid JSON"):
        simulate(V, F, landmarks=tmp_path / "lm.json")
    assert not (tmp_path / "out").exists()
    r = subprocess.run([sys.executable, "-m", "adapt.cli", "simulate", str(tmp_path / "nope.obj"), "-o", str(tmp_path / "o")],
                       capture_output=True, text=True, timeout=60)
    assert r.returncode == 2 and "Traceback" not in r.stderr and "nope.obj" in r.stderr


# --- landmark vertex indices count in the mesh file's own vertex order ------------------------


def _seam_obj(path, face):
    """The test face as an OBJ with a real UV seam: the back seam's two vertex columns (the same
    points, u = 0 and u = 1) are one ``v`` line each, with two ``vt``, as exporters write heads.
    trimesh splits those vertices and renumbers all of them. Returns the file's ``v`` rows."""
    rows, cols = 101, 161  # face_mesh's latitude x longitude grid
    idx = np.arange(rows * cols).reshape(rows, cols)
    keep = idx[:, :-1].ravel()
    new = np.full(rows * cols, -1)
    new[keep] = np.arange(len(keep))
    merged = idx.copy()
    merged[:, -1] = idx[:, 0]
    fv = new[merged.ravel()][face.faces]
    V = face.vertices[keep]
    lines = ["# test head with a UV seam at the back"]
    lines += [f"v {x!r} {y!r} {z!r}" for x, y, z in V.tolist()]
    lines += [f"vt {u!r} {v!r}" for u, v in face.uv.tolist()]
    lines += ["f " + " ".join(f"{a + 1}/{t + 1}" for a, t in zip(a3, t3)) for a3, t3 in zip(fv.tolist(), face.faces.tolist())]
    path.write_text("\n".join(lines) + "\n")
    return V


def test_landmark_indices_count_in_the_obj_files_own_v_order(tmp_path, face):
    from adapt.scan.simulate import mesh_file_vertices

    obj = tmp_path / "seam.obj"
    V = _seam_obj(obj, face)
    loaded = trimesh.load(obj, process=False, force="mesh")
    assert len(loaded.vertices) > len(V)  # split at the seam ...
    idx = {n: int(np.argmin(np.linalg.norm(V - p, axis=1))) for n, p in face.landmarks.items()}
    idx["seam"] = int(np.argmin(np.linalg.norm(V - [0.0, 30.0, -95.0], axis=1)))
    for i in idx.values():  # ... and renumbered: trimesh's row i is another point
        assert np.linalg.norm(loaded.vertices[i] - V[i]) > 1.0
    np.testing.assert_array_equal(mesh_file_vertices(obj), V)
    sim = simulate(obj, landmarks=idx, noise=0.0)
    for name, i in idx.items():
        np.testing.assert_array_equal(sim.landmarks_mesh[name], V[i])
        M = sim.mesh_to_scan
        np.testing.assert_allclose(sim.landmarks_3d[name], M[:3, :3] @ V[i] + M[:3, 3], atol=1e-9)
    # the front ones are clicked; the seam vertex is on the back of the head
    assert set(sim.clicks) == set(face.landmarks)
    assert not sim.visible["seam"] and "hidden behind" in sim.hidden["seam"]


def test_cli_landmark_indices_and_what_came_out_invisible(tmp_path, face):
    obj = tmp_path / "seam.obj"
    V = _seam_obj(obj, face)
    idx = {"nose": int(np.argmax(V[:, 2])), "back": int(np.argmin(V[:, 2]))}
    (tmp_path / "lm.json").write_text(json.dumps(idx))
    def cli(out, lm):
        cmd = [sys.executable, "-m", "adapt.cli", "simulate", str(obj), "-o", str(tmp_path / out), "--landmarks", str(tmp_path / lm)]
        return subprocess.run(cmd, capture_output=True, text=True, timeout=120)

    r = cli("scan", "lm.json")
    assert r.returncode == 0, r.stderr
    said = [ln for ln in r.stdout.splitlines() if "not visible" in ln]
    assert len(said) == 1 and "back (" in said[0] and "nose" not in said[0]
    gt = json.loads((tmp_path / "scan" / "gt.json").read_text())
    assert gt["mesh_points"]["nose"] == V[idx["nose"]].tolist() and gt["mesh_points"]["back"] == V[idx["back"]].tolist()
    assert gt["visible"] == {"nose": True, "back": False} and set(gt["hidden"]) == {"back"}
    assert set(json.loads((tmp_path / "scan" / "landmarks.json").read_text())["points"]) == {"nose"}
    # an index past the file's last v line: one line, exit 2, nothing written
    (tmp_path / "bad.json").write_text(json.dumps({"nose": len(V)}))
    r = cli("scan2", "bad.json")
    assert r.returncode == 2 and "Traceback" not in r.stderr
    assert len(r.stderr.strip().splitlines()) == 1
    assert "out of range" in r.stderr and f"{len(V)} vertices" in r.stderr and "bad.json" in r.stderr
    assert not (tmp_path / "scan2").exists()
    # all visible: said so
    (tmp_path / "ok.json").write_text(json.dumps({"nose": idx["nose"]}))
    r = cli("scan3", "ok.json")
    assert r.returncode == 0 and "all 1 landmarks visible" in r.stdout and "not visible" not in r.stdout


def test_ict_obj_indices_are_its_v_lines(shared_data):
    """ICT-FaceKit's head: 26,719 ``v`` lines, which trimesh splits at UV seams into 28,911."""
    from headfit.errors import HeadfitError
    from adapt.scan.simulate import mesh_file_vertices

    path = shared_data / "ict" / "generic_neutral_mesh.obj"
    if not path.is_file():
        pytest.skip(f"{path} not present")
    rows = [ln.split()[1:4] for ln in path.read_text().splitlines() if ln.startswith("v ")]
    V = np.array(rows, dtype=np.float64)
    assert len(V) == 26719
    assert len(trimesh.load(path, process=False, force="mesh").vertices) == 28911
    np.testing.assert_array_equal(mesh_file_vertices(path), V)
    with pytest.raises(HeadfitError, match="out of range: generic_neutral_mesh.obj has 26719 vertices") as e:
        simulate(path, landmarks={"x": 26719}, units="cm")
    assert "\n" not in str(e.value)
    sim = simulate(path, landmarks={"last": 26718, "first": 0}, units="cm", dropouts=False)
    np.testing.assert_array_equal(sim.landmarks_mesh["last"], V[26718])
    np.testing.assert_array_equal(sim.landmarks_mesh["first"], V[0])



def test_ply_indices_are_its_vertex_element_order(tmp_path):
    from adapt.scan.simulate import mesh_file_vertices

    # per-corner texture coordinates with a seam between the two triangles: trimesh splits them
    V = np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0], [1, 1, 0]], float) * 50
    head = ["ply", "format ascii 1.0", "element vertex 4", "property float x", "property float y", "property float z",
            "element face 2", "property list uchar int vertex_indices", "property list uchar float texcoord", "end_header"]
    body = [" ".join(map(str, v)) for v in V.tolist()] + ["3 0 1 2 6 0 0 1 0 0 1", "3 1 3 2 6 0.5 0 1 1 0.5 1"]
    (tmp_path / "sq.ply").write_text("\n".join(head + body) + "\n")
    assert len(trimesh.load(tmp_path / "sq.ply", process=False).vertices) == 6
    np.testing.assert_array_equal(mesh_file_vertices(tmp_path / "sq.ply"), V)
    sim = simulate(tmp_path / "sq.ply", landmarks={"c": 3}, noise=0.0)
    np.testing.assert_array_equal(sim.landmarks_mesh["c"], V[3])

# --- which landmarks a person could click --------------------------------------------------


@pytest.mark.parametrize("yaw", [15, -15])
def test_paper_six_stay_visible_on_the_demo_head_at_15_degrees_yaw(tmp_path, yaw):
    from adapt.demo import make_demo_scan
    from landmarks.names import PAPER_SIX

    out = make_demo_scan(tmp_path / "s", seed=0, pose=(yaw, 0, 0), dropouts=True)
    gt = json.loads((out / "gt.json").read_text())
    assert gt["visible"] == {n: True for n in PAPER_SIX} and gt["hidden"] == {}
    assert set(json.loads((out / "landmarks.json").read_text())["points"]) == set(PAPER_SIX)


def test_visibility_is_what_the_reflectance_shows(face):
    lms = dict(face.landmarks)
    lms["back_of_head"] = face.vertices[np.argmin(face.vertices[:, 2])]
    for yaw in (15, -15):
        sim = simulate(face.vertices, face.faces, uv=face.uv, texture=face.texture, landmarks=lms, pose=(yaw, 0, 0))
        assert set(sim.clicks) == set(face.landmarks)
        assert not sim.visible["back_of_head"] and "hidden behind" in sim.hidden["back_of_head"]
    # turned far enough, the nose hides the far eye's inner corner
    sim = simulate(face.vertices, face.faces, landmarks=lms, pose=(30, 0, 0))
    assert "hidden behind" in sim.hidden["left_eye_inner"] and sim.visible["right_eye_inner"]
    # outside the image
    sim = simulate(face.vertices, face.faces, landmarks={"far_right": [400.0, 0.0, 0.0]})
    assert sim.hidden == {"far_right": "outside the image"}
    # an open face shell seen from behind shows its inside: nothing on it can be clicked
    front = face.faces[np.all(face.vertices[face.faces][:, :, 2] > 0, axis=1)]
    sim = simulate(face.vertices, front, landmarks=face.landmarks, pose=(180, 0, 0))
    assert set(sim.hidden.values()) == {"facing away from the camera"} and len(sim.hidden) == len(face.landmarks)
    sim = simulate(face.vertices, front, landmarks=face.landmarks)
    assert sim.hidden == {}


def test_range_dropouts_do_not_hide_landmarks(face):
    # every sample dark, or every sample at too grazing an angle: no range at all, but the
    # colour image still shows every landmark
    for kw in ({"dark": 2.0}, {"grazing": (0.0, 1e-6)}, {"blobs": 400.0}):
        sim = simulate(face.vertices, face.faces, uv=face.uv, texture=face.texture, landmarks=face.landmarks, pose=(15, 0, 0), **kw)
        assert sim.valid.mean() < (0.5 if "blobs" in kw else 0.01)
        assert sim.hidden == {} and set(sim.clicks) == set(face.landmarks)


# --- pose strings and help ------------------------------------------------------------------


def test_parse_pose_strings():
    from headfit.errors import HeadfitError
    from adapt.scan.simulate import parse_pose

    assert parse_pose("-10,5,0") == {"yaw": -10.0, "pitch": 5.0, "roll": 0.0, "translation": [0.0, 0.0, 0.0]}
    assert parse_pose(" -10, 5 ,0 ") == parse_pose("-10 5 0") == parse_pose((-10, 5, 0)) == parse_pose("-10,5,0")
    assert parse_pose("1,2,3,4,-5,6e1")["translation"] == [4.0, -5.0, 60.0]
    for bad in ("ten,0,0", "1,2", "10,,0", "1,2,3,", "nan,0,0", "1,2,3,4", "", "inf 0 0", [1, "a", 3], {"yaw": "x"}, 5):
        with pytest.raises(HeadfitError, match="bad pose") as e:
            parse_pose(bad)
        assert "\n" not in str(e.value) and "yaw" in str(e.value)


def test_every_simulate_argument_has_help():
    import argparse

    from adapt.cli import simulate as cmd

    p = cmd.register(argparse.ArgumentParser().add_subparsers())
    actions = [a for a in p._actions if not isinstance(a, argparse._HelpAction)]
    assert {a.dest for a in actions} >= {"mesh", "output", "seed", "range_format", "pose", "landmarks"}
    for a in actions:
        assert a.help and a.help.strip(), a.dest
