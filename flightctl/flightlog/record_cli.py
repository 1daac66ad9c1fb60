"""``flightctl logs record --uri URI --vars GROUP.NAME,... [--hz 100] [--duration S] --out FILE``.

Downloads Crazyflie log variables (any in the TOC) to a CSV file; see
``flightctl.link.logrecord`` for the block plan and the file format.
Exit status: 0 recorded (also when stopped with Ctrl-C); 1 the link failed (not reached,
blocks refused, or lost while recording); 2 bad variables, rate or output file.
"""

from __future__ import annotations

import argparse
import json
import sys
from typing import TYPE_CHECKING

if TYPE_CHECKING:  # cflib is imported when the command runs, not when the CLI is built
    from flightctl.link.logrecord import RecordReport

from flightctl.link.options import add_connection_options, cache_dir

EXIT_OK, EXIT_LINK, EXIT_USAGE = 0, 1, 2


def _var_list(text: str) -> list[str]:
    names = [n.strip() for n in text.split(",") if n.strip()]
    if not names:
        raise argparse.ArgumentTypeError("expected GROUP.NAME[,GROUP.NAME...]")
    return names


def add_record_command(logs: argparse._SubParsersAction) -> None:
    """Add ``record`` to the ``logs`` subcommands (dispatch through ``func``)."""
    text = "record Crazyflie log variables (any in the TOC) to a CSV file"
    p = logs.add_parser("record", help=text, description=text + ". Values are stored exactly "
                        "as the firmware reports them; timestamps in seconds.")
    p.add_argument("--uri", required=True, help="radio://... or udp://HOST:PORT")
    p.add_argument("--vars", required=True, type=_var_list, metavar="GROUP.NAME,...",
                   help="comma-separated log variables, e.g. stateEstimate.z,pm.vbat")
    p.add_argument("--hz", type=float, default=100.0,
                   help="sample rate, 100/k Hz for k = 1..100 (default 100)")
    p.add_argument("--duration", type=float, metavar="S",
                   help="seconds to record (default: until Ctrl-C)")
    p.add_argument("--out", required=True, metavar="FILE", help="output CSV file")
    p.add_argument("--meta", choices=("beside", "inline"), default="beside",
                   help="the metadata and the final report: FILE.meta.json beside the CSV (a "
                        "plain CSV for PlotJuggler and pandas; default), or '#' lines in it")
    p.add_argument("--no-progress", action="store_true", help="no progress display")
    p.add_argument("--json", action="store_true", help="print the report as JSON")
    add_connection_options(p)
    p.set_defaults(func=run_record)


def format_report(report: RecordReport) -> list[str]:
    """Human-readable report lines: per block the variables, expected/received/dropped."""
    how = ("link lost" if report.link_error else
           "stopped by Ctrl-C" if report.interrupted else "done")
    lines = [f"{report.out}: {report.rows} rows from {report.uri} in {report.duration_s:.2f} s "
             f"at {report.hz:g} Hz ({how})"]
    for b in report.blocks:
        lines.append(f"  block {b.block} ({b.bytes} B): expected {b.expected}, received "
                     f"{b.received}, dropped {b.dropped}: {', '.join(b.variables)}")
    lines.append(f"  dropped samples in total: {report.dropped}")
    return lines


def run_record(args: argparse.Namespace) -> int:
    """Run ``logs record`` from parsed arguments; returns the exit status."""
    from flightctl.link.crazyflie import LinkError
    from flightctl.link.logrecord import LogPlanError, record

    cache = cache_dir(args)
    try:
        report = record(args.uri, args.vars, args.hz, args.duration, args.out,
                        progress=not args.no_progress, cache_dir=cache, timeout_s=args.timeout,
                        meta_inline=args.meta == "inline")
    except LogPlanError as exc:
        print(f"flightctl: error: {exc}", file=sys.stderr)
        return EXIT_USAGE
    except LinkError as exc:
        print(f"flightctl: error: {exc}", file=sys.stderr)
        return EXIT_LINK
    if args.json:
        print(json.dumps(report.to_dict()))
    else:
        print("\n".join(format_report(report)))
    if report.link_error:
        print(f"flightctl: error: link lost while recording: {report.link_error}",
              file=sys.stderr)
        return EXIT_LINK
    return EXIT_OK
