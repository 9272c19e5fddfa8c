"""``headfit demo`` end to end, and the rig carried over to adapted heads of the real prototype."""

import json

import numpy as np
import pytest

from adapt.fit.global_align import apply

prototype = pytest.importorskip("prototype")


@pytest.fixture(scope="module")
def proto():
    return prototype.load_default()


@pytest.fixture(scope="module")
def demo(tmp_path_factory, proto):
    from adapt.cli import main

    out = tmp_path_factory.mktemp("demo") / "OUT"
    code = main(["demo", "-o", str(out)])
    return code, out


def test_demo_writes_everything(demo, capsys):
    code, out = demo
    assert code == 0
    head = out / "head"
    for f in ("head.glb", "head.obj", "head.mtl", "head_texture.jpg", "rig.json", "landmarks3d.json",
              "report.json", "preview.png"):
        assert (head / f).is_file(), f
    assert (out / "scan" / "landmarks.json").is_file()
    rep = json.loads((head / "report.json").read_text())
    assert rep["counts"]["flipped"] == 0
    assert rep["counts"]["fitted"] > 1000


def test_demo_head_is_not_the_prototype_and_is_recovered(demo, proto):
    """The scanned head differs from the prototype; the adapted landmarks land on its truth."""
    from adapt.demo import random_identity

    ident = random_identity(proto, 0)
    d = np.linalg.norm(ident(proto.vertices) - proto.vertices, axis=1)
    assert d.max() > 5.0
    _, out = demo
    l3 = json.loads((out / "head" / "landmarks3d.json").read_text())
    gt = json.loads((out / "scan" / "gt.json").read_text())["points"]
    assert l3["frame"] == "scan" and l3["units"] == "mm"
    assert set(proto.landmarks()) == set(l3["points"])
    err = [np.linalg.norm(np.subtract(l3["points"][n], gt[n])) for n in gt]
    assert len(err) >= 5 and np.mean(err) < 3.0, err


def test_similarity_copy_with_rig(proto):
    """Real prototype: a similarity-transformed copy is recovered to 1e-6, rig included."""
    from scipy.spatial.transform import Rotation

    from adapt.pipeline import adapt_target
    from prototype.facs import controls_for

    R = Rotation.from_euler("xyz", [12, -25, 5], degrees=True).as_matrix()
    s, t = 0.93, np.array([5.0, 30.0, -700.0])

    class T:  # a TargetMesh-like copy, in scan units
        vertices = s * proto.vertices @ R.T + t
        faces = proto.faces
        uv = proto.uv
        texture = proto.texture
        units = "mm"

    pts = {n: s * R @ p + t for n, p in proto.landmarks().items()}
    head = adapt_target(T, pts, proto, "similarity")
    size = np.ptp(T.vertices)
    back = apply(np.linalg.inv(head.scan_to_head), head.vertices)
    assert np.abs(back - T.vertices).max() / size < 1e-6
    # the rig, bound to the adapted head, equals the prototype's rig on the scaled prototype
    ref = proto.rig.bind(s * proto.vertices, proto.faces)
    br = head.bound_rig()
    for side in ("L", "R"):
        np.testing.assert_allclose(br.eye_centres[side], ref.eye_centres[side], atol=1e-6 * size)
    np.testing.assert_allclose(br.jaw_pivot, ref.jaw_pivot, atol=1e-6 * size)
    w = controls_for("surprise")
    np.testing.assert_allclose(br.deform(w), ref.deform(w), atol=1e-6 * size)
    # parts: eyes where the rig's eye centres are, same size as the scaled prototype's
    for side in ("L", "R"):
        ev = head.parts[f"eye_{side}"].vertices
        pv = s * proto.parts[f"eye_{side}"].vertices
        np.testing.assert_allclose(ev, pv, atol=1e-5 * size)


def test_adapted_head_animates(demo, proto):
    """Deforming the adapted head with expressions works at once: no NaN, the mouth opens."""
    from adapt.demo import make_demo_scan  # noqa: F401  (the demo scan is the input)
    from adapt.scan.meshing import build_target
    from adapt.pipeline import adapt_target, read_points
    from adapt.scan.folder import load_scan
    from prototype.facs import controls_for

    _, out = demo
    scan = load_scan(out / "scan")
    tg = build_target(scan)
    pts, _ = read_points(scan, tg)
    head = adapt_target(tg, pts, proto, texture=False)
    br = head.bound_rig()
    # the rig as written to rig.json, bound afresh, pivots the eyes where the head's binding does
    fresh = head.rig.bind(head.vertices, head.faces)
    for s in ("L", "R"):
        np.testing.assert_allclose(fresh.eye_centres[s], br.eye_centres[s], atol=1e-9)
    for ex in ("happiness", "surprise", "anger"):
        v = br.deform(controls_for(ex))
        assert np.isfinite(v).all()
        assert np.abs(v - head.vertices).max() > 0.5
    v = br.deform({"jaw_open": 1.0})
    lm0 = proto.landmarks(head.vertices)
    lm1 = proto.landmarks(v)
    gap0 = lm0["ibug52"][1] - lm0["ibug58"][1]
    gap1 = lm1["ibug52"][1] - lm1["ibug58"][1]
    assert gap1 > gap0 + 3.0  # mouth opens
    T = br.part_transforms({"jaw_open": 1.0})
    assert np.isfinite(T["jaw"]).all()
    # eyes sit in the adapted eye openings: eyeball centre between the eye corners, behind them
    for side, (a, b) in {"R": ("ibug37", "ibug40"), "L": ("ibug43", "ibug46")}.items():
        c = head.parts[f"eye_{side}"].vertices.mean(0)
        mid = 0.5 * (head.landmarks[a] + head.landmarks[b])
        assert abs(c[0] - mid[0]) < 4.0 and abs(c[1] - mid[1]) < 4.0
        assert c[2] < mid[2]
    # teeth stay behind the lips
    upper = head.landmarks["ibug52"]
    assert head.parts["teeth_upper"].vertices[:, 2].max() < upper[2]


def _gaps(V, slit, up, lo):
    """Vertical opening between the upper and lower rim of a slit, across its middle part."""
    u = np.flatnonzero(slit & up & ~lo)
    lw = np.flatnonzero(slit & lo & ~up)
    mid = np.median(V[u, 0])
    half = np.ptp(V[u, 0]) / 2
    out = []
    for i in u[np.abs(V[u, 0] - mid) < 0.7 * half]:
        j = lw[np.argmin(np.abs(V[lw, 0] - V[i, 0]))]
        out.append(V[i, 1] - V[j, 1])
    return np.array(out)


@pytest.mark.parametrize("method", ["paper", "rbf"])
def test_mouth_and_eyelids_stay_open(demo, proto, method):
    from adapt.scan.meshing import build_target
    from adapt.pipeline import adapt_target, read_points
    from adapt.scan.folder import load_scan

    _, out = demo
    scan = load_scan(out / "scan")
    tg = build_target(scan)
    pts, _ = read_points(scan, tg)
    head = adapt_target(tg, pts, proto, method, texture=False)
    m = proto.masks
    pairs = [("mouth_slit", "upper_lip", "lower_lip")]
    pairs += [("eye_opening", f"upper_eyelid_{s}", f"lower_eyelid_{s}") for s in "LR"]
    for slit, up, lo in pairs:
        g0 = _gaps(proto.vertices, m[slit], m[up], m[lo])
        g1 = _gaps(head.vertices, m[slit], m[up], m[lo])
        assert len(g1) >= 3
        assert g1.min() > 0.5 * g0.min() > 0, (slit, up, g1.min(), g0.min())
