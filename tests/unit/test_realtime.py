"""The loop thread's real-time priority: applied and undone, or refused with a reason; never
an exception in flight."""

import os

import pytest

from flightctl.realtime import realtime_priority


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
