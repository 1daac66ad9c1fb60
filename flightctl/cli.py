"""The `flightctl` command line: parse, call the library, print. Nothing else lives here."""

from __future__ import annotations

import argparse
import contextlib
import json
import sys
from collections.abc import Sequence
from dataclasses import replace
from pathlib import Path
from typing import Any

from flightctl.beacon import DEFAULT_LISTEN_PORT, POSITION_MESSAGES
from flightctl.cli_types import (
    OneLineParser,
    finite_vector,
    integer,
    number,
    one_line,
    quiet_broken_pipe,
    uri,
)
from flightctl.errors import ConfigError
from flightctl.faults.cli import register as register_faults
from flightctl.flightlog.cli import register as register_logs
from flightctl.mc_cli import register as register_mc
from flightctl.params.cli import register as register_params
from sim.path_options import SPEED_HELP, platform_speed
from sim.paths import SCENARIOS

EXIT_OK = 0
EXIT_FAILED = 1
EXIT_USAGE = 2
SPEED = number(0.0, 20.0, lo_open=True)   # platform speed [m/s]


def _range(text: str) -> tuple[float, float, int]:
    """'LO:HI:K' -> (lo, hi, k)."""
    parts = text.split(":")
    try:
        if len(parts) != 3:
            raise ValueError
        lo, hi, k = float(parts[0]), float(parts[1]), int(parts[2])
    except ValueError as exc:
        raise argparse.ArgumentTypeError(f"expected LO:HI:COUNT, got {text!r}") from exc
    if k < 1 or hi < lo:
        raise argparse.ArgumentTypeError(f"expected LO <= HI and COUNT >= 1, got {text!r}")
    return lo, hi, k


def cmd_model(args: argparse.Namespace) -> int:
    from flightctl.model.analysis import model_report
    from flightctl.model.linear import hover_model
    from flightctl.vehicle import load_vehicle

    vehicle = load_vehicle(args.vehicle)
    report = model_report(hover_model(vehicle, args.ts))
    report["vehicle"] = vehicle.source
    if args.json:
        print(json.dumps(report))
        return EXIT_OK
    print(f"vehicle {vehicle.name} ({vehicle.source}), Ts = {args.ts} s")
    print(f"trim u* = {report['trim_u'][0]:.4f} (all four motors)")
    print(f"spectral radius {report['spectral_radius']:.6f} (all eigenvalues 1: unstable)")
    print(f"controllability rank {report['controllability_rank']} of 12")
    print("B_d against the paper's appendix (ratio ours/paper where the paper is non-zero):")
    for row in report["paper_comparison"]:
        ratios = [f"{r:+.2f}" if r is not None else "  -  " for r in row["ratio_ours_over_paper"]]
        print(f"  {row['row']:>5}: {' '.join(ratios)}  {row['note']}")
    return EXIT_OK


def _add_run_options(p: argparse.ArgumentParser) -> None:
    p.add_argument("--scenario", default="line", choices=SCENARIOS)
    p.add_argument("--path", help="platform path file: CSV t,x,y[,z] or GPX")
    p.add_argument("--path-scale", type=number(0.0, 1e3, lo_open=True), default=1.0,
                   help="scale of a path file")
    p.add_argument("--speed", type=SPEED, help=SPEED_HELP)
    p.add_argument("--preset", default="default", choices=("default", "paper"))
    p.add_argument("--terminal", choices=("dare", "dare+q"), help="terminal penalty")
    p.add_argument("--horizon", type=integer(1, 200), help="override the preset's horizon N")
    p.add_argument("--noise", default="none", choices=("none", "seed"))
    p.add_argument("--seed", type=integer(0), default=0)
    p.add_argument("--duration", type=number(0.0, 3600.0, lo_open=True), default=10.0,
                   help="[s]")
    p.add_argument("--start", type=finite_vector(3, 100.0), default=(-1.1, 0.0, 0.0),
                   help="start offset DX,DY,DZ from the platform [m]")
    p.add_argument("--height", type=number(0.0, 10.0), default=0.0,
                   help="tracking height above deck [m]")
    p.add_argument("--vehicle", help="vehicle TOML file (default: the shipped Crazyflie 2.0)")
    _add_qp_solver(p)


def _add_qp_solver(p: argparse.ArgumentParser) -> None:
    p.add_argument("--qp-solver", choices=("osqp", "daqp"),
                   help="the MPC's QP solver: OSQP (ADMM; the default) or DAQP (dual active "
                        "set, exact); overrides the flight config's")


def _with_qp_solver(cfg: Any, args: argparse.Namespace) -> Any:
    """``cfg`` (a FlightConfig) on --qp-solver when given."""
    return cfg.with_qp_solver(args.qp_solver) if args.qp_solver else cfg


def _build_run(args: argparse.Namespace) -> Any:
    from flightctl.control.config import Terminal, preset
    from flightctl.vehicle import load_vehicle
    from sim.lockstep import LockstepConfig, LockstepRun
    from sim.paths import make_path

    if args.duration <= 0:
        raise ConfigError(f"--duration must be positive, got {args.duration}")
    vehicle = load_vehicle(args.vehicle)
    path = make_path(None if args.path else args.scenario, args.path, args.speed,
                     args.path_scale)
    overrides: dict[str, Any] = {}
    if args.terminal:
        overrides["terminal"] = Terminal(args.terminal)
    if args.horizon:
        overrides["horizon"] = args.horizon
    cfg = preset(args.preset, **overrides)
    if args.qp_solver:
        cfg = replace(cfg, solver=replace(cfg.solver, backend=args.qp_solver))
    beacon = None
    if args.beacon_rate is not None:
        from sim.beacon import BeaconConfig

        if not args.beacon_rate > 0:
            raise ConfigError(f"--beacon-rate must be positive, got {args.beacon_rate}")
        n = 0.02 if args.beacon_noise is None else args.beacon_noise
        nv = n if args.beacon_vel_noise is None else args.beacon_vel_noise
        beacon = BeaconConfig(rate_hz=args.beacon_rate, sigma_h_m=n, sigma_v_m=2 * n,
                              sigma_vel_mps=nv, latency_s=args.beacon_latency_ms / 1e3,
                              seed=args.seed + 7)
    run_cfg = LockstepConfig(duration_s=args.duration, start_offset_m=args.start,
                             target_height_m=args.height, noise=args.noise, seed=args.seed,
                             beacon=beacon, platform_model=args.platform_model)
    return LockstepRun(vehicle, path, cfg, run_cfg), path


def _scheduling(prio: dict[str, Any]) -> str:
    return f"SCHED_FIFO priority {prio['priority']}" if prio["applied"] \
        else f"normal scheduling ({prio['reason']})"


def landing_verdict(s: dict[str, Any]) -> str:
    """One line: landed on the deck, or why not (a mission that came down off the deck, or
    whose touchdown was never judged, says so instead of 'ended in LANDED')."""
    if s["landed"]:
        return "LANDED on the deck"
    if s["final_phase"] != "LANDED":
        return f"NOT landed (ended in {s['final_phase']})"
    failed = [k for k, ok in (s.get("landing_checks") or {}).items() if not ok]
    if failed:
        return "NOT landed on the deck: came down, but failed " + ", ".join(failed)
    return "NOT judged: came down, but the run ended before the touchdown could be judged"


def _print_landing(s: dict[str, Any]) -> None:
    print(landing_verdict(s))
    shortfall = (s.get("sitl") or {}).get("realtime_shortfall")
    if shortfall:
        print(f"  WARNING: {shortfall}; the simulated drone stalled with it, so this run says "
              "more about the host than the flight stack (rerun on an idle machine)")
    if s.get("preflight_failed"):
        from flightctl.safety.rules import PREFLIGHT_HINTS

        print("  preflight gave up; still failing: " + ", ".join(s["preflight_failed"]))
        for name in s["preflight_failed"]:
            print(f"    {name}: {PREFLIGHT_HINTS.get(name, 'see docs/safety.md')}")
        rejected = (s.get("beacon") or {}).get("bridge", {}).get("rejected", {})
        if "platform_feed" in s["preflight_failed"] and rejected:
            from flightctl.beacon.monitor import rejection_lines

            print("    the bridge refused:")
            for line in rejection_lines(rejected):
                print(f"    {line}")
    if s["touchdown_offset_m"] is not None:
        dx, dy = s["touchdown_offset_m"]
        h, v = s["rel_speed_mps"]
        print(f"  touchdown ({s['touchdown_source']}): offset dx {dx * 100:+.1f} cm, "
              f"dy {dy * 100:+.1f} cm in the deck frame; relative speed {h:.2f} m/s "
              f"horizontal, {v:.2f} m/s vertical; tilt {s['tilt_deg']:.1f} deg")
    if s.get("landing_checks"):
        failed = [k for k, ok in s["landing_checks"].items() if not ok]
        print(f"  landing checks: {'all pass' if not failed else 'failed ' + ', '.join(failed)}")
    if s["time_to_land_s"] is not None:
        what = "time to land" if s["landed"] else "time to touchdown"
        print(f"  {what} (from APPROACH): {s['time_to_land_s']:.2f} s")
    print("  phases: " + " -> ".join(f"{p['name']}@{p['t_s']:.2f}" for p in s["phases"]))
    print(f"  aborts {s['aborts']}; safety events {len(s['safety_events'])}")
    for e in s["safety_events"][:10]:
        print(f"    {e['t_s']:.2f} s {e['action']}: {e['reason']}")
    t = s["tick_ms"]
    print(f"  loop tick p50 {t['p50']:.2f} ms, p99 {t['p99']:.2f} ms, max {t['max']:.1f} ms; "
          f"overruns {s['overruns']}")
    rtt = (s.get("link") or {}).get("round_trip_ms") or {}
    if rtt.get("p50") is not None:
        print(f"  link round trip p50 {rtt['p50']:.1f} ms, p95 {rtt['p95']:.1f} ms, "
              f"max {rtt['max']:.1f} ms ({s['link']['pings']} pings)")
    prio = s.get("realtime_priority")
    if prio:
        line = "  loop thread: " + _scheduling(prio)
        if prio.get("companions"):
            line += "; link and beacon threads: " + _scheduling(prio["companions"])
        pinned = prio.get("one_cpu") or {}
        if pinned.get("applied"):
            line += f"; all on CPU {pinned['cpu']}"
        elif pinned.get("reason") and pinned["reason"] != "not requested":
            line += f"; not on one CPU ({pinned['reason']})"
        if (s.get("sitl") or {}).get("scheduling"):
            line += f"; world: {s['sitl']['scheduling']}"
        print(line)
    gc_loop, gc_world = s.get("gc"), (s.get("sitl") or {}).get("gc")
    if gc_loop:
        line = (f"  garbage collector (startup objects frozen): {gc_loop['collections']} "
                f"collections, worst pause {gc_loop['max_ms']:.1f} ms")
        if gc_world:
            line += f"; world {gc_world['collections']}, worst {gc_world['max_ms']:.1f} ms"
        print(line)
    for key in ("log", "truth_log"):
        if s.get(key):
            print(f"  {key.replace('_', ' ')}: {s[key]}")
    if s.get("plots"):
        print(f"  plots: {Path(s['plots'][0]).parent}")


def cmd_sim_land(args: argparse.Namespace) -> int:
    from flightctl.flightconfig import FlightConfig
    from flightctl.vehicle import load_vehicle
    from sim.lockstep_landing import LandingRunConfig, run_landing, run_landing_firmware
    from sim.paths import make_path

    vehicle = load_vehicle(args.vehicle)
    flight = _with_qp_solver(FlightConfig(), args)
    run_cfg = LandingRunConfig(noise=args.noise, seed=args.seed, start_xy_m=args.start[:2],
                               duration_s=max(args.duration, 30.0),
                               fix_hz=args.beacon_rate or 100.0,
                               beacon_noise_m=(0.02 if args.beacon_noise is None
                                               else args.beacon_noise)
                               if args.beacon_rate else None,
                               beacon_latency_s=args.beacon_latency_ms / 1e3
                               if args.beacon_rate else 0.0,
                               beacon_vel_noise_mps=args.beacon_vel_noise,
                               firmware=args.firmware)
    if args.firmware == "real":
        if not args.through_firmware:
            raise ConfigError("--firmware real needs --through-firmware")
        from sim.crazyflie.real_firmware import load_bindings

        load_bindings()
    # bad input fails before a log file exists
    path = None if args.through_firmware else make_path(
        None if args.path else args.scenario, args.path, args.speed, args.path_scale)
    recorder = None
    if args.log:
        from flightctl.flightlog.recorder import FlightRecorder, flight_attachments

        recorder = FlightRecorder(args.log, {
            "mode": "lockstep", "scenario": args.path or args.scenario, "speed_mps": args.speed,
            "seed": args.seed, "noise": args.noise, "vehicle": vehicle.source,
            "actuation": "attitude (simulated firmware)" if args.through_firmware
            else "motors", "run": run_cfg, "config": flight},
            flight_attachments(vehicle, flight))
    summary: dict[str, Any] = {}
    try:
        if path is None:
            summary = run_landing_firmware(vehicle, args.scenario, flight, run_cfg,
                                           args.speed, args.path, recorder=recorder)
        else:
            summary = run_landing(vehicle, path, flight, run_cfg, recorder=recorder)
    finally:
        if recorder is not None:
            recorder.close(summary or None)
            summary["log"] = str(args.log)
    if args.json:
        print(json.dumps(summary))
    else:
        _print_landing(summary)
    return EXIT_OK if summary["landed"] else EXIT_FAILED


def cmd_sim(args: argparse.Namespace) -> int:
    from flightctl.plots import tracking_figures

    if args.through_firmware and not args.land:
        raise ConfigError("--through-firmware needs --land (the tracking runs plan motors)")
    if args.beacon_rate is None:
        for flag in ("beacon_noise", "beacon_vel_noise"):
            if getattr(args, flag) is not None:
                raise ConfigError(f"--{flag.replace('_', '-')} needs --beacon-rate")

    args.speed = platform_speed(args.path, args.speed)
    if args.land:
        return cmd_sim_land(args)
    run, path = _build_run(args)
    metrics, trace = run.run()
    metrics = {"scenario": path.name, "preset": args.preset, "horizon": run.mpc.N, **metrics}
    arrays = trace.arrays()
    if args.plot:
        files = tracking_figures(arrays, args.plot, f"{path.name}, {args.preset} preset",
                                 run.ts)
        metrics["plots"] = [str(f) for f in files]
    if args.log:
        from flightctl.flightlog.trace import write_trace_log

        meta = {"scenario": path.name, "preset": args.preset, "horizon": run.mpc.N,
                "speed_mps": args.speed, "seed": args.seed, "noise": args.noise}
        metrics["log"] = str(write_trace_log(arrays, args.log, meta, metrics))
    if args.json:
        print(json.dumps(metrics))
    else:
        _print_metrics(metrics)
    return EXIT_OK


def _print_metrics(m: dict[str, Any]) -> None:
    conv = "never" if m["converged_s"] is None else f"{m['converged_s']:.2f} s"
    print(f"{m['scenario']} ({m['preset']} preset, N = {m['horizon']}), {m['steps']} steps")
    print(f"  converged: {conv}; rms error (last 3 s) {m['rms_error_m'] * 100:.2f} cm; "
          f"min {m['min_error_m'] * 100:.2f} cm at {m['t_min_error_s']:.2f} s; "
          f"final {m['final_error_m'] * 100:.2f} cm; diverged: {m['diverged']}")
    s = m["solve_ms"]
    print(f"  QP solve p50 {s['p50']:.3f} ms, p99 {s['p99']:.3f} ms, max {s['max']:.3f} ms; "
          f"overruns {m['overruns']}; failed solves {m['failed_solves']}")
    for key in ("plots", "log"):
        if key in m:
            where = m[key] if isinstance(m[key], str) else Path(m[key][0]).parent
            print(f"  {key}: {where}")


def cmd_tune(args: argparse.Namespace) -> int:
    from sim.tune import run_tune

    if args.address and args.backend != "dask":
        raise ConfigError("--address needs --backend dask")
    summary = run_tune(q1=args.q1, q2=args.q2, out_dir=Path(args.out), workers=args.workers,
                       scenario=args.scenario, steps=args.steps, progress=not args.json,
                       backend=args.backend, address=args.address)
    if args.json:
        print(json.dumps(summary))
    else:
        print(f"grid {summary['grid']} done ({summary['computed']} computed, "
              f"{summary['resumed']} resumed from {summary['results']})")
        for name, best in summary["best"].items():
            print(f"  best {name}: Q1 = {best['q1']:.1f}, Q2 = {best['q2']:.2f} "
                  f"({best['value']:.4g})")
        print(f"  heatmaps: {', '.join(summary['plots'])}")
    return EXIT_OK


def cmd_demo(args: argparse.Namespace) -> int:
    from flightctl.fly import demo

    cfg = _with_qp_solver(_flight_config(args.config), args)
    print(f"flightctl demo: SITL dry run, {args.scenario} at {args.speed} m/s, through cflib "
          "over udp://127.0.0.1", file=sys.stderr)
    rover = args.platform_source == "autopilot"
    if args.platform_source != "beacon" and args.beacon_message != "global_position_int":
        raise ConfigError(f"--beacon-message is the beacon's: not with --platform-source "
                          f"{args.platform_source}")
    # The rover: asked for 10 Hz of 2 cm RTK fixes with velocity noise (the route model).
    summary = demo(args.scenario, args.speed, args.out, args.seed, cfg=cfg,
                   plots=not args.no_plots, beacon_message=args.beacon_message,
                   autopilot=rover, rtk_after_s=args.rtk_after,
                   beacon_hz=10.0 if rover else 100.0, beacon_noise_m=0.02 if rover else 0.005,
                   beacon_vel_noise_mps=0.02 if rover else 0.0,
                   positioning=args.positioning, mocap_deck=args.platform_source == "mocap",
                   live=None if args.no_live else args.live, quiet=args.quiet)
    if args.json:
        print(json.dumps(summary))
    else:
        _print_landing(summary)
        print(f"  look closer: flightctl logs show {summary['log']}  |  flightctl logs plot "
              f"{summary['log']}  |  open it in Foxglove or PlotJuggler (MCAP)")
    return EXIT_OK if summary["landed"] else EXIT_FAILED


def cmd_fly(args: argparse.Namespace) -> int:
    from flightctl.alignment import IDENTITY, AlignedFeed
    from flightctl.beacon.bridge import BeaconBridge
    from flightctl.beacon.monitor import settled_stats, source_line
    from flightctl.errors import PreflightError
    from flightctl.fly import DEFAULT_PARAMS, fly_uri
    from flightctl.link.crazyflie import LinkError
    from flightctl.loop import WallClock
    from flightctl.positioning.mocap import MocapError
    from flightctl.progress import ConnectSteps
    from flightctl.vehicle import load_vehicle

    cfg = _with_qp_solver(_flight_config(args.config), args)
    _check_log_path(args.log)
    if args.attitude_loop:
        from flightctl.identify_link import attitude_loop_from_file

        cfg = cfg.with_(attitude_loop=attitude_loop_from_file(args.attitude_loop,
                                                              cfg.attitude_loop))
    params = None
    if args.no_params_check:
        print("flightctl fly: WARNING: --no-params-check: the firmware params are not verified",
              file=sys.stderr)
    else:
        params = Path(args.params) if args.params else DEFAULT_PARAMS
        if not params.is_file():
            raise ConfigError(f"--params: no such file {params} (pass the firmware_params "
                              "file this vehicle flies with, or --no-params-check)")
    if args.platform_source == "mocap":
        from flightctl.fly import for_mocap_deck

        cfg = for_mocap_deck(cfg)
    one_mocap_frame = args.positioning == "mocap" and args.platform_source == "mocap"
    alignment = IDENTITY if one_mocap_frame and not args.alignment else _alignment(args)
    clock = WallClock()
    session = _mocap_session(args, clock)
    bridge = BeaconBridge(_bridge_config(args, args.beacon), lambda m: m - clock.t0) \
        if args.platform_source == "beacon" else None
    feed: Any = bridge if bridge is not None else session.deck if session else None
    try:
        with contextlib.ExitStack() as stack:
            if bridge is not None:
                stack.enter_context(bridge)
            if session is not None:
                print(f"flightctl fly: connecting to the mocap system {session.source}",
                      file=sys.stderr, flush=True)
                session.open()
                stack.callback(session.close)
            deck_line = (lambda: source_line(settled_stats(bridge))) if bridge is not None \
                else session.deck_line if session is not None else None
            _, summary = fly_uri(args.uri, AlignedFeed(feed, alignment), clock, cfg,
                                 load_vehicle(args.vehicle), args.log,
                                 {"mode": "fly", "beacon": args.beacon,
                                  "beacon_insecure": args.insecure,
                                  "platform_frame": args.platform_frame,
                                  "platform_source": args.platform_source,
                                  "positioning": args.positioning,
                                  "mocap": str(args.mocap) if args.mocap else None,
                                  "alignment": alignment.describe()}, params_file=params,
                                 source_report=deck_line,
                                 positioning=session if args.positioning == "mocap" else None,
                                 live=None if args.no_live else args.live,
                                 progress=ConnectSteps(quiet=args.quiet))
    except (LinkError, PreflightError, MocapError) as exc:
        print(f"flightctl fly: {exc}", file=sys.stderr)
        return EXIT_FAILED
    if bridge is not None:
        summary.setdefault("beacon", {"bridge": bridge.stats()})
    if args.json:
        print(json.dumps(summary))
    else:
        _print_landing(summary)
    return EXIT_OK if summary["landed"] else EXIT_FAILED


def _mocap_session(args: argparse.Namespace, clock: Any) -> Any:
    """The flight's mocap session (not yet connected) when anything uses ``--mocap``."""
    from flightctl.positioning.session import MocapSession

    used = args.positioning == "mocap" or args.platform_source == "mocap"
    if args.mocap is None:
        if used:
            raise ConfigError("--mocap: missing: --positioning mocap and --platform-source mocap "
                              "read the room's motion capture (e.g. --mocap "
                              "qualisys://192.168.1.5:22222)")
        return None
    if not used:
        raise ConfigError("--mocap: nothing uses it: add --positioning mocap (the drone's "
                          "position) and/or --platform-source mocap (the deck's)")
    if args.mocap_body == args.deck_body and args.positioning == "mocap" and \
            args.platform_source == "mocap":
        raise ConfigError(f"--deck-body: the drone and the deck are both {args.mocap_body!r}")
    return MocapSession(args.mocap,
                        args.mocap_body if args.positioning == "mocap" else None,
                        args.deck_body if args.platform_source == "mocap" else None,
                        lambda m: m - clock.t0, orientation=not args.mocap_position_only)


def _alignment(args: argparse.Namespace) -> Any:
    """The alignment fly applies: the file's; one frame with --no-alignment (warns) or on a
    SITL; a real vehicle without either is refused before any link opens."""
    from flightctl.alignment import IDENTITY, load_alignment

    if args.alignment:
        return load_alignment(args.alignment)
    if args.no_alignment:
        print("flightctl fly: WARNING: --no-alignment: the platform's positions are used as "
              "they come, in the drone's frame", file=sys.stderr)
        return IDENTITY
    if args.uri.startswith("radio://"):
        raise ConfigError("--alignment: missing: run flightctl align (the drone on the deck "
                          "while it is driven), or pass --no-alignment if the drone's "
                          "positioning and the platform source share one frame")
    return IDENTITY


def cmd_align(args: argparse.Namespace) -> int:
    from flightctl.align_link import align, describe
    from flightctl.alignment import write_alignment
    from flightctl.beacon.bridge import BeaconBridge
    from flightctl.link.crazyflie import LinkError
    from flightctl.link.options import TOC_CACHE_DIR
    from flightctl.loop import WallClock
    from flightctl.vehicle import load_vehicle

    out = Path(args.out)
    if out.is_dir():
        raise ConfigError(f"--out {args.out}: is a directory (give a file name)")
    clock = WallClock()
    bridge = BeaconBridge(_bridge_config(args, args.beacon), lambda m: m - clock.t0)
    print(f"flightctl align: the drone resting on the deck's centre, drive the deck for "
          f"{args.duration:g} s", file=sys.stderr)
    TOC_CACHE_DIR.mkdir(parents=True, exist_ok=True)
    try:
        with bridge:
            fit = align(args.uri, load_vehicle(args.vehicle), bridge,
                        lambda m: m - clock.t0, clock.now, args.duration,
                        f"{args.beacon} ({args.platform_frame} frame)", str(TOC_CACHE_DIR))
    except LinkError as exc:
        print(f"flightctl align: {exc}", file=sys.stderr)
        return EXIT_FAILED
    write_alignment(fit, out)
    if args.json:
        print(json.dumps(fit.describe()))
    else:
        print(f"alignment: {describe(fit)}\n  written to {out} (fly --alignment {out})")
    return EXIT_OK


def _check_log_path(path: str | None) -> None:
    """Refuse, before any link opens, a log path that cannot become a file."""
    if path is None:
        return
    p = Path(path)
    if p.is_dir():
        raise ConfigError(f"--log {path}: is a directory (give a file name, e.g. "
                          f"{p / 'flight.mcap'})")
    parent = next((a for a in p.absolute().parents if a.exists()), None)
    if parent is not None and not parent.is_dir():
        raise ConfigError(f"--log {path}: {parent} is a file, not a directory")


def _flight_config(path: str | None) -> Any:
    """The flight config: the defaults, or a file's overrides (bad files fail here, before
    any link or log exists)."""
    from flightctl.flightconfig import FlightConfig
    from flightctl.flightconfig_file import load_flight_config

    return FlightConfig() if path is None else load_flight_config(path)


def cmd_report(args: argparse.Namespace) -> int:
    from flightctl.report import report

    page = report(args.runs, args.workers, tracking=not args.no_tracking,
                  crazyflow=False if args.no_crazyflow else None,
                  progress=lambda m: print(m, file=sys.stderr))
    out = Path(args.out)
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(page, encoding="utf-8")
    print(page, end="")
    print(f"report: wrote {out}", file=sys.stderr)
    return 0


def cmd_config(args: argparse.Namespace) -> int:
    from flightctl.config_doc import markdown, show
    from flightctl.flightconfig import FlightConfig

    if args.config_command == "doc":
        print(markdown(FlightConfig()), end="")
    else:
        print(show(_flight_config(args.config)), end="")
    return 0


def _bridge_config(args: argparse.Namespace, listen: str) -> Any:
    from flightctl.beacon.bridge import BridgeConfig
    from flightctl.beacon.geodesy import DEFAULT_ORIGIN, GeoOrigin
    from flightctl.beacon.quality import QualityConfig
    from flightctl.beacon.signing import load_key_file, state_path_for

    if args.insecure:
        print("flightctl: WARNING: --insecure: unsigned beacon traffic is accepted; anyone on "
              "the link can steer the landing", file=sys.stderr)
    key = load_key_file(args.key_file) if args.key_file else None
    origin = GeoOrigin.parse(args.origin) if args.origin else DEFAULT_ORIGIN
    quality = QualityConfig(landing_fix_type=LANDING_FIX_TYPES[args.landing_fix],
                            max_h_acc_m=args.max_h_acc_cm / 100.0,
                            min_satellites=args.min_satellites)
    return BridgeConfig(listen, key, args.insecure, origin, args.sysid,
                        latency_s=args.beacon_latency_ms / 1e3, frame=args.platform_frame,
                        quality=quality, own_sysid=args.own_sysid, stream_hz=args.stream_hz,
                        signing_state=str(state_path_for(args.key_file)) if args.key_file
                        else None)


def cmd_identify(args: argparse.Namespace) -> int:
    from flightctl.identify_link import IdentifyConfig, identify, write_fit
    from flightctl.link.crazyflie import LinkError
    from flightctl.vehicle import load_vehicle

    cfg = IdentifyConfig(hover_z_m=args.hover_z, step_deg=args.step_deg, repeats=args.repeats)
    out = Path(args.out)
    if out.is_dir():
        raise ConfigError(f"--out {out}: is a directory, give a file name")
    vehicle = load_vehicle(args.vehicle)
    try:
        result = identify(args.uri, vehicle, cfg,
                          progress=(lambda m: None) if args.json else print)
    except LinkError as exc:
        print(f"flightctl identify: {exc}", file=sys.stderr)
        return 1
    write_fit(out, result, args.uri)
    if args.json:
        print(json.dumps(result))
    else:
        g = result["with_gain"]
        print(f"attitude loop: tau {result['tau_s'] * 1e3:.1f} ms, dead time "
              f"{result['dead_time_s'] * 1e3:.1f} ms (unity gain, residual "
              f"{result['rms_rad'] * 1e3:.1f} mrad); with its gain free: {g['gain']:.3f}, tau "
              f"{g['tau_s'] * 1e3:.1f} ms, dead time {g['dead_time_s'] * 1e3:.1f} ms; "
              f"{result['steps']} steps; wrote {out} (fly --attitude-loop {out})")
    return EXIT_OK


def cmd_keygen(args: argparse.Namespace) -> int:
    from flightctl.beacon.signing import generate_key_file

    path = generate_key_file(args.file, overwrite=args.force)
    print(f"wrote a 32-byte MAVLink signing key to {path} (mode 0600); give the same file to "
          f"the beacon")
    return EXIT_OK


def cmd_beacon_monitor(args: argparse.Namespace) -> int:
    from flightctl.beacon.monitor import run_monitor

    run_monitor(_bridge_config(args, args.listen), args.count, args.duration, args.json)
    return EXIT_OK


def _add_beacon_options(p: argparse.ArgumentParser) -> None:
    g = p.add_mutually_exclusive_group()
    g.add_argument("--key-file", help="32-byte MAVLink signing key (flightctl keygen)")
    g.add_argument("--insecure", action="store_true",
                   help="accept unsigned beacon traffic (warns; never for real flights)")
    p.add_argument("--origin", help="LAT,LON,ALT of the local ENU frame (deg, deg, m)")
    p.add_argument("--sysid", type=int, help="beacon system id (default: the first heard)")
    p.add_argument("--beacon-latency-ms", type=number(0.0, 5000.0), default=50.0,
                   help="the beacon's fixed measurement-to-arrival latency")
    p.add_argument("--platform-frame", choices=("global", "local"), default="global",
                   help="the platform's positions: GPS (GLOBAL_POSITION_INT / FOLLOW_TARGET "
                        "at --origin), or a rover autopilot's local NED frame "
                        "(LOCAL_POSITION_NED, ODOMETRY, ATT_POS_MOCAP)")
    p.add_argument("--stream-hz", type=number(0.0, 200.0), default=10.0,
                   help="the position rate asked of an autopilot source (SET_MESSAGE_INTERVAL; "
                        "0: ask nothing) [Hz]")
    p.add_argument("--landing-fix", choices=tuple(LANDING_FIX_TYPES), default="rtk_fixed",
                   help="the least GPS fix a landing is made on (tracking goes on below it)")
    p.add_argument("--max-h-acc-cm", type=number(0.1, 1000.0), default=5.0,
                   help="the largest reported horizontal accuracy a landing is made on [cm]")
    p.add_argument("--min-satellites", type=integer(0, 64), default=6,
                   help="the fewest satellites (where reported) a landing is made on")
    p.add_argument("--own-sysid", type=integer(1, 255), default=245,
                   help="the bridge's own MAVLink system id (not 255: a GCS's)")


def _live_address(text: str) -> tuple[str, int]:
    host, sep, port_text = text.rpartition(":")
    try:
        port = int(port_text)
    except ValueError:
        port = -1
    if not sep or not host or not 0 <= port <= 65535:
        raise argparse.ArgumentTypeError(f"expected HOST:PORT (port 0-65535; 0: any free), "
                                         f"got {text!r}")
    return host, port


def _add_live_options(p: argparse.ArgumentParser) -> None:
    p.add_argument("--quiet", action="store_true",
                   help="print no connect steps and no status line (warnings and the final "
                        "summary still)")
    g = p.add_mutually_exclusive_group()
    g.add_argument("--live", type=_live_address, default=("127.0.0.1", 8765),
                   metavar="HOST:PORT",
                   help="serve the live Foxglove view here (default 127.0.0.1:8765, the "
                        "Foxglove app's default connection; open "
                        "flightctl/data/foxglove/flightctl-layout.json as its layout)")
    g.add_argument("--no-live", action="store_true",
                   help="no live view (the log still gets its Foxglove channels)")


def _mocap_source(text: str) -> Any:
    from flightctl.positioning.mocap import MocapSource

    try:
        return MocapSource.parse(text)
    except ConfigError as exc:
        raise argparse.ArgumentTypeError(str(exc).removeprefix("--mocap: ")) from None


def _add_mocap_options(p: argparse.ArgumentParser) -> None:
    p.add_argument("--positioning", choices=("deck", "mocap"), default="deck",
                   help="the drone's position: its own positioning deck (Lighthouse, Loco), or "
                        "the room's motion capture (--mocap) sent to it as external pose")
    p.add_argument("--platform-source", choices=("beacon", "mocap"), default="beacon",
                   help="the deck's position: the MAVLink beacon (--beacon), or its rigid "
                        "body in the room's motion capture (--mocap; with --positioning mocap "
                        "one frame, nothing to align)")
    p.add_argument("--mocap", metavar="SYSTEM://HOST[:PORT]", type=_mocap_source,
                   help="the motion-capture system (the motioncapture package): "
                        "qualisys://HOST[:BASE_PORT], optitrack://HOST[:COMMAND_PORT], "
                        "vicon://HOST or vrpn://HOST")
    p.add_argument("--mocap-body", default="cf", help="the drone's rigid body name")
    p.add_argument("--deck-body", default="deck", help="the deck's rigid body name (its "
                   "origin on the deck's surface centre)")
    p.add_argument("--mocap-position-only", action="store_true",
                   help="send the drone's mocap position only (cflib send_extpos), not its "
                        "orientation (send_extpose): for bodies whose axes are not the "
                        "drone's")


LANDING_FIX_TYPES = {"rtk_fixed": 6, "rtk_float": 5, "3d": 3}
"""--landing-fix: the GPS fix types (GPS_RAW_INT fix_type) a landing may be made on."""


def cmd_sitl(args: argparse.Namespace) -> int:
    """Replace this process with the SITL world (signals then reach it directly)."""
    import os

    os.execv(sys.executable, [sys.executable, "-m", "sim", *args.sim_args])
    return EXIT_OK  # pragma: no cover - execv does not return


def cmd_bench(args: argparse.Namespace) -> int:
    if args.sitl:
        from flightctl.bench import sitl_rt

        result = sitl_rt.run(seconds=args.seconds, probe_s=0.0 if args.quick else 5.0,
                             connects=5 if args.quick else 20)
        if args.json:
            print(json.dumps({"sitl": result}))
        else:
            lat = result["lateness_ms"]
            print(f"SITL real time over {result['seconds']:.0f} s with 100 Hz setpoints and two "
                  f"100 Hz log blocks:")
            print(f"  physics step lateness p50 {lat['p50']:.3f} ms, p99 {lat['p99']:.3f} ms, "
                  f"max {lat['max']:.1f} ms (target p99 < 2 ms); CPU "
                  f"{result['sitl_cpu_percent']:.0f} % of one core")
            rates = result["log_samples_per_s"]
            print(f"  log samples/s received: {rates[0]:.1f}, {rates[1]:.1f}")
            conn = result["connect"]
            if conn:
                cold = conn["cold_ms"]
                print(f"  fully connected, empty TOC cache ({cold['n']} connects): p50 "
                      f"{cold['p50']:.0f} ms, p99 {cold['p99']:.0f} ms, max {cold['max']:.0f} ms; "
                      f"with the cache {conn['warm_ms']:.0f} ms (target < 1000 ms)")
            cs = result["machine_cold_start"]
            print(f"  this machine after {cs['idle_ms']:.0f} ms asleep: a small workload takes "
                  f"{cs['after_sleep_us']:.1f} us vs {cs['back_to_back_us']:.1f} us back to "
                  f"back ({cs['ratio']:.1f}x)")
            st = result["machine_stalls_before"]
            if st:
                print(f"  this machine alone: {st['gaps_over_3ms']} stalls > 3 ms in "
                      f"{st['seconds']:.0f} s, worst {st['worst_ms']:.1f} ms")
        return EXIT_OK
    if args.logs:
        from flightctl.bench import logs as log_bench

        r = log_bench.run(flight_s=args.seconds if args.seconds != 20.0 else 60.0)
        print(json.dumps({"logs": r}) if args.json else log_bench.format_report(r))
        return EXIT_OK
    from flightctl.bench import mpc as mpc_bench

    result = mpc_bench.run_all(quick=args.quick, progress=not args.no_progress,
                               cache_dir=args.codegen_dir)
    print(json.dumps(result) if args.json else mpc_bench.format_report(result))
    return EXIT_OK


def build_parser() -> argparse.ArgumentParser:
    parser: argparse.ArgumentParser = OneLineParser(prog="flightctl", description=__doc__)
    sub = parser.add_subparsers(dest="command", required=True)

    p = sub.add_parser("model", help="print the linearised, discretised model")
    p.add_argument("--vehicle", help="vehicle TOML file")
    p.add_argument("--ts", type=number(0.0, 1.0, lo_open=True), default=0.01,
                   help="sample time [s]")
    p.add_argument("--json", action="store_true")
    p.set_defaults(func=cmd_model)

    p = sub.add_parser("sim", help="lock-step closed-loop simulation (no sockets)")
    _add_run_options(p)
    p.add_argument("--json", action="store_true")
    p.add_argument("--plot", metavar="DIR", help="write the paper's figures as PNG")
    p.add_argument("--log", metavar="FILE", help="write the flight log (MCAP, one message per "
                                                 "tick; see `flightctl logs`)")
    p.add_argument("--land", action="store_true",
                   help="fly the landing mission (takeoff, track, descend, touch down)")
    p.add_argument("--through-firmware", action="store_true",
                   help="with --land: attitude setpoints through the simulated firmware")
    p.add_argument("--firmware", choices=("imitation", "real"), default="imitation",
                   help="with --through-firmware: the SITL's imitation, or the real firmware's "
                        "controller and mixer (cffirmware bindings; set CFFIRMWARE_PATH)")
    p.add_argument("--beacon-rate", type=number(0.1, 1000.0),
                   help="platform fixes per second from a simulated beacon (default: a fix "
                        "every tick; with --land 100)")
    p.add_argument("--beacon-noise", type=number(0.0, 10.0), default=None,
                   help="with --beacon-rate: horizontal sigma [m] (vertical 2x, velocity 1x/s)")
    p.add_argument("--beacon-vel-noise", type=number(0.0, 10.0),
                   help="with --beacon-rate: velocity sigma [m/s] (default: the noise, per s)")
    p.add_argument("--beacon-latency-ms", type=number(0.0, 5000.0), default=50.0,
                   help="with --beacon-rate: measurement-to-arrival latency")
    p.add_argument("--platform-model", choices=("route", "turn", "cv"), default="route",
                   help="with --beacon-rate: the platform estimator (route: the learned "
                   "periodic route in front of the turn UKF, which it falls back to)")
    p.set_defaults(func=cmd_sim)

    p = sub.add_parser("tune", help="Q1 x Q2 sweep of the paper preset (Figs. 2-3)")
    p.add_argument("--q1", type=_range, default=(1.0, 250.0, 10), help="LO:HI:COUNT")
    p.add_argument("--q2", type=_range, default=(0.0, 2.0, 5), help="LO:HI:COUNT")
    p.add_argument("--workers", type=int, default=2)
    p.add_argument("--backend", default="local", choices=("local", "dask"))
    p.add_argument("--address", help="dask scheduler tcp://HOST:PORT (default: a local "
                                     "cluster of --workers processes)")
    p.add_argument("--scenario", default="line")
    p.add_argument("--steps", type=int, default=100, help="ticks per run (paper: 100)")
    p.add_argument("--out", default="out/tune", help="results and heatmaps directory")
    p.add_argument("--json", action="store_true")
    p.set_defaults(func=cmd_tune)

    p = sub.add_parser("demo", help="the main job: a full SITL dry run over cflib")
    p.add_argument("--scenario", default="ellipse", choices=SCENARIOS)
    p.add_argument("--speed", type=SPEED, default=1.0)
    p.add_argument("--seed", type=integer(0), default=0)
    p.add_argument("--out", default="out/demo", help="where the log and plots go")
    p.add_argument("--no-plots", action="store_true")
    p.add_argument("--config", help="flight config TOML: overrides of the defaults "
                   "(flightctl/flightconfig_file.py)")
    p.add_argument("--beacon-message", choices=POSITION_MESSAGES, default="global_position_int",
                   help="the platform's position message: GPS, or a rover autopilot's local "
                        "NED one (read with --platform-frame local)")
    _add_qp_solver(p)
    p.add_argument("--platform-source", choices=("beacon", "autopilot", "mocap"),
                   default="beacon",
                   help="the deck's position from the GPS beacon (100 Hz), from a "
                        "simulated ArduPilot rover asked for 10 Hz (2 cm RTK), or from the "
                        "room's motion capture (the deck's rigid body, 100 Hz)")
    p.add_argument("--positioning", choices=("deck", "mocap"), default="deck",
                   help="the drone's position from its own positioning deck, or from the "
                        "room's motion capture sent to it as external pose (the SITL's "
                        "Qualisys server through the motioncapture package)")
    _add_live_options(p)
    p.add_argument("--rtk-after", type=number(0.0, 600.0), default=0.0, metavar="S",
                   help="with --platform-source autopilot: RTK float (no landing) for S s")
    p.add_argument("--json", action="store_true")
    p.set_defaults(func=cmd_demo)

    p = sub.add_parser("fly", help="fly a Crazyflie (radio://) or the SITL (udp://)")
    p.add_argument("--uri", required=True, type=uri,
                   help="radio://0/80/2M/E7E7E7E7E7 or udp://HOST:PORT")
    p.add_argument("--beacon", default=f"udpin:0.0.0.0:{DEFAULT_LISTEN_PORT}",
                   help="platform beacon link: udpin:HOST:PORT or serial:DEVICE[:BAUD]")
    _add_beacon_options(p)
    p.add_argument("--log", default="out/fly/flight.mcap", help="flight log (MCAP)")
    p.add_argument("--params", help="firmware_params YAML verified before takeoff (default: "
                                    "the package's data/firmware_params/crazyflie2.yaml)")
    p.add_argument("--attitude-loop", metavar="FILE",
                   help="the attitude-loop fit `flightctl identify` wrote for this vehicle")
    aligned = p.add_mutually_exclusive_group()
    aligned.add_argument("--alignment", metavar="FILE",
                         help="the platform source's frame in the drone's (`flightctl align`; "
                              "needed on radio://, refused when older than 12 h)")
    aligned.add_argument("--no-alignment", action="store_true",
                         help="the drone's positioning and the platform source share one "
                              "frame (warns; the default on udp://, the SITL's frames are one)")
    p.add_argument("--no-params-check", action="store_true",
                   help="skip the firmware params preflight (warns)")
    _add_mocap_options(p)
    _add_live_options(p)
    _add_qp_solver(p)
    p.add_argument("--vehicle", help="vehicle TOML file")
    p.add_argument("--config", help="flight config TOML: overrides of the defaults "
                   "(flightctl/flightconfig_file.py)")
    p.add_argument("--json", action="store_true")
    p.set_defaults(func=cmd_fly)

    p = sub.add_parser("align", help="measure the platform source's frame against the drone's "
                                     "(the drone resting on the deck while it is driven)")
    p.add_argument("--uri", required=True, type=uri, help="radio://... or udp://HOST:PORT")
    p.add_argument("--beacon", default=f"udpin:0.0.0.0:{DEFAULT_LISTEN_PORT}",
                   help="platform beacon link: udpin:HOST:PORT or serial:DEVICE[:BAUD]")
    _add_beacon_options(p)
    p.add_argument("--duration", type=number(1.0, 600.0), default=10.0,
                   help="seconds to record while the deck is driven [s]")
    p.add_argument("--out", default="alignment.json", help="the alignment, for fly --alignment")
    p.add_argument("--vehicle", help="vehicle TOML file")
    p.add_argument("--json", action="store_true")
    p.set_defaults(func=cmd_align)

    p = sub.add_parser("identify", help="identify the onboard attitude loop over the link "
                                        "(hover on the firmware, roll/pitch steps, land)")
    p.add_argument("--uri", required=True, type=uri, help="radio://... or udp://HOST:PORT")
    p.add_argument("--out", default="out/identify/attitude_loop.json",
                   help="the fit, for fly --attitude-loop")
    p.add_argument("--step-deg", type=number(1.0, 20.0), default=8.0)
    p.add_argument("--hover-z", type=number(0.2, 2.0), default=0.5, help="hover height [m]")
    p.add_argument("--repeats", type=int, default=2, help="sets of four steps")
    p.add_argument("--vehicle", help="vehicle TOML (default: the Crazyflie 2.0 file)")
    p.add_argument("--json", action="store_true")
    p.set_defaults(func=cmd_identify)

    p = sub.add_parser("report", help="rerun the headline figures and write them, each row "
                                      "with its command, commit and machine")
    p.add_argument("--runs", type=integer(1, 100000), default=100,
                   help="Monte Carlo runs a landing row")
    p.add_argument("--workers", type=integer(1, 256), default=2)
    p.add_argument("--out", default="docs/headline.md")
    p.add_argument("--no-tracking", action="store_true", help="skip the tracking rows")
    p.add_argument("--no-crazyflow", action="store_true",
                   help="skip the crazyflow row even when its environment is there")
    p.set_defaults(func=cmd_report)

    p = sub.add_parser("config", help="the flight configuration: the effective values, or the "
                                      "generated reference (docs/configuration.md)")
    csub = p.add_subparsers(dest="config_command", required=True)
    c = csub.add_parser("show", help="every field with the value that would fly")
    c.add_argument("--config", help="a flight config TOML whose overrides to apply")
    c.set_defaults(func=cmd_config)
    c = csub.add_parser("doc", help="the configuration reference in markdown (the defaults)")
    c.set_defaults(func=cmd_config)

    p = sub.add_parser("keygen", help="write a random MAVLink signing key (mode 0600)")
    p.add_argument("file")
    p.add_argument("--force", action="store_true", help="replace an existing key")
    p.set_defaults(func=cmd_keygen)

    p = sub.add_parser("beacon", help="the platform beacon link")
    bsub = p.add_subparsers(dest="beacon_command", required=True)
    m = bsub.add_parser("monitor", help="print accepted beacon fixes and rejection counts")
    m.add_argument("--listen", required=True, help="udpin:HOST:PORT or serial:DEVICE[:BAUD]")
    _add_beacon_options(m)
    m.add_argument("--count", type=integer(1), help="stop after N accepted fixes")
    m.add_argument("--duration", type=number(0.0, 1e6, lo_open=True),
                   help="stop after S seconds")
    m.add_argument("--json", action="store_true")
    m.set_defaults(func=cmd_beacon_monitor)

    register_params(sub)
    register_logs(sub)
    register_mc(sub)
    register_faults(sub)

    p = sub.add_parser("sitl", help="run the SITL world (same options as python -m sim)")
    p.add_argument("sim_args", nargs=argparse.REMAINDER)
    p.set_defaults(func=cmd_sitl)

    p = sub.add_parser("bench", help="benchmarks (speed and real-time targets)")
    p.add_argument("--sitl", action="store_true", help="SITL real-time benchmark")
    p.add_argument("--logs", action="store_true",
                   help="flight-log benchmark: a 60 s SITL flight's log into pandas and CSV")
    p.add_argument("--seconds", type=number(0.0, 3600.0, lo_open=True), default=20.0,
                   help="with --sitl: run length; with --logs: flight length (default 60)")
    p.add_argument("--quick", action="store_true", help="a small run (tests, < 60 s)")
    p.add_argument("--json", action="store_true")
    p.add_argument("--no-progress", action="store_true", help="no progress bar on stderr")
    p.add_argument("--codegen-dir", default="out/bench/codegen",
                   help="where OSQP's generated C code is built and cached")
    p.set_defaults(func=cmd_bench)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    if argv[:1] == ["sitl"]:   # every option is the world's own (python -m sim --help)
        return cmd_sitl(argparse.Namespace(sim_args=argv[1:]))
    return quiet_broken_pipe(lambda: _main(argv))


def _main(argv: list[str]) -> int:
    parser = build_parser()
    try:
        args = parser.parse_args(argv)
    except SystemExit as exc:   # a bad flag (its one line is out) or --help
        return int(exc.code or 0)
    try:
        return int(args.func(args))
    except ConfigError as exc:
        print(f"flightctl: error: {one_line(str(exc))}", file=sys.stderr)
        return EXIT_USAGE
    except KeyboardInterrupt:
        print("flightctl: interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":
    sys.exit(main())
