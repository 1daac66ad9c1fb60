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

A MAVLink 1 frame cannot carry a signature: with a key it is refused as ``mavlink1`` (the
sender's port must be switched to MAVLink 2), not as plain ``unsigned``.

The streams' last timestamps persist (:class:`SigningState`, a file beside the key, written at
most every ``SAVE_PERIOD_S`` and on close), so a restarted bridge knows them: signed bytes
recorded before the restart are replays, not new streams inside the 60 s window. Loaded, each
stream's timestamp is advanced by SAVE_PERIOD_S, covering what was accepted after the last
save. A stream known from the file is also taken when its timestamp is older than our clock
by more than the window, as long as it increased: an ArduPilot autopilot signs with the
timestamp it saved at shutdown until it has GPS time, which may be days behind (our signed
heartbeats also move its clock forward: it adopts a newer timestamp from any signed frame it
accepts).
"""

from __future__ import annotations

import contextlib
import hashlib
import hmac
import json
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
V1_MARKER = 0xFE
V2_MARKER = 0xFD
IFLAG_SIGNED = 0x01
SAVE_PERIOD_S = 1.0
STATE_SUFFIX = ".signing-state.json"


def is_signed(frame: bytes) -> bool:
    return len(frame) > SIGNATURE_BLOCK_LEN and frame[0] == V2_MARKER and \
        bool(frame[2] & IFLAG_SIGNED)


Stream = tuple[int, int, int]
"""(link_id, sysid, compid)."""


def state_path_for(key_path: str | Path) -> Path:
    """Where the signing state of the key at ``key_path`` is kept: beside it."""
    p = Path(key_path)
    return p.with_name(p.name + STATE_SUFFIX)


class SigningState:
    """The streams' last timestamps in a JSON file (module docstring), written atomically with
    mode 0600. A file that cannot be read is an error naming it: a bridge that forgot it would
    reopen the replay window."""

    def __init__(self, path: str | Path) -> None:
        self.path = Path(path)
        self._saved_s = -float("inf")

    def load(self) -> tuple[dict[Stream, int], int]:
        """(streams, timestamp), each advanced by SAVE_PERIOD_S; empty without a file."""
        if not self.path.exists():
            return {}, 0
        try:
            data = json.loads(self.path.read_text(encoding="utf-8"))
            margin = int(SAVE_PERIOD_S * SIGNING_TICKS_PER_S)
            streams = {(int(s["link"]), int(s["sysid"]), int(s["compid"])):
                       int(s["timestamp"]) + margin for s in data["streams"]}
            return streams, int(data["timestamp"]) + margin
        except (OSError, ValueError, KeyError, TypeError) as exc:
            raise ConfigError(f"{self.path}: unreadable signing state ({exc}); remove it only "
                              "if no recorded beacon traffic can reach this bridge") from exc

    def save(self, streams: dict[Stream, int], timestamp: int, now_s: float,
             force: bool = False) -> None:
        """Write the state, at most every SAVE_PERIOD_S unless ``force``."""
        if not force and now_s - self._saved_s < SAVE_PERIOD_S:
            return
        self._saved_s = now_s
        body = json.dumps({"timestamp": timestamp, "streams": [
            {"link": k[0], "sysid": k[1], "compid": k[2], "timestamp": v}
            for k, v in sorted(streams.items())]})
        tmp = self.path.with_name(self.path.name + ".tmp")
        with contextlib.suppress(OSError):   # a full disk must not stop the beacon link
            fd = os.open(tmp, os.O_WRONLY | os.O_CREAT | os.O_TRUNC, 0o600)
            try:
                os.write(fd, body.encode())
            finally:
                os.close(fd)
            os.replace(tmp, self.path)


class SignatureVerifier:
    """Checks signed frames against one key (module docstring for the order of checks);
    with ``state`` the streams persist across restarts."""

    def __init__(self, key: bytes, window_s: float = 60.0, future_s: float = 60.0,
                 clock: Callable[[], float] = time.time,
                 state: SigningState | None = None) -> None:
        if len(key) != KEY_LEN:
            raise ValueError(f"a MAVLink signing key is {KEY_LEN} bytes, got {len(key)}")
        self.key = key
        self.window = int(window_s * SIGNING_TICKS_PER_S)
        self.future = int(future_s * SIGNING_TICKS_PER_S)
        self.clock = clock
        self.state = state
        self.streams: dict[Stream, int] = {}
        self.timestamp = 0
        self.persisted: set[Stream] = set()
        if state is not None:
            self.streams, self.timestamp = state.load()
            self.persisted = set(self.streams)

    def save(self, force: bool = False) -> None:
        """Persist the streams (at most every SAVE_PERIOD_S unless ``force``)."""
        if self.state is not None:
            self.state.save(self.streams, self.timestamp, self.clock(), force)

    def check(self, frame: bytes, sysid: int, compid: int) -> str | None:
        """None when the frame is accepted, else the rejection reason."""
        if frame[:1] == bytes([V1_MARKER]):
            return "mavlink1"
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
        # A persisted stream behind our clock (an autopilot before GPS time) must not pull
        # our timestamp back; a live one pushes it forward as before.
        self.timestamp = max(own, ts)
        self.save()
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
