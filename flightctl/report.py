"""``flightctl report``: rerun the headline figures and write them as one markdown table, each
row with the command that reproduces it, the commit it ran on and the machine.

Rows: lock-step tracking (the motor-level MPC on the nonlinear plant: convergence on the line,
rms error on the ellipse), the landing Monte Carlo through the simulated firmware on the line
and the ellipse (10 ms latency each way, 2 % loss), and, when the crazyflow environment is
there, the same on crazyflow's identified Crazyflie with the loop ``flightctl identify``
measured on it. Lock-step rows depend only on their seeds, so any machine reproduces them; the
machine column says where they ran (and how long they took).
"""

from __future__ import annotations

import json
import os
import platform
import subprocess
import sys
import tempfile
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
LOOP_FILE = "tests/data/crazyflow/attitude_loop_so_rpy_rotor.json"


@dataclass(frozen=True)
class Row:
    what: str
    result: str
    command: str
    seconds: float


def commit() -> str:
    """The checkout's short commit, with ``+changes`` when the tree differs from it."""
    def git(*args: str) -> str:
        return subprocess.run(["git", *args], capture_output=True, text=True, cwd=ROOT,
                              timeout=30).stdout.strip()
    try:
        head = git("rev-parse", "--short", "HEAD")
        dirty = git("status", "--porcelain", "--untracked-files=no")
    except (OSError, subprocess.SubprocessError):
        return "unknown"
    return (head + ("+changes" if dirty else "")) if head else "unknown"


def machine() -> str:
    """CPU model, cores and Python of this machine."""
    model = platform.processor() or platform.machine()
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                model = line.split(":", 1)[1].strip()
                break
    except OSError:
        pass
    return f"{model}, {os.cpu_count()} cores, Python {platform.python_version()}"


def _flightctl(*args: str) -> dict[str, object]:
    out = subprocess.run([sys.executable, "-m", "flightctl", *args], capture_output=True,
                         text=True, cwd=ROOT, timeout=3600)
    if out.returncode != 0:
        raise RuntimeError(f"flightctl {' '.join(args)}: {out.stderr.strip()[-400:]}")
    data: dict[str, object] = json.loads(out.stdout)
    return data


def tracking_rows() -> list[Row]:
    rows = []
    for scenario, key, label in (("line", "converged_s", "converged after"),
                                 ("ellipse", "rms_error_m", "rms error")):
        t0 = time.monotonic()
        m = _flightctl("sim", "--scenario", scenario, "--json")
        value = float(m[key])  # type: ignore[arg-type]
        result = f"{label} {value:.2f} s" if key == "converged_s" else \
            f"{label} {value * 100:.2f} cm"
        rows.append(Row(f"tracking, {scenario} 1 m/s (lock-step, motor-level MPC)", result,
                        f"flightctl sim --scenario {scenario}", time.monotonic() - t0))
    return rows


def landing_rows(runs: int, workers: int, crazyflow: bool) -> list[Row]:
    from flightctl.identify_link import load_attitude_loop
    from flightctl.montecarlo import MCSpec, run_mc

    cases: list[tuple[str, MCSpec, str]] = []
    for scenario in ("line", "ellipse"):
        cases.append((f"landing, {scenario} 1 m/s through the firmware, 10 ms / 2 %",
                      MCSpec(scenario=scenario, latency_s=0.01, loss=0.02),
                      f"flightctl mc --scenario {scenario} --runs {runs} --latency-ms 10 "
                      "--loss 0.02"))
    if crazyflow:
        fit = load_attitude_loop(ROOT / LOOP_FILE)
        cases.append(("landing, ellipse 1 m/s on crazyflow so_rpy_rotor, 10 ms",
                      MCSpec(scenario="ellipse", latency_s=0.01,
                             plant="crazyflow:so_rpy_rotor",
                             attitude_loop=(fit["tau_s"], fit["dead_time_s"], fit["gain"])),
                      f"flightctl mc --plant crazyflow:so_rpy_rotor --scenario ellipse "
                      f"--runs {runs} --latency-ms 10 --attitude-loop {LOOP_FILE}"))
    rows = []
    for what, spec, command in cases:
        t0 = time.monotonic()
        with tempfile.TemporaryDirectory() as out:   # fresh runs: nothing resumed from a
            s = run_mc(spec, runs, workers=workers, out_dir=out,   # results file of old code
                       progress=False, plots=False)
        lo, hi = s["ci95"]
        ttl = s["time_to_land_s"]["p50"]
        result = (f"{s['landed']} / {s['runs']} landed (95 % CI {lo:.1%}-{hi:.1%}), time to "
                  f"land p50 {ttl:.2f} s" if ttl is not None else
                  f"{s['landed']} / {s['runs']} landed")
        rows.append(Row(what, result, command, time.monotonic() - t0))
    return rows


def crazyflow_available() -> bool:
    from sim.independent.crazyflow_plant import CrazyflowMissingError, crazyflow_python

    try:
        crazyflow_python()
    except CrazyflowMissingError:
        return False
    return True


def table(rows: list[Row], rev: str, where: str) -> str:
    lines = ["# Headline figures", "",
             "Generated by `flightctl report`; every row reruns with its command (lock-step: the",
             "same numbers on any machine). Details and more rows: [results.md](results.md).", "",
             f"Commit {rev}; machine: {where}.", "",
             "| what | result | command | wall time |", "|---|---|---|---|"]
    lines += [f"| {r.what} | {r.result} | `{r.command}` | {r.seconds:.0f} s |" for r in rows]
    return "\n".join(lines) + "\n"


def report(runs: int = 100, workers: int = 2, tracking: bool = True,
           crazyflow: bool | None = None, progress: Callable[[str], None] = print) -> str:
    """The markdown page of the module docstring (``crazyflow`` None: when available)."""
    rows: list[Row] = []
    if tracking:
        progress("report: tracking (lock-step)")
        rows += tracking_rows()
    use_crazyflow = crazyflow_available() if crazyflow is None else crazyflow
    progress(f"report: landing Monte Carlo, {runs} runs a row")
    rows += landing_rows(runs, workers, use_crazyflow)
    return table(rows, commit(), machine())
