"""Link impairments applied to each direction of the simulated radio: fixed latency, jitter,
random loss and scheduled outages. Delivery stays in order (a radio link does not reorder)."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class Impairments:
    latency_ms: float = 0.0
    jitter_ms: float = 0.0                 # uniform extra delay in [0, jitter]
    loss: float = 0.0                      # drop probability per packet
    outages: tuple[tuple[float, float], ...] = ()   # (start_s, duration_s) in world time

    def __post_init__(self) -> None:
        if self.latency_ms < 0 or self.jitter_ms < 0:
            raise ValueError("latency and jitter must be >= 0 ms")
        if not 0.0 <= self.loss < 1.0:
            raise ValueError(f"loss must be in [0, 1), got {self.loss}")
        for start, duration in self.outages:
            if start < 0 or duration <= 0:
                raise ValueError(f"outage {start}:{duration} needs start >= 0 and duration > 0")

    def in_outage(self, t_s: float) -> bool:
        return any(start <= t_s < start + d for start, d in self.outages)


class ImpairedDirection:
    """Decides, per packet, whether and when it is delivered."""

    def __init__(self, imp: Impairments, rng: np.random.Generator) -> None:
        self.imp, self.rng = imp, rng
        self._last_delivery = 0.0
        self.dropped = 0
        self.blacked_out = 0
        self.passed = 0

    def schedule(self, now_s: float) -> float | None:
        """Delivery time [s] of a packet sent at ``now_s``, or None when it is lost."""
        if self.imp.in_outage(now_s):
            self.blacked_out += 1
            return None
        if self.imp.loss > 0 and self.rng.random() < self.imp.loss:
            self.dropped += 1
            return None
        delay = self.imp.latency_ms
        if self.imp.jitter_ms > 0:
            delay += self.rng.uniform(0.0, self.imp.jitter_ms)
        t = max(now_s + delay * 1e-3, self._last_delivery)
        self._last_delivery = t
        self.passed += 1
        return t
