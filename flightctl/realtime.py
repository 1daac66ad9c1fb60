"""Keeping a 100 Hz loop's latency flat, and measuring it honestly.

Multithreaded BLAS brings nothing to the small matrices of one control tick and adds thread
wake-ups, so the loop runs with one BLAS thread.

Compute time is measured twice: on the thread's CPU clock (the work the tick did) and on the
wall clock (what the loop experienced). On a virtual machine the two differ: a pure-Python spin
on this 2-core VM sees the wall clock jump by up to ~80 ms a few times a minute, with no work
of ours in between (the hypervisor took the core).
"""

from __future__ import annotations

import time
from contextlib import AbstractContextManager

from threadpoolctl import threadpool_limits


def single_threaded_blas() -> AbstractContextManager[object]:
    """A context in which numpy/scipy's BLAS uses one thread."""
    return threadpool_limits(limits=1, user_api="blas")


class TickTimer:
    """Times one section on both clocks: ``cpu_s`` (thread CPU) and ``wall_s``."""

    __slots__ = ("_c0", "_w0", "cpu_s", "wall_s")

    def __init__(self) -> None:
        self._c0 = self._w0 = 0.0
        self.cpu_s = self.wall_s = 0.0

    def __enter__(self) -> TickTimer:
        self._w0 = time.perf_counter()
        self._c0 = time.thread_time()
        return self

    def __exit__(self, *exc: object) -> None:
        self.cpu_s = time.thread_time() - self._c0
        self.wall_s = time.perf_counter() - self._w0
