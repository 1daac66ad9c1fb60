"""`flightctl align`: measure the platform source's frame against the drone's over the link.

The procedure: the drone rests, motors off, on the deck's centre; the deck is driven (a line
of a metre is enough) for ``duration_s``. Meanwhile the drone's own position (its positioning
system's estimate, as telemetry) and the platform source's fixes are recorded on one clock;
each drone sample inside the span of the fixes is paired with the deck's position linearly
interpolated at that sample's time, and :func:`flightctl.alignment.fit_alignment` fits the
transform. Nothing is sent to the drone but the stop setpoint (it stays on the deck).
"""

from __future__ import annotations

import math
import sys
import time
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import numpy as np

from flightctl.alignment import Alignment, fit_alignment, travel_m
from flightctl.link.crazyflie import CrazyflieLink, LinkError
from flightctl.link.io import LinkVehicleIO
from flightctl.vehicle import Vehicle

PROGRESS_EVERY_S = 1.0


@dataclass
class AlignmentRecord:
    """The two tracks on the loop clock: drone samples (t, xyz), deck fixes (t, xyz)."""

    drone: list[tuple[float, float, float, float]]
    deck: list[tuple[float, float, float, float]]

    def matched(self) -> tuple[np.ndarray, np.ndarray]:
        """(drone xyz, deck xyz) of every drone sample within the fixes' span, the deck
        interpolated at the sample's time."""
        if len(self.deck) < 2 or not self.drone:
            return np.zeros((0, 3)), np.zeros((0, 3))
        deck = np.array(sorted(self.deck))
        drone = np.array(self.drone)
        inside = (drone[:, 0] >= deck[0, 0]) & (drone[:, 0] <= deck[-1, 0])
        d = drone[inside]
        p = np.column_stack([np.interp(d[:, 0], deck[:, 0], deck[:, i]) for i in (1, 2, 3)])
        return d[:, 1:4], p


def record(uri: str, vehicle: Vehicle, feed: Any, to_loop_time: Callable[[float], float],
           now: Callable[[], float], duration_s: float, cache_dir: str | None = None,
           progress: Callable[[str], None] | None = None) -> AlignmentRecord:
    """Connect, record both tracks for ``duration_s`` (stop setpoints only), disconnect."""
    link = CrazyflieLink(uri, vehicle, cache_dir=cache_dir)
    link.connect()
    io = LinkVehicleIO(link, to_loop_time)
    rec = AlignmentRecord([], [])
    last_obs, last_fix = -1, -1
    try:
        start = now()
        next_report = start + PROGRESS_EVERY_S
        while (t := now()) - start < duration_s:
            link.send_stop()
            obs = io.observe()
            if obs is not None and obs.seq != last_obs and obs.finite:
                last_obs = obs.seq
                x, y, z = (float(v) for v in obs.state[0:3])
                rec.drone.append((obs.sample_t_s, x, y, z))
            fix = feed.latest()
            if fix is not None and fix.seq != last_fix:
                last_fix = fix.seq
                rec.deck.append((fix.t_s, *fix.pos))
            if progress is not None and t >= next_report:
                next_report += PROGRESS_EVERY_S
                moved = travel_m(np.array([f[1:3] for f in rec.deck]).reshape(-1, 2))
                progress(f"align: {t - start:4.1f} / {duration_s:g} s, {len(rec.drone)} drone "
                         f"samples, {len(rec.deck)} deck fixes, deck moved {moved:.2f} m")
            time.sleep(0.01)
    finally:
        link.shutdown()
    if not rec.drone:
        raise LinkError(f"{uri}: no telemetry during the alignment")
    return rec


def align(uri: str, vehicle: Vehicle, feed: Any, to_loop_time: Callable[[float], float],
          now: Callable[[], float], duration_s: float, source: str,
          cache_dir: str | None = None) -> Alignment:
    """Record (module docstring) and fit; ConfigError when the fit does not hold."""
    rec = record(uri, vehicle, feed, to_loop_time, now, duration_s, cache_dir,
                 lambda line: print(line, file=sys.stderr))
    drone, deck = rec.matched()
    return fit_alignment(drone, deck, source)


def describe(fit: Alignment) -> str:
    x, y, z = fit.offset_m
    return (f"yaw {math.degrees(fit.yaw_rad):+.2f} deg, offset ({x:+.3f}, {y:+.3f}, "
            f"{z:+.3f}) m, rms {fit.rms_m * 100:.2f} cm over {fit.samples} samples, deck "
            f"moved {fit.spread_m:.2f} m")
