"""The first thing a batch's own worker process runs, before NumPy loads.

The thread counts of the numeric libraries must be in the environment before NumPy (and its
BLAS) is imported, as dask's nanny does too: N workers each using every core's BLAS threads
would oversubscribe the CPU. So this module imports nothing that loads NumPy; the runner warms
the worker up (prototype, heavy modules) on its first job, from what :func:`start_worker` kept.
"""

from __future__ import annotations

import gc
import os
import threading
import time

#: Thread-count variables of the numeric libraries, set in each worker before NumPy loads.
THREAD_VARS = ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS", "NUMEXPR_NUM_THREADS")

#: What the batch gave this worker process: ``job_fn``, ``prototype``, ``warm``.
settings: dict = {}


def _parent_watchdog(parent_pid: int) -> None:
    # Pool workers are not told when the batch process is SIGKILLed; exit instead of idling.
    def watch():
        while True:
            time.sleep(0.25)
            if os.getppid() != parent_pid:
                os._exit(0)

    threading.Thread(target=watch, daemon=True, name="headfit-parent-watchdog").start()


def start_worker(job_fn, prototype, warm, parent_pid, threads=None) -> None:
    """The pool's initializer: watch the parent, limit the numeric libraries' threads, keep the
    batch's settings for the first job."""
    _parent_watchdog(parent_pid)
    if threads:
        for var in THREAD_VARS:
            os.environ.setdefault(var, str(threads))
    settings.update(job_fn=job_fn, prototype=prototype, warm=warm)
    # a worker process of our own: its scans' short-lived containers are freed by reference
    # counting, so the cyclic collector only costs time (see headfit.collector)
    gc.disable()
