"""The flight loop's vehicle interface over a :class:`CrazyflieLink`.

Telemetry is time-stamped on the loop clock: sample time = reception time - RTT / 2 (cflib's
ping round trip), and the loop predicts a further RTT / 2 ahead for the uplink, so the state it
plans from is the state when the setpoint lands.
"""

from __future__ import annotations

import math
from collections.abc import Callable

import numpy as np

from flightctl.link.crazyflie import CrazyflieLink
from flightctl.link.telemetry import PM_LOW_POWER, StateSample
from flightctl.types import Command, CommandKind, VehicleObservation

DEFAULT_RTT_S = 0.004
MAX_SPEED_MPS = 10.0
JUMP_SLACK_M = 0.05
"""A state sample whose position moved more than MAX_SPEED_MPS x (time since the previous
sample, by the firmware's clock or the ground's) + JUMP_SLACK_M is corrupt, not flown: over
``stateEstimateZ`` a NaN estimate arrives as 0 mm (the firmware's float -> int16 conversion)
and an infinite one saturated, so a jump is how the ground sees them first. Such a sample,
and any sample while the latest health sample carries a non-finite battery voltage or
estimator variance, is reported as not finite."""


class LinkVehicleIO:
    def __init__(self, link: CrazyflieLink, to_loop_time: Callable[[float], float]) -> None:
        self.link = link
        self.to_loop_time = to_loop_time
        self.sent: dict[str, int] = {}
        self._motor_refusals = 0
        self._checked: tuple[object, bool] | None = None   # (sample, plausible)
        self._prev_state: object | None = None

    def _rtt(self) -> float:
        rtt = self.link.round_trip_s
        return rtt if math.isfinite(rtt) and rtt > 0 else DEFAULT_RTT_S

    def _plausible(self, state: StateSample) -> bool:
        """False for a sample that jumped (module constants); judged once per sample."""
        if self._checked is not None and self._checked[0] is state:
            return self._checked[1]
        prev = self._prev_state
        ok = True
        if isinstance(prev, StateSample):
            # The firmware's 24-bit ms stamp: samples delayed in a burst still moved only
            # as far as the firmware time between them allows.
            fw_dt = ((state.fw_ms - prev.fw_ms) % (1 << 24)) / 1e3
            dt = max(0.0, state.rx_s - prev.rx_s, fw_dt)
            jump = math.dist(state.pos, prev.pos)
            ok = not jump > MAX_SPEED_MPS * dt + JUMP_SLACK_M
        self._prev_state = state
        self._checked = (state, ok)
        return ok

    def observe(self) -> VehicleObservation | None:
        self.link.keep_telemetry()
        state, health = self.link.latest()
        if state is None:
            return None
        roll, pitch, yaw = state.euler
        x = np.array([*state.pos, *state.vel, roll, pitch, yaw, *state.rates], float)
        half = 0.5 * self._rtt()
        # x holds the sample's own numbers and the Euler angles of its quaternion: checked
        # as Python floats (np.isfinite(x).all() cost 30-40 us on a cold cache, every tick).
        finite = state.finite() and math.isfinite(roll + pitch + yaw) and \
            self._plausible(state)
        if health is not None:
            finite = finite and all(math.isfinite(v) for v in (health.vbat_v,
                                                                *health.position_var_m2))
        seq, sample_t = self.link.stats.state_samples, self.to_loop_time(state.rx_s) - half
        if health is None:
            return VehicleObservation(seq=seq, sample_t_s=sample_t, state=x, finite=finite,
                                      uplink_delay_s=half)
        return VehicleObservation(
            seq, sample_t, x, finite, vbat_v=health.vbat_v,
            low_power=health.pm_state == PM_LOW_POWER, flying=health.bit("flying"),
            tumbled=health.bit("tumbled"), crashed=health.bit("crashed"),
            locked=health.bit("locked"), position_std_m=health.position_std_m,
            uplink_delay_s=half)

    def send(self, cmd: Command) -> None:
        self.sent[cmd.kind.value] = self.sent.get(cmd.kind.value, 0) + 1
        if cmd.kind == CommandKind.ATTITUDE:
            self.link.send_attitude(cmd.roll_rad, cmd.pitch_rad, cmd.yaw_rate_rads, cmd.thrust_n)
        elif cmd.kind == CommandKind.EMERGENCY_STOP:
            self.link.emergency_stop()
        else:
            # STOP, and MOTORS (never over the radio: the firmware has no motor port).
            self.link.send_stop()

    @property
    def link_ok(self) -> bool:
        return not self.link.lost
