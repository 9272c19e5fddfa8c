"""Deterministic generation of the default prototype head.

    python -m prototype.build [--out DIR]      # default: prototype/assets/default/

Everything comes from the parametric model in code (``prototype.parametric*``); no file is read.
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import numpy as np

from prototype import eyeball
from prototype import parametric as pm
from prototype import parametric_mesh as pmesh
from prototype import parametric_parts as pparts
from prototype.model import Part, Prototype, landmark_tri_from_points, save
from prototype.rig_placement import rig_from_landmarks

DEFAULT_OUT = Path(__file__).resolve().parent / "assets" / "default"


def _mirror_pts(p):
    q = np.array(p, float).copy()
    q[..., 0] = -q[..., 0]
    return q


def _at_x(points, x):
    """Point of an ordered row of points (monotonic in x) where it reaches lateral position ``x``."""
    px = points[:, 0]
    i = int(np.clip(np.searchsorted(px, x) if px[-1] > px[0] else len(px) - np.searchsorted(px[::-1], x),
                    1, len(px) - 1))
    f = (x - px[i - 1]) / (px[i] - px[i - 1])
    return (1 - f) * points[i - 1] + f * points[i]


def surf_point(x, y):
    """Point of the finished skin at frontal position (x, y)."""
    x = np.atleast_1d(np.asarray(x, float))
    y = np.atleast_1d(np.asarray(y, float))
    return np.column_stack([x, y, pm.frontal_surface_z(x, y)])[0]


def landmark_points(skin) -> dict:
    """3D positions of the named landmarks on the skin, by their topological definition."""
    P = {}
    _eye_points(skin, P)
    _jaw_points(P)
    _brow_points(P)
    _nose_points(P)
    _mouth_points(P)
    out = {f"ibug{i:02d}": P[f"ibug{i:02d}"] for i in range(1, 69)}
    # the paper's six and a few named anthropometric points
    out["right_eye_outer"] = P["ibug37"]
    out["right_eye_inner"] = P["ibug40"]
    out["left_eye_inner"] = P["ibug43"]
    out["left_eye_outer"] = P["ibug46"]
    out["upper_lip_top"] = P["ibug52"]
    out["hairline"] = surf_point(0.0, pm.Y_HAIRLINE)
    out["alare_R"] = surf_point(-pm.ALARE_X, pm.Y_ALARE)
    out["alare_L"] = surf_point(pm.ALARE_X, pm.Y_ALARE)
    out["nasion"] = P["ibug28"]
    out["pronasale"] = P["ibug31"]
    out["subnasale"] = P["ibug34"]
    out["gnathion"] = P["ibug09"]
    out["stomion"] = 0.5 * (P["ibug63"] + P["ibug67"])
    return out


def _eye_points(skin, P: dict) -> None:
    """iBUG 37–48 into ``P``: the eye corners and lid points on the eye's first ring."""
    half = skin["half"]
    eye = half["eye"]
    p3 = eye["p3"]
    r0 = p3[eye["ring"] == 0]                      # lateral corner, upper lid ..., medial corner, lower lid ...
    n = pmesh.EYE_HALF
    upper = r0[: n + 1]                            # lateral -> medial
    lower = np.concatenate([r0[n:n + 1], r0[n + 1:], r0[:1]])   # medial -> lateral
    # right eye (subject's right, -x): 37 outer corner, 38/39 upper lid, 40 inner, 41/42 lower lid
    P["ibug37"] = upper[0]
    P["ibug40"] = upper[-1]
    # lid points at ICT's fractions of the corner-to-corner width (pm.IBUG_LID_T)
    x_ex, x_en = upper[0][0], upper[-1][0]
    for name, t in pm.IBUG_LID_T.items():
        P[name] = _at_x(upper if name in ("ibug38", "ibug39") else lower, x_ex + t * (x_en - x_ex))
    # left eye mirrored: 43 inner corner, 44/45 upper (inner -> outer), 46 outer, 47/48 lower
    P["ibug43"] = _mirror_pts(P["ibug40"])
    P["ibug44"] = _mirror_pts(P["ibug39"])
    P["ibug45"] = _mirror_pts(P["ibug38"])
    P["ibug46"] = _mirror_pts(P["ibug37"])
    P["ibug47"] = _mirror_pts(P["ibug42"])
    P["ibug48"] = _mirror_pts(P["ibug41"])


def _jaw_points(P: dict) -> None:
    """iBUG 1–17 into ``P``."""
    # jawline 1..17 from the subject's right: cheek side in front of the ear, along the lower
    # border of the mandible, round the chin (9 = gnathion) and up the left side
    jaw_a = [64, 64, 63, 61, 55, 45, 32, 16, 0]
    jaw_y = [2.0, -18.0, -38.0, -57.0]
    for i in range(9):
        a = jaw_a[i]
        if i < 4:
            y = jaw_y[i]
        elif i < 8:
            y = float(np.interp(np.radians(a), pm._JAW_A, pm._JAW_Y)) + 3.0
        else:
            y = pm.Y_GNATHION
        P[f"ibug{i + 1:02d}"] = pm.surface_point(np.radians(a), np.asarray(y, float))
        if i < 8:
            P[f"ibug{17 - i:02d}"] = _mirror_pts(P[f"ibug{i + 1:02d}"])


def _brow_points(P: dict) -> None:
    """iBUG 18–27 into ``P``."""
    # brows 18..22 (right, lateral -> medial), 23..27 (left, medial -> lateral), on the upper
    # margin of the eyebrow (iBUG convention): lateral distance and height above the eye-corner
    # midpoint from pm.BROW_IBUG (measured on the average ICT head, see there)
    y0 = 0.5 * (pm.EX[1] + pm.EN[1])  # height of the eye-corner midpoint
    brow = [(-lat, y0 + h) for lat, h in pm.BROW_IBUG]
    for i, (x, y) in enumerate(brow):
        P[f"ibug{18 + i:02d}"] = surf_point(x, y)
        P[f"ibug{27 - i:02d}"] = surf_point(-x, y)


def _nose_points(P: dict) -> None:
    """iBUG 28–36 into ``P``."""
    # nose 28..31 on the ridge (28 nasion, 31 pronasale), 32..36 along the base (34 subnasale)
    # (29/30 at ICT's fractions of the nasion-to-tip height, pm.IBUG_RIDGE_T)
    y_tip = -31.0
    P["ibug28"], P["ibug31"] = surf_point(0.0, pm.Y_NASION), surf_point(0.0, y_tip)
    for name, t in pm.IBUG_RIDGE_T.items():
        P[name] = surf_point(0.0, pm.Y_NASION + t * (y_tip - pm.Y_NASION))
    # (32/33 where ICT's average head has them relative to the subnasale, pm.IBUG_NOSE_BASE)
    P["ibug34"] = surf_point(0.0, pm.Y_SUBNASALE)
    for i, name in enumerate(("ibug32", "ibug33")):
        lat, h = pm.IBUG_NOSE_BASE[name]
        P[name] = surf_point(-lat, pm.Y_SUBNASALE + h)
        P[f"ibug{36 - i:02d}"] = surf_point(lat, pm.Y_SUBNASALE + h)


def _mouth_points(P: dict) -> None:
    """iBUG 49–68 into ``P``."""
    # mouth: 49 / 55 the corners of the first visible lip ring, 61 / 65 the slit corners
    k_lip = pmesh.MOUTH_INTERIOR
    kv = pmesh.MOUTH_VERMILION
    P["ibug49"] = pmesh.mouth_point(k_lip, np.array([-1.0]), True)[0]
    P["ibug55"] = _mirror_pts(P["ibug49"])
    # lip points at ICT's lateral positions (pm.IBUG_LIP_X) on the vermilion border (outer lip)
    # and the last interior ring (inner lip); the left side mirrors the right
    ki = pmesh.MOUTH_INTERIOR - 1
    lip = {"ibug50": (kv, True), "ibug51": (kv, True), "ibug60": (kv, False), "ibug59": (kv, False),
           "ibug62": (ki, True), "ibug68": (ki, False)}
    for name, (k, up) in lip.items():
        P[name] = pmesh.mouth_point(k, np.array([-pm.IBUG_LIP_X[name] / pmesh.MOUTH_X[k]]), up)[0]
    for a, b in (("ibug50", "ibug54"), ("ibug51", "ibug53"), ("ibug60", "ibug56"), ("ibug59", "ibug57"),
                 ("ibug62", "ibug64"), ("ibug68", "ibug66")):
        P[b] = _mirror_pts(P[a])
    P["ibug52"] = pmesh.mouth_point(kv, np.array([0.0]), True)[0]
    P["ibug58"] = pmesh.mouth_point(kv, np.array([0.0]), False)[0]
    P["ibug63"] = pmesh.mouth_point(ki, np.array([0.0]), True)[0]
    P["ibug67"] = pmesh.mouth_point(ki, np.array([0.0]), False)[0]
    # the inner corner on the slit vertex nearest ICT's (the slit rows meet only at the corner)
    n_mouth = pmesh.MOUTH_HALF_N
    u61 = -np.round(pm.IBUG_LIP_X["ibug61"] / pmesh.MOUTH_X[0] * n_mouth) / n_mouth
    P["ibug61"] = pmesh.mouth_point(0, np.array([u61]), True)[0]
    P["ibug65"] = _mirror_pts(P["ibug61"])


def build_parts() -> dict:
    parts = {}
    for side in ("R", "L"):
        v, f, uv = pparts.eyeball(side)
        parts[f"eye_{side}"] = Part(f"eye_{side}", v, f, uv, (0.93, 0.91, 0.88), f"eye_{side}")
    teeth = pparts.teeth_texture()  # one image for both rows
    v, f, uv = pparts.teeth_row(True)
    parts["teeth_upper"] = Part("teeth_upper", v, f, uv, (0.93, 0.90, 0.80), "skull", texture=teeth)
    v, f, uv = pparts.teeth_row(False)
    parts["teeth_lower"] = Part("teeth_lower", v, f, uv, (0.92, 0.89, 0.79), "jaw", texture=teeth)
    v, f = pparts.tongue()
    parts["tongue"] = Part("tongue", v, f, None, (0.72, 0.38, 0.40), "jaw")
    v, f = pparts.mouth_socket()
    parts["mouth_socket"] = Part("mouth_socket", v, f, None, (0.22, 0.07, 0.07), "skull",
                                 jaw_weight=pparts.mouth_socket_jaw_weight(v))
    return parts


def build_prototype(with_rig: bool = True):
    """Generate the default prototype (deterministic). Returns (Prototype, textures, info)."""
    t0 = time.perf_counter()
    skin = pmesh.build_skin()
    V, F, uv, masks = skin["vertices"], skin["faces"], skin["uv"], skin["masks"]
    lm_pts = landmark_points(skin)
    landmark_tri = landmark_tri_from_points(V, F, lm_pts)
    parts = build_parts()
    texture = pparts.skin_texture(uv, F, V, masks, size=1024)
    proto = Prototype("default", V, F, uv, masks, landmark_tri, parts, None, texture, "mm")
    rig = None
    if with_rig:
        ec = {"R": np.array([pm.EYE_CENTRE[0], pm.EYE_CENTRE[1], pm.EYE_Z]),
              "L": np.array([-pm.EYE_CENTRE[0], pm.EYE_CENTRE[1], pm.EYE_Z])}
        # the frontalis reaches up to the galea, which the rig takes from the hairline; it was
        # tuned (bench_ict_expressions) with the trichion 1.1 n-sn above the nasion, and the
        # clickable hairline landmark's facial-thirds height (1.0 n-sn) would shorten it
        lm = proto.landmarks()
        lm["hairline"] = surf_point(0.0, pm.Y_NASION + 1.1 * (pm.Y_NASION - pm.Y_SUBNASALE))
        rig = rig_from_landmarks(V, F, lm, masks=masks, eye_centres=ec)
    proto.rig = rig
    info = {"generator": "prototype.build", "half_vertices": int(skin["n_half"]),
            "seconds": round(time.perf_counter() - t0, 2)}
    return proto, {"eye": eyeball.eye_texture()}, info


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(prog="python -m prototype.build", description=__doc__.splitlines()[0])
    ap.add_argument("--out", type=Path, default=DEFAULT_OUT, help="asset folder to (re)write")
    ap.add_argument("--no-rig", action="store_true", help="do not place the muscle rig")
    args = ap.parse_args(argv)
    proto, textures, info = build_prototype(with_rig=not args.no_rig)
    args.out.parent.mkdir(parents=True, exist_ok=True)
    # the timing is printed, not stored, so a rebuild reproduces the assets byte for byte
    save(proto, args.out, extra_textures=textures,
         build_info={k: v for k, v in info.items() if k != "seconds"})
    print(f"wrote {args.out}: {len(proto.vertices)} vertices, {len(proto.faces)} triangles, "
          f"{len(proto.landmark_tri)} landmarks, rig={'yes' if proto.rig is not None else 'no'}, "
          f"{info['seconds']} s")
    return 0


if __name__ == "__main__":
    sys.exit(main())
