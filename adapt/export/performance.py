"""Performance-driven animation: a face tracker's ARKit curves played on a head's own targets.

A *take* (:class:`Take`) is what a face tracker records: for each of ARKit's 52 names a weight
per frame. Two sources are read:

* a CSV of ARKit curves (:func:`read_arkit_csv`): Live Link Face's takes (``Timecode`` as
  ``HH:MM:SS:FF.fff``, ``BlendShapeCount``, then ``EyeBlinkLeft``, ``JawOpen``, … capitalised,
  and head and eye rotations, which are not blendshapes and are left out), or any CSV with a
  ``time`` column in seconds and ARKit-named columns;
* a video (:func:`take_from_video`): MediaPipe's per-frame blendshape scores
  (:func:`landmarks.auto.blendshapes`, the ``auto`` extra), which it names as ARKit does.

A take is played the way a morph-only client plays the glb (:mod:`adapt.export.gltf`): each
weight on the file's own target of that name, on every mesh that has one (skin, lower teeth,
mouth socket, eyeballs), no joint turned (:func:`posed_meshes`, :func:`render_take`). It is
written as an animation clip into the glb (:func:`add_take_to_glb`), as a movie or frames
(:func:`adapt.export.animate.write_frames`) and as per-frame JSON (:func:`take_json`).

Smoothing (:meth:`Take.smoothed`) is a zero-phase Gaussian in time: trackers jitter frame to
frame (MediaPipe's scores more than a phone's depth camera), and a filter that runs both ways
does not delay the mouth behind the sound.
"""

from __future__ import annotations

import csv
import re
from dataclasses import dataclass, replace
from pathlib import Path

import numpy as np
from scipy.ndimage import gaussian_filter1d

from adapt.export.arkit import ARKIT_NAMES
from adapt.export.glb import MM_TO_M, GlbBuilder
from adapt.export.glb_read import morph_targets, read_glb
from headfit import atomic
from headfit.atomic import MARK
from headfit.errors import HeadfitError

#: Frame rates a Live Link Face timecode's frame field counts in (the take's rate is inferred
#: as the smallest of these above its largest frame number).
TIMECODE_RATES = (24.0, 25.0, 30.0, 48.0, 50.0, 60.0, 120.0)
_TIMECODE = re.compile(r"^(\d+):(\d+):(\d+)[:;.](\d+)(?:\.(\d+))?$")
_ARKIT_BY_LOWER = {n.lower(): n for n in ARKIT_NAMES}
#: What a take JSON says it is.
TAKE_FORMAT = "headfit-arkit-take"


@dataclass
class Take:
    """ARKit weights over time: ``times`` (F,) seconds from 0, ``weights`` {ARKit name: (F,)}."""

    times: np.ndarray
    weights: dict
    source: str = ""

    def frames(self, fps: float):
        """The take resampled at ``fps`` (linear between its samples): ``(times, [{name: w}])``.

        >>> t = Take(np.array([0.0, 1.0]), {"jawOpen": np.array([0.0, 1.0])})
        >>> times, frames = t.frames(4)
        >>> times.tolist(), [round(f["jawOpen"], 2) for f in frames]
        ([0.0, 0.25, 0.5, 0.75, 1.0], [0.0, 0.25, 0.5, 0.75, 1.0])
        """
        times = np.arange(0.0, float(self.times[-1]) + 1e-9, 1.0 / fps)
        cols = {n: np.interp(times, self.times, w) for n, w in self.weights.items()}
        return times, [{n: float(c[i]) for n, c in cols.items()} for i in range(len(times))]

    def smoothed(self, seconds: float) -> "Take":
        """The take low-passed by a zero-phase Gaussian of ``seconds`` (standard deviation),
        weights kept in [0, 1]; unchanged for ``seconds`` <= 0 or a single frame."""
        if seconds <= 0 or len(self.times) < 2:
            return self
        dt = float(np.median(np.diff(self.times)))
        sigma = seconds / max(dt, 1e-9)
        return replace(self, weights={n: np.clip(gaussian_filter1d(np.asarray(w, float), sigma, mode="nearest"), 0, 1)
                                      for n, w in self.weights.items()})


def arkit_name(column: str) -> str | None:
    """The ARKit name of a CSV column (``EyeBlinkLeft``, ``eyeBlinkLeft``, ``eye_blink_left``),
    None for anything else (timecode, head rotation).

    >>> arkit_name("JawOpen"), arkit_name("eye_blink_left"), arkit_name("HeadYaw")
    ('jawOpen', 'eyeBlinkLeft', None)
    """
    return _ARKIT_BY_LOWER.get(re.sub(r"[^a-z]", "", column.strip().lower()))


def _timecode_seconds(codes, where):
    """Seconds from the first of Live Link Face timecodes ``HH:MM:SS:FF(.fff)``."""
    parts = []
    for i, c in enumerate(codes):
        m = _TIMECODE.match(c.strip())
        if not m:
            raise HeadfitError(f"row {i + 2}: timecode {c!r} is not HH:MM:SS:FF", path=where)
        h, mi, s, f = (int(x) for x in m.groups()[:4])
        sub = float(f"0.{m.group(5)}") if m.group(5) else 0.0
        parts.append((h * 3600 + mi * 60 + s, f + sub))
    top = max(f for _, f in parts)
    rate = next((r for r in TIMECODE_RATES if top < r), None)
    if rate is None:
        raise HeadfitError(f"timecode frame numbers reach {top:g}: no frame rate up to 120 explains them", path=where)
    t = np.array([s + f / rate for s, f in parts])
    return t - t[0]


def read_arkit_csv(path) -> Take:
    """A take from a CSV of ARKit curves (module docstring).

    Raises
    ------
    HeadfitError
        One line naming the file: unreadable, no ARKit column, no time column, a value that is
        not a number, times that do not increase.
    """
    path = Path(path)
    try:
        with path.open(newline="", encoding="utf-8-sig") as f:
            rows = list(csv.reader(f))
    except (OSError, UnicodeDecodeError) as e:
        raise HeadfitError(f"cannot read the CSV ({getattr(e, 'strerror', None) or e})", path=path) from None
    rows = [r for r in rows if any(c.strip() for c in r)]
    if len(rows) < 2:
        raise HeadfitError("no rows of ARKit curves in the CSV", path=path)
    head, body = [c.strip() for c in rows[0]], rows[1:]
    names = {i: arkit_name(c) for i, c in enumerate(head) if arkit_name(c)}
    if not names:
        raise HeadfitError("no ARKit-named column (EyeBlinkLeft, JawOpen, … or eyeBlinkLeft, …)", path=path)
    lower = [c.lower() for c in head]
    if any(len(r) < len(head) for r in body):
        bad = next(i for i, r in enumerate(body) if len(r) < len(head))
        raise HeadfitError(f"row {bad + 2} has {len(body[bad])} values for {len(head)} columns", path=path)
    if "timecode" in lower:
        times = _timecode_seconds([r[lower.index("timecode")] for r in body], path)
    elif any(c in lower for c in ("time", "seconds", "t")):
        col = next(lower.index(c) for c in ("time", "seconds", "t") if c in lower)
        times = np.array([_number(r[col], i, head[col], path) for i, r in enumerate(body)])
        times = times - times[0]
    else:
        raise HeadfitError("no time column (Timecode HH:MM:SS:FF, or time in seconds)", path=path)
    if len(times) > 1 and not np.all(np.diff(times) > 0):
        i = int(np.flatnonzero(np.diff(times) <= 0)[0])
        raise HeadfitError(f"row {i + 3}: time does not increase", path=path)
    weights = {n: np.clip([_number(r[i], k, head[i], path) for k, r in enumerate(body)], 0.0, 1.0)
               for i, n in names.items()}
    return Take(times, weights, source=str(path))


def _number(text, row, column, where) -> float:
    try:
        x = float(text)
    except ValueError:
        x = float("nan")
    if not np.isfinite(x):
        raise HeadfitError(f"row {row + 2}, column {column}: {text!r} is not a number", path=where)
    return x


def take_from_video(path, fps: float | None = None) -> Take:
    """A take from a video: MediaPipe's blendshape scores of every frame (at most ``fps``
    frames a second; default the video's own rate). Frames where no face is found take their
    neighbours' scores (linear in time); none at all is an error.

    Raises
    ------
    HeadfitError
        Unreadable video, no face in any frame, or the detector not installed (the ``auto``
        extra).
    """
    import cv2  # lazy: OpenCV's video reader, only takes from video need it

    from landmarks import auto  # lazy: the optional detector (the auto extra)

    auto.require()
    path = Path(path)
    cap = cv2.VideoCapture(str(path))
    if not cap.isOpened():
        raise HeadfitError("cannot read the video", path=path)
    rate = cap.get(cv2.CAP_PROP_FPS) or 30.0
    step = max(1, int(round(rate / fps))) if fps else 1
    times, scores, i = [], [], 0
    try:
        while True:
            ok, frame = cap.read()
            if not ok:
                break
            if i % step == 0:
                times.append(i / rate)
                scores.append(auto.blendshapes(frame[..., ::-1]))
            i += 1
    finally:
        cap.release()
    seen = [k for k, s in enumerate(scores) if s]
    if not times:
        raise HeadfitError("the video has no frames", path=path)
    if not seen:
        raise HeadfitError("no face found in any frame of the video", path=path)
    t = np.asarray(times)
    names = [n for n in ARKIT_NAMES if n in scores[seen[0]]]
    weights = {n: np.interp(t, t[seen], [scores[k][n] for k in seen]) for n in names}
    return Take(t - t[0], weights, source=str(path))


def glb_targets(g, bin_) -> dict:
    """The file's morph targets by mesh and name, in millimetres (the head frame)."""
    return {m: {n: d / MM_TO_M for n, d in ts.items()} for m, ts in morph_targets(g, bin_).items()}


def posed_meshes(head, targets: dict, weights: dict):
    """Mesh dicts for :func:`prototype.render.render` (skin and parts) with ``weights`` on the
    file's targets of those names (``targets``: :func:`glb_targets`), as a morph-only client
    shows them; names a mesh lacks leave it alone."""
    def posed(rest, mesh_targets):
        v = np.array(rest, float)
        for n, w in weights.items():
            d = mesh_targets.get(n)
            if d is not None and w:
                v += w * d
        return v

    parts = {name: replace(p, vertices=posed(p.vertices, targets.get(name, targets.get(f"{name}_mesh", {}))))
             for name, p in head.parts.items()}
    return replace(head, vertices=posed(head.vertices, targets.get("skin", {})), parts=parts).meshes_for_render()


def render_take(head, targets: dict, frames, size=(512, 512), view="front"):
    """Render each frame's ``{ARKit name: weight}`` (:func:`posed_meshes`); yields uint8 images.
    The camera is fixed from the rest pose so the head moves, not the framing."""
    from prototype.render import orbit_camera, render  # lazy: the renderer builds Embree scenes

    cam = orbit_camera(np.concatenate([head.vertices] + [p.vertices for p in head.parts.values()]), view, 0.0)
    for w in frames:
        yield render(posed_meshes(head, targets, w), camera=cam, size=tuple(size))


def add_take_to_glb(glb_path, name: str, times, frames) -> int:
    """Add (or replace) the animation ``name``: ``frames`` on the file's targets of those names
    on every mesh (:func:`adapt.export.gltf.add_named_clip`), written back atomically. Only a
    glb headfit wrote is changed. Returns the number of meshes keyed."""
    from adapt.export.gltf import add_named_clip  # lazy: the writer module, only --add-clip needs it

    g, bin_ = read_glb(glb_path)
    if (g.get("asset", {}).get("extras") or {}).get("written_by") != MARK:
        raise HeadfitError("was not written by headfit: its animations are left alone", path=glb_path)
    g["animations"] = [a for a in g.get("animations", []) if a.get("name") != name]
    b = GlbBuilder.from_glb(g, bin_)
    meshes = [(i, (g["meshes"][n["mesh"]].get("extras") or {}).get("targetNames", []))
              for i, n in enumerate(g.get("nodes", [])) if "mesh" in n]
    if add_named_clip(b, name, times, frames, meshes) is None:
        raise HeadfitError("the take names no target the glb has", path=glb_path)
    atomic.write_bytes(glb_path, b.glb())
    return len(b.g["animations"][-1]["channels"])


def take_json(take: Take, times, frames, fps: float) -> dict:
    """The per-frame JSON of a played take: its source, rate and every frame's weights."""
    return {"format": TAKE_FORMAT, "written_by": MARK, "source": take.source, "fps": fps,
            "names": sorted(take.weights),
            "frames": [{"t": round(float(t), 6), "weights": {n: round(w, 5) for n, w in f.items()}}
                       for t, f in zip(times, frames)]}
