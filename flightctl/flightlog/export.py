"""``flightctl logs export``: the tick table as CSV (one row per tick), events as JSON lines."""

from __future__ import annotations

import csv
import json
import math
from pathlib import Path

from flightctl.flightlog.recorder import FlightLog


def _cell(v: object) -> str:
    if v is None:
        return ""
    if isinstance(v, float):
        return f"{v:.9g}" if math.isfinite(v) else ""
    return str(v)


def export_csv(log: FlightLog, out: str | Path) -> int:
    """Write one row per tick (header: the log's columns; empty cell: no value); return the
    number of rows. ``pandas.read_csv(out)`` reads it back."""
    path = Path(out)
    path.parent.mkdir(parents=True, exist_ok=True)
    names = list(log.header.get("columns") or [])
    with path.open("w", newline="", encoding="utf-8") as fh:
        w = csv.writer(fh)
        w.writerow(names)
        for row in log.rows:
            w.writerow([_cell(row.get(n)) for n in names])
    return len(log.rows)


def export_events(log: FlightLog, out: str | Path) -> int:
    """Write the events, one JSON object per line; return how many."""
    path = Path(out)
    path.parent.mkdir(parents=True, exist_ok=True)
    with path.open("w", encoding="utf-8") as fh:
        for e in log.events:
            fh.write(json.dumps(e) + "\n")
    return len(log.events)
