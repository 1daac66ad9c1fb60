"""The beacon bridge: reads the platform beacon's MAVLink, verifies it, and turns each accepted
GLOBAL_POSITION_INT into a :class:`BeaconFix` (local ENU, loop-clock measurement time).

Per frame, in order (the first failing check names the rejection):

- ``malformed``: bytes that are not a MAVLink frame (bad prefix, length, CRC) or an unknown
  message id; counted once per datagram however many pieces it breaks into;
- the signature (:mod:`flightctl.beacon.signing`): ``unsigned``, ``bad_signature``,
  ``future_timestamp``, ``replay``, ``stale_timestamp`` (unsigned frames pass only with
  ``insecure``);
- ``wrong_source``: a system other than the selected beacon (``sysid``; by default the first
  system whose verified position arrives);
- positions, in the frame ``BridgeConfig.frame`` names (messages of the other frame are only
  counted):
  - ``global``: GLOBAL_POSITION_INT, or FOLLOW_TARGET (float velocity) once a source sends
    that, after which its GLOBAL_POSITION_INT is only counted; ENU at ``origin``;
  - ``local``: a rover autopilot's own local NED frame (its EKF origin; motion capture or
    odometry indoors): LOCAL_POSITION_NED, ODOMETRY (pose in LOCAL_NED, velocity in LOCAL_NED
    or BODY_FRD, rotated to NED by the pose's quaternion), ATT_POS_MOCAP (no velocity: the
    difference of the source's last two positions over their times, which is the velocity
    half an interval earlier: stream it at 100 Hz); ENU = (y, x, -z);
- for positions: ``invalid_fix`` (lat = lon = 0, out of range), ``no_fix`` (the last
  GPS_RAW_INT reported less than a 3D fix), ``out_of_order`` (``time_boot_ms`` not increasing),
  ``stale_fix`` (measured longer than ``stale_s`` before it arrived).

Measurement time: the beacon stamps fixes with its boot clock; the local arrival time is
t_rx = t_boot + offset + latency. The offset is tracked as the minimum of t_rx - t_boot over the
last ``OFFSET_WINDOW`` fixes (the least-delayed arrival carries the least jitter), so
t_meas = t_boot + min(t_rx - t_boot) - latency_s, with ``latency_s`` the beacon's fixed
pipeline latency (configured; it cannot be observed from one-way traffic). A boot clock that
jumps back (a beacon reboot) restarts the estimate.

Velocities arrive in NED cm/s and leave in ENU m/s: (ve, vn, vu) = (vy, vx, -vz) / 100.
"""

from __future__ import annotations

import contextlib
import math
import os
import queue
import select
import socket
import termios
import threading
import time
from collections import Counter, deque
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

from flightctl.beacon.geodesy import DEFAULT_ORIGIN, GeoOrigin
from flightctl.beacon.mavlink import (
    GPS_FIX_TYPE_3D,
    MAV_AUTOPILOT_INVALID,
    MAV_COMP_ID_MISSIONPLANNER,
    MAV_FRAME_BODY_FRD,
    MAV_FRAME_LOCAL_NED,
    MAV_STATE_ACTIVE,
    MAV_TYPE_GCS,
    Encoder,
    new_parser,
)
from flightctl.beacon.signing import SignatureVerifier
from flightctl.errors import ConfigError
from flightctl.types import PlatformFix

OFFSET_WINDOW = 50
PLATFORM_FRAMES = ("global", "local")
GLOBAL_MESSAGES = frozenset({"GLOBAL_POSITION_INT", "FOLLOW_TARGET"})
LOCAL_MESSAGES = frozenset({"LOCAL_POSITION_NED", "ODOMETRY", "ATT_POS_MOCAP"})
REBOOT_BACKSTEP_S = 1.0
ALARM_INTERVAL_S = 1.0
MAX_DATAGRAM = 2048
GCS_SYSID = 255
BAUD_RATES = {9600: termios.B9600, 19200: termios.B19200, 38400: termios.B38400,
              57600: termios.B57600, 115200: termios.B115200, 230400: termios.B230400,
              460800: termios.B460800, 921600: termios.B921600}


@dataclass(frozen=True)
class BridgeConfig:
    """How to read the beacon. ``listen``: ``udpin:HOST:PORT`` (port 0 picks a free one) or
    ``serial:DEVICE[:BAUD]``. ``key``: the 32-byte signing key; None only with ``insecure``."""

    listen: str
    key: bytes | None = None
    insecure: bool = False
    origin: GeoOrigin = DEFAULT_ORIGIN
    sysid: int | None = None
    latency_s: float = 0.05
    stale_s: float = 0.5
    min_fix_type: int = GPS_FIX_TYPE_3D
    gcs_heartbeat_hz: float = 1.0
    frame: str = "global"   # or "local" (module docstring)

    def __post_init__(self) -> None:
        if self.frame not in PLATFORM_FRAMES:
            raise ConfigError(f"platform frame must be one of {', '.join(PLATFORM_FRAMES)}, "
                              f"got {self.frame!r}")


@dataclass(frozen=True)
class BeaconFix:
    """One accepted platform fix: ENU position [m] and velocity [m/s] at the configured origin,
    measured at ``t_s`` on the loop clock."""

    t_s: float
    pos: tuple[float, float, float]
    vel: tuple[float, float, float]
    fix_type: int
    sysid: int
    time_boot_ms: int
    h_acc_m: float | None


class _ClockMapper:
    """Beacon boot time to local time (module docstring)."""

    def __init__(self) -> None:
        self.offsets: deque[float] = deque(maxlen=OFFSET_WINDOW)
        self.last_boot_s: float | None = None

    def local_time(self, boot_s: float, rx_s: float) -> float:
        if self.last_boot_s is not None and boot_s < self.last_boot_s - REBOOT_BACKSTEP_S:
            self.offsets.clear()
        self.last_boot_s = boot_s
        self.offsets.append(rx_s - boot_s)
        return boot_s + min(self.offsets)


def parse_listen(text: str) -> tuple[str, str, int]:
    """('udp', host, port) or ('serial', device, baud) from a connection string."""
    kind, _, rest = text.partition(":")
    if kind in ("udpin", "udp"):
        host, _, port = rest.rpartition(":")
        if not host or not port.isdigit() or int(port) > 65535:
            raise ConfigError(f"--listen: expected udpin:HOST:PORT, got {text!r}")
        return "udp", host, int(port)
    if kind == "serial":
        device, _, baud = rest.partition(":")
        rate = int(baud) if baud.isdigit() else 57600
        if not device or rate not in BAUD_RATES:
            raise ConfigError(f"--listen: expected serial:DEVICE[:BAUD] with BAUD one of "
                              f"{sorted(BAUD_RATES)}, got {text!r}")
        return "serial", device, rate
    raise ConfigError(f"--listen: unknown connection {text!r} (udpin:HOST:PORT or "
                      f"serial:DEVICE[:BAUD])")


class BeaconBridge:
    """A background reader of the beacon link (one thread); ``latest()`` gives the flight loop
    the newest fix, ``fixes`` queues every accepted fix, ``stats()`` counts what was accepted
    and rejected by reason, and ``drain_events()`` hands alarms to the log."""

    def __init__(self, cfg: BridgeConfig, to_loop_time: Callable[[float], float] = lambda m: m,
                 clock: Callable[[], float] = time.monotonic) -> None:
        if cfg.key is None and not cfg.insecure:
            raise ConfigError("beacon: signing is required; give a key file (flightctl keygen "
                              "makes one) or --insecure to accept unsigned traffic")
        self.cfg, self.to_loop_time, self.clock = cfg, to_loop_time, clock
        self.verifier = SignatureVerifier(cfg.key) if cfg.key is not None else None
        self.encoder = Encoder(GCS_SYSID, MAV_COMP_ID_MISSIONPLANNER, cfg.key, link_id=1)
        self.rejected: Counter[str] = Counter()
        self.messages: Counter[str] = Counter()
        self.accepted = 0
        self.datagrams = 0
        self.fixes: queue.Queue[BeaconFix] = queue.Queue(maxsize=10_000)
        self.sysid = cfg.sysid
        self._clocks: dict[int, _ClockMapper] = {}
        self._last_boot_ms: dict[int, int] = {}
        self._fix_type: dict[int, tuple[int, float | None]] = {}
        self._mocap_last: dict[int, tuple[int, tuple[float, ...]]] = {}   # ATT_POS_MOCAP
        self._heartbeat_s: dict[int, float] = {}
        self._follow: dict[int, bool] = {}
        self._latest: PlatformFix | None = None
        self._events: list[tuple[float, str, dict[str, Any]]] = []
        self._alarm_s: dict[str, float] = {}
        self._lock = threading.Lock()
        self._stop = threading.Event()
        self._peer: tuple[str, int] | None = None
        self._next_heartbeat = 0.0
        kind, where, num = parse_listen(cfg.listen)
        self._serial_fd: int | None = None
        self._sock: socket.socket | None = None
        self._serial_parser: Any = None
        if kind == "udp":
            self._sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
            with contextlib.suppress(OSError):  # room for a burst while the thread is busy
                self._sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 1 << 20)
            try:
                self._sock.bind((where, num))  # no SO_REUSEADDR: a second reader must fail
            except OSError as exc:
                self._sock.close()
                raise ConfigError(f"--listen {cfg.listen}: cannot bind: {exc.strerror}") from exc
            self.address: tuple[str, int] = self._sock.getsockname()
        else:
            self._serial_fd = _open_serial(where, num)
            self._serial_parser = new_parser()
            self.address = (where, num)
        self._thread = threading.Thread(target=self._run, name="beacon-bridge", daemon=True)

    # ---- life cycle -------------------------------------------------------------------
    def start(self) -> BeaconBridge:
        self._thread.start()
        return self

    def close(self) -> None:
        """Stop the reader and release the port (idempotent)."""
        self._stop.set()
        if self._thread.is_alive():
            self._thread.join(timeout=2.0)
        if self._sock is not None:
            self._sock.close()
        if self._serial_fd is not None:
            os.close(self._serial_fd)
            self._serial_fd = None

    def __enter__(self) -> BeaconBridge:
        return self.start()

    def __exit__(self, *exc: object) -> None:
        self.close()

    def _run(self) -> None:
        fd = self._sock.fileno() if self._sock is not None else self._serial_fd
        assert fd is not None
        while not self._stop.is_set():
            try:
                ready, _, _ = select.select([fd], [], [], 0.1)
            except (OSError, ValueError):
                return
            if ready:
                try:
                    if self._sock is not None:
                        data, peer = self._sock.recvfrom(MAX_DATAGRAM)
                        self._peer = peer
                        self.handle_datagram(data, self.clock())
                    else:
                        assert self._serial_fd is not None
                        self.handle_stream(os.read(self._serial_fd, 4096), self.clock())
                except OSError:
                    return
            self._maybe_heartbeat()

    def _maybe_heartbeat(self) -> None:
        """A signed GCS heartbeat to the beacon's address at ``gcs_heartbeat_hz``."""
        now = self.clock()
        if self._sock is None or self._peer is None or now < self._next_heartbeat or \
                self.cfg.gcs_heartbeat_hz <= 0:
            return
        self._next_heartbeat = now + 1.0 / self.cfg.gcs_heartbeat_hz
        msg = self.encoder.mav.heartbeat_encode(MAV_TYPE_GCS, MAV_AUTOPILOT_INVALID, 0, 0,
                                                MAV_STATE_ACTIVE)
        with contextlib.suppress(OSError):  # the beacon may be gone; reading goes on
            self._sock.sendto(self.encoder.encode(msg), self._peer)

    # ---- parsing ----------------------------------------------------------------------
    def handle_datagram(self, data: bytes, rx_s: float) -> None:
        """One UDP datagram: whole frames, parsed from a fresh state so that junk cannot
        swallow the start of the next datagram."""
        with self._lock:
            self.datagrams += 1
        parser = new_parser()
        msgs = parser.parse_buffer(data) or []
        junk = parser.buf_len() > 0 or not data   # an empty datagram is no frame either
        for m in msgs:
            if _is_junk(m):
                junk = True
            else:
                self._handle_frame(m, rx_s)
        if junk:
            self._reject("malformed", None)

    def handle_stream(self, data: bytes, rx_s: float) -> None:
        """Bytes from a serial stream (frames may span reads)."""
        for m in self._serial_parser.parse_buffer(data) or []:
            if _is_junk(m):
                self._reject("malformed", None)
            else:
                self._handle_frame(m, rx_s)

    def _handle_frame(self, m: Any, rx_s: float) -> None:
        frame = bytes(m.get_msgbuf())
        src = m.get_srcSystem()
        if self.verifier is not None:
            reason = self.verifier.check(frame, src, m.get_srcComponent())
            if reason is not None and not (reason == "unsigned" and self.cfg.insecure):
                self._reject(reason, src)
                return
        if self.sysid is not None and src != self.sysid:
            self._reject("wrong_source", src)
            return
        kind = m.get_type()
        with self._lock:
            self.messages[kind] += 1
        if kind in (LOCAL_MESSAGES if self.cfg.frame == "global" else GLOBAL_MESSAGES):
            return   # the other frame's position: counted only
        if kind in LOCAL_MESSAGES:
            self._local_message(kind, m, src, rx_s)
        elif kind == "HEARTBEAT":
            self._heartbeat_s[src] = rx_s
        elif kind == "GPS_RAW_INT":
            h_acc = m.h_acc / 1000.0 if getattr(m, "h_acc", 0) else None
            self._fix_type[src] = (int(m.fix_type), h_acc)
        elif kind == "FOLLOW_TARGET":
            self._follow[src] = True
            if not m.est_capabilities & 0b01:
                self._reject("invalid_fix", src)
                return
            vel = (m.vel[1], m.vel[0], -m.vel[2]) if m.est_capabilities & 0b10 else None
            self._position(src, rx_s, m.timestamp, m.lat, m.lon, m.alt, vel)
        elif kind == "GLOBAL_POSITION_INT" and not self._follow.get(src):
            self._position(src, rx_s, m.time_boot_ms, m.lat, m.lon, m.alt / 1000.0,
                           (m.vy / 100.0, m.vx / 100.0, -m.vz / 100.0))

    def _local_message(self, kind: str, m: Any, src: int, rx_s: float) -> None:
        """A local-frame position (module docstring) to NED position and velocity."""
        if kind == "LOCAL_POSITION_NED":
            self._local(src, rx_s, m.time_boot_ms, (m.x, m.y, m.z), (m.vx, m.vy, m.vz))
            return
        boot_ms = m.time_usec // 1000
        if kind == "ODOMETRY":
            if m.frame_id != MAV_FRAME_LOCAL_NED or m.child_frame_id not in (
                    MAV_FRAME_LOCAL_NED, MAV_FRAME_BODY_FRD):
                self._reject("unsupported_frame", src)
                return
            vel = (m.vx, m.vy, m.vz)
            if m.child_frame_id == MAV_FRAME_BODY_FRD:
                vel = rotate_by_quaternion(tuple(m.q), vel)
            self._local(src, rx_s, boot_ms, (m.x, m.y, m.z), vel)
            return
        pos = (m.x, m.y, m.z)   # ATT_POS_MOCAP
        last, self._mocap_last[src] = self._mocap_last.get(src), (boot_ms, pos)
        if last is None or boot_ms <= last[0]:
            return   # a velocity needs two positions
        dt = (boot_ms - last[0]) / 1000.0
        self._local(src, rx_s, boot_ms, pos, tuple((a - b) / dt for a, b in zip(pos, last[1],
                                                                                 strict=True)))

    def _local(self, src: int, rx_s: float, boot_ms: int, ned: tuple[float, ...],
               ned_vel: tuple[float, ...]) -> None:
        if not all(math.isfinite(v) for v in (*ned, *ned_vel)):
            self._reject("invalid_fix", src)
            return
        self._accept(src, rx_s, int(boot_ms), (float(ned[1]), float(ned[0]), -float(ned[2])),
                     (float(ned_vel[1]), float(ned_vel[0]), -float(ned_vel[2])), None, None)

    def _position(self, src: int, rx_s: float, boot_ms: int, lat_e7: int, lon_e7: int,
                  alt_m: float, vel: tuple[float, float, float] | None) -> None:
        """A position fix (GLOBAL_POSITION_INT, or FOLLOW_TARGET once a source sends it, as
        ArduPilot's follow mode does), velocity already ENU [m/s]."""
        lat, lon = lat_e7 * 1e-7, lon_e7 * 1e-7
        if vel is None or (lat_e7 == 0 and lon_e7 == 0) or \
                not (-90 <= lat <= 90 and -180 <= lon <= 180) or \
                not all(math.isfinite(v) for v in (alt_m, *vel)):
            self._reject("invalid_fix", src)
            return
        fix_type, h_acc = self._fix_type.get(src, (None, None))
        if fix_type is not None and fix_type < self.cfg.min_fix_type:
            self._reject("no_fix", src)
            return
        self._accept(src, rx_s, boot_ms, self.cfg.origin.to_enu(lat, lon, alt_m), vel,
                     fix_type, h_acc)

    def _accept(self, src: int, rx_s: float, boot_ms: int, enu: tuple[float, float, float],
                vel: tuple[float, float, float], fix_type: int | None,
                h_acc: float | None) -> None:
        """A position fix in ENU [m] with ENU velocity [m/s]: ordered, fresh, then latest."""
        last = self._last_boot_ms.get(src)
        boot_s = boot_ms / 1000.0
        rebooted = last is not None and boot_s < last / 1000.0 - REBOOT_BACKSTEP_S
        if last is not None and boot_ms <= last and not rebooted:
            self._reject("out_of_order", src)
            return
        t_local = self._clocks.setdefault(src, _ClockMapper()).local_time(boot_s, rx_s)
        t_meas = t_local - self.cfg.latency_s
        if rx_s - t_meas > self.cfg.stale_s:
            self._reject("stale_fix", src)
            return
        self._last_boot_ms[src] = boot_ms
        if self.sysid is None:
            self.sysid = src
            self._event(rx_s, "beacon_source", {"sysid": src})
        fix = BeaconFix(self.to_loop_time(t_meas), enu, vel,
                        fix_type if fix_type is not None else -1, src, int(boot_ms), h_acc)
        with self._lock:
            self.accepted += 1
            self._latest = PlatformFix(self.accepted, fix.t_s, fix.pos, fix.vel)
        # Nobody drains the queue in flight (the loop reads latest()): drop when full.
        with contextlib.suppress(queue.Full):
            self.fixes.put_nowait(fix)

    # ---- accounting -------------------------------------------------------------------
    def _reject(self, reason: str, src: int | None) -> None:
        with self._lock:
            self.rejected[reason] += 1
            count = self.rejected[reason]
        now = self.clock()
        if now - self._alarm_s.get(reason, -math.inf) >= ALARM_INTERVAL_S:
            self._alarm_s[reason] = now
            self._event(now, "beacon_rejected", {"reason": reason, "count": count,
                                                 "sysid": src})

    def _event(self, t: float, kind: str, data: dict[str, Any]) -> None:
        with self._lock:
            self._events.append((t, kind, data))
            del self._events[:-1000]

    def drain_events(self) -> list[tuple[float, str, dict[str, Any]]]:
        """Alarms since the last call: (monotonic time, kind, data)."""
        with self._lock:
            out, self._events = self._events, []
        return out

    def latest(self) -> PlatformFix | None:
        with self._lock:
            return self._latest

    def heartbeat_age_s(self) -> float:
        """Seconds since the selected beacon's last verified HEARTBEAT (inf if none)."""
        if self.sysid is None or self.sysid not in self._heartbeat_s:
            return math.inf
        return self.clock() - self._heartbeat_s[self.sysid]

    def stats(self) -> dict[str, Any]:
        with self._lock:
            return {"accepted": self.accepted, "rejected": dict(sorted(self.rejected.items())),
                    "messages": dict(sorted(self.messages.items())),
                    "datagrams": self.datagrams}


def rotate_by_quaternion(q: tuple[float, ...], v: tuple[float, ...]
                         ) -> tuple[float, float, float]:
    """v (body) in the parent frame: R(q) v with q = (w, x, y, z) (MAVLink's order),
    R = I + 2 w [u]x + 2 [u]x^2, u = (x, y, z)."""
    w, x, y, z = q
    vx, vy, vz = v
    # t = 2 u x v; v' = v + w t + u x t
    tx, ty, tz = 2 * (y * vz - z * vy), 2 * (z * vx - x * vz), 2 * (x * vy - y * vx)
    return (vx + w * tx + (y * tz - z * ty), vy + w * ty + (z * tx - x * tz),
            vz + w * tz + (x * ty - y * tx))


def _is_junk(m: Any) -> bool:
    """Bytes that are no frame of a known message (bad prefix/length/CRC, unknown id)."""
    kind = m.get_type()
    return bool(kind == "BAD_DATA" or kind.startswith("UNKNOWN"))


def _open_serial(device: str, baud: int) -> int:
    """Open a serial device raw at ``baud`` (8N1, no flow control) with termios."""
    try:
        fd = os.open(device, os.O_RDWR | os.O_NOCTTY | os.O_NONBLOCK)
    except OSError as exc:
        raise ConfigError(f"--listen serial:{device}: cannot open: {exc.strerror}") from exc
    try:
        attrs = termios.tcgetattr(fd)
        attrs[0] = 0                                  # iflag: no input processing
        attrs[1] = 0                                  # oflag
        attrs[2] = termios.CS8 | termios.CREAD | termios.CLOCAL
        attrs[3] = 0                                  # lflag: raw
        attrs[4] = attrs[5] = BAUD_RATES[baud]
        termios.tcsetattr(fd, termios.TCSANOW, attrs)
    except termios.error as exc:
        os.close(fd)
        raise ConfigError(f"--listen serial:{device}: not a serial device: {exc}") from exc
    return fd
