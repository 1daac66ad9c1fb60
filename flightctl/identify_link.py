"""Identify the closed onboard attitude loop of the vehicle actually flown, over the link.

The manoeuvre (a Crazyflie with a positioning system, or a SITL): the firmware's own
position controller holds a hover at ``hover_z_m`` (hover setpoints); the collective it needs
there is read from ``stabilizer.thrust``; then roll and pitch steps of +-``step_deg`` are
flown as attitude setpoints at that thrust for ``step_s`` each, between 0.3 s of level
attitude setpoints before (so the firmware's PID reset on the mode change is not part of the
step) and ``step_s`` of level setpoints after (the return is fitted too), the hover setpoint
taking over again between steps; finally the firmware lands it (hover setpoints down to the
floor, then stop). The estimate's roll/pitch against the command, sampled at the telemetry rate, is
fitted per step with a first order plus dead time and a DC gain k:

    y'(t) = (k u(t - d) - y(t)) / tau

once with k = 1 (the model the MPC plans with: ``tau_s``, ``dead_time_s``, what
``fly --attitude-loop FILE`` loads) and once with k free (``with_gain``, to see how far the
loop's gain is from 1); the medians over the steps are written as JSON.
"""

from __future__ import annotations

import json
import math
import statistics
import threading
import time
from dataclasses import asdict, dataclass, replace
from pathlib import Path
from typing import Any

import numpy as np
from scipy.optimize import least_squares

from flightctl.control.attitude_mpc import AttitudeLoopModel
from flightctl.errors import ConfigError
from flightctl.identify import simulate_first_order
from flightctl.link.crazyflie import CrazyflieLink
from flightctl.vehicle import Vehicle

RATE_HZ = 100.0
LEVEL_LEAD_S = 0.3


@dataclass(frozen=True)
class LoopFit:
    tau_s: float
    dead_time_s: float
    gain: float
    rms_rad: float


@dataclass(frozen=True)
class IdentifyConfig:
    hover_z_m: float = 0.5
    step_deg: float = 8.0
    step_s: float = 0.5
    settle_s: float = 1.5
    takeoff_s: float = 3.0
    repeats: int = 2

    def __post_init__(self) -> None:
        checks = [("hover height", self.hover_z_m, 0.2, 2.0), ("step", self.step_deg, 2.0, 15.0),
                  ("step duration", self.step_s, 0.15, 1.0),
                  ("settle time", self.settle_s, 0.5, 5.0), ("repeats", self.repeats, 1, 10)]
        for name, value, lo, hi in checks:
            if not (isinstance(value, int | float) and lo <= value <= hi):
                raise ConfigError(f"identify: {name} must be within [{lo}, {hi}], got {value}")


def step_response(t: np.ndarray, switches: list[tuple[float, float]], u0: float,
                  tau: float, dead: float, k: float, y0: float) -> np.ndarray:
    """y at times ``t`` of y' = (k u(t - d) - y) / tau for a piecewise-constant command: u0
    before the window, then a jump of du at each (time, du) of ``switches``; exact, so it is
    smooth in d and tau (sampling the command on a grid would make d a staircase):

        y(t) = k u0 + (y0 - k u0) e^{-(t - t0)/tau}
               + sum_j k du_j (1 - e^{-(t - s_j - d)/tau}) H(t - s_j - d)"""
    t0 = t[0]
    y = k * u0 + (y0 - k * u0) * np.exp(-(t - t0) / tau)
    for s_j, du in switches:
        lag = t - s_j - dead
        y = y + np.where(lag > 0, k * du * (1.0 - np.exp(-np.maximum(lag, 0.0) / tau)), 0.0)
    return y


def fit_with_gain(t: np.ndarray, u: Any, y: np.ndarray, free_gain: bool = True
                  ) -> LoopFit:
    """Least-squares (tau, d, k) of the module docstring's model on one step window; with
    ``free_gain`` False k = 1 (the MPC's attitude model has unity gain). ``u`` is the
    command sampled at ``t``, or (u0, switches) of :func:`step_response` (exact times)."""
    def residual(p: np.ndarray) -> np.ndarray:
        k = p[2] if free_gain else 1.0
        if isinstance(u, tuple):
            return step_response(t, u[1], u[0], p[0], p[1], k, y[0]) - y
        return simulate_first_order(t, k * u, p[0], p[1], y[0]) - y

    sol = least_squares(residual, x0=[0.12, 0.02, 1.0],
                        bounds=([0.01, 0.0, 0.3], [1.0, 0.2, 2.0]))
    r = residual(sol.x)
    return LoopFit(float(sol.x[0]), float(sol.x[1]), float(sol.x[2]) if free_gain else 1.0,
                   float(np.sqrt(np.mean(r * r))))


class _Thrust:
    """The firmware's collective command while it hovers (``stabilizer.thrust``)."""

    def __init__(self, link: CrazyflieLink) -> None:
        from cflib.crazyflie.log import LogConfig

        assert link.cf is not None
        self.samples: list[float] = []
        self._lock = threading.Lock()
        self.config = LogConfig("flightctl_identify", period_in_ms=10)
        self.config.add_variable("stabilizer.thrust", "float")
        link.cf.log.add_config(self.config)
        if not self.config.valid:
            raise ConfigError(f"{link.uri}: the firmware has no stabilizer.thrust log variable")
        self.config.data_received_cb.add_callback(self._on)
        self.config.start()

    def _on(self, _ms: int, data: dict[str, float], _cfg: object) -> None:
        with self._lock:
            self.samples.append(float(data["stabilizer.thrust"]))

    def recent(self, n: int) -> float:
        with self._lock:
            tail = self.samples[-n:]
        if not tail:
            raise ConfigError("identify: no stabilizer.thrust samples arrived while hovering")
        return float(statistics.median(tail))


def _stream(seconds: float, send: Any, record: Any) -> None:
    t_end = time.monotonic() + seconds
    next_t = time.monotonic()
    while time.monotonic() < t_end:
        send()
        record()
        next_t += 1.0 / RATE_HZ
        time.sleep(max(0.0, next_t - time.monotonic()))


def identify(uri: str, vehicle: Vehicle, cfg: IdentifyConfig,
             progress: Any = print) -> dict[str, Any]:
    """Fly the manoeuvre (module docstring) and return the fit with its per-step details."""
    link = CrazyflieLink(uri, vehicle)
    link.connect()
    try:
        return _fly(link, cfg, progress)
    finally:
        if link.cf is not None:
            for _ in range(5):      # setpoints are not acknowledged: more than one stop
                link.cf.commander.send_stop_setpoint()
        link.shutdown()


def _fly(link: CrazyflieLink, cfg: IdentifyConfig, progress: Any) -> dict[str, Any]:
    cf = link.cf
    assert cf is not None
    thrust_log = _Thrust(link)
    # Commands as sent and samples as received (deduplicated by the firmware's clock), both
    # on the ground's monotonic clock: the fitted dead time is the one the station sees.
    commands: list[tuple[float, int, float]] = [(time.monotonic(), 0, 0.0)]
    samples: dict[int, tuple[float, float, float]] = {}
    axis_cmd = [0, 0.0]

    def record() -> None:
        state, _ = link.latest()
        if state is not None and state.fw_ms not in samples:
            r, p, _y = state.euler
            samples[state.fw_ms] = (state.rx_s, r, p)

    def hover(z: float) -> Any:
        return lambda: cf.commander.send_hover_setpoint(0.0, 0.0, 0.0, z)

    progress(f"identify: taking off to {cfg.hover_z_m:.2f} m on the firmware's position "
             f"controller")
    link.unlock_thrust()
    for k in range(int(cfg.takeoff_s * RATE_HZ)):
        z = cfg.hover_z_m * min(1.0, (k + 1) / (0.6 * cfg.takeoff_s * RATE_HZ))
        cf.commander.send_hover_setpoint(0.0, 0.0, 0.0, z)
        record()
        time.sleep(1.0 / RATE_HZ)
    state, _ = link.latest()
    if state is None or abs(state.pos[2] - cfg.hover_z_m) > 0.15:
        raise ConfigError(f"identify: the vehicle did not reach the hover height "
                          f"({'no telemetry' if state is None else f'z = {state.pos[2]:.2f} m'}"
                          f"); it needs a positioning system for the firmware's hover")
    hover_cmd = thrust_log.recent(100)
    progress(f"identify: hovering, thrust command {hover_cmd:.0f}; "
             f"{4 * cfg.repeats} steps of {cfg.step_deg:g} deg")
    windows: list[tuple[int, float, float]] = []   # axis, start, end (monotonic)
    step = math.radians(cfg.step_deg)
    for _ in range(cfg.repeats):
        for axis in (0, 1):
            for sign in (1.0, -1.0):
                _stream(cfg.settle_s, hover(cfg.hover_z_m), record)
                # Level attitude setpoints first: the firmware resets its PIDs on the mode
                # change, which must not fall into the step (in flight the mode never changes).
                level = hover_cmd
                _stream(LEVEL_LEAD_S,
                        lambda c=level: cf.commander.send_setpoint(0.0, 0.0, 0.0, int(c)), record)
                t0 = time.monotonic()
                axis_cmd[:] = [axis, sign * step]
                commands.append((t0, axis, sign * step))
                roll, pitch = (sign * step, 0.0) if axis == 0 else (0.0, sign * step)
                thrust = hover_cmd / math.cos(step)

                def send(r: float = roll, p: float = pitch, c: float = thrust) -> None:
                    cf.commander.send_setpoint(math.degrees(r), math.degrees(p), 0.0, int(c))
                _stream(cfg.step_s, send, record)
                axis_cmd[:] = [axis, 0.0]
                commands.append((time.monotonic(), axis, 0.0))
                _stream(cfg.step_s,
                        lambda c=level: cf.commander.send_setpoint(0.0, 0.0, 0.0, int(c)), record)
                # The window ends before the hover setpoint's position controller takes over.
                windows.append((axis, t0 - 0.1, time.monotonic()))
    _stream(cfg.settle_s, hover(cfg.hover_z_m), record)
    progress("identify: landing on the firmware's position controller")
    for k in range(int(2.0 * RATE_HZ)):
        cf.commander.send_hover_setpoint(0.0, 0.0, 0.0,
                                         cfg.hover_z_m * max(0.0, 1.0 - k / (1.5 * RATE_HZ)))
        time.sleep(1.0 / RATE_HZ)
    return fit_windows(sample_rows(samples), commands, windows, hover_cmd, cfg)


def sample_rows(samples: dict[int, tuple[float, float, float]]) -> np.ndarray:
    """(time, roll, pitch) rows on the ground clock from the firmware's sample clock: t =
    fw_ms / 1000 + the smallest (arrival - fw) offset seen, i.e. the least delayed arrival
    (arrival times themselves jitter with the radio and cflib's threads)."""
    fw = np.array(sorted(samples), float)
    rx = np.array([samples[int(k)][0] for k in fw])
    offset = float(np.min(rx - fw / 1000.0))
    return np.column_stack([fw / 1000.0 + offset,
                            [samples[int(k)][1] for k in fw], [samples[int(k)][2] for k in fw]])


def command_at(commands: list[tuple[float, int, float]], axis: int, t: np.ndarray
               ) -> np.ndarray:
    """The step command on ``axis`` in force at each time of ``t`` (zero-order hold)."""
    times = np.array([c[0] for c in commands])
    values = np.array([c[2] if c[1] == axis else 0.0 for c in commands])
    idx = np.searchsorted(times, t, side="right") - 1
    return np.where(idx >= 0, values[np.maximum(idx, 0)], 0.0)


def fit_windows(rows: np.ndarray, commands: list[tuple[float, int, float]],
                windows: list[tuple[int, float, float]], hover_cmd: float,
                cfg: IdentifyConfig) -> dict[str, Any]:
    """Fit every step window (rows: received time, roll, pitch); the medians are the
    result."""
    fits = []
    for axis, t0, t1 in windows:
        sel = rows[(rows[:, 0] >= t0) & (rows[:, 0] <= t1)]
        if len(sel) < 15:
            continue
        # The loop's pitch is nose down positive, as the command's.
        y = sel[:, 1] if axis == 0 else sel[:, 2]

        t = sel[:, 0]
        u0 = float(command_at(commands, axis, t[:1])[0])
        prev, switches = u0, []
        for tc, a, value in commands:
            v = value if a == axis else 0.0
            if t[0] < tc <= t[-1] and v != prev:
                switches.append((tc, v - prev))
                prev = v
        fits.append((axis, fit_with_gain(t, (u0, switches), y, False),
                     fit_with_gain(t, (u0, switches), y)))
    if len(fits) < 2:
        raise ConfigError(f"identify: only {len(fits)} usable steps (telemetry too sparse)")

    def median(i: int, key: str) -> float:
        return float(statistics.median(getattr(f[i], key) for f in fits))

    keys = ("tau_s", "dead_time_s", "gain", "rms_rad")
    return {**{k: median(1, k) for k in keys}, "with_gain": {k: median(2, k) for k in keys},
            "steps": len(fits), "hover_thrust_command": round(hover_cmd, 1),
            "config": asdict(cfg),
            "per_step": [{"axis": "roll" if f[0] == 0 else "pitch", **asdict(f[1]),
                          "with_gain": asdict(f[2])} for f in fits]}


def write_fit(path: Path, result: dict[str, Any], uri: str) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(json.dumps({"uri": uri, **result}, indent=2) + "\n")


def load_attitude_loop(path: str | Path) -> dict[str, float]:
    """tau_s, dead_time_s and gain of a ``flightctl identify`` file, checked: its fit with the
    gain free when the file has one (``with_gain``), else its unity-gain fit."""
    p = Path(path)
    try:
        data = json.loads(p.read_text())
    except (OSError, ValueError) as exc:
        raise ConfigError(f"{p}: not a flightctl identify file ({exc})") from exc
    if not isinstance(data, dict):
        raise ConfigError(f"{p}: not a flightctl identify file (no JSON object)")
    fit, where = (data["with_gain"], "with_gain.") if isinstance(data.get("with_gain"), dict) \
        else ({**data, "gain": data.get("gain", 1.0)}, "")
    out = {}
    for key, lo, hi in (("tau_s", 0.01, 1.0), ("dead_time_s", 0.0, 0.2), ("gain", 0.5, 1.5)):
        value = fit.get(key)
        if not isinstance(value, int | float) or not lo <= value <= hi:
            raise ConfigError(f"{p}: {where}{key} must be a number within [{lo}, {hi}], got "
                              f"{value!r}")
        out[key] = float(value)
    return out


def attitude_loop_from_file(path: str | Path, base: AttitudeLoopModel) -> AttitudeLoopModel:
    """``base`` with the identified time constant, dead time and DC gain of ``path``."""
    fit = load_attitude_loop(path)
    return replace(base, tau_s=fit["tau_s"], fit_dead_time_s=fit["dead_time_s"],
                   gain=fit["gain"], source=f"flightctl identify: {path}")
