"""Full flight-loop tick benchmark: estimators + mission + safety + MPC + setpoint packing.

``FlightLoop.tick`` is driven by ``sim.lockstep_landing.run_landing`` (the lock-step landing:
motor commands, seed noise, a platform fix every tick, plant and moving deck at 1 kHz) or, for
``plant="attitude"``, by ``run_landing_firmware`` (attitude setpoints through the simulated
firmware: the attitude-model MPC and the setpoint replay that fly over the radio), with
a ``FlightLoop`` subclass that times each ``tick`` on an injected clock; the plant is not timed.
``beacon_hz`` below 100 flies the platform through a GPS-rate beacon (2 cm, 2 cm/s, 50 ms, the
turn UKF and the route model, what ``flightctl fly`` runs with a real beacon); the ticks that
fused a new fix are then also reported on their own. Missions are flown back to back and only
mission ticks count (from takeoff until LANDED or
STOPPED; the idle ticks after landing are not timed). ``blocks`` x ``ticks_per_block`` ticks;
an overrun is a tick whose compute exceeds the budget (one control period, 10 ms). The clock
and the budget are parameters, so a test can inject a slow tick without sleeping.

Peak memory is measured in a separate, untimed pass (tracemalloc slows Python down): the
tracemalloc peak of one block, and the process's ru_maxrss at the end.
"""

from __future__ import annotations

import resource
import sys
import time
import tracemalloc
from collections.abc import Callable
from typing import Any

import numpy as np

from flightctl.flightconfig import FlightConfig
from flightctl.loop import FlightLoop, TickRecord
from flightctl.realtime import single_threaded_blas
from flightctl.vehicle import Vehicle, load_vehicle

PAPER_DEADLINE_MISS_PERCENT = 0.71  # the paper: ticks over 10 ms (MATLAB quadprog)
PLANTS = ("motors", "attitude")


class _BlockFullError(Exception):
    """Raised from a tick once the block has its ticks (ends ``run_landing`` early)."""


class _MissionOverError(Exception):
    """Raised from the first tick after the mission is done (LANDED or STOPPED)."""


class _Sink:
    """Where the timed loop reports: per-tick seconds, MPC ticks, the clock, the block size."""

    def __init__(self, ticks: int, clock: Callable[[], float],
                 on_tick: Callable[[], None]) -> None:
        self.ticks, self.clock, self.on_tick = ticks, clock, on_tick
        self.seconds: list[float] = []
        self.cpu_seconds: list[float] = []  # the thread's CPU time of the same ticks
        self.fused: list[bool] = []          # whether the tick fused a new platform fix
        self.mpc_ticks = 0


class TimedFlightLoop(FlightLoop):
    """A FlightLoop whose ``tick`` is timed on ``sink.clock`` (the lock-step runners build the
    loop themselves from the ``loop_class`` they are given: :func:`_timed_loop_class`)."""

    sink: _Sink | None = None

    def tick(self, now: float, lateness_s: float = 0.0) -> TickRecord:
        sink = self.sink
        assert sink is not None
        if self.done:
            raise _MissionOverError
        c0 = time.thread_time()
        fix_seq = self.deck.fix_seq
        t0 = sink.clock()
        rec = super().tick(now, lateness_s)
        sink.seconds.append(sink.clock() - t0)
        sink.cpu_seconds.append(time.thread_time() - c0)
        sink.fused.append(self.deck.fix_seq != fix_seq)
        sink.mpc_ticks += rec.applied != "none"
        sink.on_tick()
        if len(sink.seconds) >= sink.ticks:
            raise _BlockFullError
        return rec


def _timed_loop_class(sink: _Sink) -> type[TimedFlightLoop]:
    """A TimedFlightLoop subclass bound to ``sink``."""
    return type("BoundTimedFlightLoop", (TimedFlightLoop,), {"sink": sink})


def run_block(vehicle: Vehicle, ticks: int, seed: int, scenario: str,
              clock: Callable[[], float] = time.perf_counter,
              on_tick: Callable[[], None] = lambda: None,
              plant: str = "motors", beacon_hz: float = 100.0) -> dict[str, Any]:
    """``ticks`` timed mission ticks over back-to-back landings (seeds ``seed * 1000 + i``).
    ``plant`` "motors": the lock-step motor-command landing (the MPC on the motor model);
    "attitude": through the simulated firmware (the attitude-model MPC and the setpoint replay:
    the loop ``flightctl fly`` runs over the radio, without the radio)."""
    from sim.lockstep_landing import (
        GPS_BEACON,
        LandingRunConfig,
        run_landing,
        run_landing_firmware,
    )
    from sim.paths import make_path

    if plant not in PLANTS:
        raise ValueError(f"plant must be one of {PLANTS}, got {plant!r}")

    sink = _Sink(ticks, clock, on_tick)
    missions = landed = 0
    path = make_path(scenario, None, 1.0)
    timed = _timed_loop_class(sink)
    while len(sink.seconds) < ticks:
        beacon: dict[str, Any] = {} if beacon_hz >= 100.0 else dict(GPS_BEACON)
        cfg = LandingRunConfig(noise="seed", seed=seed * 1000 + missions,
                               fix_hz=beacon_hz, **beacon)
        missions += 1
        before = len(sink.seconds)
        try:
            summary = (run_landing(vehicle, path, FlightConfig(), cfg, loop_class=timed)
                       if plant == "motors" else
                       run_landing_firmware(vehicle, scenario, FlightConfig(), cfg,
                                            loop_class=timed))
            landed += bool(summary.get("landed"))
        except _MissionOverError:
            landed += 1  # the mission reached LANDED/STOPPED; its verdict is not needed
        except _BlockFullError:
            break
        if len(sink.seconds) == before:
            raise RuntimeError("a landing run ticked no mission ticks")
    return {"seconds": sink.seconds, "cpu_seconds": sink.cpu_seconds, "fused": sink.fused,
            "missions": missions,
            "landed_or_done": landed, "mpc_ticks": sink.mpc_ticks}


def count_overruns(seconds: list[float] | np.ndarray, budget_s: float = 0.01) -> int:
    """Ticks whose compute exceeded ``budget_s``."""
    return int(np.sum(np.asarray(seconds, float) > budget_s))


def peak_memory(vehicle: Vehicle, ticks: int = 1000) -> dict[str, float]:
    """tracemalloc peak over one block of ``ticks`` (Python allocations, MB) and the process's
    ru_maxrss (MB, whole run so far)."""
    was = tracemalloc.is_tracing()
    if not was:
        tracemalloc.start()
    tracemalloc.reset_peak()
    with single_threaded_blas():
        run_block(vehicle, ticks, seed=99, scenario="ellipse")
    _, peak = tracemalloc.get_traced_memory()
    if not was:
        tracemalloc.stop()
    rss_kb = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
    return {"tracemalloc_peak_mb": peak / 2**20, "ru_maxrss_mb": rss_kb / 1024}


def run(blocks: int = 10, ticks_per_block: int = 1000, budget_s: float = 0.01,
        scenarios: tuple[str, ...] = ("line", "ellipse"),
        clock: Callable[[], float] = time.perf_counter, memory: bool = True,
        progress: bool = True, vehicle: Vehicle | None = None,
        plant: str = "motors", beacon_hz: float = 100.0) -> dict[str, Any]:
    """The loop benchmark: tick p50/p99/max over all blocks, overruns, per-block overruns and
    peak memory (``plant`` and ``beacon_hz`` as in :func:`run_block`); below a fix per tick
    also the ticks that fused a fix and the others (``fix_ticks``, ``other_ticks``)."""
    from tqdm import tqdm

    vehicle = vehicle or load_vehicle()
    label = plant if beacon_hz >= 100.0 else f"{plant}, {beacon_hz:g} Hz beacon"
    bar = tqdm(total=blocks * ticks_per_block, desc=f"loop bench ({label})", unit="tick",
               disable=not progress, leave=False, file=sys.stderr)
    all_s: list[float] = []
    all_cpu: list[float] = []
    fused: list[bool] = []
    cpu_over = 0
    per_block: list[int] = []
    missions = landed = mpc_ticks = 0
    with single_threaded_blas():
        for b in range(blocks):
            res = run_block(vehicle, ticks_per_block, seed=b,
                            scenario=scenarios[b % len(scenarios)], clock=clock,
                            on_tick=lambda: bar.update(1), plant=plant,
                            beacon_hz=beacon_hz)
            all_s.extend(res["seconds"])
            fused.extend(res["fused"])
            all_cpu.extend(res["cpu_seconds"])
            per_block.append(count_overruns(res["seconds"], budget_s))
            cpu_over += count_overruns(res["cpu_seconds"], budget_s)
            missions += res["missions"]
            mpc_ticks += res["mpc_ticks"]
            landed += res["landed_or_done"]
    bar.close()
    ms = np.asarray(all_s) * 1e3
    overruns = int(sum(per_block))
    ticks = len(all_s)
    out: dict[str, Any] = {
        "plant": plant,
        "beacon_hz": beacon_hz,
        "loop": {"p50_ms": float(np.percentile(ms, 50)), "p99_ms": float(np.percentile(ms, 99)),
                 "max_ms": float(np.max(ms)), "budget_ms": budget_s * 1e3,
                 "cpu_p50_ms": float(np.percentile(all_cpu, 50)) * 1e3,
                 "cpu_p99_ms": float(np.percentile(all_cpu, 99)) * 1e3},
        "overruns": overruns,
        "ticks": ticks,
        "overrun_percent": 100.0 * overruns / ticks if ticks else 0.0,
        "paper_deadline_miss_percent": PAPER_DEADLINE_MISS_PERCENT,
        "overruns_per_block": per_block,
        "overruns_thread_cpu": cpu_over,
        "missions": missions,
        "missions_done": landed,
        "mpc_ticks": mpc_ticks,
    }
    if beacon_hz < 100.0:
        mask = np.asarray(fused, bool)
        for key, part in (("fix_ticks", ms[mask]), ("other_ticks", ms[~mask])):
            out[key] = {"ticks": int(part.size),
                        **({"p50_ms": float(np.percentile(part, 50)),
                            "p99_ms": float(np.percentile(part, 99)),
                            "max_ms": float(np.max(part))} if part.size else {})}
    if memory:
        out["peak_memory_mb"] = peak_memory(vehicle, min(ticks_per_block, 1000))
    return out
