"""The SITL's high-level commander: the firmware's 7th-degree segments, the packets cflib's
HighLevelCommander sends (CRTP port 8), STOP and the end of a landing."""

from __future__ import annotations

import struct

import numpy as np
import pytest

from sim.crazyflie.commander import STOP, Mode
from sim.crazyflie.hl_commander import (
    GO_TO_2,
    LAND_2,
    SET_GROUP_MASK,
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
