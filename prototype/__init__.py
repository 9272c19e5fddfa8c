"""The generic prototype head: geometry, parts, landmarks, rig (see prototype/README.md).

``load_default()`` returns the committed default head (cached: treat it as read-only, copy
arrays before changing them); ``load(folder)`` reads any asset folder in the same format.
"""

from __future__ import annotations

from pathlib import Path

from prototype.model import Part, Prototype, load

DEFAULT_ASSETS = Path(__file__).resolve().parent / "assets" / "default"
_CACHE: dict = {}


def load_default() -> Prototype:
    """The default prototype head from ``prototype/assets/default`` (read once, then cached)."""
    p = _CACHE.get("default")
    if p is None:
        p = load(DEFAULT_ASSETS)
        _CACHE["default"] = p
    return p


__all__ = ["Part", "Prototype", "load", "load_default", "DEFAULT_ASSETS"]
