"""The simulated firmware against golden traces of the real firmware's own code.

The traces in ``tests/data/firmware/`` were recorded by ``tools/firmware_traces.py`` from
crazyflie-firmware (tag and command in each file's ``provenance``). Each test replays the
recorded inputs through the imitation in ``sim/crazyflie/`` and fails on drift: motor outputs
within 1 % of full scale RMS and 3 % at any step, supervisor transitions equal for every state
and condition combination, the thrust map and the IMU filters exact to float32 rounding.
"""

from __future__ import annotations

import gzip
import json
from functools import cache
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from sim.crazyflie import supervisor as sup
from sim.crazyflie import thrust
from sim.crazyflie.controller import PidController, cap_motors, legacy_mixer
from sim.crazyflie.fwtypes import AxisMode, FwModes, FwSetpoint, FwState
from sim.crazyflie.imu import ACC_CUTOFF_HZ, GYRO_CUTOFF_HZ, Lpf2p
from sim.crazyflie.params import ParamService
from sim.crazyflie.tables import default_params

TRACES = Path(__file__).resolve().parents[1] / "data" / "firmware"
FULL_SCALE = 65535.0


@cache
def trace(name: str) -> dict[str, Any]:
    with gzip.open(TRACES / f"{name}.json.gz", "rt") as f:
        data: dict[str, Any] = json.load(f)
    return data


@pytest.mark.parametrize("name", ["controller_pid", "thrust_model", "imu_filter", "supervisor"])
def test_every_trace_names_its_firmware_tag_and_command(name: str) -> None:
    p = trace(name)["provenance"]
    assert p["firmware"] == "bitcraze/crazyflie-firmware"
    assert p["tag"] and len(p["commit"]) == 40
    assert p["command"].startswith("python tools/firmware_traces.py --firmware")
    assert p["config"] == "cf2_defconfig"


def replay_controller(columns: dict[str, list[Any]], pos: list[float], vel: list[float]
                      ) -> tuple[np.ndarray, np.ndarray]:
    """The imitation over the recorded inputs: (uncapped, pwm) per step."""
    params = ParamService(default_params())
    ctl = PidController(params.value)
    uncapped, pwm = [], []
    for i, tick in enumerate(columns["tick"]):
        modes = FwModes(*(AxisMode(m) for m in columns["modes"][i]))
        a, r = columns["sp_attitude"][i], columns["sp_rate"][i]
        sp = FwSetpoint(modes, a[0], a[1], a[2], r[0], r[1], r[2], columns["sp_thrust"][i])
        att, gyro = columns["attitude"][i], columns["gyro"][i]
        st = FwState(att[0], att[1], att[2], tuple(pos), tuple(vel),  # type: ignore[arg-type]
                     tuple(gyro))  # type: ignore[arg-type]
        c = ctl.step(sp, st, tick)
        m = legacy_mixer(c)
        uncapped.append(m)
        pwm.append(cap_motors(m))
    return np.array(uncapped, float), np.array(pwm, float)


def test_pid_controller_and_mixer_follow_the_firmware_step_by_step() -> None:
    t = trace("controller_pid")
    cols = t["columns"]
    _, pwm = replay_controller(cols, t["state_pos"], t["state_vel"])
    real = np.array(cols["pwm"], float)
    err = (pwm - real) / FULL_SCALE
    for seg in t["segments"]:
        sl = slice(seg["start"], seg["start"] + seg["steps"])
        e = err[sl]
        rms, worst = float(np.sqrt(np.mean(e ** 2))), float(np.max(np.abs(e)))
        assert rms <= 0.01 and worst <= 0.03, \
            f"{seg['name']}: motor drift rms {rms:.2%} max {worst:.2%} of full scale"
    assert float(np.sqrt(np.mean(err ** 2))) <= 0.01


def test_the_trace_exercises_saturation_resets_and_thrust_cuts() -> None:
    """A trace that never saturates or cuts the thrust could not catch those paths."""
    t = trace("controller_pid")
    pwm = np.array(t["columns"]["pwm"])
    control = np.array(t["columns"]["control"])
    uncapped = np.array(t["columns"]["uncapped"])
    assert (uncapped.max(axis=1) > 65535).any(), "no step capped at full scale"
    assert (uncapped.min(axis=1) < 0).any(), "no step floored at 0"
    assert (np.abs(control[:, 1:]) == 32767).any(), "no rate-loop output saturated"
    assert ((control[:, 0] == 0) & (np.arange(len(pwm)) > 200)).any(), "no thrust cut"
    names = {s["name"] for s in t["segments"]}
    assert {"roll-rate-mode-150", "back-to-angle", "level-out", "mode-flip-every-10ms"} <= names


def test_a_drifted_imitation_fails_the_replay() -> None:
    """The check can fail: derivative on the error instead of the measurement (the old
    imitation) drifts past the tolerance on the recorded steps."""
    t = trace("controller_pid")
    cols = t["columns"]
    from sim.crazyflie import controller as c

    original = c.Pid.update

    def on_error(self: c.Pid, measured: float, wrap: bool = False) -> float:
        prev_error = self.desired - self.prev_measured
        out = original(self, measured, wrap)
        error = self.desired - measured
        kick = self.kd * ((error - prev_error) / self.dt + (measured - self.prev_measured)
                          / self.dt)
        return out + kick

    c.Pid.update = on_error  # type: ignore[method-assign]
    try:
        _, pwm = replay_controller(cols, t["state_pos"], t["state_vel"])
    finally:
        c.Pid.update = original  # type: ignore[method-assign]
    err = (pwm - np.array(cols["pwm"], float)) / FULL_SCALE
    assert float(np.max(np.abs(err))) > 0.03


def test_thrust_map_is_the_firmwares_battery_compensation() -> None:
    t = trace("thrust_model")
    k = t["constants"]
    assert k["battery_compensated"] is True
    assert np.allclose(k["vmotor2thrust"], [thrust.C0, thrust.C1, thrust.C2, thrust.C3],
                       rtol=1e-6)
    assert k["thrust_max_n"] == pytest.approx(thrust.F_MAX_N, rel=1e-6)
    assert k["thrust_min_n"] == pytest.approx(thrust.F_MIN_N, rel=1e-6)
    ours = np.array([[thrust.compensate(c, v) for c in t["commands"]] for v in t["voltages_v"]])
    real = np.array(t["ratio"])
    # float32 inside the firmware: one count of 65535 either way.
    assert np.max(np.abs(ours - real)) <= 1.0
    assert np.array_equal(ours == 0, real == 0)


def test_compensated_thrust_is_linear_in_the_command_at_any_charge() -> None:
    for v in (3.3, 3.7, 4.2):
        for c in (8000, 20000, 37500, 65535):
            duty = thrust.compensate(c, v) / 65535
            if duty <= 1.0:
                assert thrust.rotor_thrust_n(duty, v) == pytest.approx(c / 65535 * 0.12,
                                                                       rel=1e-9)
    assert thrust.compensate(6000, 4.2) == 0.0     # below THRUST_MIN: the motor is off


@pytest.mark.parametrize("channel,cutoff", [("gyro_80hz", GYRO_CUTOFF_HZ),
                                            ("acc_30hz", ACC_CUTOFF_HZ)])
def test_imu_filters_are_the_firmwares_two_pole_low_pass(channel: str, cutoff: float) -> None:
    t = trace("imu_filter")
    f = Lpf2p(t["rate_hz"], cutoff)
    ours = np.array([f.apply(x) for x in t["input"]])
    real = np.array(t[channel])
    assert np.max(np.abs(ours - real)) <= 1e-3 * np.max(np.abs(real))


def test_supervisor_transitions_equal_the_firmwares_for_every_condition() -> None:
    t = trace("supervisor")
    assert len(t["states"]) == len(sup.State)
    assert len(t["conditions"]) == sup.N_CONDITIONS
    mismatches = []
    for state in sup.State:
        row = t["next_state_hex"][state]
        for bits in range(1 << sup.N_CONDITIONS):
            ours = sup.next_state(state, bits)
            if ours != int(row[bits], 16):
                mismatches.append((state.name, bits, ours.name, t["states"][int(row[bits], 16)]))
    assert not mismatches, f"{len(mismatches)} transitions differ, e.g. {mismatches[:3]}"


def test_a_tumble_during_level_out_ends_locked() -> None:
    s = sup.Supervisor()
    now = 0
    for _ in range(10):      # boot to ReadyToFly
        now += 40
        s.update(sup.Inputs(now, 0, False, False, False))
    assert s.state == sup.State.READY_TO_FLY
    now += 40
    s.update(sup.Inputs(now, 0, True, False, False))
    assert s.state == sup.State.FLYING
    now += 40
    s.update(sup.Inputs(now, 600, True, False, False))
    assert s.state == sup.State.WARNING_LEVEL_OUT
    states = []
    for _ in range(3):
        now += 40
        states.append(s.update(sup.Inputs(now, 700, True, True, False)))
    assert states == [sup.State.EXCEPT_FREE_FALL, sup.State.LOCKED, sup.State.LOCKED]
