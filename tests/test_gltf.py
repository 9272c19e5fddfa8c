"""glTF writer: structure, exact muscle morphs, clips that reproduce the rig, Khronos validator."""

from __future__ import annotations

import json
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

sys.path.insert(0, str(Path(__file__).parent))
from standin_head import standin_head  # noqa: E402

from adapt.export import clips, glb_read, gltf, morphs, poses, rig_targets, rotations  # noqa: E402
from adapt.export.arkit import ARKIT_NAMES  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]
EXPR = {"happiness": {"zygomatic_major_L": 1.0, "zygomatic_major_R": 1.0, "jaw_open": 0.2},
        "surprise": {"frontalis_inner_L": 1.0, "frontalis_inner_R": 1.0, "jaw_open": 0.9, "gaze_pitch": 0.4},
        "anger": {"orbicularis_oris": 1.0, "blink_L": 0.3, "blink_R": 0.3}}


def prototype_head():
    """The real prototype head when prototype.load_default exists, else None."""
    try:
        import prototype
        from adapt.head import Head

        return Head.from_prototype(prototype.load_default())
    except (ImportError, AttributeError, FileNotFoundError):
        return None


@pytest.fixture(scope="module")
def head():
    return standin_head()


@pytest.fixture(scope="module")
def glb(head, tmp_path_factory):
    p = tmp_path_factory.mktemp("glb") / "head.glb"
    gltf.write_glb(head, p, expressions=EXPR)
    return p


def validator_missing():
    """Why Khronos' glTF-Validator cannot run here, or None."""
    if shutil.which("node") is None:
        return "node not installed"
    if not (ROOT / "node_modules" / "gltf-validator").is_dir():
        return "npm package gltf-validator not installed (run `npm ci` at the repo root)"
    return None


def assert_valid(*paths):
    """For tests whose main subject is something else: 0 validator errors when it can run."""
    if validator_missing() is None:
        for rep in validate(*paths):
            assert rep["errors"] == 0, rep


def validate(*paths):
    """Run Khronos' glTF-Validator; skip when node or the npm package is missing."""
    why = validator_missing()
    if why:
        pytest.skip(why)
    r = subprocess.run(["node", str(ROOT / "tools" / "gltf_validate.mjs"), *map(str, paths)],
                       capture_output=True, text=True, timeout=120)
    reports = [json.loads(line) for line in r.stdout.splitlines() if line.startswith("{")]
    assert len(reports) == len(paths), r.stderr
    return reports


def test_structure_units_and_names(glb, head):
    s = glb_read.read_glb_summary(glb)
    skin = s["meshes"]["skin"]
    assert skin["vertices"] == len(head.vertices) and skin["textured"] and skin["skinned"]
    assert s["asset_extras"]["scale_from_source"] == 0.001 and s["asset_extras"]["units"] == "metres"
    names = skin["target_names"]
    assert len(names) == skin["targets"] == len(set(names))
    assert set(ARKIT_NAMES) <= set(names)
    # one target per muscle and the jaw's corrective
    for m in head.rig.muscles:
        assert m.name in names
    assert "jaw_open_corrective" in names
    for n in ("skull", "jaw", "eye_L", "eye_R", "teeth_lower", "teeth_upper"):
        assert n in s["nodes"]
    assert {"happiness", "anger", "surprise", "demo"} <= set(s["animations"])
    assert skin["sparse_targets"] > 0
    g, b = glb_read.read_glb(glb)
    pos = glb_read.read_accessor(g, b, g["meshes"][0]["primitives"][0]["attributes"]["POSITION"])
    np.testing.assert_allclose(pos, head.vertices * 1e-3, atol=1e-7)  # metres, same axes
    # lower teeth hang under the jaw node, eyes are their own rotating nodes
    nodes = g["nodes"]
    jaw = next(n for n in nodes if n["name"] == "jaw")
    assert any(nodes[c]["name"] == "teeth_lower" for c in jaw["children"])
    extras = nodes[0]["extras"]["headfit"]
    assert [m["name"] for m in extras["muscles"]] == [m.name for m in head.rig.muscles]


def test_validator_zero_errors(glb, head, tmp_path):
    plain = tmp_path / "plain.glb"
    dense = tmp_path / "dense.glb"
    gltf.write_glb(head, plain, morphs=False, animations=False)
    gltf.write_glb(head, dense, sparse=False, expressions=EXPR)
    for rep in validate(glb, plain, dense):
        assert rep["errors"] == 0, rep["messages"]
        assert rep["warnings"] == 0, rep["messages"]


@pytest.mark.parametrize("mtype", ["linear", "sphincter"])
def test_muscle_morph_is_exact(head, glb, mtype):
    bound = head.bound_rig()
    rx = rig_targets.rig_export(head, bound)
    g, b = glb_read.read_glb(glb)
    targets = g["meshes"][0]["primitives"][0]["targets"]
    names = g["meshes"][0]["extras"]["targetNames"]
    muscles = [m for m in head.rig.muscles if m.type == mtype]
    assert muscles
    for m in muscles:
        k = rx.names.index(m.name)
        stored = glb_read.read_accessor(g, b, targets[names.index(m.name)]["POSITION"]) * 1e3  # mm
        for a in (0.3, 1.0, 1.7):
            want = bound.deform({m.name: a})
            assert np.abs(head.vertices + a * rx.deltas[k] - want).max() < 1e-6
            # float32 metres in the file: 1e-7 m = 1e-4 mm is far below visibility
            assert np.abs(head.vertices + a * stored - want).max() < 1e-3


def _pose_from_file(g, b, head, weights, nodes):
    """Evaluate the glb's skin the way a client does: morphs, then linear-blend skinning."""
    prim = g["meshes"][0]["primitives"][0]
    v = glb_read.read_accessor(g, b, prim["attributes"]["POSITION"]).astype(float)
    for w, t in zip(weights, prim["targets"]):
        if w:
            v = v + w * glb_read.read_accessor(g, b, t["POSITION"])
    jw = glb_read.read_accessor(g, b, prim["attributes"]["WEIGHTS_0"])[:, 1].astype(float)
    jaw = next(i for i, n in enumerate(g["nodes"]) if n["name"] == "jaw")
    rest_t = np.array(g["nodes"][jaw]["translation"])
    tr, q = nodes.get(jaw, (rest_t, np.array([0, 0, 0, 1.0])))
    R = rotations.quat_to_matrix(q)
    moved = (v - rest_t) @ R.T + tr  # joint world · inverse bind
    return (v + jw[:, None] * (moved - v)) * 1e3


def _clip_frame(g, b, name, frame):
    anim = next(a for a in g["animations"] if a["name"] == name)
    weights, nodes = None, {}
    for ch in anim["channels"]:
        smp = anim["samplers"][ch["sampler"]]
        out = glb_read.read_accessor(g, b, smp["output"])
        tgt = ch["target"]
        if tgt["path"] == "weights":
            k = len(g["meshes"][0]["primitives"][0]["targets"])
            weights = out.reshape(-1, k)[frame]
        else:
            tr, q = nodes.get(tgt["node"], (None, None))
            if tgt["path"] == "translation":
                tr = out[frame]
            else:
                q = out[frame]
            nodes[tgt["node"]] = (tr, q)
    return weights, nodes


def test_clip_reproduces_rig(head, glb):
    """The surprise clip's peak (jaw 0.9, gaze) evaluated like a client vs the rig itself."""
    g, b = glb_read.read_glb(glb)
    anim = next(a for a in g["animations"] if a["name"] == "surprise")
    times = glb_read.read_accessor(g, b, anim["samplers"][0]["input"])
    times_ref, frames = clips.expression_track(EXPR["surprise"])
    np.testing.assert_allclose(times, times_ref, atol=1e-6)
    bound = head.bound_rig()
    for f in (len(times) // 2, len(times) // 5):
        w, nodes = _clip_frame(g, b, "surprise", f)
        got = _pose_from_file(g, b, head, w, nodes)
        want = bound.deform(frames[f])
        err = np.abs(got - want).max()
        # exact at jaw 0 and 1 (corrective target); in between LBS follows the chord of the arc
        assert err < 0.5, err
        # eye node rotation = the rig's eye transform
        T = bound.part_transforms(frames[f])["eye_L"]
        eye = next(i for i, n in enumerate(g["nodes"]) if n["name"] == "eye_L")
        np.testing.assert_allclose(rotations.quat_to_matrix(nodes[eye][1]), T[:3, :3], atol=1e-5)


def test_jaw_corrective_exact_at_full_open(head, glb):
    g, b = glb_read.read_glb(glb)
    names = g["meshes"][0]["extras"]["targetNames"]
    w = np.zeros(len(names))
    w[names.index("jaw_open_corrective")] = 1.0
    T = head.bound_rig().part_transforms({"jaw_open": 1.0})["jaw"]
    jaw = next(i for i, n in enumerate(g["nodes"]) if n["name"] == "jaw")
    p = np.array(g["nodes"][jaw]["translation"]) * 1e3
    tau = (T[:3, 3] + T[:3, :3] @ p) * 1e-3
    got = _pose_from_file(g, b, head, w, {jaw: (tau, rotations.quat_from_matrix(T[:3, :3]))})
    assert np.abs(got - head.bound_rig().deform({"jaw_open": 1.0})).max() < 1e-3


def test_sparse_and_dense_decode_identically(head, tmp_path):
    a, c = tmp_path / "a.glb", tmp_path / "c.glb"
    gltf.write_glb(head, a, animations=False)
    gltf.write_glb(head, c, animations=False, sparse=False)
    assert_valid(a, c)
    ga, ba = glb_read.read_glb(a)
    gc, bc = glb_read.read_glb(c)
    ta, tc = ga["meshes"][0]["primitives"][0]["targets"], gc["meshes"][0]["primitives"][0]["targets"]
    for x, y in zip(ta, tc):
        np.testing.assert_array_equal(glb_read.read_accessor(ga, ba, x["POSITION"]),
                                      glb_read.read_accessor(gc, bc, y["POSITION"]))
    assert a.stat().st_size < c.stat().st_size


def test_bad_file_is_headfit_error(tmp_path):
    from headfit.errors import HeadfitError

    p = tmp_path / "x.glb"
    p.write_bytes(b"not a glb at all")
    with pytest.raises(HeadfitError, match="x.glb"):
        glb_read.read_glb_summary(p)


def test_prototype_head_validates(tmp_path):
    h = prototype_head()
    if h is None:
        pytest.skip("prototype.load_default() not available yet")
    p = tmp_path / "proto.glb"
    s = gltf.write_glb(h, p)
    skin = s["meshes"]["skin"]
    assert set(ARKIT_NAMES) <= set(skin["target_names"])
    assert any(n.startswith("AU") for n in skin["target_names"])
    for rep in validate(p):
        assert rep["errors"] == 0, rep["messages"]


def test_the_eyeballs_share_one_image_and_are_glossy(tmp_path):
    h = prototype_head()
    if h is None:
        pytest.skip("prototype.load_default() not available yet")
    gltf.write_glb(h, tmp_path / "p.glb")
    g, _ = glb_read.parse_glb((tmp_path / "p.glb").read_bytes())
    mats = {m["name"]: m["pbrMetallicRoughness"] for m in g["materials"]}
    tex = {mats[n]["baseColorTexture"]["index"] for n in ("eye_L", "eye_R")}
    assert len(tex) == 1  # one texture, one image in the file
    assert len(g["images"]) == len({t["source"] for t in g["textures"]})
    assert mats["eye_L"]["roughnessFactor"] < 0.15 < mats["skin"]["roughnessFactor"]


# ---------------------------------------------------------------- the real rig (prototype.rig)

@pytest.fixture(scope="module")
def real(tmp_path_factory):
    from standin_head import rigged_face_head

    h = rigged_face_head()
    p = tmp_path_factory.mktemp("real") / "head.glb"
    gltf.write_glb(h, p)
    return h, p


@pytest.mark.parametrize("mtype", ["linear", "sphincter"])
def test_real_rig_muscle_morphs_exact(real, mtype):
    h, p = real
    bound = h.bound_rig()
    rx = rig_targets.rig_export(h, bound)
    g, b = glb_read.read_glb(p)
    names = g["meshes"][0]["extras"]["targetNames"]
    targets = g["meshes"][0]["primitives"][0]["targets"]
    muscles = [m for m in h.rig.muscles if m.type == mtype]
    assert muscles
    for m in muscles:
        d = rx.deltas[rx.names.index(m.name)]
        assert np.abs(d).max() > 0.1, m.name  # the muscle does move the skin
        stored = glb_read.read_accessor(g, b, targets[names.index(m.name)]["POSITION"]) * 1e3
        for a in (0.25, 1.0, 1.5):
            want = bound.deform({m.name: a})
            assert np.abs(h.vertices + a * d - want).max() < 1e-6
            assert np.abs(h.vertices + a * stored - want).max() < 1e-3


def test_real_rig_all_targets_and_validator(real):
    h, p = real
    s = glb_read.read_glb_summary(p)
    names = s["meshes"]["skin"]["target_names"]
    from prototype.facs import ACTION_UNITS, UNIVERSAL

    assert {rig_targets.au_name(a) for a in ACTION_UNITS} <= set(names)
    assert "AU01" in names and "AU45" in names
    assert set(UNIVERSAL) | {"demo"} <= set(s["animations"])
    g, _ = glb_read.read_glb(p)
    ark = g["nodes"][0]["extras"]["headfit"]["arkit"]
    assert set(ark) == set(ARKIT_NAMES)
    assert not [k for k, v in ark.items() if v["kind"] == "unavailable"]
    synthetic = {k for k, v in ark.items() if v["kind"] == "synthetic"}
    # outside any muscle model: always approximated; the others only while the table lacks them
    assert {"cheekPuff", "tongueOut", "mouthLeft", "mouthRight"} <= synthetic <= {
        "cheekPuff", "tongueOut", "mouthLeft", "mouthRight", "mouthClose", "mouthRollLower", "mouthRollUpper",
        "jawLeft", "jawRight"}
    assert all(v["note"] for v in ark.values())
    for rep in validate(p):
        assert rep["errors"] == 0 and rep["warnings"] == 0, rep["messages"]


def test_real_rig_left_right_split(real):
    """mouthSmileLeft + mouthSmileRight = AU12 (linear muscles), each on its own side."""
    h, _ = real
    rx = rig_targets.rig_export(h)
    d = {n: rx.deltas[rx.names.index(n)] for n in ("mouthSmileLeft", "mouthSmileRight", "AU12")}
    assert np.abs(d["mouthSmileLeft"] + d["mouthSmileRight"] - d["AU12"]).max() < 1e-9
    mag = np.linalg.norm(d["mouthSmileLeft"], axis=1)
    x = h.vertices[:, 0]
    assert mag[x > 5].sum() > 20 * mag[x < -5].sum()  # subject's left is +x
    # eyeBlinkLeft closes the left lid only
    blink = np.linalg.norm(rx.deltas[rx.names.index("eyeBlinkLeft")], axis=1)
    assert blink.max() > 2 and blink[x < 0].max() < 1e-9


def test_real_rig_clips_follow_the_rig(real):
    """Client-style evaluation of every clip vs BoundRig.deform at sampled frames. Each control
    alone is exact at 0, ½ and 1 (muscles everywhere; jaw and lids through their corrective and
    in-between targets) and within 0.05 mm in between; lid × muscle cross targets account for
    the rig turning the lids after the muscles moved them (without them: 2.4 mm on surprise)."""
    h, p = real
    g, b = glb_read.read_glb(p)
    bound = h.bound_rig()
    rx = rig_targets.rig_export(h, bound)
    assert rx.cross_targets
    for name in ("happiness", "surprise", "anger", "demo"):
        frames = (clips.demo_track()[1] if name == "demo" else clips.expression_track(rx.expressions[name])[1])
        worst = 0.0
        for f in range(0, len(frames), 7):
            w, nodes = _clip_frame(g, b, name, f)
            worst = max(worst, np.abs(_pose_from_file(g, b, h, w, nodes) - bound.deform(frames[f])).max())
        assert worst < 0.3, (name, worst)


def test_real_rig_single_controls_nearly_exact(real):
    h, _ = real
    bound = h.bound_rig()
    rx = rig_targets.rig_export(h, bound)
    assert {"jaw_open", "blink_L", "lid_tighten_R"} <= set(rx.inbetween_targets)
    for c in ("jaw_open", "blink_L", "lid_raise_R", "jaw_forward"):
        for w in (0.3, 0.5, 0.8, 1.0):
            mw, nodes = clips.frame_state(h, bound, rx, {c: w})
            v = h.vertices + np.tensordot(mw, rx.deltas, 1)
            tau, q = nodes["jaw"]
            moved = (v - rx.pivots["jaw"]) @ rotations.quat_to_matrix(q).T + tau * 1e3
            got = v + rx.jaw_weights[:, None] * (moved - v)
            err = np.abs(got - bound.deform({c: w})).max()
            assert err < (1e-5 if w in (0.5, 1.0) else 0.05), (c, w, err)


def test_real_rig_round_trip_through_glb(real):
    from adapt.export.animate import head_from_glb

    h, p = real
    back = head_from_glb(p)
    assert back.rig is not None and back.rig.controls == h.rig.controls
    w = {"zygomatic_major_L": 0.7, "jaw_open": 0.4, "blink_R": 1.0}
    np.testing.assert_allclose(back.bound_rig().deform(w), h.bound_rig().deform(w), atol=1e-3)
    assert set(back.landmarks) == set(h.landmarks)


# --- the writer's fast paths agree with the plain computations they replace

def test_normal_deltas_match_full_recomputation():
    from headfit.triangles import vertex_normals

    h = prototype_head()
    if h is None:
        pytest.skip("no default prototype")
    rest, faces = np.asarray(h.vertices, float), np.asarray(h.faces)
    nd = morphs.NormalDeltas(rest, faces)
    rng = np.random.default_rng(0)
    n0 = vertex_normals(rest, faces)
    for k in (0, 1, 40, len(rest)):  # nothing moved, one vertex, a patch, everything
        d = np.zeros_like(rest)
        idx = rng.choice(len(rest), k, replace=False)
        d[idx] = rng.normal(scale=2.0, size=(k, 3))
        want = vertex_normals(rest + d, faces) - n0
        got = nd(d)
        assert np.abs(got - want).max(initial=0) < 1e-12
        ring = np.zeros(len(rest), bool)
        ring[faces[np.isin(faces, idx).any(1)].ravel()] = True
        assert not got[~ring].any()  # beyond the moved vertices' faces: exactly zero


def test_batched_quaternions_match_single_and_identity():
    rng = np.random.default_rng(1)
    Rs = [np.eye(3)]
    for _ in range(20):
        q = rng.normal(size=4)
        Rs.append(rotations.quat_to_matrix(q / np.linalg.norm(q)))
    Rs.append(np.diag([1.0, 1.0, -1.0]) @ Rs[1])  # a reflection: projected to a rotation
    Q = rotations.quats_from_matrices(np.stack(Rs))
    assert np.array_equal(Q[0], [0, 0, 0, 1])
    for R, q in zip(Rs, Q):
        assert np.allclose(q, rotations.quat_from_matrix(R), atol=1e-15)
        assert abs(np.linalg.norm(q) - 1) < 1e-12
    for R, q in zip(Rs[1:-1], Q[1:-1]):
        assert np.allclose(rotations.quat_to_matrix(q), R, atol=1e-9)


def test_cached_frame_states_match_one_by_one(real):
    h, _ = real
    bound = h.bound_rig()
    rx = rig_targets.rig_export(h, bound)
    frames = [{}, {"jaw_open": 0.5}, {"jaw_open": 0.5, "zygomatic_major_L": 0.7}, {"gaze_yaw": -0.3},
              {"jaw_open": 0.5}, {"jaw": 0.25}]
    frames = [{k: v for k, v in f.items() if k in rx.control_targets or k in rx.jaw_controls
               or k in rx.eye_controls or k == "jaw"} for f in frames]
    cache = {}
    batch = clips.frame_states(h, bound, rx, frames, cache)
    for f, (mw, nodes) in zip(frames, batch):
        mw1, nodes1 = clips.frame_state(h, bound, rx, f)
        assert np.array_equal(mw, mw1)
        for key in nodes1:
            assert np.allclose(nodes[key][0], nodes1[key][0], atol=1e-15)
            assert np.allclose(nodes[key][1], nodes1[key][1], atol=1e-15)
        T = poses.part_transforms(bound, f)
        if "jaw" in T and "jaw" in nodes:  # the node pose is the rig's own transform
            R = rotations.quat_to_matrix(nodes["jaw"][1])
            assert np.allclose(R, T["jaw"][:3, :3], atol=1e-7)  # the sqrt formula: ~1e-8
    assert len(cache) < len(frames)  # repeated / jaw-free frames share one evaluation


def test_normal_map_gives_normal_texture_and_tangents(head, tmp_path):
    """A head with a normal map (adapt.export.normalmap): the skin's material names it as its
    normalTexture (a PNG in the file, the map's texels exactly), the skin primitive has unit
    TANGENTs with w = ±1 orthogonal to its NORMALs, and the file validates."""
    import copy

    import cv2

    from adapt.export import normalmap

    h = copy.copy(head)
    rng = np.random.default_rng(0)
    n = rng.normal([0, 0, 4], 1, (64, 64, 3)).astype(np.float32)
    h.normal_map = normalmap.encode(n / np.linalg.norm(n, axis=-1, keepdims=True))
    p = tmp_path / "nm.glb"
    gltf.write_glb(h, p, morphs=False, animations=False)
    g, b = glb_read.read_glb(p)
    prim = g["meshes"][0]["primitives"][0]
    mat = g["materials"][prim["material"]]
    img = g["images"][g["textures"][mat["normalTexture"]["index"]]["source"]]
    assert img["mimeType"] == "image/png"
    view = g["bufferViews"][img["bufferView"]]
    data = bytes(b[view.get("byteOffset", 0):view.get("byteOffset", 0) + view["byteLength"]])
    np.testing.assert_array_equal(cv2.imdecode(np.frombuffer(data, np.uint8), 1)[..., ::-1], h.normal_map)
    t = glb_read.read_accessor(g, b, prim["attributes"]["TANGENT"])
    nrm = glb_read.read_accessor(g, b, prim["attributes"]["NORMAL"])
    assert t.shape == (len(head.vertices), 4)
    np.testing.assert_allclose(np.linalg.norm(t[:, :3], axis=1), 1, atol=1e-5)
    assert np.abs(np.einsum("ij,ij->i", t[:, :3], nrm)).max() < 1e-4
    assert set(np.unique(t[:, 3])) <= {-1.0, 1.0}
    # without a map: neither
    gltf.write_glb(head, tmp_path / "plain.glb", morphs=False, animations=False)
    g2, _ = glb_read.read_glb(tmp_path / "plain.glb")
    assert "TANGENT" not in g2["meshes"][0]["primitives"][0]["attributes"]
    assert all("normalTexture" not in m for m in g2["materials"])
    rep, = validate(p)
    assert rep["errors"] == 0 and rep["warnings"] == 0, rep
