"""A Foxglove WebSocket client (the protocol's spec, over the websockets package): subscribes
to every advertised channel and keeps each message with its arrival time. For checking a
live view without the Foxglove app: the tests and ``tools/live_bench.py`` watch flights with
it. Binary message frames: opcode 0x01, subscription id (u32), log time (u64 ns), payload."""

from __future__ import annotations

import json
import struct
import threading
import time
from dataclasses import dataclass, field
from typing import Any

SUBPROTOCOLS = ("foxglove.sdk.v1", "foxglove.websocket.v1")
MESSAGE_DATA = 0x01


@dataclass
class Received:
    topic: str
    log_time_ns: int
    rx_unix_ns: int
    payload: bytes


@dataclass
class FoxgloveClient:
    url: str
    channels: dict[int, dict[str, Any]] = field(default_factory=dict)
    messages: list[Received] = field(default_factory=list)
    subscribed: threading.Event = field(default_factory=threading.Event)

    def __post_init__(self) -> None:
        self.error: str | None = None
        self.attempts = 0
        self.connected = False
        self.frames = 0
        self._stop = threading.Event()
        self._subs: dict[int, str] = {}
        self._thread = threading.Thread(target=self._run, daemon=True)

    def start(self, wait_s: float | None = 10.0) -> None:
        """Connect (retrying until the server is up) and subscribe; wait up to ``wait_s``
        for the channels (None: return at once)."""
        self._thread.start()
        if wait_s is not None and not self.subscribed.wait(wait_s):
            raise AssertionError(f"no channels advertised by {self.url}")

    def _run(self) -> None:
        try:
            self._serve()
        except Exception as exc:   # kept for the test's message, not raised in a thread
            self.error = f"{type(exc).__name__}: {exc}"

    def _serve(self) -> None:
        # a dev dependency: the flight itself never needs a client
        from websockets.sync.client import connect
        from websockets.typing import Subprotocol

        deadline = time.monotonic() + 20.0
        while True:   # the server comes up with the flight: retry the connection until then
            self.attempts += 1
            try:
                ws = connect(self.url, subprotocols=[Subprotocol(p) for p in SUBPROTOCOLS],
                             open_timeout=2.0)
                self.connected = True
                break
            except OSError:
                if time.monotonic() > deadline:
                    raise
                time.sleep(0.05)
        with ws:
            next_id = 1
            while not self._stop.is_set():
                try:
                    frame = ws.recv(timeout=0.2)
                except TimeoutError:
                    continue
                self.frames += 1
                if isinstance(frame, str):
                    msg = json.loads(frame)
                    if msg.get("op") == "advertise":
                        subs = []
                        for ch in msg["channels"]:
                            self.channels[ch["id"]] = ch
                            self._subs[next_id] = ch["topic"]
                            subs.append({"id": next_id, "channelId": ch["id"]})
                            next_id += 1
                        ws.send(json.dumps({"op": "subscribe", "subscriptions": subs}))
                        if len(self.channels) >= 4:
                            self.subscribed.set()
                elif frame and frame[0] == MESSAGE_DATA:
                    sub, log_time = struct.unpack_from("<IQ", frame, 1)
                    self.messages.append(Received(self._subs.get(sub, "?"), log_time,
                                                  time.time_ns(), bytes(frame[13:])))

    def close(self) -> None:
        self._stop.set()
        self._thread.join(2.0)

    def topic(self, name: str) -> list[Received]:
        return [m for m in self.messages if m.topic == name]
