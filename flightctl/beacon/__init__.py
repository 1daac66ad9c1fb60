"""The platform beacon link: signed MAVLink 2 from the landing platform's GPS.

``mavlink`` is the one place that imports pymavlink (MAVLink 2 selected first); ``signing``
checks signatures HMAC-first and manages key files; ``geodesy`` converts WGS84 fixes to the
local ENU frame; ``bridge`` reads the link and turns accepted fixes into ``PlatformFix``;
``monitor`` is the ``flightctl beacon monitor`` command.
"""

POSITION_MESSAGES = ("global_position_int", "local_position_ned", "odometry", "att_pos_mocap")
"""The platform positions a beacon can send: GPS, or a rover autopilot's local NED frame."""

DEFAULT_LISTEN_PORT = 14560
"""Where fly and align listen: not 14550, the port every ground station listens on; give the
rover a telemetry output of its own to this port (docs/hardware.md)."""
