"""Lock-step landing: the flight loop (mission, safety, MPC) against the plant and the moving
deck with no sockets and no clock. Motor-level commands; the deck is a support surface.

Each tick (Ts): the loop ticks at t = k Ts on noisy measurements, then the plant integrates
Ts in 1 ms steps while the deck moves under it. Platform fixes arrive at ``fix_hz``.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass, field
from typing import Any

import numpy as np

from flightctl.flightconfig import Actuation, FlightConfig, PlatformModel
from flightctl.link.units import thrust_command
from flightctl.loop import FlightLoop
from flightctl.realtime import single_threaded_blas
from flightctl.summary import summarise
from flightctl.types import Command, CommandKind, PlatformFix, VehicleObservation
from flightctl.vehicle import Vehicle
from sim.beacon import BeaconConfig, DelayedFixFeed
from sim.crazyflie.commander import STOP, Mode, Setpoint
from sim.lockstep import NOISE_PROFILES
from sim.paths import PlatformPath
from sim.plant import QuadrotorPlant, quat_to_euler_zyx
from sim.platform import DeckGeometry, MovingPlatform
from sim.touchdown import TouchdownTracker
from sim.world import World, WorldConfig


@dataclass(frozen=True)
class LandingRunConfig:
    noise: str = "none"
    seed: int = 0
    start_xy_m: tuple[float, float] = (-1.1, 0.0)
    start_height_m: float = 0.0        # 0: on the floor (takeoff first)
    platform_start_s: float = 2.0
    fix_hz: float = 100.0              # the paper's setup: a platform fix every tick
    beacon_noise_m: float | None = None  # horizontal sigma; None: the noise profile's
    beacon_latency_s: float = 0.0      # measurement to arrival (the loop assumes the same)
    beacon_vel_noise_mps: float | None = None  # None: as beacon_noise_m, per second
    beacon_glitches: tuple[tuple[float, float], ...] = ()  # (at_s, metres east)
    deck: DeckGeometry = field(default_factory=DeckGeometry)
    duration_s: float = 30.0


class _PlantIO:
    def __init__(self, plant: QuadrotorPlant, rng: np.random.Generator,
                 sigma: tuple[float, float]) -> None:
        self.plant, self.rng, self.sigma = plant, rng, sigma
        self.seq = 0
        self.t = 0.0
        self.cmd = Command(CommandKind.STOP)

    def observe(self) -> VehicleObservation:
        s = self.plant.state
        sp, sv = self.sigma
        pos = s.pos + (self.rng.normal(0, sp, 3) if sp > 0 else 0.0)
        vel = s.vel + (self.rng.normal(0, sv, 3) if sv > 0 else 0.0)
        state = np.concatenate([pos, vel, quat_to_euler_zyx(s.quat), s.rates])
        self.seq += 1
        return VehicleObservation(self.seq, self.t, state, bool(np.all(np.isfinite(state))),
                                  vbat_v=4.0, flying=not self.plant.contact,
                                  position_std_m=max(sp, 1e-3))

    def send(self, cmd: Command) -> None:
        self.cmd = cmd

    @property
    def link_ok(self) -> bool:
        return True


def _beacon(cfg: LandingRunConfig, truth: Any, sigma: float) -> DelayedFixFeed:
    """The platform's fixes as the beacon would deliver them (vertical 2x, velocity 1x/s)."""
    n = sigma if cfg.beacon_noise_m is None else cfg.beacon_noise_m
    nv = n if cfg.beacon_vel_noise_mps is None else cfg.beacon_vel_noise_mps
    return DelayedFixFeed(BeaconConfig(rate_hz=cfg.fix_hz, sigma_h_m=n, sigma_v_m=2 * n,
                                       sigma_vel_mps=nv, latency_s=cfg.beacon_latency_s,
                                       glitches=cfg.beacon_glitches,
                                       seed=cfg.seed + 11), truth)


def _vel_sigma(cfg: LandingRunConfig, profile_sigma: float) -> float:
    if cfg.beacon_noise_m is None:
        return profile_sigma
    return cfg.beacon_noise_m if cfg.beacon_vel_noise_mps is None else cfg.beacon_vel_noise_mps


class _Feed:
    def __init__(self, platform: MovingPlatform, rng: np.random.Generator, sigma: float,
                 hz: float) -> None:
        self.platform, self.rng, self.sigma, self.period = platform, rng, sigma, 1.0 / hz
        self.fix: PlatformFix | None = None
        self._next = 0.0
        self._seq = 0

    def advance(self, t: float) -> None:
        if t + 1e-9 >= self._next:
            self._next += self.period
            pose = self.platform.pose(t)
            n = self.rng.normal(0, self.sigma, 3) if self.sigma > 0 else np.zeros(3)
            self._seq += 1
            self.fix = PlatformFix(self._seq, t, (pose.pos[0] + n[0], pose.pos[1] + n[1],
                                                  pose.pos[2] + n[2]), pose.vel)

    def latest(self) -> PlatformFix | None:
        return self.fix


def run_landing(vehicle: Vehicle, path: PlatformPath, flight: FlightConfig,
                cfg: LandingRunConfig) -> dict[str, Any]:
    """Fly one mission in lock-step; return the summary (loop view + ground truth)."""
    flight = flight.with_(actuation=Actuation.MOTORS)
    sp, sv = NOISE_PROFILES[cfg.noise]
    rng = np.random.default_rng(cfg.seed)
    platform = MovingPlatform(path, cfg.deck, cfg.platform_start_s)
    floor = float(path.sample(0.0).pos[2])
    plant = QuadrotorPlant(vehicle, 0.001, floor_z_m=floor)
    pose = platform.pose(0.0)
    start = np.array([pose.pos[0] + cfg.start_xy_m[0], pose.pos[1] + cfg.start_xy_m[1],
                      floor + cfg.start_height_m])
    plant.state = plant.hover_state(start) if cfg.start_height_m > 0 else plant.state
    plant.state.pos = start
    plant.contact = cfg.start_height_m <= 0  # resting on the floor, not flying
    current = {"pose": pose}
    def support(x: float, y: float) -> tuple[float, float, float, str] | None:
        pose = current["pose"]
        if not platform.inside(pose, x, y):
            return None
        vx, vy = pose.surface_velocity(x, y)
        return pose.pos[2], vx, vy, "deck"

    plant.support = support
    tracker = TouchdownTracker(platform)
    io = _PlantIO(plant, rng, (sp, sv))
    feed: _Feed | DelayedFixFeed = _Feed(platform, rng, sp, cfg.fix_hz)
    if cfg.beacon_noise_m is not None or cfg.beacon_latency_s > 0 or cfg.beacon_glitches:
        feed = _beacon(cfg, platform.motion, sp)
    if cfg.fix_hz >= 1.0 / flight.mpc.ts_s - 1e-9:
        flight = flight.with_(platform_model=PlatformModel.JERK)
    loop = FlightLoop(vehicle, io, feed, flight.with_(
        telemetry_sigma_m=sp, telemetry_sigma_mps=sv,
        platform_sigma_m=sp if cfg.beacon_noise_m is None else cfg.beacon_noise_m,
        platform_sigma_mps=_vel_sigma(cfg, sv),
        floor_z_m=floor), event=lambda t, kind, data: events.append((t, kind, data)))
    events: list[tuple[float, str, dict[str, Any]]] = []
    ts = loop.ts
    steps = round(cfg.duration_s / ts)
    landed_at: float | None = None
    with single_threaded_blas():
        for k in range(steps):
            t = k * ts
            io.t = t
            feed.advance(t)
            loop.tick(t)
            cmd = io.cmd
            u = np.asarray(cmd.motors, float) if cmd.kind == CommandKind.MOTORS and \
                cmd.motors is not None else np.zeros(4)
            for j in range(10):
                tj = t + j * 0.001
                current["pose"] = platform.pose(tj)
                plant.advance(u, 0.001)
                tracker.update(tj + 0.001, plant, current["pose"])
            if not np.all(np.isfinite(plant.state.pos)):
                break
            if loop.done and landed_at is None:
                landed_at = t
            if landed_at is not None and t - landed_at > 1.2:
                break
    summary = summarise(loop, [asdict(td) for td in tracker.touchdowns])
    summary["events"] = [{"t_s": t, "kind": kind, **data} for t, kind, data in events
                         if kind != "phase"]
    return summary


class _FirmwareIO:
    """The simulated firmware in-process: attitude setpoints in, its state estimate out."""

    def __init__(self, world: World, vehicle: Vehicle) -> None:
        self.world, self.vehicle = world, vehicle
        self.seq = 0
        self.t = 0.0

    def observe(self) -> VehicleObservation:
        fw = self.world.fw
        e = fw.est
        state = np.array([*e.pos, *e.vel, *e.euler, *e.rates], float)
        self.seq += 1
        bits = fw.info_bits
        return VehicleObservation(self.seq, self.t, state, bool(np.all(np.isfinite(state))),
                                  vbat_v=fw.battery.voltage, flying=bool(bits >> 4 & 1),
                                  tumbled=bool(bits >> 5 & 1), crashed=bool(bits >> 7 & 1),
                                  locked=bool(bits >> 6 & 1),
                                  position_std_m=max(fw.noise_m, 1e-3))

    def send(self, cmd: Command) -> None:
        fw = self.world.fw
        k = round(self.t * 1000)
        if cmd.kind == CommandKind.ATTITUDE:
            fw._accept(Setpoint(Mode.ATTITUDE, roll=cmd.roll_rad, pitch=cmd.pitch_rad,
                                yaw_rate=cmd.yaw_rate_rads,
                                thrust=float(thrust_command(self.vehicle, cmd.thrust_n))), k)
        elif cmd.kind == CommandKind.EMERGENCY_STOP:
            fw.emergency_stop("operator")
        else:
            fw._accept(STOP, k)

    @property
    def link_ok(self) -> bool:
        return True


def run_landing_firmware(vehicle: Vehicle, scenario: str, flight: FlightConfig,
                         cfg: LandingRunConfig, speed_mps: float = 1.0,
                         path_file: str | None = None) -> dict[str, Any]:
    """Lock-step landing through the simulated firmware (attitude setpoints, onboard PID at
    500 Hz, plant at 1 kHz), no sockets: the SITL flight without the radio."""
    world = World(WorldConfig(port=0, scenario=scenario, path_file=path_file,
                              speed_mps=speed_mps, seed=cfg.seed,
                              start_xy_m=cfg.start_xy_m, platform_start_s=cfg.platform_start_s,
                              deck=cfg.deck), vehicle)
    world.fw.thrust_locked = False
    sp, sv = NOISE_PROFILES[cfg.noise]
    io = _FirmwareIO(world, vehicle)
    rng = np.random.default_rng(cfg.seed)
    feed: _Feed | DelayedFixFeed = _Feed(world.platform, rng, sp, cfg.fix_hz)
    if cfg.beacon_noise_m is not None or cfg.beacon_latency_s > 0:
        feed = _beacon(cfg, world.platform.motion, sp)
    model = PlatformModel.JERK if cfg.fix_hz >= 1.0 / flight.mpc.ts_s - 1e-9 \
        else PlatformModel.TURN
    loop = FlightLoop(vehicle, io, feed, flight.with_(
        actuation=Actuation.ATTITUDE, platform_model=model,
        platform_sigma_m=sp if cfg.beacon_noise_m is None else cfg.beacon_noise_m,
        platform_sigma_mps=_vel_sigma(cfg, sv)))
    steps = round(cfg.duration_s / loop.ts)
    landed_at: float | None = None
    k_ms = 0
    for _ in range(20):  # boot: the firmware's estimate exists before the first telemetry
        world.step(k_ms)
        k_ms += 1
    with single_threaded_blas():
        for _ in range(steps):
            t = k_ms * 0.001           # loop time is the world's time
            io.t = t
            feed.advance(t)
            loop.tick(t)
            for _ in range(round(loop.ts * 1000)):
                world.step(k_ms)
                k_ms += 1
            if loop.done and landed_at is None:
                landed_at = t
            if landed_at is not None and t - landed_at > 1.2:
                break
    return summarise(loop, [asdict(td) for td in world.tracker.touchdowns])
