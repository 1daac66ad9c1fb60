"""The stateful wrapper around the safety rules: durations, battery filter, latching, events."""

from __future__ import annotations

import math
from dataclasses import dataclass

from flightctl.safety.config import SafetyConfig
from flightctl.safety.rules import Finding, SafetyAction, SafetyInputs, findings, most_severe


@dataclass(frozen=True)
class SafetyEvent:
    """A change of the monitor's reason set at ``t_s`` [s].

    ``reason`` is the code that appeared, or ``<code>_cleared`` for one that went away;
    ``action`` is the monitor's resulting action after that update.
    """

    t_s: float
    action: SafetyAction
    reason: str


class SafetyMonitor:
    """Feeds :func:`~flightctl.safety.rules.findings` one sample per loop step.

    It tracks how long the telemetry has been non-finite, low-pass filters the battery voltage
    (time constant ``battery_filter_s``) and latches: a reason asking for LAND_IN_PLACE or more
    stays in the set for good, so the action never relaxes below it; HOLD reasons drop out when
    their cause clears. Events are emitted only when the set of reasons changes.
    """

    def __init__(self, config: SafetyConfig | None = None) -> None:
        self.config = config if config is not None else SafetyConfig()
        self._latched: dict[str, SafetyAction] = {}
        self._reasons: tuple[str, ...] = ()
        self._action = SafetyAction.NONE
        self._nonfinite_since_s: float | None = None
        self._battery_v: float | None = None
        self._last_t_s: float | None = None

    @property
    def action(self) -> SafetyAction:
        """The action of the latest update."""
        return self._action

    @property
    def reasons(self) -> tuple[str, ...]:
        """The reason codes of the latest update, most severe first (latched ones included)."""
        return self._reasons

    @property
    def latched(self) -> frozenset[str]:
        """The reason codes that latched (LAND_IN_PLACE or more severe)."""
        return frozenset(self._latched)

    @property
    def battery_v(self) -> float | None:
        """The filtered battery voltage [V] (None before the first finite sample)."""
        return self._battery_v

    def update(self, inputs: SafetyInputs) -> tuple[SafetyAction, list[SafetyEvent]]:
        """Evaluate one sample; return the action and the events of this update."""
        t = inputs.t_s
        if inputs.telemetry_finite:
            self._nonfinite_since_s = None
        elif self._nonfinite_since_s is None:
            self._nonfinite_since_s = t
        nonfinite_s = 0.0 if self._nonfinite_since_s is None else t - self._nonfinite_since_s
        battery = self._filter_battery(inputs.battery_v, t)
        current = findings(inputs, self.config, nonfinite_s=nonfinite_s, battery_v=battery)
        for f in current:
            if f.action.value >= SafetyAction.LAND_IN_PLACE.value:
                self._latched.setdefault(f.reason, f.action)
        seen = {f.reason for f in current}
        merged = list(current) + [Finding(r, a) for r, a in self._latched.items() if r not in seen]
        merged.sort(key=lambda f: -f.action.value)
        action = most_severe(f.action for f in merged)
        reasons = tuple(f.reason for f in merged)
        events = [SafetyEvent(t, action, r) for r in reasons if r not in self._reasons]
        events += [SafetyEvent(t, action, f"{r}_cleared") for r in self._reasons
                   if r not in reasons]
        self._action, self._reasons, self._last_t_s = action, reasons, t
        return action, events

    def _filter_battery(self, battery_v: float, t_s: float) -> float:
        """First-order low-pass of the battery voltage [V]; non-finite samples are skipped."""
        if not math.isfinite(battery_v):
            return self._battery_v if self._battery_v is not None else battery_v
        if self._battery_v is None or self._last_t_s is None:
            self._battery_v = battery_v
        else:
            dt = max(0.0, t_s - self._last_t_s)
            tau = self.config.battery_filter_s
            alpha = 1.0 if tau == 0.0 else dt / (tau + dt)
            self._battery_v += alpha * (battery_v - self._battery_v)
        return self._battery_v
