"""The real-time runner: ticks a :class:`flightctl.loop.FlightLoop` at 1 / Ts on a clock.

It owns what only real time needs, apart from the stages: the clock, the compute lead the
vehicle stage predicts across, the platform fusion ahead of each tick, the warm-up before it,
and what a stage that raises does to the flight. The stages and their order are the loop's
own, the same in lock-step (a driver calling ``tick``) and here.

A stage that raises never ends the loop: the tick is logged, a level hover setpoint holds the
vehicle, and after ``MAX_FAILED_TICKS`` failures in a row the motors stop. On the ground
(PREFLIGHT, LANDED, STOPPED) a failed tick must not start the motors: a hover setpoint there
would lift the drone off unguided.
"""

from __future__ import annotations

import statistics
import time
from collections.abc import Callable
from typing import TYPE_CHECKING

from flightctl.mission import AIRBORNE_PHASES
from flightctl.stages.records import Clock
from flightctl.types import STOP_COMMAND

if TYPE_CHECKING:
    from flightctl.loop import FlightLoop

MAX_FAILED_TICKS = 50
TIMEOUT_LANDING_S = 15.0
"""After ``max_duration_s`` in the air the flight lands in place; if it has not landed this
much later the loop ends (and the link's shutdown stops the motors)."""
COMPUTE_LEAD_WINDOW = 20
WARM_UP_LEAD_S = 0.0015
"""A real-time tick's warm-up starts this long before the tick (:meth:`FlightLoop.warm_up`)."""


class WallClock:
    """Monotonic seconds since construction; ``wait_until`` sleeps."""

    def __init__(self) -> None:
        self.t0 = time.monotonic()

    def now(self) -> float:
        return time.monotonic() - self.t0

    def wait_until(self, t: float) -> None:
        delay = t - self.now()
        if delay > 0:
            time.sleep(delay)


def run(loop: FlightLoop, clock: Clock, should_stop: Callable[[], bool] = lambda: False,
        should_land: Callable[[], bool] = lambda: False) -> None:
    """Tick ``loop`` until LANDED/STOPPED; after ``max_duration_s`` it lands in place (in
the air) or ends (on the ground), and ends TIMEOUT_LANDING_S later whatever happens."""
    loop.realtime = True
    if loop.warm_up_lead_s > 0:
        loop.prepare_warm_up()
    t_next = clock.now()
    t_end = t_next + loop.cfg.max_duration_s
    failed = 0
    timed_out = False
    while not loop.done:
        now = clock.now()
        if should_stop():
            loop.request_operator_stop()
        elif should_land():
            loop.request_operator_land()
        if now >= t_end:
            airborne = loop.mission.phase in AIRBORNE_PHASES
            if not timed_out:
                timed_out = True
                loop.event(now, "timeout", {"after_s": loop.cfg.max_duration_s,
                                            "action": "land_in_place" if airborne else "end"})
                loop.request_operator_land()   # cutting the motors in the air drops it
            if not airborne or now >= t_end + TIMEOUT_LANDING_S:
                if airborne:
                    loop.event(now, "timeout_landing_overrun", {"after_s": TIMEOUT_LANDING_S})
                break
        recent = loop.stats.compute_ms[-COMPUTE_LEAD_WINDOW:]
        loop.vehicle_stage.compute_lead_s = statistics.median(recent) / 1e3 if recent else 0.0
        try:
            loop.tick(now, lateness_s=max(0.0, now - t_next))
            failed = 0
        except Exception as exc:  # any stage: degrade, log, keep the loop alive
            failed += 1
            loop.stage_failures += 1
            loop.event(now, "stage_exception", {"error": f"{type(exc).__name__}: {exc}",
                                                "in_a_row": failed})
            on_ground = loop.mission.phase not in AIRBORNE_PHASES
            loop.io.send(STOP_COMMAND if on_ground or failed >= MAX_FAILED_TICKS
                         else loop.command.level_hold(loop.model.trim_u))
        t_next += loop.ts
        if clock.now() > t_next + 5 * loop.ts:  # a long stall: do not try to catch up
            t_next = clock.now()
        # A tick already due (this one overran) starts at once: no warm-up delays it.
        if loop.fuse_after_tick and loop.warm_up_lead_s > 0 and \
                clock.now() < t_next - loop.warm_up_lead_s:
            _fuse_ahead_timed(loop, clock, t_next)
        if loop.warm_up_lead_s > 0 and clock.now() < t_next - loop.warm_up_lead_s:
            clock.wait_until(t_next - loop.warm_up_lead_s)
            _warm_up_then_hold(loop, clock, t_next)
        clock.wait_until(t_next)


def _warm_up_then_hold(loop: FlightLoop, clock: Clock, t_next: float) -> None:
    """:meth:`FlightLoop.fuse_ahead` (timed into ``stats.pre_tick_ms``; unless
    ``fuse_after_tick`` did it already), :meth:`FlightLoop.warm_up` if the fusion left time
    for it, then wait for ``t_next`` without sleeping (a sleep would lose what the warm-up
    brought back). A warm-up or fusion that raises is logged and switches both off for the
    rest of the flight (the tick then fuses its own fix, as in lock-step)."""
    if not loop.fuse_after_tick and not _fuse_ahead_timed(loop, clock, t_next):
        return
    try:
        if clock.now() < t_next - 0.5 * loop.warm_up_lead_s:
            loop.warm_up()
    except Exception as exc:  # any stage: the flight goes on cold
        _warm_up_off(loop, clock, exc)
        return
    deadline = time.perf_counter() + loop.warm_up_lead_s  # never spin longer than the lead
    while clock.now() < t_next and time.perf_counter() < deadline:
        pass


def _fuse_ahead_timed(loop: FlightLoop, clock: Clock, t_next: float) -> bool:
    """:meth:`FlightLoop.fuse_ahead`, timed into ``stats.pre_tick_ms``; False (and the
    warm-up and fusing ahead off for the flight) if it raised."""
    try:
        t0 = time.perf_counter()
        loop.fuse_ahead(t_next)
        loop.stats.pre_tick_ms.append((time.perf_counter() - t0) * 1e3)
        return True
    except Exception as exc:  # the tick fuses its own fix from now on, as in lock-step
        _warm_up_off(loop, clock, exc)
        return False


def _warm_up_off(loop: FlightLoop, clock: Clock, exc: Exception) -> None:
    loop.warm_up_lead_s = 0.0
    loop.deck.fused_ahead = False
    loop.event(clock.now(), "warm_up_failed", {"error": f"{type(exc).__name__}: {exc}"})
