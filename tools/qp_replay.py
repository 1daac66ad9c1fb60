"""Capture the attitude MPC's QPs from SITL flights, then replay them under other OSQP settings.

    .venv/bin/python tools/qp_replay.py capture --scenario line --seeds 10 --out out/qps-line.pkl
    .venv/bin/python tools/qp_replay.py replay out/qps-line.pkl [--set adaptive_rho_interval=25
        --set adaptive_rho_tolerance=5] [--json]

``capture`` flies ``flightctl demo``-style SITL flights (10 ms latency, 2 % loss as in the
Monte Carlo batches) and records every real solve's inputs (Z0, D, u_prev, the floor rows) and its
iterations. ``replay`` feeds each flight's sequence, in order, to a fresh attitude MPC's QP
(the same warm-start chain: OSQP keeps the last solution and the adapted rho between solves)
with the flight config's solver settings, changed by ``--set``, and prints the iteration
statistics that drive the loop tick's tail: p50 / p99 / max, solves of >= 100 and >= 200
iterations, failed solves, and each flight's 5th-largest count (with ~330-480 ticks a flight,
its tick p99 sits at about the 4th-5th slowest tick). The replay is open loop: the inputs
are the captured ones whatever the settings answer, so it compares solver settings on the
same problems, not flights.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import pickle
import sys
from pathlib import Path
from typing import Any

import numpy as np

import flightctl.control.condensed as condensed
from flightctl.control.attitude_mpc import AttitudeMpc
from flightctl.flightconfig import FlightConfig
from flightctl.realtime import single_threaded_blas
from flightctl.vehicle import load_vehicle


def capture(scenario: str, seeds: int, first_seed: int, out: Path) -> None:
    from flightctl.fly import demo

    solves: list[dict[str, Any]] = []
    solve = condensed.CondensedQP.solve

    def recording(self: condensed.CondensedQP, Z0: np.ndarray, D: np.ndarray,
                  u_prev: np.ndarray, row_lo: np.ndarray | None = None,
                  row_hi: np.ndarray | None = None) -> condensed.QpSolution:
        sol = solve(self, Z0, D, u_prev, row_lo, row_hi)
        solves.append({"Z0": np.array(Z0), "D": np.array(D), "u_prev": np.array(u_prev),
                       "lo": None if row_lo is None else np.array(row_lo),
                       "hi": None if row_hi is None else np.array(row_hi),
                       "iterations": sol.iterations, "status": sol.status})
        return sol

    condensed.CondensedQP.solve = recording  # type: ignore[method-assign]
    flights: dict[int, list[dict[str, Any]]] = {}
    for seed in range(first_seed, first_seed + seeds):
        solves.clear()
        s = demo(scenario, 1.0, str(out.with_suffix("")) + f"-{seed}", seed,
                 ("--latency-ms", "10", "--loss", "0.02"), plots=False)
        flights[seed] = list(solves)
        print(f"{scenario} seed {seed}: landed {s['landed']}, {len(solves)} solves, tick p99 "
              f"{s['tick_ms']['p99']:.2f} ms", file=sys.stderr, flush=True)
    out.parent.mkdir(parents=True, exist_ok=True)
    with out.open("wb") as f:
        pickle.dump({"scenario": scenario, "flights": flights}, f)
    print(f"{out}: {sum(len(v) for v in flights.values())} solves from {len(flights)} flights",
          file=sys.stderr)


def _value(text: str) -> Any:
    for kind in (int, float):
        try:
            return kind(text)
        except ValueError:
            pass
    return {"true": True, "false": False}.get(text.lower(), text)


def replay(path: Path, changes: dict[str, Any]) -> dict[str, Any]:
    with path.open("rb") as f:
        data = pickle.load(f)  # a file this tool wrote: only open your own captures
    cfg = FlightConfig()
    amc = cfg.attitude_mpc
    try:
        amc = dataclasses.replace(amc, solver=dataclasses.replace(amc.solver, **changes))
    except TypeError as exc:
        raise SystemExit(f"--set: {exc} (fields: "
                         f"{[f.name for f in dataclasses.fields(amc.solver)]})") from None
    iterations, fifth, failed = [], [], 0
    vehicle = load_vehicle()
    with single_threaded_blas():
        for solves in data["flights"].values():
            qp = AttitudeMpc(vehicle, cfg.attitude_loop, amc).qp
            its = []
            for r in solves:
                sol = qp.solve(r["Z0"], r["D"], r["u_prev"], r["lo"], r["hi"])
                its.append(sol.iterations)
                failed += not sol.ok
            iterations += its
            fifth.append(sorted(its)[-5] if len(its) >= 5 else max(its, default=0))
    it = np.asarray(iterations)
    return {"file": str(path), "scenario": data["scenario"], "flights": len(fifth),
            "solves": int(it.size), "solver": dataclasses.asdict(amc.solver),
            "iterations": {"p50": float(np.percentile(it, 50)),
                           "p99": float(np.percentile(it, 99)), "max": int(it.max()),
                           "mean": float(it.mean())},
            "solves_ge_100": int((it >= 100).sum()), "solves_ge_200": int((it >= 200).sum()),
            "failed": failed, "fifth_largest": {"mean": float(np.mean(fifth)),
                                                "max": int(max(fifth))}}


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__,
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    sub = p.add_subparsers(dest="cmd", required=True)
    c = sub.add_parser("capture")
    c.add_argument("--scenario", default="ellipse")
    c.add_argument("--seeds", type=int, default=10)
    c.add_argument("--first-seed", type=int, default=0)
    c.add_argument("--out", type=Path, required=True)
    r = sub.add_parser("replay")
    r.add_argument("file", type=Path)
    r.add_argument("--set", action="append", default=[], metavar="KEY=VALUE",
                   help="a SolverSettings field, e.g. adaptive_rho_interval=25")
    r.add_argument("--json", action="store_true")
    a = p.parse_args()
    if a.cmd == "capture":
        capture(a.scenario, a.seeds, a.first_seed, a.out)
        return 0
    changes = {}
    for item in a.set:
        key, sep, val = item.partition("=")
        if not sep:
            p.error(f"--set {item!r}: expected KEY=VALUE")
        changes[key] = _value(val)
    out = replay(a.file, changes)
    if a.json:
        print(json.dumps(out))
    else:
        i = out["iterations"]
        print(f"{out['scenario']}: {out['flights']} flights, {out['solves']} solves; iterations "
              f"p50 {i['p50']:.0f} / p99 {i['p99']:.0f} / max {i['max']} (mean {i['mean']:.1f});"
              f" >= 100: {out['solves_ge_100']}, >= 200: {out['solves_ge_200']}, failed "
              f"{out['failed']}; 5th-largest per flight mean {out['fifth_largest']['mean']:.0f}"
              f" max {out['fifth_largest']['max']}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
