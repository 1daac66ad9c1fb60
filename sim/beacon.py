"""The simulated platform GPS beacon: signed MAVLink 2 over UDP, part of the SITL world or run
alone (``python -m sim.beacon``).

It sends HEARTBEAT at 1 Hz (MAV_TYPE_GPS, autopilot invalid), GLOBAL_POSITION_INT at
``rate_hz`` (default 10 Hz) with a monotonic ``time_boot_ms`` and GPS_RAW_INT at 5 Hz with the
fix type and accuracy. Each fix measures the deck at time t:

    p_meas = p(t) + [n_e, n_n, n_u],  n_e, n_n ~ N(0, sigma_h^2),  n_u ~ N(0, sigma_v^2)
    v_meas = v(t) + N(0, sigma_vel^2) per axis

(default RTK-like: sigma_h 2 cm, sigma_v 4 cm, sigma_vel 2 cm/s), converted to WGS84 at the
configured origin and quantised as MAVLink carries it (1e-7 degrees, mm, cm/s). It leaves the
beacon ``latency_s`` (+ |N(0, jitter_s^2)|) later. A fix is lost with probability ``dropout``;
a glitch (AT_S, METRES) moves the fix nearest AT_S that far east.

:class:`BeaconMeasurer` (noise, dropouts, glitches) is shared with the lock-step runs so they
see the same kind of feed; :class:`SimBeacon` adds the wire.
"""

from __future__ import annotations

import argparse
import contextlib
import heapq
import math
import socket
import sys
import time
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass, field, replace
from typing import Any

import numpy as np

from flightctl.beacon import POSITION_MESSAGES
from flightctl.beacon.geodesy import DEFAULT_ORIGIN, GeoOrigin
from flightctl.beacon.mavlink import (
    MAV_AUTOPILOT_INVALID,
    MAV_COMP_ID_GPS,
    MAV_FRAME_BODY_FRD,
    MAV_FRAME_LOCAL_NED,
    MAV_STATE_ACTIVE,
    MAV_TYPE_GPS,
    UNKNOWN_HEADING,
    Encoder,
)
from flightctl.cli_types import OneLineParser, integer, number
from flightctl.types import PlatformFix

Truth = Callable[[float], tuple[np.ndarray, np.ndarray]]
"""t [s] -> (deck position [m], velocity [m/s]), world ENU."""


@dataclass(frozen=True)
class BeaconConfig:
    rate_hz: float = 10.0
    raw_rate_hz: float = 5.0
    heartbeat_hz: float = 1.0
    sigma_h_m: float = 0.02
    sigma_v_m: float = 0.04
    sigma_vel_mps: float = 0.02
    latency_s: float = 0.05
    jitter_s: float = 0.0
    dropout: float = 0.0
    glitches: tuple[tuple[float, float], ...] = ()
    # A constant offset of every fix [m], world ENU (GNSS heights are often biased by
    # centimetres; lock-step only, the wire beacon sends what it measures).
    bias_m: tuple[float, float, float] = (0.0, 0.0, 0.0)
    origin: GeoOrigin = DEFAULT_ORIGIN
    sysid: int = 42
    compid: int = MAV_COMP_ID_GPS
    link_id: int = 0
    fix_type: int = 6                    # RTK fixed
    satellites: int = 18
    boot_offset_s: float = 37.5          # the beacon was up before the world started
    follow_target: bool = False          # FOLLOW_TARGET per fix (float velocity), and
    gpi_rate_hz: float = 10.0            # then GLOBAL_POSITION_INT only at this rate
    # The position message: GLOBAL_POSITION_INT (with GPS_RAW_INT; WGS84 at the origin) or a
    # rover autopilot's local NED one (LOCAL_POSITION_NED, ODOMETRY with body-FRD velocity,
    # ATT_POS_MOCAP), its frame the world's ENU: (x, y, z) = (north, east, -up).
    message: str = "global_position_int"
    seed: int = 0





@dataclass(frozen=True)
class Measurement:
    t_s: float
    pos: np.ndarray
    vel: np.ndarray
    glitch: bool = False


@dataclass
class BeaconMeasurer:
    """Noisy fixes of the truth at the beacon's rate (module docstring)."""

    cfg: BeaconConfig
    truth: Truth
    rng: np.random.Generator = field(default_factory=lambda: np.random.default_rng(0))
    next_s: float = 0.0
    dropped: int = 0
    glitched: int = 0

    def __post_init__(self) -> None:
        self._glitches = sorted(self.cfg.glitches)

    @property
    def glitches_pending(self) -> list[tuple[float, float]]:
        """The glitches still to come, (at_s, metres east), sorted (a fault may add one)."""
        return self._glitches

    def due(self, t_s: float) -> list[Measurement]:
        """Every fix measured up to ``t_s`` (none lost to dropouts)."""
        out = []
        period = 1.0 / self.cfg.rate_hz
        while self.next_s <= t_s + 1e-9:
            t = self.next_s
            self.next_s = t + period
            c = self.cfg
            pos, vel = self.truth(t)
            noise = self.rng.normal(0.0, 1.0, 6)
            pos = np.asarray(pos, float) + noise[:3] * [c.sigma_h_m, c.sigma_h_m, c.sigma_v_m] \
                + np.asarray(c.bias_m, float)
            vel = np.asarray(vel, float) + noise[3:] * c.sigma_vel_mps
            lost = self.rng.random() < c.dropout
            glitch = False
            while self._glitches and self._glitches[0][0] < t + period / 2:
                pos = pos + np.array([self._glitches.pop(0)[1], 0.0, 0.0])
                glitch = True
            if lost:
                self.dropped += 1
                continue
            self.glitched += glitch
            out.append(Measurement(t, pos, vel, glitch))
        return out

    def delay(self) -> float:
        j = abs(self.rng.normal(0.0, self.cfg.jitter_s)) if self.cfg.jitter_s > 0 else 0.0
        return self.cfg.latency_s + j


class DelayedFixFeed:
    """The beacon for lock-step runs: the same measurements, delivered ``latency`` later and
    stamped, as the bridge does, with arrival time minus the assumed latency (equal to the
    measurement time when the latency is what the ground station assumes). No wire, so no
    1e-7 degree quantisation (about 1 cm, 0.3 cm rms)."""

    def __init__(self, cfg: BeaconConfig, truth: Truth, assumed_latency_s: float | None = None
                 ) -> None:
        self.measurer = BeaconMeasurer(cfg, truth, np.random.default_rng(cfg.seed))
        self.assumed = cfg.latency_s if assumed_latency_s is None else assumed_latency_s
        self._pending: list[tuple[float, int, Measurement]] = []
        self._n = 0
        self.fix: PlatformFix | None = None
        self.delivered: list[Measurement] = []

    def advance(self, t_s: float) -> None:
        for m in self.measurer.due(t_s):
            heapq.heappush(self._pending, (m.t_s + self.measurer.delay(), self._n, m))
            self._n += 1
        while self._pending and self._pending[0][0] <= t_s + 1e-9:
            arrival, seq, m = heapq.heappop(self._pending)
            self.delivered.append(m)
            self.fix = PlatformFix(seq + 1, arrival - self.assumed,
                                   tuple(float(v) for v in m.pos),  # type: ignore[arg-type]
                                   tuple(float(v) for v in m.vel))  # type: ignore[arg-type]

    def latest(self) -> PlatformFix | None:
        return self.fix


class SimBeacon:
    """Encodes and schedules the beacon's frames; ``service(t, sock)`` sends what is due and
    returns when it next needs to run (world time [s])."""

    def __init__(self, cfg: BeaconConfig, truth: Truth, target: tuple[str, int],
                 key: bytes | None) -> None:
        self.cfg, self.target = cfg, target
        self.measurer = BeaconMeasurer(cfg, truth, np.random.default_rng(cfg.seed))
        self.encoder = Encoder(cfg.sysid, cfg.compid, key, cfg.link_id)
        self._queue: list[tuple[float, int, Any]] = []
        self._n = 0
        self._next_raw = 0.0
        self._next_gpi = 0.0
        self.frames_out = 0
        self._next_heartbeat = 0.0
        self.sent: dict[str, int] = {"HEARTBEAT": 0, "GLOBAL_POSITION_INT": 0, "GPS_RAW_INT": 0}
        self.outages: list[tuple[float, float]] = []   # (start_s, duration_s): frames dropped
        self.blacked_out = 0
        self.recorded: deque[tuple[float, bytes]] | None = None   # for a replay attacker

    def _push(self, when: float, msg: Any) -> None:
        """Queue a message; it is signed when it leaves, so signing timestamps increase in
        the order the frames go out (a receiver rejects a decrease as a replay)."""
        heapq.heappush(self._queue, (when, self._n, msg))
        self._n += 1

    def _wgs84(self, m: Measurement) -> tuple[int, int, int, int]:
        lat, lon, alt = self.cfg.origin.to_geodetic(*(float(v) for v in m.pos))
        rel = alt - self.cfg.origin.alt_m
        return round(lat * 1e7), round(lon * 1e7), round(alt * 1000), round(rel * 1000)

    def _local_frame(self, m: Measurement, boot_ms: int) -> Any:
        """The fix as the configured local NED message (module docstring of the config)."""
        mav, c = self.encoder.mav, self.cfg
        e, n, u = (float(v) for v in m.pos)
        ve, vn, vu = (float(v) for v in m.vel)
        if c.message == "local_position_ned":
            return mav.local_position_ned_encode(boot_ms, n, e, -u, vn, ve, -vu)
        # The deck's yaw in NED from its heading (east of north): body x along travel.
        yaw = math.atan2(ve, vn) if math.hypot(ve, vn) > 0.05 else 0.0
        q = [math.cos(yaw / 2), 0.0, 0.0, math.sin(yaw / 2)]
        if c.message == "att_pos_mocap":
            return mav.att_pos_mocap_encode(boot_ms * 1000, q, n, e, -u, [math.nan] + [0.0] * 20)
        cy, sy = math.cos(yaw), math.sin(yaw)   # NED velocity into body FRD: R_z(yaw)^T v
        fwd, right = cy * vn + sy * ve, -sy * vn + cy * ve
        return mav.odometry_encode(boot_ms * 1000, MAV_FRAME_LOCAL_NED, MAV_FRAME_BODY_FRD,
                                   n, e, -u, q, fwd, right, -vu, 0.0, 0.0, 0.0,
                                   [math.nan] + [0.0] * 20, [math.nan] + [0.0] * 20)

    def _encode_fixes(self, t_s: float) -> None:
        mav = self.encoder.mav
        c = self.cfg
        for m in self.measurer.due(t_s):
            if c.message != "global_position_int":
                boot_ms = round((m.t_s + c.boot_offset_s) * 1000)
                self._push(m.t_s + self.measurer.delay(), self._local_frame(m, boot_ms))
                self.sent[c.message.upper()] = self.sent.get(c.message.upper(), 0) + 1
                continue
            lat, lon, alt, rel = self._wgs84(m)
            ve, vn, vu = (float(v) for v in m.vel)
            speed = math.hypot(ve, vn)
            hdg = round(math.degrees(math.atan2(ve, vn)) % 360 * 100) % 36000 \
                if speed > 0.2 else UNKNOWN_HEADING
            boot_ms = round((m.t_s + c.boot_offset_s) * 1000)
            msg = mav.global_position_int_encode(boot_ms, lat, lon, alt, rel, round(vn * 100),
                                                 round(ve * 100), round(-vu * 100), hdg)
            when = m.t_s + self.measurer.delay()
            if m.t_s + 1e-9 >= self._next_raw:  # quality first, so the position is judged
                self._next_raw = m.t_s + 1.0 / c.raw_rate_hz
                unix_us = round((time.time() - (t_s - m.t_s)) * 1e6)
                cog = hdg if hdg != UNKNOWN_HEADING else 0
                raw = mav.gps_raw_int_encode(
                    unix_us, c.fix_type, lat, lon, alt, 80, 120, round(speed * 100), cog,
                    c.satellites, alt, round(c.sigma_h_m * 1000), round(c.sigma_v_m * 1000),
                    round(c.sigma_vel_mps * 1000), 0, 0)
                self._push(when, raw)
                self.sent["GPS_RAW_INT"] += 1
            if c.follow_target:
                # Float velocity: GLOBAL_POSITION_INT's 1 cm/s steps are noise a 100 Hz
                # filter differentiates into acceleration.
                ft = mav.follow_target_encode(boot_ms, 0b11, lat, lon, alt / 1000.0,
                                              [vn, ve, -vu], [0.0] * 3, [1.0, 0, 0, 0],
                                              [0.0] * 3, [c.sigma_h_m ** 2] * 2
                                              + [c.sigma_v_m ** 2], 0)
                self._push(when, ft)
                self.sent["FOLLOW_TARGET"] = self.sent.get("FOLLOW_TARGET", 0) + 1
            if not c.follow_target or m.t_s + 1e-9 >= self._next_gpi:
                self._next_gpi = m.t_s + 1.0 / c.gpi_rate_hz
                self._push(when, msg)
                self.sent["GLOBAL_POSITION_INT"] += 1

    def service(self, t_s: float, sock: socket.socket, measure: bool = True) -> float:
        """Send what is due at ``t_s``; with ``measure`` False only flush the frames already
        queued (the end of a replay)."""
        if measure and t_s >= self._next_heartbeat:
            self._next_heartbeat = t_s + 1.0 / self.cfg.heartbeat_hz
            hb = self.encoder.mav.heartbeat_encode(MAV_TYPE_GPS, MAV_AUTOPILOT_INVALID, 0, 0,
                                                   MAV_STATE_ACTIVE)
            self._push(t_s, hb)
            self.sent["HEARTBEAT"] += 1
        if measure:
            self._encode_fixes(t_s)
        while self._queue and self._queue[0][0] <= t_s:
            _, _, msg = heapq.heappop(self._queue)
            if any(start <= t_s < start + d for start, d in self.outages):
                self.blacked_out += 1
                continue
            self.frames_out += 1
            frame = self.encoder.encode(msg)
            if self.recorded is not None:
                self.recorded.append((t_s, frame))
            with contextlib.suppress(OSError):  # nobody listening: a radio would not know
                sock.sendto(frame, self.target)
        nxt = min(self.measurer.next_s, self._next_heartbeat)
        return min(nxt, self._queue[0][0]) if self._queue else nxt

    def glitch_now(self, t_s: float, metres: float) -> None:
        """Displace the next fix measured from ``t_s`` on by ``metres`` east."""
        self.measurer.glitches_pending.append((t_s, metres))
        self.measurer.glitches_pending.sort()

    def stats(self) -> dict[str, object]:
        return {"sent": dict(self.sent), "dropped": self.measurer.dropped,
                "glitched": self.measurer.glitched, "blacked_out": self.blacked_out}


ROGUE_MODES = ("unsigned", "wrong_key", "replay", "future", "other_sysid")
"""Hostile streams beside the genuine beacon (fault injection):

- ``unsigned``: the beacon's sysid, no signature;
- ``wrong_key``: the beacon's sysid signed with another key;
- ``replay``: the genuine beacon's own signed frames, captured and every 5th re-sent 0.5 s
  later;
- ``future``: forged (another key) with a signing timestamp one hour ahead, trying to push the
  receiver's timestamp forward so the genuine frames look like replays;
- ``other_sysid``: a second, correctly keyed beacon with system id + 1.

All but ``replay`` report the deck ``ROGUE_OFFSET_M`` east of where it is (an attempt to steer
the drone off the deck)."""
ROGUE_OFFSET_M = 1.0
ROGUE_RATE_HZ = 20.0       # the hostile stream's fix rate (a flood is the fuzzers' job)
REPLAY_DELAY_S = 0.5
REPLAY_EVERY = 5           # re-send every 5th captured frame (20 Hz of a 100 Hz beacon)
_OTHER_KEY = bytes(range(100, 132))


class RogueBeacon:
    """One hostile stream (:data:`ROGUE_MODES`) from ``start_s`` to ``end_s`` (world time),
    sent to the genuine beacon's target."""

    def __init__(self, mode: str, genuine: SimBeacon, truth: Truth, key: bytes | None,
                 start_s: float, end_s: float) -> None:
        if mode not in ROGUE_MODES:
            raise ValueError(f"unknown rogue beacon mode {mode!r}: one of {ROGUE_MODES}")
        self.mode, self.genuine, self.end_s = mode, genuine, end_s
        self.replayed = 0
        self._seen = 0
        self.frames = 0
        self._beacon: SimBeacon | None = None
        if mode == "replay":
            genuine.recorded = deque()
            return
        c = genuine.cfg

        def shifted(t: float) -> tuple[np.ndarray, np.ndarray]:
            pos, vel = truth(t)
            return np.asarray(pos, float) + np.array([ROGUE_OFFSET_M, 0.0, 0.0]), vel

        sysid = c.sysid + 1 if mode == "other_sysid" else c.sysid
        beacon = SimBeacon(replace(c, sysid=sysid, seed=c.seed + 99, rate_hz=ROGUE_RATE_HZ,
                                   gpi_rate_hz=ROGUE_RATE_HZ), shifted, genuine.target, None)
        if mode == "wrong_key":
            beacon.encoder = Encoder(sysid, c.compid, _OTHER_KEY, c.link_id)
        elif mode == "future":
            beacon.encoder = Encoder(sysid, c.compid, _OTHER_KEY, c.link_id,
                                     clock=lambda: time.time() + 3600.0)
        elif mode == "other_sysid":
            beacon.encoder = Encoder(sysid, c.compid, key, c.link_id)
        beacon.measurer.next_s = beacon._next_heartbeat = start_s
        beacon._next_raw = beacon._next_gpi = start_s
        self._beacon = beacon

    @property
    def done(self) -> bool:
        return self._beacon is None and self.genuine.recorded is None

    def service(self, t_s: float, sock: socket.socket) -> float:
        """Send what is due; return when to run next (world time)."""
        if t_s >= self.end_s:
            self._beacon = None
            self.genuine.recorded = None
            return math.inf
        if self._beacon is not None:
            wake = self._beacon.service(t_s, sock)
            self.frames = self._beacon.frames_out
            return wake
        rec = self.genuine.recorded
        assert rec is not None
        while rec and rec[0][0] <= t_s - REPLAY_DELAY_S:
            _, frame = rec.popleft()
            self._seen += 1
            if self._seen % REPLAY_EVERY:
                continue
            self.replayed += 1
            with contextlib.suppress(OSError):
                sock.sendto(frame, self.genuine.target)
        return rec[0][0] + REPLAY_DELAY_S if rec else t_s + 0.01

    def stats(self) -> dict[str, object]:
        return {"mode": self.mode, "frames": self.frames if self.mode != "replay"
                else self.replayed}


# ---- python -m sim.beacon ------------------------------------------------------------------
def _glitch(text: str) -> tuple[float, float]:
    try:
        at, metres = (float(v) for v in text.split(":"))
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected AT_S:METRES, got {text!r}") from None
    return at, metres


def hostport(text: str) -> tuple[str, int]:
    """An argparse type for HOST:PORT."""
    host, _, port = text.rpartition(":")
    if not host or not port.isdigit():
        raise argparse.ArgumentTypeError(f"expected HOST:PORT, got {text!r}")
    return host, int(port)


def add_beacon_arguments(p: argparse.ArgumentParser, prefix: str = "") -> None:
    """The beacon's options (``prefix`` 'beacon-' inside the SITL world's parser)."""
    p.add_argument(f"--{prefix}key-file", help="32-byte signing key (flightctl keygen)")
    p.add_argument(f"--{prefix}insecure", action="store_true", help="send unsigned")
    p.add_argument(f"--{prefix}rate", type=number(0.1, 1000.0), default=10.0,
                   help="GLOBAL_POSITION_INT rate [Hz]")
    p.add_argument(f"--{prefix}noise", type=number(0.0, 10.0), default=0.02,
                   help="horizontal sigma [m] (vertical 2x)")
    p.add_argument(f"--{prefix}vel-noise", type=number(0.0, 10.0), default=None,
                   help="velocity sigma [m/s] (default: the horizontal sigma, per second)")
    p.add_argument(f"--{prefix}latency-ms", type=number(0.0, 5000.0), default=50.0)
    p.add_argument(f"--{prefix}jitter-ms", type=number(0.0, 1000.0), default=0.0)
    p.add_argument(f"--{prefix}dropout", type=number(0.0, 1.0, hi_open=True), default=0.0,
                   help="fix loss probability")
    p.add_argument(f"--{prefix}glitch", type=_glitch, action="append", default=[],
                   help="AT_S:METRES a fix displaced east (repeatable)")
    p.add_argument(f"--{prefix}origin", default=None, help="LAT,LON,ALT of the local frame")
    p.add_argument(f"--{prefix}sysid", type=int, default=42)
    p.add_argument(f"--{prefix}follow-target", action="store_true",
                   help="send FOLLOW_TARGET (float velocity) per fix, GLOBAL_POSITION_INT "
                        "at 10 Hz beside it")
    p.add_argument(f"--{prefix}autopilot", action="store_true",
                   help="the platform source is a rover autopilot (sim/autopilot.py): the "
                        "ardupilotmega dialect at a port's 1-4 Hz defaults until asked for "
                        f"more, RTK from the start or after --{prefix}rtk-after")
    p.add_argument(f"--{prefix}rtk-after", type=number(0.0, 1e6), default=0.0, metavar="S",
                   help=f"with --{prefix}autopilot: RTK float before S seconds, RTK fixed "
                        "after")
    p.add_argument(f"--{prefix}message", choices=POSITION_MESSAGES,
                   default="global_position_int",
                   help="the position message: GPS (default) or a rover autopilot's local NED "
                        "one, its frame the world's (fly/demo: --platform-frame local)")


def autopilot_config(args: argparse.Namespace, prefix: str = "", seed: int = 0
                     ) -> Any:
    """The rover autopilot the options ask for (``--autopilot``), else None."""
    from sim.autopilot import AutopilotConfig

    def g(name: str) -> Any:
        return getattr(args, prefix.replace("-", "_") + name)

    if not g("autopilot"):
        return None
    rtk = g("rtk_after")
    origin = GeoOrigin.parse(g("origin"), f"--{prefix}origin") if g("origin") else \
        DEFAULT_ORIGIN
    return AutopilotConfig(origin=origin, seed=seed, latency_s=g("latency_ms") / 1e3,
                           fix_schedule=((0.0, 5), (rtk, 6)) if rtk > 0 else ((0.0, 6),))


def beacon_config(args: argparse.Namespace, prefix: str = "", seed: int = 0) -> BeaconConfig:
    def g(name: str) -> Any:
        return getattr(args, prefix.replace("-", "_") + name)

    origin = GeoOrigin.parse(g("origin"), f"--{prefix}origin") if g("origin") else \
        DEFAULT_ORIGIN
    noise = g("noise")
    if g("follow_target") and g("message") != "global_position_int":
        from flightctl.errors import ConfigError

        raise ConfigError(f"--{prefix}follow-target sends GPS positions: not with "
                          f"--{prefix}message {g('message')}")
    return BeaconConfig(rate_hz=g("rate"), sigma_h_m=noise, sigma_v_m=2 * noise,
                        sigma_vel_mps=noise if g("vel_noise") is None else g("vel_noise"),
                        latency_s=g("latency_ms") / 1e3,
                        jitter_s=g("jitter_ms") / 1e3, dropout=g("dropout"),
                        glitches=tuple(g("glitch")), origin=origin, sysid=g("sysid"), seed=seed,
                        follow_target=g("follow_target"), message=g("message"))


def build_parser() -> argparse.ArgumentParser:
    """The command line of ``python -m sim.beacon``."""
    from sim.path_options import SPEED_HELP
    from sim.paths import SCENARIOS

    p = OneLineParser(prog="python -m sim.beacon",
                      description="a simulated signed MAVLink platform beacon")
    p.add_argument("--to", type=hostport, required=True, help="HOST:PORT of the bridge")
    p.add_argument("--scenario", choices=SCENARIOS, default="ellipse")
    p.add_argument("--path", help="replay a CSV (t,x,y[,z]) or GPX path")
    p.add_argument("--path-scale", type=number(0.0, 1e3, lo_open=True), default=1.0)
    p.add_argument("--speed", type=number(0.0, 20.0, lo_open=True), help=SPEED_HELP)
    p.add_argument("--duration", type=number(0.0, 1e6, lo_open=True),
                   help="stop after S seconds (default: path end)")
    p.add_argument("--seed", type=integer(0), default=0)
    add_beacon_arguments(p)
    return p


def main(argv: list[str] | None = None) -> int:
    from flightctl.beacon.signing import load_key_file
    from flightctl.errors import ConfigError
    from sim.path_options import platform_speed
    from sim.paths import make_path

    args = build_parser().parse_args(argv)
    try:
        key = None if args.insecure else (load_key_file(args.key_file) if args.key_file else None)
        if key is None and not args.insecure:
            raise ConfigError("--key-file is required (or --insecure to send unsigned)")
        cfg = beacon_config(args, seed=args.seed)
        path = make_path(None if args.path else args.scenario, args.path,
                         platform_speed(args.path, args.speed), args.path_scale)
    except (ConfigError, ValueError) as exc:
        print(f"sim.beacon: error: {exc}", file=sys.stderr)
        return 2
    duration = args.duration if args.duration is not None else \
        float(getattr(path, "duration_s", 60.0))

    def truth(t: float) -> tuple[np.ndarray, np.ndarray]:
        s = path.sample(t)
        return s.pos, s.vel

    rover = autopilot_config(args, seed=args.seed)
    if rover is not None:
        from sim.autopilot import SimAutopilot

        ap = SimAutopilot(rover, truth, key)
        print(f"autopilot sending to {args.to[0]}:{args.to[1]} for {duration:.1f} s",
              flush=True)
        with contextlib.suppress(KeyboardInterrupt):
            ap.serve(args.to, duration)
        print(ap.stats(), flush=True)
        return 0
    beacon = SimBeacon(cfg, truth, args.to, key)
    sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    t0 = time.monotonic()
    print(f"beacon sending to {args.to[0]}:{args.to[1]} for {duration:.1f} s", flush=True)
    try:
        while (now := time.monotonic() - t0) < duration + cfg.latency_s + 0.2:
            wake = beacon.service(now, sock, measure=now <= duration)
            time.sleep(max(0.0, min(wake - (time.monotonic() - t0), 0.05)))
    except KeyboardInterrupt:
        pass
    finally:
        sock.close()
    print(beacon.stats(), flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
