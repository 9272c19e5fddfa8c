"""A scan's landmarks, in 3D on F*: what ``adapt`` reads before it adapts.

Clicks (a ``landmarks.json``, an iBUG ``.pts``), 3D landmark files (``.pp``, ``.npy``, ``.txt``,
a JSON of ``[x, y, z]``), the detector's suggestions (``--auto-landmarks``) or clicks and
suggestions together; for a mesh scan, clicks on its rendered front view and the detector on
rendered views (:mod:`adapt.scan.views`). 2D points are lifted (Zhang eqs 1–2,
:mod:`landmarks.lift`), 3D ones only checked to lie on the scan.
"""

from __future__ import annotations

import dataclasses
from pathlib import Path

import numpy as np

from adapt.scan import views
from headfit.errors import HeadfitError
from landmarks import auto
from landmarks.io import Landmarks, Points3D, read_landmark_file
from landmarks.lift import check_points3d, lift_landmarks
from landmarks.merge import merge_clicks_and_suggestions
from landmarks.names import PAPER_SIX_IBUG, REQUIRED, required_from_ibug


def read_points(scan, target, landmarks_file=None, auto_landmarks=False, warnings=None):
    """Landmarks of a scan, lifted: the clicks (the given file or the folder's landmarks.json),
    the detector's suggestions (``auto_landmarks``), or both — the clicks win and the detector
    supplies the rest, carried onto the clicks (:mod:`landmarks.merge`).

    The file may be any landmark file (:func:`landmarks.io.read_landmark_file`): 2D clicks
    (``landmarks.json``, an iBUG ``.pts`` on the scan's reflectance) are lifted; 3D points
    (``.pp``, ``.npy``, ``.txt``, a JSON of ``[x, y, z]``, in the scan's units unless the JSON
    says otherwise) are only checked to lie on F* (:func:`landmarks.lift.check_points3d`). A
    file with iBUG-68 names only gives the required points from ibug37/40/43/46/52, with a
    warning. Returns ``(points3d, landmarks)``: the lifted points and what was read."""
    warnings = [] if warnings is None else warnings
    f = landmarks_file if landmarks_file is not None else (
        scan.files.get("landmarks") or Path(scan.folder) / "landmarks.json")
    has_clicks = landmarks_file is not None or Path(f).exists()
    if not auto_landmarks and not has_clicks:
        raise HeadfitError("no landmarks.json in the scan folder (click them with `headfit click`, "
                           "or give a landmark file, or ask for automatic landmarks)", path=scan.folder,
                           options=("landmarks_file", "auto_landmarks"))
    image = Path(scan.files.get("reflectance") or "reflectance.png").name
    # refuses names given twice (json would keep the last silently)
    clicks = read_landmark_file(f, image=image) if has_clicks else None
    if isinstance(clicks, Points3D):
        given, taken = required_from_ibug(clicks.in_units(target.units or "mm"), REQUIRED)
    elif clicks is not None:
        given, taken = required_from_ibug(clicks.points, REQUIRED)
        clicks = dataclasses.replace(clicks, points=given)
    if clicks is not None and taken:
        warnings.append(f"{clicks.where()}: {', '.join(taken)} taken from their iBUG-68 points "
                        f"({', '.join(PAPER_SIX_IBUG[n] for n in taken)})")
    if scan.mesh is not None and not isinstance(clicks, Points3D) and (clicks is None
                                                                       or clicks.image == views.VIEW_IMAGE):
        return _points_on_views(scan, target, clicks, auto_landmarks, warnings)
    if isinstance(clicks, Points3D):
        pts, w = check_points3d(target, given, required=() if auto_landmarks else REQUIRED, where=clicks.where())
        warnings.extend(w)
        if not auto_landmarks:
            return pts, clicks
        # 3D points win; the detector's suggestions, lifted, supply the rest (no 2D warp to carry
        # them onto the file's points: those are not on the image)
        if scan.mesh is not None:  # a mesh scan: the detector on its rendered views
            found, _ = views.suggest_on_mesh(scan.mesh, scan.meta, where=scan.files.get("range"))
            rest, w = check_points3d(target, {n: p for n, p in found.items() if n not in pts}, required=(),
                                     where=clicks.where())
            warnings.extend(w)
            warnings.append(f"{len(pts)} landmarks from the 3D file, {len(rest)} more from the detector")
            return {**rest, **pts}, clicks
        suggestion = auto.suggest(scan.reflectance)
        rest = {n: xy for n, xy in suggestion.points.items() if n not in pts}
        lm = Landmarks(image=image, points=rest, extra={"suggested": sorted(rest)}, path=clicks.path)
        lifted = _lift_keeping_what_lifts(target, lm, warnings, required=[n for n in REQUIRED if n not in pts])
        warnings.append(f"{len(pts)} landmarks from the 3D file, {len(lifted)} more from the detector")
        return {**lifted, **pts}, clicks
    if not auto_landmarks:
        pts, w = lift_landmarks(target, clicks, required=REQUIRED)
        warnings.extend(w)
        return pts, clicks
    suggestion = auto.suggest(scan.reflectance)
    if clicks is not None and clicks.image != image:
        warnings.append(f"the clicks are on {clicks.image}, the detector ran on {image}: clicks only")
        pts, w = lift_landmarks(target, clicks, required=REQUIRED)
        warnings.extend(w)
        return pts, clicks
    if clicks is None:
        lm = Landmarks(image=image, points=dict(suggestion.points), extra={"suggested": True})
        low = list(suggestion.low_confidence)
    else:
        points, source, _ = merge_clicks_and_suggestions(clicks.points, suggestion.points, suggestion.confidence)
        suggested = sorted(n for n, s in source.items() if s == "suggested")
        lm = Landmarks(image=image, points=points, extra={**clicks.extra, "suggested": suggested})
        warnings.append(f"{len(points) - len(suggested)} clicked landmarks, {len(suggested)} more from the "
                        "detector carried onto the clicks")
        low = [n for n in suggestion.low_confidence if source.get(n) == "suggested"]
    if low:
        warnings.append(f"low-confidence suggested landmarks: {', '.join(low)}")
    return _lift_keeping_what_lifts(target, lm, warnings), lm


def _points_on_views(scan, target, clicks, auto_landmarks, warnings):
    """A mesh scan's landmarks (:mod:`adapt.scan.views`): clicks on its rendered front view,
    lifted by the view's camera; the detector on rendered views, its points taken on the mesh;
    both — the clicks win, the detector's points carried onto them in the view."""
    mesh, where = scan.mesh, scan.files.get("range")
    found = None
    if auto_landmarks:
        found, info = views.suggest_on_mesh(mesh, scan.meta, where=where)
        warnings.append(f"landmarks suggested on rendered views of the mesh (yaw {info['yaw']:+.0f} degrees)"
                        + ("; it has no colour: shaded views" if info["shaded"] else ""))
    if clicks is None:
        pts, w = check_points3d(target, found, required=REQUIRED, where=where)
        warnings.extend(w)
        return pts, Landmarks(image=views.VIEW_IMAGE, points={}, extra={"suggested": True})
    stated = clicks.extra.get("view") if isinstance(clicks.extra.get("view"), dict) else {}
    view = views.mesh_view(mesh, scan.meta, yaw=float(stated.get("yaw", 0.0)),
                           size=tuple(stated.get("size", views.VIEW_SIZE)), where=where)
    points = dict(clicks.points)
    if found:
        xy, _ = view.camera.project(np.array(list(found.values())) @ view.to_view.T, *view.size)
        suggested = {n: tuple(map(float, p)) for n, p in zip(found, xy)}
        points, source, _ = merge_clicks_and_suggestions(points, suggested, {n: 0.8 for n in suggested})
        warnings.append(f"{sum(s != 'suggested' for s in source.values())} clicked landmarks, "
                        f"{sum(s == 'suggested' for s in source.values())} more from the detector carried onto them")
    pts, w = views.lift_on_view(mesh, view, points, required=REQUIRED)
    warnings.extend(w)
    return pts, clicks


def _lift_keeping_what_lifts(target, lm, warnings, required=REQUIRED) -> dict:
    """Lift every suggested point (:func:`landmarks.lift.lift_landmarks`): one that does not lift
    (the jaw line beyond the silhouette, a hairline above the picture) is dropped with a warning;
    a required one over a hole is placed rather than refused where it can be."""
    pts, w = lift_landmarks(target, lm, required=required)
    warnings.extend(w)
    return pts
