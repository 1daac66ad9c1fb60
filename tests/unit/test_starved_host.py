"""The starved-host allowance (tests/starved_host.py) reruns and skips only what a world that
could not keep real time explains; every other failure still fails."""

from __future__ import annotations

from flightctl.sitl import realtime_shortfall
from tests import starved_host

pytest_plugins = ["pytester"]

HEALTHY = {"lateness_ms": {"p50": 0.06, "p99": 0.9, "max": 3.4}, "scheduling": "SCHED_FIFO 5"}
STARVED = {"lateness_ms": {"p50": 6.4, "p99": 59.0, "max": 79.0}, "scheduling": "SCHED_FIFO 5"}
STARVED_NORMAL = {**STARVED, "scheduling": "normal (SCHED_FIFO refused: Operation not permitted)"}

INNER = '''
import pytest

from flightctl import sitl

pytestmark = pytest.mark.sitl

def world(report):
    for listener in list(sitl._listeners):
        listener(report)

HEALTHY = {healthy!r}
STARVED = {starved!r}
STARVED_NORMAL = {starved_normal!r}
calls = {{"flaky": 0}}

def test_fails_with_a_starved_normally_scheduled_world():
    world(STARVED_NORMAL)
    assert False, "late under the normal policy"

def test_fails_with_a_starved_world():
    world(STARVED)
    assert False, "drone froze"

def test_fails_with_a_healthy_world():
    world(HEALTHY)
    assert False, "a real bug"

def test_fails_without_a_world():
    assert False, "a unit bug"

def test_starved_once_then_passes(tmp_path):
    calls["flaky"] += 1
    assert tmp_path.name == ("attempt2" if calls["flaky"] == 2 else tmp_path.name)
    if calls["flaky"] == 1:
        world(STARVED)
        assert False, "drone froze"

def test_passes_with_a_starved_world():
    world(STARVED)
'''


def test_the_shortfall_names_the_lateness_that_shows_it():
    assert realtime_shortfall(HEALTHY) is None
    assert realtime_shortfall(None) is None
    why = realtime_shortfall(STARVED)
    assert why is not None and "6.4 ms" in why and "79 ms" in why
    only_spike = realtime_shortfall({"lateness_ms": {"p50": 0.05, "max": 120.0}})
    assert only_spike is not None and "120 ms" in only_spike and "median" not in only_spike


def test_only_failures_a_starved_world_explains_are_rerun_then_skipped(pytester, monkeypatch):
    monkeypatch.setattr(starved_host, "_starved", [])     # the inner run's, not this session's
    monkeypatch.setattr(starved_host, "_reruns_left", [starved_host.STARVED_RERUNS])
    pytester.makeconftest("from tests.starved_host import pytest_collection_modifyitems, "
                          "pytest_terminal_summary\n")
    pytester.makepyfile(INNER.format(healthy=HEALTHY, starved=STARVED,
                                     starved_normal=STARVED_NORMAL))
    result = pytester.runpytest_inprocess("-rs")
    result.assert_outcomes(passed=2, failed=3, skipped=1)
    out = result.stdout.str()
    assert "a real bug" in out and "a unit bug" in out
    assert "late under the normal policy" in out
    assert "median step 6.4 ms late" in out and "drone froze" in out
    assert "tests the host starved" in out
    assert "test_starved_once_then_passes: passed on its rerun" in out
    assert "test_passes_with_a_starved_world" not in out.split("tests the host starved")[1]
    assert starved_host._reruns_left == [starved_host.STARVED_RERUNS - 2]


CEILING = '''
import pytest

from flightctl import sitl

pytestmark = pytest.mark.sitl
STARVED = {starved!r}

@pytest.mark.parametrize("i", range({n}))
def test_starved(i):
    for listener in list(sitl._listeners):
        listener(STARVED)
    assert False, "drone froze"

def test_unmarked_world():
    pass
'''


def test_more_starved_skips_than_the_ceiling_fail_the_run(pytester, monkeypatch):
    monkeypatch.setattr(starved_host, "_starved", [])
    monkeypatch.setattr(starved_host, "_reruns_left", [0])
    pytester.makeconftest("from tests.starved_host import pytest_collection_modifyitems, "
                          "pytest_sessionfinish, pytest_terminal_summary\n")
    pytester.makepyfile(CEILING.format(starved=STARVED, n=starved_host.MAX_STARVED_SKIPS + 1))
    result = pytester.runpytest_inprocess("-rs")
    result.assert_outcomes(passed=1, skipped=starved_host.MAX_STARVED_SKIPS + 1)
    assert result.ret == 1 and "cannot judge the SITL" in result.stdout.str()


def test_strict_realtime_turns_the_skips_into_failures(pytester, monkeypatch):
    monkeypatch.setattr(starved_host, "_starved", [])
    monkeypatch.setattr(starved_host, "_reruns_left", [0])
    monkeypatch.setenv(starved_host.STRICT_ENV, "1")
    pytester.makeconftest("from tests.starved_host import pytest_collection_modifyitems, "
                          "pytest_sessionfinish, pytest_terminal_summary\n")
    pytester.makepyfile(CEILING.format(starved=STARVED, n=1))
    result = pytester.runpytest_inprocess("-rs")
    result.assert_outcomes(passed=1, failed=1)
    assert "drone froze" in result.stdout.str()


def test_an_unmarked_test_that_starts_a_world_fails(pytester, monkeypatch):
    monkeypatch.setattr(starved_host, "_starved", [])
    pytester.makeconftest("from tests.starved_host import pytest_collection_modifyitems\n")
    pytester.makepyfile(INNER.format(healthy=HEALTHY, starved=STARVED,
                                     starved_normal=STARVED_NORMAL).replace(
        "pytestmark = pytest.mark.sitl", "") + "\ndef test_quiet_world():\n    world(HEALTHY)\n")
    result = pytester.runpytest_inprocess("-k", "quiet_world")
    result.assert_outcomes(failed=1)
    assert "this test starts a SITL world: mark it sitl" in result.stdout.str()
