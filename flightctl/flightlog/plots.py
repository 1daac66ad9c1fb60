"""``flightctl logs plot``: the paper's figures and a landing close-up from any flight log."""

from __future__ import annotations

import math
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt
import numpy as np
from matplotlib.patches import Rectangle

from flightctl.flightlog.recorder import FlightLog, plot_arrays
from flightctl.plots import ATTITUDE_INPUTS, MOTOR_INPUTS, tracking_figures

LANDING_PHASES = ("DESCEND", "TOUCHDOWN", "LANDED")
LEAD_IN_S = 2.0   # the close-up starts this long before DESCEND


def deck_frame(cols: dict[str, np.ndarray]) -> tuple[np.ndarray, np.ndarray]:
    """The vehicle relative to the deck, in the deck frame, per tick: (offset (n, 2), height).

    The deck's heading psi is its velocity's direction (held while it stands still); with
    r = p_vehicle - p_deck (world ENU), the deck-frame offset is
    d = [cos psi r_x + sin psi r_y, -sin psi r_x + cos psi r_y] (x forward along the deck's
    length, y to its left) and the height is r_z.
    """
    rx = cols["est_x"] - cols["platform_x"]
    ry = cols["est_y"] - cols["platform_y"]
    rz = cols["est_z"] - cols["platform_z"]
    vx, vy = cols["platform_vx"], cols["platform_vy"]
    psi = np.zeros_like(rx)
    last = 0.0
    for k in range(len(psi)):
        if math.isfinite(vx[k]) and math.isfinite(vy[k]) and math.hypot(vx[k], vy[k]) > 0.05:
            last = math.atan2(vy[k], vx[k])
        psi[k] = last
    c, s = np.cos(psi), np.sin(psi)
    return np.column_stack([c * rx + s * ry, -s * rx + c * ry]), rz


def landing_closeup(log: FlightLog, out: Path) -> Path | None:
    """Top view of the last approach in the deck frame with the deck's outline, and the
    height and offset against time; None when the flight never descended."""
    cols = log.columns()
    t, phase = cols["t"], cols["phase"]
    descending = np.flatnonzero(np.isin(phase, LANDING_PHASES))
    if descending.size == 0:
        return None
    t0 = t[descending[0]] - LEAD_IN_S
    sel = (t >= t0) & np.isfinite(cols["platform_x"]) & np.isfinite(cols["est_x"])
    if not np.any(sel):
        return None
    offset, height = deck_frame(cols)
    cfg = log.header.get("config") or {}
    length = float(cfg.get("deck_length_m", 0.20))
    width = float(cfg.get("deck_width_m", 0.10))

    fig, (top, side) = plt.subplots(1, 2, figsize=(11, 4.5))
    top.add_patch(Rectangle((-length * 50, -width * 50), length * 100, width * 100, fill=False,
                            lw=1.5,
                            ec="k", label=f"deck {length * 100:.0f} x {width * 100:.0f} cm"))
    near = sel & (t >= t[descending[0]])   # the top view: from DESCEND on
    sc = top.scatter(offset[near, 0] * 100, offset[near, 1] * 100, c=height[near] * 100, s=5,
                     cmap="viridis")
    span = max(0.75 * length, float(np.nanmax(np.abs(offset[near]))) if near.any() else 0.0)
    top.set_xlim(-span * 100, span * 100)
    top.set_ylim(-span * 100, span * 100)
    fig.colorbar(sc, ax=top, label="height above deck [cm]")
    td = (log.summary or {}).get("touchdown_offset_m")
    if td:
        src = (log.summary or {}).get("touchdown_source") or "touchdown"
        top.plot(td[0] * 100, td[1] * 100, "rx", ms=10, mew=2, label=f"touchdown ({src})")
    top.set_xlabel("deck x [cm] (forward)")
    top.set_ylabel("deck y [cm] (left)")
    top.set_aspect("equal")
    top.set_title("Landing close-up from DESCEND, deck frame")
    top.legend(fontsize=8, loc="upper right")

    ts = t[sel]
    side.plot(ts, height[sel] * 100, "k", lw=1.2, label="height above deck")
    side.plot(ts, offset[sel, 0] * 100, "C0", lw=1, label="offset x (forward)")
    side.plot(ts, offset[sel, 1] * 100, "C1", lw=1, label="offset y (left)")
    for i, (name, color) in enumerate(zip(LANDING_PHASES, ("0.9", "0.8", "0.7"),
                                          strict=True)):
        idx = np.flatnonzero(sel & (phase == name))
        if idx.size:
            side.axvspan(t[idx[0]], t[idx[-1]], color=color, alpha=0.6, lw=0)
            side.text(t[idx[0]], 0.98 - 0.05 * i, name, fontsize=7, va="top",
                      transform=side.get_xaxis_transform())
    side.axhline(0, color="0.5", lw=0.6)
    side.set_xlabel("t [s]")
    side.set_ylabel("height / offset to the deck centre [cm]")
    side.set_title(f"From {LEAD_IN_S:g} s before DESCEND: height and offset, deck frame")
    side.legend(fontsize=8)
    path = out / "landing_closeup.png"
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def log_inputs(header: dict[str, object]) -> str:
    """What the log's u columns hold: the attitude model's input when the flight planned on
    it (attitude actuation with the attitude control model), else motor commands."""
    flown = header.get("actuation")   # a lock-step log says what it flew
    if isinstance(flown, str):
        return ATTITUDE_INPUTS if flown.startswith("attitude") else MOTOR_INPUTS
    cfg = header.get("config") or {}
    assert isinstance(cfg, dict)
    attitude = cfg.get("actuation") == "attitude" and cfg.get("control_model", "attitude") \
        == "attitude"
    return ATTITUDE_INPUTS if attitude else MOTOR_INPUTS


def plot_log(log: FlightLog, out_dir: str | Path) -> list[Path]:
    """The paper's figures (path, u and du, position and velocity errors, compute time) and,
    when the flight descended, the landing close-up; PNG files in ``out_dir``."""
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    if not log.rows:
        raise ValueError(f"{log.path}: no ticks to plot")
    h = log.header
    title = " ".join(str(x) for x in (h.get("mode", ""), h.get("scenario") or "") if x)
    files = tracking_figures(plot_arrays(log.columns()), out, title or log.path.stem,
                             inputs=log_inputs(h))
    closeup = landing_closeup(log, out)
    if closeup is not None:
        files.append(closeup)
    return files
