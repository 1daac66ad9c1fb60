"""Does the SITL keep real time under a realistic client load?

A client connects through cflib, streams 100 Hz attitude setpoints at hover thrust and two
100 Hz log blocks for ``seconds``; the SITL reports the lateness of every physics step
(wall time at execution minus its 1 ms schedule) and its CPU use. A spinning probe before the
run measures how often this machine itself stalls (gaps > 3 ms), for context.

Before the stream, the client connects ``connects`` times with an empty TOC cache (every log
and parameter TOC item fetched over the link) and once more with the cache the last cold
connect wrote: the time from ``open_link`` to cflib's fully-connected callback, against the
1 s target. :func:`cold_start_penalty` says how much slower this machine runs code right
after a sleep than back to back (why a real-time tick costs more than a lock-step one).
"""

from __future__ import annotations

import math
import tempfile
import threading
import time
from typing import Any

import numpy as np

from flightctl.link.crazyflie import CrazyflieLink
from flightctl.sitl import Sitl
from flightctl.stats import p50_p99_max
from flightctl.vehicle import load_vehicle


def machine_stalls(seconds: float) -> dict[str, float]:
    """Gaps > 3 ms between consecutive clock reads of a spinning loop (time not running)."""
    gaps: list[float] = []
    end = time.perf_counter() + seconds
    prev = time.perf_counter()
    while prev < end:
        now = time.perf_counter()
        if now - prev > 0.003:
            gaps.append(now - prev)
        prev = now
    return {"seconds": seconds, "gaps_over_3ms": len(gaps),
            "worst_ms": max(gaps) * 1e3 if gaps else 0.0,
            "stalled_ms_total": sum(gaps) * 1e3}


def _probe_workload(lock: threading.Lock, x: np.ndarray) -> float:
    """A few dozen of the operations a tick is made of: a clock read, a lock, scalar math, a
    small numpy reduction; returns its own duration [s]."""
    t0 = time.perf_counter()
    time.monotonic()
    with lock:
        pass
    math.atan2(0.1, 0.2) + math.asin(0.3)
    bool(np.isfinite(x).all())
    float(x @ x)
    return time.perf_counter() - t0


def cold_start_penalty(samples: int = 200, idle_s: float = 0.008) -> dict[str, float]:
    """The same small workload run back to back and right after ``idle_s`` of sleep (a
    real-time loop's wait between ticks). On some virtual machines the second is 5-15x the
    first (caches and branch predictors lost while the thread slept): a loop's tick there
    costs more than the same tick in lock-step, where ticks run back to back."""
    lock, x = threading.Lock(), np.arange(12.0)
    warm = [_probe_workload(lock, x) for _ in range(samples)]
    cold = []
    for _ in range(samples):
        time.sleep(idle_s)
        cold.append(_probe_workload(lock, x))
    w, c = float(np.median(warm)), float(np.median(cold))
    return {"back_to_back_us": w * 1e6, "after_sleep_us": c * 1e6, "idle_ms": idle_s * 1e3,
            "ratio": c / w if w > 0 else math.nan}


def connect_times(uri: str, connects: int) -> dict[str, Any]:
    """``connects`` cold connects (fresh cache each), then one warm one on the last cache."""
    vehicle = load_vehicle()
    cold: list[float] = []
    with tempfile.TemporaryDirectory(prefix="flightctl-toc-") as root:
        cache = root
        for i in range(connects):
            cache = f"{root}/cold{i}"
            link = CrazyflieLink(uri, vehicle, cache_dir=cache)
            link.connect()
            assert link.stats.fully_connected_s is not None
            cold.append(link.stats.fully_connected_s)
            link.shutdown(timeout_s=1.0)
        link = CrazyflieLink(uri, vehicle, cache_dir=cache)
        link.connect()
        warm = link.stats.fully_connected_s
        link.shutdown(timeout_s=1.0)
    return {"cold_ms": {**p50_p99_max(np.asarray(cold) * 1e3), "n": len(cold)},
            "warm_ms": None if warm is None else warm * 1e3, "target_ms": 1000.0}


def run(seconds: float = 20.0, probe_s: float = 5.0, realtime: int = 0,
        connects: int = 10) -> dict[str, Any]:
    vehicle = load_vehicle()
    stalls = machine_stalls(probe_s) if probe_s > 0 else None
    cold = cold_start_penalty()
    hover = vehicle.mass_kg * vehicle.gravity_mps2
    with Sitl(["--platform-start", "1e6", "--realtime", str(realtime)]) as sitl:
        connect = connect_times(sitl.uri, connects) if connects > 0 else None
        link = CrazyflieLink(sitl.uri, vehicle, fast_period_ms=10, slow_period_ms=10)
        link.connect()
        link.unlock_thrust()
        t_end = time.monotonic() + seconds
        t_next = time.monotonic()
        sent = 0
        while time.monotonic() < t_end:
            link.send_attitude(0.0, 0.0, 0.0, 0.99 * hover)
            sent += 1
            t_next += 0.01
            time.sleep(max(0.0, t_next - time.monotonic()))
        state_n, health_n = link.stats.state_samples, link.stats.health_samples
        link.shutdown(timeout_s=3.0)
        report = sitl.stop()
    assert report is not None
    return {
        "seconds": seconds,
        "physics_steps": report["steps"],
        "lateness_ms": report["lateness_ms"],
        "slips": report["slips"],
        "sitl_cpu_percent": report["cpu_percent"],
        "setpoints_sent": sent,
        "log_samples_per_s": [state_n / seconds, health_n / seconds],
        "machine_stalls_before": stalls,
        "connect": connect,
        "toc_item_requests": report["toc_item_requests"],
        "toc_size": {"log": report["log_variables"], "param": report["params"]},
        "machine_cold_start": cold,
        "target_p99_ms": 2.0,
    }
