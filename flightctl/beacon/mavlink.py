"""The single import point of pymavlink in flightctl, with MAVLink 2 selected first.

pymavlink picks its wire version from the ``MAVLINK20`` environment variable when a dialect is
first loaded; a connection that starts on MAVLink 1 silently discards its signing setup when
it upgrades. Importing the v2.0 ``common`` dialect module directly (after setting the variable,
for any later ``mavutil`` user in the process) makes every parser and encoder here MAVLink 2.
"""

from __future__ import annotations

import os
import time
from typing import Any

os.environ["MAVLINK20"] = "1"

from pymavlink.dialects.v20 import common as mavlink2

SIGNING_EPOCH_UNIX_S = 1420070400.0
"""MAVLink signing timestamps count 10 microsecond units since 2015-01-01 00:00:00 UTC."""

SIGNING_TICKS_PER_S = 100_000

MAV_TYPE_GPS = mavlink2.MAV_TYPE_GPS
MAV_AUTOPILOT_INVALID = mavlink2.MAV_AUTOPILOT_INVALID
MAV_STATE_ACTIVE = mavlink2.MAV_STATE_ACTIVE
MAV_TYPE_GCS = mavlink2.MAV_TYPE_GCS
MAV_COMP_ID_GPS = 220
MAV_COMP_ID_MISSIONPLANNER = 190
MAV_FRAME_LOCAL_NED = mavlink2.MAV_FRAME_LOCAL_NED
MAV_FRAME_BODY_FRD = mavlink2.MAV_FRAME_BODY_FRD
GPS_FIX_TYPE_3D = 3
GPS_FIX_TYPE_RTK_FIXED = 6
UNKNOWN_HEADING = 65535


def signing_timestamp(unix_s: float | None = None) -> int:
    """The signing timestamp for wall-clock time ``unix_s`` (default now):
    ts = (t_unix - 1420070400 s) * 1e5."""
    t = time.time() if unix_s is None else unix_s
    return int((t - SIGNING_EPOCH_UNIX_S) * SIGNING_TICKS_PER_S)


def new_parser() -> Any:
    """A MAVLink 2 parser that returns bad data as ``BAD_DATA`` messages instead of raising;
    signature checking is left to :mod:`flightctl.beacon.signing` (HMAC first)."""
    mav = mavlink2.MAVLink(None)
    mav.robust_parsing = True
    return mav


class _Outbox:
    """A file-like sink that keeps what pymavlink writes, so encoders return bytes."""

    def __init__(self) -> None:
        self.frames: list[bytes] = []

    def write(self, data: bytes) -> None:
        self.frames.append(bytes(data))


class Encoder:
    """Encodes messages as one MAVLink 2 system/component, signed when a key is given; the
    signing timestamp is refreshed from the wall clock before every frame (pymavlink only adds
    1 per frame, which leaves a sender that idles behind real time and gets it rejected)."""

    def __init__(self, sysid: int, compid: int, key: bytes | None = None, link_id: int = 0,
                 clock: Any = time.time) -> None:
        self._out = _Outbox()
        self.mav = mavlink2.MAVLink(self._out, srcSystem=sysid, srcComponent=compid)
        self.clock = clock
        if key is not None:
            self.mav.signing.secret_key = key
            self.mav.signing.sign_outgoing = True
            self.mav.signing.link_id = link_id

    def encode(self, msg: Any) -> bytes:
        s = self.mav.signing
        if s.sign_outgoing:
            s.timestamp = max(s.timestamp, signing_timestamp(self.clock()))
        self.mav.send(msg)
        return self._out.frames.pop()
