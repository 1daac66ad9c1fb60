"""``flightctl fly`` and ``flightctl demo``: a real-time flight over cflib.

``fly_uri`` connects (radio:// or udp://; nothing else differs), runs the flight loop at 100 Hz
on the wall clock, shuts the link down without leaving the drone in the watchdog trap, and
returns the summary. ``demo`` starts the SITL world, flies it with the interim platform feed,
stops the world and folds its ground-truth touchdown into the summary.
"""

from __future__ import annotations

import json
import signal
import subprocess
import sys
import time
from collections.abc import Callable
from pathlib import Path
from types import FrameType
from typing import Any

from flightctl import __version__
from flightctl.feed import JsonFeed
from flightctl.flightconfig import FlightConfig, PlatformModel
from flightctl.flightlog.recorder import FlightRecorder, plot_arrays, read_log
from flightctl.link.crazyflie import CrazyflieLink, LinkError
from flightctl.link.io import LinkVehicleIO
from flightctl.loop import FlightLoop, PlatformFeed, WallClock
from flightctl.plots import tracking_figures
from flightctl.realtime import single_threaded_blas
from flightctl.sitl import Sitl
from flightctl.summary import summarise
from flightctl.vehicle import Vehicle, load_vehicle

FIRST_TELEMETRY_TIMEOUT_S = 2.0
# cflib caches a TOC by its CRC: the second connect to the same firmware skips the fetch.
TOC_CACHE = Path.home() / ".cache" / "flightctl" / "cflib-toc"


def _git_describe() -> str:
    try:
        out = subprocess.run(["git", "describe", "--always", "--dirty"], capture_output=True,
                             text=True, timeout=5, cwd=Path(__file__).parent)
        return out.stdout.strip() or "unknown"
    except (OSError, subprocess.SubprocessError):
        return "unknown"


class _Interrupt:
    """First SIGINT asks for the supervisor emergency stop (documented behaviour)."""

    def __init__(self) -> None:
        self.requested = False
        self._old = signal.getsignal(signal.SIGINT)

    def __enter__(self) -> _Interrupt:
        signal.signal(signal.SIGINT, self._handler)
        return self

    def _handler(self, signum: int, frame: FrameType | None) -> None:
        self.requested = True

    def __exit__(self, *exc: object) -> None:
        signal.signal(signal.SIGINT, self._old)


def fly_uri(uri: str, feed: PlatformFeed, clock: WallClock, cfg: FlightConfig,
            vehicle: Vehicle, log_path: str | Path | None = None,
            meta: dict[str, Any] | None = None,
            operator_stop: Callable[[], bool] = lambda: False
            ) -> tuple[FlightLoop, dict[str, Any]]:
    """Fly one mission; return (loop, summary without ground truth). ``operator_stop`` (or
    Ctrl-C) asks for the supervisor emergency stop."""
    # cflib's threads and the feed share the GIL with the loop: a short switch interval keeps a
    # tick from waiting up to the default 5 ms for one of them.
    sys.setswitchinterval(0.0005)
    TOC_CACHE.mkdir(parents=True, exist_ok=True)
    link = CrazyflieLink(uri, vehicle, cache_dir=str(TOC_CACHE))
    link.connect()
    recorder = None
    if log_path is not None:
        recorder = FlightRecorder(log_path, {
            "flightctl": __version__, "git": _git_describe(), "uri": uri,
            "vehicle": vehicle.source, "config": _config_dict(cfg),
            "clock_t0_monotonic_s": clock.t0, **(meta or {})})
    io = LinkVehicleIO(link, lambda m: m - clock.t0)
    loop = FlightLoop(vehicle, io, feed, cfg,
                      record=recorder.record if recorder else None,
                      event=recorder.event if recorder else None)
    try:
        link.unlock_thrust()
        deadline = time.monotonic() + FIRST_TELEMETRY_TIMEOUT_S
        while link.latest()[0] is None:
            if time.monotonic() > deadline:
                raise LinkError(f"{uri}: no telemetry within {FIRST_TELEMETRY_TIMEOUT_S} s of "
                                "connecting")
            link.send_stop()
            time.sleep(0.01)
        with _Interrupt() as intr, single_threaded_blas():
            loop.run(clock, should_stop=lambda: intr.requested or operator_stop())
    finally:
        landed = link.shutdown()
        if recorder is not None:
            recorder.event(clock.now(), "shutdown", {"supervisor_landed": landed})
            recorder.close()
    return loop, summarise(loop, [])


def _config_dict(cfg: FlightConfig) -> dict[str, Any]:
    from dataclasses import asdict
    from enum import Enum

    def clean(v: Any) -> Any:
        if isinstance(v, Enum):
            return v.value
        if isinstance(v, dict):
            return {k: clean(x) for k, x in v.items()}
        if isinstance(v, list | tuple):
            return [clean(x) for x in v]
        return v

    return clean(asdict(cfg))


def demo(scenario: str = "ellipse", speed_mps: float = 1.0, out_dir: str | Path = "out/demo",
         seed: int = 0, sitl_args: tuple[str, ...] = (), cfg: FlightConfig | None = None,
         plots: bool = True, feed_hz: float = 100.0, feed_noise_m: float = 0.005,
         operator_stop: Callable[[], bool] = lambda: False) -> dict[str, Any]:
    """A full SITL dry run: world up, fly, land, world down; summary with ground truth."""
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    vehicle = load_vehicle()
    cfg = cfg or FlightConfig()
    cfg = cfg.with_(platform_model=PlatformModel.JERK if feed_hz >= 99 else PlatformModel.TURN,
                    platform_sigma_m=feed_noise_m, platform_sigma_mps=feed_noise_m)
    clock = WallClock()
    feed = JsonFeed(lambda m: m - clock.t0)
    log_path = out / "flight.csv"
    truth_path = out / "truth.csv"
    args = ["--scenario", scenario, "--speed", str(speed_mps), "--seed", str(seed),
            "--platform-feed", f"127.0.0.1:{feed.address[1]}", "--platform-feed-hz",
            str(feed_hz), "--platform-noise", str(feed_noise_m), "--truth-log", str(truth_path),
            *sitl_args]
    try:
        with Sitl(args) as sitl:
            loop, _ = fly_uri(sitl.uri, feed, clock, cfg, vehicle, log_path,
                              {"mode": "sitl", "scenario": scenario, "speed_mps": speed_mps,
                               "seed": seed}, operator_stop)
            time.sleep(1.2)  # let the world judge whether the drone stayed on the deck
    finally:
        feed.close()
    report = sitl.report or {}
    summary = summarise(loop, report.get("touchdowns", []))
    summary["sitl"] = {k: report.get(k) for k in ("lateness_ms", "cpu_percent", "malformed",
                                                  "supervisor_state", "uplink", "downlink",
                                                  "estop")}
    summary["log"] = str(log_path)
    summary["truth_log"] = str(truth_path)
    if plots:
        _, cols = read_log(log_path)
        figs = tracking_figures(plot_arrays(cols), out / "plots", f"SITL {scenario}")
        summary["plots"] = [str(f) for f in figs]
    (out / "summary.json").write_text(json.dumps(summary, indent=2))
    return summary
