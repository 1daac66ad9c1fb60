"""The simulated firmware's generic commander decoders against what cflib packs."""

from __future__ import annotations

import math
import struct

import pytest
from cflib.utils.encoding import compress_quaternion

from sim.crazyflie.commander import FULL_STATE, CommanderError, Mode, decode_generic


def test_a_full_state_setpoint_flies_as_a_position_with_the_quaternions_yaw():
    yaw = 0.7
    quat = (0.0, 0.0, math.sin(yaw / 2), math.cos(yaw / 2))       # x, y, z, w as cflib
    body = struct.pack("<hhhhhhhhhIhhh", 500, -250, 1000, 100, 0, -50, 0, 0, 9810,
                       compress_quaternion(quat), 0, 0, 0)
    sp = decode_generic(bytes([FULL_STATE]) + body)
    assert sp.mode == Mode.POSITION and not sp.yaw_is_rate
    assert sp.pos == (0.5, -0.25, 1.0) and sp.vel == (0.1, 0.0, -0.05)
    assert sp.yaw == pytest.approx(yaw, abs=0.01), "9-bit quaternion components"
    with pytest.raises(CommanderError, match="28"):
        decode_generic(bytes([FULL_STATE]) + body[:-2])
