"""A simulated rover autopilot (ArduPilot-like) as the platform source: the traffic a real
rover's telemetry port carries, and the requests it honours.

It speaks the ``ardupilotmega`` dialect as system 1, component 1: HEARTBEAT (MAV_TYPE_GROUND_ROVER,
MAV_AUTOPILOT_ARDUPILOTMEGA) at 1 Hz and its streams at the port's default rates
(:data:`DEFAULT_RATES_HZ`, an ArduPilot port's 1-4 Hz), among them the messages only that
dialect has (AHRS, AHRS2, HWSTATUS, EKF_STATUS_REPORT, MEMINFO). It honours

- COMMAND_LONG MAV_CMD_SET_MESSAGE_INTERVAL (param1 message id, param2 interval [us]; -1 stops
  the message, 0 restores its default) with a COMMAND_ACK (ACCEPTED; with ``legacy``
  UNSUPPORTED, as an older autopilot answers);
- REQUEST_DATA_STREAM for its stream groups (:data:`STREAM_GROUPS`).

The deck it carries: GLOBAL_POSITION_INT of the truth with GNSS noise (as
:class:`sim.beacon.BeaconMeasurer`), GPS_RAW_INT with the fix type of ``fix_schedule``.
Before the first fix (fix type < 3) it reports lat = lon = 0; in a GPS dropout later it dead
reckons (GLOBAL_POSITION_INT goes on, drifting ``DEAD_RECKONING_DRIFT_MPS``) while
GPS_RAW_INT and EKF_STATUS_REPORT say there is no fix.

Events a real link shows: ``late_at_s`` holds the next ``LATE_COUNT`` position packets back
``LATE_S`` (they arrive after newer ones); ``reboot_at_s`` goes silent for ``REBOOT_S``, then
starts again with its boot clock at 0 and its default rates.

Signing: with a key every frame is signed; its signing clock starts ``sign_behind_s`` behind
the wall clock (an ArduPilot without GPS time signs from a saved timestamp) and, as the
MAVLink library does, adopts a newer timestamp from any correctly signed frame it receives.
"""

from __future__ import annotations

import contextlib
import heapq
import math
import select
import socket
import time
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import numpy as np

from flightctl.beacon.geodesy import DEFAULT_ORIGIN, GeoOrigin
from flightctl.beacon.mavlink import (
    EKF_POS_HORIZ_ABS,
    MAV_AUTOPILOT_ARDUPILOTMEGA,
    MAV_CMD_SET_MESSAGE_INTERVAL,
    MAV_COMP_ID_AUTOPILOT1,
    MAV_DATA_STREAM_EXTENDED_STATUS,
    MAV_DATA_STREAM_EXTRA3,
    MAV_DATA_STREAM_POSITION,
    MAV_RESULT_ACCEPTED,
    MAV_RESULT_UNSUPPORTED,
    MAV_STATE_ACTIVE,
    MAV_TYPE_GROUND_ROVER,
    Encoder,
    message_id,
    new_parser,
    signing_timestamp,
)
from flightctl.beacon.signing import SignatureVerifier

Truth = Callable[[float], tuple[np.ndarray, np.ndarray]]

DEFAULT_RATES_HZ = {"HEARTBEAT": 1.0, "SYSTEM_TIME": 1.0, "SYS_STATUS": 2.0,
                    "GPS_RAW_INT": 2.0, "GLOBAL_POSITION_INT": 3.0, "ATTITUDE": 4.0,
                    "AHRS": 2.0, "AHRS2": 2.0, "HWSTATUS": 1.0, "EKF_STATUS_REPORT": 1.0,
                    "MEMINFO": 1.0}
STREAM_GROUPS = {MAV_DATA_STREAM_POSITION: ("GLOBAL_POSITION_INT",),
                 MAV_DATA_STREAM_EXTENDED_STATUS: ("SYS_STATUS", "GPS_RAW_INT", "MEMINFO"),
                 MAV_DATA_STREAM_EXTRA3: ("AHRS", "AHRS2", "HWSTATUS", "EKF_STATUS_REPORT",
                                          "SYSTEM_TIME")}
EKF_OK_FLAGS = 0x01 | 0x02 | 0x04 | 0x08 | EKF_POS_HORIZ_ABS | 0x20 | 0x80 | 0x100
"""Attitude, velocities, positions (relative and absolute), predicted positions: all good."""
LATE_COUNT = 3
LATE_S = 1.5
REBOOT_S = 3.0
DEAD_RECKONING_DRIFT_MPS = 0.3
SIGMA_H_M, SIGMA_V_M, SIGMA_VEL_MPS = 0.02, 0.04, 0.02


@dataclass(frozen=True)
class AutopilotConfig:
    """The rover (module docstring). ``fix_schedule``: (from_s, GPS fix type) in order."""

    origin: GeoOrigin = DEFAULT_ORIGIN
    sysid: int = 1
    compid: int = MAV_COMP_ID_AUTOPILOT1
    fix_schedule: tuple[tuple[float, int], ...] = ((0.0, 6),)
    late_at_s: tuple[float, ...] = ()
    reboot_at_s: float | None = None
    legacy: bool = False
    sign_behind_s: float = 0.0
    latency_s: float = 0.02
    boot_offset_s: float = 120.0      # up this long before the simulation starts
    seed: int = 0


class SimAutopilot:
    """The rover's port: ``frames_due(t)`` encodes what is due at simulation time ``t`` [s];
    ``handle(data)`` takes what the ground station sends it. :meth:`serve` runs it on a UDP
    socket in real time."""

    def __init__(self, cfg: AutopilotConfig, truth: Truth, key: bytes | None = None,
                 wall: Callable[[], float] = time.time,
                 target: tuple[str, int] | None = None) -> None:
        self.cfg, self.truth, self.key, self.target = cfg, truth, key, target
        self.rng = np.random.default_rng(cfg.seed)
        self._wall = wall
        self._sign_offset_s = -cfg.sign_behind_s
        self.encoder = Encoder(cfg.sysid, cfg.compid, key, link_id=0, clock=self._sign_clock)
        self.verifier = SignatureVerifier(key, clock=wall) if key is not None else None
        self.parser = new_parser()
        self.rates = dict(DEFAULT_RATES_HZ)
        self.next_s = {name: 0.0 for name in self.rates}
        self.boot_origin_s = -cfg.boot_offset_s    # simulation time at which boot_ms was 0
        self._queue: list[tuple[float, int, Any]] = []
        self._n = 0
        self._late_left = 0
        self._late = sorted(cfg.late_at_s)
        self._rebooting_until: float | None = None
        self._reboot_pending = cfg.reboot_at_s
        self.sent: dict[str, int] = {}
        self.commands: list[tuple[str, int, float]] = []   # (kind, message/stream, value)
        self._dr_pos: np.ndarray | None = None

    # ---- time ---------------------------------------------------------------------------
    def _sign_clock(self) -> float:
        return self._wall() + self._sign_offset_s

    def boot_ms(self, t_s: float) -> int:
        return round((t_s - self.boot_origin_s) * 1000)

    def fix_type(self, t_s: float) -> int:
        fix = 0
        for start, kind in self.cfg.fix_schedule:
            if t_s >= start:
                fix = kind
        return fix

    # ---- commands -----------------------------------------------------------------------
    def handle(self, data: bytes, t_s: float) -> None:
        """Frames from the ground station: verified when signed (a newer timestamp is
        adopted), then obeyed."""
        for m in self.parser.parse_buffer(data) or []:
            kind = m.get_type()
            if kind == "BAD_DATA" or kind.startswith("UNKNOWN"):
                continue
            if self.verifier is not None:
                frame = bytes(m.get_msgbuf())
                if self.verifier.check(frame, m.get_srcSystem(), m.get_srcComponent()):
                    continue
                ts = int.from_bytes(frame[-12:-6], "little")
                ours = signing_timestamp(self._sign_clock())
                if ts > ours:                     # the MAVLink library's adoption
                    self._sign_offset_s += (ts - ours) / 1e5
            if self._rebooting_until is not None:
                continue
            if kind == "COMMAND_LONG" and m.command == MAV_CMD_SET_MESSAGE_INTERVAL:
                self._set_interval(m, t_s)
            elif kind == "REQUEST_DATA_STREAM":
                names = STREAM_GROUPS.get(m.req_stream_id, ())
                for name in names:
                    self.rates[name] = float(m.req_message_rate) if m.start_stop else 0.0
                    self.next_s[name] = t_s
                self.commands.append(("stream", m.req_stream_id, float(m.req_message_rate)))

    def _set_interval(self, m: Any, t_s: float) -> None:
        result = MAV_RESULT_UNSUPPORTED if self.cfg.legacy else MAV_RESULT_ACCEPTED
        if not self.cfg.legacy:
            name = next((n for n in self.rates if message_id(n) == int(m.param1)), None)
            if name is not None:
                interval_us = m.param2
                self.rates[name] = DEFAULT_RATES_HZ[name] if interval_us == 0 else \
                    0.0 if interval_us < 0 else 1e6 / interval_us
                self.next_s[name] = t_s
                self.commands.append(("interval", int(m.param1), self.rates[name]))
        self._push(t_s, self.encoder.mav.command_ack_encode(
            MAV_CMD_SET_MESSAGE_INTERVAL, result, 0, 0, m.get_srcSystem(),
            m.get_srcComponent()))

    # ---- traffic ------------------------------------------------------------------------
    def _push(self, when: float, msg: Any) -> None:
        heapq.heappush(self._queue, (when, self._n, msg))
        self._n += 1

    def frames_due(self, t_s: float) -> list[bytes]:
        """Encode and sign what is due at ``t_s``, in the order it leaves the port."""
        if self._reboot_pending is not None and t_s >= self._reboot_pending:
            self._reboot_pending = None
            self._rebooting_until = t_s + REBOOT_S
            self._queue.clear()
        if self._rebooting_until is not None:
            if t_s < self._rebooting_until:
                return []
            self.boot_origin_s, self._rebooting_until = t_s, None
            self.rates = dict(DEFAULT_RATES_HZ)
            self.next_s = {name: t_s for name in self.rates}
        for name, hz in self.rates.items():
            while hz > 0 and self.next_s[name] <= t_s + 1e-9:
                at = self.next_s[name]
                self.next_s[name] = at + 1.0 / hz
                msg = self._message(name, at)
                if msg is not None:
                    self._push(at + self._delay(name, at), msg)
                    self.sent[name] = self.sent.get(name, 0) + 1
        out = []
        while self._queue and self._queue[0][0] <= t_s + 1e-9:
            out.append(self.encoder.encode(heapq.heappop(self._queue)[2]))
        return out

    def _delay(self, name: str, at: float) -> float:
        if name == "GLOBAL_POSITION_INT":
            if self._late and at >= self._late[0]:
                self._late.pop(0)
                self._late_left = LATE_COUNT
            if self._late_left:
                self._late_left -= 1
                return self.cfg.latency_s + LATE_S
        return self.cfg.latency_s

    def _message(self, name: str, t: float) -> Any:
        mav, boot = self.encoder.mav, self.boot_ms(t)
        fix = self.fix_type(t)
        if name == "HEARTBEAT":
            return mav.heartbeat_encode(MAV_TYPE_GROUND_ROVER, MAV_AUTOPILOT_ARDUPILOTMEGA,
                                        0x81, 0, MAV_STATE_ACTIVE)
        if name == "SYSTEM_TIME":
            return mav.system_time_encode(round(self._wall() * 1e6), boot)
        if name == "SYS_STATUS":
            return mav.sys_status_encode(0, 0, 0, 250, 12_400, 800, 87, 0, 0, 0, 0, 0, 0)
        if name == "ATTITUDE":
            return mav.attitude_encode(boot, 0.01, -0.02, self._heading(t), 0.0, 0.0, 0.0)
        if name == "AHRS":
            return mav.ahrs_encode(0.0, 0.0, 0.0, 0.0, 0.0, 0.001, 0.002)
        if name == "AHRS2":
            lat, lon, alt = self._geodetic(t)
            return mav.ahrs2_encode(0.01, -0.02, self._heading(t), alt, round(lat * 1e7),
                                    round(lon * 1e7))
        if name == "HWSTATUS":
            return mav.hwstatus_encode(5020, 0)
        if name == "MEMINFO":
            return mav.meminfo_encode(4096, 65535)
        if name == "EKF_STATUS_REPORT":
            flags = EKF_OK_FLAGS if fix >= 3 else EKF_OK_FLAGS & ~EKF_POS_HORIZ_ABS
            return mav.ekf_status_report_encode(flags, 0.02, 0.01, 0.02, 0.05, 0.0)
        if name == "GPS_RAW_INT":
            lat, lon, alt = self._geodetic(t) if fix >= 2 else (0.0, 0.0, 0.0)
            h_acc = {6: 14, 5: 250, 4: 700}.get(fix, 2500 if fix == 3 else 0)
            return mav.gps_raw_int_encode(round(self._wall() * 1e6), fix, round(lat * 1e7),
                                          round(lon * 1e7), round(alt * 1000), 80, 120, 0,
                                          0, 18 if fix >= 3 else 0, 0, h_acc, 2 * h_acc, 30,
                                          0, 0)
        if name == "GLOBAL_POSITION_INT":
            _, vel = self.truth(t)
            if self._had_fix(t):
                lat, lon, alt = self._geodetic(t)
            else:
                lat = lon = alt = 0.0
            vn, ve, vd = round(vel[1] * 100), round(vel[0] * 100), round(-vel[2] * 100)
            return mav.global_position_int_encode(boot, round(lat * 1e7), round(lon * 1e7),
                                                  round(alt * 1000), 0, vn, ve, vd, 65535)
        return None

    def _had_fix(self, t: float) -> bool:
        return any(kind >= 3 and start <= t for start, kind in self.cfg.fix_schedule)

    def _heading(self, t: float) -> float:
        _, vel = self.truth(t)
        return math.atan2(float(vel[0]), float(vel[1]))

    def _geodetic(self, t: float) -> tuple[float, float, float]:
        """The position it reports: GNSS noise on the truth; in a dropout, dead reckoning
        that drifts east."""
        pos, _ = self.truth(t)
        pos = np.asarray(pos, float) + self.rng.normal(0.0, 1.0, 3) * [SIGMA_H_M, SIGMA_H_M,
                                                                        SIGMA_V_M]
        if self.fix_type(t) < 3 and self._had_fix(t):
            start = max(s for s, k in self.cfg.fix_schedule if s <= t)
            pos = pos + np.array([DEAD_RECKONING_DRIFT_MPS * (t - start), 0.0, 0.0])
        return self.cfg.origin.to_geodetic(*(float(v) for v in pos))

    # ---- in a world ---------------------------------------------------------------------
    def service(self, t_s: float, sock: socket.socket, measure: bool = True) -> float:
        """Send what is due at world time ``t_s`` to ``target`` over ``sock`` (the SITL
        world's beacon socket, read back with :meth:`receive`); when to run next."""
        for frame in self.frames_due(t_s) if measure else []:
            with contextlib.suppress(OSError):   # nobody listening: a radio would not know
                assert self.target is not None
                sock.sendto(frame, self.target)
        return self.next_wake(t_s)

    def receive(self, sock: socket.socket, t_s: float) -> None:
        """Take what the ground station sent back to ``sock`` (non-blocking)."""
        while True:
            try:
                data = sock.recv(2048)
            except (BlockingIOError, InterruptedError):
                return
            except OSError:
                return
            self.handle(data, t_s)

    def next_wake(self, t_s: float) -> float:
        if self._rebooting_until is not None:
            return self._rebooting_until
        due = [self.next_s[n] for n, hz in self.rates.items() if hz > 0]
        if self._queue:
            due.append(self._queue[0][0])
        if self._reboot_pending is not None:
            due.append(self._reboot_pending)
        return min(due, default=t_s + 0.1)

    def stats(self) -> dict[str, object]:
        return {"sent": dict(self.sent), "rates_hz": dict(self.rates),
                "commands": len(self.commands)}

    # ---- real time ----------------------------------------------------------------------
    def serve(self, target: tuple[str, int], seconds: float,
              stop: Callable[[], bool] = lambda: False) -> None:
        """Send to ``target`` and obey what comes back, in real time for ``seconds``."""
        with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as sock:
            sock.bind(("127.0.0.1", 0))
            t0 = time.monotonic()
            while (now := time.monotonic() - t0) < seconds and not stop():
                for frame in self.frames_due(now):
                    with contextlib.suppress(OSError):
                        sock.sendto(frame, target)
                ready, _, _ = select.select([sock], [], [], 0.002)
                if ready:
                    with contextlib.suppress(OSError):
                        self.handle(sock.recv(2048), time.monotonic() - t0)


# ---- a telemetry log of our own ------------------------------------------------------------
TLOG_EPOCH_S = 1_800_000_000.0
"""The wall-clock time a recorded log starts at (fixed: the same bytes on every machine)."""
ROVER_LOG = AutopilotConfig(fix_schedule=((0.0, 0), (3.0, 3), (6.0, 5), (9.0, 6), (25.0, 1),
                                          (28.0, 6)),
                            late_at_s=(15.0, 31.0), reboot_at_s=36.0)
"""The recorded drive: no GPS for 3 s (lat = lon = 0), then 3D, RTK float, RTK fixed; a GPS
dropout at 25-28 s (dead reckoning); late packets at 15 and 31 s; a reboot at 36 s."""


def record_tlog(cfg: AutopilotConfig, truth: Truth, seconds: float,
                step_s: float = 0.01) -> bytes:
    """The port's traffic over ``seconds`` as a telemetry log (.tlog: per frame an 8-byte
    big-endian arrival time [us since 1970] and the frame), unsigned and unrequested: what a
    ground station records from a rover left at its default rates."""
    now = [0.0]
    ap = SimAutopilot(cfg, truth, None, wall=lambda: TLOG_EPOCH_S + now[0])
    out = bytearray()
    for k in range(round(seconds / step_s) + 1):
        now[0] = k * step_s
        for frame in ap.frames_due(now[0]):
            out += round((TLOG_EPOCH_S + now[0]) * 1e6).to_bytes(8, "big") + frame
    return bytes(out)


def rover_drive(t: float) -> tuple[np.ndarray, np.ndarray]:
    """The recorded rover's motion: the figure-8 at 1 m/s, world ENU."""
    from sim.paths import make_path

    global _DRIVE
    if _DRIVE is None:
        _DRIVE = make_path("figure8", None, 1.0)
    s = _DRIVE.sample(t)
    return s.pos, s.vel


_DRIVE: Any = None
