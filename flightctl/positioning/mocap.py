"""Motion capture as the positioning system: the ``motioncapture`` package (libmotioncapture,
what Crazyswarm2 uses) reads the room's system; each frame's drone body goes to the Crazyflie
as external pose (cflib ``extpos``: CRTP port 6), which its Kalman filter fuses; a deck body
can be the platform source.

One :class:`MocapStream` per process: a thread blocks in ``waitForNextFrame`` (the library
releases the GIL there) and hands each body's pose to its subscribers. Frames are in the mocap
system's frame (z up; the drone's world frame when mocap is its positioning), positions [m],
quaternions [w, x, y, z]. libmotioncapture drops a body out of view from the frame, so a
missing body is counted per frame, never sent.
"""

from __future__ import annotations

import math
import threading
import time
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any, Protocol

import numpy as np

from flightctl.errors import ConfigError

SYSTEMS = {"qualisys": "port", "optitrack": "port_command", "vicon": None, "vrpn": None}
"""The systems ``motioncapture`` 1.1 connects to, and the name of its port option."""
INSTALL_HINT = ("motion capture needs the motioncapture package (Linux x86-64 wheels): "
                "pip install 'flightctl[mocap]'")


class MocapError(RuntimeError):
    """The mocap system could not be reached or stopped streaming."""


@dataclass(frozen=True)
class MocapSource:
    """``SYSTEM://HOST[:PORT]``: qualisys (PORT: QTM's base port, 22222), optitrack (its
    command port, 1510), vicon or vrpn (the host only)."""

    system: str
    host: str
    port: int | None = None

    @classmethod
    def parse(cls, text: str) -> MocapSource:
        system, sep, rest = text.partition("://")
        if not sep or system not in SYSTEMS or not rest:
            raise ConfigError(f"--mocap: expected SYSTEM://HOST[:PORT] with SYSTEM one of "
                              f"{', '.join(SYSTEMS)}, got {text!r}")
        host, colon, port_text = rest.rpartition(":") if ":" in rest else (rest, "", "")
        port = None
        if colon:
            if SYSTEMS[system] is None:
                raise ConfigError(f"--mocap: {system} takes no port, got {text!r}")
            try:
                port = int(port_text)
            except ValueError:
                raise ConfigError(f"--mocap: the port must be a number, got {text!r}") from None
            if not 1 <= port <= 65534:
                raise ConfigError(f"--mocap: the port must be within [1, 65534], got {port}")
        if not host:
            raise ConfigError(f"--mocap: no host in {text!r}")
        return cls(system, host, port)

    def library_config(self) -> dict[str, str]:
        cfg = {"hostname": self.host}
        key = SYSTEMS[self.system]
        if key is not None and self.port is not None:
            cfg[key] = str(self.port)
        return cfg

    def __str__(self) -> str:
        return f"{self.system}://{self.host}" + (f":{self.port}" if self.port else "")


@dataclass(frozen=True)
class MocapPose:
    rx_s: float                       # time.monotonic() when the frame arrived
    pos: tuple[float, float, float]   # [m], the mocap frame
    quat: tuple[float, float, float, float]   # [w, x, y, z]


PoseCallback = Callable[[MocapPose], None]


class _Library(Protocol):
    def waitForNextFrame(self) -> None: ...

    @property
    def rigidBodies(self) -> dict[str, Any]: ...


@dataclass
class BodyStats:
    seen: int = 0
    missing: int = 0


@dataclass
class StreamStats:
    frames: int = 0
    intervals_s: deque[float] = field(default_factory=lambda: deque(maxlen=2000))
    bodies: dict[str, BodyStats] = field(default_factory=dict)
    subscriber_errors: int = 0


def connect_library(source: MocapSource) -> _Library:
    """``motioncapture.connect``: blocks (holding the GIL) until the system answers."""
    try:
        import motioncapture
    except ImportError:
        raise ConfigError(INSTALL_HINT) from None
    try:
        lib: _Library = motioncapture.connect(source.system, source.library_config())
    except RuntimeError as exc:
        raise MocapError(f"{source}: {exc}") from exc
    return lib


class MocapStream:
    """Frames from one mocap connection to its subscribers, on a thread of its own."""

    def __init__(self, source: MocapSource) -> None:
        self.source = source
        self._lib: _Library | None = None
        self._subscribers: dict[str, list[PoseCallback]] = {}
        self._lock = threading.Lock()
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self.stats = StreamStats()
        self.error: str | None = None
        self._last_rx: float | None = None

    def track(self, body: str) -> None:
        """Count ``body`` as seen or missing in every frame."""
        with self._lock:
            self._subscribers.setdefault(body, [])
            self.stats.bodies.setdefault(body, BodyStats())

    def subscribe(self, body: str, callback: PoseCallback) -> None:
        self.track(body)
        with self._lock:
            self._subscribers[body].append(callback)

    def unsubscribe(self, body: str, callback: PoseCallback) -> None:
        with self._lock:
            if callback in self._subscribers.get(body, []):
                self._subscribers[body].remove(callback)

    def start(self) -> None:
        self._lib = connect_library(self.source)
        self._thread = threading.Thread(target=self._run, name="flightctl-mocap", daemon=True)
        self._thread.start()

    def close(self, timeout_s: float = 0.5) -> None:
        """Stop handing out frames and disconnect. The thread leaves at its next frame; it is
        joined here, because a daemon thread woken inside the library while the interpreter
        exits aborts the process (pthread_exit unwinding through C++). A stalled stream
        leaves it blocked, harmlessly, and the connection open (with Qualisys that keeps
        the library's fixed UDP port 6734: one streaming client per machine)."""
        self._stop.set()
        if self._thread is not None and self._thread.is_alive():
            self._thread.join(timeout_s)
        if self._thread is None or not self._thread.is_alive():
            self._lib = None     # the library's destructor disconnects

    def body_names(self) -> list[str]:
        return sorted(self._lib.rigidBodies) if self._lib is not None else []

    def wait_for_body(self, body: str, timeout_s: float) -> bool:
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            if self.stats.bodies.get(body, BodyStats()).seen:
                return True
            if self.error is not None:
                return False
            time.sleep(0.01)
        return False

    def rate_hz(self) -> float:
        iv = np.asarray(self.stats.intervals_s)
        return float(1.0 / np.median(iv)) if iv.size else 0.0

    def _run(self) -> None:
        lib = self._lib
        assert lib is not None
        while not self._stop.is_set():
            try:
                lib.waitForNextFrame()
                bodies = lib.rigidBodies
            except RuntimeError as exc:
                self.error = str(exc)
                return
            rx = time.monotonic()
            if self._last_rx is not None:
                self.stats.intervals_s.append(rx - self._last_rx)
            self._last_rx = rx
            self.stats.frames += 1
            with self._lock:
                targets = [(name, list(cbs)) for name, cbs in self._subscribers.items()]
            for name, callbacks in targets:
                stats = self.stats.bodies[name]
                body = bodies.get(name)
                if body is None:
                    stats.missing += 1
                    continue
                pos = tuple(float(v) for v in body.position)
                q = body.rotation
                quat = (float(q.w), float(q.x), float(q.y), float(q.z))
                if not all(math.isfinite(v) for v in (*pos, *quat)):
                    stats.missing += 1
                    continue
                stats.seen += 1
                pose = MocapPose(rx, (pos[0], pos[1], pos[2]), quat)
                for cb in callbacks:
                    try:
                        cb(pose)
                    except Exception:  # a subscriber's bug must not stop the others' frames
                        self.stats.subscriber_errors += 1

    def describe(self) -> dict[str, Any]:
        return {"source": str(self.source), "frames": self.stats.frames,
                "rate_hz": round(self.rate_hz(), 1),
                "bodies": {k: {"seen": v.seen, "missing": v.missing}
                           for k, v in self.stats.bodies.items()},
                "subscriber_errors": self.stats.subscriber_errors, "error": self.error}
