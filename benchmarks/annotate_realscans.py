"""Ground-truth landmarks on the three real scans (issue 16): the reproducible annotation tool.

    python benchmarks/annotate_realscans.py /tmp/gt16            # all three scans
    python benchmarks/annotate_realscans.py /tmp/gt16 --scan fran --no-write

For each scan of :mod:`realscans` (mm, canonical frame: +y up, face along +z, +x the
subject's left) it

1. renders the named orthographic views of :data:`VIEWS` (Embree rays through
   :class:`headfit.rays.RayScene`; the texture where there is one, Lambert shading otherwise);
2. runs MediaPipe (``landmarks.auto.suggest``, the project's own 478 -> iBUG-68 map) on the
   ``front`` view and lifts each 2D point to 3D by casting the orthographic ray of its pixel onto
   the mesh (the first hit; a point whose ray misses is omitted);
3. replaces points by the hand corrections of :data:`OVERRIDES` (pixel picks on a named view,
   lifted the same way; each with the reason) and omits those in :data:`OMIT`;
4. writes zoomed crops (eyes, brows, nose, mouth, jaw) with the numbered points and a grid
   labelled in the *base view's* pixel coordinates (so a correction read off a crop is a pixel
   of the base view), and an overlay sheet (front and both three-quarter views) into OUT;
5. checks the result (every point within 0.5 mm of the surface, left/right pairs mirrored,
   outer eye corner distance) and writes ``benchmarks/data/realscan_landmarks/<scan>.json``.

OUT must not be inside the repository (the renders show third-party scans).
"""

from __future__ import annotations

import argparse
import json
import os
import sys
from dataclasses import dataclass
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
import realscans as RS  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]
BACKGROUND = (0.93, 0.93, 0.94)


@dataclass(frozen=True)
class View:
    """An orthographic view: the camera sits at ``yaw`` (degrees, + towards the subject's left)
    and ``pitch`` (+ from above) round ``center`` (mm), ``mm_per_px`` mm per pixel."""

    yaw: float
    pitch: float
    center: tuple
    mm_per_px: float
    size: tuple = (1024, 1024)  # (W, H)

    def basis(self):
        a, b = np.radians(self.yaw), np.radians(self.pitch)
        c = np.array([np.sin(a) * np.cos(b), np.sin(b), np.cos(a) * np.cos(b)])  # towards camera
        r = np.cross([0.0, 1.0, 0.0], c)
        r /= np.linalg.norm(r)
        return r, np.cross(c, r), c

    def rays(self, xy):
        """Origins and directions of the rays through image points ``xy`` (pixels, top-left)."""
        r, u, c = self.basis()
        xy = np.asarray(xy, float).reshape(-1, 2)
        w, h = self.size
        s = self.mm_per_px
        p = (np.asarray(self.center, float) + ((xy[:, :1] - w / 2) * s) * r
             + ((h / 2 - xy[:, 1:]) * s) * u)
        return p + 1000.0 * c, np.tile(-c, (len(p), 1))

    def project(self, pts):
        r, u, _ = self.basis()
        p = np.asarray(pts, float).reshape(-1, 3) - np.asarray(self.center, float)
        w, h = self.size
        return np.stack([w / 2 + (p @ r) / self.mm_per_px, h / 2 - (p @ u) / self.mm_per_px], axis=1)

    def zoom(self, x0, y0, x1, y1, width=800):
        """The sub-window ``[x0, x1] x [y0, y1]`` of this view's pixels, rendered ``width`` wide."""
        s = (x1 - x0) * self.mm_per_px / width
        height = int(round((y1 - y0) / (x1 - x0) * width))
        r, u, _ = self.basis()
        w, h = self.size
        cx, cy = (x0 + x1) / 2, (y0 + y1) / 2
        c = (np.asarray(self.center, float) + (cx - w / 2) * self.mm_per_px * r
             + (h / 2 - cy) * self.mm_per_px * u)
        return View(self.yaw, self.pitch, tuple(c), s, (width, height))


def ibug(i: int) -> str:
    return f"ibug{i:02d}"


# ---------------------------------------------------------------------------------------------
# The data of the annotation: views, hand corrections, omissions
# ---------------------------------------------------------------------------------------------

#: Named views per scan. ``front`` is the detector's input (about 0.2 mm per pixel); ``tq_r`` and
#: ``tq_l`` look from the subject's right and left (three-quarter), for the jaw and the overlay.
VIEWS = {
    "leeperrysmith": {
        "front": View(0.0, 0.0, (0.0, 40.0, 0.0), 0.22),
        "tq_r": View(-40.0, 0.0, (0.0, 40.0, 0.0), 0.22),
        "tq_l": View(40.0, 0.0, (0.0, 40.0, 0.0), 0.22),
        "profile_r": View(-90.0, 0.0, (0.0, 60.0, 0.0), 0.26),
        # from 40 degrees above: the forehead and the shaved scalp's front, for the trichion
        "top_front": View(0.0, 40.0, (0.0, 120.0, 0.0), 0.2),
    },
    "fran": {
        "front": View(0.0, 0.0, (18.0, -130.0, 0.0), 0.17),
        "tq_r": View(-40.0, 0.0, (18.0, -130.0, 0.0), 0.17),
        "tq_l": View(40.0, 0.0, (18.0, -130.0, 0.0), 0.17),
        "profile_r": View(-90.0, 0.0, (18.0, -130.0, 0.0), 0.17),
    },
    "demoface": {
        "front": View(0.0, 0.0, (14.0, 15.0, 0.0), 0.24),
        "tq_r": View(-40.0, 0.0, (14.0, 15.0, 0.0), 0.24),
        "tq_l": View(40.0, 0.0, (14.0, 15.0, 0.0), 0.24),
        "profile_r": View(-90.0, 0.0, (0.0, 80.0, 0.0), 0.28),
    },
}

#: Hand corrections: ``name -> (view, x, y, why)``, a pixel of the named view (read off the
#: crops' grid), lifted by that view's ray. Everything not listed is the detector's point.
OVERRIDES = {
    "leeperrysmith": {
        # closed eyes: the canthi are where the lid crease's line ends (the detector stops short)
        "ibug37": ("front", 279, 320, "outer end of the lid crease"),
        "ibug40": ("front", 411, 309, "inner end of the lid crease, detector 1.2 mm low"),
        "ibug43": ("front", 560, 310, "inner end of the lid crease, detector 1.5 mm low"),
        "ibug46": ("front", 687, 323, "outer end of the lid crease, detector 0.8 mm low"),
        "ibug45": ("front", 647, 330, "on the closed lids' line"),
        "ibug47": ("front", 647, 330, "on the closed lids' line"),
        # brows: iBUG runs along the brow's upper edge; the project's map takes the middle
        "ibug19": ("front", 262, 236, "brow's upper edge"),
        "ibug20": ("front", 300, 229, "brow's upper edge"),
        "ibug21": ("front", 357, 232, "brow's upper edge"),
        "ibug22": ("front", 420, 244, "brow's upper edge, inner end"),
        "ibug23": ("front", 535, 246, "brow's upper edge, inner end"),
        "ibug24": ("front", 600, 233, "brow's upper edge"),
        "ibug25": ("front", 655, 233, "brow's upper edge"),
        "ibug26": ("front", 695, 243, "brow's upper edge"),
        # jaw near the ear: the detector put 1-2 on the ear and 3-4 beside the face (misses)
        "ibug01": ("tq_r", 330, 335, "cheek just in front of the ear, eye level"),
        "ibug02": ("tq_r", 330, 440, "in front of the tragus"),
        "ibug03": ("tq_r", 345, 540, "below the lobe, front of the ramus"),
        "ibug04": ("tq_r", 400, 625, "ramus, towards the jaw angle"),
        "ibug34": ("front", 487, 492, "subnasale: the columella's base, detector 1.8 mm low on the lip"),
        # the forehead skin meets the scalp's stubble: along the midline the texture's redness
        # (r - (g + b) / 2) / (r + g + b) drops from 0.093 to 0.077 between y = 164 and 171 mm
        "trichion": ("top_front", 487, 600, "midpoint of the forehead-to-stubble colour change"),
    },
    "fran": {
        # closed mouth: the inner-lip points lie on the line where the lips meet; the detector's
        # lower inner lip sat 2.7 mm below it
        "ibug66": ("front", 550, 635, "on the lips' meeting line"),
        "ibug67": ("front", 503, 636, "on the lips' meeting line"),
        "ibug68": ("front", 459, 635, "on the lips' meeting line"),
        # brows: the blurred brow's dark band starts 1.5-2.0 mm above the detector's points
        # (the project's map takes the brow's middle; iBUG its upper edge)
        "ibug19": ("front", 219, 197, "brow's upper edge, detector 1.5 mm low"),
        "ibug20": ("front", 270, 181, "brow's upper edge, detector 1.6 mm low"),
        "ibug21": ("front", 342, 182, "brow's upper edge, detector 1.7 mm low"),
        "ibug24": ("front", 695, 174, "brow's upper edge, detector 2.0 mm low"),
        "ibug25": ("front", 766, 173, "brow's upper edge, detector 1.7 mm low"),
        # fran's columella is almost horizontal: the detector's 34 lifted onto its front, 16 mm
        # before the subnasale (midline section: the columella meets the lip at y = -138, z = 120)
        "ibug34": ("front", 509, 561, "subnasale: where the columella meets the lip"),
        "ibug33": ("front", 452, 551, "nostril sill: lower edge of the nose's underside"),
        "ibug35": ("front", 562, 549, "nostril sill: lower edge of the nose's underside"),
    },
    "demoface": {
        # the midline section's deepest point between the eyes (flat within 0.3 mm over 3 mm)
        "ibug28": ("front", 490, 306, "nasion: deepest point of the bridge, detector 2.2 mm low"),
        # the nose meets the lip (midline section's corner; lower edge of the nose's underside)
        "ibug33": ("front", 459, 504, "nostril sill, detector 1.4 mm low on the lip"),
        "ibug34": ("front", 490, 500, "subnasale: the columella-lip corner, detector 2.0 mm low"),
        "ibug35": ("front", 520, 505, "nostril sill, detector 0.9 mm low on the lip"),
        # the detector's point lies on the spike artefact, 3-4 mm proud of the lid
        "ibug45": ("front", 640, 338, "on the upper lid beside the spike artefact"),
        # closed mouth: the line where the lips meet is the groove's bottom (deepest point of
        # each column); the detector's inner lips sat 1.3-2.4 mm above it on the upper lip
        "ibug62": ("front", 465, 615, "on the lips' meeting line"),
        "ibug63": ("front", 490, 614, "on the lips' meeting line"),
        "ibug64": ("front", 515, 616, "on the lips' meeting line"),
        "ibug66": ("front", 516, 616, "on the lips' meeting line"),
        "ibug67": ("front", 490, 614, "on the lips' meeting line"),
        "ibug68": ("front", 465, 615, "on the lips' meeting line"),
        "ibug61": ("front", 391, 629, "inner corner on the meeting line"),
        "ibug65": ("front", 584, 632, "inner corner on the meeting line"),
        "ibug49": ("front", 381, 632, "commissure: where the lips' groove ends, detector 2.7 mm high"),
        "ibug55": ("front", 593, 636, "commissure: where the lips' groove ends, detector 2.6 mm high"),
        # lower lip: the detector's contour lay on the lip's upper, upward-facing slope (4.8 mm
        # below the meeting line); moved down onto the lip's front, where the surface turns
        # from facing up to facing down (9 mm below the meeting line at the midline)
        "ibug56": ("front", 543, 650, "lower lip's front, detector 4.4-5.1 mm high"),
        "ibug57": ("front", 516, 652, "lower lip's front, detector 4.4-5.1 mm high"),
        "ibug58": ("front", 487, 652, "lower lip's front, detector 4.4-5.1 mm high"),
        "ibug59": ("front", 459, 650, "lower lip's front, detector 4.4-5.1 mm high"),
        "ibug60": ("front", 433, 648, "lower lip's front, detector 4.4-5.1 mm high"),
    },
}

#: Points left out, with the reason (a jaw point outside a face patch, ...).
OMIT = {
    "leeperrysmith": {},
    "fran": {ibug(i): "jaw contour outside the patch (cut inside the face outline at the sides, "
                      "at the chin below)" for i in range(1, 18)},
    "demoface": {},
}

#: How each scan's trichion was placed (README), and its pick, or None when it is omitted.
TRICHION_NOTE = {
    "leeperrysmith": "shaved head: placed by hand on the midline where the forehead skin meets "
                     "the scalp's stubble (the texture's colour change, about 7 mm wide, taken "
                     "at its middle), uncertain by about 5 mm along the forehead",
    "fran": "omitted: the patch ends at the brows, the hairline is outside it",
    "demoface": "omitted: no colour, and the scan's smooth geometry shows no hairline on the "
                "forehead",
}

#: crops for the review: region -> (base view, iBUG numbers (or names) whose box it frames,
#: margin px); skipped when the scan lacks the base view or a named point
CROPS = {
    "eyes": ("front", list(range(37, 49)), 60),
    "eye_r": ("front", list(range(37, 43)), 40),
    "eye_l": ("front", list(range(43, 49)), 40),
    "brows": ("front", list(range(18, 28)), 60),
    "nose": ("front", list(range(28, 37)), 60),
    "mouth": ("front", list(range(49, 69)), 50),
    "jaw": ("front", list(range(1, 18)), 60),
    "nose_profile": ("profile_r", list(range(28, 37)) + [52], 60),
    "forehead": ("front", [20, 25, 28], 180),
    "jaw_r": ("tq_r", list(range(1, 10)), 60),
    "jaw_l": ("tq_l", list(range(9, 18)), 60),
    "hairline": ("top_front", ["trichion", 20, 25], 200),
    "hairline_profile": ("profile_r", ["trichion", 28], 200),
}

MIRROR_PAIRS = [(1, 17), (3, 15), (5, 13), (7, 11), (18, 27), (20, 25), (22, 23), (32, 36),
                (37, 46), (40, 43), (49, 55), (51, 53), (61, 65)]
MIDLINE = [9, 28, 29, 30, 31, 34, 52, 58, 63, 67]




# ---------------------------------------------------------------------------------------------
# Rendering and lifting
# ---------------------------------------------------------------------------------------------


class Scene:
    """A scan with its ray scene, renderable from :class:`View` s."""

    def __init__(self, scan):
        from headfit.rays import RayScene
        from headfit.triangles import vertex_normals

        self.scan = scan
        self.rays = RayScene(scan.vertices, scan.faces)
        self.normals = vertex_normals(scan.vertices, scan.faces)

    def hits(self, view: View, xy):
        """3D points (NaN for misses) and triangles under image points ``xy`` of ``view``."""
        o, d = view.rays(xy)
        tri, pts = self.rays.hits(o, d)
        return pts, tri

    def render(self, view: View, light: tuple | None = None) -> np.ndarray:
        """(H, W, 3) float image of the scan from ``view``: the texture (or skin colour) under a
        light near the camera; with ``light = (a, b)``, grey Lambert shading alone under the
        light ``a * towards_camera + b * up`` (``b < 0``: from below), the side the light
        faces only (the scans' triangles are not all wound alike, so normals face the camera)."""
        w, h = view.size
        xs, ys = np.meshgrid(np.arange(w) + 0.5, np.arange(h) + 0.5)
        o, d = view.rays(np.stack([xs.ravel(), ys.ravel()], axis=1))
        tri, t, bary = self.rays.first(o, d)
        img = np.tile(np.asarray(BACKGROUND, float), (w * h, 1))
        k = tri >= 0
        f = self.scan.faces[tri[k]]
        b = bary[k]
        n = np.einsum("kj,kjc->kc", b, self.normals[f])
        n /= np.maximum(np.linalg.norm(n, axis=1, keepdims=True), 1e-12)
        r, u, c = view.basis()
        if light is not None:
            n *= np.where(n @ c < 0, -1.0, 1.0)[:, None]  # fran's are wound inwards
            lv = light[0] * c + light[1] * u
            lam = np.clip(n @ (lv / np.linalg.norm(lv)), 0.0, 1.0)
            img[k] = (0.05 + 0.9 * lam)[:, None]
            return img.reshape(h, w, 3)
        light = c + 0.35 * u - 0.25 * r
        light /= np.linalg.norm(light)
        lam = np.abs(n @ light)
        if self.scan.texture is not None:
            uv = np.einsum("kj,kjc->kc", b, self.scan.uv[f])
            col = RS.sample_texture(self.scan.texture, uv) * (0.55 + 0.45 * lam)[:, None]
        else:
            col = np.asarray(RS.SKIN) * (0.12 + 0.88 * lam)[:, None]
        img[k] = col
        return img.reshape(h, w, 3)


def visible(scene: Scene, view: View, pts) -> np.ndarray:
    """True where a point is the first hit of its own pixel's ray (within 1 mm)."""
    xy = view.project(pts)
    hit, _ = scene.hits(view, xy)
    return np.nan_to_num(np.linalg.norm(hit - pts, axis=1), nan=1e9) < 1.0


def detect(scene: Scene, views: dict):
    """MediaPipe's iBUG-68 (and extrapolated hairline) on the ``front`` view, lifted to 3D."""
    from landmarks import auto  # lazy: the optional detector

    img = scene.render(views["front"])
    sug = auto.suggest(img)
    names = [ibug(i) for i in range(1, 69)] + ["hairline"]
    xy = np.array([sug.points[n] for n in names])
    pts, _ = scene.hits(views["front"], xy)
    out2d = {n: xy[i] for i, n in enumerate(names)}
    out3d = {n: pts[i] for i, n in enumerate(names) if np.all(np.isfinite(pts[i]))}
    return img, out2d, out3d


# ---------------------------------------------------------------------------------------------
# Annotation: detector, then the hand corrections
# ---------------------------------------------------------------------------------------------


def annotate(name: str, scene: Scene):
    """``(final, detected, moved, img)``: the ground truth, the detector's lifted points, the
    names replaced by :data:`OVERRIDES`, and the front render."""
    views = VIEWS[name]
    img, _, det = detect(scene, views)
    final = {ibug(i): det[ibug(i)] for i in range(1, 69) if ibug(i) in det}
    if "hairline" in det:
        final["trichion"] = det["hairline"]  # the detector's extrapolation, replaced below or omitted
    moved = []
    for key, (view, x, y, _why) in OVERRIDES[name].items():
        p, _ = scene.hits(views[view], [(x, y)])
        if not np.all(np.isfinite(p[0])):
            raise SystemExit(f"{name}: the correction of {key} at ({x}, {y}) on {view} misses the mesh")
        final[key] = p[0]
        moved.append(key)
    for key in OMIT[name]:
        final.pop(key, None)
    if TRICHION_NOTE[name].startswith("omitted"):  # (the detector's is an extrapolation)
        final.pop("trichion", None)
    order = [ibug(i) for i in range(1, 69)] + ["trichion"]
    return {k: final[k] for k in order if k in final}, det, moved, img


# ---------------------------------------------------------------------------------------------
# Pictures for the review
# ---------------------------------------------------------------------------------------------


def _label(k: str) -> str:
    return str(int(k[4:])) if k.startswith("ibug") else "T"


def draw(img, view: View, points: dict, scene: Scene, grid_of: View | None = None, radius=3,
         font=0.4, window=None):
    """uint8 BGR picture: ``img`` with the numbered ``points`` (hollow when hidden) and, for a
    zoom of ``grid_of``, grid lines every 10 (or 25) pixels of ``grid_of`` with their values."""
    import cv2  # lazy: pictures only

    out = np.ascontiguousarray((np.clip(img, 0, 1) * 255).astype(np.uint8)[..., ::-1])
    h, w = out.shape[:2]
    if grid_of is not None and window is not None:
        x0, y0, x1, y1 = window
        step = 10 if (x1 - x0) <= 260 else 25
        fx = w / (x1 - x0)
        for gx in range(int(np.ceil(x0 / step)) * step, int(x1) + 1, step):
            px = int(round((gx - x0) * fx))
            cv2.line(out, (px, 0), (px, h - 1), (200, 200, 120), 1)
            cv2.putText(out, str(gx), (px + 2, 11), 0, 0.35, (120, 60, 0), 1, cv2.LINE_AA)
        for gy in range(int(np.ceil(y0 / step)) * step, int(y1) + 1, step):
            py = int(round((gy - y0) * fx))
            cv2.line(out, (0, py), (w - 1, py), (200, 200, 120), 1)
            cv2.putText(out, str(gy), (2, py - 2), 0, 0.35, (120, 60, 0), 1, cv2.LINE_AA)
    if points:
        keys = list(points)
        pts = np.array([points[k] for k in keys])
        xy = view.project(pts)
        vis = visible(scene, view, pts)
        for k, (x, y), v in zip(keys, xy, vis):
            if not (0 <= x < w and 0 <= y < h):
                continue
            c = (0, 0, 255) if k in ("ibug37", "ibug40", "ibug43", "ibug46", "ibug49", "ibug55") else (0, 200, 0)
            p = (int(round(x)), int(round(y)))
            cv2.circle(out, p, radius, c, -1 if v else 1, cv2.LINE_AA)
            cv2.putText(out, _label(k), (p[0] + 3, p[1] - 3), 0, font, (255, 255, 0), 1, cv2.LINE_AA)
    return out


def redness(img: np.ndarray) -> np.ndarray:
    """Grey picture of the skin's redness ``(r - (g + b) / 2) / (r + g + b)`` of a render,
    stretched over 0.06-0.12 (the forehead's skin is redder than the scalp's stubble)."""
    r, g, b = np.moveaxis(img, 2, 0)
    red = (r - 0.5 * (g + b)) / np.maximum(r + g + b, 1e-3)
    grey = np.clip((red - 0.06) / 0.06, 0.0, 1.0)
    return np.repeat(grey[..., None], 3, axis=2)


def crops(name: str, scene: Scene, points: dict, out: Path, detected: dict | None = None):
    """Zoomed renders of each :data:`CROPS` region with the points and a base-view pixel grid;
    with ``detected``, the detector's points are drawn too (small, grey) for comparison. A scan
    without colour gets a second picture per region, lit by two grazing lights (from above,
    then from below: a crease or an edge shows as a change between light and dark); the
    hairline regions of a textured scan get a second one of the texture's redness."""
    import cv2  # lazy: pictures only

    written = []
    for region, (base, nums, margin) in CROPS.items():
        view = VIEWS[name].get(base)
        keys = [k for k in (n if isinstance(n, str) else ibug(n) for n in nums) if k in points]
        named = [n for n in nums if isinstance(n, str)]
        if view is None or not keys or any(n not in points for n in named):
            continue
        xy = view.project(np.array([points[k] for k in keys]))
        x0, y0 = np.floor(xy.min(0) - margin)
        x1, y1 = np.ceil(xy.max(0) + margin)
        z = view.zoom(x0, y0, x1, y1, width=900)
        pictures = [[scene.render(z)]]
        if scene.scan.texture is None:
            pictures.append([scene.render(z, light=(0.25, 1.0)), scene.render(z, light=(0.25, -1.0))])
        elif region.startswith("hairline"):  # the stubble is a faint change of hue: stretch it
            pictures.append([redness(scene.render(z))])
        for n, images in enumerate(pictures):
            pic = np.vstack([draw(img, z, points, scene, grid_of=view, window=(x0, y0, x1, y1))
                             for img in images])
            if detected is not None:
                dxy = z.project(np.array([detected[k] for k in keys if k in detected]))
                for (x, y) in dxy:
                    cv2.drawMarker(pic, (int(round(x)), int(round(y))), (90, 90, 90), cv2.MARKER_CROSS, 7, 1)
            extra = ("_redness" if scene.scan.texture is not None else "_graze") if n else ""
            p = out / f"{name}_crop_{region}{extra}.png"
            cv2.imwrite(str(p), pic)
            written.append(p)
    return written


def overlay_sheet(name: str, scene: Scene, points: dict, out: Path) -> Path:
    """Front and the two three-quarter views with the final points, side by side."""
    import cv2  # lazy: pictures only

    tiles = []
    for key in ("tq_r", "front", "tq_l"):
        v = VIEWS[name][key]
        tiles.append(draw(scene.render(v), v, points, scene, radius=4, font=0.45))
    sheet = np.hstack(tiles)
    p = out / f"{name}_overlay.png"
    cv2.imwrite(str(p), sheet)
    return p


# ---------------------------------------------------------------------------------------------
# Checks and output
# ---------------------------------------------------------------------------------------------


def check(name: str, scan, points: dict) -> dict:
    """Surface distance (must be < 0.5 mm), outer eye corner distance, mirror asymmetry."""
    import trimesh  # lazy: the check only

    mesh = trimesh.Trimesh(scan.vertices, scan.faces, process=False)
    keys = list(points)
    _, dist, _ = trimesh.proximity.closest_point(mesh, np.array([points[k] for k in keys]))
    worst = float(dist.max())
    if worst >= 0.5:
        raise SystemExit(f"{name}: {keys[int(dist.argmax())]} lies {worst:.2f} mm off the mesh")
    eye = float(np.linalg.norm(points["ibug46"] - points["ibug37"]))
    mid = [points[ibug(i)][0] for i in MIDLINE if ibug(i) in points]
    x_mid = float(np.median(mid))
    asym = {}
    for a, b in MIRROR_PAIRS:
        if ibug(a) in points and ibug(b) in points:
            pa, pb = points[ibug(a)], points[ibug(b)]
            # mirrored pair: the midpoint on the midline, the two at the same height and depth
            asym[f"{a}/{b}"] = float(np.linalg.norm([(pa[0] + pb[0]) / 2 - x_mid, pa[1] - pb[1], pa[2] - pb[2]]))
    if not 85.0 <= eye <= 110.0:
        print(f"WARNING {name}: outer eye corners {eye:.1f} mm apart, outside 85-110 mm")
    return {"max_surface_mm": worst, "outer_eye_mm": eye, "midline_x": x_mid, "asym": asym}


def document(name: str, points: dict, moved: list, stats: dict) -> dict:
    m = RS.transform(name)
    frame = (f"canonical headfit frame, mm: +y up, face along +z, +x the subject's left; "
             f"p = M @ p_file with M = {np.round(m, 6).tolist()} (realscans.transform('{name}'); "
             f"no translation: the file's origin is kept)")
    method = ("MediaPipe FaceLandmarker (landmarks.auto, the project's 478->iBUG-68 map) on a "
              "1024 px orthographic frontal render, each point lifted by its pixel's ray onto "
              f"the mesh; {len(moved)} points moved by hand on zoomed renders "
              f"({', '.join(moved) if moved else 'none'}); see README.md and "
              "benchmarks/annotate_realscans.py (OVERRIDES) for each correction. "
              f"Trichion: {TRICHION_NOTE[name]}. Omitted: "
              + (", ".join(f"{k} ({why})" for k, why in OMIT[name].items()) or "none")
              + f". Detector-to-final movement: mean {stats['moved_mean']:.2f} mm, "
              f"max {stats['moved_max']:.2f} mm over the iBUG points kept.")
    return {"units": "mm", "frame": frame, "method": method,
            "points": {k: [round(float(c), 3) for c in v] for k, v in points.items()}}


def write_json(path: Path, doc: dict) -> None:
    """Atomic write (temporary name, then rename), as benchmarks/common.save_result."""
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_suffix(path.suffix + ".tmp")
    tmp.write_text(json.dumps(doc, indent=1) + "\n")
    os.replace(tmp, path)


def run_scan(name: str, out: Path, write: bool, review: bool) -> dict:
    scan = RS.load(name)
    scene = Scene(scan)
    points, det, moved, img = annotate(name, scene)
    common = [k for k in points if k in det and k.startswith("ibug")]
    d = np.array([np.linalg.norm(points[k] - det[k]) for k in common])
    stats = {"moved_mean": float(d.mean()), "moved_max": float(d.max()),
             "moved_mean_of_moved": float(d[d > 1e-9].mean()) if (d > 1e-9).any() else 0.0}
    stats.update(check(name, scan, points))
    import cv2  # lazy: pictures only

    cv2.imwrite(str(out / f"{name}_front_detector.png"),
                draw(img, VIEWS[name]["front"], {k: det[k] for k in det}, scene))
    if review:
        crops(name, scene, points, out, detected=det)
    overlay_sheet(name, scene, points, out)
    if write:
        write_json(RS.LANDMARK_DIR / f"{name}.json", document(name, points, moved, stats))
    return {"name": name, "points": len(points), "moved": len(moved), **stats}


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("out", type=Path, help="folder for the pictures (outside the repository)")
    ap.add_argument("--scan", choices=RS.NAMES, action="append", help="only this scan (repeatable)")
    ap.add_argument("--no-write", action="store_true", help="do not write the JSON files")
    ap.add_argument("--no-crops", action="store_true", help="only the overlay sheets")
    a = ap.parse_args(argv)
    out = a.out.resolve()
    if out == ROOT or ROOT in out.parents:
        raise SystemExit(f"{out}: pictures of third-party scans do not go into the repository")
    out.mkdir(parents=True, exist_ok=True)
    from landmarks import auto  # lazy: the optional detector

    try:
        for name in a.scan or RS.NAMES:
            r = run_scan(name, out, write=not a.no_write, review=not a.no_crops)
            asym = r.pop("asym")
            print(f"{name}: {r['points']} points, {r['moved']} moved by hand; detector->final "
                  f"mean {r['moved_mean']:.2f} mm, max {r['moved_max']:.2f} mm (moved ones: "
                  f"mean {r['moved_mean_of_moved']:.2f}); max off-surface {r['max_surface_mm']:.3f} mm; "
                  f"outer eye corners {r['outer_eye_mm']:.1f} mm; mirror asymmetry "
                  f"mean {np.mean(list(asym.values())):.1f} mm, worst "
                  f"{max(asym, key=asym.get)} {max(asym.values()):.1f} mm")
    finally:
        auto.close()
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
