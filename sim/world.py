"""The SITL world: the simulated Crazyflie on a UDP socket, the plant in real time at 1 kHz,
the moving deck, link impairments, ground truth and touchdown records.

One thread, one loop: receive datagrams, deliver those whose (impaired) time has come to the
firmware, run every physics millisecond that is due, send due replies, then sleep in select()
until the next event. Each physics step's lateness (wall time at execution minus its scheduled
time) is recorded; a stall longer than ``MAX_CATCH_UP_S`` is skipped rather than replayed.
"""

from __future__ import annotations

import contextlib
import heapq
import json
import math
import os
import select
import signal
import socket
import time
from dataclasses import asdict, dataclass, field, replace
from pathlib import Path
from typing import Any

import numpy as np

from flightctl.errors import ConfigError
from flightctl.realtime import CollectorPauses
from flightctl.vehicle import Vehicle, load_vehicle
from sim.autopilot import AutopilotConfig, SimAutopilot
from sim.beacon import ROGUE_MODES, BeaconConfig, RogueBeacon, SimBeacon
from sim.crazyflie import supervisor as sup
from sim.crazyflie.firmware import Sensors, SimulatedCrazyflie
from sim.crazyflie.nrf import ACK, NrfPower, Power, is_nrf_command
from sim.crazyflie.thrust import ThrustModel
from sim.impair import ImpairedDirection, Impairments, is_streaming
from sim.independent.crazyflow_plant import CrazyflowPlant, model_of
from sim.mocap import MocapConfig
from sim.paramfile import read_stored_params
from sim.paths import make_path
from sim.plant import DEFAULT_FRICTION_MU, QuadrotorPlant
from sim.platform import DeckGeometry, MovingPlatform
from sim.touchdown import TouchdownTracker
from sim.world_mocap import WorldMocap

DT_S = 0.001
PARENT_CHECK_S = 0.5   # how often the world looks for its parent (WorldConfig.parent_pid)
MAX_CATCH_UP_S = 0.2
RECEIVE_BUFFER_BYTES = 4 * 1024 * 1024
TRUTH_COLUMNS = ("t", "x", "y", "z", "vx", "vy", "vz", "qw", "qx", "qy", "qz", "p", "q", "r",
                 "m1", "m2", "m3", "m4", "deck_x", "deck_y", "deck_z", "deck_heading",
                 "supervisor_state")


FAULT_KINDS = ("outage", "loss", "latency", "link_error", "telemetry_nan", "telemetry_inf",
               "telemetry_frozen", "battery_sag", "tumble", "crash", "beacon_outage",
               "beacon_glitch", "beacon_rogue", "mocap_outage")
"""Injectable faults (``--fault KIND:AT:DURATION[:VALUE]`` or a JSON datagram to
``--fault-control``, applied on arrival):

- ``outage``: the radio drops everything both ways for DURATION;
- ``loss``: streaming packets lost with probability VALUE each way for DURATION;
- ``latency``: VALUE ms more latency each way for DURATION (a spike);
- ``link_error``: the world's UDP port closes for DURATION (default 50 ms): cflib's socket gets
  ICMP port unreachable and its driver raises a link error, as a radio dongle error would;
- ``telemetry_nan`` / ``telemetry_inf`` / ``telemetry_frozen``: the estimator's log variables
  (``stateEstimate*``, ``kalman.*``) read NaN, inf or their value at the onset for DURATION;
  the log service packs them as the firmware does (integers: NaN -> 0, inf saturated; floats
  pass through);
- ``battery_sag``: the cell's internal resistance rises so that the loaded voltage is VALUE V
  at hover current (a damaged cell) for DURATION (0: for good);
- ``tumble``: the supervisor's tumble detector reports tumbled for DURATION (default 1 s);
- ``crash``: the supervisor enters Crashed;
- ``beacon_outage``: the platform beacon sends nothing for DURATION;
- ``beacon_glitch``: the next fix is displaced VALUE m east;
- ``beacon_rogue``: a hostile stream (mode VALUE, :data:`sim.beacon.ROGUE_MODES`) beside the
  genuine one for DURATION;
- ``mocap_outage``: the motion-capture server (``--mocap``) sends no frames for DURATION (its
  PC or network stalled).
"""


@dataclass(frozen=True)
class Fault:
    """One fault; ``at_s`` world time (None: now), ``value`` a number or a rogue mode."""

    kind: str
    at_s: float | None = None
    duration_s: float = 0.0
    value: float | str = 0.0

    def __post_init__(self) -> None:
        if self.kind not in FAULT_KINDS:
            raise ValueError(f"unknown fault {self.kind!r}: one of {', '.join(FAULT_KINDS)}")
        if self.duration_s < 0 or (self.at_s is not None and self.at_s < 0):
            raise ValueError(f"fault {self.kind}: time and duration must be >= 0")
        if self.kind == "beacon_rogue" and self.value not in ROGUE_MODES:
            raise ValueError(f"beacon_rogue needs a mode, one of {', '.join(ROGUE_MODES)}")
        if self.kind != "beacon_rogue" and not isinstance(self.value, int | float):
            raise ValueError(f"fault {self.kind}: VALUE must be a number, got {self.value!r}")

    @staticmethod
    def parse(text: str) -> Fault:
        """``KIND:AT:DURATION[:VALUE]`` (the ``--fault`` option)."""
        parts = text.split(":")
        if len(parts) not in (3, 4):
            raise ValueError(f"expected KIND:AT_S:DURATION_S[:VALUE], got {text!r}")
        value: float | str = 0.0
        if len(parts) == 4:
            try:
                value = float(parts[3])
            except ValueError:
                value = parts[3]
        try:
            at, dur = float(parts[1]), float(parts[2])
        except ValueError:
            raise ValueError(f"expected KIND:AT_S:DURATION_S[:VALUE], got {text!r}") from None
        return Fault(parts[0], at, dur, value)

    @staticmethod
    def from_json(data: bytes) -> Fault:
        """A control datagram: ``{"kind", "duration_s"?, "value"?}`` (applied now)."""
        d = json.loads(data)
        if not isinstance(d, dict):
            raise ValueError("a fault datagram is a JSON object")
        return Fault(str(d["kind"]), None, float(d.get("duration_s", 0.0)),
                     d.get("value", 0.0))


@dataclass(frozen=True)
class WorldConfig:
    host: str = "127.0.0.1"
    port: int = 19850
    scenario: str = "ellipse"
    path_file: str | None = None
    speed_mps: float = 1.0
    params_file: str | None = None
    impairments: Impairments = field(default_factory=Impairments)
    state_noise_m: float = 0.0
    state_noise_mps: float = 0.0
    seed: int = 0
    truth_log: str | None = None
    report_file: str | None = None
    exit_after_s: float | None = None
    # Exit (writing the report) once this process is no longer the world's parent: the
    # flightctl that started it died without stopping it (kill -9, a crash). None: never.
    parent_pid: int | None = None
    deck: DeckGeometry = field(default_factory=DeckGeometry)
    start_xy_m: tuple[float, float] = (-1.1, 0.0)    # vehicle start, relative to deck start
    start_on_deck: bool = False      # the vehicle starts resting on the deck's centre
    friction_mu: float = DEFAULT_FRICTION_MU   # feet on the deck and the floor (inf: no slip)
    # Where the platform source's frame lies in the world (the drone's frame): p_world =
    # R(yaw) p_source + (x, y, z). The beacon reports p_source = R(-yaw) (p_world - t), so a
    # ground station that assumes one frame misses the deck (flightctl align finds it).
    platform_frame: tuple[float, float, float, float] = (0.0, 0.0, 0.0, 0.0)  # m, m, m, rad
    platform_start_s: float = 2.0
    battery_soc: float = 1.0
    battery_capacity_mah: float = 250.0
    beacon_target: tuple[str, int] | None = None     # where the platform beacon sends
    beacon: BeaconConfig = field(default_factory=BeaconConfig)
    beacon_key: bytes | None = None                  # None: unsigned (--beacon-insecure)
    # The platform source as a rover autopilot (sim/autopilot.py) instead of a GPS beacon.
    beacon_autopilot: AutopilotConfig | None = None
    vehicle_file: str | None = None
    faults: tuple[Fault, ...] = ()                   # scheduled faults (world time)
    fault_control: tuple[str, int] | None = None     # UDP address taking JSON faults
    firmware: str = "imitation"      # "real": the firmware's own controller and mixer
    thrust_model: str = "compensated"                # or "raw" (no battery compensation)
    sensor_noise: bool = True        # IMU and attitude-estimate noise (off: exact truth)
    # The real vehicle against its file: mass x mass_scale (a deck the file does not know),
    # every rotor's thrust x thrust_scale (props, motors, a thrust map that is off).
    mass_scale: float = 1.0
    thrust_scale: float = 1.0
    # "sitl": this project's plant under the firmware imitation's controller; or
    # "crazyflow:so_rpy" / "crazyflow:so_rpy_rotor": crazyflow's identified Crazyflie, driven
    # by the firmware's setpoint (sim.independent.crazyflow_plant).
    plant: str = "sitl"
    # "deck": a positioning deck (Lighthouse, Loco) gives the onboard position; "none": only
    # the external positions the ground station sends (from ``mocap``).
    positioning: str = "deck"
    mocap: MocapConfig | None = None                 # the room's QTM server, if any
    decks: tuple[str, ...] | None = None             # None: lighthouse, none without positioning


@dataclass
class WorldStats:
    steps: int = 0
    slips: int = 0
    lateness_s: list[np.ndarray] = field(default_factory=list)
    cpu_s: float = 0.0
    wall_s: float = 0.0
    uplink_datagrams: int = 0
    dropped_stm_off: int = 0


class World:
    collector: CollectorPauses | None = None
    scheduling = "normal"
    """How the world process runs: "normal" or "SCHED_FIFO <prio>" (``--realtime``), or why
    the real-time policy was refused."""

    def __init__(self, cfg: WorldConfig, vehicle: Vehicle | None = None) -> None:
        self.cfg = cfg
        self.vehicle = vehicle or load_vehicle(cfg.vehicle_file)
        self.rng = np.random.default_rng(cfg.seed)
        path = make_path(cfg.scenario if cfg.path_file is None else None, cfg.path_file,
                         cfg.speed_mps)
        self.platform = MovingPlatform(path, cfg.deck, cfg.platform_start_s)
        self.deck_pose = self.platform.pose(0.0)
        floor = float(path.sample(0.0).pos[2])
        if not (0.3 <= cfg.mass_scale <= 3.0 and 0.3 <= cfg.thrust_scale <= 3.0):
            raise ValueError(f"mass and thrust scales must be within [0.3, 3], got "
                             f"{cfg.mass_scale} and {cfg.thrust_scale}")
        body = replace(self.vehicle, mass_kg=self.vehicle.mass_kg * cfg.mass_scale)
        self.independent = model_of(cfg.plant)
        self.plant: QuadrotorPlant
        if self.independent is not None:
            if cfg.mass_scale != 1.0 or cfg.thrust_scale != 1.0 or cfg.firmware != "imitation":
                raise ValueError("the crazyflow plant brings its own mass, thrust and attitude "
                                 "loop: no mass or thrust scale, no --firmware real")
            self.plant = CrazyflowPlant(self.independent, body, DT_S, floor_z_m=floor,
                                        friction_mu=cfg.friction_mu)
            body = self.plant.vehicle
        else:
            self.plant = QuadrotorPlant(body, DT_S, floor_z_m=floor,
                                        friction_mu=cfg.friction_mu)
        x0, y0, deck_z = self.deck_pose.pos
        self.plant.state.pos = np.array([x0, y0, deck_z]) if cfg.start_on_deck else \
            np.array([x0 + cfg.start_xy_m[0], y0 + cfg.start_xy_m[1], floor])
        self.plant.support = self._deck_support
        self._hover_n = body.mass_kg * body.gravity_mps2
        self.fw = self._make_firmware(np.random.default_rng(cfg.seed + 1))
        self.nrf = NrfPower()
        if cfg.params_file:
            for name, value in read_stored_params(cfg.params_file).items():
                if name not in self.fw.params.by_name:
                    raise ValueError(f"{cfg.params_file}: unknown parameter {name}")
                self.fw.params.store_at_boot(name, value)
            self.fw.controller.reload()
        self.uplink = ImpairedDirection(cfg.impairments, np.random.default_rng(cfg.seed + 2))
        self.downlink = ImpairedDirection(cfg.impairments, np.random.default_rng(cfg.seed + 3))
        self.tracker = TouchdownTracker(self.platform)
        self._prev_vel = self.plant.state.vel.copy()
        self.stats = WorldStats()
        self._truth: list[np.ndarray] = []
        self._truth_chunk = np.zeros((1000, len(TRUTH_COLUMNS)))
        self._truth_n = 0
        self._stop = False
        self.exit_reason = "stopped"
        self.sock: socket.socket | None = None
        self.client: tuple[str, int] | None = None
        self.beacon: SimBeacon | None = None
        self.autopilot: SimAutopilot | None = None
        if cfg.beacon_autopilot is not None and any(
                f.kind.startswith("beacon_") for f in cfg.faults):
            raise ConfigError("the beacon faults act on the GPS beacon, not on --beacon-autopilot")
        if cfg.beacon_target and cfg.beacon_autopilot is not None:
            self.autopilot = SimAutopilot(cfg.beacon_autopilot, self._source_motion,
                                          cfg.beacon_key, target=cfg.beacon_target)
        elif cfg.beacon_target:
            self.beacon = SimBeacon(cfg.beacon, self._source_motion, cfg.beacon_target,
                                    cfg.beacon_key)
        self.mocap: WorldMocap | None = None
        if cfg.mocap is not None:
            self.mocap = WorldMocap(
                cfg.mocap, lambda: (self.plant.state.pos.copy(), self.plant.state.quat.copy()),
                lambda: WorldMocap.deck_pose(self.deck_pose.pos, self.deck_pose.heading_rad))
            mocap = self.mocap
            self.fw.on_extpos = lambda pos, now_ms: mocap.on_extpos(pos, now_ms * DT_S)
        self._init_faults()

    # ---- fault injection ---------------------------------------------------------------
    def _init_faults(self) -> None:
        """Hooks for :data:`FAULT_KINDS`: the estimator's log variables read through a
        corruption filter, the tumble detector can be overridden."""
        self._pending = sorted(self.cfg.faults, key=lambda f: f.at_s or 0.0)
        self._active: list[tuple[float, Fault]] = []      # (end_s, fault)
        self.fault_log: list[dict[str, Any]] = []
        self.rogues: list[RogueBeacon] = []
        self._telemetry_fault: str | None = None
        self._force_tumble = False
        self._sock_reopen_s: float | None = None
        self._base_r = self.fw.battery.r
        self.supervisor_history: list[tuple[float, str]] = []
        self._last_sup: sup.State | None = None
        self._hook_firmware()

    def _make_firmware(self, rng: np.random.Generator) -> SimulatedCrazyflie:
        cfg = self.cfg
        return SimulatedCrazyflie(rng, cfg.state_noise_m, cfg.state_noise_mps, cfg.battery_soc,
                                  self._hover_n, cfg.battery_capacity_mah,
                                  ThrustModel(cfg.thrust_model), cfg.firmware,
                                  cfg.sensor_noise, cfg.thrust_scale, cfg.positioning,
                                  cfg.decks)

    def _reboot_firmware(self, now_s: float) -> None:
        """The STM restarts (nRF SYSON or RESET to firmware): a fresh firmware that keeps
        what a real reboot keeps (:meth:`SimulatedCrazyflie.survive_reboot`)."""
        old = self.fw
        self.fw = self._make_firmware(np.random.default_rng(self.cfg.seed + 1 + 7919 * old.boots))
        self.fw.survive_reboot(old)
        self._hook_firmware()
        self.nrf.events.append((round(now_s, 3), "boot"))

    def _nrf_command(self, sock: socket.socket, data: bytes, addr: tuple[str, int],
                     now_s: float) -> None:
        """A power command for the nRF: answered at once to its sender (cflib's PowerSwitch
        uses a socket of its own), never passed to the firmware or the link impairments."""
        answer, action = self.nrf.handle(data, self.fw.battery.voltage, now_s)
        if answer is not None:
            with contextlib.suppress(OSError):
                sock.sendto(answer, addr)
        if action == "halt":
            self.fw.halted = True
        elif action == "reboot":
            self._reboot_firmware(now_s)

    def _while_stm_off(self, sock: socket.socket, data: bytes, addr: tuple[str, int]) -> None:
        """With the STM32 off the nRF still acknowledges null packets (a scan finds the
        Crazyflie); everything else goes unanswered. Nothing answers after ALLOFF."""
        self.stats.dropped_stm_off += 1
        if self.nrf.state != Power.ALL_OFF and data[:1] and data[0] & 0xF3 == 0xF3:
            with contextlib.suppress(OSError):
                sock.sendto(ACK, addr)

    def _hook_firmware(self) -> None:
        """The fault hooks on the firmware (telemetry corruption, forced tumble)."""
        log = self.fw.log
        for i, var in enumerate(log.variables):
            if var.group in ("stateEstimate", "stateEstimateZ", "kalman"):
                log.variables[i] = replace(var, read=self._corrupted(var.read))
        tumble_update = self.fw.tumble.update

        def update(now_ms: int, acc_g: tuple[float, float, float]) -> bool:
            return True if self._force_tumble else tumble_update(now_ms, acc_g)

        self.fw.tumble.update = update  # type: ignore[method-assign]

    def _corrupted(self, read: Any) -> Any:
        frozen: list[float | None] = [None]

        def corrupted() -> float:
            kind = self._telemetry_fault
            if kind is None:
                frozen[0] = None
                return float(read())
            if kind == "telemetry_nan":
                return math.nan
            if kind == "telemetry_inf":
                return math.inf
            held = frozen[0]
            if held is None:
                held = frozen[0] = float(read())
            return held
        return corrupted

    def inject(self, fault: Fault, now: float) -> None:
        """Start ``fault`` at world time ``now``."""
        k, dur, end = fault.kind, fault.duration_s, now + fault.duration_s
        if k == "outage":
            for d in (self.uplink, self.downlink):
                d.imp = replace(d.imp, outages=(*d.imp.outages, (now, dur)))
        elif k in ("loss", "latency"):
            for d in (self.uplink, self.downlink):
                d.imp = replace(d.imp, loss=float(fault.value)) if k == "loss" else \
                    replace(d.imp, latency_ms=self.cfg.impairments.latency_ms
                            + float(fault.value))
        elif k == "link_error":
            end = now + (dur or 0.05)
            self._sock_reopen_s = end
        elif k.startswith("telemetry_"):
            self._telemetry_fault = k
        elif k == "battery_sag":
            b = self.fw.battery
            r = (b.ocv() - float(fault.value)) / (b.idle_a + b.hover_a)
            b.r = max(self._base_r, r)
        elif k == "tumble":
            end = now + (dur or 1.0)
            self._force_tumble = True
        elif k == "crash":
            self.fw.supervisor.state = sup.State.CRASHED
            self.fw.supervisor.crashed = True
        elif k == "beacon_outage" and self.beacon is not None:
            self.beacon.outages.append((now, dur))
        elif k == "beacon_glitch" and self.beacon is not None:
            self.beacon.glitch_now(now, float(fault.value))
        elif k == "mocap_outage" and self.mocap is not None:
            self.mocap.server.outages.append((now, dur))
        elif k == "beacon_rogue" and self.beacon is not None:
            self.rogues.append(RogueBeacon(str(fault.value), self.beacon, self.platform.motion,
                                           self.cfg.beacon_key, now, end))
        self._active.append((end, fault))
        self.fault_log.append({"kind": k, "start_s": now, "end_s": end, "value": fault.value})

    def _end_fault(self, fault: Fault) -> None:
        k = fault.kind
        if k in ("loss", "latency"):
            for d in (self.uplink, self.downlink):
                d.imp = replace(d.imp, loss=self.cfg.impairments.loss,
                                latency_ms=self.cfg.impairments.latency_ms)
        elif k.startswith("telemetry_"):
            self._telemetry_fault = None
        elif k == "battery_sag" and fault.duration_s > 0:
            self.fw.battery.r = self._base_r
        elif k == "tumble":
            self._force_tumble = False

    def _service_faults(self, now: float) -> None:
        while self._pending and (self._pending[0].at_s or 0.0) <= now:
            self.inject(self._pending.pop(0), now)
        if self._active:
            still = []
            for end, f in self._active:
                if now >= end and (f.duration_s > 0 or f.kind in ("link_error", "tumble")):
                    self._end_fault(f)
                else:
                    still.append((end, f))
            self._active = still

    # ---- physics ----------------------------------------------------------------------
    def _source_motion(self, t_s: float) -> tuple[np.ndarray, np.ndarray]:
        """The deck as the platform source sees it, in its own frame (``platform_frame``)."""
        pos, vel = self.platform.motion(t_s)
        tx, ty, tz, yaw = self.cfg.platform_frame
        if (tx, ty, tz, yaw) == (0.0, 0.0, 0.0, 0.0):
            return pos, vel
        c, s = math.cos(yaw), math.sin(yaw)
        back = np.array([[c, s, 0.0], [-s, c, 0.0], [0.0, 0.0, 1.0]])   # R(-yaw)
        return back @ (pos - np.array([tx, ty, tz])), back @ vel

    def _deck_support(self, x: float, y: float) -> tuple[float, float, float, str] | None:
        pose = self.deck_pose
        if self.platform.inside(pose, x, y):
            vx, vy = pose.surface_velocity(x, y)
            return pose.pos[2], vx, vy, "deck"
        return None

    def step(self, k: int) -> list[bytes]:
        """One millisecond: firmware tick on the current truth, then the plant."""
        t = k * DT_S
        self.deck_pose = self.platform.pose(t)
        s = self.plant.state
        acc_world = (s.vel - self._prev_vel) / DT_S
        self._prev_vel = s.vel.copy()
        w, x, y, z = s.quat.tolist()
        # Specific force in the body frame: R^T (a + g e3) / g, written out (scalar arithmetic
        # at 1 kHz: a 3 x 3 numpy product costs more than it saves at this size).
        g = self.vehicle.gravity_mps2
        fx, fy, fz = float(acc_world[0]), float(acc_world[1]), float(acc_world[2]) + g
        fb = ((1 - 2 * (y * y + z * z)) * fx + 2 * (x * y + w * z) * fy
              + 2 * (x * z - w * y) * fz) / g, \
             (2 * (x * y - w * z) * fx + (1 - 2 * (x * x + z * z)) * fy
              + 2 * (y * z + w * x) * fz) / g, \
             (2 * (x * z + w * y) * fx + 2 * (y * z - w * x) * fy
              + (1 - 2 * (x * x + y * y)) * fz) / g
        out = self.fw.tick(k, Sensors(s.pos, s.vel, s.quat, s.rates, acc_world, fb))
        if isinstance(self.plant, CrazyflowPlant):
            self.plant.advance_demand(self.fw.controller.demand(self.fw.motors_on))
        else:
            self.plant.advance_thrust(list(self.fw.rotor_thrusts_n()), DT_S)
        self.tracker.update(t + DT_S, self.plant, self.deck_pose)
        self._record_truth(t + DT_S)
        if self.fw.status.state != self._last_sup:
            self._last_sup = self.fw.status.state
            self.supervisor_history.append((round(t, 3), self._last_sup.name))
        return out

    def _record_truth(self, t: float) -> None:
        if self.cfg.truth_log is None:
            return
        s, d = self.plant.state, self.deck_pose
        self._truth_chunk[self._truth_n] = (
            t, *s.pos, *s.vel, *s.quat, *s.rates, *self.fw.motors, *d.pos, d.heading_rad,
            int(self.fw.status.state))
        self._truth_n += 1
        if self._truth_n == len(self._truth_chunk):
            self._truth.append(self._truth_chunk)
            self._truth_chunk = np.zeros_like(self._truth_chunk)
            self._truth_n = 0

    # ---- real time --------------------------------------------------------------------
    def bind(self) -> int:
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        # cflib sends bursts (a param or log TOC fetch, its bandwidth test): the default
        # ~200 kB buffer held about 256 datagrams and dropped the rest in silence.
        with contextlib.suppress(OSError):
            self.sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, RECEIVE_BUFFER_BYTES)
        self.sock.bind((self.cfg.host, self.cfg.port))
        self.sock.setblocking(False)
        self._port = int(self.sock.getsockname()[1])
        return self._port

    def request_stop(self, *_: Any) -> None:
        self._stop = True

    def run(self) -> dict[str, Any]:
        """Run until SIGINT/SIGTERM, ``request_stop`` or ``exit_after_s``; return the report."""
        if self.sock is None:
            self.bind()
        sock = self.sock
        assert sock is not None
        beacon_sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM) \
            if self.beacon is not None or self.autopilot is not None else None
        if self.autopilot is not None and beacon_sock is not None:
            beacon_sock.bind(("127.0.0.1", 0))   # the bridge answers here
            beacon_sock.setblocking(False)
        beacon_wake = 0.0
        ctrl = None
        if self.cfg.fault_control is not None:
            ctrl = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
            ctrl.bind(self.cfg.fault_control)
            ctrl.setblocking(False)
        inbound: list[tuple[float, int, bytes]] = []
        outbound: list[tuple[float, int, bytes]] = []
        seq = 0
        k = 0
        lateness = np.zeros(1000)
        n_late = 0
        # Startup objects (numpy, pymavlink, ...) frozen out of the collector: a full
        # collection over them stalled the 1 kHz physics for tens of ms on a slow machine.
        self.collector = CollectorPauses().__enter__()
        cpu0, epoch = time.process_time(), time.perf_counter()
        self.epoch = epoch
        limit = self.cfg.exit_after_s
        parent_check_s = 0.0
        while not self._stop:
            now = time.perf_counter() - epoch
            if limit is not None and now >= limit:
                self.exit_reason = "exit_after"
                break
            if self.cfg.parent_pid is not None and now >= parent_check_s:
                parent_check_s = now + PARENT_CHECK_S
                if os.getppid() != self.cfg.parent_pid:
                    self.exit_reason = "parent_gone"
                    break
            if ctrl is not None:
                self._read_control(ctrl, now)
            self._service_faults(now)
            if self._sock_reopen_s is not None:
                sock = self._link_error(sock, now)
            while sock.fileno() >= 0:
                try:
                    data, addr = sock.recvfrom(256)
                except (BlockingIOError, InterruptedError):
                    break
                except OSError:
                    continue
                if is_nrf_command(data):
                    self._nrf_command(sock, data, addr, now)
                    continue
                if not self.nrf.stm_running:
                    self._while_stm_off(sock, data, addr)
                    continue
                self.client = addr
                self.stats.uplink_datagrams += 1
                when = self.uplink.schedule(now, is_streaming(data))
                if when is not None:
                    heapq.heappush(inbound, (when, seq, data))
                    seq += 1
            while inbound and inbound[0][0] <= now:
                _, _, data = heapq.heappop(inbound)
                for reply in self.fw.receive(data, k):
                    seq = self._queue_down(outbound, now, reply, seq)
            if now - k * DT_S > MAX_CATCH_UP_S:
                skipped = int((now - k * DT_S) / DT_S)
                epoch += skipped * DT_S
                now -= skipped * DT_S
                self.stats.slips += 1
            while k * DT_S <= now:
                lateness[n_late] = now - k * DT_S
                n_late += 1
                if n_late == len(lateness):
                    self.stats.lateness_s.append(lateness)
                    lateness, n_late = np.zeros(1000), 0
                for pkt in self.step(k):
                    seq = self._queue_down(outbound, now, pkt, seq)
                k += 1
                now = time.perf_counter() - epoch
            while outbound and outbound[0][0] <= now:
                _, _, data = heapq.heappop(outbound)
                if self.client is not None and sock.fileno() >= 0:
                    with contextlib.suppress(OSError):
                        sock.sendto(data, self.client)
            if self.beacon is not None and beacon_sock is not None and now >= beacon_wake:
                beacon_wake = self.beacon.service(now, beacon_sock)
            if self.autopilot is not None and beacon_sock is not None:
                self.autopilot.receive(beacon_sock, now)
                if now >= beacon_wake:
                    beacon_wake = self.autopilot.service(now, beacon_sock)
            if beacon_sock is not None:
                for rogue in self.rogues:
                    beacon_wake = min(beacon_wake, rogue.service(now, beacon_sock))
            wake = k * DT_S if beacon_sock is None else min(k * DT_S, beacon_wake)
            if self.mocap is not None:
                wake = min(wake, self.mocap.server.service(now))
            if self._sock_reopen_s is not None:
                wake = min(wake, self._sock_reopen_s)
            if inbound:
                wake = min(wake, inbound[0][0])
            if outbound:
                wake = min(wake, outbound[0][0])
            timeout = wake - (time.perf_counter() - epoch)
            if timeout > 0:
                listened = (sock, ctrl, beacon_sock if self.autopilot is not None else None,
                            *(self.mocap.server.sockets() if self.mocap is not None else ()))
                waiting = [x for x in listened if x is not None and x.fileno() >= 0]
                with contextlib.suppress(InterruptedError):
                    select.select(waiting, [], [], timeout)
        self.collector.__exit__()
        self.stats.steps = k
        self.stats.lateness_s.append(lateness[:n_late])
        self.stats.cpu_s = time.process_time() - cpu0
        self.stats.wall_s = time.perf_counter() - epoch
        if beacon_sock is not None:
            beacon_sock.close()
        if ctrl is not None:
            ctrl.close()
        if self.mocap is not None:
            self.mocap.server.close()
        sock.close()
        report = self.report()
        self._write_outputs(report)
        return report

    def _read_control(self, ctrl: socket.socket, now: float) -> None:
        """Apply every fault datagram waiting on the control socket (bad ones are counted)."""
        while True:
            try:
                data, _ = ctrl.recvfrom(4096)
            except (BlockingIOError, InterruptedError):
                return
            except OSError:
                return
            try:
                self.inject(Fault.from_json(data), now)
            except (ValueError, KeyError, TypeError):
                self.fw.counters.malformed["fault_control"] += 1

    def _link_error(self, sock: socket.socket, now: float) -> socket.socket:
        """``link_error``: keep the port closed until the reopen time, then bind it again."""
        assert self._sock_reopen_s is not None
        if sock.fileno() >= 0 and now < self._sock_reopen_s:
            sock.close()
            return sock
        if now < self._sock_reopen_s:
            return sock
        self._sock_reopen_s = None
        fresh = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        fresh.bind((self.cfg.host, self._port))
        fresh.setblocking(False)
        self.sock = fresh
        return fresh

    def _queue_down(self, outbound: list[tuple[float, int, bytes]], now: float, data: bytes,
                    seq: int) -> int:
        when = self.downlink.schedule(now, is_streaming(data))
        if when is not None:
            heapq.heappush(outbound, (when, seq, data))
        return seq + 1

    # ---- outputs ----------------------------------------------------------------------
    def report(self) -> dict[str, Any]:
        late = np.concatenate(self.stats.lateness_s) if self.stats.lateness_s else np.zeros(0)
        lat_ms = {"p50": float(np.percentile(late, 50) * 1e3) if late.size else 0.0,
                  "p99": float(np.percentile(late, 99) * 1e3) if late.size else 0.0,
                  "max": float(late.max() * 1e3) if late.size else 0.0}
        fw = self.fw
        return {
            "steps": self.stats.steps,
            "exit_reason": self.exit_reason,
            "sim_time_s": self.stats.steps * DT_S,
            "epoch_monotonic_s": getattr(self, "epoch", None),
            "lateness_ms": lat_ms,
            "slips": self.stats.slips,
            "cpu_percent": 100.0 * self.stats.cpu_s / max(self.stats.wall_s, 1e-9),
            "scheduling": self.scheduling,
            "gc": self.collector.summary() if self.collector is not None else None,
            "malformed": dict(fw.counters.malformed),
            "handled": dict(fw.counters.handled),
            "uplink": {"received": self.stats.uplink_datagrams, "lost": self.uplink.dropped,
                       "retransmitted": self.uplink.retransmitted,
                       "outage": self.uplink.blacked_out},
            "downlink": {"lost": self.downlink.dropped,
                         "retransmitted": self.downlink.retransmitted,
                         "outage": self.downlink.blacked_out},
            "supervisor_state": fw.status.state.name,
            "estop": fw.estop_reason or None,
            "log_resets_by_silence": fw.log.dropped_resets,
            "toc_item_requests": {"log": fw.log.toc_item_requests,
                                  "param": fw.params.toc_item_requests},
            "log_variables": len(fw.log.variables),
            "params": len(fw.params.params),
            "refused_param_writes": fw.params.refused_writes,
            "touchdowns": [asdict(t) for t in self.tracker.touchdowns],
            "final_position_m": [float(v) for v in self.plant.state.pos],
            "beacon": self.beacon.stats() if self.beacon is not None else
            self.autopilot.stats() if self.autopilot is not None else None,
            "faults": self.fault_log,
            "rogue_beacons": [r.stats() for r in self.rogues],
            "supervisor_history": self.supervisor_history,
            "last_setpoint_s": fw.setpoint_ms * DT_S if fw.setpoint_ms is not None else None,
            "positioning": {"source": self.cfg.positioning,
                            "extpos_received": fw.extpos_received,
                            "extpos_fused": fw.extpos.updates},
            "mocap": self.mocap.report() if self.mocap is not None else None,
            "power": {"state": self.nrf.state.value, "boots": fw.boots,
                      "events": self.nrf.events,
                      "dropped_while_stm_off": self.stats.dropped_stm_off},
            "console_dropped": fw.console.dropped,
            "high_level": {"commands": dict(fw.hl.commands),
                           "unsupported": dict(fw.hl.unsupported)},
            "memory": {"reads": dict(fw.memory.counters.reads),
                       "writes": dict(fw.memory.counters.writes),
                       "refused": dict(fw.memory.counters.refused),
                       "tester_write_errors": fw.memory.tester.write_errors,
                       "config_block": fw.memory.config()},
        }

    def _write_outputs(self, report: dict[str, Any]) -> None:
        if self.cfg.report_file:
            Path(self.cfg.report_file).write_text(json.dumps(report, indent=2))
        if self.cfg.truth_log:
            chunks = [*self._truth, self._truth_chunk[:self._truth_n]]
            rows = np.concatenate(chunks) if chunks else np.zeros((0, len(TRUTH_COLUMNS)))
            np.savetxt(self.cfg.truth_log, rows, delimiter=",", header=",".join(TRUTH_COLUMNS),
                       comments="", fmt="%.6g")


def install_signal_handlers(world: World) -> None:
    signal.signal(signal.SIGINT, world.request_stop)
    signal.signal(signal.SIGTERM, world.request_stop)
