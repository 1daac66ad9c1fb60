"""The live view: each tick's Foxglove messages (:mod:`flightctl.live.scene`) to the Foxglove
SDK's WebSocket server (the Foxglove app connects to ws://HOST:PORT) and into the flight log,
built on a thread of its own.

The control thread only queues the tick's record (:meth:`LivePublisher.offer`, O(1), never
blocking: past ``MAX_BACKLOG`` records the oldest are dropped and counted); the publisher
wakes on it, between ticks, builds the messages once and hands them to both sinks. The 3D
scene goes out every ``scene_every``-th tick (its box and lines change slowly and cost the
most to build); transforms, the tick channel and the events every time.
"""

from __future__ import annotations

import json
import math
import threading
import time
from collections import deque
from collections.abc import Callable
from typing import Any

import foxglove

from flightctl.live.scene import (
    FOXGLOVE_TOPICS,
    LOG_TOPIC,
    SCENE_TOPIC,
    TF_TOPIC,
    TICK_JSON_SCHEMA,
    TICK_TOPIC,
    SceneBuilder,
)

MAX_BACKLOG = 200
DEFAULT_LIVE_PORT = 8765      # the Foxglove app's default connection
SCENE_EVERY = 5

Stamp = Callable[[float], int]


class LiveError(RuntimeError):
    """The live server could not start (the port is taken, say)."""


class LivePublisher:
    """Publishes to ``serve`` = (host, port) (None: no server) and to ``recorder`` (a
    :class:`flightctl.flightlog.recorder.LogWriter`, None: no log). ``stamp`` maps loop time
    to the Unix ns the live messages carry (default: the recorder's); the log's messages are
    on the recorder's own clock."""

    def __init__(self, serve: tuple[str, int] | None, recorder: Any | None = None,
                 stamp: Stamp | None = None, deck_length_m: float = 0.2,
                 deck_width_m: float = 0.1, scene_every: int = SCENE_EVERY) -> None:
        self.builder = SceneBuilder(deck_length_m, deck_width_m)
        self.recorder = recorder
        t0 = time.time() - time.monotonic()
        self.stamp: Stamp = stamp or (recorder.stamp_ns if recorder is not None
                                      else (lambda t: int((t0 + t) * 1e9)))
        self.scene_every = max(1, scene_every)
        self._queue: deque[tuple[str, Any]] = deque()
        self._wake = threading.Event()
        self._stop = False
        self.dropped = 0
        self.published = 0
        self.errors = 0
        self._ticks = 0
        self.server: Any | None = None
        self.address: str | None = None
        """ws://HOST:PORT the Foxglove app connects to (None without a server)."""
        self._live: dict[str, Any] = {}
        self._log: dict[str, int] = {}
        if serve is not None:
            self._start_server(*serve)
        if recorder is not None:
            for topic, kind in FOXGLOVE_TOPICS.items():
                schema = kind.get_schema()
                self._log[topic] = recorder.add_channel(topic, schema.name, schema.encoding,
                                                        bytes(schema.data), "protobuf")
            self._log[TICK_TOPIC] = recorder.add_channel(
                TICK_TOPIC, str(TICK_JSON_SCHEMA["title"]), "jsonschema",
                json.dumps(TICK_JSON_SCHEMA).encode(), "json")
        self._thread = threading.Thread(target=self._run, name="flightctl-live", daemon=True)
        self._thread.start()

    def _start_server(self, host: str, port: int) -> None:
        # kept: the server and its channels share this context for the publisher's life
        self._context = ctx = foxglove.Context()
        try:
            self.server = foxglove.start_server(name="flightctl", host=host, port=port,
                                                context=ctx)
        except Exception as exc:   # the SDK raises its own error types for a taken port
            raise LiveError(f"--live {host}:{port}: cannot serve ({exc})") from exc
        self.address = f"ws://{host}:{self.server.port}"
        for topic, kind in FOXGLOVE_TOPICS.items():
            self._live[topic] = foxglove.Channel(topic, schema=kind.get_schema(),
                                                 message_encoding="protobuf", context=ctx)
        self._live[TICK_TOPIC] = foxglove.Channel(TICK_TOPIC, schema=TICK_JSON_SCHEMA,
                                                  message_encoding="json", context=ctx)

    # ---- from the control thread ------------------------------------------------------
    def offer(self, record: Any) -> None:
        self._enqueue("tick", record)

    def event(self, t: float, kind: str, data: dict[str, Any]) -> None:
        self._enqueue("event", (t, kind, data))

    def _enqueue(self, kind: str, item: Any) -> None:
        if len(self._queue) >= MAX_BACKLOG:
            self._queue.popleft()
            self.dropped += 1
        self._queue.append((kind, item))
        self._wake.set()

    # ---- the publisher thread ---------------------------------------------------------
    def _run(self) -> None:
        while True:
            self._wake.wait(0.1)
            self._wake.clear()
            while self._queue:
                kind, item = self._queue.popleft()
                try:
                    if kind == "tick":
                        self._publish_tick(item)
                    else:
                        self._publish_event(*item)
                    self.published += 1
                except Exception:   # a message that cannot be built must not end the view
                    self.errors += 1
            if self._stop:
                return

    def _send(self, topic: str, t: float, t_ns: int, message: Any) -> None:
        data: bytes | None = None
        channel = self._live.get(topic)
        if channel is not None and channel.has_sinks():
            data = message.encode()
            channel.log(data, log_time=t_ns)
        if topic in self._log and self.recorder is not None:
            self.recorder.write_message(self._log[topic], t, data or message.encode())

    def _publish_tick(self, r: Any) -> None:
        t = float(r.t)
        t_ns = self.stamp(t)
        tf = self.builder.transforms(r, t_ns)
        if tf is not None:
            self._send(TF_TOPIC, t, t_ns, tf)
        if self._ticks % self.scene_every == 0:
            self._send(SCENE_TOPIC, t, t_ns, self.builder.scene(r, t_ns))
        self._ticks += 1
        channel = self._live.get(TICK_TOPIC)
        live = channel is not None and channel.has_sinks()
        if live or TICK_TOPIC in self._log:
            data = json.dumps(self.builder.tick(r)).encode()
            if live and channel is not None:
                channel.log(data, log_time=t_ns)
            if self.recorder is not None and TICK_TOPIC in self._log:
                self.recorder.write_message(self._log[TICK_TOPIC], t, data)

    def _publish_event(self, t: float, kind: str, data: dict[str, Any]) -> None:
        if not math.isfinite(t):
            return
        t_ns = self.stamp(t)
        self._send(LOG_TOPIC, t, t_ns, self.builder.log(t_ns, kind, data))

    def close(self, timeout_s: float = 2.0) -> None:
        """Publish what is queued, stop the thread and the server."""
        self._stop = True
        self._wake.set()
        self._thread.join(timeout_s)
        if self.server is not None:
            self.server.stop()
            self.server = None

    def describe(self) -> dict[str, Any]:
        return {"address": self.address, "published": self.published,
                "dropped": self.dropped, "errors": self.errors}
