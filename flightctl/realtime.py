"""Keeping a 100 Hz loop's latency flat, and measuring it honestly.

Multithreaded BLAS brings nothing to the small matrices of one control tick and adds thread
wake-ups, so the loop runs with one BLAS thread.

The loop thread may run under the real-time FIFO policy (:func:`realtime_priority`): on the
2-core VM a CPU-bound process beside the lock-step landing took its tick p99 from 1.3 to 4.9
ms by preemption alone (p50 0.76 -> 0.89 ms); with SCHED_FIFO the p99 stayed 1.3 ms. Only the
calling thread is raised (cflib's and the beacon's threads keep the normal policy), and it
sleeps most of each period, so it cannot starve them; Linux's RT throttling (95 % per
second by default) bounds a runaway.

Compute time is measured twice: on the thread's CPU clock (the work the tick did) and on the
wall clock (what the loop experienced). On a virtual machine the two differ: a pure-Python spin
on this 2-core VM sees the wall clock jump by up to ~80 ms a few times a minute, with no work
of ours in between (the hypervisor took the core).
"""

from __future__ import annotations

import os
import time
from collections.abc import Iterator
from contextlib import AbstractContextManager, contextmanager
from dataclasses import dataclass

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


@dataclass(frozen=True)
class PriorityOutcome:
    """What :func:`realtime_priority` did: ``applied`` and, when not, why."""

    applied: bool
    priority: int | None
    reason: str = ""


@contextmanager
def realtime_priority(priority: int | None) -> Iterator[PriorityOutcome]:
    """Run the calling thread under SCHED_FIFO at ``priority`` (1-99) inside the block and
    restore its policy after. ``None`` asks for nothing; a system that refuses (no
    CAP_SYS_NICE, an RLIMIT_RTPRIO of 0, not Linux) leaves the thread as it was and says why,
    it never raises."""
    if priority is None:
        yield PriorityOutcome(False, None, "not requested")
        return
    if not 1 <= priority <= 99:
        raise ValueError(f"real-time priority must be 1..99, got {priority}")
    if not hasattr(os, "sched_setscheduler"):
        yield PriorityOutcome(False, priority, "no SCHED_FIFO on this platform")
        return
    policy, param = os.sched_getscheduler(0), os.sched_getparam(0)
    try:
        os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(priority))
    except OSError as exc:
        yield PriorityOutcome(False, priority, f"SCHED_FIFO refused: {exc.strerror}")
        return
    try:
        yield PriorityOutcome(True, priority)
    finally:
        os.sched_setscheduler(0, policy, param)
