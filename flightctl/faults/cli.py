"""``flightctl faults [--only NAME ...] [--json] [--jobs N] [--out DIR]``: run the fault
scenarios (:mod:`flightctl.faults.scenarios`) on the SITL and print a table of scenario,
expected, observed and pass; with ``--json`` exactly
``{"scenarios": [{"name", "expected", "observed", "pass"}...], "passed", "failed"}``.
Exit 1 if any scenario failed. Progress goes to stderr.
"""

from __future__ import annotations

import argparse
import json
import sys
import tempfile
import textwrap
import time
from concurrent.futures import ThreadPoolExecutor, as_completed
from pathlib import Path
from typing import Any

from flightctl.faults.scenarios import Scenario, by_name, log_intact


def run_one(sc: Scenario, out: Path) -> dict[str, Any]:
    """Run and judge one scenario: ``{"name", "expected", "observed", "pass"}``."""
    from flightctl.faults.runner import run_scenario

    try:
        run = run_scenario(sc.name, out, sc.world_args, sc.actions, sc.compute, sc.settle_s,
                           sc.max_duration_s)
        ok, observed = sc.judge(run)
        if run.returncode == 0:  # a station that ended normally must leave its whole log
            log_ok, log_text = log_intact(run)
            ok, observed = ok and log_ok, f"{observed}; {log_text if log_ok else 'NOT ' + log_text}"
        if run.result is None and run.returncode not in (0, -9):
            tail = run.stderr.strip().splitlines()[-1:] or [""]
            observed += f" [station: {tail[0][:200]}]"
    except Exception as exc:  # a runner failure is a failed scenario, never a crash
        ok, observed = False, f"runner error: {type(exc).__name__}: {exc}"
    return {"name": sc.name, "expected": sc.expected, "observed": observed, "pass": bool(ok)}


def run_all(scenarios: list[Scenario], out: Path, jobs: int = 1,
            progress: Any = sys.stderr) -> dict[str, Any]:
    """Run ``scenarios`` (``jobs`` at a time); the JSON document in table order."""
    results: dict[str, dict[str, Any]] = {}
    t0 = time.monotonic()
    with ThreadPoolExecutor(max_workers=max(1, jobs)) as pool:
        futures = {pool.submit(run_one, sc, out): sc for sc in scenarios}
        for fut in as_completed(futures):
            res = fut.result()
            results[res["name"]] = res
            if progress is not None:
                print(f"[{len(results):2d}/{len(scenarios)} {time.monotonic() - t0:5.0f} s] "
                      f"{'PASS' if res['pass'] else 'FAIL'} {res['name']}", file=progress,
                      flush=True)
    rows = [results[sc.name] for sc in scenarios]
    passed = sum(r["pass"] for r in rows)
    return {"scenarios": rows, "passed": passed, "failed": len(rows) - passed}


def format_table(doc: dict[str, Any]) -> str:
    """A plain-text table: scenario, expected, observed, pass (wrapped columns)."""
    widths = (30, 44, 60, 4)
    head = ("scenario", "expected", "observed", "pass")
    lines = ["  ".join(h.ljust(w) for h, w in zip(head, widths, strict=True)),
             "  ".join("-" * w for w in widths)]
    for r in doc["scenarios"]:
        cells = [textwrap.wrap(r["name"], widths[0]) or [""],
                 textwrap.wrap(r["expected"], widths[1]) or [""],
                 textwrap.wrap(r["observed"], widths[2]) or [""],
                 ["PASS" if r["pass"] else "FAIL"]]
        for i in range(max(len(c) for c in cells)):
            lines.append("  ".join((c[i] if i < len(c) else "").ljust(w)
                                   for c, w in zip(cells, widths, strict=True)).rstrip())
    lines.append(f"\n{doc['passed']} passed, {doc['failed']} failed")
    return "\n".join(lines)


def cmd_faults(args: argparse.Namespace) -> int:
    try:
        scenarios = by_name(args.only)
    except KeyError as exc:
        print(f"flightctl faults: error: {exc.args[0]}", file=sys.stderr)
        return 2
    out = Path(args.out) if args.out else Path(tempfile.mkdtemp(prefix="flightctl-faults-"))
    doc = run_all(scenarios, out, args.jobs)
    if args.json:
        print(json.dumps(doc, indent=2))
    else:
        print(format_table(doc))
        print(f"(run directories: {out})")
    return 0 if doc["failed"] == 0 else 1


def register(sub: Any) -> None:
    """Add ``faults`` to the ``flightctl`` subcommands."""
    p = sub.add_parser("faults", help="run the fault scenarios on the SITL and judge them",
                       description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--only", action="append", metavar="NAME",
                   help="run only this scenario (repeatable)")
    p.add_argument("--json", action="store_true", help="print the JSON document")
    p.add_argument("--jobs", type=int, default=1,
                   help="scenarios run at once (default 1: on a loaded machine two SITL worlds "
                        "and two ground stations starve each other, and every station's "
                        "loop runs on the same CPU, FlightConfig.realtime.one_cpu)")
    p.add_argument("--out", help="keep each run's files here (default: a temporary directory)")
    p.set_defaults(func=cmd_faults)
