"""The SITL's high-level commander: the firmware's 7th-degree segments, the packets cflib's
HighLevelCommander sends (CRTP port 8), STOP and the end of a landing."""

from __future__ import annotations

import struct

import numpy as np
import pytest

from sim.crazyflie.commander import STOP, Mode
from sim.crazyflie.hl_commander import (
    DEFINE_TRAJECTORY,
    GO_TO_2,
    LAND_2,
    SET_GROUP_MASK,
    START_TRAJECTORY,
    START_TRAJECTORY_2,
    STOP_CMD,
    TAKEOFF_2,
    HighLevelCommander,
    Segment,
    _poly7,
)


def test_a_segment_leaves_its_state_and_arrives_at_rest_with_no_jerk():
    c = _poly7(0.2, 0.5, -1.0, 1.4, 2.0)
    seg = Segment(10.0, 2.0, np.tile(c, (4, 1)), np.full(4, 0.2), np.full(4, 1.4))
    p, v, a = seg.evaluate(10.0)
    assert (p[0], v[0], a[0]) == pytest.approx((0.2, 0.5, -1.0))
    jerk0 = 6 * c[3]
    assert jerk0 == pytest.approx(0.0, abs=1e-9)
    p, v, a = seg.evaluate(12.0 - 1e-9)
    assert (p[0], v[0], a[0]) == pytest.approx((1.4, 0.0, 0.0), abs=1e-6)
    t = 2.0
    jerk_end = sum(k * (k - 1) * (k - 2) * c[k] * t ** (k - 3) for k in range(3, 8))
    assert jerk_end == pytest.approx(0.0, abs=1e-6)
    assert seg.evaluate(15.0)[0][0] == 1.4, "held at the goal after the end"


def _packet(cmd: int, fmt: str, *values: object) -> bytes:
    return bytes([cmd]) + struct.pack(fmt, *values)


def test_takeoff_go_to_land_and_stop_as_cflib_sends_them():
    hl = HighLevelCommander()
    assert not hl.active and hl.setpoint(0.0) is None, "idle: the low level flies"
    here = (-1.0, 0.5, 0.0)
    hl.handle(_packet(TAKEOFF_2, "<Bff?f", 0, 0.5, 0.0, True, 2.0), 1.0, here, 0.3)
    sp = hl.setpoint(3.5)
    assert sp is not None and sp.mode == Mode.POSITION
    assert sp.pos == pytest.approx((-1.0, 0.5, 0.5)) and sp.yaw == pytest.approx(0.3)
    hl.handle(_packet(GO_TO_2, "<BBBfffff", 0, 1, 0, 0.5, 0.0, 0.0, 0.0, 1.0), 4.0, here, 0.3)
    assert hl.setpoint(5.5).pos == pytest.approx((-0.5, 0.5, 0.5)), "relative to the plan"
    hl.handle(_packet(LAND_2, "<Bff?f", 0, 0.0, 0.0, True, 1.5), 6.0, here, 0.3)
    assert 0.0 < hl.setpoint(6.7).pos[2] < 0.5
    assert hl.setpoint(7.6) is STOP and hl.setpoint(8.0) is STOP, "landed: motors off"
    assert dict(hl.commands) == {"takeoff": 1, "go_to": 1, "land": 1}


def test_the_group_mask_selects_and_stop_cuts_the_motors():
    hl = HighLevelCommander()
    hl.handle(_packet(SET_GROUP_MASK, "<B", 0b0010), 0.0, (0.0, 0.0, 0.0), 0.0)
    hl.handle(_packet(TAKEOFF_2, "<Bff?f", 0b0100, 0.5, 0.0, True, 1.0), 0.0,
              (0.0, 0.0, 0.0), 0.0)
    assert not hl.active, "another group's take-off"
    hl.handle(_packet(TAKEOFF_2, "<Bff?f", 0b0010, 0.5, 0.0, True, 1.0), 0.0,
              (0.0, 0.0, 0.0), 0.0)
    assert hl.active
    hl.handle(_packet(STOP_CMD, "<B", 0), 0.5, (0.0, 0.0, 0.2), 0.0)
    assert hl.setpoint(0.6) is STOP
    with pytest.raises(struct.error):
        hl.handle(bytes([TAKEOFF_2, 0, 1]), 1.0, (0.0, 0.0, 0.0), 0.0)
    with pytest.raises(ValueError):
        hl.handle(_packet(GO_TO_2, "<BBBfffff", 0, 0, 0, 1.0, 0.0, 0.0, 0.0, 0.0), 1.0,
                  (0.0, 0.0, 0.0), 0.0)


def _rest_to_rest(p0: float, p1: float, duration: float) -> list[float]:
    """c_0..c_7 of p0 + (p1 - p0) (35 u^4 - 84 u^5 + 70 u^6 - 20 u^7), u = t / T."""
    shape = [0.0, 0.0, 0.0, 0.0, 35.0, -84.0, 70.0, -20.0]
    c = [(p1 - p0) * a / duration ** k for k, a in enumerate(shape)]
    c[0] += p0
    return c


def _uploaded(hl: HighLevelCommander) -> None:
    """Two pieces as cflib's Poly4D packs them: x 0 -> 1 in 2 s, then y 0 -> 0.5 in 1 s."""
    from cflib.crazyflie.mem import Poly4D

    pieces = [Poly4D(2.0, x=Poly4D.Poly(_rest_to_rest(0.0, 1.0, 2.0)),
                     z=Poly4D.Poly([0.5] + [0.0] * 7)),
              Poly4D(1.0, x=Poly4D.Poly([1.0] + [0.0] * 7),
                     y=Poly4D.Poly(_rest_to_rest(0.0, 0.5, 1.0)),
                     z=Poly4D.Poly([0.5] + [0.0] * 7),
                     yaw=Poly4D.Poly([0.2] + [0.0] * 7))]
    data = b"".join(bytes(piece.pack()) for piece in pieces)
    hl.memory[100:100 + len(data)] = data
    hl.handle(_packet(DEFINE_TRAJECTORY, "<BBBIB", 3, 1, 0, 100, 2), 0.0, (0, 0, 0), 0.0)


def test_an_uploaded_trajectory_flies_scaled_reversed_and_shifted():
    hl = HighLevelCommander()
    _uploaded(hl)
    here = (2.0, -1.0, 0.3)
    hl.handle(_packet(START_TRAJECTORY_2, "<BBBBBf", 0, 0, 0, 0, 3, 1.0), 10.0, here, 0.0)
    assert hl.setpoint(11.0).pos == pytest.approx((0.5, 0.0, 0.5)), "halfway along x"
    assert hl.setpoint(11.0).vel[0] == pytest.approx(35 / 32 * 1.0, rel=1e-6)
    assert hl.setpoint(12.5).pos == pytest.approx((1.0, 0.25, 0.5))
    end = hl.setpoint(20.0)
    assert end.pos == pytest.approx((1.0, 0.5, 0.5)) and end.vel == (0.0, 0.0, 0.0)
    assert end.yaw == pytest.approx(0.2), "held at the last point"

    hl.handle(_packet(START_TRAJECTORY_2, "<BBBBBf", 0, 0, 0, 0, 3, 2.0), 30.0, here, 0.0)
    assert hl.setpoint(32.0).pos == pytest.approx((0.5, 0.0, 0.5)), "time scale 2: half speed"
    assert hl.setpoint(32.0).vel[0] == pytest.approx(35 / 64, rel=1e-6)

    hl.handle(_packet(START_TRAJECTORY, "<BBBBf", 0, 0, 1, 3, 1.0), 40.0, here, 0.0)
    assert hl.setpoint(40.0).pos == pytest.approx((1.0, 0.5, 0.5)), "reversed: from the end"
    assert hl.setpoint(41.0).pos == pytest.approx((1.0, 0.0, 0.5))
    assert hl.setpoint(42.0).pos == pytest.approx((0.5, 0.0, 0.5))
    assert hl.setpoint(42.0).vel[0] == pytest.approx(-35 / 32, rel=1e-6)

    idle = HighLevelCommander()
    _uploaded(idle)
    idle.handle(_packet(START_TRAJECTORY_2, "<BBBBBf", 0, 1, 0, 0, 3, 1.0), 0.0, here, 0.0)
    assert idle.setpoint(0.0).pos == pytest.approx(here), "relative: starts where it is"
    assert idle.setpoint(3.0).pos == pytest.approx((3.0, -0.5, 0.3)), "shifted by its start"


def test_relative_yaw_rotates_about_z_as_the_firmware_planner_does():
    hl = HighLevelCommander()
    _uploaded(hl)
    here = (0.0, 0.0, 0.5)
    hl.handle(_packet(START_TRAJECTORY_2, "<BBBBBf", 0, 1, 1, 0, 3, 1.0), 0.0, here,
              np.pi / 2)
    sp = hl.setpoint(2.0)
    assert sp.pos == pytest.approx((0.0, 1.0, 0.5), abs=1e-6), "x of the pieces is now y"
    assert sp.vel == pytest.approx((0.0, 0.0, 0.0), abs=1e-6)
    assert sp.yaw == pytest.approx(np.pi / 2)
    assert hl.setpoint(1.0).vel == pytest.approx((0.0, 35 / 32, 0.0), abs=1e-6)


def test_undefined_and_compressed_trajectories_are_counted_not_flown():
    hl = HighLevelCommander()
    hl.handle(_packet(START_TRAJECTORY_2, "<BBBBBf", 0, 0, 0, 0, 7, 1.0), 0.0, (0, 0, 0), 0.0)
    hl.handle(_packet(DEFINE_TRAJECTORY, "<BBBIB", 4, 1, 1, 0, 2), 0.0, (0, 0, 0), 0.0)
    hl.handle(_packet(START_TRAJECTORY_2, "<BBBBBf", 0, 0, 0, 0, 4, 1.0), 0.0, (0, 0, 0), 0.0)
    hl.handle(_packet(DEFINE_TRAJECTORY, "<BBBIB", 31, 1, 0, 0, 2), 0.0, (0, 0, 0), 0.0)
    assert not hl.active
    assert dict(hl.unsupported) == {"start_undefined_trajectory": 1,
                                    "start_trajectory_compressed": 1,
                                    "define_trajectory_id_out_of_range": 1}
    hl.handle(_packet(DEFINE_TRAJECTORY, "<BBBIB", 5, 1, 0, 4090, 1), 0.0, (0, 0, 0), 0.0)
    with pytest.raises(ValueError, match="past the trajectory memory"):
        hl.handle(_packet(START_TRAJECTORY_2, "<BBBBBf", 0, 0, 0, 0, 5, 1.0), 0.0,
                  (0, 0, 0), 0.0)
