"""The firmware supervisor (supervisor.c, supervisor_state_machine.c) as a pure transition
function evaluated at 25 Hz, plus its ``supervisor.info`` bitfield.

Watchdog (measured from the last setpoint): 500 ms without one while Flying -> WarningLevelOut
(level attitude, keep thrust); 2 s -> ExceptFreeFall -> Locked (motors off, reboot required).
Flying is left for Landed after 2 s with every motor at idle (0 on the CF2).
"""

from __future__ import annotations

import enum
from dataclasses import dataclass

WDT_STABILIZE_MS = 500
WDT_SHUTDOWN_MS = 2000
IS_FLYING_HYSTERESIS_MS = 2000
READY_TIMEOUT_MS = 30_000
LANDED_TIMEOUT_MS = 3_000
TUMBLE_LOW_G, TUMBLE_LOW_MS = 0.5, 1000
TUMBLE_INVERTED_G, TUMBLE_INVERTED_MS = -0.2, 100
FREE_FALL_G = 0.1
RATE_HZ = 25


class State(enum.IntEnum):
    NOT_INITIALIZED = 0
    PRE_FLIGHT_CHECKS_NOT_PASSED = 1
    PRE_FLIGHT_CHECKS_PASSED = 2
    ARMING = 3
    READY_TO_FLY = 4
    FLYING = 5
    LANDED = 6
    RESET = 7
    WARNING_LEVEL_OUT = 8
    EXCEPT_FREE_FALL = 9
    LOCKED = 10
    CRASHED = 11


MOTORS_ALLOWED = frozenset({State.ARMING, State.READY_TO_FLY, State.FLYING,
                            State.WARNING_LEVEL_OUT, State.LANDED})
ARMED = MOTORS_ALLOWED
FLYING_STATES = frozenset({State.FLYING, State.WARNING_LEVEL_OUT})


@dataclass(frozen=True)
class Inputs:
    now_ms: int
    setpoint_age_ms: int
    is_flying: bool          # any motor above idle within the hysteresis window
    tumbled: bool
    emergency_stop: bool     # latched e-stop request (port 9, port 6 legacy, watchdog)
    recover_requested: bool


@dataclass(frozen=True)
class Status:
    state: State
    since_ms: int


def step(status: Status, i: Inputs) -> Status:
    """One supervisor tick: the first matching rule for the current state wins."""
    s, age = status.state, i.now_ms - status.since_ms

    def go(target: State) -> Status:
        return status if target == s else Status(target, i.now_ms)

    if s == State.LOCKED:
        return status
    if i.emergency_stop:
        return go(State.LOCKED)
    if s == State.NOT_INITIALIZED:
        return go(State.PRE_FLIGHT_CHECKS_NOT_PASSED)
    if s == State.PRE_FLIGHT_CHECKS_NOT_PASSED:
        return go(State.PRE_FLIGHT_CHECKS_PASSED) if not i.tumbled else status
    if s == State.PRE_FLIGHT_CHECKS_PASSED:
        return go(State.PRE_FLIGHT_CHECKS_NOT_PASSED) if i.tumbled else go(State.ARMING)
    if s == State.ARMING:
        return go(State.READY_TO_FLY)
    if s == State.READY_TO_FLY:
        if i.tumbled:
            return go(State.PRE_FLIGHT_CHECKS_NOT_PASSED)
        if i.is_flying:
            return go(State.FLYING)
        return go(State.PRE_FLIGHT_CHECKS_NOT_PASSED) if age > READY_TIMEOUT_MS else status
    if s in FLYING_STATES:
        if i.tumbled:
            return go(State.CRASHED)
        if i.setpoint_age_ms > WDT_SHUTDOWN_MS:
            return go(State.EXCEPT_FREE_FALL)
        if not i.is_flying:
            return go(State.LANDED)
        if i.setpoint_age_ms > WDT_STABILIZE_MS:
            return go(State.WARNING_LEVEL_OUT)
        return go(State.FLYING)
    if s == State.LANDED:
        if i.is_flying:
            return go(State.FLYING)
        return go(State.RESET) if age > LANDED_TIMEOUT_MS else status
    if s == State.RESET:
        return go(State.PRE_FLIGHT_CHECKS_NOT_PASSED)
    if s == State.EXCEPT_FREE_FALL:
        return go(State.LOCKED)
    if s == State.CRASHED:
        if i.recover_requested and not i.tumbled:
            return go(State.PRE_FLIGHT_CHECKS_NOT_PASSED)
        return status
    raise AssertionError(f"unhandled supervisor state {s}")  # pragma: no cover


def info_bits(state: State, tumbled: bool) -> int:
    """The ``supervisor.info`` u16: bit0 canBeArmed, 1 isArmed, 2 autoArm, 3 canFly,
    4 isFlying, 5 tumbled, 6 locked, 7 crashed (HL and deck bits stay 0)."""
    can_be_armed = state in (State.PRE_FLIGHT_CHECKS_PASSED, *ARMED)
    bits = (
        (can_be_armed << 0)
        | ((state in ARMED) << 1)
        | (1 << 2)
        | ((state in (State.READY_TO_FLY, *FLYING_STATES, State.LANDED)) << 3)
        | ((state in FLYING_STATES) << 4)
        | (tumbled << 5)
        | ((state == State.LOCKED) << 6)
        | ((state == State.CRASHED) << 7)
    )
    return int(bits)


class TumbleDetector:
    """supervisor.c tumble check on the body z specific force [g]: below 0.5 g for 1 s or below
    -0.2 g for 0.1 s; free fall (all axes below 0.1 g) resets the timers."""

    def __init__(self) -> None:
        self.low_since: int | None = None
        self.inverted_since: int | None = None

    def update(self, now_ms: int, acc_g: tuple[float, float, float]) -> bool:
        ax, ay, az = acc_g
        if abs(ax) < FREE_FALL_G and abs(ay) < FREE_FALL_G and abs(az) < FREE_FALL_G:
            self.low_since = self.inverted_since = None
            return False
        self.low_since = (self.low_since if self.low_since is not None else now_ms) \
            if az < TUMBLE_LOW_G else None
        self.inverted_since = (self.inverted_since if self.inverted_since is not None
                               else now_ms) if az < TUMBLE_INVERTED_G else None
        return bool((self.low_since is not None and now_ms - self.low_since > TUMBLE_LOW_MS)
                    or (self.inverted_since is not None
                        and now_ms - self.inverted_since > TUMBLE_INVERTED_MS))
