"""`flightctl tune`: the paper's Q1 x Q2 sweep (Figs. 2 and 3) on the lock-step simulator.

For each (Q1, Q2) the paper preset flies the scenario for ``steps`` ticks (the paper: 100,
i.e. 1 s) and two metrics are recorded:

    mse   = mean |e_p|^2 + mean |e_v|^2                         (Fig. 2)
    final = |e_p(T)| + 0.01 |e_v(T)|                            (Fig. 3)

Results go to ``results.jsonl`` one line per grid point as soon as it finishes, so an
interrupted sweep resumes where it stopped; the heatmaps are redrawn from the whole file.
Grid points run on local processes (default) or a Dask cluster (``backend="dask"``,
``address`` its scheduler; :func:`flightctl.montecarlo.map_unordered`): a point is
deterministic, so every backend gives the same results.
"""

from __future__ import annotations

import json
from dataclasses import replace
from pathlib import Path
from typing import Any

import numpy as np
from tqdm import tqdm


def _point(args: tuple[float, float, str, int]) -> dict[str, Any]:
    from flightctl.control.config import preset
    from flightctl.vehicle import load_vehicle
    from sim.lockstep import LockstepConfig, LockstepRun
    from sim.paths import make_path

    q1, q2, scenario, steps = args
    cfg = preset("paper", paper_q1=q1, paper_q2=q2)
    # Lock-step has no deadline: lift OSQP's wall-clock limit so that a point's result does
    # not depend on the machine's load (or the backend); max_iter still bounds each solve.
    cfg = cfg.with_(solver=replace(cfg.solver, time_limit_s=1e10))
    run = LockstepRun(load_vehicle(), make_path(scenario), cfg,
                      LockstepConfig(duration_s=steps * cfg.ts_s))
    _, trace = run.run()
    a = trace.arrays()
    ep = a["pos"] - a["target_pos"]
    ev = a["vel"] - a["target_vel"]
    mse = float(np.mean(np.sum(ep ** 2, axis=1)) + np.mean(np.sum(ev ** 2, axis=1)))
    final = float(np.linalg.norm(ep[-1]) + 0.01 * np.linalg.norm(ev[-1]))
    if not np.isfinite(mse) or len(a["t"]) < steps:
        mse, final = float("nan"), float("nan")
    return {"q1": q1, "q2": q2, "mse": mse, "final": final}


def _key(q1: float, q2: float) -> str:
    return f"{q1:.6g},{q2:.6g}"


def run_tune(q1: tuple[float, float, int], q2: tuple[float, float, int], out_dir: Path,
             workers: int = 2, scenario: str = "line", steps: int = 100,
             progress: bool = True, backend: str = "local",
             address: str | None = None) -> dict[str, Any]:
    from flightctl.montecarlo import map_unordered
    from flightctl.plots import heatmap

    q1s = np.linspace(*q1[:2], q1[2])
    q2s = np.linspace(*q2[:2], q2[2])
    out_dir.mkdir(parents=True, exist_ok=True)
    results_file = out_dir / "results.jsonl"
    done: dict[str, dict[str, Any]] = {}
    if results_file.exists():
        for line in results_file.read_text(encoding="utf-8").splitlines():
            try:
                row = json.loads(line)
                done[_key(row["q1"], row["q2"])] = row
            except (json.JSONDecodeError, KeyError):
                continue  # a line cut by an interruption is recomputed
    todo = [(float(a), float(b), scenario, steps) for b in q2s for a in q1s
            if _key(a, b) not in done]
    resumed = len(q1s) * len(q2s) - len(todo)
    with results_file.open("a", encoding="utf-8") as fh, \
            tqdm(total=len(todo), disable=not progress, desc="tune", unit="run") as bar:
        for row in map_unordered(_point, todo, backend, max(1, workers), address):
            done[_key(row["q1"], row["q2"])] = row
            fh.write(json.dumps(row) + "\n")
            fh.flush()
            bar.update()
    grids = {m: np.array([[done[_key(a, b)][m] for a in q1s] for b in q2s])
             for m in ("mse", "final")}
    plots = [
        str(heatmap(grids["mse"], q1s, q2s, "Q1 (position error weight)",
                    "Q2 (velocity error weight)", "Sum of MSE of position and velocity error",
                    out_dir / "tune_mse.png")),
        str(heatmap(grids["final"], q1s, q2s, "Q1 (position error weight)",
                    "Q2 (velocity error weight)", "Final distance + 0.01 final velocity error",
                    out_dir / "tune_final.png")),
    ]
    best = {}
    for m, g in grids.items():
        masked = np.where(np.isfinite(g), g, np.inf)
        i, j = np.unravel_index(int(np.argmin(masked)), g.shape)
        best[m] = {"q1": float(q1s[j]), "q2": float(q2s[i]), "value": float(g[i, j])}
    return {"grid": [len(q1s), len(q2s)], "computed": len(todo), "resumed": resumed,
            "results": str(results_file), "best": best, "plots": plots}
