"""MAVLink 2 message signing: verification with the HMAC checked first, and key files.

A signed frame ends with link_id (1 byte), timestamp (6 bytes, little endian, 10 us units since
2015-01-01) and signature = SHA-256(key || frame without the signature)[:6]. A frame is
accepted when, in this order:

1. the signature matches (otherwise ``bad_signature``; nothing about the frame is remembered,
   so a forged frame with a future timestamp cannot lock the genuine stream out, unlike
   pymavlink 2.4.50, which stores the stream timestamp before comparing the HMAC);
2. its timestamp is at most ``future_s`` ahead of our wall clock (``future_timestamp``: a
   correctly keyed sender with a broken clock would otherwise drag our clock into the future);
3. on a known stream (link_id, sysid, compid) the timestamp increased (``replay``), and a new
   stream is at most ``window_s`` behind our clock (``stale_timestamp``).
"""

from __future__ import annotations

import hashlib
import hmac
import os
import secrets
import stat
import time
from collections.abc import Callable
from pathlib import Path

from flightctl.beacon.mavlink import SIGNING_TICKS_PER_S, signing_timestamp
from flightctl.errors import ConfigError

KEY_LEN = 32
SIGNATURE_BLOCK_LEN = 13
V2_MARKER = 0xFD
IFLAG_SIGNED = 0x01


def is_signed(frame: bytes) -> bool:
    return len(frame) > SIGNATURE_BLOCK_LEN and frame[0] == V2_MARKER and \
        bool(frame[2] & IFLAG_SIGNED)


class SignatureVerifier:
    """Checks signed frames against one key (module docstring for the order of checks)."""

    def __init__(self, key: bytes, window_s: float = 60.0, future_s: float = 60.0,
                 clock: Callable[[], float] = time.time) -> None:
        if len(key) != KEY_LEN:
            raise ValueError(f"a MAVLink signing key is {KEY_LEN} bytes, got {len(key)}")
        self.key = key
        self.window = int(window_s * SIGNING_TICKS_PER_S)
        self.future = int(future_s * SIGNING_TICKS_PER_S)
        self.clock = clock
        self.streams: dict[tuple[int, int, int], int] = {}
        self.timestamp = 0

    def check(self, frame: bytes, sysid: int, compid: int) -> str | None:
        """None when the frame is accepted, else the rejection reason."""
        if not is_signed(frame):
            return "unsigned"
        expected = hashlib.sha256(self.key + frame[:-6]).digest()[:6]
        if not hmac.compare_digest(expected, frame[-6:]):
            return "bad_signature"
        ts = int.from_bytes(frame[-12:-6], "little")
        now = signing_timestamp(self.clock())
        if ts > now + self.future:
            return "future_timestamp"
        own = max(self.timestamp, now)
        stream = (frame[-SIGNATURE_BLOCK_LEN], sysid, compid)
        last = self.streams.get(stream)
        if last is not None and ts <= last:
            return "replay"
        if last is None and ts + self.window < own:
            return "stale_timestamp"
        self.streams[stream] = ts
        self.timestamp = max(own, ts)
        return None


def generate_key_file(path: str | Path, overwrite: bool = False) -> Path:
    """Write 32 random bytes (``secrets``) to ``path`` with mode 0600; refuse to overwrite an
    existing key unless told to (the other end would silently stop verifying)."""
    p = Path(path)
    if p.exists() and not overwrite:
        raise ConfigError(f"{p}: key file exists; pass --force to replace it")
    p.parent.mkdir(parents=True, exist_ok=True)
    flags = os.O_WRONLY | os.O_CREAT | os.O_TRUNC
    fd = os.open(p, flags, 0o600)
    try:
        os.fchmod(fd, 0o600)
        os.write(fd, secrets.token_bytes(KEY_LEN))
    finally:
        os.close(fd)
    return p


def load_key_file(path: str | Path) -> bytes:
    """The 32-byte key in ``path``; an error names the file when it is missing, has the wrong
    length, or is readable by group or others."""
    p = Path(path)
    try:
        mode = p.stat().st_mode
        data = p.read_bytes()
    except OSError as exc:
        raise ConfigError(f"{p}: cannot read signing key: {exc.strerror}") from exc
    if mode & (stat.S_IRWXG | stat.S_IRWXO):
        raise ConfigError(f"{p}: signing key is accessible by group/others "
                          f"(mode {stat.S_IMODE(mode):04o}); chmod 600 it")
    if len(data) != KEY_LEN:
        raise ConfigError(f"{p}: signing key must be {KEY_LEN} bytes, got {len(data)}")
    return data
