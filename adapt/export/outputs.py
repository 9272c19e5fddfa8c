"""The output folder of ``headfit adapt`` — the contract other tools rely on.

``OUT/`` (written into a temporary folder and swapped in whole, :func:`headfit.atomic.output_dir`):

``head.glb``          glTF 2.0 binary: textured skin, eyes and teeth, metres, +Y up, looking +Z
``head.obj``/``head.mtl``/``head_texture.jpg``  the same head for tools without glTF (mm)
``head_normal.png``   the scan's relief as a tangent-space normal map (8-bit, linear; the glb's
                      ``normalTexture``, the MTL's ``norm``/``bump``), when it was baked
``rig.json``          the adapted rig (``format``/``version`` of :mod:`prototype.rig`) plus its
                      points evaluated on the adapted skin (head frame, mm); with ``--lod 1|2``
                      a ``lod`` entry: the level, vertex counts and how the fine skin's indices
                      relate to the coarse skin the rig is bound to (:mod:`adapt.fit.lod`)
``landmarks3d.json``  ``{"units", "frame": "scan", "points": {name: [x, y, z]}}``: every
                      prototype landmark on the adapted skin, in the scan's own frame and units
``report.json``       inputs, timings, residuals, counts, the 4×4 scan→head transform, warnings
``preview.png``       front / three-quarter / profile and two expressions
"""

from __future__ import annotations

import time
from pathlib import Path

import cv2
import numpy as np

from adapt.export import normalmap
from adapt.export.gltf import skin_arrays, write_glb
from adapt.fit.lod import lod_info
from adapt.export.png import image_png, skin_jpeg
from headfit.atomic import MARK, output_dir, write_bytes, write_json, write_text
from headfit.jsonio import json_default, jsonable
from headfit.memo import LRU, content_key
from prototype.facs import controls_for
from prototype.render import contact_sheet, prepare, render, render_pose

LANDMARKS_FORMAT = "headfit-landmarks3d"
PREVIEW_EXPRESSIONS = ("happiness", "surprise")


def landmarks_in_scan(head, units: str) -> dict:
    """Every landmark of ``head`` mapped back into the scan's frame and units."""
    inv = np.linalg.inv(np.asarray(head.scan_to_head, float))
    pts = {}
    for n, p in head.landmarks.items():
        q = inv[:3, :3] @ np.asarray(p, float) + inv[:3, 3]
        pts[n] = [float(x) for x in q]
    return {"format": LANDMARKS_FORMAT, "version": 1, "units": units, "frame": "scan", "points": pts}


_TEXT = LRU(16)  # OBJ lines that depend on the prototype only (faces, uv): content -> text


def _cached_rows(fmt, arr, rows):
    """``rows(fmt, arr)``, kept for arrays every head of a prototype shares (its faces and uv)."""
    return _TEXT.get((fmt, content_key(arr)), lambda: rows(fmt, np.asarray(arr)))


def units_comment(units: str | None = None) -> str:
    """The OBJ/MTL header line that says the file's units (the head frame is always mm; the
    scan's own units when the writer knows them)."""
    return f"# units: millimetres (scan units {units or 'unknown'}; glb: metres)"


def write_obj(head, folder, stem: str = "head", texture_image: bytes | None = None, units: str | None = None,
              normal_image: bytes | None = None) -> list[str]:
    """``head.obj`` + ``head.mtl`` (+ ``head_texture.jpg``, ``head_normal.png``): skin with the
    atlas, parts as objects.

    ``texture_image``: the JPEG bytes of ``head.texture`` when the caller has them (the glb's,
    :func:`adapt.export.png.skin_jpeg`); ``normal_image`` likewise the PNG of
    ``head.normal_map`` (:func:`adapt.export.normalmap.normal_png`); ``units``: the scan's
    units, for the header comments (default: ``head.report["inputs"]["units"]``)."""
    folder = Path(folder)
    units = units or (head.report.get("inputs") or {}).get("units")
    lines = [f"# {MARK}: an adapted head (head frame: +y up, looking +z, millimetres)", units_comment(units),
             f"mtllib {stem}.mtl"]
    mtl = [f"# {MARK}", units_comment(units)]
    files = [f"{stem}.obj", f"{stem}.mtl"]
    tex = head.texture
    mtl += ["newmtl skin", "Ka 0 0 0", "Kd 1 1 1", "Ks 0.05 0.05 0.05", "Ns 20", "illum 2"]
    if tex is not None:
        mtl.append(f"map_Kd {stem}_texture.jpg")
        # the glb's own bytes inside an output folder; encoded here for a standalone export
        # (skin_jpeg marks them, so a rerun may replace the file)
        write_bytes(folder / f"{stem}_texture.jpg", skin_jpeg(tex) if texture_image is None else texture_image)
        files.append(f"{stem}_texture.jpg")
    nmap = getattr(head, "normal_map", None)
    if nmap is not None and head.uv is not None:
        # a tangent-space normal map: "norm" (the Wavefront extension three.js and tinyobjloader
        # read), "bump" (what Blender's importer makes a Normal Map node of)
        mtl += [f"norm {stem}_normal.png", f"bump {stem}_normal.png"]
        write_bytes(folder / f"{stem}_normal.png", normalmap.normal_png(nmap) if normal_image is None else normal_image)
        files.append(f"{stem}_normal.png")
    off = 0
    out = []

    def rows(fmt, arr):
        # one %-format over the whole array (one call, not one f-string per row), same text
        arr = np.asarray(arr)
        return ("\n".join([fmt] * len(arr))) % tuple(arr.reshape(-1).tolist()) if len(arr) else ""

    def block(name, V, F, uv=None, mat="skin"):
        nonlocal off
        out.append(f"o {name}")
        out.append(rows("v %.5f %.5f %.5f", np.asarray(V, float)))
        if uv is not None:
            out.append(_cached_rows("vt %.6f %.6f", np.asarray(uv, float), rows))
        out.append(f"usemtl {mat}")
        F = np.asarray(F, np.int64) + off + 1
        if uv is not None:
            out.append(_cached_rows("f %d/%d %d/%d %d/%d", np.repeat(F, 2, axis=1), rows))
        else:
            out.append(_cached_rows("f %d %d %d", F, rows))
        off += len(V)

    sv, sf, suv, _ = skin_arrays(head)  # head.lod's finer skin when it has one
    block("skin", sv, sf, suv if tex is not None or nmap is not None else None)
    # Parts carry no UVs in the OBJ: keep the vt index space aligned by writing them last with
    # plain "f a b c" faces (vt indices are never referenced for them).
    for name, p in head.parts.items():
        c = tuple(p.color) if getattr(p, "color", None) is not None else (0.9, 0.9, 0.9)
        mtl += ["", f"newmtl {name}", "Ka 0 0 0", "Kd {:.4f} {:.4f} {:.4f}".format(*c[:3]), "illum 2"]
        block(name, p.vertices, p.faces, None, name)
    write_text(folder / f"{stem}.obj", "\n".join(lines + out) + "\n")
    write_text(folder / f"{stem}.mtl", "\n".join(mtl) + "\n")
    return files


def rig_json(head) -> dict:
    """The rig (skin-relative, as :meth:`prototype.rig.Rig.to_json`) plus evaluated points."""
    if head.rig is None:
        return {"format": "headfit-rig", "version": 1, "rig": None}
    d = head.rig.to_json()
    lod = getattr(head, "lod", None)
    if lod is not None:  # the glb's and OBJ's skin is finer than the one the rig is bound to
        d["lod"] = {"skin": "the rig is bound to the coarse skin (level 0)", **lod_info(lod)}
    br = head.bound_rig()
    d["evaluated"] = {
        "frame": "head", "units": "mm",
        "jaw_pivot": [float(x) for x in br.jaw_pivot],
        "jaw_axis": [float(x) for x in br.jaw_axis],
        "eye_centres": {s: [float(x) for x in c] for s, c in br.eye_centres.items()},
        "scale": float(br.scale),
        "muscles": br.muscle_summary(),  # plain values (numpy ones are converted when written)
    }
    return d


#: Preview tiles are ray cast at this multiple of their size, one ray per pixel, and area-
#: averaged down: that smooths the silhouettes about as well as the renderer's 2×2
#: supersampling with far fewer rays (at 1.0 the cheeks' outline shows stair-steps).
PREVIEW_OVERSAMPLE = 1.125


def _render(prepared, view, size):
    """One square preview tile, and its full-resolution render. ``prepared`` is
    :func:`prototype.render.prepare` of the meshes (one Embree scene for several views);
    :func:`prototype.render.render` casts rays only where the head's projection is, the rest is
    background."""
    big = int(round(size * PREVIEW_OVERSAMPLE))
    img = render(prepared["meshes"], view=view, size=(big, big), supersample=1, prepared=prepared)
    return _tile(img, size), img


def _tile(img, size):
    """A full-resolution preview render area-averaged down to the tile size."""
    return img if len(img) == size else cv2.resize(img, (size, size), interpolation=cv2.INTER_AREA)


def preview_image(head, size: int = 256) -> np.ndarray:
    """Front, three-quarter and profile of the adapted head, plus two expressions (uint8)."""
    images, labels = [], []
    neutral = prepare(head.meshes_for_render())  # one Embree scene for the three views
    for view in ("front", "three_quarter", "profile"):
        tile, img = _render(neutral, view, size)
        images.append(tile)
        labels.append(view.replace("_", "-"))
        if view == "three_quarter":
            quarter = img
    br = head.bound_rig() if head.rig is not None else None
    if br is not None:
        for ex in PREVIEW_EXPRESSIONS:
            w = controls_for(ex)
            # only the face moves: the neutral three-quarter render with its pixels cast again
            posed = head.meshes_for_render(br.deform(w), br.part_transforms(w))
            images.append(_tile(render_pose(posed, neutral, quarter, "three_quarter"), size))
            labels.append(ex)
    return contact_sheet(images, labels, cols=len(images))


def _glb(head, path, texture_image=None, normal_image=None) -> str:
    """Write ``head.glb`` (:func:`adapt.export.gltf.write_glb`); returns the writer's name for the report."""
    write_glb(head, path, texture_image=texture_image, normal_image=normal_image)
    return "adapt.export.gltf"


#: The kind of output folder :func:`write_outputs` writes (see :func:`headfit.atomic.check_output_dir`).
KIND = "adapt"


def write_outputs(head, out_dir, units: str = "mm", timings: dict | None = None, t_start: float | None = None,
                  preview: bool = True, inputs=()) -> dict:
    """Write the output folder atomically; completes ``head.report`` (timings, files).

    ``inputs``: the paths the head was made from; ``out_dir`` may not be, hold or lie in one.
    """
    rep = head.report
    timings = rep.setdefault("timings", {}) if timings is None else timings
    rep["timings"] = timings
    with output_dir(out_dir, inputs=inputs, kind=KIND) as tmp:
        t = time.perf_counter()
        files = ["head.glb"]
        # one JPEG of the texture for the glb and head_texture.jpg
        jpg = None
        if head.texture is not None:
            jpg = skin_jpeg(head.texture)
        nmap = getattr(head, "normal_map", None)  # and one PNG of the normal map
        npng = normalmap.normal_png(nmap) if nmap is not None else None
        rep["glb_writer"] = _glb(head, tmp / "head.glb", jpg, npng)
        timings["glb"] = time.perf_counter() - t
        t = time.perf_counter()
        files += write_obj(head, tmp, texture_image=jpg, units=units, normal_image=npng)
        # numpy values converted as met rather than by a copy of the tree
        write_json(tmp / "rig.json", rig_json(head), indent=None, default=json_default)
        write_json(tmp / "landmarks3d.json", landmarks_in_scan(head, units))
        files += ["rig.json", "landmarks3d.json"]
        timings["files"] = time.perf_counter() - t
        if preview:
            t = time.perf_counter()
            write_bytes(tmp / "preview.png", image_png(preview_image(head), fast=True))
            files.append("preview.png")
            timings["preview"] = time.perf_counter() - t
        files.append("report.json")
        rep["files"] = files
        if t_start is not None:
            timings["total"] = time.perf_counter() - t_start
        write_json(tmp / "report.json", jsonable(rep))
    return rep
