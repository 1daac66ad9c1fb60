"""The Crazyflie link over cflib (radio:// or udp://; nothing else differs).

cflib's ``open_link`` waits without a timeout and sends no request twice over UDP, so the
connect runs in a helper thread with a deadline and bounded retries. Log callbacks store the
latest samples under a lock; the loop reads them without blocking. Setpoints are converted here
and only here: radians -> degrees, cflib's yaw-rate sign (positive = clockwise), collective
thrust [N] -> the 0..60000 thrust scale through the vehicle's thrust curve.
"""

from __future__ import annotations

import contextlib
import logging
import math
import statistics
import struct
import threading
import time
from dataclasses import dataclass, field

import cflib.crtp
from cflib.crazyflie import Crazyflie
from cflib.crazyflie.log import LogConfig
from cflib.crtp.crtpstack import CRTPPort

from flightctl.link.telemetry import (
    FAST_VARIABLES,
    SLOW_VARIABLES,
    HealthSample,
    StateSample,
    decode_health,
    decode_state,
)
from flightctl.link.units import thrust_command
from flightctl.vehicle import Vehicle

STOP_STREAM_HZ = 20.0
TELEMETRY_RESTART_S = 0.5
"""No state sample for this long on a live link: create the log blocks again (the firmware
deletes every block after 1 s of radio silence, so an outage that long would otherwise leave
the ground blind for good). Retried at the same interval while nothing arrives."""
RECONNECT_TIMEOUT_S = 2.0
RECONNECT_FOR_S = 10.0
"""After cflib reports the link lost: reconnect (each attempt with this deadline) for this
long, so setpoints flow again before the firmware's 2 s watchdog locks a flying drone."""
RTT_WINDOW = 20
"""Pings (cflib sends one every 100 ms) in the round-trip median the loop compensates with."""
_PING = struct.Struct("<Bd")   # cflib's ping echo: header 0, its send time.time() [s]
_drivers_ready = False


def _close_quietly(cf: Crazyflie) -> None:
    """Close cflib's link. Its ping thread is stopped first: cflib closes the socket before it
    stops that thread, and a ping sent in between raised the link error in the ping thread,
    which then tried to join itself (a RuntimeError traceback on stderr at every few landings)."""
    with contextlib.suppress(Exception):
        cf.link_statistics.stop()
    with contextlib.suppress(Exception):
        cf.close_link()


class LinkError(RuntimeError):
    """The link could not be opened or was lost; the message says what to do."""


def _init_drivers() -> None:
    global _drivers_ready
    if not _drivers_ready:
        cflib.crtp.init_drivers()
        logging.getLogger("cflib").setLevel(logging.CRITICAL)
        _drivers_ready = True


@dataclass
class LinkStats:
    state_samples: int = 0
    health_samples: int = 0
    setpoints_sent: int = 0
    link_errors: list[str] = field(default_factory=list)
    connect_attempts: int = 0
    reconnects: int = 0
    telemetry_restarts: int = 0
    round_trips_s: list[float] = field(default_factory=list)
    """Every ping round trip of the flight [s] (cflib's echo, timed at its callback)."""
    fully_connected_s: float | None = None
    """Wall time from ``open_link`` to cflib's fully-connected callback on the last
    successful attempt [s] (TOC and parameter fetch included)."""


class CrazyflieLink:
    """Connect, stream telemetry, send setpoints, and shut down without tripping the watchdog."""

    def __init__(self, uri: str, vehicle: Vehicle, connect_timeout_s: float = 15.0,
                 retries: int = 1, cache_dir: str | None = None,
                 fast_period_ms: int = 10, slow_period_ms: int = 100) -> None:
        if not (uri.startswith("radio://") or uri.startswith("udp://")):
            raise LinkError(f"unsupported URI {uri!r}: use radio://... or udp://...")
        self.uri, self.vehicle = uri, vehicle
        self.connect_timeout_s, self.retries = connect_timeout_s, retries
        self.cache_dir = cache_dir
        self.fast_period_ms, self.slow_period_ms = fast_period_ms, slow_period_ms
        self.cf: Crazyflie | None = None
        self._lock = threading.Lock()
        self._state: StateSample | None = None
        self._health: HealthSample | None = None
        self._connected = threading.Event()
        self._lost = threading.Event()
        self.stats = LinkStats()
        self._configs: list[LogConfig] = []
        self._closing = False
        self._reconnecting = threading.Lock()
        self._last_state_rx = time.monotonic()
        self._last_restart = 0.0

    # ---- connection -------------------------------------------------------------------
    def connect(self) -> None:
        _init_drivers()
        last = "no attempt"
        for attempt in range(1, self.retries + 2):
            self.stats.connect_attempts = attempt
            try:
                self._connect_once()
                return
            except LinkError as exc:
                last = str(exc)
                if "Crazyradio" in last:
                    raise
                self._teardown()
        raise LinkError(f"could not connect to {self.uri} after {self.retries + 1} attempts: "
                        f"{last}")

    def _connect_once(self) -> None:
        self._connected.clear()
        self._lost.clear()
        cf = Crazyflie(rw_cache=self.cache_dir) if self.cache_dir else Crazyflie()
        failure: list[str] = []
        cf.fully_connected.add_callback(lambda uri: self._connected.set())

        def failed(uri: str, msg: str) -> None:
            failure.append(str(msg))
            self._connected.set()

        cf.connection_failed.add_callback(failed)
        cf.connection_lost.add_callback(self._on_lost)
        cf.add_header_callback(self._on_ping_echo, CRTPPort.LINKCTRL, 0)
        self.cf = cf
        t_open = time.monotonic()
        try:
            cf.open_link(self.uri)
        except Exception as exc:  # cflib raises bare Exception for a missing dongle
            text = str(exc)
            if "Crazyradio" in text:
                raise LinkError(f"no Crazyradio found for {self.uri}: plug in the dongle and "
                                "check its USB permissions (udev rules)") from exc
            raise LinkError(f"cannot open {self.uri}: {text.strip()}") from exc
        if not self._connected.wait(self.connect_timeout_s):
            raise LinkError(f"{self.uri}: not fully connected within "
                            f"{self.connect_timeout_s:.1f} s (no answer to the TOC/param fetch)")
        if failure:
            first = failure[0].strip().splitlines()[0] if failure[0].strip() else "unknown"
            if "Crazyradio" in failure[0]:
                raise LinkError(f"no Crazyradio found for {self.uri}: plug in the dongle and "
                                "check its USB permissions (udev rules)")
            raise LinkError(f"{self.uri}: connection failed: {first}")
        self.stats.fully_connected_s = time.monotonic() - t_open
        self._start_logging(cf)
        sock = getattr(cf.link, "socket", None)
        if sock is not None and cf.link.get_name() == "udp":
            # cflib's UDP receive thread waits 1 s per recv; on a link error cflib joins it
            # from the thread that hit the error (the flight loop, for a send): 50 ms bounds
            # that stall. (Its run() has set its own timeout by the time we are connected.)
            with contextlib.suppress(OSError):
                sock.settimeout(0.05)

    def _on_lost(self, uri: str, msg: str) -> None:
        self.stats.link_errors.append(str(msg).strip().splitlines()[0] if str(msg).strip()
                                      else "link lost")
        self._lost.set()
        if not self._closing and self._reconnecting.acquire(blocking=False):
            threading.Thread(target=self._reconnect, name="flightctl-reconnect",
                             daemon=True).start()

    def _reconnect(self) -> None:
        """Reconnect after a link error (cflib closed its link): new Crazyflie, TOC from the
        cache, log blocks again; give up after RECONNECT_FOR_S."""
        try:
            deadline = time.monotonic() + RECONNECT_FOR_S
            while not self._closing and time.monotonic() < deadline:
                # cflib closed its link already; closing the rest may join its receive thread
                # (up to its 1 s socket timeout): never wait for that here.
                old, self.cf, self._configs = self.cf, None, []
                if old is not None:
                    threading.Thread(target=_close_quietly, args=(old,), daemon=True).start()
                timeout, self.connect_timeout_s = self.connect_timeout_s, RECONNECT_TIMEOUT_S
                try:
                    self._connect_once()
                    self.stats.reconnects += 1
                    self._last_state_rx = time.monotonic()
                    return
                except LinkError as exc:
                    self.stats.link_errors.append(f"reconnect: {exc}")
                    self._lost.set()
                    time.sleep(0.05)
                finally:
                    self.connect_timeout_s = timeout
        finally:
            self._reconnecting.release()

    def keep_telemetry(self) -> None:
        """Called every loop tick: when no state sample has come for TELEMETRY_RESTART_S on a
        link that is up, reset the firmware's logging and create the blocks again."""
        now = time.monotonic()
        cf = self.cf
        if cf is None or self.lost or not self._configs or self._reconnecting.locked():
            return
        if now - self._last_state_rx < TELEMETRY_RESTART_S or \
                now - self._last_restart < TELEMETRY_RESTART_S:
            return
        self._last_restart = now
        self.stats.telemetry_restarts += 1
        try:
            cf.log.reset()
            self._configs = []
            self._start_logging(cf)
        except Exception as exc:  # cflib raises bare exceptions; try again next interval
            self.stats.link_errors.append(f"telemetry restart: {exc}")

    @property
    def lost(self) -> bool:
        return self._lost.is_set()

    def _start_logging(self, cf: Crazyflie) -> None:
        fast = LogConfig("flightctl_state", period_in_ms=self.fast_period_ms)
        for name in FAST_VARIABLES:
            fast.add_variable(name)
        slow = LogConfig("flightctl_health", period_in_ms=self.slow_period_ms)
        for name in SLOW_VARIABLES:
            slow.add_variable(name)
        for config, cb in ((fast, self._on_state), (slow, self._on_health)):
            cf.log.add_config(config)
            if not config.valid:
                raise LinkError(f"log block {config.name} rejected by the firmware TOC")
            config.data_received_cb.add_callback(cb)
            config.start()
            self._configs.append(config)

    def _on_state(self, fw_ms: int, data: dict[str, float], _: LogConfig) -> None:
        sample = decode_state(int(fw_ms), time.monotonic(), data)
        self._last_state_rx = sample.rx_s
        with self._lock:
            self._state = sample
            self.stats.state_samples += 1

    def _on_health(self, fw_ms: int, data: dict[str, float], _: LogConfig) -> None:
        sample = decode_health(int(fw_ms), time.monotonic(), data)
        with self._lock:
            self._health = sample
            self.stats.health_samples += 1

    def latest(self) -> tuple[StateSample | None, HealthSample | None]:
        with self._lock:
            return self._state, self._health

    def _on_ping_echo(self, packet: object) -> None:
        data = bytes(getattr(packet, "data", b""))
        if len(data) != _PING.size:
            return
        header, sent = _PING.unpack(data)
        rtt = time.time() - sent
        if header == 0 and 0.0 <= rtt < 10.0:
            with self._lock:
                self.stats.round_trips_s.append(rtt)
                recent = self.stats.round_trips_s[-RTT_WINDOW:]
            # Computed here, in cflib's thread, once per echo: the loop reads it every tick.
            self._rtt_median_s = statistics.median(recent)

    _rtt_median_s = math.nan

    @property
    def round_trip_s(self) -> float:
        """Median of the last RTT_WINDOW ping round trips [s] (NaN before the first). Not
        cflib's own figure, the 95th percentile of 100 pings: one burst of slow answers (a
        busy connect) held that high for 10 s, and the loop then predicted every sample a
        few hundred ms ahead and judged fresh telemetry stale."""
        return self._rtt_median_s

    # ---- setpoints --------------------------------------------------------------------
    def thrust_command(self, thrust_n: float) -> int:
        return thrust_command(self.vehicle, thrust_n)

    def send_attitude(self, roll_rad: float, pitch_rad: float, yaw_rate_rads: float,
                      thrust_n: float) -> None:
        """Roll, pitch (ZYX, FLU: positive pitch = nose down), yaw rate (CCW positive) and
        collective thrust. cflib negates the pitch on the wire itself; its yaw rate is
        clockwise-positive, hence the minus."""
        if self.cf is None:
            return
        self.cf.commander.send_setpoint(math.degrees(roll_rad), math.degrees(pitch_rad),
                                        -math.degrees(yaw_rate_rads),
                                        self.thrust_command(thrust_n))
        self.stats.setpoints_sent += 1

    def unlock_thrust(self, repeats: int = 10) -> None:
        """Release the firmware's thrust lock (a zero-thrust setpoint). Sent ``repeats`` times:
        setpoints are a stream nobody acknowledges, and one lost here keeps the motors locked
        for the whole flight (seen on the SITL under 20 % loss)."""
        if self.cf is not None:
            for _ in range(repeats):
                self.cf.commander.send_setpoint(0.0, 0.0, 0.0, 0)

    def send_stop(self) -> None:
        if self.cf is not None:
            self.cf.commander.send_stop_setpoint()
            self.stats.setpoints_sent += 1

    def emergency_stop(self) -> None:
        if self.cf is not None:
            self.cf.supervisor.send_emergency_stop()

    def shutdown(self, timeout_s: float = 5.0) -> bool:
        """Stream stop setpoints at 20 Hz until the supervisor reports not flying (then the
        firmware watchdog is ignored), or ``timeout_s``; then close. True if it saw landed."""
        landed = False
        wait_until = time.monotonic() + RECONNECT_TIMEOUT_S
        while self._reconnecting.locked() and time.monotonic() < wait_until:
            time.sleep(0.01)  # a reconnect under way: let it finish, then stream the stops
        if self.cf is not None and not self.lost:
            deadline = time.monotonic() + timeout_s
            t_sent = time.monotonic()
            while time.monotonic() < deadline:
                self.send_stop()
                self.keep_telemetry()
                _, health = self.latest()
                if health is not None and health.rx_s > t_sent and not health.bit("flying"):
                    landed = True
                    break
                time.sleep(1.0 / STOP_STREAM_HZ)
        self._closing = True
        self._teardown()
        return landed

    def abandon(self) -> None:
        """Close a link that never came up (no stop setpoints to stream: nothing flew)."""
        self._closing = True
        self._teardown()

    def _teardown(self) -> None:
        cf, self.cf = self.cf, None
        if cf is None:
            return
        for config in self._configs:
            # The link may already be gone; closing below still runs.
            with contextlib.suppress(Exception):
                config.delete()
        self._configs = []
        _close_quietly(cf)

    def __enter__(self) -> CrazyflieLink:
        self.connect()
        return self

    def __exit__(self, *exc: object) -> None:
        self.shutdown()
