"""The beacon bridge: reads the platform source's MAVLink, verifies it, and turns each accepted
position into a :class:`BeaconFix` (local ENU, loop-clock measurement time, fix quality).

Frames decode in the ``ardupilotmega`` dialect (a superset of PX4's ``common``). Per frame, in
order (the first failing check names the rejection):

- ``malformed``: bytes that are not a MAVLink frame (bad prefix, length, CRC); counted once per
  datagram however many pieces it breaks into. Whole frames of a message id the dialect does
  not know are counted apart (``ignored``: ``unknown_message``), without an alarm;
- ``other_system`` (``ignored``, no alarm, one ``beacon_other_system`` event per system): a
  system other than the selected source (``sysid``; by default the first system whose verified
  position or autopilot heartbeat arrives); its frames are not verified, since nothing of them
  is used;
- the signature (:mod:`flightctl.beacon.signing`): ``mavlink1``, ``unsigned``,
  ``bad_signature``, ``future_timestamp``, ``replay``, ``stale_timestamp`` (unsigned frames
  pass only with ``insecure``);
- positions, in the frame ``BridgeConfig.frame`` names (messages of the other frame are only
  counted):
  - ``global``: GLOBAL_POSITION_INT, or FOLLOW_TARGET (float velocity) once a source sends
    that, after which its GLOBAL_POSITION_INT is only counted; ENU at ``origin``;
  - ``local``: a rover autopilot's own local NED frame (its EKF origin; motion capture or
    odometry indoors): LOCAL_POSITION_NED, ODOMETRY (pose in LOCAL_NED, velocity in LOCAL_NED
    or BODY_FRD, rotated to NED by the pose's quaternion), ATT_POS_MOCAP (no velocity: the
    difference of the source's last two positions over their times, which is the velocity
    half an interval earlier: stream it at 100 Hz); ENU = (y, x, -z);
- for positions: ``invalid_fix`` (out of range, not finite), ``no_fix`` (lat = lon = 0, or
  the fix quality of :mod:`flightctl.beacon.quality`: less than a 3D fix, the estimator without
  an absolute position), ``out_of_order`` (not newer than the last: a duplicate, a late
  packet, or a clock that went back and is not yet known to have rebooted), ``stale_fix``
  (measured longer before it arrived than the link's jitter explains);
  :mod:`flightctl.beacon.timing` has the clock.

Each accepted GPS fix says whether it is landing grade (RTK fixed by default) and, when not,
why; a ``platform_fix_quality`` event marks each change. The mission does not descend on a fix
that is not (:class:`flightctl.types.PlatformFix` ``landing_ok``).

What the bridge sends: a signed HEARTBEAT at ``heartbeat_hz`` as an onboard controller
(MAV_TYPE_ONBOARD_CONTROLLER, autopilot invalid) with its own system id (``own_sysid``, 245 by
default: not 255, the GCS id ArduPilot's GCS failsafe follows, and not a GCS type, which PX4's
counts), and to an autopilot the stream requests of :mod:`flightctl.beacon.streams`.

Measurement time: t_meas = t_local - ``latency_s``, with t_local from the source's boot clock
(:mod:`flightctl.beacon.timing`) and ``latency_s`` the source's fixed pipeline latency
(configured; it cannot be observed from one-way traffic).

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
from collections import Counter
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

from flightctl.beacon.geodesy import DEFAULT_ORIGIN, GeoOrigin
from flightctl.beacon.mavlink import (
    MAV_AUTOPILOT_INVALID,
    MAV_COMP_ID_ONBOARD_COMPUTER,
    MAV_FRAME_BODY_FRD,
    MAV_FRAME_LOCAL_NED,
    MAV_STATE_ACTIVE,
    MAV_TYPE_ONBOARD_CONTROLLER,
    Encoder,
    new_parser,
)
from flightctl.beacon.quality import FixQuality, Judgement, QualityConfig
from flightctl.beacon.signing import SignatureVerifier, SigningState
from flightctl.beacon.streams import StreamRequester
from flightctl.beacon.timing import BootClock
from flightctl.errors import ConfigError
from flightctl.types import PlatformFix

PLATFORM_FRAMES = ("global", "local")
GLOBAL_MESSAGES = frozenset({"GLOBAL_POSITION_INT", "FOLLOW_TARGET"})
LOCAL_MESSAGES = frozenset({"LOCAL_POSITION_NED", "ODOMETRY", "ATT_POS_MOCAP"})
ALARM_INTERVAL_S = 1.0
MAX_DATAGRAM = 2048
DEFAULT_OWN_SYSID = 245
BAUD_RATES = {9600: termios.B9600, 19200: termios.B19200, 38400: termios.B38400,
              57600: termios.B57600, 115200: termios.B115200, 230400: termios.B230400,
              460800: termios.B460800, 921600: termios.B921600}
LOCAL_JUDGEMENT = Judgement(None, True, "local frame", None, None)
"""A local-frame source (mocap, odometry) reports no GPS quality: every fix is taken as is."""

REJECTION_HINTS = {
    "malformed": "bytes that are no MAVLink frame: a wrong baud rate, or another protocol",
    "mavlink1": "the source speaks MAVLink 1, which cannot be signed: set its port to MAVLink 2 "
                "(ArduPilot: SERIALn_PROTOCOL 2; PX4: MAV_n_PROTO 2... or MAVLink 2 forced)",
    "unsigned": "the source does not sign: set its signing key (the same 32 bytes as "
                "--key-file) or, on a bench only, pass --insecure",
    "bad_signature": "signed with another key: the source and --key-file differ",
    "future_timestamp": "the source's signing clock is ahead of ours by over a minute",
    "replay": "signed frames seen before, sent again",
    "stale_timestamp": "the source's signing clock is over a minute behind ours (ArduPilot "
                       "signs from a saved clock until GPS time: it catches up from our "
                       "signed heartbeats, or at GPS lock)",
    "no_fix": "the source has no position fix (no GPS, less than 3D, or its estimator has no "
              "absolute position)",
    "out_of_order": "fixes that arrived late, after newer ones (or a rebooted source's "
                    "first, until its new clock carries on)",
    "stale_fix": "fixes measured too long before they arrived",
    "invalid_fix": "positions out of range or not finite",
    "unsupported_frame": "ODOMETRY in a frame other than LOCAL_NED / BODY_FRD",
}
"""What each rejection means at the bench (``flightctl beacon monitor`` prints them)."""


@dataclass(frozen=True)
class BridgeConfig:
    """How to read the platform source. ``listen``: ``udpin:HOST:PORT`` (port 0 picks a free
    one) or ``serial:DEVICE[:BAUD]``. ``key``: the 32-byte signing key; None only with
    ``insecure``. ``signing_state``: the file the signing streams persist in (beside the key
    file; None keeps them in memory only). ``stream_hz``: the position rate asked of an
    autopilot (0: ask nothing)."""

    listen: str
    key: bytes | None = None
    insecure: bool = False
    origin: GeoOrigin = DEFAULT_ORIGIN
    sysid: int | None = None
    latency_s: float = 0.05
    stale_s: float = 0.5
    quality: QualityConfig = field(default_factory=QualityConfig)
    heartbeat_hz: float = 1.0
    frame: str = "global"   # or "local" (module docstring)
    own_sysid: int = DEFAULT_OWN_SYSID
    own_compid: int = MAV_COMP_ID_ONBOARD_COMPUTER
    stream_hz: float = 10.0
    signing_state: str | None = None

    def __post_init__(self) -> None:
        if self.frame not in PLATFORM_FRAMES:
            raise ConfigError(f"platform frame must be one of {', '.join(PLATFORM_FRAMES)}, "
                              f"got {self.frame!r}")
        if not 1 <= self.own_sysid <= 255 or not 0 <= self.own_compid <= 255:
            raise ConfigError(f"own system/component id must be 1-255/0-255, got "
                              f"{self.own_sysid}/{self.own_compid}")
        if self.sysid is not None and self.sysid == self.own_sysid:
            raise ConfigError(f"--sysid {self.sysid}: that is the bridge's own system id")


@dataclass(frozen=True)
class BeaconFix:
    """One accepted platform fix: ENU position [m] and velocity [m/s] at the configured origin,
    measured at ``t_s`` on the loop clock; its quality (``landing_ok``, ``why``)."""

    t_s: float
    pos: tuple[float, float, float]
    vel: tuple[float, float, float]
    fix_type: int
    sysid: int
    time_boot_ms: int
    h_acc_m: float | None
    landing_ok: bool = True
    why: str = ""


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
    """A background reader of the platform link (one thread); ``latest()`` gives the flight
    loop the newest fix, ``fixes`` queues every accepted fix, ``stats()`` counts what was
    accepted, rejected and ignored by reason, and ``drain_events()`` hands alarms to the log."""

    def __init__(self, cfg: BridgeConfig, to_loop_time: Callable[[float], float] = lambda m: m,
                 clock: Callable[[], float] = time.monotonic) -> None:
        if cfg.key is None and not cfg.insecure:
            raise ConfigError("beacon: signing is required; give a key file (flightctl keygen "
                              "makes one) or --insecure to accept unsigned traffic")
        self.cfg, self.to_loop_time, self.clock = cfg, to_loop_time, clock
        self.verifier = SignatureVerifier(
            cfg.key, state=SigningState(cfg.signing_state) if cfg.signing_state else None) \
            if cfg.key is not None else None
        self.encoder = Encoder(cfg.own_sysid, cfg.own_compid, cfg.key, link_id=1)
        self.quality = FixQuality(cfg.quality)
        self.streams = StreamRequester(cfg.frame, cfg.stream_hz)
        self.rejected: Counter[str] = Counter()
        self.ignored: Counter[str] = Counter()
        self.messages: Counter[str] = Counter()
        self.accepted = 0
        self.datagrams = 0
        self.fixes: queue.Queue[BeaconFix] = queue.Queue(maxsize=10_000)
        self.sysid = cfg.sysid
        self._clocks: dict[int, BootClock] = {}
        self._last_rx: dict[int, float] = {}
        self._mocap_last: dict[int, tuple[int, tuple[float, ...]]] = {}   # ATT_POS_MOCAP
        self._heartbeat_s: dict[int, float] = {}
        self._follow: dict[int, bool] = {}
        self._others: set[int] = set()
        self._landing: tuple[bool, str] | None = None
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
        """Stop the reader, keep the signing state, release the port (idempotent)."""
        self._stop.set()
        if self._thread.is_alive():
            self._thread.join(timeout=2.0)
        if self.verifier is not None:
            self.verifier.save(force=True)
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
            self.service(self.clock())

    def service(self, now: float) -> None:
        """Send what is due: the heartbeat at ``heartbeat_hz``, the stream requests."""
        out = []
        if self.cfg.heartbeat_hz > 0 and now >= self._next_heartbeat:
            self._next_heartbeat = now + 1.0 / self.cfg.heartbeat_hz
            out.append(self.encoder.mav.heartbeat_encode(
                MAV_TYPE_ONBOARD_CONTROLLER, MAV_AUTOPILOT_INVALID, 0, 0, MAV_STATE_ACTIVE))
        out += self.streams.poll(self.encoder.mav, now)
        for msg in out:
            self._send(self.encoder.encode(msg))

    def _send(self, frame: bytes) -> None:
        with contextlib.suppress(OSError):  # the source may be gone; reading goes on
            if self._sock is not None and self._peer is not None:
                self._sock.sendto(frame, self._peer)
            elif self._serial_fd is not None:
                os.write(self._serial_fd, frame)

    # ---- parsing ----------------------------------------------------------------------
    def handle_datagram(self, data: bytes, rx_s: float) -> None:
        """One UDP datagram: whole frames, parsed from a fresh state so that junk cannot
        swallow the start of the next datagram."""
        with self._lock:
            self.datagrams += 1
        parser = new_parser()
        msgs = parser.parse_buffer(data) or []
        junk = parser.buf_len() > 0 or not data   # an empty datagram is no frame either
        unknown = [m for m in msgs if _is_unknown(m)]
        junk = junk or any(m.get_type() == "BAD_DATA" for m in msgs)
        for m in msgs:
            if m.get_type() != "BAD_DATA" and not _is_unknown(m):
                self._handle_frame(m, rx_s)
        if junk:
            self._reject("malformed", None)
        elif unknown:
            self._ignore("unknown_message", len(unknown))

    def handle_stream(self, data: bytes, rx_s: float) -> None:
        """Bytes from a serial stream (frames may span reads)."""
        for m in self._serial_parser.parse_buffer(data) or []:
            if m.get_type() == "BAD_DATA":
                self._reject("malformed", None)
            elif _is_unknown(m):
                self._ignore("unknown_message", 1)
            else:
                self._handle_frame(m, rx_s)

    def _handle_frame(self, m: Any, rx_s: float) -> None:
        src = m.get_srcSystem()
        if self.sysid is not None and src != self.sysid:
            self._other_system(src, rx_s)
            return
        if self.verifier is not None:
            reason = self.verifier.check(bytes(m.get_msgbuf()), src, m.get_srcComponent())
            if reason is not None and not (reason in ("unsigned", "mavlink1")
                                           and self.cfg.insecure):
                self._reject(reason, src)
                return
        kind = m.get_type()
        with self._lock:
            self.messages[kind] += 1
        if kind in (LOCAL_MESSAGES if self.cfg.frame == "global" else GLOBAL_MESSAGES):
            return   # the other frame's position: counted only
        if kind in LOCAL_MESSAGES or kind in GLOBAL_MESSAGES:
            self.streams.arrived("GLOBAL_POSITION_INT" if kind == "FOLLOW_TARGET" else kind,
                                 rx_s)
        if kind in LOCAL_MESSAGES:
            self._local_message(kind, m, src, rx_s)
        elif kind == "HEARTBEAT":
            self._heartbeat_s[src] = rx_s
            if self.sysid is None and m.autopilot != MAV_AUTOPILOT_INVALID:
                self._select(src, rx_s)   # an autopilot may send no position until asked
            if src == self.sysid:
                self.streams.heartbeat(src, m.get_srcComponent(), m.autopilot, rx_s)
        elif kind == "COMMAND_ACK":
            self.streams.acked(m.command, m.result, rx_s)
        elif kind == "GPS_RAW_INT":
            self.streams.arrived(kind, rx_s)
            self.quality.gps_raw(src, rx_s, m.fix_type, getattr(m, "h_acc", 0),
                                 m.satellites_visible)
        elif kind == "EKF_STATUS_REPORT":
            self.streams.arrived(kind, rx_s)
            self.quality.ekf_status(src, rx_s, m.flags)
        elif kind == "ESTIMATOR_STATUS":
            self.streams.arrived(kind, rx_s)
            self.quality.estimator_status(src, rx_s, m.flags)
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

    def _select(self, src: int, rx_s: float) -> None:
        self.sysid = src
        self._event(rx_s, "beacon_source", {"sysid": src})

    def _other_system(self, src: int, rx_s: float) -> None:
        """A frame of another system: counted apart, one event the first time."""
        self._ignore("other_system", 1)
        if src not in self._others:
            self._others.add(src)
            self._event(rx_s, "beacon_other_system", {"sysid": src, "source": self.sysid})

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
                     (float(ned_vel[1]), float(ned_vel[0]), -float(ned_vel[2])),
                     LOCAL_JUDGEMENT)

    def _position(self, src: int, rx_s: float, boot_ms: int, lat_e7: int, lon_e7: int,
                  alt_m: float, vel: tuple[float, float, float] | None) -> None:
        """A position fix (GLOBAL_POSITION_INT, or FOLLOW_TARGET once a source sends it, as
        ArduPilot's follow mode does), velocity already ENU [m/s]. lat = lon = 0 is what an
        autopilot sends before it has any position: no fix, not a bad one."""
        lat, lon = lat_e7 * 1e-7, lon_e7 * 1e-7
        if lat_e7 == 0 and lon_e7 == 0:
            self._reject("no_fix", src)
            return
        if vel is None or not (-90 <= lat <= 90 and -180 <= lon <= 180) or \
                not all(math.isfinite(v) for v in (alt_m, *vel)):
            self._reject("invalid_fix", src)
            return
        judged = self.quality.judge(src, rx_s)
        if judged.reject is not None:
            self._reject(judged.reject, src)
            return
        self._accept(src, rx_s, boot_ms, self.cfg.origin.to_enu(lat, lon, alt_m), vel, judged)

    def _accept(self, src: int, rx_s: float, boot_ms: int, enu: tuple[float, float, float],
                vel: tuple[float, float, float], judged: Judgement) -> None:
        """A position fix in ENU [m] with ENU velocity [m/s]: ordered, fresh, then latest."""
        clock = self._clocks.setdefault(src, BootClock())
        silent = rx_s - self._last_rx.get(src, rx_s)
        self._last_rx[src] = rx_s
        reboots = clock.reboots
        stale_limit = clock.stale_limit(self.cfg.stale_s)
        reason, t_local = clock.admit(int(boot_ms), rx_s, silent)
        if reason is not None:
            self._reject(reason, src)
            return
        if clock.reboots > reboots:
            self.streams.rebooted(rx_s)
            self._event(rx_s, "beacon_rebooted", {"sysid": src, "time_boot_ms": int(boot_ms)})
        t_meas = t_local - self.cfg.latency_s
        if rx_s - t_meas > stale_limit:
            self._reject("stale_fix", src)
            return
        if self.sysid is None:
            self._select(src, rx_s)
        if self._landing != (judged.landing_ok, judged.why):
            self._landing = (judged.landing_ok, judged.why)
            self._event(rx_s, "platform_fix_quality", {"landing_ok": judged.landing_ok,
                                                       "why": judged.why, "sysid": src})
        fix = BeaconFix(self.to_loop_time(t_meas), enu, vel,
                        judged.fix_type if judged.fix_type is not None else -1, src,
                        int(boot_ms), judged.sigma_m, judged.landing_ok, judged.why)
        with self._lock:
            self.accepted += 1
            self._latest = PlatformFix(self.accepted, fix.t_s, fix.pos, fix.vel,
                                       judged.landing_ok, judged.sigma_m)
        # Nobody drains the queue in flight (the loop reads latest()): drop when full.
        with contextlib.suppress(queue.Full):
            self.fixes.put_nowait(fix)

    # ---- accounting -------------------------------------------------------------------
    def _ignore(self, reason: str, n: int) -> None:
        with self._lock:
            self.ignored[reason] += n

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
        """accepted; rejected and ignored by reason; messages of the source by type;
        datagrams; the stream requests with their measured rates; reboots seen; the fix
        quality of the newest fix."""
        now = self.clock()
        with self._lock:
            return {"accepted": self.accepted, "rejected": dict(sorted(self.rejected.items())),
                    "ignored": dict(sorted(self.ignored.items())),
                    "messages": dict(sorted(self.messages.items())),
                    "datagrams": self.datagrams, "streams": self.streams.describe(now),
                    "reboots": sum(c.reboots for c in self._clocks.values()),
                    "landing_ok": None if self._landing is None else self._landing[0],
                    "fix_quality": None if self._landing is None else self._landing[1]}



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


def _is_unknown(m: Any) -> bool:
    """A whole frame of a message id the dialect does not know (its CRC cannot be checked)."""
    return bool(m.get_type().startswith("UNKNOWN"))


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
