"""The one cache policy: small, bounded, in-process caches keyed by content.

Much of what one scan's adaptation and outputs compute depends only on the prototype (its
topology, its UV layout): factorisations, texel maps, OBJ text. These are kept under a hash of
the arrays they came from (:func:`content_key`), so every head of a prototype reuses them and
nothing goes stale when an array changes — never under ``id()`` of an object, never stamped on
the object. Every cache is an :class:`LRU` (bounded, thread-safe); :func:`clear_caches` empties
them all.
"""

from __future__ import annotations

import hashlib
import threading
import weakref
from collections import OrderedDict

import numpy as np


def content_key(*arrays) -> str:
    """A hash of the arrays' shapes, dtypes and bytes.

    SHA-256, which the SHA extensions of current CPUs make about twice as fast as BLAKE2 on the
    megabytes of a prototype's texture that every head's texture bake keys its caches by."""
    h = hashlib.sha256()
    for a in arrays:
        a = np.ascontiguousarray(a)
        h.update(f"{a.shape}{a.dtype.str}".encode())
        h.update(memoryview(a))  # the bytes in place, not a copy
    return h.hexdigest()[:32]


#: Every cache made, so that :func:`clear_caches` reaches them all.
_ALL: "weakref.WeakSet[LRU]" = weakref.WeakSet()


class LRU:
    """A small least-recently-used cache: ``get(key, make)`` returns the kept value or makes,
    keeps and returns it; at most ``size`` values are kept.

    Examples
    --------
    >>> c = LRU(2)
    >>> c.get("a", lambda: 1), c.get("a", lambda: 2)
    (1, 1)
    """

    def __init__(self, size: int = 8):
        self.size = size
        self.items: OrderedDict = OrderedDict()
        self._lock = threading.Lock()  # Dask workers may run scans in threads
        _ALL.add(self)

    def get(self, key, make):
        with self._lock:
            if key in self.items:
                self.items.move_to_end(key)
                return self.items[key]
        val = make()  # outside the lock: two threads may both make a new value, once
        with self._lock:
            self.items[key] = val
            while len(self.items) > self.size:
                self.items.popitem(last=False)
        return val

    def clear(self):
        with self._lock:
            self.items.clear()


def clear_caches() -> None:
    """Empty every cache the package keeps (a long-running process that is done with a
    prototype, or a test that must start cold)."""
    for cache in list(_ALL):
        cache.clear()
