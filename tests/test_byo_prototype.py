"""Bring-your-own prototype: spec format, errors, and the ICT head rigged by the same code."""

import json

import numpy as np
import pytest

from headfit.errors import HeadfitError
from prototype import facs
from prototype.byo import landmark_positions, load_byo
from test_rig import synthetic_face


def write_synthetic_byo(tmp_path, units="cm"):
    v, f, lm = synthetic_face(4)
    scale = {"mm": 1.0, "cm": 0.1}[units]
    lines = [f"v {x * scale:.6f} {y * scale:.6f} {z * scale:.6f}" for x, y, z in v]
    lines += [f"f {a + 1} {b + 1} {c + 1}" for a, b, c in f]
    (tmp_path / "head.obj").write_text("\n".join(lines) + "\n")
    # landmark vertices: the vertex nearest to each canonical landmark
    idx = [int(np.argmin(np.linalg.norm(v - lm[f"ibug{i:02d}"], axis=1))) for i in range(1, 69)]
    spec = {"format": "headfit-byo-prototype", "version": 1, "name": "ellipsoid", "mesh": "head.obj",
            "units": units, "landmark_vertices": idx}
    p = tmp_path / "byo.json"
    p.write_text(json.dumps(spec))
    return p, v, idx


def test_synthetic_byo(tmp_path):
    p, v, idx = write_synthetic_byo(tmp_path)
    proto = load_byo(p)
    assert proto.units == "mm"
    np.testing.assert_allclose(proto.vertices, v, atol=1e-5)  # cm -> mm
    lm = landmark_positions(proto)
    np.testing.assert_allclose(lm["ibug31"], proto.vertices[idx[30]], atol=1e-12)
    assert "right_eye_outer" in lm and "upper_lip_top" in lm
    b = proto.rig.bind(proto.vertices, proto.faces)
    assert np.abs(b.deform(facs.controls_for("happiness")) - proto.vertices).max() > 2


def test_byo_landmark_triangles_follow_the_tie_rule(tmp_path):
    """A landmark vertex lies on every triangle around it; byo takes the lowest-index one, the
    same rule as the default prototype's closest-point landmarks (model.closest_surface_points)."""
    from prototype.model import closest_surface_points

    p, _, idx = write_synthetic_byo(tmp_path)
    proto = load_byo(p)
    names = list(proto.landmark_tri)
    tri = np.array([proto.landmark_tri[n][0] for n in names])
    corner = proto.vertices[proto.faces[tri]]
    pts = np.einsum("ij,ijk->ik", np.array([proto.landmark_tri[n][1] for n in names]), corner)
    around = [np.flatnonzero((proto.faces == proto.faces[t][np.argmax(proto.landmark_tri[n][1])]).any(1))
              for n, t in zip(names, tri)]
    assert all(len(a) > 1 for a in around)  # a real tie for every landmark
    assert tri.tolist() == [int(a.min()) for a in around]
    assert tri.tolist() == closest_surface_points(proto.vertices, proto.faces, pts)[1].tolist()


@pytest.mark.parametrize("edit,match", [
    (lambda s: s.pop("format"), "not a headfit-byo-prototype"),
    (lambda s: s.update(units="furlong"), "units"),
    (lambda s: s.update(landmark_vertices=[1, 2, 3]), "expected 68"),
    (lambda s: s.update(mesh="nope.obj"), "not found"),
    (lambda s: s["landmark_vertices"].__setitem__(3, 10 ** 7), "out of range"),
])
def test_bad_specs(tmp_path, edit, match):
    p, _, _ = write_synthetic_byo(tmp_path)
    spec = json.loads(p.read_text())
    edit(spec)
    p.write_text(json.dumps(spec))
    with pytest.raises(HeadfitError, match=match):
        load_byo(p)


def ict_spec(shared_data, tmp_path):
    ict = shared_data / "ict"
    if not (ict / "generic_neutral_mesh.obj").exists():
        pytest.skip("ICT head not present")
    idx = json.loads((ict / "vertex_indices.json").read_text())["idx_to_landmark_verts"]
    spec = {"format": "headfit-byo-prototype", "version": 1, "name": "ict",
            "mesh": str(ict / "generic_neutral_mesh.obj"), "units": "cm", "keep_vertices": 11248,
            "landmark_vertices": idx}
    p = tmp_path / "ict.json"
    p.write_text(json.dumps(spec))
    return p


def test_ict_head_full_rig(shared_data, tmp_path):
    proto = load_byo(ict_spec(shared_data, tmp_path))
    rig = proto.rig
    assert len(proto.vertices) == 11248
    assert sum(m.type == "linear" for m in rig.muscles) >= 24
    b = rig.bind(proto.vertices, proto.faces)
    lm = landmark_positions(proto)
    at = lambda k: int(np.argmin(np.linalg.norm(proto.vertices - lm[k], axis=1)))  # noqa: E731
    d = {e: b.deform(facs.controls_for(e)) - proto.vertices for e in facs.UNIVERSAL}
    assert d["happiness"][at("ibug49"), 1] > 3 and d["happiness"][at("ibug55"), 1] > 3
    assert d["sadness"][at("ibug49"), 1] < -2
    assert d["surprise"][at("ibug20"), 1] > 3 and d["surprise"][at("ibug58"), 1] < -5
    assert d["anger"][at("ibug22"), 1] < -1
    assert d["disgust"][at("ibug51"), 1] > 1
    # no expression moves the skull: the top of the head stays
    top = int(np.argmax(proto.vertices[:, 1]))
    assert all(np.linalg.norm(x[top]) < 1e-9 for x in d.values())
    # a rendered expression differs visibly from neutral in the face
    from adapt.cli.prototype import render_sheets

    out = tmp_path / "png"
    out.mkdir()
    names = render_sheets(proto, out, size=200)
    assert {"neutral_front.png", "happiness.png", "action_units.png"} <= set(names)
    import cv2

    a = cv2.imread(str(out / "neutral_front.png")).astype(float)
    h = cv2.imread(str(out / "happiness.png")).astype(float)
    assert np.abs(a - h).mean() > 0.5
