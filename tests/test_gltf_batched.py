"""The glTF writer's batched shortcuts give, bit for bit, what their one-at-a-time forms give."""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np
import pytest

sys.path.insert(0, str(Path(__file__).parent))
from standin_head import standin_head  # noqa: E402

from adapt.export import clips, glb, glb_read, gltf, morphs, png, rig_targets  # noqa: E402


@pytest.fixture(scope="module")
def real():
    try:
        import prototype
        from adapt.head import Head

        h = Head.from_prototype(prototype.load_default())
    except (ImportError, AttributeError, FileNotFoundError):
        pytest.skip("no default prototype")
    return h, h.bound_rig()


def _random_weights(controls, count, seed=0):
    rng = np.random.default_rng(seed)
    out = [{}, {"jaw": 0.4}, {"blink_L": 1.0, "jaw_open": 1.0, controls[0]: 0.7}]
    for _ in range(count):
        cs = rng.choice(controls, size=rng.integers(1, 6), replace=False)
        out.append({str(c): float(rng.uniform(-1.0, 1.5)) for c in cs})
    return out


def test_deform_many_is_deform_bit_for_bit(real):
    h, b = real
    W = _random_weights(h.rig.controls, 80)
    for lod in (5, 2, 0):
        D = b.deform_many(W, lod=lod)
        assert D.shape == (len(W), len(h.vertices), 3)
        for i, w in enumerate(W):
            assert np.array_equal(D[i], b.deform(w, lod=lod)), (lod, w)
    assert b.deform_many([]).shape == (0, len(h.vertices), 3)


def test_part_transforms_many_is_part_transforms_bit_for_bit(real):
    h, b = real
    W = _random_weights(h.rig.controls, 80, seed=1)
    for w, T in zip(W, b.part_transforms_many(W)):
        ref = b.part_transforms(w)
        assert T.keys() == ref.keys()
        for k in ref:
            assert np.array_equal(T[k], ref[k]), (k, w)


def test_normal_deltas_many_is_one_call_per_target(real):
    h, _ = real
    rest, faces = np.asarray(h.vertices, float), np.asarray(h.faces)
    nd = morphs.NormalDeltas(rest, faces)
    rng = np.random.default_rng(2)
    D = np.zeros((6, len(rest), 3))
    for k, count in enumerate((0, 1, 30, 400, len(rest), 30)):
        idx = rng.choice(len(rest), count, replace=False)
        D[k, idx] = rng.normal(scale=1.5, size=(count, 3))
    D[5, idx[:5], 1] = -0.0  # signed zeros do not move a row
    for targets in (None, [4, 1, 3]):
        ks = range(len(D)) if targets is None else targets
        k, v, vals = nd.many(D, targets=targets)
        for pos, t in enumerate(ks):
            # the one-target form, written out as before the batched version existed
            d = D[t]
            moved = morphs.rowmax_abs(d) > 0
            want = np.zeros_like(rest)
            if moved.any():
                fi = np.flatnonzero(moved[faces[:, 0]] | moved[faces[:, 1]] | moved[faces[:, 2]])
                vv = rest + d
                tri = faces[fi]
                fn = np.cross(vv[tri[:, 1]] - vv[tri[:, 0]], vv[tri[:, 2]] - vv[tri[:, 0]])
                vi = np.unique(tri)
                vn = (nd.vn + nd._scatter(fi, fn - nd.fn[fi]))[vi]
                want[vi] = vn / np.maximum(np.linalg.norm(vn, axis=1, keepdims=True), 1e-300) - nd.n0[vi]
            got = np.zeros_like(rest)
            got[v[k == pos]] = vals[k == pos]
            assert np.array_equal(got, want), t


def test_moved_rows_and_duplicates():
    rng = np.random.default_rng(3)
    D = np.zeros((5, 50, 3))
    D[0, 3] = [0.0, -0.0, 0.0]  # signed zeros: not moved
    D[1, 4, 2] = 1e-300
    D[2, 7] = rng.normal(size=3)
    D[3] = D[2]  # a duplicate
    D[4, 9, 0] = -2.0
    want = morphs.rowmax_abs3(D) > 0
    assert np.array_equal(morphs.moved_rows(D), want)
    assert list(morphs.first_duplicates(D, want)) == [0, 1, 2, 2, 4]
    D[4, 10] = [np.nan, 0.0, 0.0]  # NaN: what rowmax_abs says (not moved), not "nonzero"
    assert np.array_equal(morphs.moved_rows(D), morphs.rowmax_abs3(D) > 0)


def test_frame_arrays_match_frame_state_one_by_one(real):
    h, b = real
    rx = rig_targets.rig_export(h, b)
    frames = [{c: float(w) for c, w in f.items() if c in h.rig.controls}
              for f in clips.expression_track(rx.expressions["surprise"])[1][::5]]
    frames += [{"jaw_open": 0.3, "gaze_yaw": -0.4}, {}, {"jaw_open": 0.3, "gaze_yaw": -0.4}]
    table = clips.FrameTable(frames)
    mw, keys, tau, q = clips.frame_arrays(b, rx, frames, {}, table)
    for f, w in enumerate(frames):
        mw1, nodes = clips.frame_state(h, b, rx, w)
        assert np.array_equal(mw[f], mw1)
        for i, key in enumerate(keys):
            assert np.array_equal(tau[f, i], nodes[key][0]) and np.array_equal(q[f, i], nodes[key][1])


def test_write_glb_summary_is_the_files(tmp_path):
    h = standin_head()
    p = tmp_path / "h.glb"
    assert gltf.write_glb(h, p) == glb_read.read_glb_summary(p)


def test_png_cache_gives_the_encoding_of_the_content():
    img = np.zeros((8, 8, 3), np.float32)
    img[2:5] = (0.2, 0.5, 0.9)
    a = png.texture_png(img)
    assert a == png.encode_png(img)
    img[0, 0] = 1.0  # the same array, changed: a new encoding
    b = png.texture_png(img)
    assert b != a and b == png.encode_png(img)


def test_writer_is_deterministic_and_repeatable_in_one_process():
    # second write of the same head in a warm process (tracks and PNGs cached): same bytes
    h = standin_head()
    assert gltf.build_glb(h) == gltf.build_glb(h)


def test_rotated_rows_are_all_the_rotations_move(real):
    # the cross terms are evaluated on these rows only: elsewhere a pose is its muscles' pose
    h, b = real
    muscles = {m.name for m in h.rig.muscles}
    for w in _random_weights(h.rig.controls, 60, seed=4):
        rows = b.rotated_rows(w)
        off = np.ones(len(h.vertices), bool)
        off[rows] = False
        only_muscles = {c: v for c, v in w.items() if c in muscles}
        assert np.array_equal(b.deform(w)[off], b.deform(only_muscles)[off]), w


def test_deform_rows_is_deform_many_rows_bit_for_bit(real):
    h, b = real
    W = _random_weights(h.rig.controls, 60, seed=5)
    rng = np.random.default_rng(5)
    moved_by_rotations = np.unique(np.concatenate([b.rotated_rows(w) for w in W]))
    rows = np.union1d(moved_by_rotations, rng.choice(len(h.vertices), 200, replace=False))
    for lod in (5, 2, 0):
        assert np.array_equal(b.deform_rows(W, rows, lod=lod), b.deform_many(W, lod=lod)[:, rows]), lod
    assert b.deform_rows([], rows).shape == (0, len(rows), 3)
    lid = {"blink_L": 1.0}
    with pytest.raises(ValueError):  # a rotated vertex left out
        b.deform_rows([lid], b.rotated_rows(lid)[1:])


def test_moved_rows_each_is_moved_rows_of_the_stack():
    rng = np.random.default_rng(6)
    D = np.zeros((5, 40, 3))
    D[0, 3] = [0.0, -0.0, 0.0]  # signed zeros: not moved
    D[1, 4, 2] = 1e-300
    D[2, rng.choice(40, 9, replace=False)] = rng.normal(size=(9, 3))
    D[4, 10] = [np.nan, 0.0, 0.0]
    D[4, 11] = [0.0, 2.0, 0.0]
    sums, moved, k, v, vals = morphs.moved_rows_each(list(D), 40)
    assert np.array_equal(moved, morphs.rowmax_abs3(D) > 0)
    kk, vv = np.divmod(np.flatnonzero(moved), 40)
    assert np.array_equal(k, kk) and np.array_equal(v, vv)
    assert np.array_equal(vals, D.reshape(-1, 3)[kk * 40 + vv])


def test_rig_export_deltas_stack_on_demand():
    assert rig_targets.RigExport().deltas is None  # as the plain dataclass field was
    rx = rig_targets.RigExport(deltas=np.zeros((0, 4, 3)), jaw_weights=np.zeros(4))
    assert rx.deltas.shape == (0, 4, 3) and rx.target_deltas == []
    parts = [np.full((4, 3), float(i)) for i in range(3)]
    rx.deltas = parts  # a list: kept as is, stacked when read
    assert rx.target_deltas[1] is parts[1]
    assert np.array_equal(rx.deltas, np.stack(parts))
    rx.deltas = np.ones((2, 4, 3))  # an array: its rows are the targets
    assert len(rx.target_deltas) == 2 and np.array_equal(rx.target_deltas[0], np.ones((4, 3)))


def test_morph_many_is_morph_rows_one_by_one():
    rng = np.random.default_rng(7)
    n = 50
    rows = []
    for count in (0, 3, 20, 45, 7):  # none, sparse, sparse, dense, sparse
        nz = np.sort(rng.choice(n, count, replace=False)).astype(np.uint32)
        vals = rng.normal(size=(count, 3)).astype(np.float32)
        rows.append((nz, vals, vals.min(0) if count and count % 2 else None, vals.max(0) if count and count % 2 else None))
    for sparse in (True, False):
        one, many = glb.GlbBuilder(), glb.GlbBuilder()
        for b in (one, many):
            b.view(b"xyz")  # an unaligned start
        want = [one.morph_rows(*r[:2], n, sparse, *r[2:]) for r in rows]
        assert many.morph_many(rows, n, sparse) == want
        assert many.g == one.g and many.bin.getvalue() == one.bin.getvalue()


def test_texture_bytes_by_bands_are_the_whole_image_conversion():
    rng = np.random.default_rng(8)
    for shape in ((37, 5, 3), (70, 9, 4), (1, 3, 3)):
        img = rng.uniform(-0.2, 1.2, shape).astype(np.float32)
        img.flat[::7] = 0.5  # exact ties round to even
        x = np.rint(np.asarray(img, float) * 255)
        want = np.ascontiguousarray(np.clip(x, 0, 255).astype(np.uint8)[..., 2::-1])
        assert np.array_equal(png.bgr8(img, rows=16), want), shape
