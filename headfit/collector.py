"""Pausing Python's cyclic garbage collector: a choice for a process, not for a library call.

Adapting a scan and writing its outputs make tens of thousands of short-lived, acyclic
containers (Embree's index rows, the glb's JSON tree): they only trip collections, which
reference counting makes needless here. The collector is process-wide state, so only code
that owns its process pauses it — the ``headfit`` command for one scan, a batch's own worker
processes — never the library inside a call (a Dask worker runs scans in threads of a process
that is not ours).
"""

from __future__ import annotations

import contextlib
import gc


@contextlib.contextmanager
def collector_paused():
    """The cyclic collector off for the block (back on after, if it was on)."""
    was = gc.isenabled()
    gc.disable()
    try:
        yield
    finally:
        if was:
            gc.enable()
