"""Run cflib's own examples, unmodified except their URI, against fresh SITL worlds and print a
pass/fail table judged from each world's ground truth and exit report.

    python tools/run_cflib_examples.py PATH [--only NAME ...] [--json FILE]

PATH is a checkout of bitcraze/crazyflie-lib-python (its ``examples/`` folder; the examples
are GPL and not part of the cflib wheel, so this repository carries none) or of
bitcraze/crazyflie-demos, where later cflib releases moved them: each example is found by its
file name under PATH. Single-Crazyflie examples get the world's URI through ``CFLIB_URI``
(cflib's ``uri_helper``); the swarm and multi-radio ones carry their radio URIs in the
source, so a copy in a temporary folder gets the worlds' UDP URIs in their place. Each runs
with its own folder as the working directory (they cache TOCs in ``./cache``).

A row passes when the script exited 0 (or, for one that runs until stopped, printed what it
is for), printed no traceback, the world counted no malformed packet and no unsupported
high-level command, and the ground truth shows what the example does on a real Crazyflie:
the flight's heights and waypoints, the motors' ramp, landing.
"""

from __future__ import annotations

import argparse
import json
import os
import re
import subprocess
import sys
import tempfile
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

from flightctl.sitl import Sitl, realtime_shortfall  # noqa: E402

SCAN_PORTS = range(19850, 19860)
RADIO_URI = re.compile(r"""(['"])radio://[^'"]*\1""")


@dataclass
class Run:
    """What one example did: its output and exit code, each world's report and truth."""
    returncode: int | None
    output: str
    reports: list[dict[str, Any] | None]
    truths: list[np.ndarray]
    uris: list[str]
    stopped: bool = False             # it ran until the runner stopped it

    @property
    def positions(self) -> list[np.ndarray]:
        return [t[:, 1:4] if t.size else np.zeros((0, 3)) for t in self.truths]


Judge = Callable[[Run], str | None]


def ran_clean(run: Run) -> str | None:
    """Exit 0, no traceback, nothing malformed or unsupported in any world."""
    if run.returncode not in (0, None) and not run.stopped:
        return f"exit {run.returncode}"
    if "Traceback" in run.output:
        line = [x for x in run.output.splitlines() if x.strip()][-1]
        return f"traceback: {line.strip()[:80]}"
    for i, r in enumerate(run.reports):
        if r is None:
            return f"world {i} wrote no report"
        if r["malformed"]:
            return f"world {i} malformed {r['malformed']}"
        if r["high_level"]["unsupported"]:
            return f"world {i} unsupported {r['high_level']['unsupported']}"
    return None


def printed(*needles: str) -> Judge:
    def judge(run: Run) -> str | None:
        missing = [n for n in needles if n not in run.output]
        return f"did not print {missing[0]!r}" if missing else None
    return judge


def motors_ramped(min_duty: int) -> Judge:
    def judge(run: Run) -> str | None:
        for i, t in enumerate(run.truths):
            top = int(t[:, 14:18].max()) if t.size else 0
            if top < min_duty:
                return f"world {i}: motors peaked at {top} (< {min_duty})"
        return None
    return judge


def flew(height_m: float, tol_m: float = 0.1, waypoints: Sequence[Sequence[float]] = (),
         moves: Sequence[Sequence[float]] = (), near_m: float = 0.1,
         lands: bool = True) -> Judge:
    """Every world's drone peaked at ``height_m`` (within ``tol_m``), passed within ``near_m``
    of each waypoint (world frame) and of each move (x, y from where it started, z absolute)
    and, if ``lands``, ended below 0.15 m."""
    def judge(run: Run) -> str | None:
        for i, pos in enumerate(run.positions):
            if not len(pos):
                return f"world {i}: no ground truth"
            top = float(pos[:, 2].max())
            if abs(top - height_m) > tol_m:
                return f"world {i}: peaked at {top:.2f} m, expected {height_m:.2f}"
            start = np.array([pos[0, 0], pos[0, 1], 0.0])
            for w in [*waypoints, *(start + np.asarray(m) for m in moves)]:
                d = np.linalg.norm(pos - np.asarray(w), axis=1)
                if d.min() > near_m:
                    where = ", ".join(f"{v:.2f}" for v in pos[int(d.argmin())])
                    goal = ", ".join(f"{float(v):.2f}" for v in w)
                    return f"world {i}: missed ({goal}) by {d.min():.2f} m (closest {where})"
            if lands and pos[-1, 2] > 0.15:
                return f"world {i}: ended at {pos[-1, 2]:.2f} m, not landed"
        return None
    return judge


def high_level(*commands: str) -> Judge:
    def judge(run: Run) -> str | None:
        for i, r in enumerate(run.reports):
            got = (r or {}).get("high_level", {}).get("commands", {})
            missing = [c for c in commands if not got.get(c)]
            if missing:
                return f"world {i}: no {missing[0]} command"
        return None
    return judge


def memory_reads(*kinds: str) -> Judge:
    def judge(run: Run) -> str | None:
        reads = (run.reports[0] or {}).get("memory", {}).get("reads", {})
        missing = [k for k in kinds if not reads.get(k)]
        return f"read no {missing[0]} memory" if missing else None
    return judge


@dataclass(frozen=True)
class Example:
    name: str
    path: str                         # its path under examples/ (found by suffix)
    judges: tuple[Judge, ...] = ()
    world_args: tuple[str, ...] = ()
    worlds: int = 1
    run_for_s: float | None = None    # it runs until stopped: stop it after this long
    timeout_s: float = 90.0
    scan_range: bool = False          # the world must sit on a port cflib's scan probes
    stdin: str = ""


EXAMPLES = (
    Example("basiclog", "logging/basiclog.py", (printed("[", "stabilizer.roll"),)),
    Example("basiclog_sync", "logging/basiclog_sync.py", (printed("stabilizer.roll"),)),
    Example("basicparam", "parameters/basicparam.py"),
    Example("persistent_params", "parameters/persistent_params.py"),
    Example("sbs_connect_log_param", "step-by-step/sbs_connect_log_param.py"),
    Example("console", "console/console.py", (printed("is up and running!"),), run_for_s=4.0),
    Example("latency", "link_quality/latency.py", (printed("atency"),), run_for_s=4.0),
    Example("scan", "radio/scan.py", (printed("udp://127.0.0.1:"),), scan_range=True),
    Example("reading_supervisor", "supervisor/reading_supervisor.py",
            (printed("Can fly: True"),), run_for_s=5.0),
    Example("read_eeprom", "memory/read_eeprom.py", (printed("radio_channel"),
                                                    memory_reads("eeprom"))),
    Example("write_eeprom", "memory/write_eeprom.py", (memory_reads("eeprom"),)),
    Example("read_ow", "memory/read_ow.py", (printed("bcLighthouse4"),),
            world_args=("--decks", "lighthouse,ledring")),
    Example("read_deck_mem", "memory/read_deck_mem.py", (printed("Name: bcLighthouse4"),)),
    Example("read_lighthouse_mem", "lighthouse/read_lighthouse_mem.py",
            (memory_reads("lighthouse"),)),
    Example("write_lighthouse_mem", "lighthouse/write_lighthouse_mem.py"),
    Example("led_param_set", "led-ring/led_param_set.py", world_args=("--decks", "ledring")),
    Example("ramp", "motors/ramp.py", (motors_ramped(20000),)),
    Example("multiramp", "motors/multiramp.py", (motors_ramped(20000),), worlds=2),
    Example("sbs_motion_commander", "step-by-step/sbs_motion_commander.py", (flew(0.5),),
            world_args=("--decks", "flow2")),
    Example("motion_commander_demo", "autonomy/motion_commander_demo.py",
            (flew(0.8, tol_m=0.12),), world_args=("--decks", "flow2")),
    Example("position_commander_demo", "autonomy/position_commander_demo.py",
            (flew(1.0, waypoints=[(1.0, 0.0, 0.5), (1.0, 1.0, 0.5), (0.0, 1.0, 0.5),
                                  (0.0, 0.0, 1.0)]),   # PositionHlCommander assumes (0, 0)
             high_level("takeoff", "go_to", "land"))),
    Example("autonomous_sequence", "autonomy/autonomous_sequence.py",
            (flew(1.2, waypoints=[(0.5, -0.5, 1.2), (0.5, 0.5, 1.2), (-0.5, 0.5, 1.2),
                                  (-0.5, -0.5, 1.2)]),)),
    Example("autonomous_sequence_high_level", "autonomy/autonomous_sequence_high_level.py",
            (flew(1.0), high_level("takeoff", "define_trajectory", "start_trajectory",
                                   "land"))),
    Example("full_state_setpoint_demo", "autonomy/full_state_setpoint_demo.py",
            (flew(1.0, tol_m=0.2, lands=False),)),
    Example("flying_with_supervisor", "supervisor/flying_with_supervisor.py",
            (flew(1.0), high_level("takeoff", "land"))),
    Example("sbs_swarm", "step-by-step/sbs_swarm.py", (flew(1.0, tol_m=0.15),
                                                        high_level("takeoff", "go_to")),
            worlds=4, timeout_s=120.0),
)
"""The examples cflib's documentation walks through, with what each must show."""


def find(root: Path, suffix: str) -> Path | None:
    hits = sorted(p for p in root.rglob(Path(suffix).name)
                  if p.as_posix().endswith(suffix) and ".git" not in p.parts)
    return hits[0] if hits else None


def _scan_port() -> int | None:
    import socket
    for port in SCAN_PORTS:
        with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as probe:
            try:
                probe.bind(("127.0.0.1", port))
            except OSError:
                continue
            return port
    return None


def _retarget(source: str, uris: list[str]) -> str:
    """The example's radio URI literals replaced, in order, by the worlds' UDP URIs."""
    it = iter(uris)

    def sub(m: re.Match[str]) -> str:
        uri = next(it, None)
        return m.group(0) if uri is None else f"{m.group(1)}{uri}{m.group(1)}"
    return RADIO_URI.sub(sub, source)


def run_example(ex: Example, script: Path, python: str,
                show: bool = False) -> tuple[str, str, float]:
    """(PASS/FAIL, why, seconds); ``show``: print the example's output when it fails."""
    t0 = time.monotonic()
    port = 0
    if ex.scan_range:
        found = _scan_port()
        if found is None:
            return "FAIL", "every UDP scan port 19850-19859 is taken", 0.0
        port = found
    with tempfile.TemporaryDirectory(prefix=f"cflib-{ex.name}-") as tmp:
        work = Path(tmp)
        (work / "cache").mkdir()
        truth = work / "truth.csv"
        args = ["--platform-start", "100000", "--truth-log", str(truth), *ex.world_args]
        with Sitl(args, port=port, count=ex.worlds) as s:
            target = work / script.name
            source = script.read_text()
            if ex.worlds > 1 or (RADIO_URI.search(source) and "uri_from_env" not in source):
                source = _retarget(source, s.uris)
            target.write_text(source)
            env = dict(os.environ, CFLIB_URI=s.uri, PYTHONUNBUFFERED="1")
            proc = subprocess.Popen([python, target.name], cwd=work, env=env, text=True,
                                    stdin=subprocess.PIPE, stdout=subprocess.PIPE,
                                    stderr=subprocess.STDOUT)
            limit = ex.run_for_s if ex.run_for_s is not None else ex.timeout_s
            stopped = False
            try:
                out, _ = proc.communicate(ex.stdin, timeout=limit)
            except subprocess.TimeoutExpired:
                proc.kill()
                out, _ = proc.communicate()
                stopped = True
                if ex.run_for_s is None:
                    s.stop()
                    return "FAIL", f"still running after {limit:.0f} s", time.monotonic() - t0
            s.stop()
            truths = []
            for i in range(ex.worlds):
                path = truth if i == 0 else truth.with_name(f"truth-{i}.csv")
                truths.append(np.loadtxt(path, delimiter=",", skiprows=1, ndmin=2)
                              if path.exists() else np.zeros((0, 23)))
            run = Run(None if stopped else proc.returncode, out, list(s.reports), truths,
                      list(s.uris), stopped)
    for judge in (ran_clean, *ex.judges):
        why = judge(run)
        if why is not None:
            if show:
                print("\n".join(f"    | {line}" for line in out.splitlines()[-40:]))
            starved = next(filter(None, map(realtime_shortfall, run.reports)), None)
            if starved:
                why += f" ({starved})"
            return "FAIL", why, time.monotonic() - t0
    return "PASS", "", time.monotonic() - t0


@dataclass
class Table:
    rows: list[dict[str, Any]] = field(default_factory=list)

    def add(self, name: str, result: str, why: str, seconds: float) -> None:
        self.rows.append({"example": name, "result": result, "why": why,
                          "seconds": round(seconds, 1)})
        print(f"{name:<32} {result:<5} {seconds:6.1f} s  {why}", flush=True)


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("checkout", type=Path, help="a crazyflie-lib-python (or crazyflie-demos) "
                                                "checkout")
    p.add_argument("--only", nargs="+", metavar="NAME", help="run only these examples")
    p.add_argument("--json", type=Path, help="also write the table as JSON here")
    p.add_argument("--show-output", action="store_true",
                   help="print the last 40 lines of a failing example's output")
    p.add_argument("--python", default=sys.executable,
                   help="the interpreter with cflib installed (default: this one)")
    args = p.parse_args(argv)
    if not args.checkout.is_dir():
        print(f"run_cflib_examples: error: {args.checkout}: not a folder", file=sys.stderr)
        return 2
    known = {ex.name for ex in EXAMPLES}
    unknown = sorted(set(args.only or ()) - known)
    if unknown:
        print(f"run_cflib_examples: error: --only {unknown[0]}: not one of "
              f"{', '.join(sorted(known))}", file=sys.stderr)
        return 2
    chosen = [ex for ex in EXAMPLES if not args.only or ex.name in args.only]
    table = Table()
    print(f"{'example':<32} {'':<5} {'time':>8}  why it failed", flush=True)
    for ex in chosen:
        script = find(args.checkout, ex.path)
        if script is None:
            table.add(ex.name, "MISS", f"no {ex.path} under {args.checkout}", 0.0)
            continue
        result, why, seconds = run_example(ex, script, args.python, args.show_output)
        table.add(ex.name, result, why, seconds)
    passed = sum(r["result"] == "PASS" for r in table.rows)
    ran = sum(r["result"] != "MISS" for r in table.rows)
    print(f"{passed}/{ran} passed" + (f", {len(table.rows) - ran} not found"
                                      if ran < len(table.rows) else ""))
    if args.json:
        args.json.write_text(json.dumps(table.rows, indent=2))
    return 0 if passed == ran else 1


if __name__ == "__main__":
    sys.exit(main())
