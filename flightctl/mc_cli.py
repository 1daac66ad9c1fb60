"""`flightctl mc`: the landing Monte Carlo's command line (see :mod:`flightctl.montecarlo`)."""

from __future__ import annotations

import argparse
import json
from typing import Any

from flightctl.cli_types import integer, number
from sim.path_options import SPEED_HELP, platform_speed
from sim.paths import SCENARIOS

EXIT_OK = 0


def _sweep(text: str) -> tuple[str, float, float, float]:
    """'speed=LO:HI:STEP' -> ('speed', lo, hi, step)."""
    name, _, rng = text.partition("=")
    parts = rng.split(":")
    try:
        if name != "speed" or len(parts) != 3:
            raise ValueError
        lo, hi, step = (float(p) for p in parts)
    except ValueError as exc:
        raise argparse.ArgumentTypeError(f"expected speed=LO:HI:STEP, got {text!r}") from exc
    if not step > 0 or hi < lo or lo < 0:
        raise argparse.ArgumentTypeError(f"expected 0 <= LO <= HI and STEP > 0, got {text!r}")
    return name, lo, hi, step


def register(sub: Any) -> None:
    """Add ``mc`` to the ``flightctl`` subcommands."""
    p = sub.add_parser("mc", help="Monte Carlo of landings in lock-step (success rate, CI)",
                       description=__doc__)
    where = p.add_mutually_exclusive_group()
    where.add_argument("--scenario", default="line", choices=SCENARIOS)
    where.add_argument("--path", help="platform path file: CSV t,x,y[,z] or GPX")
    p.add_argument("--runs", type=integer(1, 1000000), default=100,
                   help="runs (per speed with --sweep)")
    p.add_argument("--speed", type=number(0.0, 20.0, lo_open=True), help=SPEED_HELP)
    p.add_argument("--noise", default="seed", choices=("none", "seed"))
    p.add_argument("--latency-ms", type=number(0.0, 2000.0), default=0.0,
                   help="telemetry delay, and the same again for setpoints [ms]")
    p.add_argument("--loss", type=number(0.0, 1.0, hi_open=True), default=0.0,
                   help="probability a telemetry sample, and independently a setpoint, is lost")
    p.add_argument("--wind", type=number(0.0, 30.0), default=0.0,
                   help="steady wind [m/s] from a seeded direction, plus 30 %% gusts")
    p.add_argument("--actuation", default="attitude", choices=("attitude", "motors"),
                   help="attitude setpoints through the simulated firmware (default), or "
                        "motor commands on the plant (the paper's setup)")
    p.add_argument("--firmware", default="imitation", choices=("imitation", "real"),
                   help="with attitude actuation: the SITL's imitation of the firmware, or the "
                        "real firmware's controller and mixer (cffirmware bindings; set "
                        "CFFIRMWARE_PATH)")
    p.add_argument("--plant", default="sitl",
                   choices=("sitl", "crazyflow:so_rpy", "crazyflow:so_rpy_rotor"),
                   help="the vehicle under the firmware services: this project's plant, or "
                        "crazyflow's system-identified Crazyflie (its attitude loop and body; "
                        "needs `make crazyflow` or FLIGHTCTL_CRAZYFLOW_PYTHON)")
    p.add_argument("--attitude-loop", metavar="FILE",
                   help="fly with the attitude-loop fit `flightctl identify` wrote (tau, dead "
                        "time, DC gain) instead of the default model")
    p.add_argument("--mass-scale", type=float, default=1.0,
                   help="the simulated vehicle's mass / the vehicle file's (e.g. 1.15: a "
                        "positioning deck the file does not know)")
    p.add_argument("--thrust-scale", type=float, default=1.0,
                   help="the simulated rotors' thrust / what the firmware's map promises")
    p.add_argument("--friction", type=float, default=0.8, metavar="MU",
                   help="friction coefficient of the drone's feet on the deck and the floor "
                        "(default 0.8, a rubber foot)")
    p.add_argument("--actuation-delay-ms", type=float, default=0.0,
                   help="dead time every setpoint adds on top of the link latency, unknown to "
                        "the loop (an attitude loop slower than the one identified) [ms]")
    p.add_argument("--beacon-rate", type=number(0.1, 1000.0), default=None,
                   help="platform fixes from a beacon at this rate [Hz] (default: a fix every "
                        "control tick with the noise profile's sigma)")
    p.add_argument("--beacon-noise", type=number(0.0, 10.0),
                   help="with --beacon-rate: horizontal sigma [m] (vertical 2x; default 0.02)")
    p.add_argument("--beacon-vel-noise", type=number(0.0, 10.0),
                   help="with --beacon-rate: velocity sigma [m/s] (default: the noise, per s)")
    p.add_argument("--beacon-latency-ms", type=number(0.0, 5000.0), default=0.0,
                   help="with --beacon-rate: measurement-to-arrival latency [ms]")
    p.add_argument("--platform-model", choices=("route", "imm", "turn", "jerk"),
                   help="the platform estimator (default: the flight config's; the jerk "
                        "filter at a fix every tick)")
    p.add_argument("--qp-solver", choices=("osqp", "daqp"), default="osqp",
                   help="both MPCs' QP solver: OSQP (ADMM) or DAQP (dual active set, exact)")
    p.add_argument("--duration", type=number(0.0, 3600.0, lo_open=True), default=30.0,
                   help="max seconds per run")
    p.add_argument("--workers", type=integer(1, 256), default=2)
    p.add_argument("--backend", default="local", choices=("local", "dask"))
    p.add_argument("--address", help="dask scheduler tcp://HOST:PORT (default: a local "
                                     "cluster of --workers processes)")
    p.add_argument("--seed", type=integer(0), default=0, help="base seed: run i uses seed + i")
    p.add_argument("--sweep", type=_sweep, metavar="speed=LO:HI:STEP",
                   help="success against platform speed")
    p.add_argument("--grid", action="store_true",
                   help="the robustness grid: --runs runs in each of 27 cells, dead time "
                        "{10, 23, 35} ms x thrust scale {0.7, 1, 1.3} x mass {0.9, 1, 1.15}")
    p.add_argument("--no-plots", action="store_true")
    p.add_argument("--out", default="out/mc", help="results file, summaries and plots")
    p.add_argument("--json", action="store_true")
    p.set_defaults(func=cmd_mc)


def _attitude_loop(path: str | None) -> tuple[float, float, float] | None:
    if path is None:
        return None
    from flightctl.identify_link import load_attitude_loop

    fit = load_attitude_loop(path)
    return fit["tau_s"], fit["dead_time_s"], fit["gain"]


def _beacon(args: argparse.Namespace) -> dict[str, Any]:
    """The MCSpec fields of the beacon options; each needs --beacon-rate."""
    from flightctl.errors import ConfigError

    if args.beacon_rate is None:
        for flag in ("beacon_noise", "beacon_vel_noise", "platform_model"):
            if getattr(args, flag) is not None:
                raise ConfigError(f"--{flag.replace('_', '-')} needs --beacon-rate")
        if args.beacon_latency_ms:
            raise ConfigError("--beacon-latency-ms needs --beacon-rate")
        return {}
    noise = 0.02 if args.beacon_noise is None else args.beacon_noise
    return {"beacon_rate_hz": args.beacon_rate, "beacon_noise_m": noise,
            "beacon_vel_noise_mps": noise if args.beacon_vel_noise is None
            else args.beacon_vel_noise,
            "beacon_latency_s": args.beacon_latency_ms / 1e3,
            "platform_model": args.platform_model}


def cmd_mc(args: argparse.Namespace) -> int:
    from flightctl.errors import ConfigError
    from flightctl.montecarlo import MCSpec, run_mc, run_sweep, sweep_values

    if args.address and args.backend != "dask":
        raise ConfigError("--address needs --backend dask")
    if args.sweep and args.path:
        raise ConfigError(f"--sweep speed does not apply with --path {args.path}: the file's "
                          f"timestamps set the platform's speed")
    args.speed = platform_speed(args.path, args.speed)
    spec = MCSpec(scenario=args.scenario if not args.path else "file", path_file=args.path,
                  speed_mps=args.speed, noise=args.noise, latency_s=args.latency_ms / 1e3,
                  loss=args.loss, wind_mps=args.wind, seed=args.seed,
                  actuation=args.actuation, duration_s=args.duration,
                  firmware=args.firmware, mass_scale=args.mass_scale,
                  thrust_scale=args.thrust_scale,
                  actuation_delay_s=args.actuation_delay_ms / 1e3, plant=args.plant,
                  friction_mu=args.friction, attitude_loop=_attitude_loop(args.attitude_loop),
                  qp_solver=args.qp_solver, **_beacon(args))
    if args.path:   # a bad path file fails here, in one line, not in every worker
        from sim.paths import make_path

        make_path(None, args.path, spec.speed_mps)
    if spec.plant != "sitl":
        from sim.independent.crazyflow_plant import crazyflow_python

        crazyflow_python()
    if spec.firmware == "real":
        from sim.crazyflie.real_firmware import load_bindings

        load_bindings()
    common = {"runs": args.runs, "workers": args.workers, "backend": args.backend,
              "address": args.address, "out_dir": args.out, "progress": not args.json,
              "plots": not args.no_plots}
    if args.grid:
        from flightctl.montecarlo import run_grid

        result = run_grid(spec, args.runs, args.workers, args.backend, args.address, args.out,
                          not args.json)
        if args.json:
            print(json.dumps(result))
        else:
            _print_grid(result)
        return EXIT_OK
    if args.sweep:
        name, lo, hi, step = args.sweep
        result = run_sweep(spec, name, sweep_values(lo, hi, step), **common)
        if args.json:
            print(json.dumps(result))
        else:
            _print_sweep(result)
        return EXIT_OK
    result = run_mc(spec, **common)
    if args.json:
        print(json.dumps(result))
    else:
        _print_mc(result)
    return EXIT_OK


def _fmt(v: float | None, unit: str = " s") -> str:
    return "-" if v is None else f"{v:.2f}{unit}"


def _print_mc(r: dict[str, Any]) -> None:
    s = r["spec"]
    lo, hi = r["ci95"]
    where = f"{s['path_file']} (its own timing)" if s["path_file"] else \
        f"{s['scenario']} {s['speed_mps']:g} m/s"
    print(f"{where}, {s['actuation']}, noise {s['noise']}, "
          f"latency {s['latency_s'] * 1e3:g} ms, loss {s['loss'] * 100:g} %, "
          f"wind {s['wind_mps']:g} m/s, seeds {s['seed']}..{s['seed'] + r['runs'] - 1}")
    if s.get("beacon_rate_hz"):
        print(f"  beacon {s['beacon_rate_hz']:g} Hz, {s['beacon_noise_m'] * 100:g} cm, "
              f"{s['beacon_vel_noise_mps'] * 100:g} cm/s, {s['beacon_latency_s'] * 1e3:g} ms "
              f"late; platform model {s['platform_model'] or 'default'}")
    print(f"  landed {r['landed']} / {r['runs']} ({100 * r['success_rate']:.1f} %, 95 % CI "
          f"{100 * lo:.1f}-{100 * hi:.1f} %)")
    t = r["time_to_land_s"]
    print(f"  time to land p50 {_fmt(t['p50'])}, p95 {_fmt(t['p95'])}, max {_fmt(t['max'])}")
    off = r["touchdown_offset_m"]
    if off["dx"]["mean"] is not None:
        print(f"  touchdown offset dx {100 * off['dx']['mean']:+.1f} +- "
              f"{100 * off['dx']['std']:.1f} cm, dy {100 * off['dy']['mean']:+.1f} +- "
              f"{100 * off['dy']['std']:.1f} cm; radial p95 "
              f"{100 * (off['radial']['p95'] or 0):.1f} cm")
    print(f"  failures: {r['failures'] or 'none'}")
    tick = r.get("tick_cpu_ms") or {}
    if tick.get("p50") is not None:
        print(f"  QP {s.get('qp_solver', 'osqp')}: failed solves {r.get('failed_solves', 0)}; "
              f"tick CPU p50 {tick['p50']:.3f} ms, p99 {tick['p99']:.3f} ms (median over runs)")
    print(f"  {r['computed']} runs computed, {r['resumed']} resumed, {r['wall_s']:.1f} s on "
          f"{r['backend']} x {r['workers']}; results {r['results']}")
    if r.get("plots"):
        print(f"  plots: {', '.join(r['plots'])}")


def _print_grid(result: dict[str, Any]) -> None:
    print("delay ms  thrust  mass   T/W   landed        95 % CI     time to land p50")
    for c in result["cells"]:
        lo, hi = c["ci95"]
        p50 = c["time_to_land_s"]["p50"]
        print(f"{c['delay_ms']:8g}  {c['thrust_scale']:6g}  {c['mass_scale']:4g}  "
              f"{c['thrust_to_weight']:4.2f}  {c['landed']:4d}/{c['runs']:<4d}  "
              f"{lo:6.1%}-{hi:6.1%}   {'-' if p50 is None else f'{p50:.2f} s'}")
    w = result["worst"]
    print(f"worst cell: delay {w['delay_ms']:g} ms, thrust x{w['thrust_scale']:g}, mass "
          f"x{w['mass_scale']:g}: {w['success_rate']:.1%} ({w['failures']})")


def _print_sweep(r: dict[str, Any]) -> None:
    print("speed [m/s]  landed      success  95 % CI          time to land p50/p95 [s]  "
          "failures")
    for p in r["sweep"]:
        lo, hi = p["ci95"]
        t = p["time_to_land_s"]
        print(f"{p['speed_mps']:>10.2f}  {p['landed']:>4}/{p['runs']:<5}  "
              f"{100 * p['success_rate']:6.1f} %  {100 * lo:5.1f}-{100 * hi:5.1f} %    "
              f"{_fmt(t['p50'], '')} / {_fmt(t['p95'], '')}               {p['failures']}")
    print(f"highest speed with >= 90 % success: {r['max_speed_90_mps']} m/s (every speed up to "
          f"it: {r['max_speed_90_contiguous_mps']} m/s)")
    print(f"{r['computed']} runs computed in {r['wall_s']:.1f} s; results {r['results']}")
    if r.get("plots"):
        print(f"plot: {r['plots'][0]}")
