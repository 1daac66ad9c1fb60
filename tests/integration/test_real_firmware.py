"""The SITL flying the real firmware's own controller and mixer (cffirmware bindings).

The bindings are built from a crazyflie-firmware checkout (docs/firmware.md) and are never
part of this repository, so these tests run only where ``CFFIRMWARE_PATH`` points at them.
"""

from __future__ import annotations

import math
import sys
from pathlib import Path

import numpy as np
import pytest

from sim.crazyflie.commander import Mode, Setpoint
from sim.crazyflie.real_firmware import bindings_available
from sim.world import World, WorldConfig

pytestmark = pytest.mark.skipif(
    not bindings_available(),
    reason="the real firmware's cffirmware bindings are not built here (GPL code, not in "
           "the repository; tools/firmware_traces.py --build, then set CFFIRMWARE_PATH)")

sys.path.insert(0, str(Path(__file__).resolve().parents[2] / "tools"))


def _roll_steps(firmware: str) -> np.ndarray:
    w = World(WorldConfig(port=0, platform_start_s=1e6, firmware=firmware))
    w.plant.state = w.plant.hover_state(np.array([-1.1, 0.0, 1.0]))
    w.fw.thrust_locked = False
    motors = []
    for k in range(1500):
        roll = math.radians(10.0) if 500 <= k < 1000 else 0.0
        w.fw._accept(Setpoint(Mode.ATTITUDE, roll=roll, thrust=37500.0), k)
        w.step(k)
        motors.append(w.fw.motors)
    return np.array(motors, float)


def test_imitation_flies_like_the_real_controller_in_the_world() -> None:
    real, ours = _roll_steps("real"), _roll_steps("imitation")
    err = np.abs(real - ours) / 65535
    assert float(np.sqrt(np.mean(err ** 2))) <= 0.01 and float(err.max()) <= 0.03


def test_identified_attitude_loops_agree() -> None:
    from identify_attitude import step_response

    real = [step_response("real", 10.0, s) for s in range(3)]
    ours = [step_response("imitation", 10.0, s) for s in range(3)]
    for key, tol in (("dead_time_s", 0.003), ("tau_s", None)):
        r = float(np.median([f[key] for f in real]))
        o = float(np.median([f[key] for f in ours]))
        assert abs(r - o) <= (tol if tol is not None else 0.1 * r), (key, r, o)
