"""Offline animation: expression or keyframe tracks rendered on the CPU (prototype.render).

Also :func:`head_from_glb`, which rebuilds a :class:`adapt.head.Head` (rest skin, UVs,
texture, parts, landmarks, masks, rig) from one of our ``head.glb`` files — the single source
``headfit animate`` and ``headfit export`` read, so they work on any OUT folder that has the
glb, whatever else it holds.
"""

from __future__ import annotations

import contextlib
import itertools
import subprocess
import tempfile
from fractions import Fraction
from pathlib import Path

import cv2
import numpy as np
from PIL import Image

from adapt.export.clips import expression_track
from adapt.export.glb import MM_TO_M
from adapt.export.glb_read import read_accessor, read_glb
from adapt.export.viewer import find_glb
from adapt.head import Head
from headfit import atomic
from headfit.atomic import MARK  # embedded in every movie: how headfit recognises its own files
from headfit.errors import HeadfitError
from prototype.facs import UNIVERSAL, controls_for
from prototype.keyframes import duration, read_keyframes
from prototype.keyframes import sample as sample_keyframes
from prototype.model import Part
from prototype.render import contact_sheet, orbit_camera, render
from prototype.rig import Rig

MOVIE_SUFFIXES = (".mp4", ".gif")


# --------------------------------------------------------------------------- glb → Head

def head_from_glb(path, parsed=None):
    """Rebuild the head (head frame, mm) from a glb written by :func:`adapt.export.gltf.write_glb`
    (``parsed``: its :func:`adapt.export.glb_read.read_glb` when the caller has read it)."""
    g, b = read_glb(path) if parsed is None else parsed
    nodes = g.get("nodes", [])
    try:
        skin_i = next(i for i, n in enumerate(nodes) if n.get("name") == "skin" and "mesh" in n)
    except StopIteration:
        raise HeadfitError("no 'skin' node: not a headfit glb", path=path) from None
    extras = (nodes[skin_i].get("extras") or {}).get("headfit", {})
    v, f, uv, tex, _ = _mesh_arrays(g, b, nodes[skin_i]["mesh"], path)
    if extras.get("lod"):  # a finer level of detail was written; the rig is the coarse skin's
        v, f, uv = _coarse_skin(v, f, uv, extras["lod"])
    parts = _parts(g, b, skin_i, path)
    rig = None
    if extras.get("rig"):
        try:
            rig = Rig.from_json(extras["rig"], path=path)
        except HeadfitError:
            rig = None
    n = len(v)
    masks = {}
    for k, idx in (extras.get("masks") or {}).items():
        m = np.zeros(n, bool)
        idx = np.asarray(idx, np.int64)
        m[idx[idx < n]] = True  # (a finer level's new vertices are not the rig's)
        masks[k] = m
    lms = {k: np.asarray(p, float) for k, p in (extras.get("landmarks") or {}).items()}
    scene = g.get("scenes", [{}])[g.get("scene", 0)]
    return Head(vertices=v, faces=f, uv=uv, texture=tex, parts=parts, rig=rig, landmarks=lms, masks=masks,
                name=scene.get("name", Path(path).stem))


def _coarse_skin(v, f, uv, lod: dict):
    """The coarse skin (level 0) inside a finer one written by :mod:`adapt.fit.lod`: its
    vertices come first, and fine faces ``4^level·t … 4^level·(t+1)−1`` fill coarse face ``t``,
    whose corners are the first corners of the children at offsets 0, ¼ and ½ of them."""
    k, n = 4 ** int(lod["level"]), int(lod["coarse_vertices"])
    t = np.arange(len(f) // k) * k
    faces = np.column_stack([f[t, 0], f[t + k // 4, 0], f[t + k // 2, 0]])
    return v[:n], faces, None if uv is None else uv[:n]


def _mesh_arrays(g, b, mi, path):
    """``(vertices mm, faces, uv, texture, base colour)`` of mesh ``mi``'s first primitive."""
    p = g["meshes"][mi]["primitives"][0]
    v = read_accessor(g, b, p["attributes"]["POSITION"]).astype(float) / MM_TO_M
    f = read_accessor(g, b, p["indices"]).astype(np.int64).reshape(-1, 3)
    uv = None
    if "TEXCOORD_0" in p["attributes"]:
        t = read_accessor(g, b, p["attributes"]["TEXCOORD_0"]).astype(float)
        uv = np.column_stack([t[:, 0], 1.0 - t[:, 1]])  # back to v = 1 − y/H
    mat = g["materials"][p["material"]]["pbrMetallicRoughness"] if "material" in p else {}
    tex = None
    if "baseColorTexture" in mat:
        img_i = g["textures"][mat["baseColorTexture"]["index"]]["source"]
        bv = g["bufferViews"][g["images"][img_i]["bufferView"]]
        raw = np.frombuffer(b, np.uint8, bv["byteLength"], bv.get("byteOffset", 0))
        im = cv2.imdecode(raw, cv2.IMREAD_COLOR)
        if im is None:
            raise HeadfitError("embedded texture cannot be decoded", path=path)
        tex = (im[..., ::-1].astype(np.float32) / 255.0)
    color = tuple(mat.get("baseColorFactor", [0.9, 0.9, 0.9, 1])[:3])
    return v, f, uv, tex, color


def _parts(g, b, skin_i, path) -> dict:
    """The parts under the skull node, each attached to the nearest holder node above it (rest
    transforms are translations only: our writer)."""
    nodes = g.get("nodes", [])
    parts = {}

    def walk(i, offset, holder):
        n = nodes[i]
        off = offset + np.asarray(n.get("translation", [0, 0, 0]), float) / MM_TO_M
        name = n.get("name", f"node{i}")
        if name in ("skull", "jaw", "eye_L", "eye_R"):
            holder = name
        if "mesh" in n and i != skin_i:
            pv, pf, puv, ptex, col = _mesh_arrays(g, b, n["mesh"], path)
            pname = name[:-5] if name.endswith("_mesh") else name
            jw = ((n.get("extras") or {}).get("headfit") or {}).get("jaw_weight")
            parts[pname] = Part(name=pname, vertices=pv + off, faces=pf, uv=puv, color=col, attach=holder,
                                texture=ptex, jaw_weight=None if jw is None or len(jw) != len(pv) else np.asarray(jw, float))
        for c in n.get("children", []):
            walk(c, off, holder)

    for i, n in enumerate(nodes):
        if n.get("name") == "skull":
            walk(i, np.zeros(3), "skull")
    return parts


def load_head(out):
    """The head of an OUT folder (``OUT/head.glb``) or of a ``.glb`` path."""
    return head_from_glb(find_glb(out))


# --------------------------------------------------------------------------- tracks

def expression_frames(head, name: str, seconds: float = 2.0, fps: float = 24.0):
    """(times, control weights per frame): neutral → ``name`` → hold → neutral."""
    controls = getattr(head.rig, "controls", None)
    return expression_track(controls_for(name, controls=controls), seconds=seconds, fps=fps)


def keyframe_frames(head, path, fps: float = 24.0, seconds: float | None = None):
    """(times, control weights per frame) of a keyframe file (prototype.keyframes format)."""
    kf = read_keyframes(path, controls=getattr(head.rig, "controls", None))
    end = duration(kf) if seconds is None else float(seconds)
    times = np.arange(0.0, end + 1e-9, 1.0 / fps)
    return times, [sample_keyframes(kf, float(t)) for t in times]


# --------------------------------------------------------------------------- rendering

def render_frames(head, frames, size=(512, 512), view="front", pitch: float = 0.0, supersample: int = 1):
    """Render each control-weight dict of ``frames``; yields uint8 (H, W, 3) images.

    The camera is fixed from the rest pose so the head moves, not the framing.
    """
    bound = head.bound_rig()
    cam = orbit_camera(np.concatenate([head.vertices] + [p.vertices for p in head.parts.values()]),
                       view, pitch)
    for w in frames:
        v = bound.deform(w) if w else head.vertices
        T = bound.part_transforms(w) if w else {}
        yield render(head.meshes_for_render(v, T), camera=cam, size=tuple(size), supersample=supersample)


#: The kind of output folder a frames folder is (see :func:`headfit.atomic.check_output_dir`).
FRAMES_KIND = "frames"


def check_output(output, inputs=()) -> None:
    """The output rule for :func:`write_frames`' ``output``: a movie file or a frames folder."""
    output = Path(output)
    if output.suffix.lower() in MOVIE_SUFFIXES:
        atomic.check_output_file(output, inputs)
    elif not output.suffix:
        atomic.check_output_dir(output, inputs, kind=FRAMES_KIND)


def write_frames(images, output, fps: float = 24.0) -> dict:
    """Write images as ``output/frame_0000.png``… or a movie, atomically.

    ``.mp4``: H.264 (yuv420p, ``+faststart``) through imageio-ffmpeg's bundled ffmpeg, which
    browsers play; ``.gif`` through Pillow. Both carry the comment :data:`MARK`.
    Returns ``{"frames", "path", "kind"}`` (and ``"frame_size"`` ``[W, H]`` for ``.mp4``).
    """
    output = Path(output)
    suffix = output.suffix.lower()
    if suffix == ".mp4":
        return _write_mp4(images, output, fps)
    if suffix == ".gif":
        ims = [Image.fromarray(img) for img in images]
        if not ims:
            raise HeadfitError("no frames to write", path=output)
        with atomic.output_file(output) as tmp:
            ims[0].save(tmp, format="GIF", save_all=True, append_images=ims[1:],
                        duration=int(round(1000 / fps)), loop=0, comment=MARK.encode())
        return {"frames": len(ims), "path": str(output), "kind": "gif"}
    if suffix:
        raise HeadfitError(f"unknown movie format {suffix!r} (use .mp4, .gif or a folder name)", path=output)
    with atomic.output_dir(output, kind=FRAMES_KIND) as tmp:
        n = 0
        for i, img in enumerate(images):
            ok, buf = cv2.imencode(".png", np.ascontiguousarray(img[..., ::-1]))
            (tmp / f"frame_{i:04d}.png").write_bytes(buf.tobytes())
            n += 1
    return {"frames": n, "path": str(output), "kind": "png"}


def _even(img):
    """``img`` grown to even width and height by repeating its last column/row (yuv420p
    halves the chroma planes, so x264 refuses odd sizes)."""
    h, w = img.shape[:2]
    if h % 2 or w % 2:
        img = np.pad(img, ((0, h % 2), (0, w % 2), (0, 0)), mode="edge")
    return np.ascontiguousarray(img)


def _write_mp4(images, output, fps):
    """H.264 mp4 of uint8 RGB frames, piped to ffmpeg as raw video; stderr kept for the
    one-line error (a temporary file, not a pipe: a pipe nobody reads can stall ffmpeg)."""
    try:
        import imageio_ffmpeg  # lazy: only .mp4 needs it; a missing or broken install is one error line

        exe = imageio_ffmpeg.get_ffmpeg_exe()
    except (ImportError, RuntimeError) as e:
        raise HeadfitError(f"no ffmpeg to encode mp4 ({e}); pip install 'imageio-ffmpeg>=0.5', "
                           "or write .gif or a folder", path=output) from None
    it = iter(images)
    first = next(it, None)
    if first is None:
        raise HeadfitError("no frames to write", path=output)
    first = _even(first)
    h, w = first.shape[:2]
    rate = str(Fraction(float(fps)).limit_denominator(1001))
    with atomic.output_file(output) as tmp, tempfile.TemporaryFile() as err:
        cmd = [exe, "-hide_banner", "-loglevel", "error", "-y",
               "-f", "rawvideo", "-pix_fmt", "rgb24", "-s", f"{w}x{h}", "-r", rate, "-i", "-", "-an",
               "-c:v", "libx264", "-pix_fmt", "yuv420p", "-crf", "18",
               # the moov index first: a browser starts playing before the whole file arrives
               "-movflags", "+faststart", "-metadata", f"comment={MARK}",
               # the comment (moov/udta) follows the sample tables, past 64 KiB in a 10-minute
               # movie; the track's handler name precedes them (~byte 360 at any length)
               "-metadata:s:v:0", f"handler_name={MARK}", "-f", "mp4", str(tmp)]
        proc = subprocess.Popen(cmd, stdin=subprocess.PIPE, stdout=subprocess.DEVNULL, stderr=err)
        n, broken = 0, False
        try:
            for img in itertools.chain([first], it):
                img = _even(img)
                if img.shape[:2] != (h, w):
                    raise HeadfitError(f"frame {n} is {img.shape[1]}x{img.shape[0]}, not {w}x{h}", path=output)
                try:
                    proc.stdin.write(img.tobytes())
                except BrokenPipeError:  # ffmpeg quit; its reason is in err
                    broken = True
                    break
                n += 1
            with contextlib.suppress(BrokenPipeError):
                proc.stdin.close()
            rc = proc.wait()
        except BaseException:
            proc.kill()
            proc.wait()
            raise
        if rc != 0 or broken:
            err.seek(0)
            lines = [ln.strip() for ln in err.read().decode("utf-8", "replace").splitlines() if ln.strip()]
            why = lines[-1] if lines else f"exit status {rc}"
            raise HeadfitError(f"ffmpeg could not encode the mp4: {why}", path=output)
    return {"frames": n, "path": str(output), "kind": "mp4", "frame_size": [w, h]}


def animate(head, output, expression: str | None = None, keyframes=None, fps: float = 24.0,
            size=(512, 512), seconds: float | None = None, view="front") -> dict:
    """Render an expression (``neutral → it → neutral``) or a keyframe file to ``output``."""
    if head.rig is None:
        raise HeadfitError("the head has no rig to animate")
    if (expression is None) == (keyframes is None):
        raise HeadfitError("give exactly one of an expression or a keyframe file")
    if expression is not None:
        times, frames = expression_frames(head, expression, seconds=seconds or 2.0, fps=fps)
    else:
        times, frames = keyframe_frames(head, keyframes, fps=fps, seconds=seconds)
    info = write_frames(render_frames(head, frames, size=size, view=view), output, fps=fps)
    info.update(fps=fps, seconds=float(times[-1]) if len(times) else 0.0, size=list(size))
    return info


def expression_sheet(head, expressions=None, size=(256, 256), view="front", cols: int = 4):
    """Contact sheet (uint8 image): neutral and each expression at full weight, labelled."""
    names = ["neutral", *(expressions or UNIVERSAL)]
    controls = getattr(head.rig, "controls", None)
    frames = [controls_for(n, controls=controls) if n != "neutral" else {} for n in names]
    return contact_sheet(list(render_frames(head, frames, size=size, view=view, supersample=2)), names, cols=cols)
