"""The world's motion-capture room: the QTM server tracking the drone and the deck, and the
timing of the external positions the ground station sends back from it.

Both bodies are reported in the world frame (the room's: mocap defines the drone's frame);
the deck body's origin is its surface centre, its yaw the deck's heading. An external
position that arrives at the firmware is matched to the frame it came from by its exact
float32 position, so ``extpos_latency_ms`` is capture -> Crazyflie: the mocap system's own
latency, the ground station and the radio uplink.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from typing import Any

import numpy as np

from sim.mocap import MocapConfig, Pose, QtmServer

DRONE_BODY = "cf"
DECK_BODY = "deck"
MATCH_TOLERANCE_M = 1e-6


class WorldMocap:
    def __init__(self, cfg: MocapConfig, drone: Callable[[], Pose],
                 deck: Callable[[], Pose]) -> None:
        self.drone, self.deck = drone, deck
        self.server = QtmServer(cfg, (DRONE_BODY, DECK_BODY), self._poses)
        self.latencies_s: list[float] = []
        self.unmatched = 0

    def _poses(self) -> dict[str, Pose | None]:
        return {DRONE_BODY: self.drone(), DECK_BODY: self.deck()}

    @staticmethod
    def deck_pose(pos: np.ndarray | tuple[float, float, float], heading_rad: float) -> Pose:
        half = 0.5 * heading_rad
        return np.asarray(pos, dtype=float), np.array([math.cos(half), 0.0, 0.0,
                                                       math.sin(half)])

    def on_extpos(self, pos: tuple[float, float, float], now_s: float) -> None:
        for captured_s, reported in reversed(self.server.captured):
            if all(abs(a - b) <= MATCH_TOLERANCE_M for a, b in zip(pos, reported, strict=True)):
                self.latencies_s.append(now_s - captured_s)
                return
        self.unmatched += 1

    def report(self) -> dict[str, Any]:
        lat = np.asarray(self.latencies_s) * 1e3
        s = self.server.stats

        def pct(q: float) -> float | None:
            return round(float(np.percentile(lat, q)), 2) if lat.size else None

        return {"uri": self.server.uri, "rate_hz": self.server.cfg.rate_hz,
                "frames": s.frames, "sent": s.sent, "withheld": s.withheld,
                "clients": s.clients,
                "commands": s.commands, "refused_commands": s.refused_commands,
                "extpos": {"matched": int(lat.size), "unmatched": self.unmatched,
                           "latency_ms": {"p50": pct(50), "p99": pct(99),
                                          "max": round(float(lat.max()), 2) if lat.size
                                          else None}}}
