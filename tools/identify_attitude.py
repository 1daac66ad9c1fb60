"""Identify the closed onboard attitude loop on the simulated firmware (the `attitude` plant
model of the radio MPC).

    .venv/bin/python tools/identify_attitude.py [--step-deg 10]

The SITL's firmware and plant run in-process (no radio): the vehicle hovers at 1 m, a roll
step is commanded through the legacy attitude setpoint, and the roll response sampled at
100 Hz (the telemetry rate) is fitted with a first-order-plus-dead-time model
(flightctl.identify.fit_attitude_loop). Prints tau, the dead time and the residual.
"""

from __future__ import annotations

import argparse
import json
import math

import numpy as np

from flightctl.identify import fit_attitude_loop
from flightctl.vehicle import load_vehicle
from sim.crazyflie.commander import Mode, Setpoint
from sim.world import World, WorldConfig


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__)
    p.add_argument("--step-deg", type=float, default=10.0)
    a = p.parse_args()
    vehicle = load_vehicle()
    w = World(WorldConfig(port=0, platform_start_s=1e6), vehicle)
    w.plant.state = w.plant.hover_state(np.array([-1.1, 0.0, 1.0]))
    w.fw.thrust_locked = False
    hover_pwm = 0.5689 * vehicle.pwm_max
    rows = []
    for k in range(1500):
        roll = math.radians(a.step_deg) if 500 <= k < 1000 else 0.0
        w.fw._accept(Setpoint(Mode.ATTITUDE, roll=roll, thrust=hover_pwm / math.cos(roll)), k)
        w.step(k)
        rows.append((k * 1e-3, roll, w.plant.state.euler[0]))
    r = np.array(rows)[400:1000:10]
    fit = fit_attitude_loop(r[:, 0], r[:, 1], r[:, 2])
    print(json.dumps({"tau_s": round(fit.tau_s, 4), "dead_time_s": round(fit.dead_time_s, 4),
                      "rms_rad": round(fit.rms_rad, 5), "samples": fit.samples,
                      "step_rad": round(math.radians(a.step_deg), 4)}))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
