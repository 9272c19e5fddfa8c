"""The scan's relief as a tangent-space normal map (adapt.export.normalmap) and where it goes."""

from __future__ import annotations

import numpy as np
import pytest

from adapt.export import normalmap as nm
from adapt.fit.intersect import TargetIntersector

LAM, AMP = 8.0, 0.4  # a sinusoidal ridge: 8 mm wavelength, 0.4 mm amplitude (slope up to 17°)


def grid(n, side=100.0):
    """An n×n vertex grid over [0, side]² at z = 0 with uv = xy / side."""
    g = np.linspace(0.0, 1.0, n)
    uv = np.column_stack([np.tile(g, n), np.repeat(g, n)])
    q = np.arange(n * (n - 1)).reshape(n - 1, n)[:, :n - 1].ravel()
    faces = np.concatenate([np.column_stack([q, q + 1, q + n + 1]), np.column_stack([q, q + n + 1, q + n])])
    return np.column_stack([uv * side, np.zeros(len(uv))]), faces, uv


def texel_xy(shape, flip_u=False, flip_v=False, side=100.0):
    """The skin's (x, y) under each texel centre of a :func:`grid` skin baked with flipped uv."""
    H, W = shape
    ys, xs = np.mgrid[0:H, 0:W]
    u, v = (xs + 0.5) / W, 1 - (ys + 0.5) / H
    return (1 - u if flip_u else u) * side, (1 - v if flip_v else v) * side


def test_flat_scan_gives_a_flat_map():
    V, F, uv = grid(21)
    SV, SF, _ = grid(101)
    for tilt in (0.0, 0.05):  # parallel, and tilted by 3°: a low frequency the map must not carry
        S = SV + np.column_stack([np.zeros((len(SV), 2)), 1.0 + tilt * (SV[:, 0] - 50)])
        nmap, info = nm.bake(V, F, uv, TargetIntersector(S, SF), (256, 256), spacing=1.0)
        assert info["hit_texels"] > 0.5 * 256 * 256
        assert np.abs(nmap - [0, 0, 1]).max() < 2e-3, tilt
        assert (nm.decode(nm.encode(nmap))[..., 2] > 0.999).all()


@pytest.mark.parametrize("axis", [0, 1])
@pytest.mark.parametrize("flip_u,flip_v", [(False, False), (True, False), (False, True)])
def test_ridge_tilts_the_map_the_right_way(axis, flip_u, flip_v):
    V, F, uv = grid(21)
    u = uv.copy()
    if flip_u:
        u[:, 0] = 1 - u[:, 0]
    if flip_v:
        u[:, 1] = 1 - u[:, 1]
    SV, SF, _ = grid(301)
    SV[:, 2] = AMP * np.sin(2 * np.pi * SV[:, axis] / LAM)
    nmap, info = nm.bake(V, F, u, TargetIntersector(SV, SF), (512, 512), spacing=1 / 3)
    got = nm.decode(nm.encode(nmap))
    # the tangent frame: T along +u, B along +v; on this skin +u is ±x and +v is ±y
    world_x = got[..., 0] * (-1 if flip_u else 1)
    world_y = got[..., 1] * (-1 if flip_v else 1)
    xy = texel_xy(nmap.shape[:2], flip_u, flip_v)
    slope = 2 * np.pi * AMP / LAM * np.cos(2 * np.pi * xy[axis] / LAM)
    want = -slope / np.sqrt(1 + slope ** 2)  # a ridge's flank rising along +x tilts its normal to −x
    inner = (slice(80, -80), slice(80, -80))  # away from the feathered border
    along, across = (world_x, world_y) if axis == 0 else (world_y, world_x)
    steep = np.abs(want[inner]) > 0.15
    assert steep.sum() > 1000
    assert (np.sign(along[inner][steep]) == np.sign(want[inner][steep])).mean() > 0.99
    np.testing.assert_allclose(along[inner], want[inner], atol=0.06)  # a piecewise-linear scan, 8 bits
    assert np.abs(across[inner]).max() < 0.03
    assert info["tilt_p95_deg"] > 10


def test_no_valid_hit_is_flat_and_the_border_is_feathered():
    V, F, uv = grid(21)
    SV, SF, _ = grid(201)
    SV[:, 2] = AMP * np.sin(2 * np.pi * SV[:, 0] / LAM)
    target = TargetIntersector(SV, SF)
    far = TargetIntersector(SV + [0, 0, 2 * nm.MAX_DISTANCE_MM], SF)
    nmap, info = nm.bake(V, F, uv, far, (256, 256), spacing=0.5)
    assert info["hit_texels"] == 0 and np.abs(nmap - [0, 0, 1]).max() == 0
    # the scan's right half is a hole fill: flat there, relief on the left, fading between
    synthetic = SV[:, 0] > 50
    nmap, info = nm.bake(V, F, uv, target, (256, 256), spacing=0.5, synthetic=synthetic)
    x, _ = texel_xy(nmap.shape[:2])
    tilt = 1 - nmap[..., 2]
    assert tilt[x > 51].max() == 0
    assert tilt[(x > 10) & (x < 40)].max() > 0.02
    # no step at the border: the tilt 1 mm inside it is a small part of the tilt deep inside
    near = (x > 48) & (x < 49.5)
    assert tilt[near].max() < 0.25 * tilt[(x > 10) & (x < 40)].max()
    # grazing hits (a scan surface seen edge-on) are dropped too
    side = TargetIntersector(np.column_stack([SV[:, 0], np.zeros(len(SV)), SV[:, 1] / 100 - 0.5]), SF)
    _, info = nm.bake(V, F, uv, side, (256, 256), spacing=0.5)
    assert info["hit_texels"] == 0


def test_tangents_are_a_frame_and_mirrored_charts_flip_w():
    V, F, uv = grid(11)
    t = nm.tangents(V, F, uv)
    np.testing.assert_allclose(t[:, :3], np.tile([1.0, 0, 0], (len(V), 1)), atol=1e-12)
    assert (t[:, 3] == 1).all()
    m = uv.copy()
    m[:, 0] = 1 - m[:, 0]
    tm = nm.tangents(V, F, m)
    np.testing.assert_allclose(tm[:, :3], np.tile([-1.0, 0, 0], (len(V), 1)), atol=1e-12)
    assert (tm[:, 3] == -1).all()  # cross(N, T) · w still points along +v (+y)
    import prototype

    p = prototype.load_default()
    tp = nm.tangents(p.vertices, p.faces, p.uv)
    from headfit.triangles import vertex_normals

    n = vertex_normals(p.vertices, p.faces)
    np.testing.assert_allclose(np.linalg.norm(tp[:, :3], axis=1), 1, atol=1e-9)
    assert np.abs(np.einsum("ij,ij->i", n, tp[:, :3])).max() < 1e-9
    assert set(np.unique(tp[:, 3])) <= {-1.0, 1.0}


@pytest.fixture(scope="module")
def proto():
    import prototype

    return prototype.load_default()


def test_ridge_on_the_prototypes_face(proto):
    """The prototype's skin as the head, the prototype subdivided plus a ridge as the scan: on
    its real charts, the map's normals turned back to 3D tilt down each flank of the ridge."""
    import trimesh

    from adapt.export.texture import texel_map
    from headfit.triangles import vertex_normals

    V, F, uv = np.asarray(proto.vertices, float), np.asarray(proto.faces), np.asarray(proto.uv, float)
    # Loop's smooth subdivision: a linear one keeps the coarse facets, relief the map would carry
    SV, SF = trimesh.remesh.subdivide_loop(V, F, iterations=2)
    SN = vertex_normals(SV, SF)
    N = vertex_normals(V, F)
    tang = nm.tangents(V, F, uv, N)
    for axis in (0, 1):
        h = AMP * np.sin(2 * np.pi * SV[:, axis] / LAM) * (SN[:, 2] > 0.5)
        nmap, info = nm.bake(V, F, uv, TargetIntersector(SV + h[:, None] * SN, SF), (2048, 2048),
                             select=proto.masks["face"])
        assert info["work_size"][0] < 2048  # baked at the scan's sampling, not the atlas's
        H, W = nmap.shape[:2]
        tri, bary, _ = texel_map(uv, F, (H, W))
        idx = np.flatnonzero(tri.ravel() >= 0)
        ft, b = F[tri.ravel()[idx]], bary.reshape(-1, 3)[idx]
        n = np.einsum("kj,kjc->kc", b, N[ft])
        n /= np.linalg.norm(n, axis=1, keepdims=True)
        t = np.einsum("kj,kjc->kc", b, tang[ft, :3])
        t -= n * np.einsum("ij,ij->i", n, t)[:, None]
        t /= np.linalg.norm(t, axis=1, keepdims=True)
        bt = np.cross(n, t) * np.where(tang[ft, 3].sum(1) < 0, -1, 1)[:, None]
        m = nm.decode(nm.encode(nmap)).reshape(-1, 3)[idx]
        tilt = m[:, :1] * t + m[:, 1:2] * bt + m[:, 2:] * n - n  # the map's turn of the skin's normal
        P = np.einsum("kj,kjc->kc", b, V[ft])
        slope = np.cos(2 * np.pi * P[:, axis] / LAM)
        sel = (n[:, 2] > 0.9) & (np.abs(slope) > 0.7) & (m[:, 2] < 0.99)
        assert sel.sum() > 500
        assert (np.sign(tilt[sel, axis]) == -np.sign(slope[sel])).mean() > 0.95, axis


def test_obj_says_its_units_and_the_mtl_names_the_map(tmp_path, proto):
    from adapt.export.outputs import write_obj
    from adapt.head import Head

    head = Head.from_prototype(proto)
    files = write_obj(head, tmp_path, units="m")
    obj = (tmp_path / "head.obj").read_text().splitlines()[:3]
    mtl = (tmp_path / "head.mtl").read_text()
    assert any("units: millimetres (scan units m" in line for line in obj)
    assert "units: millimetres" in mtl.splitlines()[1]
    assert "head_normal.png" not in files and "norm " not in mtl
    head.normal_map = nm.encode(np.tile(np.float32([0.1, 0, 0.995]), (64, 64, 1)))
    files = write_obj(head, tmp_path / "n" if (tmp_path / "n").mkdir() is None else None)
    mtl = (tmp_path / "n" / "head.mtl").read_text().splitlines()
    assert "norm head_normal.png" in mtl and "bump head_normal.png" in mtl
    assert "head_normal.png" in files
    import cv2

    back = cv2.imread(str(tmp_path / "n" / "head_normal.png"))[..., ::-1]
    np.testing.assert_array_equal(back, head.normal_map)
    assert b"written by headfit" in (tmp_path / "n" / "head_normal.png").read_bytes()


def test_cli_flag():
    import argparse

    from adapt.cli import adapt as cli_adapt

    ap = argparse.ArgumentParser()
    cli_adapt.register(ap.add_subparsers())
    assert ap.parse_args(["adapt", "S", "-o", "O"]).normal_map is True
    assert ap.parse_args(["adapt", "S", "-o", "O", "--no-normal-map"]).normal_map is False
