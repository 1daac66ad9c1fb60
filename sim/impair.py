"""Link impairments applied to each direction of the simulated radio: fixed latency, jitter,
random loss and scheduled outages. Delivery stays in order (a radio link does not reorder).

The Crazyradio link retransmits unacknowledged packets, so on the real drone a lost packet
costs time rather than data, except for streams nobody waits for. Here: streaming packets
(setpoints, log data, the latency ping) are dropped with probability ``loss``; everything else
(TOC, param, log control, supervisor requests) is delivered after one retransmission delay per
loss, as the radio's ARQ would. (cflib never resends over UDP; dropping a TOC request would
hang its connect, which a radio link never does.) An outage drops everything."""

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


RETRANSMIT_MS = 2.0


def is_streaming(datagram: bytes) -> bool:
    """Setpoints (ports 3, 7), log data (port 5 channel 2) and the ping (port 15 channel 0)."""
    if not datagram:
        return True
    port, channel = (datagram[0] & 0xF0) >> 4, datagram[0] & 0x03
    return port in (3, 7) or (port == 5 and channel == 2) or (port == 15 and channel == 0)


class ImpairedDirection:
    """Decides, per packet, whether and when it is delivered."""

    def __init__(self, imp: Impairments, rng: np.random.Generator) -> None:
        self.imp, self.rng = imp, rng
        self._last_delivery = 0.0
        self.dropped = 0
        self.retransmitted = 0
        self.blacked_out = 0
        self.passed = 0

    def schedule(self, now_s: float, streaming: bool = True) -> float | None:
        """Delivery time [s] of a packet sent at ``now_s``, or None when it is lost."""
        if self.imp.in_outage(now_s):
            self.blacked_out += 1
            return None
        delay = self.imp.latency_ms
        if self.imp.loss > 0:
            while self.rng.random() < self.imp.loss:
                if streaming:
                    self.dropped += 1
                    return None
                self.retransmitted += 1
                delay += RETRANSMIT_MS
        if self.imp.jitter_ms > 0:
            delay += self.rng.uniform(0.0, self.imp.jitter_ms)
        t = max(now_s + delay * 1e-3, self._last_delivery)
        self._last_delivery = t
        self.passed += 1
        return t
