"""The paper's figures from a run's per-tick arrays, as PNG files (matplotlib, no display)."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt
import numpy as np

AXES = ("x", "y", "z")
MOTOR_INPUTS = "motors"
ATTITUDE_INPUTS = "attitude"
"""What a run's u holds: motor commands m1..m4 (normalised 0..1; the motor-level MPC), or the
attitude model's input w = [roll_c, pitch_c (rad), a_z (m/s^2)] (u4 unused)."""


PHASE_COLOURS = {"PREFLIGHT": "#eeeeee", "TAKEOFF": "#dde8f5", "APPROACH": "#e3f1e0",
                 "DESCEND": "#fdf0d5", "TOUCHDOWN": "#fbe0d0", "LANDED": "#e8e0f0",
                 "ABORT": "#f8d0d0", "LAND_IN_PLACE": "#f8d0d0", "HOLD": "#f0f0c8"}


def shade_phases(ax: Any, t: np.ndarray, phase: np.ndarray | None,
                 named: bool = False) -> None:
    """The mission's phases as bands behind the curves of a time plot (``named``: in the
    legend, once each). No-op for a run without phases (a tracking run)."""
    if phase is None or not len(t):
        return
    seen: set[str] = set()
    start = 0
    for k in range(1, len(t) + 1):
        if k == len(t) or phase[k] != phase[start]:
            name = str(phase[start])
            ax.axvspan(float(t[start]), float(t[k - 1]), zorder=0, lw=0,
                       color=PHASE_COLOURS.get(name, "#f4f4f4"),
                       label=name if named and name not in seen else None)
            seen.add(name)
            start = k


def _save(fig: plt.Figure, out: Path, name: str) -> Path:
    path = out / name
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def tracking_figures(a: dict[str, np.ndarray], out_dir: str | Path, title: str,
                     ts_s: float = 0.01, inputs: str = MOTOR_INPUTS) -> list[Path]:
    """Path, u and du (``inputs``: what u holds, :data:`ATTITUDE_INPUTS`), position error,
    velocity error and compute time per tick; with ``a["phase"]`` (a flight) the time plots
    shade the mission's phases."""
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    t = a["t"]
    files = []

    fig, ax = plt.subplots(figsize=(6, 5))
    ax.plot(a["target_pos"][:, 0], a["target_pos"][:, 1], "k--", lw=1.2, label="platform")
    ax.plot(a["pos"][:, 0], a["pos"][:, 1], "C0", lw=1.5, label="quadrotor")
    if "meas_pos" in a and not np.allclose(a["meas_pos"], a["pos"], equal_nan=True):
        ax.plot(a["meas_pos"][:, 0], a["meas_pos"][:, 1], ".", color="goldenrod", ms=1.5,
                alpha=0.4, label="measured (telemetry)")
    ax.plot(*a["pos"][0, :2], "o", color="C0", label="quadrotor start")
    ax.set_xlabel("x [m] (east)")
    ax.set_ylabel("y [m] (north)")
    ax.set_aspect("equal", adjustable="datalim")
    ax.set_title(f"Path: {title}")
    legend = ax.legend()
    for handle in legend.legend_handles:   # the faint 1.5 pt dots, legible in the legend
        if handle is not None:
            handle.set_alpha(1.0)
            if hasattr(handle, "set_markersize"):
                handle.set_markersize(6)
    files.append(_save(fig, out, "path.png"))
    files.append(_control_figure(a, out, title, inputs))

    for key, name, unit, fname in (("pos", "Position error", "m", "position_error.png"),
                                   ("vel", "Velocity error", "m/s", "velocity_error.png")):
        ref = a["target_pos"] if key == "pos" else a["target_vel"]
        err = a[key] - ref
        fig, ax = plt.subplots(figsize=(7, 4))
        shade_phases(ax, t, a.get("phase"), named=True)
        for i in range(3):
            ax.plot(t, err[:, i], lw=1, label=AXES[i])
        ax.plot(t, np.linalg.norm(err, axis=1), "k", lw=1.2, label="|e|")
        ax.axhline(0.0, color="0.6", lw=0.6)
        ax.set_xlabel("t [s]")
        ax.set_ylabel(f"quadrotor - target [{unit}], world ENU")
        ax.set_title(f"{name}: {title}")
        ax.legend(ncol=4, fontsize=7)
        files.append(_save(fig, out, fname))

    fig, ax = plt.subplots(figsize=(7, 3.5))
    shade_phases(ax, t, a.get("phase"))
    ax.plot(t, a["compute_ms"], lw=0.8, label="controller tick")
    ax.plot(t, a["solve_ms"], lw=0.8, label="QP update + solve")
    ax.axhline(ts_s * 1e3, color="r", lw=1, ls="--", label="deadline (Ts)")
    ax.set_yscale("log")
    ax.set_xlabel("t [s]")
    ax.set_ylabel("time [ms]")
    ax.set_title(f"Computation time per tick: {title}")
    ax.legend()
    files.append(_save(fig, out, "compute_time.png"))
    return files


def _control_figure(a: dict[str, np.ndarray], out: Path, title: str, inputs: str) -> Path:
    """u and du per tick with the names and units of what u holds."""
    t = a["t"]
    if inputs == ATTITUDE_INPUTS:
        fig, (a1, a2, a3) = plt.subplots(3, 1, figsize=(7, 6.5), sharex=True)
        for ax in (a1, a2, a3):
            shade_phases(ax, t, a.get("phase"))
        for i, (name, sign) in enumerate((("roll_c", "+ right side down"),
                                          ("pitch_c", "+ nose down"))):
            a1.plot(t, np.degrees(a["u"][:, i]), lw=1, label=f"{name} ({sign})")
            a3.plot(t, np.degrees(a["du"][:, i]), lw=1, label=f"d{name} [deg]")
        a1.set_ylabel("attitude\ncommand [deg]")
        a1.legend(ncol=2, fontsize=8)
        a2.plot(t, a["u"][:, 2], "C2", lw=1, label="a_z")
        a2.set_ylabel("vertical acc. command\n[m/s^2], up +")
        twin = a3.twinx()
        twin.plot(t, a["du"][:, 2], "C2", lw=1, label="da_z [m/s^2]")
        twin.set_ylabel("da_z per tick [m/s^2]")
        a3.set_ylabel("d(roll, pitch) per tick [deg]")
        a3.set_xlabel("t [s]")
        a3.legend(fontsize=8, loc="upper left")
        twin.legend(fontsize=8, loc="upper right")
        a1.set_title(f"Attitude-model input w = [roll_c, pitch_c, a_z]: {title}")
    else:
        fig, (a1, a2) = plt.subplots(2, 1, figsize=(7, 5), sharex=True)
        for ax in (a1, a2):
            shade_phases(ax, t, a.get("phase"))
        for i in range(4):
            a1.plot(t, a["u"][:, i], lw=1, label=f"m{i + 1}")
            a2.plot(t, a["du"][:, i], lw=1, label=f"m{i + 1}")
        a1.set_ylabel("motor command\n(normalised, 0..1)")
        a2.set_ylabel("du per tick")
        a2.set_xlabel("t [s]")
        a1.legend(ncol=4, fontsize=8)
        a1.set_title(f"Control action (motor commands): {title}")
    return _save(fig, out, "control.png")


def heatmap(values: np.ndarray, xs: np.ndarray, ys: np.ndarray, xlabel: str, ylabel: str,
            title: str, path: Path, log: bool = True) -> Path:
    """A (len(ys), len(xs)) grid of a metric as a heatmap (Figs. 2-3 of the paper)."""
    from matplotlib.colors import LogNorm

    fig, ax = plt.subplots(figsize=(6.5, 4.5))
    finite = values[np.isfinite(values) & (values > 0)]
    norm = LogNorm(vmin=finite.min(), vmax=finite.max()) if log and finite.size else None
    mesh = ax.pcolormesh(xs, ys, np.ma.masked_invalid(values), shading="nearest", norm=norm,
                         cmap="viridis")
    fig.colorbar(mesh, ax=ax)
    if finite.size:
        i, j = np.unravel_index(np.nanargmin(np.where(np.isfinite(values), values, np.inf)),
                                values.shape)
        ax.plot(xs[j], ys[i], "r*", ms=12, label=f"min at Q1={xs[j]:.0f}, Q2={ys[i]:.2f}")
        ax.legend(loc="upper right", fontsize=8)
    ax.set_xlabel(xlabel)
    ax.set_ylabel(ylabel)
    ax.set_title(title)
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path
