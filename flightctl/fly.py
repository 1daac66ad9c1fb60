"""``flightctl fly`` and ``flightctl demo``: a real-time flight over cflib.

``fly_uri`` connects (radio:// or udp://; nothing else differs), runs the flight loop at 100 Hz
on the wall clock, shuts the link down without leaving the drone in the watchdog trap, and
returns the summary. ``demo`` makes a signing key, starts the SITL world with its signed
MAVLink platform beacon aimed at a bridge on a free local port, flies it, stops the world and
folds its ground-truth touchdown into the summary.
"""

from __future__ import annotations

import hashlib
import json
import signal
import sys
import time
from collections.abc import Callable
from pathlib import Path
from types import FrameType
from typing import Any

import numpy as np

from flightctl.alignment import IDENTITY, AlignedFeed, Alignment
from flightctl.beacon.bridge import BeaconBridge, BridgeConfig
from flightctl.beacon.monitor import settled_stats, source_line
from flightctl.beacon.signing import generate_key_file, load_key_file
from flightctl.errors import PreflightError
from flightctl.flightconfig import FlightConfig, PlatformModel, platform_model_for
from flightctl.flightlog.plots import plot_log
from flightctl.flightlog.recorder import (
    FlightRecorder,
    flight_attachments,
    open_log,
    to_json_value,
)
from flightctl.link.crazyflie import CrazyflieLink, LinkError
from flightctl.link.io import LinkVehicleIO
from flightctl.link.options import TOC_CACHE_DIR
from flightctl.live.server import LiveError, LivePublisher
from flightctl.loop import FlightLoop, PlatformFeed, WallClock
from flightctl.positioning.mocap import MocapSource
from flightctl.positioning.session import MocapSession
from flightctl.progress import ConnectSteps, StatusLine
from flightctl.realtime import (
    CollectorPauses,
    companion_priority,
    loop_cpu,
    one_cpu,
    realtime_priority,
    single_threaded_blas,
)
from flightctl.sitl import WORLD_PRIORITY, Sitl, realtime_shortfall
from flightctl.summary import summarise
from flightctl.vehicle import Vehicle, load_vehicle

FIRST_TELEMETRY_TIMEOUT_S = 2.0
PID_CONTROLLER_PARAM = "stabilizer.controller"
# The settings the stack flies with (package data, so a wheel install has them too; pass
# --params for another file).
DEFAULT_PARAMS = Path(__file__).resolve().parent / "data" / "firmware_params" / "crazyflie2.yaml"
FOXGLOVE_LAYOUT = Path(__file__).resolve().parent / "data" / "foxglove" / "flightctl-layout.json"


class _Interrupt:
    """Ctrl-C: the first press lands in place (stops, on the ground); the second cuts the
    motors (supervisor emergency stop)."""

    def __init__(self) -> None:
        self.presses = 0
        self._old = signal.getsignal(signal.SIGINT)

    @property
    def land_requested(self) -> bool:
        return self.presses >= 1

    @property
    def requested(self) -> bool:
        return self.presses >= 2

    def __enter__(self) -> _Interrupt:
        signal.signal(signal.SIGINT, self._handler)
        return self

    def _handler(self, signum: int, frame: FrameType | None) -> None:
        self.presses += 1
        msg = ("Ctrl-C: landing in place now; Ctrl-C again cuts the motors"
               if self.presses == 1 else "Ctrl-C: emergency stop")
        print(f"flightctl: {msg}", file=sys.stderr, flush=True)

    def __exit__(self, *exc: object) -> None:
        signal.signal(signal.SIGINT, self._old)


def fly_uri(uri: str, feed: PlatformFeed, clock: WallClock, cfg: FlightConfig,
            vehicle: Vehicle, log_path: str | Path | None = None,
            meta: dict[str, Any] | None = None,
            operator_stop: Callable[[], bool] = lambda: False,
            params_file: str | Path | None = None,
            final_summary: Callable[[FlightLoop], dict[str, Any]] | None = None,
            on_loop: Callable[[FlightLoop], None] | None = None,
            source_report: Callable[[], str] | None = None,
            positioning: MocapSession | None = None,
            live: tuple[str, int] | None = None,
            progress: ConnectSteps | None = None,
            ) -> tuple[FlightLoop, dict[str, Any]]:
    """Fly one mission; return (loop, summary). Ctrl-C lands in place (on the ground: stops),
    a second Ctrl-C or ``operator_stop`` asks for the supervisor emergency stop. With
    ``params_file`` the vehicle's firmware params are verified against it before anything
    flies (``PreflightError``). ``final_summary`` (default: the
    loop's own, without ground truth) is called after the link is down, and what it returns
    is stored in the log and returned. ``source_report`` (the platform source's streams and
    fix quality, measured while the link connected) is printed and logged before the loop
    starts. ``positioning`` (an open mocap session) forwards the drone's pose to the
    Crazyflie from the moment the link is up until it closes. ``live`` = (host, port): serve
    the live Foxglove view there (the log gets its channels either way). ``progress``
    prints each step as it happens (default: to stderr); a flight stopped before it starts
    (Ctrl-C, a refusal) still leaves a log at ``log_path`` saying at which step."""
    # cflib's threads and the feed share the GIL with the loop: a short switch interval keeps a
    # tick from waiting up to the default 5 ms for one of them.
    sys.setswitchinterval(0.0005)
    steps = progress or ConnectSteps()
    TOC_CACHE_DIR.mkdir(parents=True, exist_ok=True)
    link = CrazyflieLink(uri, vehicle, cache_dir=str(TOC_CACHE_DIR))
    params_meta: dict[str, Any] = {"file": None, "verified": False}
    connected = False
    try:
        steps.begin("link", f"connecting to {uri}")
        cached = set(TOC_CACHE_DIR.glob("*.json"))
        t_link = time.monotonic()
        link.connect()
        connected = True
        fetched = set(TOC_CACHE_DIR.glob("*.json")) - cached
        steps.done("link", f"{uri} up in {time.monotonic() - t_link:.2f} s, TOC "
                           + ("fetched" if fetched else "from the cache"))
        if positioning is not None:
            positioning.attach(lambda: link.cf)
        if params_file is not None:
            steps.begin("params", f"verifying the firmware params against {params_file}")
            params_meta = preflight_params(link, Path(params_file))
            steps.done("params", f"the firmware params match {Path(params_file).name}")
    except BaseException as exc:
        if connected:
            link.shutdown()
        else:
            link.abandon()
        if log_path is not None:
            write_stopped_log(log_path, steps, exc, {"uri": uri, "vehicle": vehicle.source,
                                                     "config": _config_dict(cfg),
                                                     **(meta or {})})
        raise
    recorder = None
    if log_path is not None:
        recorder = FlightRecorder(log_path, {
            "uri": uri, "vehicle": vehicle.source,
            "config": _config_dict(cfg), "firmware_params": params_meta,
            "clock_t0_monotonic_s": clock.t0, **(meta or {})},
            flight_attachments(vehicle, cfg, params_file), t0_unix_s=time.time() - clock.now())
    publisher = start_publisher(live, recorder, cfg, clock)
    io = LinkVehicleIO(link, lambda m: m - clock.t0)
    latest: list[Any] = [None]
    record = _fan_out_records(recorder, publisher)

    def keep_latest(r: Any) -> None:
        latest[0] = r
        if record is not None:
            record(r)
    loop = FlightLoop(vehicle, io, feed, cfg, record=keep_latest,
                      event=_fan_out_events(recorder, publisher),
                      params_verified=params_meta["verified"] or params_file is None)
    for done in steps.steps:
        loop.event(clock.now(), "connect_step", done)
    steps.on_done = lambda done: loop.event(clock.now(), "connect_step", done)
    if positioning is not None:
        loop.safety.positioning_age = positioning.age_s
    collector: CollectorPauses | None = None
    flight_start_s: float | None = None
    if on_loop is not None:  # a hook for the fault scenarios (flightctl faults)
        on_loop(loop)
    if source_report is not None:
        line = source_report()
        steps.done("platform source", line.removeprefix("platform source: "))
        loop.event(clock.now(), "platform_source", {"report": line})
    if positioning is not None:
        line = positioning.line()
        steps.done("positioning", line.removeprefix("positioning: "))
        loop.event(clock.now(), "positioning", {"report": line})
    status: StatusLine | None = None
    try:
        link.unlock_thrust()
        deadline = time.monotonic() + FIRST_TELEMETRY_TIMEOUT_S
        while link.latest()[0] is None:
            if time.monotonic() > deadline:
                raise LinkError(f"{uri}: no telemetry within {FIRST_TELEMETRY_TIMEOUT_S} s of "
                                "connecting")
            link.send_stop()
            time.sleep(0.01)
        with _Interrupt() as intr, single_threaded_blas(), CollectorPauses() as collector, \
                realtime_priority(cfg.realtime.loop_priority) as prio, \
                companion_priority(cfg.realtime.companion_priority) as others, \
                one_cpu(loop_cpu() if cfg.realtime.one_cpu and prio.applied and others.applied
                        else None) as pinned:
            loop.realtime_priority = {"applied": prio.applied, "priority": prio.priority,
                                      "reason": prio.reason,
                                      "companions": {"applied": others.applied,
                                                     "priority": others.priority,
                                                     "reason": others.reason},
                                      "one_cpu": {"applied": pinned.applied, "cpu": pinned.cpu,
                                                  "reason": pinned.reason}}
            loop.event(clock.now(), "realtime_priority", loop.realtime_priority)
            flight_start_s = time.monotonic()
            status = StatusLine(loop, lambda: latest[0], steps, steps.quiet).start()
            loop.run(clock, should_stop=lambda: intr.requested or operator_stop(),
                     should_land=lambda: intr.land_requested)
    finally:
        if status is not None:
            status.stop()
        landed = link.shutdown()
        if positioning is not None:
            positioning.close()   # while its frames still flow: its thread leaves the library
        summary: dict[str, Any] | None = None
        if publisher is not None:
            publisher.close()
        try:
            summary = (final_summary or (lambda lp: summarise(lp, [])))(loop)
            summary["link"] = link_summary(link)
            summary["gc"] = collector.summary() if collector is not None else None
            if positioning is not None:
                summary["positioning"] = positioning.describe(flight_start_s)
            if publisher is not None:
                summary["live"] = publisher.describe()
        finally:  # the summary must never cost the log its clean close
            if recorder is not None:
                recorder.event(clock.now(), "shutdown", {"supervisor_landed": landed})
                recorder.close(summary)
    return loop, summary or {}


def write_stopped_log(path: str | Path, steps: ConnectSteps, exc: BaseException,
                      meta: dict[str, Any]) -> None:
    """The log of a flight that stopped before it started: its steps, where it stopped and
    why (``logs show`` prints it)."""
    reason = "interrupted (Ctrl-C)" if isinstance(exc, KeyboardInterrupt) else \
        (str(exc).strip().splitlines() or [type(exc).__name__])[0]
    where = steps.current or "start"
    recorder = FlightRecorder(path, {"mode": meta.pop("mode", "fly"), **meta,
                                     "stopped_before_flight": True})
    for done in steps.steps:
        recorder.event(done["t_s"], "connect_step", done)
    t = time.monotonic() - steps.t0
    recorder.event(t, "stopped", {"at": where, "reason": reason})
    recorder.close({"landed": False, "stopped_at": where, "stopped_reason": reason,
                    "connect_steps": steps.steps})


def start_publisher(live: tuple[str, int] | None, recorder: FlightRecorder | None,
                    cfg: FlightConfig, clock: WallClock) -> LivePublisher | None:
    """The live view's publisher: serving at ``live`` and writing its channels into the
    log, every message stamped with its tick's wall-clock time. A server that cannot start
    (the port taken) is a warning: the flight goes on."""
    if live is None and recorder is None:
        return None
    dims = (cfg.deck_length_m, cfg.deck_width_m)
    unix_at_zero = time.time() - clock.now()

    def own(t: float) -> int:
        return int((unix_at_zero + t) * 1e9)
    stamp = recorder.stamp_ns if recorder is not None else own   # the log's: the same clock
    publisher: LivePublisher | None
    try:
        publisher = LivePublisher(live, recorder, stamp, *dims)
    except LiveError as exc:
        print(f"flightctl: WARNING: {exc}; flying without the live view", file=sys.stderr,
              flush=True)
        publisher = LivePublisher(None, recorder, stamp, *dims) if recorder else None
    if publisher is not None and publisher.address is not None:
        print(f"flightctl: live view on {publisher.address} (Foxglove: Open connection; "
              f"layout {FOXGLOVE_LAYOUT})", file=sys.stderr, flush=True)
    return publisher


def _fan_out_records(recorder: FlightRecorder | None, publisher: LivePublisher | None
                     ) -> Callable[[Any], None] | None:
    if recorder is None:
        return publisher.offer if publisher is not None else None
    if publisher is None:
        return recorder.record
    rec, pub = recorder.record, publisher.offer

    def both(r: Any) -> None:
        rec(r)
        pub(r)
    return both


def _fan_out_events(recorder: FlightRecorder | None, publisher: LivePublisher | None
                    ) -> Callable[[float, str, dict[str, Any]], None] | None:
    if recorder is None:
        return publisher.event if publisher is not None else None
    if publisher is None:
        return recorder.event
    rec, pub = recorder.event, publisher.event

    def both(t: float, kind: str, data: dict[str, Any]) -> None:
        rec(t, kind, data)
        pub(t, kind, data)
    return both


DEMO_STATE_NOISE_M = 0.0005
"""The dry run's onboard estimate noise (0.5 mm, 5 mm/s, 20 ms correlated): a real Crazyflie's
estimate is never bit-identical from one sample to the next; a noiseless one is, for a drone
at rest, which the frozen-telemetry rule (rightly) reads as a stuck estimator: past 70 ms of
TAKEOFF spin-up it asked for HOLD, which kept the drone on the floor until the 300 ms rule
landed it in place (a later ``--state-noise`` in ``sitl_args`` wins)."""


MOCAP_DECK_SIGMA_M = 0.001
MOCAP_DECK_VEL_SIGMA = 0.02
"""The deck's velocity from its mocap positions (:mod:`flightctl.positioning.deck`): about
2 cm/s of noise at 0.5 mm and 100 Hz."""


def for_mocap_deck(cfg: FlightConfig, frame_hz: float = 100.0) -> FlightConfig:
    """``cfg`` for a deck tracked by motion capture: the platform filter told the fix's noise
    (1 mm, 2 cm/s), and the model a feed of that rate and velocity noise gets."""
    return cfg.with_(platform_model=platform_model_for(cfg.platform_model, frame_hz,
                                                       1.0 / cfg.mpc.ts_s,
                                                       MOCAP_DECK_VEL_SIGMA),
                     platform_sigma_m=MOCAP_DECK_SIGMA_M, platform_sigma_mps=MOCAP_DECK_VEL_SIGMA)


DEMO_WORLD_PRIORITY = WORLD_PRIORITY
"""The dry run's world process under SCHED_FIFO at the loop's companions' priority (where the
system allows it; :data:`flightctl.sitl.WORLD_PRIORITY`)."""


def world_cpu_args(cfg: FlightConfig | None) -> tuple[str, ...]:
    """``--avoid-cpu N`` for the dry run's world, N the CPU the loop runs on when
    ``FlightConfig.realtime.one_cpu`` applies (both priorities granted): the world then never
    competes with the loop's companions (if they are refused, it merely keeps off a CPU)."""
    cpu = loop_cpu() if (cfg or FlightConfig()).realtime.one_cpu else None
    return ("--avoid-cpu", str(cpu)) if cpu is not None else ()


def link_summary(link: CrazyflieLink) -> dict[str, Any]:
    """Ping round trips over the flight (p50 / p95 / max [ms]; the loop compensates with the
    median of the last 20), reconnects and telemetry restarts."""
    rtts = np.asarray(link.stats.round_trips_s) * 1e3

    def pct(q: float) -> float | None:
        return round(float(np.percentile(rtts, q)), 2) if rtts.size else None

    return {"pings": int(rtts.size),
            "round_trip_ms": {"p50": pct(50), "p95": pct(95),
                              "max": round(float(rtts.max()), 2) if rtts.size else None},
            "reconnects": link.stats.reconnects,
            "telemetry_restarts": link.stats.telemetry_restarts}


def preflight_params(link: CrazyflieLink, path: Path) -> dict[str, Any]:
    """Verify the vehicle's firmware params against ``path``; raise on any mismatch."""
    from flightctl.link.params import verify_params

    if link.cf is None:
        raise PreflightError(f"{link.uri}: not connected, cannot verify {path}")
    # The attitude model was identified on the PID controller. stabilizer.controller is not a
    # persistent param on the real firmware, so it cannot live in the file: it is set for
    # this session (the firmware switches controller at once; 1 is also what auto-select
    # picks on a stock Crazyflie 2.x).
    link.cf.param.set_value(PID_CONTROLLER_PARAM, "1")
    mismatches = verify_params(link.cf, path, include_unlisted=False)
    if mismatches:
        raise PreflightError(
            f"{link.uri}: firmware params differ from {path} ({len(mismatches)} mismatches; "
            f"run `flightctl params push --uri {link.uri} {path}`):\n  "
            + "\n  ".join(mismatches))
    return {"file": str(path), "sha256": hashlib.sha256(path.read_bytes()).hexdigest(),
            "verified": True}


def _config_dict(cfg: FlightConfig) -> dict[str, Any]:
    value: dict[str, Any] = to_json_value(cfg)
    return value


def demo(scenario: str = "ellipse", speed_mps: float = 1.0, out_dir: str | Path = "out/demo",
         seed: int = 0, sitl_args: tuple[str, ...] = (), cfg: FlightConfig | None = None,
         plots: bool = True, beacon_hz: float = 100.0, beacon_noise_m: float = 0.005,
         beacon_latency_ms: float = 20.0, beacon_vel_noise_mps: float = 0.0,
         operator_stop: Callable[[], bool] = lambda: False,
         beacon_message: str = "global_position_int",
         alignment: Alignment | None = None, autopilot: bool = False,
         rtk_after_s: float = 0.0, positioning: str = "deck",
         mocap_deck: bool = False, live: tuple[str, int] | None = None,
         quiet: bool = False) -> dict[str, Any]:
    """A full SITL dry run: world up, fly, land, world down; summary with ground truth.
    The platform is seen only through the world's signed beacon and the bridge: by default
    100 Hz, 5 mm position noise (vertical 1 cm), exact velocity, 20 ms latency; below 100 Hz
    the route model predicts the deck (a 10 Hz / 2 cm / 50 ms beacon lands too, after the
    route has been learned over two laps). ``beacon_message``: the beacon as GPS, or as a
    rover autopilot's local NED position (LOCAL_POSITION_NED, ODOMETRY, ATT_POS_MOCAP; its
    frame the world's), which the bridge then reads in its local frame. ``alignment`` moves
    the beacon's fixes into the drone's frame (a world whose ``--platform-frame`` puts them
    apart). ``autopilot``: the platform source is a simulated rover autopilot instead
    (:mod:`sim.autopilot`: ArduPilot's dialect at its 3 Hz default until the bridge asks for
    ``beacon_hz``; 2 cm RTK; RTK float until ``rtk_after_s``). ``positioning``: "deck" (the
    Crazyflie's own positioning deck) or "mocap" (no deck: the room's motion capture, read
    with the motioncapture package and sent to the Crazyflie as external pose);
    ``mocap_deck``: the deck's mocap body is the platform source instead of the beacon.
    ``live``: serve the live Foxglove view at (host, port). ``quiet``: no connect steps and
    no status line."""
    if positioning not in ("deck", "mocap"):
        raise ValueError(f"positioning must be 'deck' or 'mocap', got {positioning!r}")
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    vehicle = load_vehicle()
    cfg = cfg or FlightConfig()
    cfg = for_mocap_deck(cfg) if mocap_deck else \
        cfg.with_(platform_model=platform_model_for(PlatformModel.ROUTE, beacon_hz,
                                                    1.0 / cfg.mpc.ts_s, beacon_vel_noise_mps),
                  platform_sigma_m=beacon_noise_m,
                  platform_sigma_mps=max(beacon_vel_noise_mps, beacon_noise_m))
    clock = WallClock()
    key_path = generate_key_file(out / "beacon.key", overwrite=True)
    local = beacon_message != "global_position_int"
    bridge = BeaconBridge(BridgeConfig("udpin:127.0.0.1:0", load_key_file(key_path),
                                       latency_s=beacon_latency_ms / 1e3,
                                       frame="local" if local else "global",
                                       stream_hz=beacon_hz),
                          lambda m: m - clock.t0)
    source = ["--beacon-autopilot", "--beacon-rtk-after", str(rtk_after_s)] if autopilot \
        else ["--beacon-rate", str(beacon_hz), "--beacon-noise", str(beacon_noise_m),
              "--beacon-vel-noise", str(beacon_vel_noise_mps),
              *(["--beacon-message", beacon_message] if local else ["--beacon-follow-target"])]
    log_path = out / "flight.mcap"
    truth_path = out / "truth.csv"
    args = ["--scenario", scenario, "--speed", str(speed_mps), "--seed", str(seed),
            "--beacon", f"127.0.0.1:{bridge.address[1]}", "--beacon-key-file", str(key_path),
            *source, "--beacon-latency-ms", str(beacon_latency_ms),
            "--truth-log", str(truth_path),
            "--params", str(DEFAULT_PARAMS), "--state-noise", str(DEMO_STATE_NOISE_M),
            "--realtime", str(DEMO_WORLD_PRIORITY), *world_cpu_args(cfg),
            *(["--positioning", "none"] if positioning == "mocap" else []),
            *(["--mocap", "0"] if positioning == "mocap" or mocap_deck else []), *sitl_args]
    info: dict[str, Any] = {}

    def with_ground_truth(loop: FlightLoop) -> dict[str, Any]:
        if session is not None:
            session.close()   # before the world (and its frames) stops
        time.sleep(1.2)  # let the world judge whether the drone stayed on the deck
        report = sitl.stop() or {}
        # The world's clock starts at its epoch, after the loop's (connect, TOC, params).
        epoch = report.get("epoch_monotonic_s")
        summary = summarise(loop, report.get("touchdowns", []),
                            epoch - clock.t0 if epoch is not None else 0.0)
        summary["sitl"] = {k: report.get(k) for k in (
            "lateness_ms", "cpu_percent", "scheduling", "gc", "malformed", "supervisor_state",
            "uplink", "downlink", "estop", "epoch_monotonic_s")}
        summary["sitl"]["realtime_shortfall"] = realtime_shortfall(report)
        summary["clock_t0_monotonic_s"] = clock.t0
        summary["beacon"] = {"bridge": bridge.stats(), "sent": report.get("beacon")}
        summary["sitl"]["positioning"] = report.get("positioning")
        summary["sitl"]["mocap"] = report.get("mocap")
        summary["log"] = str(log_path)
        summary["truth_log"] = str(truth_path)
        info["summary"] = summary   # the same dict: fly_uri adds the link figures to it
        return summary

    session: MocapSession | None = None
    try:
        with bridge, Sitl(args) as sitl:
            if sitl.mocap_uri is not None:
                session = MocapSession(MocapSource.parse(sitl.mocap_uri),
                                       "cf" if positioning == "mocap" else None,
                                       "deck" if mocap_deck else None,
                                       lambda m: m - clock.t0).open()
            feed: PlatformFeed = session.deck if session is not None and \
                session.deck is not None else bridge
            deck_line = session.deck_line if session is not None and mocap_deck else \
                (lambda: source_line(settled_stats(bridge)))
            fly_uri(sitl.uri, AlignedFeed(feed, alignment or IDENTITY), clock, cfg,
                    vehicle, log_path,
                    {"mode": "sitl", "scenario": scenario, "speed_mps": speed_mps,
                     "seed": seed, "beacon_hz": beacon_hz, "beacon_noise_m": beacon_noise_m,
                     "beacon_vel_noise_mps": beacon_vel_noise_mps,
                     "beacon_latency_ms": beacon_latency_ms,
                     "beacon_message": beacon_message, "autopilot": autopilot,
                     "positioning": positioning, "mocap_deck": mocap_deck,
                     "alignment": (alignment or IDENTITY).describe()}, operator_stop,
                    params_file=DEFAULT_PARAMS, final_summary=with_ground_truth,
                    source_report=deck_line,
                    positioning=session if positioning == "mocap" else None, live=live,
                    progress=ConnectSteps(quiet=quiet))
    finally:
        bridge.close()
        if session is not None:
            session.close()
    summary = info.get("summary", {})
    if plots:
        summary["plots"] = [str(f) for f in plot_log(open_log(log_path), out / "plots")]
    (out / "summary.json").write_text(json.dumps(summary, indent=2))
    return summary
