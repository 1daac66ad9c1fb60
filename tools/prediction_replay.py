"""How well the flight loop's latency compensation predicts the vehicle: a SITL flight's log
replayed against the world's ground truth.

    .venv/bin/python tools/prediction_replay.py DIR [--dead-time-ms D] [--json]

DIR is a `flightctl demo` output folder (flight.mcap, truth.csv, summary.json). For each
APPROACH/DESCEND tick the logged telemetry sample is predicted to the instant the tick's
setpoint acts (tick time + half the median round trip + the tick's compute time + the attitude
loop's dead time), two ways:
  - replaying the setpoints sent before it (flightctl.estimation.pipeline, the loop's way),
  - extrapolating the measured rates and the latest thrust (angles += rates dt,
    p += v dt + a dt^2 / 2), the simpler alternative;
and compared with the ground truth at that instant (roll/pitch [deg], horizontal velocity
[cm/s], horizontal position [cm]; rms and p99).
"""

from __future__ import annotations

import argparse
import json
import math
import sys
from pathlib import Path
from typing import Any

import numpy as np

from flightctl.control.attitude_mpc import AttitudeLoopModel
from flightctl.estimation.pipeline import SetpointPipeline
from flightctl.flightlog.recorder import open_log
from flightctl.model.dynamics import thrust_axis
from flightctl.vehicle import load_vehicle


def _extrapolate(x: np.ndarray, dt: float, thrust: float, mass: float, g: float) -> np.ndarray:
    bx, by, bz = thrust_axis(float(x[6]), float(x[7]), float(x[8]))
    k = thrust / mass
    acc = np.array([bx * k, by * k, bz * k - g])
    out = x.copy()
    out[0:3] += x[3:6] * dt + 0.5 * acc * dt * dt
    out[3:6] += acc * dt
    out[6:9] += x[9:12] * dt
    return out


def _stats(errors: list[float]) -> dict[str, float]:
    e = np.asarray(errors)
    return {"rms": round(float(np.sqrt(np.mean(e ** 2))), 3),
            "p99": round(float(np.percentile(e, 99)), 3)}


def replay(folder: Path, replay_dead_time_s: float | None = None) -> dict[str, Any]:
    summary = json.loads((folder / "summary.json").read_text())
    truth = np.genfromtxt(folder / "truth.csv", delimiter=",", names=True)
    t_truth = truth["t"] + summary["sitl"]["epoch_monotonic_s"] - summary["clock_t0_monotonic_s"]
    w, qx, qy, qz = truth["qw"], truth["qx"], truth["qy"], truth["qz"]
    roll_truth = np.arctan2(2 * (w * qx + qy * qz), 1 - 2 * (qx * qx + qy * qy))
    pitch_truth = np.arcsin(np.clip(2 * (w * qy - qz * qx), -1.0, 1.0))
    cols = open_log(folder / "flight.mcap").columns()
    vehicle, loop = load_vehicle(), AttitudeLoopModel()
    half_rtt = summary["link"]["round_trip_ms"]["p50"] / 2e3
    dead = loop.fit_dead_time_s if replay_dead_time_s is None else replay_dead_time_s
    pipe = SetpointPipeline(loop.tau_s, dead, vehicle.mass_kg, vehicle.gravity_mps2)
    meas = np.column_stack([cols[f"meas_{k}"] for k in (
        "x", "y", "z", "vx", "vy", "vz", "roll", "pitch", "yaw", "p", "q", "r")])
    errs: dict[str, dict[str, list[float]]] = {
        way: {"attitude_deg": [], "velocity_cmps": [], "position_cm": []}
        for way in ("replay", "extrapolate")}
    for i, t in enumerate(cols["t"]):
        compute = cols["compute_ms"][i] / 1e3
        x, sample_t = meas[i], t - cols["telemetry_age_s"][i]
        if cols["phase"][i] in ("APPROACH", "DESCEND") and np.all(np.isfinite(x)):
            acts = t + half_rtt + compute + loop.dead_time_s
            if acts <= t_truth[-1]:
                truth_at = {k: float(np.interp(acts, t_truth, truth[k])) for k in
                            ("x", "y", "vx", "vy")}
                roll_t = float(np.interp(acts, t_truth, roll_truth))
                pitch_t = float(np.interp(acts, t_truth, pitch_truth))
                last_thrust = cols["cmd_thrust_n"][i - 1] if i else vehicle.mass_kg * 9.81
                for way, pred in (
                        ("replay", pipe.predict(x, sample_t, acts, half_rtt)),
                        ("extrapolate", _extrapolate(x, acts - sample_t, float(last_thrust),
                                                     vehicle.mass_kg, vehicle.gravity_mps2))):
                    e = errs[way]
                    e["attitude_deg"].append(math.degrees(math.hypot(pred[6] - roll_t,
                                                                     pred[7] - pitch_t)))
                    e["velocity_cmps"].append(100 * math.hypot(pred[3] - truth_at["vx"],
                                                               pred[4] - truth_at["vy"]))
                    e["position_cm"].append(100 * math.hypot(pred[0] - truth_at["x"],
                                                             pred[1] - truth_at["y"]))
        if cols["cmd"][i] == "attitude":
            pipe.record(t + compute, cols["cmd_roll"][i], cols["cmd_pitch"][i],
                        cols["cmd_thrust_n"][i])
        else:
            pipe.record(t + compute, None, None, 0.0)
    return {way: {k: _stats(v) for k, v in e.items()} | {"ticks": len(e["attitude_deg"])}
            for way, e in errs.items()}


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("folder", type=Path)
    p.add_argument("--dead-time-ms", type=float, default=None,
                   help="the replay's dead time (default: the attitude fit's, "
                        "AttitudeLoopModel.fit_dead_time_s)")
    p.add_argument("--json", action="store_true")
    a = p.parse_args()
    out = replay(a.folder, None if a.dead_time_ms is None else a.dead_time_ms / 1e3)
    if a.json:
        print(json.dumps(out))
        return 0
    for way, figures in out.items():
        print(f"{way:12s} ({figures['ticks']} ticks): " + "; ".join(
            f"{k} rms {v['rms']:.2f} p99 {v['p99']:.2f}" for k, v in figures.items()
            if isinstance(v, dict)))
    return 0


if __name__ == "__main__":
    sys.exit(main())
