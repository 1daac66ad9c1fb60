"""Asking an autopilot for the messages a platform source needs, and measuring what arrives.

A flight stack sends its ground stations the rates its stream parameters say (an ArduPilot
port's defaults are 1-4 Hz); a GPS receiver or a mocap relay that is no autopilot
(HEARTBEAT ``autopilot`` = MAV_AUTOPILOT_INVALID) sends what it sends and is not asked.

For an autopilot the requester sends, per wanted message, COMMAND_LONG
MAV_CMD_SET_MESSAGE_INTERVAL (param1 the message id, param2 the interval 1e6 / rate_hz us) to
the component whose heartbeat it heard, and waits for its COMMAND_ACK:

- ACCEPTED: done, until the measured rate falls below ``LOW_RATE_FRACTION`` of the wanted one
  for ``CHECK_PERIOD_S`` (a reboot restores the port's defaults; a command may be lost), or the
  source is known to have rebooted: then asked again;
- no answer: asked again every ``RETRY_S``, ``RETRIES`` times, then as refused;
- refused (UNSUPPORTED, DENIED, FAILED; an older autopilot): REQUEST_DATA_STREAM for the
  message's stream group (ArduPilot's: POSITION for the positions, EXTENDED_STATUS for
  GPS_RAW_INT, EXTRA3 for EKF_STATUS_REPORT), re-sent every ``CHECK_PERIOD_S`` while the
  rate is low.

Measured rate: the arrivals of each message over the last ``RATE_WINDOW_S``,
(n - 1) / (t_last - t_first), once they span ``RATE_MIN_SPAN_S``.
"""

from __future__ import annotations

from collections import deque
from dataclasses import dataclass, field
from typing import Any

from flightctl.beacon.mavlink import (
    MAV_AUTOPILOT_ARDUPILOTMEGA,
    MAV_AUTOPILOT_INVALID,
    MAV_AUTOPILOT_PX4,
    MAV_CMD_SET_MESSAGE_INTERVAL,
    MAV_DATA_STREAM_EXTENDED_STATUS,
    MAV_DATA_STREAM_EXTRA3,
    MAV_DATA_STREAM_POSITION,
    MAV_RESULT_ACCEPTED,
    message_id,
)

RETRY_S = 1.0
RETRIES = 3
CHECK_PERIOD_S = 5.0
LOW_RATE_FRACTION = 0.8
RATE_WINDOW_S = 3.0
RATE_MIN_SPAN_S = 1.0
QUALITY_HZ = 5.0
"""GPS_RAW_INT's rate: the fix quality changes slowly."""
ESTIMATOR_HZ = 2.0
DATA_STREAMS = {"GLOBAL_POSITION_INT": MAV_DATA_STREAM_POSITION,
                "LOCAL_POSITION_NED": MAV_DATA_STREAM_POSITION,
                "GPS_RAW_INT": MAV_DATA_STREAM_EXTENDED_STATUS,
                "EKF_STATUS_REPORT": MAV_DATA_STREAM_EXTRA3}
"""The REQUEST_DATA_STREAM group an older autopilot sends each message in (ArduPilot's)."""


def wanted_messages(frame: str, stream_hz: float, autopilot: int) -> dict[str, float]:
    """What a source in ``frame`` ('global' or 'local') is asked for [Hz]: the position at
    ``stream_hz``; for GPS the fix quality and the estimator status in the autopilot's
    dialect."""
    if frame == "local":
        return {"LOCAL_POSITION_NED": stream_hz}
    wanted = {"GLOBAL_POSITION_INT": stream_hz, "GPS_RAW_INT": min(stream_hz, QUALITY_HZ)}
    if autopilot == MAV_AUTOPILOT_ARDUPILOTMEGA:
        wanted["EKF_STATUS_REPORT"] = ESTIMATOR_HZ
    elif autopilot == MAV_AUTOPILOT_PX4:
        wanted["ESTIMATOR_STATUS"] = ESTIMATOR_HZ
    return wanted


@dataclass
class _Request:
    hz: float
    state: str = "asking"        # asking -> accepted | legacy
    tries: int = 0
    next_s: float = 0.0


@dataclass
class StreamRequester:
    """The requests to one source (module docstring). ``poll`` returns the messages to send."""

    frame: str
    stream_hz: float
    target: tuple[int, int] | None = None          # (sysid, compid) of the autopilot
    autopilot: int = MAV_AUTOPILOT_INVALID
    requests: dict[str, _Request] = field(default_factory=dict)
    arrivals: dict[str, deque[float]] = field(default_factory=dict)
    sent: int = 0

    def heartbeat(self, sysid: int, compid: int, autopilot: int, rx_s: float) -> None:
        """The selected source's heartbeat: an autopilot is asked for what is wanted."""
        if autopilot == MAV_AUTOPILOT_INVALID or self.stream_hz <= 0:
            return
        if self.target != (sysid, compid) or self.autopilot != autopilot:
            self.target, self.autopilot = (sysid, compid), autopilot
            self.requests = {name: _Request(hz, next_s=rx_s) for name, hz in
                             wanted_messages(self.frame, self.stream_hz, autopilot).items()}

    def arrived(self, kind: str, rx_s: float) -> None:
        q = self.arrivals.setdefault(kind, deque())
        q.append(rx_s)
        while q and q[0] < rx_s - RATE_WINDOW_S:
            q.popleft()

    def rate_hz(self, kind: str, now_s: float) -> float:
        """The measured rate of ``kind`` [Hz] over the last RATE_WINDOW_S (0 before the
        arrivals span RATE_MIN_SPAN_S: a few frames close together say nothing)."""
        q = [t for t in self.arrivals.get(kind, ()) if t >= now_s - RATE_WINDOW_S]
        return (len(q) - 1) / (q[-1] - q[0]) if len(q) >= 2 and \
            q[-1] - q[0] >= RATE_MIN_SPAN_S else 0.0

    def acked(self, command: int, result: int, rx_s: float) -> None:
        """A COMMAND_ACK: SET_MESSAGE_INTERVAL accepted or refused. One ack answers the oldest
        request still asking (autopilots answer in order)."""
        if command != MAV_CMD_SET_MESSAGE_INTERVAL:
            return
        asking = [r for r in self.requests.values() if r.state == "asking" and r.tries > 0]
        if not asking:
            return
        r = asking[0]
        if result == MAV_RESULT_ACCEPTED:
            r.state, r.next_s = "accepted", rx_s + CHECK_PERIOD_S
        else:
            r.state, r.next_s = "legacy", rx_s

    def rebooted(self, now_s: float) -> None:
        """The source rebooted: its port is back at its defaults; ask again."""
        for r in self.requests.values():
            r.state, r.tries, r.next_s = "asking", 0, now_s

    def poll(self, mav: Any, now_s: float) -> list[Any]:
        """The messages to send now (encoded by ``mav``, a pymavlink MAVLink object)."""
        if self.target is None:
            return []
        out = []
        sysid, compid = self.target
        for name, r in self.requests.items():
            if now_s < r.next_s:
                continue
            low = self.rate_hz(name, now_s) < LOW_RATE_FRACTION * r.hz
            if r.state == "accepted":
                r.next_s = now_s + CHECK_PERIOD_S
                if not low:
                    continue
                r.state, r.tries = "asking", 0
            if r.state == "asking":
                if r.tries >= RETRIES:
                    r.state = "legacy"
                else:
                    r.tries += 1
                    r.next_s = now_s + RETRY_S
                    out.append(mav.command_long_encode(
                        sysid, compid, MAV_CMD_SET_MESSAGE_INTERVAL, 0, message_id(name),
                        1e6 / r.hz, 0, 0, 0, 0, 0))
                    continue
            r.next_s = now_s + CHECK_PERIOD_S          # legacy
            if (low or r.tries < RETRIES + 1) and name in DATA_STREAMS:
                r.tries = RETRIES + 1
                group = DATA_STREAMS[name]   # one rate for the group: its fastest member's
                hz = max(q.hz for n, q in self.requests.items() if DATA_STREAMS.get(n) == group)
                out.append(mav.request_data_stream_encode(sysid, compid, group,
                                                          max(1, round(hz)), 1))
        self.sent += len(out)
        return out

    def describe(self, now_s: float) -> dict[str, dict[str, Any]]:
        """Per wanted message: asked rate, measured rate, request state."""
        return {name: {"asked_hz": r.hz, "rate_hz": round(self.rate_hz(name, now_s), 2),
                       "state": r.state} for name, r in self.requests.items()}
