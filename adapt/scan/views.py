"""Views of a mesh scan: the picture a person clicks on and the detector looks at (issue 17).

A range scanner hands over a registered colour image of the face; a mesh scan (OBJ, PLY, glb
…) does not: its texture, when it has one, is an atlas no person or detector recognises as a
face, and a colourless scan has nothing at all. So headfit renders the mesh itself, with the
project's CPU renderer (:mod:`prototype.render`): in its texture or vertex colours where it has
them, shaded grey where it has none (and says so), from in front of the face. A point clicked
or detected on such a view is lifted back onto the mesh by the view's own camera
(:func:`landmarks.lift.mark_from_render`, the paper's lifting applied to a render).

The face's direction comes from ``scan.json`` (``"up"``, ``"front"``: 3-vectors in the scan's
frame; default +y up, +z front, the project's convention). The detector looks from several yaws
around it (:data:`SEARCH_YAWS`, then the whole turn when none of those sees a face), so a
three-quarter or cropped scan still gets its landmarks; each point is taken from the view that
sees its surface most squarely.
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from adapt.scan.folder import find_scan_files
from adapt.scan.rangeio import suffix
from headfit.errors import HeadfitError
from headfit.triangles import outward_faces
from landmarks import auto
from landmarks.lift import mark_from_render

#: Range files that are meshes (the scan has no registered face image of its own).
MESH_SUFFIXES = (".ply", ".obj", ".stl", ".off", ".glb", ".gltf", ".vtk", ".vtp")
#: Yaws (degrees, about the face's up axis) the detector looks from first, then all round.
SEARCH_YAWS = (0.0, -30.0, 30.0)
ALL_ROUND = (60.0, -60.0, 90.0, -90.0, 135.0, -135.0, 180.0)
#: The view's size in pixels (the detector's input is resized to ~256 anyway; clicks need more).
VIEW_SIZE = (768, 768)
#: The name a landmark file gives for "the pixels of the mesh scan's rendered front view" (not a
#: file: the view is rendered again from the mesh, the same way, whenever it is needed).
VIEW_IMAGE = "front-view.png"
#: Grey of a colourless scan's shaded view.
GREY = (0.72, 0.72, 0.72)


@dataclass
class MeshView:
    """A rendered view of a mesh scan.

    ``image`` (H, W, 3) uint8; ``camera`` a :class:`prototype.render.Camera` in the view frame;
    ``size`` (W, H); ``to_view`` the 3×3 rotation from the scan's frame into the view frame
    (+y up, +z towards the face's front); ``yaw`` degrees; ``shaded`` True when the mesh had no
    colour and the view is grey shading.
    """

    image: np.ndarray
    camera: object
    size: tuple
    to_view: np.ndarray
    yaw: float
    shaded: bool


def face_axes(meta: dict | None, where=None) -> np.ndarray:
    """The 3×3 rotation taking the scan's frame to the view frame, from ``scan.json``'s
    ``"up"`` and ``"front"`` (default +y and +z).

    >>> face_axes({"up": [0, 0, 1], "front": [1, 0, 0]}) @ [1.0, 0.0, 0.0]
    array([0., 0., 1.])
    """
    meta = meta or {}
    try:
        up = np.asarray(meta.get("up", (0.0, 1.0, 0.0)), float).reshape(3)
        front = np.asarray(meta.get("front", (0.0, 0.0, 1.0)), float).reshape(3)
    except (TypeError, ValueError):
        raise HeadfitError("scan.json 'up' and 'front' must be 3-vectors", path=where) from None
    up = up / max(np.linalg.norm(up), 1e-12)
    front = front - up * (front @ up)
    if np.linalg.norm(front) < 1e-6:
        raise HeadfitError("scan.json 'front' must not be parallel to 'up'", path=where)
    front /= np.linalg.norm(front)
    right = np.cross(up, front)  # the view's +x
    return np.stack([right, up, front])


def clicked_on_view(folder) -> bool:
    """True when the scan in ``folder`` is a mesh scan, whose clicks belong on its rendered front
    view (its texture, if any, is an atlas, not a picture of the face), unless its landmark file
    names an image file of the folder."""
    folder = Path(folder)
    if suffix(find_scan_files(folder)["range"]) not in MESH_SUFFIXES:
        return False
    lm = folder / "landmarks.json"
    if lm.is_file():
        try:
            name = json.loads(lm.read_text()).get("image")
        except (OSError, ValueError, AttributeError):
            name = None
        if isinstance(name, str) and name != VIEW_IMAGE and (folder / name).is_file():
            return False
    return True


def _meshes(mesh, R):
    """The mesh in the view frame as :func:`prototype.render.render` takes it."""
    m = {"vertices": np.asarray(mesh.vertices, float) @ R.T, "faces": outward_faces(mesh.vertices, mesh.faces)}
    if getattr(mesh, "texture", None) is not None and getattr(mesh, "uv", None) is not None:
        m.update(texture=np.asarray(mesh.texture, np.float32), uv=np.asarray(mesh.uv, float))
        return [m], False
    if getattr(mesh, "colors", None) is not None:
        m["colors"] = np.asarray(mesh.colors, np.float32)
        return [m], False
    m["color"] = GREY
    return [m], True


def mesh_view(mesh, meta=None, yaw: float = 0.0, size=VIEW_SIZE, where=None) -> MeshView:
    """Render ``mesh`` (``vertices``, ``faces``, optional ``texture`` + ``uv`` or ``colors``) from
    ``yaw`` degrees round the face's front (``meta``: the scan.json keys of :func:`face_axes`)."""
    from prototype.render import render  # lazy: the renderer builds an Embree scene; only mesh scans need views

    R = face_axes(meta, where)
    meshes, shaded = _meshes(mesh, R)
    image, camera = render(meshes, view=float(yaw), size=tuple(size), return_camera=True)
    return MeshView(image=image, camera=camera, size=tuple(size), to_view=R, yaw=float(yaw), shaded=shaded)


def lift_on_view(mesh, view: MeshView, points2d: dict, required=()):
    """Points clicked (or detected) on ``view`` lifted onto ``mesh``: ``(points3d in the scan's
    frame, warnings)`` as :func:`landmarks.lift.lift_landmarks` gives them."""
    w, h = view.size
    inside = {n: xy for n, xy in points2d.items() if 0 <= xy[0] <= w and 0 <= xy[1] <= h}
    missing = [n for n in required if n not in inside]
    if missing:
        raise HeadfitError(f"landmark {missing[0]} is outside the view")
    warns0 = [f"landmarks outside the view left out: {', '.join(sorted(set(points2d) - set(inside)))}"] \
        if len(inside) < len(points2d) else []
    points2d = inside
    V = np.asarray(mesh.vertices, float) @ view.to_view.T
    pts, warns = mark_from_render(V, outward_faces(V, mesh.faces), points2d, view.camera, view.size,
                                  required=required)
    return {n: np.asarray(p, float) @ view.to_view for n, p in pts.items()}, warns0 + warns


#: The outer eye corners' distance over the eye-to-upper-lip height that a face the detector
#: found may have: adults about 1.3 (90 / 70 mm); a detection whose lifted points fall far
#: outside caught the scan's edge or its inside, not the face.
EYES_OVER_LIP = (0.8, 2.5)


def face_like(points3d: dict) -> bool:
    """Whether lifted points make a face seen from its front: the outer eye corners as far apart,
    for the eye-to-lip height, as a face's (:data:`EYES_OVER_LIP`), and the nose tip (iBUG 31)
    in front of the eyes and lip, not behind them. An open scan (a face patch, a mask) seen from
    behind looks like a face to the detector (the hollow-face illusion), but its points, on the
    real surface, then have the nose behind the eyes. True when the points to judge are missing.

    >>> pts = {"right_eye_outer": [-45, 0, 0], "left_eye_outer": [45, 0, 0],
    ...        "upper_lip_top": [0, -60, 5], "ibug31": [0, -30, 25]}
    >>> face_like(pts), face_like({**pts, "ibug31": [0, -30, -25]})
    (True, False)
    """
    try:
        r, l, lip = (np.asarray(points3d[n], float) for n in ("right_eye_outer", "left_eye_outer", "upper_lip_top"))
    except KeyError:
        return True
    mid = 0.5 * (r + l)
    across, down = l - r, lip - mid
    e, h = np.linalg.norm(across), np.linalg.norm(down)
    if h <= 0 or not EYES_OVER_LIP[0] <= e / h <= EYES_OVER_LIP[1]:
        return False
    if "ibug31" not in points3d:
        return True
    out = np.cross(down, across)  # out of the face for a face labelled as seen from its front
    return float((np.asarray(points3d["ibug31"], float) - mid) @ out) > 0.0


def _detect(mesh, meta, yaw, where):
    """``(suggestion, points3d, view)`` of the detector on the view from ``yaw``, or None (no
    face, or none whose points are :func:`face_like`)."""
    view = mesh_view(mesh, meta, yaw, where=where)
    try:
        s = auto.suggest(view.image)
        pts, _ = lift_on_view(mesh, view, s.points)
    except HeadfitError:
        return None
    return (s, pts, view) if pts and face_like(pts) else None


def suggest_on_mesh(mesh, meta=None, where=None, yaws=SEARCH_YAWS):
    """The detector's landmarks on a mesh scan, from rendered views.

    The views of :data:`SEARCH_YAWS` (then all round when none sees a face) are searched; the one
    where the face looks most straight at the camera (the detector's own head-yaw estimate) is
    turned to face it squarely and gives the points; a point it could not place comes from the
    next best view. Returns ``(points3d in the scan's frame, info)``; ``info``: ``views`` (the
    yaws that found the face, the one used first), ``shaded``, ``yaw`` (of the view used).

    Raises
    ------
    HeadfitError
        No view found a face (or the detector is not installed).
    """
    auto.require()
    found = []
    for ring in (tuple(yaws), ALL_ROUND):
        found = [(yaw, d) for yaw in ring if (d := _detect(mesh, meta, yaw, where)) is not None]
        if found:
            break
    if not found:
        shaded = _meshes(mesh, face_axes(meta, where))[1]
        raise HeadfitError("no face found in any rendered view of the mesh scan"
                           + (" (it has no colour: shaded views only)" if shaded else ""), path=where)
    yaw, best = min(found, key=lambda f: abs(f[1][0].yaw_deg))
    # turn the view by the face's remaining yaw, whichever way makes it more frontal
    for turn in (yaw - best[0].yaw_deg, yaw + best[0].yaw_deg):
        if abs(best[0].yaw_deg) < 5.0:
            break
        d = _detect(mesh, meta, turn, where)
        if d is not None and abs(d[0].yaw_deg) < abs(best[0].yaw_deg):
            yaw, best = turn, d
            found.append((turn, d))
    points = dict(best[1])
    for _, (_, pts, _) in sorted(found, key=lambda f: abs(f[1][0].yaw_deg)):
        points.update({n: p for n, p in pts.items() if n not in points})
    return points, {"views": [f[0] for f in found], "shaded": best[2].shaded, "yaw": yaw}
