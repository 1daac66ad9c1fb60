"""What ``fly`` and ``demo`` tell the person at the bench while a flight comes up and flies.

:class:`ConnectSteps` prints each step of bringing the flight up as it happens (the link, the
TOC from the cache or fetched, the params verified, the positioning, the platform source,
each preflight check as it passes) and keeps them for the log: a flight stopped on the way
(Ctrl-C, a refusal) leaves a log that says where. :class:`StatusLine` then shows one line
about the flight, rewritten in place on a terminal (plain lines once a second otherwise):
phase, height above and distance to the deck, battery, telemetry age, tick p99. Both run off
the control thread: printing to a slow terminal never delays a tick.
"""

from __future__ import annotations

import math
import sys
import threading
import time
from collections.abc import Callable
from typing import Any, TextIO

STATUS_TTY_S = 0.25
STATUS_PLAIN_S = 1.0
PREFLIGHT_POLL_S = 0.05


class ConnectSteps:
    """``begin(step)`` when a step starts, ``done(step, detail)`` when it has; ``current`` is
    the step under way (where a stop happened)."""

    def __init__(self, quiet: bool = False, stream: TextIO | None = None) -> None:
        self.quiet = quiet
        self.stream = stream or sys.stderr
        self.t0 = time.monotonic()
        self.steps: list[dict[str, Any]] = []
        self.current: str | None = None
        self.on_done: Callable[[dict[str, Any]], None] | None = None
        """Called with each finished step (the flight log takes them once it exists)."""
        self._lock = threading.Lock()

    def begin(self, step: str, detail: str = "") -> None:
        with self._lock:
            self.current = step
        if detail:
            self._print(f"{step}: {detail}")

    def done(self, step: str, detail: str) -> None:
        t = time.monotonic() - self.t0
        done = {"t_s": round(t, 3), "step": step, "detail": detail}
        with self._lock:
            self.steps.append(done)
            if self.current == step:
                self.current = None
        self._print(f"{step}: {detail}", t)
        if self.on_done is not None:
            self.on_done(done)

    def _print(self, text: str, t: float | None = None) -> None:
        if self.quiet:
            return
        t = time.monotonic() - self.t0 if t is None else t
        print(f"flightctl: [{t:6.2f} s] {text}", file=self.stream, flush=True)


def _fmt(v: float, unit: str, digits: int = 2) -> str:
    return f"{v:.{digits}f} {unit}" if math.isfinite(v) else "-"


class StatusLine:
    """The flight's one-line status, from the latest tick record ``latest()`` and the loop's
    phase and preflight checks, on a thread of its own. Each preflight check that passes is a
    step of ``steps``."""

    def __init__(self, loop: Any, latest: Callable[[], Any], steps: ConnectSteps,
                 quiet: bool = False, stream: TextIO | None = None) -> None:
        self.loop, self.latest, self.steps = loop, latest, steps
        self.quiet = quiet
        self.stream = stream or sys.stderr
        self.tty = bool(getattr(self.stream, "isatty", lambda: False)())
        self._stop = threading.Event()
        self._failing: set[str] | None = None
        self._reported = False
        self._thread = threading.Thread(target=self._run, name="flightctl-status", daemon=True)

    def start(self) -> StatusLine:
        self._thread.start()
        return self

    def _run(self) -> None:
        period = STATUS_TTY_S if self.tty else STATUS_PLAIN_S
        last_shown = time.monotonic()
        while not self._stop.wait(PREFLIGHT_POLL_S):
            self._preflight()
            now = time.monotonic()
            if not self.quiet and self._reported and now - last_shown >= period:
                last_shown = now
                self._show(self.line())
        self._preflight()
        if self.tty and not self.quiet:
            print(file=self.stream, flush=True)

    def _preflight(self) -> None:
        """Each check that passes, then the end of PREFLIGHT (once)."""
        if self._reported:
            return
        phase = self.loop.mission.phase.name
        failing = set(self.loop.preflight_failed) if phase == "PREFLIGHT" else set()
        if self._failing is None:
            self._failing = failing
            if failing:
                self.steps.begin("preflight", "waiting for " + ", ".join(sorted(failing)))
        for check in sorted(self._failing - failing):
            self.steps.done("preflight", f"{check} passed")
        self._failing = failing
        if phase != "PREFLIGHT":
            self._reported = True
            gave_up = tuple(getattr(self.loop, "preflight_gave_up_on", ()))
            self.steps.done("preflight", f"gave up on {', '.join(gave_up)}" if gave_up
                            else f"all checks passed: {phase}")

    def line(self) -> str:
        r = self.latest()
        phase = self.loop.mission.phase.name
        if r is None:
            return f"{phase}"
        x, deck = r.x_est, r.platform_pos
        height = float(x[2] - deck[2])
        dist = float(math.hypot(x[0] - deck[0], x[1] - deck[1]))
        ms = self.loop.stats.compute_ms[-100:]
        p99 = sorted(ms)[max(0, int(0.99 * len(ms)) - 1)] if ms else math.nan
        return (f"{phase:<13} height above deck {_fmt(height, 'm')}  to deck "
                f"{_fmt(dist, 'm')}  battery {_fmt(r.vbat_v, 'V')}  telemetry age "
                f"{_fmt(r.telemetry_age_s * 1e3, 'ms', 0)}  tick p99 {_fmt(p99, 'ms')}")

    def _show(self, text: str) -> None:
        if self.tty:
            print(f"\r\033[K{text}", end="", file=self.stream, flush=True)
        else:
            print(f"flightctl: {text}", file=self.stream, flush=True)

    def stop(self) -> None:
        self._stop.set()
        self._thread.join(1.0)
