"""Keeping a 100 Hz loop's latency flat, and measuring it honestly.

Multithreaded BLAS brings nothing to the small matrices of one control tick and adds thread
wake-ups, so the loop runs with one BLAS thread.

The loop thread may run under the real-time FIFO policy (:func:`realtime_priority`): on a
2-core machine a CPU-bound process beside the lock-step landing took its tick p99 from 1.3 to 4.9
ms by preemption alone (p50 0.76 -> 0.89 ms); with SCHED_FIFO the p99 stayed 1.3 ms. It
sleeps most of each period, so it cannot starve the others; Linux's RT throttling (95 % per
second by default) bounds a runaway.

Raising the loop alone is not enough: every Python thread of the process takes turns on one
interpreter lock, and when cflib's receive thread or the beacon's holds it and is preempted
by another process (on the SITL: the world, 60-70 % of a core on a slow machine), the loop
waits for a thread that is not running (priority inversion: 10-40 ms tick lateness and
100-300 ms telemetry gaps). :func:`companion_priority` gives the process's other
threads SCHED_FIFO below the loop's: they block on their sockets and queues, so they cannot
starve the machine either.

A raised loop still waits for the interpreter lock: the tick lets go of it inside OSQP's solve
(compiled code), a companion woken by a packet on the other core takes it, and the tick waits
for that thread to give it back (0.3-0.4 ms per tick over whole SITL flights,
the wall clock over the thread's CPU clock with no steal on the machine). :func:`one_cpu`
runs every thread of the process on one CPU: a companion there is runnable only when the
loop thread, above it in SCHED_FIFO, waits, so it can no longer hold the lock while the loop
computes. The price: a packet that arrives while the loop works is read when it waits (the
telemetry's age at the tick 1.1 ms older at the median).

Compute time is measured twice: on the thread's CPU clock (the work the tick did) and on the
wall clock (what the loop experienced). On a virtual machine the two differ: a pure-Python spin
on a shared 2-core guest saw the wall clock jump by up to ~80 ms a few times a minute, with no
work of ours in between (the host took the core).
"""

from __future__ import annotations

import contextlib
import gc
import os
import threading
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
class RealtimeConfig:
    """How the real-time runner schedules a flight (lock-step runs ignore it)."""

    loop_priority: int | None = 10
    """The loop thread's SCHED_FIFO priority (None: the normal policy). Refused without
    CAP_SYS_NICE; the flight goes on and the log says so."""
    companion_priority: int | None = 5
    """The SCHED_FIFO priority of the process's other threads (cflib's link threads, the
    beacon reader) while the loop runs: below the loop's, so a thread holding the interpreter
    lock is never preempted by another process while the loop waits for it."""
    one_cpu: bool = True
    """With both priorities applied, run the process's threads on one CPU while the loop runs
    (:func:`one_cpu`): a companion then runs only while the loop waits, and can no longer hold
    the interpreter lock while the loop computes."""

@dataclass(frozen=True)
class PriorityOutcome:
    """What :func:`realtime_priority` did: ``applied`` and, when not, why."""

    applied: bool
    priority: int | None
    reason: str = ""


def _not_available(priority: int | None) -> PriorityOutcome | None:
    """Why ``priority`` cannot be applied here (not requested, no SCHED_FIFO), or None;
    ValueError for a priority outside 1..99."""
    if priority is None:
        return PriorityOutcome(False, None, "not requested")
    if not 1 <= priority <= 99:
        raise ValueError(f"real-time priority must be 1..99, got {priority}")
    if not hasattr(os, "sched_setscheduler"):
        return PriorityOutcome(False, priority, "no SCHED_FIFO on this platform")
    return None


@contextmanager
def realtime_priority(priority: int | None) -> Iterator[PriorityOutcome]:
    """Run the calling thread under SCHED_FIFO at ``priority`` (1-99) inside the block and
    restore its policy after. ``None`` asks for nothing; a system that refuses (no
    CAP_SYS_NICE, an RLIMIT_RTPRIO of 0, not Linux) leaves the thread as it was and says why,
    it never raises."""
    unavailable = _not_available(priority)
    if unavailable is not None:
        yield unavailable
        return
    assert priority is not None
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


@contextmanager
def companion_priority(priority: int | None) -> Iterator[PriorityOutcome]:
    """Run every other live thread of this process (cflib's link threads, the beacon reader)
    under SCHED_FIFO at ``priority`` inside the block, restoring each after (a thread that
    ended meanwhile is skipped). Threads started inside the block (a reconnect's) inherit their
    creator's policy and keep it after. Like
    :func:`realtime_priority`, a refusal leaves the threads as they were and never raises."""
    unavailable = _not_available(priority)
    if unavailable is not None:
        yield unavailable
        return
    assert priority is not None
    me = threading.get_ident()
    saved: list[tuple[int, int, os.sched_param]] = []
    reason = ""
    for thread in threading.enumerate():
        tid = thread.native_id
        if thread.ident == me or tid is None:
            continue
        try:
            policy, param = os.sched_getscheduler(tid), os.sched_getparam(tid)
            os.sched_setscheduler(tid, os.SCHED_FIFO, os.sched_param(priority))
        except ProcessLookupError:
            continue   # it ended between enumerate() and here
        except OSError as exc:
            reason = f"SCHED_FIFO refused: {exc.strerror}"
            break
        saved.append((tid, policy, param))
    if not saved and not reason:
        reason = "no other threads"
    try:
        yield PriorityOutcome(bool(saved) and not reason, priority, reason)
    finally:
        for tid, policy, param in saved:
            with contextlib.suppress(OSError):   # ended meanwhile: nothing to restore
                os.sched_setscheduler(tid, policy, param)


class CollectorPauses:
    """Within the block: objects alive at its start are frozen out of the garbage collector,
    and each collection's pause is recorded.

    A full (generation 2) collection walks every tracked object: after importing numpy,
    scipy, cflib and pymavlink that is a few hundred thousand, tens of milliseconds on a slow
    machine, and the loop's process or the world stops for that long at unforeseeable
    moments. Frozen (``gc.freeze``), the startup objects are never walked again; collections
    then see only what the flight itself allocated. Nothing is disabled: garbage cycles are
    still collected. ``summary()`` gives the count, total and worst pause [ms]."""

    def __init__(self) -> None:
        self.pauses_s: list[float] = []
        self._t0 = 0.0

    def _on_collect(self, phase: str, info: dict[str, int]) -> None:
        if phase == "start":
            self._t0 = time.perf_counter()
        else:
            self.pauses_s.append(time.perf_counter() - self._t0)

    def __enter__(self) -> CollectorPauses:
        gc.collect()
        gc.freeze()
        gc.callbacks.append(self._on_collect)
        return self

    def __exit__(self, *exc: object) -> None:
        with contextlib.suppress(ValueError):
            gc.callbacks.remove(self._on_collect)
        gc.unfreeze()

    def summary(self) -> dict[str, float | int]:
        pauses = self.pauses_s
        return {"collections": len(pauses), "total_ms": round(sum(pauses) * 1e3, 2),
                "max_ms": round(max(pauses, default=0.0) * 1e3, 3)}


@dataclass(frozen=True)
class AffinityOutcome:
    """What :func:`one_cpu` did: ``applied`` on ``cpu`` and, when not, why."""

    applied: bool
    cpu: int | None
    reason: str = ""


def loop_cpu() -> int | None:
    """The CPU :func:`one_cpu` gives the flight loop's process: the last this process may
    use, or None when it may use only one (nothing to separate)."""
    if not hasattr(os, "sched_getaffinity"):
        return None
    allowed = sorted(os.sched_getaffinity(0))
    return allowed[-1] if len(allowed) > 1 else None


def other_cpus(cpu: int) -> set[int]:
    """The CPUs this process may use except ``cpu`` (empty if none are left)."""
    return set(os.sched_getaffinity(0)) - {cpu} if hasattr(os, "sched_getaffinity") else set()


def _thread_ids() -> list[int]:
    try:
        return [int(t) for t in os.listdir("/proc/self/task")]
    except OSError:   # no /proc: the Python threads are what there is to move
        return [t.native_id for t in threading.enumerate() if t.native_id is not None]


@contextmanager
def one_cpu(cpu: int | None) -> Iterator[AffinityOutcome]:
    """Run every thread of this process (the loop's, cflib's, the beacon reader's, and any
    started inside the block, which inherit it) on ``cpu`` inside the block, restoring each
    thread's own set of CPUs after. ``None`` asks for nothing; a refusal leaves the threads as
    they were and says why, it never raises. Only worth it with the loop under SCHED_FIFO
    above its companions (module docstring): otherwise they would share one CPU by time
    slices."""
    if cpu is None:
        yield AffinityOutcome(False, None, "not requested")
        return
    if not hasattr(os, "sched_setaffinity"):
        yield AffinityOutcome(False, cpu, "no CPU affinity on this platform")
        return
    saved: list[tuple[int, set[int]]] = []
    reason = ""
    for tid in _thread_ids():
        try:
            before = os.sched_getaffinity(tid)
            os.sched_setaffinity(tid, {cpu})
        except ProcessLookupError:
            continue   # it ended between listing and here
        except OSError as exc:
            reason = f"CPU affinity refused: {exc.strerror}"
            break
        saved.append((tid, before))
    if reason:
        for tid, before in saved:
            with contextlib.suppress(OSError):
                os.sched_setaffinity(tid, before)
        saved = []
    try:
        yield AffinityOutcome(not reason, cpu, reason)
    finally:
        for tid, before in saved:
            with contextlib.suppress(OSError):   # ended meanwhile: nothing to restore
                os.sched_setaffinity(tid, before)
