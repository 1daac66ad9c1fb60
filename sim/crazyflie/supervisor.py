"""The firmware supervisor (supervisor.c, supervisor_state_machine.c), evaluated at 25 Hz.

Each tick the supervisor gathers condition bits (armed, flying, tumbled, commander watchdog
warning at 500 ms / timeout at 2 s since the last setpoint, emergency stop, crashed, preflight
timeout 30 s in ReadyToFly, landing timeout 3 s after entering Landed, and the always-valid
motor check of a brushed Crazyflie), then takes the first transition of its state whose
triggers hold and whose blockers do not:

    triggers "all": every trigger bit set and no negated-trigger bit set
    triggers "any": some trigger bit set, or some negated-trigger bit clear

The table is :data:`TRANSITIONS`; ``tests/unit/test_firmware_conformance.py`` checks it against
the firmware's own for every state and every combination of bits. A Crazyflie 2.x auto-arms:
entering PreFlChecksPassed arms it, leaving the armed states disarms it.
"""

from __future__ import annotations

import enum
from dataclasses import dataclass

WDT_STABILIZE_MS = 500
WDT_SHUTDOWN_MS = 2000
IS_FLYING_HYSTERESIS_MS = 2000
PREFLIGHT_TIMEOUT_MS = 30_000
LANDING_TIMEOUT_MS = 3_000
TUMBLE_TILT_G, TUMBLE_TILT_MS = 0.5, 1000
TUMBLE_UPSIDE_DOWN_G, TUMBLE_UPSIDE_DOWN_MS = -0.2, 100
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


class Cond(enum.IntFlag):
    NONE = 0
    ARMED = 1 << 0
    IS_FLYING = 1 << 1
    IS_TUMBLED = 1 << 2
    WDT_WARNING = 1 << 3
    WDT_TIMEOUT = 1 << 4
    EMERGENCY_STOP = 1 << 5
    CRASHED = 1 << 6
    PREFLIGHT_TIMEOUT = 1 << 7
    LANDING_TIMEOUT = 1 << 8
    DECK_FAULT = 1 << 9
    RPM_AT_ARMING_VALID = 1 << 10
    SPINUP_TIMEOUT = 1 << 11
    MOTORS_NOT_RESPONDING = 1 << 12


N_CONDITIONS = 13
MOTORS_ALLOWED = frozenset({State.ARMING, State.READY_TO_FLY, State.FLYING,
                            State.WARNING_LEVEL_OUT, State.LANDED})
CAN_FLY = frozenset({State.READY_TO_FLY, State.FLYING, State.WARNING_LEVEL_OUT, State.LANDED})
ARMED = MOTORS_ALLOWED
FLYING_STATES = frozenset({State.FLYING, State.WARNING_LEVEL_OUT})


@dataclass(frozen=True)
class Rule:
    """One transition: to ``target`` when the trigger test holds and the blocker test does
    not. ``mode`` is "all", "any", "always" or "never" for the triggers, ``block`` the same
    for the blockers."""

    target: State
    mode: str = "always"
    on: Cond = Cond.NONE
    off: Cond = Cond.NONE
    block: str = "never"
    block_on: Cond = Cond.NONE
    block_off: Cond = Cond.NONE


def _holds(mode: str, bits: int, on: Cond, off: Cond) -> bool:
    if mode == "all":
        return (bits & on) == on and not bits & off
    if mode == "any":
        return bool(bits & on) or (bits & off) != off
    return mode == "always"


C = Cond
S = State
ESTOP = Rule(S.EXCEPT_FREE_FALL, "any", C.EMERGENCY_STOP)
TRANSITIONS: dict[State, tuple[Rule, ...]] = {
    S.NOT_INITIALIZED: (Rule(S.PRE_FLIGHT_CHECKS_NOT_PASSED),),
    S.PRE_FLIGHT_CHECKS_NOT_PASSED: (
        ESTOP,
        Rule(S.PRE_FLIGHT_CHECKS_PASSED, block="any", block_on=C.IS_TUMBLED | C.DECK_FAULT)),
    S.PRE_FLIGHT_CHECKS_PASSED: (
        ESTOP,
        Rule(S.PRE_FLIGHT_CHECKS_NOT_PASSED, "any", C.IS_TUMBLED | C.DECK_FAULT),
        Rule(S.ARMING, "all", C.ARMED, block="any", block_on=C.IS_TUMBLED)),
    S.ARMING: (
        ESTOP,
        Rule(S.PRE_FLIGHT_CHECKS_NOT_PASSED, "any", C.IS_TUMBLED | C.SPINUP_TIMEOUT, C.ARMED),
        Rule(S.READY_TO_FLY, "all", C.RPM_AT_ARMING_VALID)),
    S.READY_TO_FLY: (
        Rule(S.EXCEPT_FREE_FALL, "any", C.EMERGENCY_STOP | C.MOTORS_NOT_RESPONDING),
        Rule(S.PRE_FLIGHT_CHECKS_NOT_PASSED, "any",
             C.IS_TUMBLED | C.PREFLIGHT_TIMEOUT | C.DECK_FAULT, C.ARMED),
        Rule(S.FLYING, "all", C.IS_FLYING)),
    S.FLYING: (
        Rule(S.EXCEPT_FREE_FALL, "any", C.WDT_TIMEOUT | C.EMERGENCY_STOP | C.DECK_FAULT
             | C.MOTORS_NOT_RESPONDING),
        Rule(S.CRASHED, "any", C.IS_TUMBLED),
        Rule(S.RESET, "all", C.NONE, C.ARMED),
        Rule(S.WARNING_LEVEL_OUT, "all", C.WDT_WARNING),
        Rule(S.LANDED, "all", C.NONE, C.IS_FLYING)),
    S.LANDED: (
        Rule(S.RESET, "any", C.LANDING_TIMEOUT, C.ARMED),
        Rule(S.EXCEPT_FREE_FALL, "all", C.MOTORS_NOT_RESPONDING),
        Rule(S.FLYING, "all", C.IS_FLYING)),
    S.RESET: (Rule(S.PRE_FLIGHT_CHECKS_NOT_PASSED),),
    S.WARNING_LEVEL_OUT: (
        Rule(S.EXCEPT_FREE_FALL, "any", C.WDT_TIMEOUT | C.IS_TUMBLED | C.EMERGENCY_STOP
             | C.DECK_FAULT),
        Rule(S.EXCEPT_FREE_FALL, "all", C.MOTORS_NOT_RESPONDING),
        Rule(S.FLYING, "all", C.NONE, C.WDT_WARNING | C.WDT_TIMEOUT)),
    S.EXCEPT_FREE_FALL: (Rule(S.LOCKED),),
    S.LOCKED: (Rule(S.LOCKED, "never", block="always"),),
    S.CRASHED: (
        Rule(S.PRE_FLIGHT_CHECKS_NOT_PASSED, "all", C.NONE, C.CRASHED | C.IS_TUMBLED),
        Rule(S.LOCKED, "all", C.EMERGENCY_STOP)),
}


def next_state(state: State, bits: int) -> State:
    """supervisorStateUpdate: the first rule of ``state`` that fires, else ``state``."""
    for rule in TRANSITIONS[state]:
        if _holds(rule.mode, bits, rule.on, rule.off) \
                and not _holds(rule.block, bits, rule.block_on, rule.block_off):
            return rule.target
    return state


class TumbleDetector:
    """supervisor.c's tumble check on the accelerometer [g]: z below 0.5 g for more than 1 s,
    or below -0.2 g (upside down) more than 0.1 s after the tilt began; free fall (all axes
    below 0.1 g) restarts the clock."""

    def __init__(self) -> None:
        self.tilt_since: int | None = None

    def update(self, now_ms: int, acc_g: tuple[float, float, float]) -> bool:
        ax, ay, az = acc_g
        if abs(ax) < FREE_FALL_G and abs(ay) < FREE_FALL_G and abs(az) < FREE_FALL_G:
            self.tilt_since = None
        if az >= TUMBLE_TILT_G:
            self.tilt_since = None
            return False
        if self.tilt_since is None:
            self.tilt_since = now_ms
        tilted = now_ms - self.tilt_since
        return (az < TUMBLE_UPSIDE_DOWN_G and tilted > TUMBLE_UPSIDE_DOWN_MS) \
            or tilted > TUMBLE_TILT_MS


@dataclass(frozen=True)
class Inputs:
    """What the supervisor reads each tick."""

    now_ms: int
    setpoint_age_ms: int
    motors_running: bool      # any motor ratio above idle this step
    tumbled: bool             # the tumble check's verdict (when enabled)
    emergency_stop: bool      # latched request (CRTP, param stabilizer.stop, e-stop watchdog)


class Supervisor:
    """The supervisor's memory and its 25 Hz update (module docstring)."""

    def __init__(self) -> None:
        self.state = State.NOT_INITIALIZED
        self.since_ms = 0
        self.armed = False
        self.crashed = False
        self.tumbled = False
        self.conditions = 0
        self._thrust_ms: int | None = None
        self._arming_ms = 0
        self._landing_ms: int | None = None

    def motors_ran(self, now_ms: int) -> None:
        """Called every step in which a motor ran above idle (the is-flying hysteresis)."""
        self._thrust_ms = now_ms

    def is_flying(self, now_ms: int) -> bool:
        return self._thrust_ms is not None and now_ms - self._thrust_ms < \
            IS_FLYING_HYSTERESIS_MS

    def update(self, i: Inputs) -> State:
        if i.motors_running:
            self._thrust_ms = i.now_ms
        bits = Cond.RPM_AT_ARMING_VALID
        if self.armed:
            bits |= Cond.ARMED
        if self.is_flying(i.now_ms):
            bits |= Cond.IS_FLYING
        if i.tumbled:
            bits |= Cond.IS_TUMBLED
        if i.setpoint_age_ms > WDT_STABILIZE_MS:
            bits |= Cond.WDT_WARNING
        if i.setpoint_age_ms > WDT_SHUTDOWN_MS:
            bits |= Cond.WDT_TIMEOUT
        if i.emergency_stop:
            bits |= Cond.EMERGENCY_STOP
        if self.crashed:
            bits |= Cond.CRASHED
        if self.state == State.READY_TO_FLY and i.now_ms - self._arming_ms > \
                PREFLIGHT_TIMEOUT_MS:
            bits |= Cond.PREFLIGHT_TIMEOUT
        if self._landing_ms is not None and i.now_ms - self._landing_ms > LANDING_TIMEOUT_MS:
            bits |= Cond.LANDING_TIMEOUT
        self.conditions = int(bits)
        self.tumbled = i.tumbled
        new = next_state(self.state, int(bits))
        if new != self.state:
            self.state, self.since_ms = new, i.now_ms
            self._entered(new, i.now_ms)
        return self.state

    def _entered(self, new: State, now_ms: int) -> None:
        if new == State.READY_TO_FLY:
            self._arming_ms = now_ms
        if new == State.LANDED:
            self._landing_ms = now_ms
        if new == State.CRASHED:
            self.crashed = True
        if new not in ARMED:
            self.armed = False
        if new == State.PRE_FLIGHT_CHECKS_PASSED:
            self.armed = True    # auto-arm

    def request_crash_recovery(self) -> bool:
        """supervisorRequestCrashRecovery(true): clears the crash unless still tumbled."""
        if not self.crashed:
            return True
        if not self.tumbled:
            self.crashed = False
            return True
        return False

    @property
    def info_bits(self) -> int:
        """The ``supervisor.info`` u16: bit0 canBeArmed, 1 isArmed, 2 autoArm, 3 canFly,
        4 isFlying, 5 tumbled, 6 locked, 7 crashed (high-level and deck bits stay 0)."""
        s = self.state
        return int((s == State.PRE_FLIGHT_CHECKS_PASSED) << 0 | self.armed << 1 | 1 << 2
                   | (s in CAN_FLY) << 3 | (s in FLYING_STATES) << 4 | self.tumbled << 5
                   | (s == State.LOCKED) << 6 | self.crashed << 7)
