"""The single import point of pymavlink in flightctl, with MAVLink 2 selected first, in the
``ardupilotmega`` dialect: a superset of ``common`` (which PX4 speaks), so an ArduPilot rover's
AHRS, EKF_STATUS_REPORT or HWSTATUS decode as the messages they are, not as junk.

pymavlink picks its wire version from the ``MAVLINK20`` environment variable when a dialect is
first loaded; a connection that starts on MAVLink 1 silently discards its signing setup when
it upgrades. Importing the v2.0 dialect module directly (after setting the variable,
for any later ``mavutil`` user in the process) makes every parser and encoder here MAVLink 2.
"""

from __future__ import annotations

import os
import time
from typing import Any

os.environ["MAVLINK20"] = "1"

from pymavlink.dialects.v20 import ardupilotmega as mavlink2

SIGNING_EPOCH_UNIX_S = 1420070400.0
"""MAVLink signing timestamps count 10 microsecond units since 2015-01-01 00:00:00 UTC."""

SIGNING_TICKS_PER_S = 100_000

MAV_TYPE_GPS = mavlink2.MAV_TYPE_GPS
MAV_AUTOPILOT_INVALID = mavlink2.MAV_AUTOPILOT_INVALID
MAV_STATE_ACTIVE = mavlink2.MAV_STATE_ACTIVE
MAV_TYPE_ONBOARD_CONTROLLER = mavlink2.MAV_TYPE_ONBOARD_CONTROLLER
MAV_TYPE_GROUND_ROVER = mavlink2.MAV_TYPE_GROUND_ROVER
MAV_AUTOPILOT_ARDUPILOTMEGA = mavlink2.MAV_AUTOPILOT_ARDUPILOTMEGA
MAV_AUTOPILOT_PX4 = mavlink2.MAV_AUTOPILOT_PX4
MAV_COMP_ID_AUTOPILOT1 = mavlink2.MAV_COMP_ID_AUTOPILOT1
MAV_COMP_ID_GPS = 220
MAV_COMP_ID_ONBOARD_COMPUTER = mavlink2.MAV_COMP_ID_ONBOARD_COMPUTER
MAV_CMD_SET_MESSAGE_INTERVAL = mavlink2.MAV_CMD_SET_MESSAGE_INTERVAL
MAV_RESULT_ACCEPTED = mavlink2.MAV_RESULT_ACCEPTED
MAV_RESULT_UNSUPPORTED = mavlink2.MAV_RESULT_UNSUPPORTED
MAV_DATA_STREAM_POSITION = mavlink2.MAV_DATA_STREAM_POSITION
MAV_DATA_STREAM_EXTENDED_STATUS = mavlink2.MAV_DATA_STREAM_EXTENDED_STATUS
MAV_DATA_STREAM_EXTRA3 = mavlink2.MAV_DATA_STREAM_EXTRA3
EKF_POS_HORIZ_ABS = mavlink2.EKF_POS_HORIZ_ABS
EKF_UNINITIALIZED = mavlink2.EKF_UNINITIALIZED
EKF_GPS_GLITCHING = mavlink2.EKF_GPS_GLITCHING
ESTIMATOR_POS_HORIZ_ABS = mavlink2.ESTIMATOR_POS_HORIZ_ABS
ESTIMATOR_GPS_GLITCH = mavlink2.ESTIMATOR_GPS_GLITCH
MAV_FRAME_LOCAL_NED = mavlink2.MAV_FRAME_LOCAL_NED
MAV_FRAME_BODY_FRD = mavlink2.MAV_FRAME_BODY_FRD
GPS_FIX_TYPE_3D = 3
GPS_FIX_TYPE_RTK_FLOAT = 5
GPS_FIX_TYPE_RTK_FIXED = 6
GPS_FIX_NAMES = {0: "no GPS", 1: "no fix", 2: "2D fix", 3: "3D fix", 4: "DGPS",
                 5: "RTK float", 6: "RTK fixed", 7: "static", 8: "PPP"}


def message_id(name: str) -> int:
    """The MAVLink message id of ``name`` (e.g. GLOBAL_POSITION_INT -> 33)."""
    return int(getattr(mavlink2, f"MAVLINK_MSG_ID_{name}"))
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
