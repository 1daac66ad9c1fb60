"""`flightctl identify` over the real cflib against a SITL recovers the loop the SITL has."""

from __future__ import annotations

import json
import math

import numpy as np

from flightctl.cli import main
from flightctl.identify_link import LEVEL_LEAD_S, IdentifyConfig, fit_with_gain
from flightctl.sitl import Sitl
from flightctl.vehicle import load_vehicle
from sim.crazyflie.commander import Mode, Setpoint
from sim.crazyflie.thrust import F_MAX_N
from sim.world import World, WorldConfig


def _in_process_fit(cfg: IdentifyConfig, seeds: int = 3) -> tuple[float, float]:
    """The same manoeuvre flown in-process on the same firmware and plant (no radio):
    level, step, level in attitude mode; the median unity-gain fit."""
    v = load_vehicle()
    fits = []
    for seed in range(seeds):
        w = World(WorldConfig(port=0, platform_start_s=1e6, seed=seed), v)
        w.plant.state = w.plant.hover_state(np.array([-1.1, 0.0, cfg.hover_z_m]))
        w.fw.thrust_locked = False
        hover = v.weight_n / 4 / F_MAX_N * 65535
        step = math.radians(cfg.step_deg)
        lead, n = round(LEVEL_LEAD_S * 1000), round(cfg.step_s * 1000)
        rows = []
        for k in range(lead + 2 * n):
            roll = step if lead <= k < lead + n else 0.0
            w.fw._accept(Setpoint(Mode.ATTITUDE, roll=roll,
                                  thrust=hover / math.cos(step) if roll else hover), k)
            w.step(k)
            rows.append((k * 1e-3, w.fw.est.euler[0]))
        r = np.array(rows)[lead - 100::10]
        switches = [(lead * 1e-3, step), ((lead + n) * 1e-3, -step)]
        fits.append(fit_with_gain(r[:, 0], (0.0, switches), r[:, 1], free_gain=False))
    return (float(np.median([f.tau_s for f in fits])),
            float(np.median([f.dead_time_s for f in fits])))


def test_identify_over_the_link_recovers_the_sitl_attitude_loop(tmp_path, capsys):
    cfg = IdentifyConfig(step_deg=10.0, repeats=1)
    out = tmp_path / "loop.json"
    with Sitl(["--platform-start", "1000"]) as s:
        code = main(["identify", "--uri", s.uri, "--out", str(out), "--step-deg", "10",
                     "--repeats", "1", "--json"])
    assert code == 0, capsys.readouterr().err
    fit = json.loads(out.read_text())
    tau, dead = _in_process_fit(cfg)
    assert fit["steps"] == 4
    assert abs(fit["dead_time_s"] - dead) <= 0.003, (fit["dead_time_s"], dead)
    assert abs(fit["tau_s"] - tau) <= 0.1 * tau, (fit["tau_s"], tau)
    assert 0.9 < fit["with_gain"]["gain"] < 1.2
