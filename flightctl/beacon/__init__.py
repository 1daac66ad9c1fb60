"""The platform beacon link: signed MAVLink 2 from the landing platform's GPS.

``mavlink`` is the one place that imports pymavlink (MAVLink 2 selected first); ``signing``
checks signatures HMAC-first and manages key files; ``geodesy`` converts WGS84 fixes to the
local ENU frame; ``bridge`` reads the link and turns accepted fixes into ``PlatformFix``;
``monitor`` is the ``flightctl beacon monitor`` command.
"""
