"""The drone's mocap pose to its Kalman filter: cflib's external-position API (CRTP port 6;
``send_extpose``: position and orientation, or ``send_extpos``: position only).

Sent from the mocap thread on each frame, at most ``max_rate_hz`` (the radio carries the
setpoints and telemetry too: a 300-500 Hz system is thinned; 100-200 Hz pass whole).
Measured: frames forwarded, the station's own delay (frame arrival to the packet handed to
cflib) and the gaps between sends, the figure that matters to the onboard filter (it
dead-reckons on the IMU in between).
"""

from __future__ import annotations

import math
import time
from collections import deque
from collections.abc import Callable
from typing import Any

import numpy as np

from flightctl.positioning.mocap import MocapPose

DEFAULT_MAX_RATE_HZ = 250.0
RATE_SLACK_S = 1e-4     # frames exactly one interval apart pass despite float rounding


class ExternalPoseSender:
    """A :class:`~flightctl.positioning.mocap.MocapStream` subscriber for the drone's body."""

    def __init__(self, crazyflie: Callable[[], Any], orientation: bool = True,
                 max_rate_hz: float = DEFAULT_MAX_RATE_HZ) -> None:
        self.crazyflie = crazyflie
        self.orientation = orientation
        self.min_interval_s = 1.0 / max_rate_hz
        self.sent = 0
        self.skipped_rate = 0
        self.skipped_no_link = 0
        self.errors = 0
        self._last_sent: float | None = None
        # (frame arrival [monotonic s], station delay [s], gap since the last send [s])
        self.records: deque[tuple[float, float, float]] = deque(maxlen=20000)

    def __call__(self, pose: MocapPose) -> None:
        cf = self.crazyflie()
        if cf is None:
            self.skipped_no_link += 1
            return
        if self._last_sent is not None and \
                pose.rx_s - self._last_sent < self.min_interval_s - RATE_SLACK_S:
            self.skipped_rate += 1
            return
        x, y, z = pose.pos
        w, qx, qy, qz = pose.quat
        try:
            if self.orientation:
                cf.extpos.send_extpose(x, y, z, qx, qy, qz, w)
            else:
                cf.extpos.send_extpos(x, y, z)
        except Exception:  # a link going down under cflib raises bare exceptions
            self.errors += 1
            return
        now = time.monotonic()
        gap = pose.rx_s - self._last_sent if self._last_sent is not None else math.nan
        self.records.append((pose.rx_s, now - pose.rx_s, gap))
        self._last_sent = pose.rx_s
        self.sent += 1

    def age_s(self) -> float:
        """Since the frame last sent arrived [s] (inf before the first)."""
        return time.monotonic() - self._last_sent if self._last_sent is not None else math.inf

    def _since(self, since_s: float | None) -> np.ndarray:
        rows = np.array(self.records, dtype=float).reshape(-1, 3)
        return rows if since_s is None else rows[rows[:, 0] >= since_s]

    def rate_hz(self, since_s: float | None = None) -> float:
        gaps = self._since(since_s)[:, 2]
        gaps = gaps[np.isfinite(gaps)]
        return float(1.0 / np.median(gaps)) if gaps.size else 0.0

    def describe(self, since_s: float | None = None) -> dict[str, Any]:
        """The counts, and the rate, delay and gaps of the sends from ``since_s`` on
        (monotonic; None: all)."""
        rows = self._since(since_s)
        d = rows[:, 1] * 1e3
        g = rows[:, 2][np.isfinite(rows[:, 2])] * 1e3

        def pct(a: np.ndarray, q: float) -> float | None:
            return round(float(np.percentile(a, q)), 3) if a.size else None

        return {"api": "extpose" if self.orientation else "extpos", "sent": self.sent,
                "rate_hz": round(self.rate_hz(since_s), 1), "skipped_rate": self.skipped_rate,
                "skipped_no_link": self.skipped_no_link, "errors": self.errors,
                "station_delay_ms": {"p50": pct(d, 50), "p99": pct(d, 99)},
                "gap_ms": {"p50": pct(g, 50), "p99": pct(g, 99),
                           "max": round(float(g.max()), 1) if g.size else None}}
