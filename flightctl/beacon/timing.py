"""A source's boot clock on the local clock, and the order of its fixes: a late packet is told
from a reboot.

Local time of a fix: the source stamps it with its boot clock, and it arrives at
t_rx = t_boot + offset + delay. The offset is the minimum of t_rx - t_boot over the last
``OFFSET_WINDOW`` fixes (the least-delayed arrival carries the least delay), so

    t_local = t_boot + min(t_rx - t_boot)

and the arrival jitter is the spread of those differences, max - min: a bursty link (fixes
held back and sent five at once) has a spread of its burst period, and a fix that old is not
stale on that link (:meth:`BootClock.stale_limit`).

Order: a fix must be newer than the last accepted one. One that is older is a late packet
(``out_of_order``) unless the source rebooted, which shows as a boot clock that went back more
than ``REBOOT_BACKSTEP_S`` and then *carries on* from there: a reboot is recognised when

- the source fell silent (no position) for ``REBOOT_SILENCE_S`` before the step back: a
  rebooting autopilot sends nothing while it boots; or
- ``REBOOT_CONFIRM_FIXES`` fixes on the new clock (increasing, their offsets within
  ``SAME_BASE_S`` of each other) span ``REBOOT_CONFIRM_S`` of arrival time with no fix on the
  old clock in between.

A burst of late packets fails both: they arrive together, and fixes on the old clock follow.
Until a reboot is recognised every fix on the new clock is ``out_of_order`` too (not used).
"""

from __future__ import annotations

import math
from collections import deque
from dataclasses import dataclass

OFFSET_WINDOW = 50
REBOOT_BACKSTEP_S = 1.0
REBOOT_SILENCE_S = 2.0
REBOOT_CONFIRM_FIXES = 3
REBOOT_CONFIRM_S = 0.5
SAME_BASE_S = 0.5
MAX_JITTER_S = 1.5
"""The most arrival jitter absorbed: a fix older than stale_s + 1.5 s is stale on any link."""


@dataclass
class _Candidate:
    """A boot clock that went back: its first arrival, offset, fixes and newest boot time."""

    first_rx_s: float
    offset_s: float
    fixes: int
    boot_ms: int


class BootClock:
    """One source's clock and order (module docstring). :meth:`admit` judges a fix."""

    def __init__(self) -> None:
        self.offsets: deque[float] = deque(maxlen=OFFSET_WINDOW)
        self.last_boot_ms: int | None = None
        self.reboots = 0
        self._candidate: _Candidate | None = None

    def stale_limit(self, stale_s: float) -> float:
        """The age [s] above which a fix is stale: ``stale_s`` plus the arrival jitter seen so
        far (max - min of the offsets), at most ``MAX_JITTER_S`` more."""
        if len(self.offsets) < 2:
            return stale_s
        return stale_s + min(max(self.offsets) - min(self.offsets), MAX_JITTER_S)

    def admit(self, boot_ms: int, rx_s: float, silent_s: float) -> tuple[str | None, float]:
        """(None, t_local) for a fix to use, else ("out_of_order", nan): not newer than the
        last (a duplicate, a late packet, or a clock not yet known to have rebooted).
        ``silent_s``: how long the source had sent no position before this one arrived."""
        last = self.last_boot_ms
        if last is not None and boot_ms <= last:
            if last - boot_ms <= REBOOT_BACKSTEP_S * 1000 or not self._rebooted(
                    boot_ms, rx_s, silent_s):
                return "out_of_order", math.nan
            self.offsets.clear()
            self.reboots += 1
        else:
            self._candidate = None   # the old clock goes on: what went back was late
        self.last_boot_ms = boot_ms
        self.offsets.append(rx_s - boot_ms / 1000.0)
        return None, boot_ms / 1000.0 + min(self.offsets)

    def _rebooted(self, boot_ms: int, rx_s: float, silent_s: float) -> bool:
        offset = rx_s - boot_ms / 1000.0
        c = self._candidate
        if c is None or boot_ms <= c.boot_ms or abs(offset - c.offset_s) > SAME_BASE_S:
            c = self._candidate = _Candidate(rx_s, offset, 0, boot_ms)
        c.fixes += 1
        c.boot_ms = boot_ms
        if silent_s >= REBOOT_SILENCE_S or (c.fixes >= REBOOT_CONFIRM_FIXES
                                            and rx_s - c.first_rx_s >= REBOOT_CONFIRM_S):
            self._candidate = None
            return True
        return False
