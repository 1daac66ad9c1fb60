"""One motion-capture session for a flight: the stream, the drone's pose forwarded to the
Crazyflie, and the deck's body as the platform source, opened before the radio link and
closed after it."""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

from flightctl.positioning.deck import MocapDeckFeed
from flightctl.positioning.extpos import ExternalPoseSender
from flightctl.positioning.mocap import MocapError, MocapSource, MocapStream

BODY_WAIT_S = 3.0


class MocapSession:
    def __init__(self, source: MocapSource, drone_body: str | None, deck_body: str | None,
                 to_loop_time: Callable[[float], float], orientation: bool = True) -> None:
        self.source = source
        self.drone_body, self.deck_body = drone_body, deck_body
        self.stream = MocapStream(source)
        self.sender = ExternalPoseSender(lambda: None, orientation) if drone_body else None
        self.deck = MocapDeckFeed(to_loop_time) if deck_body else None

    def open(self) -> MocapSession:
        """Connect and wait for the bodies this flight needs; MocapError names what is
        missing."""
        self.stream.start()
        if self.deck is not None and self.deck_body is not None:
            self.stream.subscribe(self.deck_body, self.deck)
        for body in (b for b in (self.drone_body, self.deck_body) if b is not None):
            self.stream.track(body)
            if not self.stream.wait_for_body(body, BODY_WAIT_S):
                names = ", ".join(self.stream.body_names()) or "none"
                self.close()
                raise MocapError(f"{self.source}: no rigid body {body!r} in the frames within "
                                 f"{BODY_WAIT_S:g} s (bodies tracked: {names}; "
                                 f"{self.stream.stats.frames} frames)"
                                 + (f": {self.stream.error}" if self.stream.error else ""))
        return self

    def attach(self, crazyflie: Callable[[], Any]) -> None:
        """Start forwarding the drone's pose to the Crazyflie ``crazyflie()`` returns (None
        while the link is down)."""
        if self.sender is not None and self.drone_body is not None:
            self.sender.crazyflie = crazyflie
            self.stream.subscribe(self.drone_body, self.sender)

    def age_s(self) -> float:
        """Since the drone's pose last went to the Crazyflie [s] (inf: never)."""
        return self.sender.age_s() if self.sender is not None else 0.0

    def line(self) -> str:
        parts = [f"mocap {self.source} at {self.stream.rate_hz():.0f} Hz"]
        if self.drone_body:
            parts.append(f"drone body {self.drone_body!r} -> Crazyflie external "
                         f"{'pose' if self.sender and self.sender.orientation else 'position'}")
        if self.deck_body:
            parts.append(f"deck body {self.deck_body!r} -> platform source")
        return "positioning: " + ", ".join(parts)

    def deck_line(self) -> str:
        """The platform-source line for a deck tracked by the mocap system."""
        stats = self.stream.stats.bodies.get(self.deck_body or "")
        seen = f", seen in {stats.seen} of {self.stream.stats.frames} frames" if stats else ""
        return (f"platform source: mocap {self.source} body {self.deck_body!r} at "
                f"{self.stream.rate_hz():.0f} Hz{seen}")

    def describe(self, flight_start_s: float | None = None) -> dict[str, Any]:
        """Everything, with the external-pose sends from ``flight_start_s`` (monotonic, the
        flight loop's start) on apart: the figures the onboard filter flew with."""
        sender = self.sender
        return {"stream": self.stream.describe(), "drone_body": self.drone_body,
                "deck_body": self.deck_body,
                "extpos": sender.describe() if sender is not None else None,
                "extpos_in_flight": sender.describe(flight_start_s)
                if sender is not None and flight_start_s is not None else None}

    def close(self) -> None:
        self.stream.close()
