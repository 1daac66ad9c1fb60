"""The loop thread's real-time priority: applied and undone, or refused with a reason; never
an exception in flight."""

import os
import threading

import pytest

from flightctl.realtime import companion_priority, loop_cpu, one_cpu, other_cpus, realtime_priority


def test_fifo_is_applied_to_the_calling_thread_and_restored_or_refused_with_a_reason():
    before = os.sched_getscheduler(0)
    with realtime_priority(10) as prio:
        if prio.applied:
            assert os.sched_getscheduler(0) == os.SCHED_FIFO
            assert os.sched_getparam(0).sched_priority == 10
        else:
            assert prio.reason and os.sched_getscheduler(0) == before
    assert os.sched_getscheduler(0) == before


def test_none_asks_for_nothing():
    with realtime_priority(None) as prio:
        assert not prio.applied and prio.reason == "not requested"


@pytest.mark.parametrize("bad", [0, 100, -5])
def test_an_out_of_range_priority_is_an_error_naming_it(bad):
    with pytest.raises(ValueError, match=str(bad)), realtime_priority(bad):
        pass


def test_companion_threads_get_fifo_below_the_loop_and_are_restored_the_caller_untouched():
    started, release = threading.Event(), threading.Event()

    def companion():
        started.set()
        release.wait(10)

    thread = threading.Thread(target=companion, name="companion")
    thread.start()
    started.wait(10)
    tid = thread.native_id
    before, mine = os.sched_getscheduler(tid), os.sched_getscheduler(0)
    try:
        with companion_priority(5) as prio:
            assert os.sched_getscheduler(0) == mine   # only the others are raised
            if prio.applied:
                assert os.sched_getscheduler(tid) == os.SCHED_FIFO
                assert os.sched_getparam(tid).sched_priority == 5
            else:
                assert prio.reason and os.sched_getscheduler(tid) == before
        assert os.sched_getscheduler(tid) == before
    finally:
        release.set()
        thread.join(10)


def test_a_companion_that_ended_inside_the_block_is_skipped_on_restore():
    release = threading.Event()
    thread = threading.Thread(target=lambda: release.wait(10))
    thread.start()
    with companion_priority(5) as prio:
        release.set()
        thread.join(10)
    # Leaving the block restored (or, refused, never touched) a thread that is gone: no error.
    assert prio.applied or prio.reason


@pytest.mark.parametrize("bad", [0, 100])
def test_an_out_of_range_companion_priority_is_an_error_naming_it(bad):
    with pytest.raises(ValueError, match=str(bad)), companion_priority(bad):
        pass


def test_one_cpu_runs_every_thread_there_and_gives_each_its_own_cpus_back():
    started, release = threading.Event(), threading.Event()
    thread = threading.Thread(target=lambda: (started.set(), release.wait(10)))
    thread.start()
    started.wait(10)
    tid = thread.native_id
    mine, theirs = os.sched_getaffinity(0), os.sched_getaffinity(tid)
    cpu = loop_cpu()
    try:
        if cpu is None:
            pytest.skip("one CPU: nothing to separate")
        with one_cpu(cpu) as pinned:
            assert pinned.applied and pinned.cpu == cpu, pinned
            assert os.sched_getaffinity(0) == {cpu} == os.sched_getaffinity(tid)
            seen: list[set[int]] = []   # a thread started inside (a reconnect's) inherits it
            late = threading.Thread(target=lambda: seen.append(os.sched_getaffinity(0)))
            late.start()
            late.join(10)
            assert seen == [{cpu}]
        assert os.sched_getaffinity(0) == mine and os.sched_getaffinity(tid) == theirs
    finally:
        release.set()
        thread.join(10)


def test_one_cpu_is_the_last_allowed_and_the_world_gets_the_rest():
    allowed = sorted(os.sched_getaffinity(0))
    if len(allowed) < 2:
        assert loop_cpu() is None
        return
    assert loop_cpu() == allowed[-1]
    assert other_cpus(allowed[-1]) == set(allowed[:-1])


def test_one_cpu_none_asks_for_nothing_and_a_refusal_says_why_without_raising():
    with one_cpu(None) as pinned:
        assert not pinned.applied and pinned.reason == "not requested"
    before = os.sched_getaffinity(0)
    with one_cpu(4096) as pinned:        # no such CPU: refused, nothing moved
        assert not pinned.applied and "refused" in pinned.reason
        assert os.sched_getaffinity(0) == before
