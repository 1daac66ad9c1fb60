"""The simulated Crazyflie 2.0 firmware: CRTP services and the 1 kHz onboard loop.

``receive()`` answers one datagram; ``tick()`` runs one millisecond of the firmware
(estimator output, commander and watchdog, supervisor at 25 Hz, position loop at 100 Hz,
attitude/rate loops at 500 Hz, mixer, battery, log blocks) and returns the log data packets due.
Units inside are SI; degrees, the legacy pitch and PWM live in the log/commander edges only.
"""

from __future__ import annotations

import math
import struct
from collections import Counter
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field

import numpy as np

from flightctl.link.quatcompress import compress
from sim.crazyflie import supervisor as sup
from sim.crazyflie.battery import Battery, PmState
from sim.crazyflie.commander import (
    STOP,
    CommanderError,
    Mode,
    Setpoint,
    decode_generic,
    decode_rpyt,
)
from sim.crazyflie.console import Console, boot_banner, boot_estimator
from sim.crazyflie.controller import ControlOutput, PidController, cap_motors, legacy_mixer
from sim.crazyflie.crtp import MalformedPacketError, Port, encode, parse
from sim.crazyflie.extpos import ExternalPositionEstimator
from sim.crazyflie.fwtypes import NULL_SETPOINT, fw_state, level_out, to_firmware
from sim.crazyflie.hl_commander import LOW_LEVEL_PRIORITY_MS, HighLevelCommander
from sim.crazyflie.imu import Imu
from sim.crazyflie.logsvc import LogService
from sim.crazyflie.memory import DECK_IDENTITY, TYPE_LH, MemorySubsystem
from sim.crazyflie.params import ParamService
from sim.crazyflie.tables import default_params
from sim.crazyflie.thrust import BatteryCompensation, ThrustModel, rotor_thrust_n
from sim.crazyflie.toc import LogVariable
from sim.plant import quat_to_euler_zyx

PROTOCOL_VERSION = 12
MCU_ID = (0x0032003B, 0x33385113, 0x35373930)
"""The STM32's unique id the banner prints (any value: the SITL has no silicon)."""
FREE_HEAP_BYTES = 13384
CONSOLE_REQUESTS = ("system.taskDump", "system.assertInfo", "system.storageStats",
                    "health.startPropTest", "health.startBatTest")
"""Params that ask the firmware for a dump or a test it reports on its console (cfclient's
Console tab buttons); the SITL says on the console that it does not simulate them."""
RSSI_MINUS_DBM = 40
"""radio.rssi: the nRF's last RSSI sample as -dBm; the SITL has no radio, so a constant
strong link (-40 dBm)."""
LINK_SOURCE = b"Bitcraze Crazyflie"
ESTOP_WATCHDOG_MS = 1000
G = 9.81
GM_DECAY = math.exp(-1.0 / 20.0)
"""The estimate noise's Gauss-Markov decay per 1 ms step (20 ms correlation time)."""
GM_GAIN = math.sqrt(1 - GM_DECAY * GM_DECAY)
"""Its driving-noise gain, so that the stationary std is the configured sigma."""
NOISE_BLOCK = 1024
"""Steps of estimate noise drawn from the generator at once."""
GYRO_NOISE_DPS = 0.5
"""White gyro noise before the 80 Hz filter (a BMI088 at rest is about 0.3 deg/s; the
propellers' vibration adds to it in flight)."""
ACC_NOISE_G = 0.02
ATTITUDE_NOISE_DEG = 0.1
"""Gauss-Markov noise of the Kalman attitude estimate."""
POSITIONING = ("deck", "none")
"""Where the onboard position comes from: "deck", a positioning deck (Lighthouse, Loco:
truth plus ``state_noise``); "none", no deck: only the external positions the ground station
sends (motion capture), fused by :class:`sim.crazyflie.extpos.ExternalPositionEstimator`."""
EXT_POSE = 8


def _wrap_pi(a: float) -> float:
    return (a + math.pi) % (2 * math.pi) - math.pi


def euler_zyx_to_quat(roll: float, pitch: float, yaw: float) -> tuple[float, float, float, float]:
    """[w, x, y, z] of the ZYX Euler angles: q = q_z(yaw) q_y(pitch) q_x(roll)."""
    cr, sr = math.cos(roll / 2), math.sin(roll / 2)
    cp, sp = math.cos(pitch / 2), math.sin(pitch / 2)
    cy, sy = math.cos(yaw / 2), math.sin(yaw / 2)
    return (cr * cp * cy + sr * sp * sy, sr * cp * cy - cr * sp * sy,
            cr * sp * cy + sr * cp * sy, cr * cp * sy - sr * sp * cy)


@dataclass
class Sensors:
    """Ground truth handed to the firmware each millisecond (world ENU, body FLU)."""

    pos: np.ndarray
    vel: np.ndarray
    quat: np.ndarray          # [w, x, y, z]
    rates: np.ndarray         # body rad/s
    acc_world: np.ndarray     # m/s^2, gravity removed
    acc_body_g: tuple[float, float, float]   # specific force, body frame [g]


@dataclass
class Estimate:
    pos: tuple[float, float, float] = (0.0, 0.0, 0.0)
    vel: tuple[float, float, float] = (0.0, 0.0, 0.0)
    euler: tuple[float, float, float] = (0.0, 0.0, 0.0)   # rad, ZYX
    quat_wxyz: tuple[float, float, float, float] = (1.0, 0.0, 0.0, 0.0)
    rates: tuple[float, float, float] = (0.0, 0.0, 0.0)
    acc_world: tuple[float, float, float] = (0.0, 0.0, 0.0)
    acc_body_g: tuple[float, float, float] = (0.0, 0.0, 1.0)


def _to_body(q_wxyz: Sequence[float], v: Sequence[float]) -> tuple[float, float, float]:
    """R(q)^T v: a world vector in the body frame (q rotates body to world)."""
    w, x, y, z = q_wxyz
    vx, vy, vz = v
    # v_body = q* v q, written out for a unit quaternion
    tx, ty, tz = 2.0 * (y * vz - z * vy), 2.0 * (z * vx - x * vz), 2.0 * (x * vy - y * vx)
    return (vx - w * tx + (y * tz - z * ty), vy - w * ty + (z * tx - x * tz),
            vz - w * tz + (x * ty - y * tx))


@dataclass
class FirmwareCounters:
    malformed: Counter[str] = field(default_factory=Counter)
    handled: Counter[str] = field(default_factory=Counter)


class SimulatedCrazyflie:
    """The firmware: ``controller`` "imitation" (:mod:`sim.crazyflie.controller`) or "real"
    (the firmware's own code through its bindings, :mod:`sim.crazyflie.real_firmware`);
    ``thrust_model`` as the firmware was built (battery-compensated in cf2_defconfig)."""

    def __init__(self, rng: np.random.Generator, state_noise_m: float = 0.0,
                 state_noise_mps: float = 0.0, battery_soc: float = 1.0,
                 hover_thrust_n: float = 0.275, battery_capacity_mah: float = 250.0,
                 thrust_model: ThrustModel = ThrustModel.COMPENSATED,
                 controller: str = "imitation", sensor_noise: bool = True,
                 rotor_scale: float = 1.0, positioning: str = "deck",
                 decks: tuple[str, ...] | None = None) -> None:
        if positioning not in POSITIONING:
            raise ValueError(f"positioning must be one of {', '.join(POSITIONING)}, got "
                             f"{positioning!r}")
        self.rng = rng
        self.positioning = positioning
        self.extpos = ExternalPositionEstimator()
        self._acc_sum = [0.0, 0.0, 0.0, 0.0]   # world acceleration summed since the last
        # prediction, and the number of samples
        self.extpos_received = 0
        self.on_extpos: Callable[[tuple[float, float, float], int], None] | None = None
        """Called with each external position received (the world times the mocap loop)."""
        self.noise_m, self.noise_mps = state_noise_m, state_noise_mps
        # Attached decks (deck.* params): a Lighthouse deck unless there is no positioning.
        self.decks = decks if decks is not None else \
            (("lighthouse",) if positioning == "deck" else ())
        self.params = ParamService(default_params(self.decks))
        self._param_version = self.params.version
        self.controller = PidController(self.params.value)
        self.controller_kind = controller
        self.real = None
        if controller == "real":
            from sim.crazyflie.real_firmware import RealPidController
            self.real = RealPidController()
        elif controller != "imitation":
            raise ValueError(f"firmware controller must be 'imitation' or 'real', got "
                             f"{controller!r}")
        self.compensation = BatteryCompensation(thrust_model)
        self.imu = Imu(np.random.default_rng(rng.integers(2 ** 32)),
                       GYRO_NOISE_DPS if sensor_noise else 0.0,
                       ACC_NOISE_G if sensor_noise else 0.0)
        self.attitude_noise_deg = ATTITUDE_NOISE_DEG if sensor_noise else 0.0
        self.log = LogService(self._log_variables())
        self.battery = Battery(battery_soc, battery_capacity_mah)
        self.hover_thrust_n = hover_thrust_n
        self.rotor_scale = rotor_scale
        self.supervisor = sup.Supervisor()
        self.tumble = sup.TumbleDetector()
        self.setpoint: Setpoint = STOP
        self.motors_on = False
        self.setpoint_ms: int | None = None
        self.memory = MemorySubsystem(self.decks)
        self.hl = HighLevelCommander(self.memory.trajectory)
        self.low_level_ms: int | None = None   # the last low-level setpoint (its priority)
        self.thrust_locked = True
        self.estop = False
        self.estop_reason = ""
        self.estop_watchdog_until: int | None = None
        self.motors: tuple[int, int, int, int] = (0, 0, 0, 0)
        self.control = ControlOutput()
        self.est = Estimate()
        self.last_rx_ms = 0
        self.now_ms = 0
        self.counters = FirmwareCounters()
        self._noise_p: tuple[float, float, float] = (0.0, 0.0, 0.0)
        self._noise_v: tuple[float, float, float] = (0.0, 0.0, 0.0)
        self._noise_a: tuple[float, float, float] = (0.0, 0.0, 0.0)
        self._draws: list[list[float]] = []
        self._draw_i = 0
        self.console = Console()
        self.heard_client = False      # the console's queue waits for a client, as on radio
        self.rx_datagrams = 0          # radio.numRxUc
        self.boots = 1
        self.halted = False            # the STM powered off by the nRF (SYSOFF)
        self._print_banner()

    def _print_banner(self) -> None:
        names = {d: DECK_IDENTITY[d][1] for d in self.decks}
        estimator = boot_estimator(self.decks, int(self.params.value("stabilizer.estimator")))
        for line in boot_banner(self.decks, names, estimator,
                                int(self.params.value("stabilizer.controller")),
                                MCU_ID, FREE_HEAP_BYTES):
            self.console.print(line + "\n")

    def survive_reboot(self, old: SimulatedCrazyflie) -> None:
        """What a reboot keeps from ``old``: the persistent params (stored in the EEPROM),
        the EEPROM itself, the Lighthouse geometry and calibration (kept in flash), the
        battery (it is physical), and the counters the world's report sums over boots. The
        rest (log blocks, non-persistent params, trajectories, the supervisor, the
        estimate) starts afresh, and the banner is printed again."""
        for name, p in old.params.by_name.items():
            if p.persistent and p.stored is not None:
                self.params.store_at_boot(name, p.stored)
        self.controller.reload()
        self.memory.eeprom.data[:] = old.memory.eeprom.data
        for new_mem, old_mem in zip(self.memory.mems, old.memory.mems, strict=True):
            if new_mem.type == TYPE_LH:
                new_mem.data[:] = old_mem.data
        self.battery = old.battery
        self.counters, self.memory.counters = old.counters, old.memory.counters
        self.hl.commands, self.hl.unsupported = old.hl.commands, old.hl.unsupported
        self.extpos_received, self.on_extpos = old.extpos_received, old.on_extpos
        self.rx_datagrams = old.rx_datagrams
        self.boots = old.boots + 1
        self.console = Console()
        self._print_banner()

    @property
    def status(self) -> sup.Supervisor:
        return self.supervisor

    # ---- radio side -------------------------------------------------------------------
    def receive(self, datagram: bytes, now_ms: int) -> list[bytes]:
        """Replies (encoded datagrams) to one received datagram; malformed input is counted
        by reason and never raises."""
        if self.halted:
            return []
        try:
            pkt = parse(datagram)
        except MalformedPacketError as exc:
            self.counters.malformed[exc.reason] += 1
            return []
        self.last_rx_ms = now_ms
        self.heard_client = True
        self.rx_datagrams += 1
        try:
            replies = self._dispatch(pkt.port, pkt.channel, pkt.data, now_ms)
        except (ValueError, struct.error, IndexError, KeyError) as exc:
            name = Port(pkt.port).name.lower() if pkt.port in Port._value2member_map_ else "port"
            self.counters.malformed[f"bad_{name}"] += 1
            del exc
            return []
        if self.params.version != self._param_version:
            self._param_version = self.params.version
            self.controller.reload()
            if self.params.value("kalman.resetEstimation"):
                self.extpos.reset()
                self.params.by_name["kalman.resetEstimation"].value = 0.0
            if self.params.value("stabilizer.stop"):
                self.emergency_stop("stabilizer.stop")
            for name in CONSOLE_REQUESTS:
                if self.params.value(name):
                    self.params.by_name[name].value = 0.0
                    self.console.print(f"SITL: {name}: not simulated\n")
        self.counters.handled[Port(pkt.port).name.lower()] += 1
        return [encode(pkt.port, ch, data) for ch, data in replies]

    def _dispatch(self, port: int, ch: int, data: bytes, now_ms: int) -> list[tuple[int, bytes]]:
        if port == Port.LINK:
            if ch == 0:
                return [(0, data)]
            if ch == 1:
                return [(1, LINK_SOURCE.ljust(30, b"\0"))]
            if ch == 3:
                return [(3, b"")]
            raise ValueError("unknown link channel")
        if port == Port.PLATFORM:
            return self._platform(ch, data)
        if port == Port.LOG:
            return self.log.handle(ch, data, now_ms)
        if port == Port.PARAM:
            return self.params.handle(ch, data)
        if port == Port.MEM:
            return self.memory.handle(ch, data)
        if port == Port.COMMANDER:
            self._rpyt(data, now_ms)
            return []
        if port == Port.COMMANDER_GENERIC:
            self._generic(ch, data, now_ms)
            return []
        if port == Port.SUPERVISOR:
            return self._supervisor(ch, data, now_ms)
        if port == Port.SETPOINT_HL:
            self.hl.handle(data, now_ms / 1000.0, self.est.pos, self.est.euler[2])
            return []
        if port == Port.LOCALIZATION:
            if ch == 0:
                self._external_position(struct.unpack("<fff", data), now_ms)
            elif ch == 1 and data[:1] == bytes([EXT_POSE]):
                x, y, z, *quat = struct.unpack("<7f", data[1:])
                if not all(math.isfinite(q) for q in quat):
                    raise ValueError("external pose with a non-finite quaternion")
                self._external_position((x, y, z), now_ms)
            elif ch == 1 and data[:1] == b"\x03":
                self.emergency_stop("legacy e-stop")
            elif ch == 1 and data[:1] == b"\x04":
                self.estop_watchdog_until = now_ms + ESTOP_WATCHDOG_MS
            return []
        raise ValueError(f"port {port} is not simulated")

    def _external_position(self, pos: tuple[float, float, float], now_ms: int) -> None:
        """An external position (crtp_localization_service.c), fused with stdDev
        ``locSrv.extPosStdDev``. With a positioning deck the deck's estimate stands (the
        SITL does not blend the two)."""
        self.extpos_received += 1
        if self.on_extpos is not None:
            self.on_extpos(pos, now_ms)
        if self.positioning == "none":
            self.extpos.update(pos, self.params.value("locSrv.extPosStdDev"), now_ms)

    def position_variance(self, axis: int) -> float:
        """``kalman.varX/Y/Z`` [m^2]."""
        if self.positioning == "none":
            return self.extpos.p_pp[axis]
        return self.noise_m ** 2 + 1e-6

    def velocity_variance(self, axis: int) -> float:
        """``kalman.varPX/PY/PZ`` [m^2/s^2]."""
        if self.positioning == "none":
            return self.extpos.p_vv[axis]
        return self.noise_mps ** 2 + 1e-6

    def _platform(self, ch: int, data: bytes) -> list[tuple[int, bytes]]:
        cmd = data[0]
        if ch == 1:
            if cmd == 0:
                return [(1, struct.pack("<Bi", 0, PROTOCOL_VERSION))]
            if cmd == 1:
                return [(1, bytes([1]) + b"flightctl-sitl")]
            if cmd == 2:
                return [(1, bytes([2]) + b"Crazyflie 2.0")]
        if ch == 0 and cmd == 3:      # user notification: an LED sequence, an empty answer
            return [(0, b"")]
        if ch == 2:                   # the app channel: no app runs
            return []
        return [(ch, bytes(data))]    # platformservice.c answers with the packet itself

    def _rpyt(self, data: bytes, now_ms: int) -> None:
        p = self.params
        sp = decode_rpyt(data, bool(p.value("flightmode.stabModeRoll")),
                         bool(p.value("flightmode.stabModePitch")),
                         bool(p.value("flightmode.stabModeYaw")))
        if self.thrust_locked:
            if sp.thrust == 0:
                self.thrust_locked = False
            sp = Setpoint(Mode.ATTITUDE, roll=sp.roll, pitch=sp.pitch, yaw_rate=sp.yaw_rate)
        self._accept(sp, now_ms)
        self.low_level_ms = now_ms

    def _generic(self, ch: int, data: bytes, now_ms: int) -> None:
        if ch == 1:
            if data[:1] != b"\x00" or len(data) != 5:
                raise CommanderError("unknown commander meta command")
            self._accept(STOP, now_ms)
            self.low_level_ms = None    # notify-setpoint-stop: the high level may take over
            return
        self._accept(decode_generic(data), now_ms)
        self.low_level_ms = now_ms

    def _accept(self, sp: Setpoint, now_ms: int) -> None:
        self.setpoint, self.setpoint_ms = sp, now_ms

    def _supervisor(self, ch: int, data: bytes, now_ms: int) -> list[tuple[int, bytes]]:
        cmd = data[0]
        if ch == 0:
            bits = self.info_bits
            if cmd == 0x0C:
                return [(0, struct.pack("<BH", 0x8C, bits))]
            if 1 <= cmd <= 0x0B:
                return [(0, bytes([cmd | 0x80, (bits >> (cmd - 1)) & 1]))]
        elif ch == 1:
            if cmd == 0x01:
                armed = self.supervisor.armed
                return [(1, bytes([0x81, 1, int(armed)]))]
            if cmd == 0x02:
                ok = self.supervisor.state == sup.State.CRASHED and \
                    self.supervisor.request_crash_recovery()
                return [(1, bytes([0x82, 1, int(ok)]))]
            if cmd == 0x03:
                self.emergency_stop("supervisor e-stop")
                return []
            if cmd == 0x04:
                self.estop_watchdog_until = now_ms + ESTOP_WATCHDOG_MS
                return []
        raise ValueError(f"unknown supervisor request {ch}/{cmd}")

    def emergency_stop(self, reason: str) -> None:
        if not self.estop:
            self.estop, self.estop_reason = True, reason

    # ---- onboard loop -----------------------------------------------------------------
    @property
    def info_bits(self) -> int:
        return self.supervisor.info_bits

    @property
    def tumbled(self) -> bool:
        return self.supervisor.tumbled

    @property
    def is_flying(self) -> bool:
        return self.supervisor.is_flying(self.now_ms)

    def tick(self, now_ms: int, s: Sensors) -> list[bytes]:
        """One 1 kHz stabilizer step (stabilizer.c): sensors and estimate, supervisor at
        25 Hz, the setpoint it allows, the controller, and the motors when allowed."""
        self.now_ms = now_ms
        if self.halted:
            self.motors, self.motors_on = (0, 0, 0, 0), False
            return []
        self._estimate(s)
        if self.hl.active and (self.low_level_ms is None
                               or now_ms - self.low_level_ms > LOW_LEVEL_PRIORITY_MS):
            hl = self.hl.setpoint(now_ms / 1000.0)
            if hl is not None:
                self._accept(hl, now_ms)
        if self.estop_watchdog_until is not None and now_ms > self.estop_watchdog_until:
            self.emergency_stop("e-stop watchdog expired")
        if self.battery.state == PmState.SHUT_DOWN:
            self.emergency_stop("battery shut down")
        if now_ms % (1000 // sup.RATE_HZ) == 0:
            self._supervise(now_ms)
        state = self.supervisor.state
        sp = to_firmware(self.setpoint) if state in sup.CAN_FLY else NULL_SETPOINT
        if state == sup.State.WARNING_LEVEL_OUT:
            sp = level_out(sp)
        elif state not in sup.MOTORS_ALLOWED:
            sp = NULL_SETPOINT
        st = fw_state(self.est.euler, self.est.rates, self.est.pos, self.est.vel)
        if self.real is not None:
            thrust, roll, pitch, yaw = self.real.step(sp, st, now_ms)
            self.control = ControlOutput(thrust, roll, pitch, yaw)
            uncapped = self.real.mix()
        else:
            self.control = self.controller.step(sp, st, now_ms)
            uncapped = legacy_mixer(self.control)
        if state in sup.MOTORS_ALLOWED and not self.estop:
            compensated = self.compensation.apply(uncapped, self.battery.voltage)
            self.motors = self.real.cap(compensated) if self.real is not None \
                else cap_motors(compensated)
        else:
            self.motors = (0, 0, 0, 0)
        self._motor_power_override()
        self.motors_on = any(self.motors)
        if self.motors_on:
            self.supervisor.motors_ran(now_ms)
        if now_ms % 10 == 0:
            self.battery.update(0.01, self.thrust_ratio())
        out = [encode(Port.LOG, 2, p) for p in self.log.tick(now_ms, self.last_rx_ms)]
        text = self.console.pop() if self.heard_client else None
        if text is not None:
            out.append(encode(Port.CONSOLE, 0, text))
        return out

    def _motor_power_override(self) -> None:
        """motorPowerSet sits inside motorsSetRatio(): it overrides even a stopped, locked
        drone (firmware behaviour, the reason never to fly on it)."""
        mode = int(self.params.value("motorPowerSet.enable"))
        if mode == 0:
            return
        m = [int(self.params.value(f"motorPowerSet.m{i}")) for i in range(1, 5)]
        self.motors = (m[0], m[1], m[2], m[3]) if mode == 1 else (m[0],) * 4

    def rotor_thrusts_n(self) -> tuple[float, ...]:
        """What the rotors deliver at the current duties and battery voltage [N] (the
        plant's motor law, :func:`sim.crazyflie.thrust.rotor_thrust_n`)."""
        v, k = self.battery.voltage, self.rotor_scale
        return tuple(k * rotor_thrust_n(m / 65535.0, v) for m in self.motors)

    def thrust_ratio(self) -> float:
        """Total rotor thrust / hover thrust, for the battery's current draw."""
        return sum(self.rotor_thrusts_n()) / self.hover_thrust_n

    def _estimate(self, s: Sensors) -> None:
        """The onboard estimate and IMU. Position and velocity = truth + first-order
        Gauss-Markov noise (20 ms correlation), as a mocap or Lighthouse deck would give;
        attitude = truth + the same kind of noise (the Kalman filter's gyro-integrated
        attitude); rates and specific force from the IMU (:mod:`sim.crazyflie.imu`):

            n_k = a n_{k-1} + sqrt(1 - a^2) sigma w_k,  a = exp(-1 ms / 20 ms),  w_k ~ N(0, I)

        The w_k are drawn NOISE_BLOCK steps at a time and the update runs on Python floats
        (the same IEEE operations as the 3-vector numpy form, without its per-call cost)."""
        n_p, n_v, n_a = self._noise_p, self._noise_v, self._noise_a
        if self.noise_m > 0 or self.noise_mps > 0 or self.attitude_noise_deg > 0:
            if self._draw_i == len(self._draws):
                self._draws = self.rng.standard_normal((NOISE_BLOCK, 9)).tolist()
                self._draw_i = 0
            w = self._draws[self._draw_i]
            self._draw_i += 1
            kp, kv = GM_GAIN * self.noise_m, GM_GAIN * self.noise_mps
            ka = GM_GAIN * math.radians(self.attitude_noise_deg)
            a = GM_DECAY
            n_p = (a * n_p[0] + kp * w[0], a * n_p[1] + kp * w[1], a * n_p[2] + kp * w[2])
            n_v = (a * n_v[0] + kv * w[3], a * n_v[1] + kv * w[4], a * n_v[2] + kv * w[5])
            n_a = (a * n_a[0] + ka * w[6], a * n_a[1] + ka * w[7], a * n_a[2] + ka * w[8])
            self._noise_p, self._noise_v, self._noise_a = n_p, n_v, n_a
        e = self.est
        if self.positioning == "none":
            # The Kalman filter predicts at 100 Hz with the IMU samples accumulated since
            # its last prediction, averaged (estimator_kalman.c): an impact's 1 ms spike then
            # moves the velocity by what it really changed, not ten times that.
            acc = self._acc_sum
            ax, ay, az = s.acc_world.tolist()
            acc[0] += ax
            acc[1] += ay
            acc[2] += az
            acc[3] += 1.0
            if self.now_ms % 10 == 0:
                n = acc[3]
                sigma = ACC_NOISE_G * G if self.attitude_noise_deg > 0 else 0.0
                wx, wy, wz = self.rng.standard_normal(3).tolist() if sigma else (0.0, 0.0, 0.0)
                self.extpos.predict((acc[0] / n + sigma * wx, acc[1] / n + sigma * wy,
                                     acc[2] / n + sigma * wz))
                self._acc_sum = [0.0, 0.0, 0.0, 0.0]
            f = self.extpos
            e.pos = (f.pos[0], f.pos[1], f.pos[2])
            e.vel = (f.vel[0], f.vel[1], f.vel[2])
        else:
            px, py, pz = s.pos.tolist()
            vx, vy, vz = s.vel.tolist()
            e.pos = (px + n_p[0], py + n_p[1], pz + n_p[2])
            e.vel = (vx + n_v[0], vy + n_v[1], vz + n_v[2])
        r, p, y = quat_to_euler_zyx(s.quat)
        e.euler = (r + n_a[0], p + n_a[1], _wrap_pi(y + n_a[2]))
        e.quat_wxyz = euler_zyx_to_quat(*e.euler)
        self.imu.sample(tuple(s.rates.tolist()), s.acc_body_g)
        g = self.imu.gyro
        e.rates = (math.radians(g[0]), math.radians(g[1]), math.radians(g[2]))
        e.acc_world = tuple(s.acc_world.tolist())
        e.acc_body_g = self.imu.acc

    def _supervise(self, now_ms: int) -> None:
        tumbled = False
        if self.params.value("supervisor.tmblChckEn"):
            tumbled = self.tumble.update(now_ms, self.est.acc_body_g)
        age = now_ms - self.setpoint_ms if self.setpoint_ms is not None else 10 ** 9
        self.supervisor.update(sup.Inputs(now_ms, age, any(self.motors), tumbled, self.estop))

    # ---- log table --------------------------------------------------------------------
    def _log_variables(self) -> list[LogVariable]:
        e = self
        v: list[LogVariable] = []

        def add(group: str, name: str, type_name: str, read) -> None:  # type: ignore[no-untyped-def]
            v.append(LogVariable(group, name, type_name, read))

        for i, axis in enumerate("xyz"):
            add("stateEstimate", axis, "float", lambda i=i: e.est.pos[i])
        for i, axis in enumerate("xyz"):
            add("stateEstimate", f"v{axis}", "float", lambda i=i: e.est.vel[i])
        for i, axis in enumerate("xyz"):
            add("stateEstimate", f"a{axis}", "float", lambda i=i: e.est.acc_world[i] / G)
        add("stateEstimate", "roll", "float", lambda: math.degrees(e.est.euler[0]))
        add("stateEstimate", "pitch", "float", lambda: -math.degrees(e.est.euler[1]))
        add("stateEstimate", "yaw", "float", lambda: math.degrees(e.est.euler[2]))
        for i, name in ((1, "qx"), (2, "qy"), (3, "qz"), (0, "qw")):
            add("stateEstimate", name, "float", lambda i=i: e.est.quat_wxyz[i])
        for i, axis in enumerate("xyz"):
            add("stateEstimateZ", axis, "i16", lambda i=i: e.est.pos[i] * 1000.0)
        for i, axis in enumerate("xyz"):
            add("stateEstimateZ", f"v{axis}", "i16", lambda i=i: e.est.vel[i] * 1000.0)
        for i, axis in enumerate("xyz"):
            add("stateEstimateZ", f"a{axis}", "i16", lambda i=i: e.est.acc_world[i] * 1000.0)
        add("stateEstimateZ", "quat", "u32", lambda: compress(
            (e.est.quat_wxyz[1], e.est.quat_wxyz[2], e.est.quat_wxyz[3], e.est.quat_wxyz[0])))
        add("stateEstimateZ", "rateRoll", "i16", lambda: e.est.rates[0] * 1000.0)
        add("stateEstimateZ", "ratePitch", "i16", lambda: -e.est.rates[1] * 1000.0)
        add("stateEstimateZ", "rateYaw", "i16", lambda: e.est.rates[2] * 1000.0)
        add("stabilizer", "roll", "float", lambda: math.degrees(e.est.euler[0]))
        add("stabilizer", "pitch", "float", lambda: -math.degrees(e.est.euler[1]))
        add("stabilizer", "yaw", "float", lambda: math.degrees(e.est.euler[2]))
        add("stabilizer", "thrust", "float", lambda: e.control.thrust)
        for i in range(4):
            add("motor", f"m{i + 1}", "u16", lambda i=i: e.motors[i])
        add("pm", "vbat", "float", lambda: e.battery.voltage)
        add("pm", "vbatMV", "u16", lambda: e.battery.voltage * 1000.0)
        add("pm", "state", "i8", lambda: int(e.battery.state))
        add("pm", "batteryLevel", "u8", lambda: e.battery.level_percent)
        add("supervisor", "info", "u16", lambda: e.info_bits)
        for i, axis in enumerate("XYZ"):
            add("kalman", f"var{axis}", "float", lambda i=i: e.position_variance(i))
        for i, axis in enumerate("XYZ"):
            add("kalman", f"varP{axis}", "float", lambda i=i: e.velocity_variance(i))
        for i in range(3):
            add("kalman", f"varD{i}", "float", lambda: 1e-6)
        # The Kalman state the examples print: position, body-frame velocity, the attitude
        # error (0 once folded into q after every update) and the attitude quaternion.
        for i, axis in enumerate("XYZ"):
            add("kalman", f"state{axis}", "float", lambda i=i: e.est.pos[i])
        for i, axis in enumerate("XYZ"):
            add("kalman", f"stateP{axis}", "float",
                lambda i=i: _to_body(e.est.quat_wxyz, e.est.vel)[i])
        for i in range(3):
            add("kalman", f"stateD{i}", "float", lambda: 0.0)
        for i in range(4):
            add("kalman", f"q{i}", "float", lambda i=i: e.est.quat_wxyz[i])
        for i, axis in enumerate("xyz"):
            add("acc", axis, "float", lambda i=i: e.est.acc_body_g[i])
        for i, axis in enumerate("xyz"):
            add("gyro", axis, "float", lambda i=i: math.degrees(e.est.rates[i]))
        add("controller", "cmd_thrust", "float", lambda: e.control.thrust)
        add("controller", "cmd_roll", "float", lambda: e.control.roll)
        add("controller", "cmd_pitch", "float", lambda: e.control.pitch)
        add("controller", "cmd_yaw", "float", lambda: e.control.yaw)
        # controller_pid.c's attitudeDesired and rateDesired, position_controller_pid.c's
        # PID targets (body-frame x/y, as the firmware's PIDs run): the imitation's loops;
        # with --firmware real the bindings keep them internal and these read 0.
        c = self.controller
        for axis in ("roll", "pitch", "yaw"):
            add("controller", axis, "float", lambda a=axis: c.att[a].desired)
        for axis in ("roll", "pitch", "yaw"):
            add("controller", f"{axis}Rate", "float", lambda a=axis: c.rate[a].desired)
        for axis in "xyz":
            add("posCtl", f"target{axis.upper()}", "float", lambda a=axis: c.pos[a].desired)
        for axis in "xyz":
            add("posCtl", f"targetV{axis.upper()}", "float", lambda a=axis: c.vel[a].desired)
        add("sys", "canfly", "u8", lambda: (e.info_bits >> 3) & 1)
        add("sys", "isFlying", "u8", lambda: (e.info_bits >> 4) & 1)
        add("sys", "isTumbled", "u8", lambda: int(e.tumbled))
        add("radio", "rssi", "u8", lambda: RSSI_MINUS_DBM)
        add("radio", "isConnected", "u8", lambda: int(e.now_ms - e.last_rx_ms < 1000))
        add("radio", "numRxBc", "u16", lambda: 0)
        add("radio", "numRxUc", "u16", lambda: e.rx_datagrams % 65536)
        return v
