"""Frozen configuration of the safety monitor (ages, voltages, geofence, limits; SI units)."""

from __future__ import annotations

import math
from dataclasses import dataclass, fields, replace

from flightctl.errors import ConfigError

_COUNTS = frozenset({"solver_failures_hold", "solver_failures_land"})
_BOXES = frozenset({"geofence_min_m", "geofence_max_m"})
_MAY_BE_ZERO = frozenset({"battery_filter_s"})


@dataclass(frozen=True)
class SafetyConfig:
    """Thresholds of the safety rules. Ages and durations in seconds, world ENU metres."""

    telemetry_hold_s: float = 0.1
    """Telemetry older than this: HOLD [s]."""
    telemetry_land_s: float = 0.3
    """Telemetry older than this (or non-finite / frozen this long): LAND_IN_PLACE [s]."""
    platform_hold_s: float = 0.5
    """Platform feed older than this: HOLD; also the preflight limit on its age [s]."""
    platform_land_s: float = 2.0
    """Platform feed older than this: LAND_IN_PLACE [s]."""
    battery_land_v: float = 3.2
    """Filtered battery voltage below this in flight: LAND_IN_PLACE [V]."""
    battery_preflight_v: float = 3.7
    """Battery voltage the preflight check requires [V]."""
    battery_filter_s: float = 1.0
    """Time constant of the monitor's first-order battery filter (0 = unfiltered) [s]."""
    positioning_land_s: float = 0.2
    """External positions (motion capture) last sent to the Crazyflie longer ago than this:
    LAND_IN_PLACE while its estimate is still good, and preflight refuses [s]. The onboard
    filter dead-reckons on the IMU meanwhile: its uncertainty alone would take about 2 s to
    pass ``max_position_std_m``."""
    max_position_std_m: float = 0.1
    """Largest estimator 1-sigma position uncertainty [m]: preflight refuses to take off
    above it, and in flight it lands in place (``position_uncertain``)."""
    geofence_min_m: tuple[float, float, float] = (-30.0, -30.0, -0.3)
    """Lower corner of the allowed box [m], world ENU (a lab sets its room's)."""
    geofence_max_m: tuple[float, float, float] = (30.0, 30.0, 2.5)
    """Upper corner of the allowed box [m], world ENU."""
    frozen_telemetry_s: float = 0.07
    """Bit-identical telemetry for longer than this counts as stale: HOLD [s]. 70 ms catches
    a freeze within 100 ms of its onset with a sample period and a tick to spare (100 ms
    caught it at 100-120 ms)."""
    max_tilt_rad: float = 0.75
    """Final override: bound on the commanded tilt, norm of (roll, pitch) [rad]. The attitude
    MPC's own bound: the paper's ellipse at 1 m/s needs atan(8 / 9.81) = 39 deg at its ends
    (curvature 8 /m), which 0.6 rad (34 deg, 6.7 m/s^2 sideways) cut, and the drone fell
    10-12 cm behind the deck at every end (SITL ellipse at 10 ms / 2 % loss: 9 / 10 landed
    with 6 aborts; at 0.75 rad 10 / 10 with none). 43 deg needs 1.37 x hover thrust
    of the Crazyflie's 2.33."""
    solver_failures_hold: int = 3
    """This many failed MPC solves in a row: HOLD."""
    solver_failures_land: int = 20
    """This many failed MPC solves in a row: LAND_IN_PLACE."""

    def __post_init__(self) -> None:
        for f in fields(self):
            name, value = f.name, getattr(self, f.name)
            if name in _BOXES:
                if (not isinstance(value, tuple) or len(value) != 3
                        or not all(_is_finite_number(v) for v in value)):
                    raise ConfigError(f"SafetyConfig.{name} must be three finite numbers, "
                                      f"got {value!r}")
            elif name in _COUNTS:
                if isinstance(value, bool) or not isinstance(value, int) or value < 1:
                    raise ConfigError(f"SafetyConfig.{name} must be an integer >= 1, "
                                      f"got {value!r}")
            elif not _is_finite_number(value) or value < 0 or (
                    value == 0 and name not in _MAY_BE_ZERO):
                bound = ">= 0" if name in _MAY_BE_ZERO else "> 0"
                raise ConfigError(f"SafetyConfig.{name} must be a finite number {bound}, "
                                  f"got {value!r}")
        for axis in range(3):
            if not self.geofence_min_m[axis] < self.geofence_max_m[axis]:
                raise ConfigError(f"SafetyConfig.geofence_min_m[{axis}] must be below "
                                  f"SafetyConfig.geofence_max_m[{axis}]")
        if self.max_tilt_rad >= math.pi / 2:
            raise ConfigError(f"SafetyConfig.max_tilt_rad must be below pi/2, "
                              f"got {self.max_tilt_rad!r}")
        _order(self, "telemetry_hold_s", "telemetry_land_s")
        _order(self, "frozen_telemetry_s", "telemetry_land_s")
        _order(self, "platform_hold_s", "platform_land_s")
        _order(self, "battery_land_v", "battery_preflight_v")
        _order(self, "solver_failures_hold", "solver_failures_land")

    def with_(self, **changes: object) -> SafetyConfig:
        """A copy with the named fields changed (validated again)."""
        return replace(self, **changes)  # type: ignore[arg-type]


def _is_finite_number(value: object) -> bool:
    return (isinstance(value, int | float) and not isinstance(value, bool)
            and math.isfinite(value))


def _order(config: SafetyConfig, lower: str, upper: str) -> None:
    """Raise ConfigError naming both fields unless ``lower`` < ``upper``."""
    lo, hi = getattr(config, lower), getattr(config, upper)
    if not lo < hi:
        raise ConfigError(f"SafetyConfig.{lower} ({lo!r}) must be below "
                          f"SafetyConfig.{upper} ({hi!r})")
