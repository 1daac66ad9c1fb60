"""Identify the closed onboard attitude loop on the simulated firmware (the `attitude` plant
model of the radio MPC).

    .venv/bin/python tools/identify_attitude.py [--step-deg 10] [--firmware imitation|real]
                                                [--seeds 5]

The SITL's firmware and plant run in-process (no radio): the vehicle hovers at 1 m, roll
steps of +-step are commanded through the legacy attitude setpoint at hover thrust (the
firmware's linear map), and the roll estimate the station receives, sampled at 100 Hz (the
telemetry rate), is fitted with a first-order-plus-dead-time model
(flightctl.identify.fit_attitude_loop). Prints the median tau, dead time and residual over the
seeds (sensor noise differs per seed). ``--firmware real`` flies the firmware's own controller
(``CFFIRMWARE_PATH`` set to a built bindings folder).
"""

from __future__ import annotations

import argparse
import json
import math

import numpy as np

from flightctl.identify import fit_attitude_loop
from flightctl.vehicle import load_vehicle
from sim.crazyflie.commander import Mode, Setpoint
from sim.crazyflie.thrust import F_MAX_N
from sim.world import World, WorldConfig


def step_response(firmware: str, step_deg: float, seed: int) -> dict[str, float]:
    vehicle = load_vehicle()
    w = World(WorldConfig(port=0, platform_start_s=1e6, seed=seed, firmware=firmware), vehicle)
    w.plant.state = w.plant.hover_state(np.array([-1.1, 0.0, 1.0]))
    w.fw.thrust_locked = False
    hover_cmd = vehicle.weight_n / 4.0 / F_MAX_N * 65535
    rows = []
    for k in range(2500):
        sign = 1.0 if 500 <= k < 1000 else -1.0 if 1500 <= k < 2000 else 0.0
        roll = math.radians(step_deg) * sign
        w.fw._accept(Setpoint(Mode.ATTITUDE, roll=roll, thrust=hover_cmd / math.cos(roll)), k)
        w.step(k)
        rows.append((k * 1e-3, roll, w.fw.est.euler[0]))
    r = np.array(rows)[400:2100:10]
    fit = fit_attitude_loop(r[:, 0], r[:, 1], r[:, 2])
    return {"tau_s": fit.tau_s, "dead_time_s": fit.dead_time_s, "rms_rad": fit.rms_rad}


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--step-deg", type=float, default=10.0)
    p.add_argument("--firmware", choices=("imitation", "real"), default="imitation")
    p.add_argument("--seeds", type=int, default=5)
    a = p.parse_args()
    fits = [step_response(a.firmware, a.step_deg, s) for s in range(a.seeds)]
    med = {k: float(np.median([f[k] for f in fits])) for k in fits[0]}
    print(json.dumps({"firmware": a.firmware, "tau_s": round(med["tau_s"], 4),
                      "dead_time_s": round(med["dead_time_s"], 4),
                      "rms_rad": round(med["rms_rad"], 5), "seeds": a.seeds,
                      "step_rad": round(math.radians(a.step_deg), 4)}))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
