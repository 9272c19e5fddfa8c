"""The texture bake (adapt.export.texture): atlas size, the person's own skin in the fill,
invalid colour pixels, the option's errors."""

import subprocess
import sys

import numpy as np
import pytest

from headfit.errors import HeadfitError

SKIN = np.array([0.78, 0.58, 0.47], np.float32)  # the synthetic person's skin
HAIR = np.array([0.12, 0.08, 0.06], np.float32)  # and dark hair (and beard)


@pytest.fixture(scope="module")
def proto():
    import prototype

    return prototype.load_default()


def _head_scan(proto, size=512, shading=True, hair=True):
    """A scan of the prototype in its own atlas layout: ``(scan_uv, image, seen vertices)``.

    The front of the head (z above the ears) is seen; its image is the skin colour, dark hair
    on the scalp and a dark beard on the lower face, and (``shading``) a brightness falling off
    towards the sides as a scanner's light does.
    """
    from adapt.export import texture as tx

    tri, bary, _ = tx.texel_map(proto.uv, proto.faces, (size, size))
    V = np.asarray(proto.vertices, float)
    k = tri >= 0
    pos = np.zeros((size, size, 3))
    pos[k] = np.einsum("nk,nkc->nc", bary[k], V[proto.faces[tri[k]]])
    img = np.broadcast_to(SKIN, (size, size, 3)).copy()
    if shading:
        span = np.ptp(V[:, 0])
        img *= (1.0 - 0.35 * np.clip(np.abs(pos[..., 0]) / (0.5 * span), 0, 1) ** 2)[..., None]
    if hair:
        # a full beard up to the upper lip and hair low on the forehead: more than half of
        # what the scanner sees
        lm = proto.landmarks()
        bad_v = (V[:, 1] < lm["subnasale"][1] + 2) | (V[:, 1] > lm["hairline"][1] - 20)
        hair_t = k & bad_v[proto.faces[np.maximum(tri, 0)]].any(-1)
        img[hair_t] = HAIR
    seen_v = V[:, 2] > np.percentile(V[:, 2], 55)
    scan_uv = np.where(seen_v[:, None], proto.uv, np.nan)
    return scan_uv, img.astype(np.float32), seen_v


def _masks(proto, size, scan_uv):
    """The seen texels and the skin texels of the synthetic head (its own truth, not the bake's)."""
    from adapt.export import texture as tx

    tri, _, _ = tx.texel_map(proto.uv, proto.faces, size)
    ok_v = np.isfinite(scan_uv).all(1)
    seen = (tri >= 0) & ok_v[proto.faces[np.maximum(tri, 0)]].all(-1)
    return tri >= 0, seen


def _lab_mean(rgb):
    from adapt.export import texture as tx

    return tx.to_lab(np.asarray(rgb, float).reshape(-1, 3).mean(0))


def test_the_atlas_has_the_size_asked_for_and_bakes_at_the_size_it_needs(proto):
    from adapt.export import texture as tx

    scan_uv, img, _ = _head_scan(proto, 256)
    for side in (256, 1024):
        atlas, info = tx.bake(proto.uv, proto.faces, scan_uv, img, proto.texture, size=(side, side))
        assert atlas.shape == (side, side, 3) and atlas.dtype == np.float32
        assert info["size"] == [side, side]
    # a 256² image in the atlas's own layout: one pixel per texel of a 256² atlas, so a 1024²
    # one is baked at 256 and interpolated; a 1024² image is baked at full size
    assert info["work_size"] == [256, 256]
    big = np.repeat(np.repeat(img, 4, 0), 4, 1)
    atlas, info = tx.bake(proto.uv, proto.faces, scan_uv, big, proto.texture, size=(1024, 1024))
    assert info["work_size"] == [1024, 1024] and atlas.shape == (1024, 1024, 3)
    # the default is 2048²
    atlas, info = tx.bake(proto.uv, proto.faces, scan_uv, img, None)
    assert atlas.shape == (tx.DEFAULT_ATLAS, tx.DEFAULT_ATLAS, 3) == (2048, 2048, 3)


def test_skin_tone_ignores_hair_beard_and_black_pixels(proto):
    from adapt.export import texture as tx

    scan_uv, img, _ = _head_scan(proto, 512, shading=False)
    img[:, :40] = 0.0  # a band of black (unregistered) pixels, not masked
    _, info = tx.bake(proto.uv, proto.faces, scan_uv, img, proto.texture, size=(512, 512),
                      skin=tx.skin_vertices(proto.masks, len(proto.vertices)))
    de = np.linalg.norm(tx.to_lab(np.array(info["skin_tone"])) - tx.to_lab(SKIN))
    assert de <= 3.0, (info["skin_tone"], de)
    # the per-channel median over every seen vertex (the tone before) is pulled down by the hair
    ok = np.isfinite(scan_uv).all(1)
    naive = np.median(tx.sample(img, scan_uv[ok]), axis=0)
    assert np.linalg.norm(tx.to_lab(naive) - tx.to_lab(SKIN)) > 5.0


def test_the_fill_matches_the_seen_skin_at_the_border(proto):
    """A synthetic head with a known skin colour, dark hair and beard, shaded towards the sides:
    the unseen head is filled in the person's skin, within CIE76 ΔE 5 of the seen skin next to
    the border (measured here, from the synthetic truth, and by the bake itself)."""
    import cv2

    from adapt.export import texture as tx

    size = (512, 512)
    scan_uv, img, _ = _head_scan(proto, 512)
    atlas, info = tx.bake(proto.uv, proto.faces, scan_uv, img, proto.texture, size=size,
                          skin=tx.skin_vertices(proto.masks, len(proto.vertices)))
    covered, seen = _masks(proto, size, scan_uv)
    skin_truth = seen & (img.mean(-1) > 0.25)  # the skin, shaded (the hair is darker than 0.1)
    d_in = cv2.distanceTransform(seen.astype(np.uint8), cv2.DIST_L2, 3)
    d_out = cv2.distanceTransform((~seen).astype(np.uint8), cv2.DIST_L2, 3)
    # the fill in the prototype's skin (not its painted hair or lips), just past the blend
    proto_tex = cv2.resize(proto.texture, size[::-1], interpolation=cv2.INTER_AREA)
    ref = np.median(proto_tex[covered], axis=0)
    plain = np.linalg.norm(tx.to_lab(proto_tex) - tx.to_lab(ref), axis=-1) < 8
    outer = covered & ~seen & plain & (d_out > 13) & (d_out <= 30)
    inner = skin_truth & (d_in > 13) & (d_in <= 30)
    assert outer.sum() > 500 and inner.sum() > 500
    de = np.linalg.norm(_lab_mean(atlas[outer]) - _lab_mean(atlas[inner]))
    assert de <= 5.0, de
    assert info["border_delta_e"] is not None and info["border_delta_e"]["median"] <= 5.0, info
    # far from the seen face the fill is the person's de-shaded skin, not the prototype's paint
    far = covered & ~seen & plain & (d_out > 80)
    assert np.linalg.norm(_lab_mean(atlas[far]) - tx.to_lab(SKIN)) <= 5.0


def test_black_invalid_pixels_are_never_sampled(proto):
    from adapt.export import texture as tx

    size = (512, 512)
    scan_uv, img, _ = _head_scan(proto, 512, shading=False, hair=False)
    valid = np.ones(img.shape[:2], bool)
    valid[200:260] = False  # a band of the colour image with no colour
    valid[:, 300:310] = False
    img[~valid] = 0.0
    covered, seen = _masks(proto, size, scan_uv)
    kw = dict(size=size, skin=tx.skin_vertices(proto.masks, len(proto.vertices)))
    atlas, info = tx.bake(proto.uv, proto.faces, scan_uv, img, None, valid=valid, **kw)
    assert atlas[covered].max(-1).min() > 0.4  # no black texel anywhere
    assert np.linalg.norm(tx.to_lab(np.array(info["skin_tone"])) - tx.to_lab(SKIN)) < 2.0
    # the same bake without the mask paints the black pixels onto the head
    atlas0, _ = tx.bake(proto.uv, proto.faces, scan_uv, img, None, **kw)
    assert atlas0[seen].max(-1).min() < 0.1


def test_colour_correction_is_off_by_default_and_brightens_a_dim_scan(proto):
    from adapt.export import texture as tx

    scan_uv, img, _ = _head_scan(proto, 256, shading=False, hair=False)
    dim = img * 0.45
    kw = dict(size=(256, 256), skin=tx.skin_vertices(proto.masks, len(proto.vertices)))
    off, info0 = tx.bake(proto.uv, proto.faces, scan_uv, dim, None, **kw)
    assert "colour_correct" not in info0
    on, info1 = tx.bake(proto.uv, proto.faces, scan_uv, dim, None, colour_correct=True,
                        eyes=proto.masks["eye_opening"], **kw)
    cc = info1["colour_correct"]
    assert cc["applied"] and cc["from"] in ("sclera", "skin") and min(cc["gain"]) > 1.2
    assert np.mean(info1["skin_tone"]) > 1.2 * np.mean(info0["skin_tone"])


@pytest.mark.parametrize("bad", [0, 100, 1000, 3000, 16384, "big", 2048.5, None])
def test_texture_size_errors_are_one_line(bad):
    from adapt.export import texture as tx

    with pytest.raises(HeadfitError) as e:
        tx.check_texture_size(bad)
    assert "\n" not in str(e.value) and "power of two" in str(e.value)


@pytest.mark.parametrize("ok", [256, 512, 2048, 8192, "1024"])
def test_texture_sizes_accepted(ok):
    from adapt.export import texture as tx

    assert tx.check_texture_size(ok) == int(ok)


@pytest.mark.parametrize("command", ["adapt", "batch"])
def test_the_commands_refuse_a_bad_texture_size_in_one_line(tmp_path, command):
    scan = tmp_path / "scan"
    scan.mkdir()
    r = subprocess.run([sys.executable, "-m", "adapt", command, str(scan), "-o", str(tmp_path / "out"),
                        "--texture-size", "1000"], capture_output=True, text=True)
    assert r.returncode == 2, (r.stdout, r.stderr)
    lines = [ln for ln in r.stderr.splitlines() if ln.strip()]
    assert len(lines) == 1 and "power of two" in lines[0] and "Traceback" not in r.stderr, r.stderr


# ------------------------------------------------------------------------------ scalp and hair
def _painted_hair(proto, size):
    """The prototype texture's painted hair at ``size`` (the test's own truth: far darker than
    its median skin) and, inside it, the texels at least 12 texels from its border."""
    import cv2

    tex = cv2.resize(np.asarray(proto.texture, np.float32), size[::-1], interpolation=cv2.INTER_AREA)
    cap = tex.mean(-1) < 0.5 * np.median(tex.reshape(-1, 3), axis=0).mean()
    deep = cv2.distanceTransform(cap.astype(np.uint8), cv2.DIST_L2, 3) > 12
    return cap, deep


def _scalp_scan(proto, scalp_colour, size=512):
    """The synthetic head (:func:`_head_scan`, no beard) whose scan sees the front of the scalp
    (every vertex above the eyes, the front half of the head) in ``scalp_colour``."""
    scan_uv, img, _ = _head_scan(proto, size, shading=False, hair=False)
    from adapt.export import texture as tx

    tri, _, _ = tx.texel_map(proto.uv, proto.faces, (size, size))
    scalp_t = (tri >= 0) & proto.masks["scalp"][proto.faces[np.maximum(tri, 0)]].all(-1)
    img[scalp_t] = scalp_colour
    V = np.asarray(proto.vertices, float)
    seen_v = np.isfinite(scan_uv).all(1) | (proto.masks["scalp"] & (V[:, 2] > np.median(V[:, 2])))
    return np.where(seen_v[:, None], proto.uv, np.nan), img


def _scalp_bake(proto, scan_uv, img, size=(512, 512)):
    from adapt.export import texture as tx

    return tx.bake(proto.uv, proto.faces, scan_uv, img, proto.texture, size=size,
                   skin=tx.skin_vertices(proto.masks, len(proto.vertices)))


def test_a_bald_scalp_seen_leaves_no_painted_hair(proto):
    """A bald head (its seen scalp in the skin's colour): the unseen scalp is skin, not the
    prototype's painted cap; no texel of it is hair-dark."""
    from adapt.export import texture as tx

    size = (512, 512)
    scan_uv, img = _scalp_scan(proto, SKIN)
    atlas, info = _scalp_bake(proto, scan_uv, img, size)
    assert info["scalp"] == "bald" and info["hair"]["colour"] is None, info["hair"]
    covered, seen = _masks(proto, size, scan_uv)
    cap, _ = _painted_hair(proto, size)
    unseen_scalp = cap & covered & ~seen
    assert unseen_scalp.sum() > 5000 and seen[cap].sum() > 200  # the scan saw some, not all
    # the dimmest texel of the unseen scalp is still within ΔE 12 of the skin, nowhere near hair
    de = np.linalg.norm(tx.to_lab(atlas[unseen_scalp]) - tx.to_lab(SKIN), axis=-1)
    assert de.max() < 12.0, de.max()
    assert atlas[unseen_scalp].mean(-1).min() > 0.6 * SKIN.mean()
    assert np.linalg.norm(_lab_mean(atlas[unseen_scalp]) - tx.to_lab(SKIN)) < 5.0


def test_dark_hair_seen_colours_the_unseen_scalp(proto):
    """Hair seen on the scalp: the unseen scalp takes that hair's colour (not the painted brown),
    and the decision is reported."""
    from adapt.export import texture as tx

    size = (512, 512)
    hair = np.array([0.10, 0.09, 0.08], np.float32)  # nearly black, greyer than the paint
    scan_uv, img = _scalp_scan(proto, hair)
    atlas, info = _scalp_bake(proto, scan_uv, img, size)
    assert info["scalp"] == "hair from the scan", info["hair"]
    assert np.linalg.norm(tx.to_lab(info["hair"]["colour"]) - tx.to_lab(hair)) < 1.0
    covered, seen = _masks(proto, size, scan_uv)
    _, deep = _painted_hair(proto, size)
    inside = deep & covered & ~seen
    assert inside.sum() > 3000
    de = np.linalg.norm(tx.to_lab(atlas[inside]) - tx.to_lab(hair), axis=-1)
    assert np.median(de) < 3.0 and np.percentile(de, 95) < 6.0, (np.median(de), np.percentile(de, 95))
    # the prototype's own paint is far from it: the test tells the two apart
    paint = np.median(proto.texture.reshape(-1, 3)[proto.texture.reshape(-1, 3).mean(-1) < 0.25], axis=0)
    assert np.linalg.norm(tx.to_lab(paint) - tx.to_lab(hair)) > 6.0


def test_a_face_only_scan_gets_a_generated_hair_region_with_a_soft_hairline(proto):
    """Nothing of the scalp seen: a generated hair region in a neutral dark brown, whose border
    is a ramp several texels wide (the paint's straight line is sharper)."""
    from adapt.export import scalp
    from adapt.export import texture as tx

    size = (512, 512)
    scan_uv, img, _ = _head_scan(proto, 512, shading=False, hair=False)
    scan_uv[~proto.masks["face"]] = np.nan
    atlas, info = _scalp_bake(proto, scan_uv, img, size)
    assert info["scalp"] == "generated" and info["hair"]["hair_from"] == "default dark brown"
    import cv2

    covered, seen = _masks(proto, size, scan_uv)
    cap, deep = _painted_hair(proto, size)
    inside = deep & covered & ~seen
    assert np.linalg.norm(_lab_mean(atlas[inside]) - tx.to_lab(scalp.HAIR_TONE)) < 3.0
    c8 = cap.astype(np.uint8)
    near = (cv2.distanceTransform(c8, cv2.DIST_L2, 3) < 10) & (cv2.distanceTransform(1 - c8, cv2.DIST_L2, 3) < 10)
    near &= covered & (cv2.distanceTransform((~seen).astype(np.uint8), cv2.DIST_L2, 3) > 20)
    assert near.sum() > 1000

    def steepest(rgb):  # the largest step of L* between neighbouring texels across the hairline
        L = tx.to_lab(rgb)[..., 0]
        dy = np.abs(np.diff(L, axis=0))[near[1:] & near[:-1]]
        dx = np.abs(np.diff(L, axis=1))[near[:, 1:] & near[:, :-1]]
        return max(dx.max(), dy.max())

    paint = cv2.resize(np.asarray(proto.texture, np.float32), size[::-1], interpolation=cv2.INTER_AREA)
    contrast = abs(float(tx.to_lab(scalp.HAIR_TONE)[0] - tx.to_lab(info["skin_tone"])[0]))
    assert steepest(atlas) < 0.3 * contrast < 0.9 * steepest(paint), (steepest(atlas), steepest(paint), contrast)


def test_the_scalp_decision_reaches_report_json(tmp_path, proto):
    """A simulated scan of a bald prototype (its painted cap repainted as skin) adapted end to
    end: report.json's texture.scalp says "bald"; with the cap kept dark, "hair from the scan"."""
    import json

    from adapt.pipeline import adapt_scan
    from adapt.scan.simulate import simulate_scan

    tex = np.asarray(proto.texture, np.float32)
    cap = tex.mean(-1) < 0.5 * np.median(tex.reshape(-1, 3), axis=0).mean()
    bald = tex.copy()
    bald[cap] = np.median(tex.reshape(-1, 3), axis=0)
    lm = {k: v for k, v in proto.landmarks().items()}
    got = {}
    for name, texture in (("bald", bald), ("hair", tex)):
        folder = simulate_scan(proto.vertices, proto.faces, tmp_path / name, uv=proto.uv, texture=texture,
                               landmarks=lm, pose={"yaw": 0, "pitch": -12, "roll": 0}, seed=1)
        out = tmp_path / f"{name}_out"
        adapt_scan(folder, out, preview=False, texture_size=512)
        got[name] = json.loads((out / "report.json").read_text())["texture"]["scalp"]
    assert got == {"bald": "bald", "hair": "hair from the scan"}, got
