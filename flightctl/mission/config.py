"""Frozen configuration of the landing mission (heights, gates, rates and timeouts, SI units)."""

from __future__ import annotations

import math
from dataclasses import dataclass, fields, replace

from flightctl.errors import ConfigError

# Fields that may be zero (a zero duration means "at once"); every other number must be > 0.
_MAY_BE_ZERO = frozenset({"gate_hold_s", "touchdown_idle_s", "land_in_place_min_s",
                          "takeoff_hold_s"})


@dataclass(frozen=True)
class MissionConfig:
    """Thresholds of the landing state machine.

    Heights are above the deck surface (or the floor, where so named), distances and speeds are
    horizontal in world ENU unless stated, times are in seconds.
    """

    hover_height_m: float = 0.4
    """APPROACH (and ABORT, TAKEOFF) height above the deck surface [m]."""
    takeoff_tolerance_m: float = 0.05
    """|z - target z| below which TAKEOFF and ABORT count as at the hover height [m]."""
    takeoff_speed_tolerance_mps: float = 0.2
    """Vehicle speed (3-D norm) below which TAKEOFF counts as settled [m/s]."""
    takeoff_hold_s: float = 0.0
    """TAKEOFF lasts at least this long: a hover at the take-off point before the chase (a
    first flight of a new vehicle, the thrust-scale estimate settling) [s]."""
    gate_horizontal_m: float = 0.03
    """DESCEND entry gate: horizontal distance vehicle to deck centre [m]."""
    gate_rel_speed_mps: float = 0.15
    """DESCEND entry gate: horizontal speed of the vehicle relative to the deck [m/s]."""
    gate_position_std_m: float = 0.03
    """DESCEND entry gate: estimator 1-sigma position uncertainty [m]."""
    gate_hold_s: float = 0.2
    """The three gates must hold continuously this long before DESCEND [s]."""
    abort_horizontal_m: float = 0.06
    """In DESCEND below the wait height, a horizontal distance to the deck centre above this
    aborts [m]."""
    abort_horizontal_high_m: float = 0.12
    """The same abort gate above the wait height [m]."""
    abort_rel_speed_mps: float = 0.4
    """In DESCEND below the wait height, a horizontal relative speed above this aborts [m/s]."""
    abort_rel_speed_high_mps: float = 0.8
    """The same relative-speed abort gate above the wait height [m/s]."""
    descend_speed_mps: float = 0.5
    """Rate at which the reference height above the deck decreases in DESCEND [m/s]."""
    final_descend_speed_mps: float = 0.25
    """Descent rate below the wait height [m/s] (the touchdown's vertical speed)."""
    turn_descent_min_climb_mps2: float = 0.25
    """A vehicle with less climb than this left within the torque margin
    (MissionInputs.climb_mps2) descends only over a deck it can follow: one whose observed and
    predicted accelerations stay within its thrust (MissionInputs.follow_acc_mps2). Tilted
    past its thrust in a turn it sinks, and without climb it cannot stop before the deck
    [m/s^2]."""
    touchdown_height_m: float = 0.015
    """Vehicle height above the deck surface below which TOUCHDOWN starts [m]."""
    touchdown_max_deck_acc_mps2: float = 2.5
    """TOUCHDOWN only starts while the deck's predicted horizontal acceleration over the
    touchdown window stays below this (a drone tilted to follow a hard turn cannot land
    level); otherwise the descent waits at ``wait_height_m`` [m/s^2]."""
    final_gate_horizontal_m: float = 0.045
    """Below the wait height only within this horizontal distance of the deck centre [m]."""
    final_gate_across_m: float = 0.03
    """...and within this distance of the centre across the deck's direction of travel (its
    long axis; a deck slower than 0.1 m/s has none: then radially). The deck is 10 cm wide:
    a 4.5 cm radial gate let 9 in 100 RTK-beacon line landings touch down 4-9 cm across,
    on or over its edge [m]."""
    wait_height_m: float = 0.08
    """Height above the deck where DESCEND waits for a calm deck [m]."""
    contact_height_m: float = 0.05
    """In the final descent (reference below wait_height_m and below the vehicle), a vehicle
    within this height of the deck estimate that has stopped moving vertically relative to
    the deck rests on it, though higher than touchdown_height_m above the estimate (a low deck
    estimate: a biased GNSS height, 4 cm of RTK noise at 10 Hz) [m]."""
    contact_speed_mps: float = 0.1
    """...'not moving vertically': |vz - vz_deck| below this (the final descent sinks at
    final_descend_speed_mps; resting, the latency-compensated estimate reads 5-8 cm/s of sink
    from the reduced thrust it propagates) [m/s]."""
    contact_hold_s: float = 0.1
    """...for this long, then TOUCHDOWN: flying on against a deck it already stands on makes
    it skid and bounce [s]."""
    touchdown_idle_s: float = 0.3
    """Motors at idle this long in TOUCHDOWN, then stop and LANDED [s]."""
    max_aborts: int = 4
    """Aborts tolerated; the abort that makes the count exceed this lands in place."""
    land_in_place_speed_mps: float = 0.3
    """Rate at which the reference height above the floor decreases in LAND_IN_PLACE [m/s]."""
    ground_height_m: float = 0.03
    """Height above the floor counted as down in LAND_IN_PLACE [m]."""
    ground_speed_mps: float = 0.1
    """...and the vertical speed below which the floor has stopped the vehicle [m/s]: a
    latency-compensated estimate still sinking at the land-in-place rate is a prediction of
    the floor, not contact (cutting the motors there dropped the SITL drone 4-7 cm)."""
    land_in_place_min_s: float = 0.5
    """LAND_IN_PLACE lasts at least this long before it may count as LANDED [s]."""
    preflight_timeout_s: float = 10.0
    """Preflight not ok for this long after start: STOPPED [s]."""
    takeoff_timeout_s: float = 8.0
    """TAKEOFF not settled at the hover height for this long: LAND_IN_PLACE [s]. A vehicle
    that cannot reach or hold the height (heavier than its vehicle file, a weak battery, a
    thrust map that is off) lands where it is instead of hovering on."""

    def __post_init__(self) -> None:
        for f in fields(self):
            value = getattr(self, f.name)
            if f.name == "max_aborts":
                if isinstance(value, bool) or not isinstance(value, int) or value < 0:
                    raise ConfigError(
                        f"MissionConfig.max_aborts must be an integer >= 0, got {value!r}")
                continue
            if isinstance(value, bool) or not isinstance(value, int | float) \
                    or not math.isfinite(value):
                raise ConfigError(f"MissionConfig.{f.name} must be a finite number, got {value!r}")
            if value < 0 or (value == 0 and f.name not in _MAY_BE_ZERO):
                bound = ">= 0" if f.name in _MAY_BE_ZERO else "> 0"
                raise ConfigError(f"MissionConfig.{f.name} must be {bound}, got {value!r}")
        _order(self, "touchdown_height_m", "hover_height_m")
        _order(self, "takeoff_hold_s", "takeoff_timeout_s")
        _order(self, "touchdown_height_m", "contact_height_m")
        # A drone waiting at the wait height is still: contact must be looked for below it.
        _order(self, "contact_height_m", "wait_height_m")
        _order(self, "contact_speed_mps", "final_descend_speed_mps")
        _order(self, "gate_horizontal_m", "abort_horizontal_m")
        _order(self, "gate_rel_speed_mps", "abort_rel_speed_mps")

    def with_(self, **changes: object) -> MissionConfig:
        """A copy with the named fields changed (validated again)."""
        return replace(self, **changes)  # type: ignore[arg-type]


def _order(config: MissionConfig, lower: str, upper: str) -> None:
    """Raise ConfigError naming both fields unless ``lower`` < ``upper``."""
    lo, hi = getattr(config, lower), getattr(config, upper)
    if not lo < hi:
        raise ConfigError(f"MissionConfig.{lower} ({lo!r}) must be below "
                          f"MissionConfig.{upper} ({hi!r})")
