"""``python -m sim``: run the SITL world (simulated Crazyflie on udp://HOST:PORT)."""

from __future__ import annotations

import argparse
import json
import math
import os
import sys
from pathlib import Path

from flightctl.beacon.signing import load_key_file
from flightctl.cli_types import OneLineParser, number
from flightctl.errors import ConfigError
from flightctl.realtime import other_cpus
from sim.beacon import add_beacon_arguments, autopilot_config, beacon_config, hostport
from sim.crazyflie.firmware import POSITIONING
from sim.crazyflie.real_firmware import FirmwareBindingsMissingError
from sim.crazyflie.tables import DECKS
from sim.impair import Impairments
from sim.mocap import MocapConfig
from sim.path_options import SPEED_HELP, platform_speed
from sim.paths import SCENARIOS
from sim.plant import DEFAULT_FRICTION_MU
from sim.platform import DeckGeometry
from sim.swarm import BOUND_PREFIX, MAX_WORLDS, SwarmLayout, run_swarm
from sim.world import FAULT_KINDS, Fault, World, WorldConfig, install_signal_handlers


def _two_floats(sep: str, form: str):  # type: ignore[no-untyped-def]
    """An argparse type for 'A<sep>B' (two numbers)."""
    def parse(text: str) -> tuple[float, float]:
        try:
            a, b = (float(v) for v in text.split(sep))
        except ValueError as exc:
            raise argparse.ArgumentTypeError(f"expected {form}, got {text!r}") from exc
        return a, b
    return parse


_outage = _two_floats(":", "AT_S:DURATION_S")


def _fault(text: str) -> Fault:
    try:
        return Fault.parse(text)
    except ValueError as exc:
        raise argparse.ArgumentTypeError(str(exc)) from exc
_pair = _two_floats(",", "X,Y")


def _beacon_key(args: argparse.Namespace) -> bytes | None:
    if args.beacon is None or args.beacon_insecure:
        return None
    if not args.beacon_key_file:
        raise ConfigError("--beacon needs --beacon-key-file (or --beacon-insecure to send "
                          "unsigned)")
    return load_key_file(args.beacon_key_file)


def _platform_frame(text: str) -> tuple[float, float, float, float]:
    """X,Y,Z,YAW_DEG -> (x, y, z [m], yaw [rad]), each finite and within 1 km / 360 deg."""
    parts = text.split(",")
    try:
        x, y, z, yaw = (float(v) for v in parts)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected X,Y,Z,YAW_DEG, got {text!r}") from None
    if not all(math.isfinite(v) and abs(v) <= 1000.0 for v in (x, y, z)) or \
            not (math.isfinite(yaw) and abs(yaw) <= 360.0):
        raise argparse.ArgumentTypeError(f"expected |X|, |Y|, |Z| <= 1000 m and |YAW_DEG| <= "
                                         f"360, got {text!r}")
    return x, y, z, math.radians(yaw)


def build_parser() -> argparse.ArgumentParser:
    p = OneLineParser(prog="python -m sim", description=__doc__)
    p.add_argument("--host", default="127.0.0.1")
    p.add_argument("--port", type=int, default=19850, help="UDP port (0: any free port)")
    p.add_argument("--scenario", choices=SCENARIOS, default="ellipse")
    p.add_argument("--path", help="platform path file (CSV or GPX) instead of a scenario")
    p.add_argument("--speed", type=number(0.0, 20.0, lo_open=True), help=SPEED_HELP)
    p.add_argument("--params", help="firmware_params YAML applied at boot")
    p.add_argument("--latency-ms", type=number(0.0, 2000.0), default=0.0)
    p.add_argument("--jitter-ms", type=number(0.0, 1000.0), default=0.0)
    p.add_argument("--loss", type=number(0.0, 1.0, hi_open=True), default=0.0,
                   help="packet loss probability, each way")
    p.add_argument("--outage", type=_outage, action="append", default=[],
                   help="radio outage AT_S:DURATION_S (repeatable)")
    p.add_argument("--state-noise", type=number(0.0, 1.0), default=0.0,
                   help="onboard position estimate noise sigma [m] (velocity: 10x per s)")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--truth-log", help="write ground truth at 1 kHz to this CSV on exit")
    p.add_argument("--report", help="write the exit report (JSON) to this file")
    p.add_argument("--exit-after", type=number(0.0, 1e6, lo_open=True),
                   help="stop after this many seconds")
    p.add_argument("--exit-with-parent", action="store_true",
                   help="stop (writing the report) when the process that started this one "
                        "dies: flightctl passes it, so a killed flight leaves no world behind")
    p.add_argument("--deck-height", type=number(0.0, 5.0), default=0.1,
                   help="deck surface height [m]")
    p.add_argument("--start", type=_pair, default=(-1.1, 0.0),
                   help="vehicle start X,Y relative to the deck start [m]")
    p.add_argument("--platform-start", type=number(0.0, 1e7), default=2.0,
                   help="the deck waits this long [s] before moving")
    p.add_argument("--start-on-deck", action="store_true",
                   help="the vehicle starts resting on the deck's centre (flightctl align)")
    p.add_argument("--friction", type=number(0.0, 100.0), default=DEFAULT_FRICTION_MU,
                   metavar="MU", help="friction coefficient of the feet on the deck and the "
                                      f"floor (default {DEFAULT_FRICTION_MU:g}, a rubber foot)")
    p.add_argument("--platform-frame", type=_platform_frame, default=(0.0, 0.0, 0.0, 0.0),
                   metavar="X,Y,Z,YAW_DEG",
                   help="the platform source's frame in the drone's: its positions are "
                        "reported there, p_drone = R(yaw) p_source + (X, Y, Z) [m, deg]")
    p.add_argument("--battery-soc", type=number(0.0, 1.0), default=1.0,
                   help="initial state of charge")
    p.add_argument("--battery-capacity-mah", type=number(1.0, 1e5), default=250.0,
                   help="battery capacity (small values drain in seconds, for fault tests)")
    p.add_argument("--beacon", type=hostport,
                   help="run the platform's signed MAVLink beacon, sending to HOST:PORT")
    add_beacon_arguments(p, prefix="beacon-")
    p.add_argument("--fault", type=_fault, action="append", default=[],
                   help="inject KIND:AT_S:DURATION_S[:VALUE] (repeatable; kinds: "
                        + ", ".join(FAULT_KINDS) + ")")
    p.add_argument("--fault-control", type=hostport,
                   help="HOST:PORT taking JSON fault datagrams {kind, duration_s, value}, "
                        "applied on arrival")
    p.add_argument("--vehicle", help="vehicle TOML (default: the Crazyflie 2.0 file)")
    p.add_argument("--firmware", choices=("imitation", "real"), default="imitation",
                   help="onboard controller and mixer: our imitation, or the real firmware's "
                        "own code through its cffirmware bindings (tools/firmware_traces.py "
                        "--build makes them; set CFFIRMWARE_PATH)")
    p.add_argument("--thrust-model", choices=("compensated", "raw"), default="compensated",
                   help="the firmware's motor output: battery-compensated thrust linear in "
                        "the command (cf2_defconfig), or the command as raw PWM duty")
    p.add_argument("--plant", default="sitl",
                   choices=("sitl", "crazyflow:so_rpy", "crazyflow:so_rpy_rotor"),
                   help="the vehicle: this project's plant under the imitation's controller, or "
                        "crazyflow's system-identified Crazyflie driven by the firmware's "
                        "setpoint (needs `make crazyflow` or FLIGHTCTL_CRAZYFLOW_PYTHON)")
    p.add_argument("--positioning", choices=POSITIONING, default="deck",
                   help="where the Crazyflie's onboard position comes from: a positioning deck "
                        "(Lighthouse, Loco), or none: only the external positions a ground "
                        "station sends (from --mocap)")
    p.add_argument("--decks", type=_decks, metavar="DECK[,DECK]",
                   help="the decks attached (their deck.* params read 1): "
                        + ", ".join(DECKS) + "; 'none' for a bare Crazyflie (default: "
                        "lighthouse, none with --positioning none)")
    p.add_argument("--mocap", type=int, metavar="BASE_PORT",
                   help="run the room's motion capture: a Qualisys (QTM RT protocol) server "
                        "on HOST, tracking bodies 'cf' (the drone) and 'deck'; it listens on "
                        "BASE_PORT + 1 as QTM does (0: any free port)")
    p.add_argument("--mocap-rate", type=number(1.0, 1000.0), default=100.0,
                   help="mocap frame rate [Hz]")
    p.add_argument("--mocap-noise-mm", type=number(0.0, 100.0), default=0.5,
                   help="mocap position noise sigma per axis [mm]")
    p.add_argument("--mocap-latency-ms", type=number(0.0, 1000.0), default=5.0,
                   help="mocap processing and network delay [ms]")
    p.add_argument("--count", type=int, default=1, metavar="N",
                   help=f"run N worlds at once (1-{MAX_WORLDS}), world i on port PORT+i with "
                        f"seed SEED+i (cflib's UDP scan covers 19850-19859)")
    p.add_argument("--shared-platform", action="store_true",
                   help="with --count: one platform for every world, the drones --spacing "
                        "apart (only world 0 runs the beacon)")
    p.add_argument("--spacing", type=number(0.05, 100.0), default=0.5,
                   help="with --shared-platform: the drones' start spacing along y [m]")
    p.add_argument("--wait-for-go", action="store_true", help=argparse.SUPPRESS)
    p.add_argument("--realtime", type=int, default=0, metavar="PRIO",
                   help="SCHED_FIFO priority 1-99 for the world (needs root or CAP_SYS_NICE)")
    p.add_argument("--avoid-cpu", type=int, metavar="CPU",
                   help="keep the world off this CPU (the flight loop's, with its one_cpu)")
    return p


def _decks(text: str) -> tuple[str, ...]:
    names = tuple(n.strip() for n in text.split(",") if n.strip())
    if names == ("none",):
        return ()
    bad = [n for n in names if n not in DECKS]
    if bad or not names:
        raise argparse.ArgumentTypeError(f"expected decks from {', '.join(DECKS)} (or none), "
                                         f"got {text!r}")
    return names


def _mocap(args: argparse.Namespace) -> MocapConfig | None:
    if args.mocap is None:
        return None
    if not (0 <= args.mocap <= 65533):
        raise ConfigError(f"--mocap: the base port must be within [0, 65533], got {args.mocap}")
    return MocapConfig(host=args.host, base_port=args.mocap, rate_hz=args.mocap_rate,
                       noise_m=args.mocap_noise_mm / 1e3, latency_s=args.mocap_latency_ms / 1e3,
                       seed=args.seed + 5)


def _avoid_cpu(cpu: int) -> str:
    """Move this process off ``cpu`` if another CPU is left; what was done, for the report."""
    left = other_cpus(cpu)
    if not left:
        return f", on CPU {cpu} (no other)"
    try:
        os.sched_setaffinity(0, left)
    except OSError as exc:
        return f", CPU affinity refused ({exc.strerror})"
    return f", CPUs {','.join(map(str, sorted(left)))}"


def _swarm_layout(args: argparse.Namespace) -> SwarmLayout | None:
    """The layout of ``--count N`` worlds (None for one world); ConfigError if it cannot be."""
    if not 1 <= args.count <= MAX_WORLDS:
        raise ConfigError(f"--count: expected 1-{MAX_WORLDS} worlds, got {args.count}")
    if args.count == 1:
        if args.shared_platform:
            raise ConfigError("--shared-platform needs --count of 2 or more")
        return None
    if args.mocap is not None:
        raise ConfigError("--mocap with --count: one motion-capture room for several worlds "
                          "is not simulated (run one world per mocap server)")
    if args.beacon is not None and not args.shared_platform:
        raise ConfigError("--beacon with --count needs --shared-platform (one platform, one "
                          "beacon; separate platforms would all send to the same address)")
    return SwarmLayout(count=args.count, base_port=args.port, seed=args.seed,
                       start_xy_m=args.start, shared_platform=args.shared_platform,
                       spacing_m=args.spacing, report=args.report, truth_log=args.truth_log,
                       fault_control=args.fault_control)


def _output_files(args: argparse.Namespace) -> None:
    """Make the folders of ``--report`` and ``--truth-log`` now, not at exit (a world that ran
    for an hour must not lose its report to a missing folder)."""
    for flag, path in (("--report", args.report), ("--truth-log", args.truth_log)):
        if not path:
            continue
        if Path(path).is_dir():
            raise ConfigError(f"{flag} {path}: is a directory, expected a file name")
        try:
            Path(path).parent.mkdir(parents=True, exist_ok=True)
        except OSError as exc:
            raise ConfigError(f"{flag} {path}: cannot make its folder ({exc.strerror})") from exc


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    try:
        _output_files(args)
        swarm = _swarm_layout(args)
    except ConfigError as exc:
        print(f"sim: error: {exc}", file=sys.stderr)
        return 2
    try:
        cfg = WorldConfig(
            host=args.host, port=args.port, scenario=args.scenario, path_file=args.path,
            speed_mps=platform_speed(args.path, args.speed), params_file=args.params,
            impairments=Impairments(args.latency_ms, args.jitter_ms, args.loss,
                                    tuple(args.outage)),
            state_noise_m=args.state_noise, state_noise_mps=10 * args.state_noise,
            seed=args.seed, truth_log=args.truth_log, report_file=args.report,
            exit_after_s=args.exit_after,
            parent_pid=os.getppid() if args.exit_with_parent else None,
            deck=DeckGeometry(height_m=args.deck_height),
            start_xy_m=args.start, platform_start_s=args.platform_start,
            start_on_deck=args.start_on_deck, platform_frame=args.platform_frame,
            friction_mu=args.friction,
            battery_soc=args.battery_soc, battery_capacity_mah=args.battery_capacity_mah,
            beacon_target=args.beacon, beacon=beacon_config(args, "beacon-", args.seed + 4),
            beacon_key=_beacon_key(args), vehicle_file=args.vehicle,
            beacon_autopilot=autopilot_config(args, "beacon-", args.seed + 4),
            faults=tuple(args.fault), fault_control=args.fault_control,
            firmware=args.firmware, thrust_model=args.thrust_model, plant=args.plant,
            positioning=args.positioning, mocap=_mocap(args), decks=args.decks)
        world = World(cfg)
        if swarm is not None:   # every option checked once, before any world starts
            return run_swarm(sys.argv[1:] if argv is None else argv, swarm)
        port = world.bind()
    except (ConfigError, ValueError, OSError, FirmwareBindingsMissingError) as exc:
        print(f"sim: error: {exc}", file=sys.stderr)
        return 2
    if args.wait_for_go:   # a swarm's world: start the clock with the others
        print(f"{BOUND_PREFIX}udp://{cfg.host}:{port}", flush=True)
        if not sys.stdin.readline():
            return 0
    install_signal_handlers(world)
    if args.realtime:
        try:
            os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(args.realtime))
            world.scheduling = f"SCHED_FIFO {args.realtime}"
        except (PermissionError, OSError) as exc:
            world.scheduling = f"normal (SCHED_FIFO refused: {exc})"
            print(f"sim: warning: real-time scheduling refused ({exc}); running normally",
                  file=sys.stderr)
    if args.avoid_cpu is not None:
        world.scheduling += _avoid_cpu(args.avoid_cpu)
    if world.mocap is not None:
        print(f"mocap ready on {world.mocap.server.uri} (bodies cf, deck; "
              f"{world.mocap.server.cfg.rate_hz:g} Hz)", flush=True)
    print(f"SITL ready on udp://{cfg.host}:{port}", flush=True)
    report = world.run()
    summary = {k: report[k] for k in ("sim_time_s", "lateness_ms", "cpu_percent", "malformed",
                                      "supervisor_state", "touchdowns")}
    print(json.dumps({"sitl_exit": summary}), flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
