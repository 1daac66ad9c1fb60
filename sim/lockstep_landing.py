"""Lock-step landing: the flight loop (mission, safety, MPC) against the plant and the moving
deck with no sockets and no clock. Motor-level commands; the deck is a support surface.

Each tick (Ts): the loop ticks at t = k Ts on noisy measurements, then the plant integrates
Ts in 1 ms steps while the deck moves under it. Platform fixes arrive at ``fix_hz``.

Link impairments (all seeded from the run seed, each from its own stream, so that switching
one on leaves the others' draws alone):

- ``latency_s``: each telemetry sample (one a tick, in phase so that it arrives on a tick)
  reaches the loop ``latency_s`` after it was measured, and each setpoint reaches the plant
  ``latency_s`` after it was sent (both in whole milliseconds). The
  loop is told the delay as the real link reports it (sample time = arrival - RTT / 2, uplink
  RTT / 2; ``flightctl/link/io.py``).
- ``loss``: each telemetry sample is lost with probability ``loss`` and, independently, each
  setpoint; the plant keeps the last setpoint it received, as the firmware does, until
  ``watchdog_s`` without one stops the motors (the commander's shutdown watchdog, 2 s).
- ``wind_mps``: a steady wind of that speed from a seeded direction plus gusts (first-order
  Gauss-Markov, sigma ``gust_ratio`` x the wind horizontally and half that vertically, time
  constant ``gust_tau_s``). It acts on the plant as the drag of the air-relative velocity's wind
  part, F = R D_w R^T w with D_w ``wind_drag_n_s_per_m`` (body frame): the shipped vehicle file
  has no drag (the MPC models none), so D_w is the Crazyflie 2.0's rotor drag identified by
  Foerster (2015), K_aero x the hover rotor-speed sum (4 x ~1650 rad/s).
"""

from __future__ import annotations

import math
from collections import deque
from dataclasses import asdict, dataclass, field, replace
from typing import Any

import numpy as np

from flightctl.control.condensed import without_time_limit
from flightctl.flightconfig import Actuation, FlightConfig, PlatformModel, platform_model_for
from flightctl.landing import judge_touchdown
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
from sim.plant import DEFAULT_FRICTION_MU, QuadrotorPlant, quat_to_euler_zyx
from sim.platform import DeckGeometry, MovingPlatform
from sim.touchdown import TouchdownTracker
from sim.world import World, WorldConfig

GPS_BEACON: dict[str, float] = {"beacon_noise_m": 0.02, "beacon_latency_s": 0.05,
                                "beacon_vel_noise_mps": 0.02}
"""The GPS-rate beacon as LandingRunConfig fields: 2 cm, 2 cm/s, 50 ms latency (the
benchmarks and tools that fly a beacon below 100 Hz use these)."""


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
    beacon_bias_m: tuple[float, float, float] = (0.0, 0.0, 0.0)  # every fix offset, ENU
    deck: DeckGeometry = field(default_factory=DeckGeometry)
    duration_s: float = 30.0
    latency_s: float = 0.0             # telemetry delay, and the same again for setpoints
    loss: float = 0.0                  # P(a telemetry sample is lost); P(a setpoint is lost)
    wind_mps: float = 0.0              # steady wind speed (seeded direction) plus gusts
    gust_ratio: float = 0.3            # gust sigma / wind speed (horizontal; vertical half)
    gust_tau_s: float = 1.0            # gust correlation time
    wind_drag_n_s_per_m: tuple[float, float, float] = (6.1e-3, 6.1e-3, 6.8e-3)
    watchdog_s: float = 2.0            # no setpoint for this long: the motors stop
    # Lock-step has no deadline: OSQP's wall-clock time limit (a real-time guard) is lifted
    # so that a run depends only on its seed, not on how loaded the machine is (under load a
    # 0.2 ms solve can take 5 ms and be refused). max_iter still bounds every solve.
    solver_time_limit: bool = False
    firmware: str = "imitation"        # through-firmware runs: "real" flies cffirmware's code
    mass_scale: float = 1.0            # through-firmware runs: true mass / the file's
    actuation_delay_s: float = 0.0     # dead time setpoints add on top, unknown to the loop
    thrust_scale: float = 1.0          # through-firmware runs: true rotor thrust / the map's
    plant: str = "sitl"                # through-firmware runs: or crazyflow:so_rpy[_rotor]
    friction_mu: float = DEFAULT_FRICTION_MU  # the feet on the deck and the floor (inf: no slip)

    def __post_init__(self) -> None:
        if self.latency_s < 0:
            raise ValueError(f"latency_s must be >= 0, got {self.latency_s}")
        if not 0.0 <= self.loss < 1.0:
            raise ValueError(f"loss must be in [0, 1), got {self.loss}")
        if self.wind_mps < 0:
            raise ValueError(f"wind_mps must be >= 0, got {self.wind_mps}")
        if not 0.0 <= self.actuation_delay_s <= 0.5:
            raise ValueError(f"actuation_delay_s must be in [0, 0.5], got "
                             f"{self.actuation_delay_s}")


# Independent random streams per impairment: np.random.default_rng((seed, stream)).
_TELEMETRY_LOSS, _SETPOINT_LOSS, _WIND = 1, 2, 3


def _stream(cfg: LandingRunConfig, stream: int) -> np.random.Generator:
    return np.random.default_rng((abs(int(cfg.seed)), int(cfg.seed < 0), stream))


class _Link:
    """The impaired link between the loop and the vehicle: telemetry samples queue for
    ``latency_s`` and may be lost; setpoints queue for ``latency_s`` and may be lost (the
    vehicle keeps acting on the last one it received)."""

    def __init__(self, cfg: LandingRunConfig) -> None:
        self.latency, self.loss = cfg.latency_s, cfg.loss
        self.actuation_delay = cfg.actuation_delay_s
        self._tel_rng = _stream(cfg, _TELEMETRY_LOSS)
        self._cmd_rng = _stream(cfg, _SETPOINT_LOSS)
        self.t = 0.0
        self.seq = 0
        self._telemetry: deque[tuple[float, VehicleObservation]] = deque()
        self._commands: deque[tuple[float, Command]] = deque()
        self._obs: VehicleObservation | None = None
        self.telemetry_lost = 0
        self.setpoints_lost = 0

    def telemetry_lost_now(self) -> bool:
        """Draw whether the sample being taken is lost (call once per sample)."""
        if self.loss > 0 and self._tel_rng.random() < self.loss:
            self.telemetry_lost += 1
            return True
        return False

    def post(self, t: float, obs: VehicleObservation) -> None:
        self._telemetry.append((t + self.latency, obs))

    def observe(self) -> VehicleObservation | None:
        while self._telemetry and self._telemetry[0][0] <= self.t + 1e-9:
            self._obs = self._telemetry.popleft()[1]
        return self._obs

    def send(self, cmd: Command) -> None:
        if self.loss > 0 and self._cmd_rng.random() < self.loss:
            self.setpoints_lost += 1
            return
        self._commands.append((self.t + self.latency + self.actuation_delay, cmd))

    def arrived(self, t: float) -> list[tuple[float, Command]]:
        """The setpoints that have reached the vehicle by ``t``, oldest first."""
        out = []
        while self._commands and self._commands[0][0] <= t + 1e-9:
            out.append(self._commands.popleft())
        return out

    def counts(self) -> dict[str, int]:
        return {"telemetry_lost": self.telemetry_lost, "setpoints_lost": self.setpoints_lost}

    @property
    def link_ok(self) -> bool:
        return True


class _PlantIO(_Link):
    """The plant through the impaired link, motor commands in, noisy truth out; after
    ``watchdog_s`` without a setpoint the motors stop."""

    def __init__(self, plant: QuadrotorPlant, rng: np.random.Generator,
                 sigma: tuple[float, float], cfg: LandingRunConfig | None = None) -> None:
        cfg = cfg or LandingRunConfig()
        super().__init__(cfg)
        self.plant, self.rng, self.sigma = plant, rng, sigma
        self.watchdog = cfg.watchdog_s
        self.cmd = Command(CommandKind.STOP)       # the setpoint the plant acts on
        self._u = np.zeros(4)
        self._rx_t = 0.0                           # arrival time of the plant's setpoint
        self.watchdog_stops = 0

    def sample(self, t: float) -> None:
        """Measure the plant now (a telemetry sample); it arrives ``latency`` later, or never."""
        s = self.plant.state
        sp, sv = self.sigma
        pos = s.pos + (self.rng.normal(0, sp, 3) if sp > 0 else 0.0)
        vel = s.vel + (self.rng.normal(0, sv, 3) if sv > 0 else 0.0)
        if self.telemetry_lost_now():
            return
        state = np.concatenate([pos, vel, quat_to_euler_zyx(s.quat), s.rates])
        self.seq += 1
        self.post(t, VehicleObservation(self.seq, t, state, bool(np.all(np.isfinite(state))),
                                        vbat_v=4.0, flying=not self.plant.contact,
                                        position_std_m=max(sp, 1e-3),
                                        uplink_delay_s=self.latency))

    def motors_at(self, t: float) -> np.ndarray:
        """The motor commands acting on the plant at ``t``: the newest setpoint that has
        arrived, zeros for a non-motor one or after ``watchdog_s`` without any."""
        for rx_t, cmd in self.arrived(t):
            self._rx_t, self.cmd = rx_t, cmd
            self._u = np.asarray(cmd.motors, float) if cmd.kind == CommandKind.MOTORS and \
                cmd.motors is not None else np.zeros(4)
        if t - self._rx_t > self.watchdog and self.cmd.kind == CommandKind.MOTORS:
            self.cmd, self._u = Command(CommandKind.STOP), np.zeros(4)
            self.watchdog_stops += 1
        return self._u

    def counts(self) -> dict[str, int]:
        return {**super().counts(), "watchdog_stops": self.watchdog_stops}


class _Wind:
    """Steady wind from a seeded direction plus first-order Gauss-Markov gusts (world ENU)."""

    def __init__(self, cfg: LandingRunConfig) -> None:
        self.rng = _stream(cfg, _WIND)
        heading = self.rng.uniform(0.0, 2.0 * math.pi)
        self.steady = cfg.wind_mps * np.array([math.cos(heading), math.sin(heading), 0.0])
        sh = cfg.gust_ratio * cfg.wind_mps
        self.sigma = np.array([sh, sh, 0.5 * sh])
        self.tau = cfg.gust_tau_s
        self.gust = self.rng.normal(0.0, 1.0, 3) * self.sigma
        self.drag = np.asarray(cfg.wind_drag_n_s_per_m, float)
        self.active = cfg.wind_mps > 0

    def advance(self, dt: float) -> None:
        a = math.exp(-dt / self.tau)
        self.gust = a * self.gust + math.sqrt(1 - a * a) * self.sigma * self.rng.normal(0, 1, 3)

    @property
    def velocity(self) -> np.ndarray:
        return self.steady + self.gust

    def force(self, quat: np.ndarray) -> np.ndarray:
        """R D_w R^T w: the wind's part of the drag on the air-relative velocity."""
        w, x, y, z = (float(v) for v in quat)
        R = np.array([[1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
                      [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
                      [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)]])
        return R @ (self.drag * (R.T @ self.velocity))


def _beacon(cfg: LandingRunConfig, truth: Any, sigma: float) -> DelayedFixFeed:
    """The platform's fixes as the beacon would deliver them (vertical 2x, velocity 1x/s)."""
    n = sigma if cfg.beacon_noise_m is None else cfg.beacon_noise_m
    nv = n if cfg.beacon_vel_noise_mps is None else cfg.beacon_vel_noise_mps
    return DelayedFixFeed(BeaconConfig(rate_hz=cfg.fix_hz, sigma_h_m=n, sigma_v_m=2 * n,
                                       sigma_vel_mps=nv, latency_s=cfg.beacon_latency_s,
                                       glitches=cfg.beacon_glitches,
                                       bias_m=cfg.beacon_bias_m, seed=cfg.seed + 11), truth)


def _platform_model(cfg: LandingRunConfig, flight: FlightConfig) -> PlatformModel:
    """The flight's platform estimator for these fixes: a fix every tick with exact velocity
    (no beacon, or a beacon with none) gets the jerk filter, anything else the configured one
    (:func:`flightctl.flightconfig.platform_model_for`)."""
    vel_sigma = 0.0 if cfg.beacon_noise_m is None else _vel_sigma(cfg, 0.0)
    return platform_model_for(flight.platform_model, cfg.fix_hz, 1.0 / flight.mpc.ts_s,
                              vel_sigma)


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


PlantLog = list[tuple[float, np.ndarray, np.ndarray]]


def _sample_phase(latency_s: float, ts_s: float) -> int | None:
    """The 1 ms step within a tick at which telemetry is sampled so that it arrives exactly
    on a loop tick, ``latency_s`` old (the best phase a real 100 Hz log stream can have);
    None: at the tick itself (the latency is a whole number of ticks)."""
    period, late = round(ts_s * 1000), round(latency_s * 1000)
    return None if late % period == 0 else period - late % period


def _judged(tracker: TouchdownTracker) -> bool:
    """The first touchdown's stay check is done: with the mission done, the verdict is in."""
    return bool(tracker.touchdowns) and tracker.touchdowns[0].stayed is not None


def _judged_failed(tracker: TouchdownTracker) -> bool:
    """The first touchdown has been judged and failed: the run's verdict cannot change."""
    first = tracker.touchdowns[0] if tracker.touchdowns else None
    return first is not None and first.stayed is not None and \
        not judge_touchdown(asdict(first))["success"]


def _lockstep_solver(flight: FlightConfig, cfg: LandingRunConfig) -> FlightConfig:
    """``flight`` with the solvers' wall-clock limit lifted unless ``solver_time_limit``."""
    if cfg.solver_time_limit:
        return flight
    return flight.with_(
        mpc=flight.mpc.with_(solver=without_time_limit(flight.mpc.solver)),
        attitude_mpc=replace(flight.attitude_mpc,
                             solver=without_time_limit(flight.attitude_mpc.solver)))


def _impairments(cfg: LandingRunConfig, link: _Link) -> dict[str, Any]:
    return {"latency_s": cfg.latency_s, "loss": cfg.loss, "wind_mps": cfg.wind_mps,
            **link.counts()}


def _loop_tick(t: float, io: Any, feed: Any, loop: FlightLoop, sample_now: bool,
               recorder: Any | None, plant: QuadrotorPlant, wind: _Wind) -> None:
    """The ground station's part of one tick: deliver what has arrived by ``t``, tick the
    loop, record it with the plant's truth, and move the gusts on by one tick."""
    io.t = t
    feed.advance(t)
    if sample_now:
        io.sample(t)
    tick = loop.tick(t)
    if recorder is not None:
        recorder.record(tick, truth=(plant.state.pos, plant.state.vel))
    if wind.active:
        wind.advance(loop.ts)


def run_landing(vehicle: Vehicle, path: PlatformPath, flight: FlightConfig,
                cfg: LandingRunConfig, plant_log: PlantLog | None = None,
                recorder: Any | None = None, loop_class: type[FlightLoop] = FlightLoop
                ) -> dict[str, Any]:
    """Fly one mission in lock-step; return the summary (loop view + ground truth).
    ``recorder`` (a ``flightctl.flightlog.recorder.FlightRecorder``) gets every tick with the
    plant's true state, and every event; the caller closes it.

    The run ends once the landing is judged: when the mission is done and the first
    touchdown's 1 s stay check is in (at most 1.2 s after done), or as soon as the first
    touchdown has failed its checks (the verdict cannot change after that).
    ``plant_log``, when given, receives (t, motor commands, external force) for every 1 ms
    plant step: what the plant was actually fed. ``loop_class``: a FlightLoop subclass that
    instruments the ticks (the bench times them)."""
    flight = _lockstep_solver(flight.with_(actuation=Actuation.MOTORS), cfg)
    sp, sv = NOISE_PROFILES[cfg.noise]
    rng = np.random.default_rng(cfg.seed)
    platform = MovingPlatform(path, cfg.deck, cfg.platform_start_s)
    floor = float(path.sample(0.0).pos[2])
    plant = QuadrotorPlant(vehicle, 0.001, floor_z_m=floor, friction_mu=cfg.friction_mu)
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
    io = _PlantIO(plant, rng, (sp, sv), cfg)
    wind = _Wind(cfg)
    feed: _Feed | DelayedFixFeed = _Feed(platform, rng, sp, cfg.fix_hz)
    if cfg.beacon_noise_m is not None or cfg.beacon_latency_s > 0 or cfg.beacon_glitches \
            or any(cfg.beacon_bias_m):
        feed = _beacon(cfg, platform.motion, sp)
    flight = flight.with_(platform_model=_platform_model(cfg, flight))
    loop = loop_class(vehicle, io, feed, flight.with_(
        telemetry_sigma_m=sp, telemetry_sigma_mps=sv,
        platform_sigma_m=sp if cfg.beacon_noise_m is None else cfg.beacon_noise_m,
        platform_sigma_mps=_vel_sigma(cfg, sv),
        floor_z_m=floor), event=lambda t, kind, data: _event(t, kind, data))
    events: list[tuple[float, str, dict[str, Any]]] = []

    def _event(t: float, kind: str, data: dict[str, Any]) -> None:
        events.append((t, kind, data))
        if recorder is not None:
            recorder.event(t, kind, data)

    ts = loop.ts
    phase = _sample_phase(cfg.latency_s, ts)
    steps = round(cfg.duration_s / ts)
    landed_at: float | None = None
    with single_threaded_blas():
        for k in range(steps):
            t = k * ts
            _loop_tick(t, io, feed, loop, phase is None, recorder, plant, wind)
            for j in range(10):
                tj = t + j * 0.001
                current["pose"] = platform.pose(tj)
                if j == phase:
                    io.sample(tj)
                u = io.motors_at(tj)
                if wind.active:
                    plant.external_force = wind.force(plant.state.quat)
                if plant_log is not None:
                    plant_log.append((tj, u.copy(), plant.external_force.copy()))
                plant.advance(u, 0.001)
                tracker.update(tj + 0.001, plant, current["pose"])
            if not np.all(np.isfinite(plant.state.pos)):
                break
            if loop.done and landed_at is None:
                landed_at = t
            if landed_at is not None and (t - landed_at > 1.2 or _judged(tracker)):
                break
            if _judged_failed(tracker):
                break
    summary = summarise(loop, [asdict(td) for td in tracker.touchdowns])
    summary["impairments"] = _impairments(cfg, io)
    summary["events"] = [{"t_s": t, "kind": kind, **data} for t, kind, data in events
                         if kind != "phase"]
    return summary


class _FirmwareIO(_Link):
    """The simulated firmware in-process through the impaired link: attitude setpoints in,
    its state estimate out. Lost setpoints leave the firmware's commander (and its watchdog)
    to act as on the real drone."""

    def __init__(self, world: World, vehicle: Vehicle, cfg: LandingRunConfig | None = None
                 ) -> None:
        super().__init__(cfg or LandingRunConfig())
        self.world, self.vehicle = world, vehicle

    def sample(self, t: float) -> None:
        """The firmware's estimate now, as a telemetry sample (arrives ``latency`` later)."""
        if self.telemetry_lost_now():
            return
        fw = self.world.fw
        e = fw.est
        state = np.array([*e.pos, *e.vel, *e.euler, *e.rates], float)
        self.seq += 1
        bits = fw.info_bits
        self.post(t, VehicleObservation(self.seq, t, state, bool(np.all(np.isfinite(state))),
                                        vbat_v=fw.battery.voltage, flying=bool(bits >> 4 & 1),
                                        tumbled=bool(bits >> 5 & 1),
                                        crashed=bool(bits >> 7 & 1),
                                        locked=bool(bits >> 6 & 1),
                                        position_std_m=max(fw.noise_m, 1e-3),
                                        uplink_delay_s=self.latency))

    def deliver(self, k_ms: int) -> None:
        """Hand the setpoints that have arrived by ``k_ms`` to the firmware's commander."""
        for _, cmd in self.arrived(k_ms * 0.001):
            fw = self.world.fw
            if cmd.kind == CommandKind.ATTITUDE:
                fw._accept(Setpoint(Mode.ATTITUDE, roll=cmd.roll_rad, pitch=cmd.pitch_rad,
                                    yaw_rate=cmd.yaw_rate_rads,
                                    thrust=float(thrust_command(self.vehicle, cmd.thrust_n))),
                           k_ms)
            elif cmd.kind == CommandKind.EMERGENCY_STOP:
                fw.emergency_stop("operator")
            else:
                fw._accept(STOP, k_ms)


def run_landing_firmware(vehicle: Vehicle, scenario: str, flight: FlightConfig,
                         cfg: LandingRunConfig, speed_mps: float = 1.0,
                         path_file: str | None = None, plant_log: PlantLog | None = None,
                         recorder: Any | None = None, loop_class: type[FlightLoop] = FlightLoop
                         ) -> dict[str, Any]:
    """Lock-step landing through the simulated firmware (attitude setpoints, onboard PID at
    500 Hz, plant at 1 kHz), no sockets: the SITL flight without the radio. Impairments,
    the early end, ``plant_log``, ``recorder`` and ``loop_class`` as in :func:`run_landing`
    (the plant is fed the firmware's motor outputs)."""
    flight = _lockstep_solver(flight, cfg)
    world = World(WorldConfig(port=0, scenario=scenario, path_file=path_file,
                              speed_mps=speed_mps, seed=cfg.seed,
                              start_xy_m=cfg.start_xy_m, platform_start_s=cfg.platform_start_s,
                              deck=cfg.deck, firmware=cfg.firmware,
                              mass_scale=cfg.mass_scale, thrust_scale=cfg.thrust_scale,
                              plant=cfg.plant, friction_mu=cfg.friction_mu), vehicle)
    world.fw.thrust_locked = False
    sp, sv = NOISE_PROFILES[cfg.noise]
    io = _FirmwareIO(world, vehicle, cfg)
    wind = _Wind(cfg)
    plant = world.plant
    rng = np.random.default_rng(cfg.seed)
    feed: _Feed | DelayedFixFeed = _Feed(world.platform, rng, sp, cfg.fix_hz)
    if cfg.beacon_noise_m is not None or cfg.beacon_latency_s > 0 or any(cfg.beacon_bias_m):
        feed = _beacon(cfg, world.platform.motion, sp)
    model = _platform_model(cfg, flight)
    loop = loop_class(vehicle, io, feed, flight.with_(
        actuation=Actuation.ATTITUDE, platform_model=model,
        platform_sigma_m=sp if cfg.beacon_noise_m is None else cfg.beacon_noise_m,
        platform_sigma_mps=_vel_sigma(cfg, sv)),
        event=recorder.event if recorder is not None else None)
    steps = round(cfg.duration_s / loop.ts)
    phase = _sample_phase(cfg.latency_s, loop.ts)
    landed_at: float | None = None
    k_ms = 0
    for _ in range(20):  # boot: the firmware's estimate exists before the first telemetry
        world.step(k_ms)
        k_ms += 1
    with single_threaded_blas():
        for _ in range(steps):
            t = k_ms * 0.001           # loop time is the world's time
            _loop_tick(t, io, feed, loop, phase is None, recorder, plant, wind)
            for j in range(round(loop.ts * 1000)):
                if j == phase:
                    io.sample(k_ms * 0.001)
                io.deliver(k_ms)
                if wind.active:
                    plant.external_force = wind.force(plant.state.quat)
                world.step(k_ms)
                if plant_log is not None:
                    plant_log.append((k_ms * 0.001,
                                      np.asarray(world.fw.motors, float) / vehicle.pwm_max,
                                      plant.external_force.copy()))
                k_ms += 1
            if not np.all(np.isfinite(plant.state.pos)):
                break
            if loop.done and landed_at is None:
                landed_at = t
            if landed_at is not None and (t - landed_at > 1.2 or _judged(world.tracker)):
                break
            if _judged_failed(world.tracker):
                break
    summary = summarise(loop, [asdict(td) for td in world.tracker.touchdowns])
    summary["impairments"] = _impairments(cfg, io)
    return summary
