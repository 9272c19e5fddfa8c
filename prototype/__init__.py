"""The generic prototype head: geometry, parts, landmarks, rig (see prototype/README.md).

``load_default()`` returns the committed default head (cached: treat it as read-only, copy
arrays before changing them); ``load(folder)`` reads any asset folder in the same format.
"""

from __future__ import annotations

from pathlib import Path

from headfit.memo import LRU
from prototype.model import Part, Prototype, load

DEFAULT_ASSETS = Path(__file__).resolve().parent / "assets" / "default"
#: The default head, read once: keyed by its asset folder (the committed assets do not change
#: while a process runs).
_DEFAULT = LRU(1)


def load_default() -> Prototype:
    """The default prototype head from ``prototype/assets/default`` (read once, then cached)."""
    return _DEFAULT.get(str(DEFAULT_ASSETS), lambda: load(DEFAULT_ASSETS))


__all__ = ["Part", "Prototype", "load", "load_default", "DEFAULT_ASSETS"]
