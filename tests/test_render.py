import numpy as np
import trimesh

from prototype.render import contact_sheet, orbit_camera, render


def test_sphere_renders_centred_disc_with_shading():
    s = trimesh.creation.icosphere(3, radius=50)
    img = render([{"vertices": s.vertices, "faces": s.faces, "color": (0.5, 0.0, 0.0)}], size=(64, 64),
                 supersample=1)
    assert img.shape == (64, 64, 3)
    red = (img[..., 0] > 40) & (img[..., 1] < 40)
    ys, xs = np.nonzero(red)
    assert abs(xs.mean() - 31.5) < 1.5 and abs(ys.mean() - 31.5) < 1.5
    # lit from the upper right: that side is brighter than the lower left
    assert int(img[25, 38, 0]) > int(img[38, 25, 0]) + 10
    # background corners untouched
    assert tuple(img[0, 0]) == tuple(np.round(np.array((0.93, 0.93, 0.94)) * 255).astype(int))


def test_texture_is_sampled_through_uv():
    # a quad facing +z with a left-red / right-blue texture
    v = np.array([[-1, -1, 0], [1, -1, 0], [1, 1, 0], [-1, 1, 0]], float) * 10
    f = np.array([[0, 1, 2], [0, 2, 3]])
    uv = np.array([[0, 0], [1, 0], [1, 1], [0, 1]], float)
    tex = np.zeros((8, 8, 3), np.float32)
    tex[:, :4, 0] = 1
    tex[:, 4:, 2] = 1
    img = render([{"vertices": v, "faces": f, "uv": uv, "texture": tex, "specular": 0}], size=(40, 40),
                 supersample=1)
    assert img[20, 12, 0] > 100 and img[20, 12, 2] < 30
    assert img[20, 28, 2] > 100 and img[20, 28, 0] < 30


def test_profile_view_looks_from_subject_left():
    cam = orbit_camera(np.array([[-1.0, -1, -1], [1, 1, 1]]), "profile")
    assert cam.eye[0] > 0 and abs(cam.eye[2]) < 1e-9


def test_contact_sheet_tiles():
    ims = [np.zeros((10, 12, 3), np.uint8)] * 5
    sheet = contact_sheet(ims, labels=list("abcde"), cols=3)
    assert sheet.shape[1] == 3 * 12 + 4 * 6


def test_large_textured_render_over_remap_limit():
    # more than 32767 textured hits: cv2.remap's map-size limit must not bite
    v = np.array([[-1, -1, 0], [1, -1, 0], [1, 1, 0], [-1, 1, 0]], float) * 10
    f = np.array([[0, 1, 2], [0, 2, 3]])
    uv = np.array([[0, 0], [1, 0], [1, 1], [0, 1]], float)
    tex = np.full((4, 4), 0.5, np.float32)  # grey single channel
    img = render([{"vertices": v, "faces": f, "uv": uv, "texture": tex, "specular": 0}], size=(200, 200),
                 supersample=2)
    assert img[100, 100].std() < 1 and img[100, 100, 0] > 60


def test_rays_only_inside_the_projected_hull_change_nothing(monkeypatch):
    # the renderer casts rays only inside the projected faces' boxes: a hit can lie nowhere
    # else, so the image is the one every pixel's ray gives
    import prototype.render as R

    s = trimesh.creation.icosphere(3, radius=30)
    v = np.array([[-1, -1, 0], [1, -1, 0], [1, 1, 0], [-1, 1, 0]], float) * 10 + [45, 0, -20]
    quad = {"vertices": v, "faces": np.array([[0, 1, 2], [0, 2, 3]]), "uv": np.array([[0, 0], [1, 0], [1, 1], [0, 1]], float),
            "texture": np.random.default_rng(0).random((8, 8, 3)).astype(np.float32)}
    meshes = [{"vertices": s.vertices, "faces": s.faces, "color": (0.5, 0.3, 0.2)}, quad]
    cam = orbit_camera(np.concatenate([s.vertices, v]), "three_quarter")
    pre = R.prepare(meshes)
    cand = R._footprint(pre["v"], R._shading_data(pre)["fT"], cam, 80, 64)
    assert cand is not None and 0 < len(cand) < 0.8 * 80 * 64
    for ss in (1, 2):
        img = render(meshes, camera=cam, size=(80, 64), supersample=ss)
        with monkeypatch.context() as m:
            m.setattr(R, "_footprint", lambda *a: None)
            ref = render(meshes, camera=cam, size=(80, 64), supersample=ss)
        assert np.array_equal(img, ref)


def test_first_raw_matches_first():
    from headfit.rays import RayScene

    s = trimesh.creation.icosphere(2, radius=10.0)
    scene = RayScene(s.vertices, s.faces)
    cam = orbit_camera(s.vertices, "front")
    o, d = cam.rays(20, 20)
    tri, _, bary = scene.first(o, d)
    t2, u, v = scene.first_raw(cam.eye, d)
    assert np.array_equal(tri, t2) and (tri >= 0).any() and (tri < 0).any()
    hit = tri >= 0
    np.testing.assert_allclose(bary[hit, 1:], np.column_stack([u, v])[hit], atol=1e-6)
    # the directions of some pixels are those pixels' rows of the full set
    px = np.array([0, 7, 399, 210])
    np.testing.assert_array_equal(cam.directions(20, 20, px), cam.directions(20, 20)[px])


def test_first_without_barycentrics():
    from headfit.rays import RayScene

    s = trimesh.creation.icosphere(2, radius=10.0)
    scene = RayScene(s.vertices, s.faces)
    o, d = orbit_camera(s.vertices, "front").rays(9, 9)
    tri, t, bary = scene.first(o, d)
    tri2, t2, none = scene.first(o, d, barycentric=False)
    assert none is None and np.array_equal(tri, tri2) and np.array_equal(t, t2) and bary.shape == (81, 3)


def test_directions_of_pixels_are_the_grid_rows_and_cross_is_numpys():
    from prototype.render import _cross

    cam = orbit_camera(np.random.default_rng(0).normal(size=(50, 3)) * 40, "three_quarter", pitch=10)
    grid = cam.directions(37, 29)
    pixels = np.array([0, 5, 36, 37, 500, 37 * 29 - 1])
    assert np.array_equal(cam.directions(37, 29, pixels), grid[pixels])
    rng = np.random.default_rng(1)
    for _ in range(200):
        a, b = rng.normal(size=(2, 3)) * 10.0 ** rng.integers(-3, 4)
        assert np.array_equal(_cross(a, b), np.cross(a, b))


def test_render_pose_recasts_only_what_moved_and_matches_a_full_render(monkeypatch):
    # a textured sphere and a flat-coloured box beside it; the pose dents the sphere's front
    # and shifts the box (a part transform): every pixel as a full render gives it
    import prototype.render as R
    from prototype.render import prepare, render_pose

    s = trimesh.creation.icosphere(3, radius=30)
    b = trimesh.creation.box((10, 10, 10))
    uv = (s.vertices[:, :2] / 60 + 0.5).clip(0, 1)
    tex = np.random.default_rng(0).random((16, 16, 3)).astype(np.float32)
    def meshes(sv, bv):
        return [{"vertices": sv, "faces": s.faces, "uv": uv, "texture": tex},
                {"vertices": bv, "faces": b.faces, "color": (0.3, 0.5, 0.7)}]
    bv = b.vertices + [20, -10, 20]
    base = prepare(meshes(s.vertices, bv))
    img = render(base["meshes"], "three_quarter", (72, 64), supersample=1, prepared=base)
    sv = s.vertices.copy()
    front = (sv[:, 2] > 10) & (sv[:, 2] < 25)
    sv[front] *= 0.97  # a dent off the extremes: the framing stays
    for pose in (meshes(sv, bv), meshes(sv, bv + [1.0, 1.0, 0])):
        ref = render(pose, "three_quarter", (72, 64), supersample=1)
        with monkeypatch.context() as m:  # only the moved pixels, no full render
            m.setattr(R, "render", None)
            got = render_pose(pose, base, img, "three_quarter")
        assert np.array_equal(got, ref) and not np.array_equal(got, img)
    # nothing moved: the same image; the framing changed: a full render
    assert np.array_equal(render_pose(meshes(s.vertices, bv), base, img, "three_quarter"), img)
    far = meshes(sv * 1.2, bv)
    assert np.array_equal(render_pose(far, base, img, "three_quarter"),
                          render(far, "three_quarter", (72, 64), supersample=1))
