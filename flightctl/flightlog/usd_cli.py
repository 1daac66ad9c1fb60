"""`flightctl logs usd FILE [--csv OUT] [--json]`: summarise or export a Crazyflie uSD-deck log.

Exit codes: 0 ok, 1 the CSV could not be written, 2 the log is missing or malformed.
"""

from __future__ import annotations

import argparse
import csv
import json
import re
import sys
from pathlib import Path
from typing import Any

import numpy as np

from flightctl.flightlog.usd import TIME_KEY, EventType, UsdFormatError, UsdLog, read_usd

EXIT_OK = 0
EXIT_FAILED = 1
EXIT_USAGE = 2


def add_usd_command(logs: argparse._SubParsersAction) -> None:
    """Add ``usd`` to the ``flightctl logs`` sub-commands."""
    p = logs.add_parser("usd", help="decode a Crazyflie uSD-card deck binary log")
    p.add_argument("file", type=Path, help="the log file from the card (e.g. log00)")
    p.add_argument("--csv", type=Path, metavar="OUT",
                   help="write CSV: OUT itself for one event type, else OUT-stem_<event>.csv each")
    p.add_argument("--json", action="store_true", help="print the summary as JSON")
    p.set_defaults(func=cmd_usd)


def _event_summary(log: UsdLog, et: EventType) -> dict[str, Any]:
    t = log.events[et.name][TIME_KEY]
    n = len(t)
    span = float(t[-1] - t[0]) if n else 0.0
    return {
        "id": et.event_id,
        "name": et.name,
        "fixed_frequency": et.is_fixed_frequency,
        "variables": [{"name": v.name, "type": v.type_code} for v in et.variables],
        "count": n,
        "t_start_s": float(t[0]) if n else None,
        "t_end_s": float(t[-1]) if n else None,
        "rate_hz": (n - 1) / span if n >= 2 and span > 0 else None,
    }


def usd_summary(path: Path, log: UsdLog) -> dict[str, Any]:
    """Version, CRC, overall time span and per-event-type counts and mean rates."""
    types = [_event_summary(log, et) for et in log.event_types.values()]
    starts = [e["t_start_s"] for e in types if e["count"]]
    ends = [e["t_end_s"] for e in types if e["count"]]
    return {
        "file": str(path),
        "version": log.version,
        "crc": f"0x{log.crc:08X}",
        "records": sum(e["count"] for e in types),
        "t_start_s": min(starts) if starts else None,
        "t_end_s": max(ends) if ends else None,
        "duration_s": max(ends) - min(starts) if starts else 0.0,
        "event_types": types,
    }


def _print_summary(s: dict[str, Any]) -> None:
    print(f"{s['file']}: uSD log version {s['version']}, CRC {s['crc']} ok, "
          f"{s['records']} records, {len(s['event_types'])} event types")
    if s["t_start_s"] is not None:
        print(f"time since boot {s['t_start_s']:.6f} .. {s['t_end_s']:.6f} s "
              f"({s['duration_s']:.3f} s)")
    for e in s["event_types"]:
        rate = f"{e['rate_hz']:.1f} Hz" if e["rate_hz"] is not None else "-"
        names = ", ".join(f"{v['name']}({v['type']})" for v in e["variables"])
        print(f"  0x{e['id']:04X} {e['name']}: {e['count']} records, {rate}; {names}")


def _slug(name: str) -> str:
    return re.sub(r"[^A-Za-z0-9_.-]", "_", name) or "event"


def csv_paths(out: Path, log: UsdLog) -> dict[str, Path]:
    """Event name -> CSV path: ``out`` for a single event type, else ``<stem>_<event>.csv``."""
    names = [et.name for et in log.event_types.values()]
    if len(names) == 1:
        return {names[0]: out}
    return {n: out.with_name(f"{out.stem}_{_slug(n)}.csv") for n in names}


def _column_text(values: np.ndarray) -> list[str]:
    if values.dtype.kind == "f":
        return [str(v) for v in values]  # shortest repr of the logged float width
    return [str(v) for v in values.tolist()]


def write_event_csv(path: Path, columns: dict[str, np.ndarray]) -> int:
    """One row per record, first column ``t_s`` (seconds since boot, µs resolution)."""
    names = list(columns)
    text = [[f"{t:.6f}" for t in columns[TIME_KEY].tolist()]]
    text += [_column_text(columns[n]) for n in names[1:]]
    with path.open("w", newline="") as f:
        w = csv.writer(f)
        w.writerow(names)
        w.writerows(zip(*text, strict=True))
    return len(text[0])


def cmd_usd(args: argparse.Namespace) -> int:
    try:
        log = read_usd(args.file)
    except (OSError, UsdFormatError) as exc:
        reason = exc.strerror if isinstance(exc, OSError) and exc.strerror else exc
        print(f"flightctl logs usd: {args.file}: {reason}", file=sys.stderr)
        return EXIT_USAGE
    summary = usd_summary(args.file, log)
    if args.csv is not None:
        written: dict[str, str] = {}
        try:
            for name, path in csv_paths(args.csv, log).items():
                write_event_csv(path, log.events[name])
                written[name] = str(path)
        except OSError as exc:
            print(f"flightctl logs usd: cannot write CSV: {exc}", file=sys.stderr)
            return EXIT_FAILED
        summary["csv"] = written
    if args.json:
        print(json.dumps(summary))
        return EXIT_OK
    _print_summary(summary)
    for name, path in summary.get("csv", {}).items():
        print(f"wrote {path} ({log.count(name)} rows of {name})")
    return EXIT_OK
