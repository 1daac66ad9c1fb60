"""Ground-station compute faults for the flight loop: OFF unless a :class:`ComputeFaults` is
given to :class:`flightctl.loop.FlightLoop` (its ``faults`` attribute; None in every normal
flight).

Each fault is a :class:`FaultWindow`: it starts ``delay_s`` after the loop first enters
``phase`` and lasts ``duration_s``. The loop calls :meth:`ComputeFaults.before_control` once per
tick (after the mission step, before the MPC) and passes :meth:`ComputeFaults.solver_fails` to
the MPC as ``force_failure``.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field


class InjectedFaultError(RuntimeError):
    """The exception an injected stage failure raises."""


@dataclass(frozen=True)
class FaultWindow:
    """Active from ``delay_s`` after the first tick in ``phase`` for ``duration_s`` [s]."""

    phase: str
    delay_s: float = 0.0
    duration_s: float = 0.5


@dataclass
class ComputeFaults:
    """Injected solver failures, stage exceptions and CPU hogs (``hog_ms`` of busy CPU in
    each tick of the window)."""

    solver_fail: FaultWindow | None = None
    raise_in_stage: FaultWindow | None = None
    hog: FaultWindow | None = None
    hog_ms: float = 15.0
    entered: dict[str, float] = field(default_factory=dict)
    """Loop time [s] each phase was first seen."""
    counts: dict[str, int] = field(default_factory=dict)
    """How many ticks each fault acted in."""

    def _active(self, w: FaultWindow | None, now: float) -> bool:
        if w is None or w.phase not in self.entered:
            return False
        start = self.entered[w.phase] + w.delay_s
        return start <= now < start + w.duration_s

    def _count(self, kind: str) -> None:
        self.counts[kind] = self.counts.get(kind, 0) + 1

    def before_control(self, now: float, phase: str) -> None:
        """Track the phase; burn CPU or raise when those windows are active."""
        self.entered.setdefault(phase, now)
        if self._active(self.hog, now):
            self._count("hog")
            end = time.perf_counter() + self.hog_ms / 1e3
            while time.perf_counter() < end:
                pass
        if self._active(self.raise_in_stage, now):
            self._count("raise_in_stage")
            raise InjectedFaultError("injected exception inside a stage")

    def solver_fails(self, now: float) -> bool:
        """Whether this tick's MPC solve is to fail."""
        if self._active(self.solver_fail, now):
            self._count("solver_fail")
            return True
        return False
