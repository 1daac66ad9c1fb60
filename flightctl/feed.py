"""The interim platform feed: deck fixes as JSON datagrams on a local UDP port (the SITL's
``--platform-feed``), until the signed MAVLink beacon replaces it.

Datagram: ``{"t": world time [s], "pos": [x, y, z], "vel": [vx, vy, vz]}`` (world ENU, deck
surface centre). Fixes are stamped with their reception time on the loop clock minus the
configured latency; malformed datagrams are counted and dropped.
"""

from __future__ import annotations

import json
import math
import socket
import threading
import time
from collections.abc import Callable

from flightctl.types import PlatformFix


class JsonFeed:
    def __init__(self, to_loop_time: Callable[[float], float], host: str = "127.0.0.1",
                 port: int = 0, latency_s: float = 0.0) -> None:
        self.to_loop_time, self.latency_s = to_loop_time, latency_s
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.bind((host, port))
        self.sock.settimeout(0.2)
        self.address = self.sock.getsockname()
        self._fix: PlatformFix | None = None
        self._lock = threading.Lock()
        self._stop = threading.Event()
        self.received = 0
        self.malformed = 0
        self._thread = threading.Thread(target=self._run, name="platform-feed", daemon=True)
        self._thread.start()

    def _run(self) -> None:
        while not self._stop.is_set():
            try:
                data, _ = self.sock.recvfrom(2048)
            except TimeoutError:
                continue
            except OSError:
                return
            rx = time.monotonic()
            try:
                msg = json.loads(data)
                pos = tuple(float(v) for v in msg["pos"])
                vel = tuple(float(v) for v in msg["vel"])
                if len(pos) != 3 or len(vel) != 3 or not all(map(math.isfinite, pos + vel)):
                    raise ValueError("pos/vel must be 3 finite numbers")
            except (ValueError, KeyError, TypeError):
                self.malformed += 1
                continue
            with self._lock:
                self.received += 1
                self._fix = PlatformFix(self.received, self.to_loop_time(rx) - self.latency_s,
                                        pos, vel)

    def latest(self) -> PlatformFix | None:
        with self._lock:
            return self._fix

    def close(self) -> None:
        self._stop.set()
        self.sock.close()
        self._thread.join(timeout=1.0)
