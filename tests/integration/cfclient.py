"""Helpers for tests that talk to the SITL through the real cflib over udp://."""

from __future__ import annotations

import threading
import time
from collections.abc import Iterable

import cflib.crtp
from cflib.crazyflie import Crazyflie
from cflib.crazyflie.log import LogConfig
from cflib.crazyflie.syncCrazyflie import SyncCrazyflie

cflib.crtp.init_drivers()

SUPERVISOR_FLYING_BIT = 4
SUPERVISOR_LOCKED_BIT = 6


class Recorder:
    """Collects (t_wall, data) samples of one log block in a background callback."""

    def __init__(self, cf: Crazyflie, names: Iterable[str], period_ms: int = 10,
                 name: str = "rec") -> None:
        self.samples: list[tuple[float, dict[str, float]]] = []
        self._lock = threading.Lock()
        self.config = LogConfig(name, period_in_ms=period_ms)
        for n in names:
            self.config.add_variable(n)
        cf.log.add_config(self.config)
        self.config.data_received_cb.add_callback(self._on_data)

    def _on_data(self, timestamp: int, data: dict[str, float], _: LogConfig) -> None:
        with self._lock:
            self.samples.append((time.monotonic(), dict(data)))

    def start(self) -> Recorder:
        self.config.start()
        return self

    def stop(self) -> None:
        self.config.stop()

    def series(self, name: str, since: float = 0.0) -> list[float]:
        with self._lock:
            return [d[name] for t, d in self.samples if t >= since]

    def last(self, name: str) -> float:
        with self._lock:
            return self.samples[-1][1][name]


def stream(cf: Crazyflie, seconds: float, roll: float = 0.0, pitch: float = 0.0,
           yawrate: float = 0.0, thrust: int = 0, hz: float = 100.0) -> None:
    """Send one legacy RPYT setpoint (cflib units: deg, deg/s, 0..60000) at ``hz``."""
    end = time.monotonic() + seconds
    while time.monotonic() < end:
        cf.commander.send_setpoint(roll, pitch, yawrate, thrust)
        time.sleep(1.0 / hz)


def connect(uri: str, cache: str | None = None) -> SyncCrazyflie:
    cf = Crazyflie(rw_cache=cache) if cache else Crazyflie()
    return SyncCrazyflie(uri, cf=cf)
