"""Per-tick flight log as CSV, crash-safe: a crash loses at most the last 50 ms of rows.

Line 1 is ``# {json}``: schema version, units and the configuration that flew; line 2 the
column names; then one row per tick, flushed every ``FLUSH_EVERY`` ticks (crash-safe to 50 ms).
Events (phase changes, safety actions, rejected fixes) go to ``<log>.events.jsonl``, one JSON
object per line, flushed as they happen.
Units: SI, world ENU, body FLU; angles in radians.
"""

from __future__ import annotations

import csv
import json
import math
from pathlib import Path
from typing import IO, Any

import numpy as np

from flightctl.loop import TickRecord

SCHEMA_VERSION = 1
FLUSH_EVERY = 5   # ticks: a crash loses at most 50 ms of rows (the bound is 0.1 s)
STATE = ("x", "y", "z", "vx", "vy", "vz", "roll", "pitch", "yaw", "p", "q", "r")
COLUMNS = (
    "t", "phase",
    *(f"est_{n}" for n in STATE), *(f"meas_{n}" for n in STATE), "telemetry_age_s",
    "platform_x", "platform_y", "platform_z", "platform_vx", "platform_vy", "platform_vz",
    "platform_age_s", "target_x", "target_y", "target_z", "target_vx", "target_vy",
    "target_vz", "mpc_applied", "solver_status", "iterations", "solve_ms",
    "u1", "u2", "u3", "u4", "du1", "du2", "du3", "du4",
    "cmd", "cmd_roll", "cmd_pitch", "cmd_yaw_rate", "cmd_thrust_n", "cmd_m1", "cmd_m2",
    "cmd_m3", "cmd_m4", "safety_action", "compute_ms", "lateness_ms",
)
UNITS = {"t": "s", "est_x": "m", "est_vx": "m/s", "est_roll": "rad", "est_p": "rad/s",
         "telemetry_age_s": "s", "platform_x": "m", "target_x": "m", "solve_ms": "ms",
         "u1": "motor command 0..1", "cmd_roll": "rad", "cmd_yaw_rate": "rad/s",
         "cmd_thrust_n": "N", "compute_ms": "ms", "lateness_ms": "ms"}


def _f(v: float) -> str:
    return "nan" if not math.isfinite(v) else f"{v:.6g}"


class FlightRecorder:
    def __init__(self, path: str | Path, meta: dict[str, Any]) -> None:
        self.path = Path(path)
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self._f: IO[str] = open(self.path, "w", newline="")  # noqa: SIM115 - closed in close()
        self._events: IO[str] = open(self.events_path, "w")  # noqa: SIM115
        head = {"schema_version": SCHEMA_VERSION, "units": UNITS, "frames": "world ENU, body FLU",
                **meta}
        self._f.write("# " + json.dumps(head) + "\n")
        self._csv = csv.writer(self._f)
        self._csv.writerow(COLUMNS)
        self._f.flush()
        self.rows = 0

    @property
    def events_path(self) -> Path:
        return self.path.with_suffix(".events.jsonl")

    def record(self, r: TickRecord) -> None:
        c = r.command
        motors = c.motors if c.motors is not None else (math.nan,) * 4
        row = [_f(r.t), r.phase, *map(_f, r.x_est), *map(_f, r.meas), _f(r.telemetry_age_s),
               *map(_f, r.platform_pos), *map(_f, r.platform_vel), _f(r.platform_age_s),
               *map(_f, r.target_pos), *map(_f, r.target_vel), r.applied, r.solver_status,
               r.iterations, _f(r.solve_ms), *map(_f, r.u), *map(_f, r.du), c.kind.value,
               _f(c.roll_rad), _f(c.pitch_rad), _f(c.yaw_rate_rads), _f(c.thrust_n),
               *map(_f, motors), r.safety_action, _f(r.compute_ms), _f(r.lateness_ms)]
        self._csv.writerow(row)
        self.rows += 1
        if self.rows % FLUSH_EVERY == 0:
            self._f.flush()

    def event(self, t: float, kind: str, data: dict[str, Any]) -> None:
        self._events.write(json.dumps({"t": round(t, 4), "kind": kind, **data}) + "\n")
        self._events.flush()

    def close(self) -> None:
        self._f.flush()
        self._f.close()
        self._events.close()


def read_log(path: str | Path) -> tuple[dict[str, Any], dict[str, np.ndarray]]:
    """(meta, columns) of a flight log; text columns stay strings."""
    p = Path(path)
    with open(p) as f:
        first = f.readline()
        if not first.startswith("# "):
            raise ValueError(f"{p}: not a flightctl log (no '# {{meta}}' first line)")
        meta = json.loads(first[2:])
        rows = list(csv.reader(f))
    header, body = rows[0], rows[1:]
    cols: dict[str, np.ndarray] = {}
    for i, name in enumerate(header):
        values = [row[i] for row in body if len(row) == len(header)]
        try:
            cols[name] = np.array([float(v) for v in values])
        except ValueError:
            cols[name] = np.array(values)
    return meta, cols


def plot_arrays(cols: dict[str, np.ndarray]) -> dict[str, np.ndarray]:
    """The arrays :func:`flightctl.plots.tracking_figures` draws, from log columns."""
    def stack(*names: str) -> np.ndarray:
        return np.column_stack([cols[n] for n in names])

    return {
        "t": cols["t"], "pos": stack("est_x", "est_y", "est_z"),
        "vel": stack("est_vx", "est_vy", "est_vz"),
        "target_pos": stack("target_x", "target_y", "target_z"),
        "target_vel": stack("target_vx", "target_vy", "target_vz"),
        "meas_pos": stack("meas_x", "meas_y", "meas_z"),
        "u": stack("u1", "u2", "u3", "u4"), "du": stack("du1", "du2", "du3", "du4"),
        "compute_ms": cols["compute_ms"], "solve_ms": cols["solve_ms"],
    }
