"""Log benchmark: a real 60 s SITL flight's log, opened in pandas and exported to CSV.

The flight is ``flightctl demo`` with the descent gate held longer than the flight, so the vehicle
takes off and tracks the platform until the loop's duration limit: the log is a real SITL
flight's, not synthetic.
"""

from __future__ import annotations

import statistics
import tempfile
import time
from dataclasses import replace
from pathlib import Path
from typing import Any

from flightctl.flightconfig import FlightConfig
from flightctl.flightlog.export import export_csv
from flightctl.flightlog.recorder import load_dataframe, open_log
from flightctl.fly import demo


def run(flight_s: float = 60.0, repeats: int = 5, out_dir: str | Path | None = None
        ) -> dict[str, Any]:
    """Fly for ``flight_s`` (the descent gate is held longer than that, so the loop tracks
    until its duration limit, then lands in place: a few seconds more), then time
    ``load_dataframe`` (median of ``repeats``) and the CSV export."""
    tmp = tempfile.TemporaryDirectory(prefix="flightctl-logbench-") if out_dir is None else None
    out = Path(tmp.name if tmp else out_dir)  # type: ignore[arg-type]
    try:
        base = FlightConfig()
        cfg = base.with_(mission=replace(base.mission, gate_hold_s=flight_s + 10.0),
                         max_duration_s=flight_s)
        summary = demo("ellipse", 1.0, out, plots=False, cfg=cfg)
        log_path = Path(summary["log"])
        times = []
        rows = 0
        for _ in range(repeats):
            t0 = time.perf_counter()
            df = load_dataframe(log_path)
            times.append(time.perf_counter() - t0)
            rows = len(df)
        t0 = time.perf_counter()
        exported = export_csv(open_log(log_path), out / "ticks.csv")
        export_s = time.perf_counter() - t0
        return {"flight_s": float(df["t"].iloc[-1] - df["t"].iloc[0]), "ticks": rows,
                "landed": summary["landed"], "log_mb": log_path.stat().st_size / 1e6,
                "pandas_open_s": {"median": statistics.median(times), "max": max(times)},
                "csv_rows": exported, "csv_export_s": export_s,
                "one_row_per_tick": exported == rows}
    finally:
        if tmp is not None:
            tmp.cleanup()


def format_report(r: dict[str, Any]) -> str:
    """The human-readable result of :func:`run`."""
    po = r["pandas_open_s"]
    return "\n".join([
        f"flight log of a {r['flight_s']:.1f} s SITL flight ({r['ticks']} ticks, "
        f"{r['log_mb']:.1f} MB MCAP):",
        f"  load_dataframe (pandas): median {po['median']:.3f} s, max {po['max']:.3f} s "
        "(target < 1 s)",
        f"  CSV export: {r['csv_rows']} rows in {r['csv_export_s']:.3f} s; one row per tick: "
        f"{r['one_row_per_tick']}"])
