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
from flightctl.loop import FlightLoop
from flightctl.realtime import single_threaded_blas
from flightctl.summary import summarise
from flightctl.types import Command, CommandKind, PlatformFix, VehicleObservation
from flightctl.vehicle import Vehicle
from sim.lockstep import NOISE_PROFILES
from sim.paths import PlatformPath
from sim.plant import QuadrotorPlant, quat_to_euler_zyx
from sim.platform import DeckGeometry, MovingPlatform
from sim.touchdown import TouchdownTracker


@dataclass(frozen=True)
class LandingRunConfig:
    noise: str = "none"
    seed: int = 0
    start_xy_m: tuple[float, float] = (-1.1, 0.0)
    start_height_m: float = 0.0        # 0: on the floor (takeoff first)
    platform_start_s: float = 2.0
    fix_hz: float = 100.0              # the paper's setup: a platform fix every tick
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
    current = {"pose": pose}
    plant.support = lambda x, y: ((current["pose"].pos[2], current["pose"].vel[0],
                                   current["pose"].vel[1], "deck")
                                  if platform.inside(current["pose"], x, y) else None)
    tracker = TouchdownTracker(platform)
    io = _PlantIO(plant, rng, (sp, sv))
    feed = _Feed(platform, rng, sp, cfg.fix_hz)
    if cfg.fix_hz >= 1.0 / flight.mpc.ts_s - 1e-9:
        flight = flight.with_(platform_model=PlatformModel.JERK)
    loop = FlightLoop(vehicle, io, feed, flight.with_(
        telemetry_sigma_m=sp, telemetry_sigma_mps=sv,
        platform_sigma_m=sp, platform_sigma_mps=sv,
        floor_z_m=floor))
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
    return summarise(loop, [asdict(td) for td in tracker.touchdowns])
