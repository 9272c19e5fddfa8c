"""Rendered views of mesh scans (adapt/scan/views.py): what is clicked on and detected when the
scan is a mesh without a face image."""

from types import SimpleNamespace

import numpy as np
import pytest

from adapt.scan import views
from landmarks import auto


def _rot_y(deg):
    a = np.radians(deg)
    return np.array([[np.cos(a), 0, np.sin(a)], [0, 1, 0], [-np.sin(a), 0, np.cos(a)]])


@pytest.fixture(scope="module")
def head():
    """The default prototype's skin as a textured mesh scan (our own data)."""
    from adapt.pipeline import load_prototype

    p = load_prototype()
    return SimpleNamespace(vertices=np.asarray(p.vertices, float), faces=np.asarray(p.faces, np.int64),
                           uv=np.asarray(p.uv, float), texture=np.asarray(p.texture, np.float32), colors=None,
                           landmarks=p.landmarks())


def test_face_axes_default_and_stated():
    assert np.allclose(views.face_axes(None), np.eye(3))
    R = views.face_axes({"up": [0, 0, 1], "front": [0, -1, 0]})
    assert np.allclose(R @ [0, 0, 1], [0, 1, 0]) and np.allclose(R @ [0, -1, 0], [0, 0, 1])
    assert np.isclose(np.linalg.det(R), 1.0)


def test_bad_axes_are_one_line_errors():
    from headfit.errors import HeadfitError

    with pytest.raises(HeadfitError, match="parallel"):
        views.face_axes({"up": [0, 1, 0], "front": [0, 2, 0]})
    with pytest.raises(HeadfitError, match="3-vectors"):
        views.face_axes({"up": [0, 1]})


def test_view_points_lift_back_onto_the_mesh(head):
    view = views.mesh_view(head, {}, yaw=20.0, size=(384, 384))
    assert not view.shaded and view.image.shape == (384, 384, 3)
    names = ["right_eye_outer", "left_eye_inner", "upper_lip_top", "ibug31", "ibug58"]
    xy, _ = view.camera.project(np.array([head.landmarks[n] for n in names]) @ view.to_view.T, 384, 384)
    pts, _ = views.lift_on_view(head, view, {n: tuple(p) for n, p in zip(names, xy)})
    err = [np.linalg.norm(pts[n] - head.landmarks[n]) for n in names]
    assert max(err) < 1.0, err


def test_a_turned_scan_with_inward_faces_in_its_own_axes(head):
    # the same head stored lying on its back, facing -y, triangles wound inwards
    R = views.face_axes({"up": [0, 0, 1], "front": [0, -1, 0]})
    turned = SimpleNamespace(vertices=head.vertices @ R, faces=head.faces[:, ::-1], uv=head.uv,
                             texture=head.texture, colors=None)
    meta = {"up": [0, 0, 1], "front": [0, -1, 0]}
    view = views.mesh_view(turned, meta, size=(384, 384))
    n = "ibug31"
    xy, _ = view.camera.project((head.landmarks[n] @ R) @ view.to_view.T[None], 384, 384)
    pts, _ = views.lift_on_view(turned, view, {n: tuple(xy[0])})
    assert np.linalg.norm(pts[n] - head.landmarks[n] @ R) < 1.0


def test_a_colourless_mesh_is_shaded():
    import trimesh

    s = trimesh.creation.icosphere(3, radius=90.0)
    view = views.mesh_view(SimpleNamespace(vertices=s.vertices, faces=s.faces, uv=None, texture=None, colors=None),
                           size=(64, 64))
    assert view.shaded
    centre = view.image[28:36, 28:36].astype(float)
    assert np.ptp(centre[..., 0] - centre[..., 2]) < 3  # grey


@pytest.mark.skipif(not auto.available(), reason=auto.INSTALL_HINT)
def test_detector_finds_the_face_of_a_turned_mesh(head):
    turned = SimpleNamespace(vertices=head.vertices @ _rot_y(40.0).T, faces=head.faces, uv=head.uv,
                             texture=head.texture, colors=None)
    pts, info = views.suggest_on_mesh(turned, {})
    truth = {n: p @ _rot_y(40.0).T for n, p in head.landmarks.items()}
    err = [np.linalg.norm(pts[n] - truth[n]) for n in ("right_eye_outer", "left_eye_outer", "upper_lip_top", "ibug31")]
    assert info["views"] and max(err) < 6.0, (info, err)


def _mesh_scan(folder, head, colours=True):
    """A mesh scan folder of our own head: an OBJ (+ texture) and scan.json."""
    import json

    from adapt.scan.rangeio import write_mesh_obj

    folder.mkdir(parents=True)
    write_mesh_obj(folder / "head.obj", head.vertices, head.faces, uv=head.uv if colours else None,
                   texture=head.texture if colours else None)
    (folder / "scan.json").write_text(json.dumps({"units": "mm", "range": "head.obj"}))
    return folder


def test_click_session_on_a_mesh_scan_clicks_its_front_view(tmp_path, head):
    from adapt.click.session import ClickSession
    from landmarks.io import read_landmarks

    d = _mesh_scan(tmp_path / "mesh", head)
    assert views.clicked_on_view(d)
    sess = ClickSession([d], suggest=False)
    try:
        info = sess.scan(0)
        view = sess._view(0)[0]
        assert (info["width"], info["height"]) == view.size
        names = ["right_eye_outer", "upper_lip_top"]
        xy, _ = view.camera.project(np.array([head.landmarks[n] for n in names]) @ view.to_view.T, *view.size)
        got = sess.lift(0, {n: list(p) for n, p in zip(names, xy)})["points"]
        for n in names:
            assert got[n]["ok"] and np.linalg.norm(np.array(got[n]["point"]) - head.landmarks[n]) < 1.0
        sess.save(0, {n: list(p) for n, p in zip(names, xy)})
    finally:
        sess.server.server_close()
    lm = read_landmarks(d / "landmarks.json")
    assert lm.image == views.VIEW_IMAGE and lm.extra["view"]["size"] == list(view.size)


def test_adapt_a_mesh_scan_clicked_on_its_view(tmp_path, head):
    """Clicks saved on the front view (as the clicking page saves them) adapt a mesh scan; a
    colourless one keeps the prototype's skin in a tone scan.json can set, and says so."""
    import json

    from adapt.pipeline import adapt_scan
    from landmarks.io import Landmarks, write_landmarks
    from landmarks.names import REQUIRED

    for colours in (True, False):
        d = _mesh_scan(tmp_path / f"mesh{colours}", head, colours=colours)
        if not colours:
            meta = json.loads((d / "scan.json").read_text())
            (d / "scan.json").write_text(json.dumps({**meta, "skin_tone": "#c08060"}))
        view = views.mesh_view(SimpleNamespace(vertices=head.vertices, faces=head.faces, uv=None, texture=None,
                                               colors=None), {})
        names = list(REQUIRED) + ["ibug31", "ibug09", "ibug58"]
        xy, _ = view.camera.project(np.array([head.landmarks[n] for n in names]) @ view.to_view.T, *view.size)
        write_landmarks(d / "landmarks.json", Landmarks(image=views.VIEW_IMAGE, points={n: tuple(p) for n, p in
                                                                                          zip(names, xy)},
                                                        extra={"view": {"yaw": 0.0, "size": list(view.size)}}))
        rep = adapt_scan(d, tmp_path / f"out{colours}", preview=False)
        assert rep["landmark_residual_mean_mm"] < 2.0
        grey = [w for w in rep["warnings"] if "no colour" in w]
        assert bool(grey) is (not colours), rep["warnings"]
        if not colours:
            assert "0.75, 0.50, 0.38" in grey[0]


@pytest.mark.skipif(not auto.available(), reason=auto.INSTALL_HINT)
def test_a_colourless_mesh_scan_adapts_fully_automatically(tmp_path, head):
    from adapt.pipeline import adapt_scan

    d = _mesh_scan(tmp_path / "grey", head, colours=False)
    rep = adapt_scan(d, tmp_path / "out", auto_landmarks=True, preview=False)
    assert any("shaded views" in w for w in rep["warnings"]), rep["warnings"]
    from landmarks.names import REQUIRED

    # the eye corners and the lip top land where the detector put them (its jaw contour, an
    # outline in the picture, is not expected to)
    res = rep["landmark_residuals_mm"]
    assert rep["counts"]["flipped"] == 0 and max(res[n] for n in REQUIRED) < 3.0, res


@pytest.mark.skipif(not auto.available(), reason=auto.INSTALL_HINT)
def test_landmarks_suggest_on_a_mesh_scan_then_adapt(tmp_path, head, capsys):
    from adapt.cli import main
    from adapt.pipeline import adapt_scan
    from landmarks.io import read_landmarks

    d = _mesh_scan(tmp_path / "mesh", head)
    assert main(["landmarks", "suggest", str(d)]) == 0
    assert "rendered front view" in capsys.readouterr().out
    lm = read_landmarks(d / "landmarks.json")
    assert lm.image == views.VIEW_IMAGE and "right_eye_outer" in lm.points
    rep = adapt_scan(d, tmp_path / "out", preview=False)
    assert rep["counts"]["flipped"] == 0


def test_face_like_refuses_a_face_seen_from_behind(head):
    """The prototype's own landmarks are a face; the same points with the nose pushed through
    to the back (what lifting gives when the detector takes a hollow mask for a face), or the
    eyes run together (a detection on the scan's edge), are not."""
    lm = {n: np.asarray(p, float) for n, p in head.landmarks.items()}
    assert views.face_like(lm)
    c = 0.5 * (lm["right_eye_outer"] + lm["left_eye_outer"])
    hollow = {**lm, "ibug31": lm["ibug31"] - np.array([0, 0, 2 * (lm["ibug31"][2] - c[2])])}
    assert not views.face_like(hollow)
    squeezed = {**lm, "left_eye_outer": lm["right_eye_outer"] + np.array([5.0, 0, 0])}
    assert not views.face_like(squeezed)
    turned = {n: _rot_y(70) @ p for n, p in lm.items()}  # a pose does not matter
    assert views.face_like(turned)
