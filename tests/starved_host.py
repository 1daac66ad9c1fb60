"""The one allowance the real-time tests get for a starved host.

The SITL tests fly in real time, often on a shared 2-core virtual machine. When its host takes
the CPU (35-45 % steal whenever both cores are busy, world steps 6-11 ms late at the median
and up to 250 ms late), the simulated drone itself stops in mid-air and a test fails
for the host, not for the flight stack. Every world a test starts reports its own step
lateness (:func:`flightctl.sitl.realtime_shortfall`); a test that fails while a world it
started could not keep real time runs once more (at most ``STARVED_RERUNS`` such reruns per
session). If that attempt fails starved too, or the budget is spent, the test is skipped with
the measured lateness and the failure it had, and the terminal summary lists it. A failure
with every world in real time fails at once, as does any failure outside the SITL.

Only a world that ran under SCHED_FIFO (as :class:`flightctl.sitl.Sitl` asks; the report's
``scheduling``) is excused: such a world is late only when the host takes its CPU. A
normally scheduled world's lateness may be the test's own CPU use, so its failure stands.

The allowance has a ceiling: more than ``MAX_STARVED_SKIPS`` skips fail the run (a host that
starves every world must not pass as green), and ``FLIGHTCTL_STRICT_REALTIME=1`` turns every
skip into the failure it excused. A test that starts a world must carry the ``sitl`` marker
(``make test-fast`` leaves those out); one that does not fails, saying so.
"""

from __future__ import annotations

import functools
import os
from pathlib import Path
from typing import Any

import pytest

from flightctl.sitl import (
    add_report_listener,
    ran_realtime,
    realtime_shortfall,
    remove_report_listener,
)

STARVED_RERUNS = 6
MAX_STARVED_SKIPS = 3
STRICT_ENV = "FLIGHTCTL_STRICT_REALTIME"

_starved: list[tuple[str, str]] = []   # (test, what happened), for the terminal summary
_reruns_left = [STARVED_RERUNS]


def _attempt(fn: Any, kwargs: dict[str, Any], marked_sitl: bool = True
             ) -> tuple[BaseException | None, list[str]]:
    """Run the test once; its exception (None if it passed) and the shortfalls of every
    world it started."""
    shortfalls: list[str] = []
    worlds = [0]

    def listen(report: dict[str, Any]) -> None:
        worlds[0] += 1
        why = realtime_shortfall(report)
        if why and ran_realtime(report):
            shortfalls.append(why)

    add_report_listener(listen)
    try:
        fn(**kwargs)
        if worlds[0] and not marked_sitl:
            return pytest.fail.Exception("this test starts a SITL world: mark it sitl"), []
        return None, shortfalls
    except (Exception, pytest.fail.Exception) as exc:  # judged by the caller; re-raised
        return exc, shortfalls                             # unless a starved world explains it
    finally:
        remove_report_listener(listen)


def _fresh(kwargs: dict[str, Any], attempt: int) -> dict[str, Any]:
    """The next attempt's arguments: its own tmp_path, and no captured output of the last."""
    out = dict(kwargs)
    if isinstance(out.get("tmp_path"), Path):
        out["tmp_path"] = out["tmp_path"] / f"attempt{attempt}"
        out["tmp_path"].mkdir()
    if "capsys" in out:
        out["capsys"].readouterr()
    return out


def _one_line(exc: BaseException) -> str:
    text = str(exc)
    return f"{type(exc).__name__}: {text.splitlines()[0] if text else ''}"[:300]


def _rerun_when_starved(fn: Any, nodeid: str, marked_sitl: bool = True) -> Any:
    @functools.wraps(fn)
    def run(**kwargs: Any) -> None:
        # A pytester run's inner worlds are its own tests', not this one's.
        exc, shortfalls = _attempt(fn, kwargs, marked_sitl or "pytester" in kwargs)
        if exc is None:
            return
        if not shortfalls:
            raise exc
        if _reruns_left[0] > 0:
            _reruns_left[0] -= 1
            first = f"{shortfalls[0]} -> {_one_line(exc)}"
            exc, shortfalls = _attempt(fn, _fresh(kwargs, 2))
            if exc is None:
                _starved.append((nodeid, f"passed on its rerun; first attempt: {first}"))
                return
            if not shortfalls:
                raise exc
        why = f"{shortfalls[0]}; the failure it caused: {_one_line(exc)}"
        if os.environ.get(STRICT_ENV) == "1":
            raise exc
        _starved.append((nodeid, "skipped: " + why))
        pytest.skip(why)

    return run


def pytest_collection_modifyitems(items: list[pytest.Item]) -> None:
    for item in items:
        if isinstance(item, pytest.Function):
            item.obj = _rerun_when_starved(item.obj, item.nodeid,
                                           item.get_closest_marker("sitl") is not None)


def skips() -> int:
    """How many tests the allowance skipped in this session."""
    return sum(what.startswith("skipped") for _, what in _starved)


def pytest_sessionfinish(session: pytest.Session, exitstatus: int) -> None:
    if skips() > MAX_STARVED_SKIPS and session.exitstatus == 0:
        session.exitstatus = 1


def pytest_terminal_summary(terminalreporter: Any) -> None:
    if not _starved:
        return
    terminalreporter.section("tests the host starved (SITL world not in real time)")
    for nodeid, what in _starved:
        terminalreporter.write_line(f"{nodeid}: {what}")
    if skips() > MAX_STARVED_SKIPS:
        terminalreporter.write_line(f"FAILED: {skips()} tests skipped for a starved host (more "
                                    f"than {MAX_STARVED_SKIPS}): this host cannot judge the SITL")
