"""A lock-step tracking run's per-tick arrays written as a flight log (same schema)."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np

from flightctl.flightlog.recorder import LogWriter
from flightctl.flightlog.schema import MOTORS, XYZ

EULER = ("roll", "pitch", "yaw")


def write_trace_log(a: dict[str, np.ndarray], path: str | Path, meta: dict[str, Any],
                    summary: dict[str, Any] | None = None) -> Path:
    """Write ``a`` (the arrays of ``sim.lockstep.Trace``) as one tick row each: the plant's
    state is the ground truth, ``est_pos`` the controller's estimate, phase ``TRACK``."""
    n = len(a["t"])
    with LogWriter(path, {"mode": "lockstep", **meta}) as w:
        for k in range(n):
            row: dict[str, Any] = {"t": float(a["t"][k]), "phase": "TRACK",
                                   "mpc_applied": str(a["applied"][k]),
                                   "solver_status": "", "iterations": int(a["iterations"][k]),
                                   "solve_ms": float(a["solve_ms"][k]),
                                   "compute_ms": float(a["compute_ms"][k])}
            for i, n_ in enumerate(XYZ):
                row[f"est_{n_}"] = float(a["est_pos"][k, i])
                row[f"est_v{n_}"] = float(a["vel"][k, i])
                row[f"truth_{n_}"] = float(a["pos"][k, i])
                row[f"truth_v{n_}"] = float(a["vel"][k, i])
                row[f"meas_{n_}"] = float(a["meas_pos"][k, i])
                row[f"target_{n_}"] = float(a["target_pos"][k, i])
                row[f"target_v{n_}"] = float(a["target_vel"][k, i])
                if len(a.get("platform_est", ())) == n:
                    row[f"platform_{n_}"] = float(a["platform_est"][k, i])
            for i, n_ in enumerate(EULER):
                row[f"est_{n_}"] = float(a["euler"][k, i])
            for i, m in enumerate(MOTORS):
                row[f"u{m}"] = float(a["u"][k, i])
                row[f"du{m}"] = float(a["du"][k, i])
            w.write_row(row)
        w.close(summary)
    return Path(path)
