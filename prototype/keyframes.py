"""Keyframe animation of the rig: a JSON list of timed expressions / AU / control weights.

File format (UTF-8 JSON), either a list or ``{"keyframes": [...], "ease": "linear"}``::

    [
      {"t": 0.0, "expression": "neutral"},
      {"t": 0.5, "AU12": 0.8, "jaw": 0.2, "ease": "ease"},
      {"t": 1.5, "expression": "surprise", "blink_L": 1.0}
    ]

* ``t``: time in seconds, strictly increasing.
* ``expression``: an expression name (:data:`prototype.facs.EXPRESSIONS`) or a list of names,
  each at weight 1; expression names may also be keys with a weight (``"happiness": 0.5``).
* any other key: an AU name (``"AU12"``), a rig control / muscle name, or ``"jaw"``, with a
  number. Everything adds up (:func:`prototype.facs.controls_for`).
* ``ease`` (optional): how the segment *leaving* this keyframe is timed: ``"linear"`` (Tanguy's
  Equation 6) or ``"ease"`` (smoothstep ease-in/out); the top-level ``ease`` is the default.

Between keyframes every control is interpolated as Tanguy's Equation 6::

    c(t) = StartC + (EndC − StartC) · (t − startTime) / timeBetween

with the fraction eased when asked; before the first key the first pose holds, after the last
the last.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

from headfit.errors import HeadfitError, read_json
from prototype.facs import EXPRESSIONS, controls_for

EASES = ("linear", "ease")


@dataclass
class Keyframe:
    """One key: its time, the control weights it stands for, and the easing of the next segment."""

    t: float
    weights: dict
    ease: str = "linear"
    source: dict | None = None


def parse_keyframes(data, path=None, controls=None) -> list:
    """Validate keyframe JSON (already decoded) into a list of :class:`Keyframe`."""
    default_ease = "linear"
    if isinstance(data, dict):
        if "keyframes" not in data:
            raise HeadfitError("keyframe file must be a list or an object with 'keyframes'", path=path)
        default_ease = data.get("ease", "linear")
        data = data["keyframes"]
    if not isinstance(data, list) or not data:
        raise HeadfitError("keyframes must be a non-empty list", path=path)
    if default_ease not in EASES:
        raise HeadfitError(f"unknown ease {default_ease!r} (use {' or '.join(EASES)})", path=path)
    keys, last = [], None
    for i, k in enumerate(data):
        where = f"keyframe {i}"
        if not isinstance(k, dict):
            raise HeadfitError(f"{where} is not an object", path=path)
        if "t" not in k:
            raise HeadfitError(f"{where} has no time 't'", path=path)
        t = k["t"]
        if isinstance(t, bool) or not isinstance(t, (int, float)) or t != t or abs(t) == float("inf"):
            raise HeadfitError(f"{where}: time {t!r} is not a finite number", path=path)
        if last is not None and t <= last:
            raise HeadfitError(f"{where}: times must increase (t={t} after t={last})", path=path)
        last = t
        ease = k.get("ease", default_ease)
        if ease not in EASES:
            raise HeadfitError(f"{where}: unknown ease {ease!r} (use {' or '.join(EASES)})", path=path)
        weights = {}
        for key, v in k.items():
            if key in ("t", "ease"):
                continue
            if key == "expression":
                names = [v] if isinstance(v, str) else v
                if not isinstance(names, list) or not all(isinstance(n, str) for n in names):
                    raise HeadfitError(f"{where}: 'expression' must be a name or a list of names", path=path)
                for n in names:
                    if n.lower() not in EXPRESSIONS:
                        raise HeadfitError(f"{where}: unknown expression {n!r} (known: {', '.join(EXPRESSIONS)})",
                                           path=path)
                    weights[n.lower()] = weights.get(n.lower(), 0.0) + 1.0
                continue
            if isinstance(v, bool) or not isinstance(v, (int, float)) or v != v:
                raise HeadfitError(f"{where}: value of {key!r} is not a number: {v!r}", path=path)
            weights[key] = weights.get(key, 0.0) + float(v)
        try:
            resolved = controls_for(weights, controls)
        except HeadfitError as e:
            raise HeadfitError(f"{where}: {e.message}", path=path) from None
        keys.append(Keyframe(float(t), resolved, ease, k))
    return keys


def read_keyframes(path, controls=None) -> list:
    """Read and validate a keyframe JSON file; :class:`HeadfitError` names the file on problems."""
    p = Path(path)
    return parse_keyframes(read_json(p, "keyframe file"), path=p, controls=controls)


def _ease(s: float, kind: str) -> float:
    if kind == "ease":
        return s * s * (3.0 - 2.0 * s)  # smoothstep: zero velocity at both keys
    return s


def sample(keyframes, t: float) -> dict:
    """Control weights at time ``t`` (Tanguy Equation 6 between the surrounding keys)."""
    keys = keyframes if keyframes and isinstance(keyframes[0], Keyframe) else parse_keyframes(keyframes)
    if t <= keys[0].t:
        return dict(keys[0].weights)
    if t >= keys[-1].t:
        return dict(keys[-1].weights)
    lo, hi = 0, len(keys) - 1
    while hi - lo > 1:  # bisection: the segment [keys[lo], keys[hi]] contains t
        mid = (lo + hi) // 2
        if keys[mid].t <= t:
            lo = mid
        else:
            hi = mid
    a, b = keys[lo], keys[hi]
    s = _ease((t - a.t) / (b.t - a.t), a.ease)
    out = {}
    for name in set(a.weights) | set(b.weights):
        start, end = a.weights.get(name, 0.0), b.weights.get(name, 0.0)
        out[name] = start + (end - start) * s  # Eq. 6 (both of its cases are this one line)
    return out


def duration(keyframes) -> float:
    """Time of the last key."""
    return float(keyframes[-1].t)
