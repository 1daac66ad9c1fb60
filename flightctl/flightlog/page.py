"""``flightctl logs report FILE``: one page about a flight (PNG or PDF, by the file's suffix).

The summary ``logs show`` gives, beside four plots on the loop's clock with the phases shaded:
the track seen from above (drone and deck estimates, world ENU x / y), the height above the
deck estimate, the horizontal distance to it, and the setpoint's roll and pitch (pitch > 0 nose
down) with the collective thrust on its own axis.
"""

from __future__ import annotations

import textwrap
from pathlib import Path
from typing import Any

import numpy as np

from flightctl.flightlog.recorder import FlightLog
from flightctl.flightlog.report import describe, format_description
from flightctl.plots import shade_phases

FORMATS = (".png", ".pdf")
WRAP = 78   # characters of summary text per line beside the track


def write_report(log: FlightLog, out: str | Path) -> Path:
    """The page for ``log`` in ``out`` (.png or .pdf); ValueError for a log with no ticks or
    another suffix."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    path = Path(out)
    if path.suffix.lower() not in FORMATS:
        raise ValueError(f"{path}: the report is written as .png or .pdf")
    if not log.rows:
        raise ValueError(f"{log.path}: no ticks to report (the flight never started)")
    c = log.columns()
    t = c["t"]
    dx, dy = c["est_x"] - c["platform_x"], c["est_y"] - c["platform_y"]
    fig = plt.figure(figsize=(11.0, 8.5))
    grid = fig.add_gridspec(3, 2, height_ratios=(1.25, 1.0, 1.0), hspace=0.45, wspace=0.25)
    text = fig.add_subplot(grid[0, 0])
    text.axis("off")
    lines = [textwrap.shorten(line, WRAP, placeholder=" ...") if len(line) > WRAP else line
             for line in format_description(describe(log)).splitlines()]
    text.text(0.0, 1.0, "\n".join(lines), va="top", ha="left", family="monospace",
              fontsize=6.5, transform=text.transAxes)
    top = fig.add_subplot(grid[0, 1])
    top.plot(c["platform_x"], c["platform_y"], color="tab:blue", label="deck (estimate)")
    top.plot(c["est_x"], c["est_y"], color="tab:orange", label="drone (estimate)")
    top.set(xlabel="x [m] (world ENU, east)", ylabel="y [m] (north)", title="track from above")
    top.set_aspect("equal", adjustable="datalim")
    top.legend(fontsize=7)
    Curves = list[tuple[np.ndarray, str | None]]
    panels: tuple[tuple[Any, Curves, str, str], ...] = (
        (grid[1, 0], [(c["est_z"] - c["platform_z"], None)], "height above the deck [m]",
         "height: drone - deck estimate"),
        (grid[1, 1], [(np.hypot(dx, dy), None)], "horizontal distance [m]",
         "distance to the deck"),
        (grid[2, 0], [(np.degrees(c["cmd_roll"]), "roll"), (np.degrees(c["cmd_pitch"]), "pitch")],
         "[deg] (pitch > 0: nose down)", "setpoint roll and pitch"),
    )
    for k, (cell, curves, label, title) in enumerate(panels):
        ax = fig.add_subplot(cell)
        shade_phases(ax, t, c["phase"], named=k == 0)
        for y, name in curves:
            ax.plot(t, y, label=name)
        ax.set(xlabel="t [s] (loop clock)", ylabel=label, title=title)
        if k != 1:
            ax.legend(fontsize=6, loc="upper right", ncols=2)
    thrust = fig.add_subplot(grid[2, 1])
    shade_phases(thrust, t, c["phase"])
    thrust.plot(t, c["cmd_thrust_n"], color="tab:red")
    thrust.set(xlabel="t [s] (loop clock)", ylabel="collective thrust [N]",
               title="setpoint thrust")
    h = log.header
    fig.suptitle(f"flightctl flight report: {h.get('mode', '?')} "
                 f"{h.get('scenario') or ''} {log.path.name}".strip(), fontsize=11)
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path
