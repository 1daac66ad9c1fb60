"""Launch and stop the SITL world (``python -m sim``) as a child process.

flightctl never imports the simulator: it starts it like any other Crazyflie (a process that
answers on udp://HOST:PORT) and reads its exit report (JSON) when it stops.
"""

from __future__ import annotations

import json
import re
import signal
import subprocess
import sys
import tempfile
import time
from collections.abc import Callable, Sequence
from pathlib import Path
from types import TracebackType
from typing import Any

READY = re.compile(r"SITL ready on (udp://[\d.]+:(\d+))")
SWARM_READY = re.compile(r"^SITL ready on (udp://[\d.]+:\d+) \(world (\d+) of \d+\)")
MOCAP_READY = re.compile(r"mocap ready on (\w+://[\d.]+:\d+)")

WORLD_PRIORITY = 5
"""SCHED_FIFO priority a :class:`Sitl` asks for its world process (the loop's companion
threads' priority): the world stands in for a drone, which no ground-station load can slow
down. Refused without root or CAP_SYS_NICE: the world then runs normally and its report says
so (``scheduling``). On a slow 2-core machine the normally scheduled world, 60-70 % of a core,
was late by up to 30-85 ms and its telemetry with it (line batch 6/10 landings; with the
loop's companion threads raised 9/10; with the world raised too 10/10, overruns 395 -> 22)."""

STARVED_MAX_LATE_MS = 50.0
"""A world physics step run this long after its scheduled time [ms] means the host held the
world's CPU long enough, with the radio's latency, to trip the loop's 100 ms stale-telemetry
rule: the simulated drone froze, not the flight stack. (Of 240 SITL flights, the 3
that did not land all had a step 67-162 ms late.)"""
STARVED_P50_LATE_MS = 1.0
"""A median step this late [ms] means the world could not keep real time at all (healthy
worlds: median 0.06 ms, worst 0.09 ms over those 240 flights; on a starved host 6-11 ms)."""

ReportListener = Callable[[dict[str, Any]], None]
_listeners: list[ReportListener] = []


def add_report_listener(listener: ReportListener) -> None:
    """Call ``listener(report)`` with every world report a :class:`Sitl` loads (tests use it
    to tell a starved host from a failing flight stack)."""
    _listeners.append(listener)


def remove_report_listener(listener: ReportListener) -> None:
    _listeners.remove(listener)


def ran_realtime(report: dict[str, Any] | None) -> bool:
    """The world ran under SCHED_FIFO (its report's ``scheduling``)."""
    return str((report or {}).get("scheduling", "")).startswith("SCHED_FIFO")


def realtime_shortfall(report: dict[str, Any] | None) -> str | None:
    """Why the world did not run its physics in real time (host CPU starvation), or None.

    Judged on the world's own step lateness (wall-clock time of each 1 ms physics step minus
    its schedule): median above :data:`STARVED_P50_LATE_MS` or worst above
    :data:`STARVED_MAX_LATE_MS`. A world under SCHED_FIFO (:func:`ran_realtime`) is late only
    when the host holds its CPU, so then its lateness measures the host, not the ground
    station's code.
    """
    late = (report or {}).get("lateness_ms") or {}
    p50, worst = float(late.get("p50", 0.0)), float(late.get("max", 0.0))
    reasons = []
    if p50 > STARVED_P50_LATE_MS:
        reasons.append(f"median step {p50:.1f} ms late (> {STARVED_P50_LATE_MS:g})")
    if worst > STARVED_MAX_LATE_MS:
        reasons.append(f"a step {worst:.0f} ms late (> {STARVED_MAX_LATE_MS:g})")
    if not reasons:
        return None
    return "the SITL world could not keep real time on this host: " + ", ".join(reasons)


class SitlError(RuntimeError):
    """The SITL did not start, or stopped without a report."""


class Sitl:
    """``with Sitl(["--scenario", "line"]) as s: fly(s.uri)``; ``s.report`` after exit.

    ``count`` > 1 starts that many worlds (``python -m sim --count N``): their URIs in
    ``s.uris`` (world i first at index i), their reports in ``s.reports``; ``s.uri`` and
    ``s.report`` are world 0's. The world asks for SCHED_FIFO at ``realtime`` (None: the
    normal policy) unless ``args`` name a ``--realtime`` of their own.
    """

    def __init__(self, args: Sequence[str] = (), port: int = 0, startup_timeout_s: float = 20.0,
                 python: str = sys.executable, count: int = 1,
                 realtime: int | None = WORLD_PRIORITY) -> None:
        self._tmp = tempfile.TemporaryDirectory(prefix="flightctl-sitl-")
        self.report_path = Path(self._tmp.name) / "report.json"
        self.count = count
        self.cmd = [python, "-m", "sim", "--port", str(port), "--report", str(self.report_path),
                    "--exit-with-parent", *args]
        if realtime is not None and "--realtime" not in args:
            self.cmd += ["--realtime", str(realtime)]
        if count > 1:
            self.cmd += ["--count", str(count)]
        self.startup_timeout_s = startup_timeout_s * max(1.0, count / 2)
        self.proc: subprocess.Popen[str] | None = None
        self.uri = ""
        self.uris: list[str] = []
        self.mocap_uri: str | None = None     # the world's motion capture (``--mocap``)
        self.port = 0
        self.report: dict[str, Any] | None = None
        self.reports: list[dict[str, Any] | None] = []
        self.exit_line = ""

    def _report_paths(self) -> list[Path]:
        first = self.report_path
        return [first] + [first.with_name(f"{first.stem}-{i}{first.suffix}")
                          for i in range(1, self.count)]

    def start(self) -> str:
        self.proc = subprocess.Popen(self.cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                                     text=True)
        assert self.proc.stdout is not None
        deadline = time.monotonic() + self.startup_timeout_s
        while time.monotonic() < deadline:
            line = self.proc.stdout.readline()
            if not line:
                err = self.proc.stderr.read() if self.proc.stderr else ""
                raise SitlError(f"SITL exited before it was ready: {err.strip()}")
            mocap = MOCAP_READY.search(line)
            if mocap:
                self.mocap_uri = mocap.group(1)
            if self.count > 1:
                world = SWARM_READY.search(line)
                if world:
                    self.uris.append(world.group(1))
                if len(self.uris) == self.count:
                    self.uri = self.uris[0]
                    self.port = int(self.uri.rsplit(":", 1)[1])
                    return self.uri
                continue
            m = READY.search(line)
            if m:
                self.uri, self.port = m.group(1), int(m.group(2))
                self.uris = [self.uri]
                return self.uri
        self.stop()
        raise SitlError(f"SITL not ready within {self.startup_timeout_s} s")

    def stop(self, timeout_s: float = 10.0) -> dict[str, Any] | None:
        """SIGTERM the world, wait for it, and load its report."""
        if self.proc is None:
            return self.report
        if self.proc.poll() is None:
            self.proc.send_signal(signal.SIGTERM)
        try:
            out, _ = self.proc.communicate(timeout=timeout_s)
        except subprocess.TimeoutExpired:
            self.proc.kill()
            out, _ = self.proc.communicate()
        self.exit_line = out.strip()
        self.reports = []
        for path in self._report_paths():
            report: dict[str, Any] | None = (json.loads(path.read_text())
                                              if path.exists() else None)
            self.reports.append(report)
            if report is not None:
                for listener in list(_listeners):
                    listener(report)
        self.report = self.reports[0]
        self.proc = None
        return self.report

    def __enter__(self) -> Sitl:
        self.start()
        return self

    def __exit__(self, et: type[BaseException] | None, ev: BaseException | None,
                 tb: TracebackType | None) -> None:
        self.stop()
        self._tmp.cleanup()
