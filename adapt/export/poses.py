"""Poses of a bound rig, memoised by their control weights.

Everything the export derives from the rig (morph targets, ARKit shapes, clips, the viewer's
samples) asks the rig for the same poses again and again: the skin at a control's weight 1, the
jaw and eye transforms of a frame. :class:`RigPoses` asks once per distinct weight dict, and in
batches when the rig can evaluate many at once.
"""

from __future__ import annotations

import numpy as np


def deformed(bound, rest, weights) -> np.ndarray:
    """The skin of ``bound`` at control ``weights`` (``rest`` itself for no weights)."""
    return rest if not weights else np.asarray(bound.deform(dict(weights)), float)


def part_transforms(bound, weights) -> dict:
    """The 4x4 transforms of the rig's parts (``"jaw"``, ``"eye_L"``, ``"eye_R"``) at ``weights``;
    empty for no weights or a rig without parts."""
    f = getattr(bound, "part_transforms", None)
    if f is None or not weights:
        return {}
    return {k: np.asarray(v, float) for k, v in (f(dict(weights)) or {}).items()}


class RigPoses:
    """:func:`deformed` and :func:`part_transforms` of one bound rig, memoised by the weights.

    ``prefetch``/``prefetch_parts`` evaluate many weight dicts in one batch when the rig offers
    ``deform_many``/``part_transforms_many`` (:class:`prototype.rig.BoundRig`, bit for bit the
    same as one call per dict); other rigs are asked one dict at a time. Returned arrays are
    shared: callers must not modify them.
    """

    def __init__(self, bound, rest):
        self.bound, self.rest = bound, rest
        self._moved, self._delta, self._parts = {}, {}, {}

    @staticmethod
    def _todo(cache, weights_list):
        todo = {}
        for w in weights_list:
            if w:
                key = tuple(w.items())
                if key not in cache:
                    todo.setdefault(key, w)
        return todo

    def prefetch(self, weights_list, deltas: bool = True):
        """Evaluate the skins of ``weights_list`` in one batch (and their deltas from rest)."""
        many = getattr(self.bound, "deform_many", None)
        todo = self._todo(self._moved, weights_list)
        if many is not None and todo:
            moved = many([dict(w) for w in todo.values()])
            for key, v in zip(todo, moved):
                self._moved[key] = v
            if deltas:
                for key, d in zip(todo, moved - self.rest):
                    self._delta[key] = d

    def prefetch_parts(self, weights_list):
        """Evaluate the part transforms of ``weights_list`` in one batch."""
        many = getattr(self.bound, "part_transforms_many", None)
        todo = self._todo(self._parts, weights_list)
        if many is not None and todo:
            for key, T in zip(todo, many([dict(w) for w in todo.values()])):
                self._parts[key] = {k: np.asarray(v, float) for k, v in (T or {}).items()}

    def moved(self, weights):
        """``deformed(bound, rest, weights)``."""
        if not weights:
            return self.rest
        key = tuple(weights.items())
        v = self._moved.get(key)
        if v is None:
            v = self._moved[key] = deformed(self.bound, self.rest, weights)
        return v

    def delta(self, weights):
        """``moved(weights) − rest``."""
        d = self._delta.get(tuple(weights.items())) if weights else None
        return self.moved(weights) - self.rest if d is None else d

    def parts(self, weights):
        """``part_transforms(bound, weights)``."""
        if not weights:
            return {}
        key = tuple(weights.items())
        T = self._parts.get(key)
        if T is None:
            T = self._parts[key] = part_transforms(self.bound, weights)
        return T
