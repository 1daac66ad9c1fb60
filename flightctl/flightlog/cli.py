"""`flightctl logs ...`: look at, export, plot and download flight logs."""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path
from typing import TYPE_CHECKING

from flightctl.errors import ConfigError
from flightctl.flightlog.record_cli import add_record_command
from flightctl.flightlog.usd_cli import add_usd_command

if TYPE_CHECKING:
    from flightctl.flightlog.recorder import FlightLog


def register(sub: argparse._SubParsersAction) -> None:
    """Add the ``logs`` command group to the top-level parser."""
    p = sub.add_parser("logs", help="flight logs: list, show, export, plot, record, usd")
    logs = p.add_subparsers(dest="logs_command", required=True)
    # One line per command module (each adds its own sub-parser and func):
    add_record_command(logs)
    add_usd_command(logs)
    _add_view_commands(logs)


def _add_view_commands(logs: argparse._SubParsersAction) -> None:
    q = logs.add_parser("list", help="the flight logs (*.mcap) under DIR, newest first")
    q.add_argument("dir", nargs="?", default="out")
    q.add_argument("--json", action="store_true")
    q.set_defaults(func=cmd_list)
    q = logs.add_parser("show", help="summarise a flight: phases, landing, safety, timing")
    q.add_argument("file")
    q.add_argument("--json", action="store_true")
    q.set_defaults(func=cmd_show)
    q = logs.add_parser("export", help="the tick table as CSV, one row per tick")
    q.add_argument("file")
    q.add_argument("--csv", required=True, metavar="OUT")
    q.add_argument("--events", metavar="OUT", help="also the events as JSON lines")
    q.set_defaults(func=cmd_export)
    q = logs.add_parser("report", help="one page about a flight: the summary and the key "
                                       "plots, phases shaded (PNG or PDF)")
    q.add_argument("file")
    q.add_argument("--out", default=None,
                   help="the page, .png or .pdf (default: <file>_report.png)")
    q.set_defaults(func=cmd_report)
    q = logs.add_parser("plot", help="the paper's figures and a landing close-up as PNG")
    q.add_argument("file")
    q.add_argument("--out", default=None, help="directory (default: <file>_plots)")
    q.set_defaults(func=cmd_plot)


def _open(path: str) -> FlightLog:
    from flightctl.flightlog.recorder import open_log

    return open_log(path)


def cmd_list(args: argparse.Namespace) -> int:
    from flightctl.flightlog.report import list_logs

    if not Path(args.dir).exists():
        print(f"flightctl logs list: no such directory {args.dir}", file=sys.stderr)
        return 2
    rows = list_logs(args.dir)
    if args.json:
        print(json.dumps(rows))
        return 0
    if not rows:
        print(f"no flight logs (*.mcap) under {args.dir}")
    for r in rows:
        if "error" in r:
            print(f"{r['file']}: unreadable: {r['error']}")
            continue
        landed = {True: "landed", False: "not landed", None: "-"}[r["landed"]]
        print(f"{r['file']}  {r['mode']:<8} {r['scenario'] or '-':<10} {r['ticks']:>6} ticks "
              f"{r['duration_s']:7.2f} s  {r['final_phase'] or '-':<12} {landed}"
              + ("" if r["condition"] == "complete" else f"  ({r['condition']})"))
    return 0


def cmd_show(args: argparse.Namespace) -> int:
    from flightctl.flightlog.report import describe, format_description

    d = describe(_open(args.file))
    print(json.dumps(d) if args.json else format_description(d))
    return 0


def cmd_export(args: argparse.Namespace) -> int:
    from flightctl.flightlog.export import export_csv, export_events

    log = _open(args.file)
    n = export_csv(log, args.csv)
    print(f"{args.csv}: {n} rows (one per tick)")
    if args.events:
        m = export_events(log, args.events)
        print(f"{args.events}: {m} events")
    return 0


def cmd_report(args: argparse.Namespace) -> int:
    from flightctl.flightlog.page import FORMATS, write_report

    out = Path(args.out) if args.out else Path(args.file).with_name(
        Path(args.file).stem + "_report.png")
    if out.suffix.lower() not in FORMATS:
        raise ConfigError(f"--out: the report is written as .png or .pdf, got {out}")
    log = _open(args.file)
    if not log.rows:
        raise ConfigError(f"{args.file}: no ticks to report (the flight never started)")
    print(write_report(log, out))
    return 0


def cmd_plot(args: argparse.Namespace) -> int:
    from flightctl.flightlog.plots import plot_log

    out = Path(args.out) if args.out else Path(args.file).with_suffix("").with_name(
        Path(args.file).stem + "_plots")
    files = plot_log(_open(args.file), out)
    for f in files:
        print(f)
    return 0
