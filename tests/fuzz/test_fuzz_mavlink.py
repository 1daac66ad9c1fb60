"""Fuzzing the beacon bridge's per-datagram handling (``BeaconBridge.handle_datagram``).

Three targets, each on a fresh bridge (bound to 127.0.0.1 port 0, reader thread not started):

1. random bytes;
2. mutated genuine signed frames: bit flips (signature, payload, header), truncations,
   concatenations with junk and with each other, replays;
3. frames that are structurally valid (right length, CRC and CRC_EXTRA) and correctly signed
   but carry random payloads of random message ids (a correctly keyed sender gone wrong).

Properties: no exception escapes and nothing hangs; every datagram is counted and ends up
accepted, verified-and-counted as a message, or rejected by reason; no accepted fix differs
from one the genuine encoder really sent (a fix is never accepted twice); and a fresh genuine
frame after the junk is accepted.
"""

from __future__ import annotations

import struct
import time
from typing import Any

import pytest
from hypothesis import example, given
from hypothesis import strategies as st
from pymavlink.generator.mavcrc import x25crc

from flightctl.beacon.bridge import BeaconBridge, BeaconFix, BridgeConfig
from flightctl.beacon.geodesy import DEFAULT_ORIGIN
from flightctl.beacon.mavlink import Encoder, mavlink2, signing_timestamp
from tests.fuzz.support import FUZZ, time_limit

pytestmark = pytest.mark.slow   # a search of thousands of cases: make test, not test-fast

KEY = bytes(range(32))
SYSID, COMPID = 42, 220
LAT0, LON0 = round(DEFAULT_ORIGIN.lat_deg * 1e7), round(DEFAULT_ORIGIN.lon_deg * 1e7)




class Genuine:
    """The genuine beacon: signed GLOBAL_POSITION_INT frames 100 ms apart; remembers every
    fix it sent as the bridge must report it."""

    def __init__(self) -> None:
        self.enc = Encoder(SYSID, COMPID, KEY, link_id=0)
        self.boot_ms = 10_000
        self.sent: dict[int, tuple[tuple[float, float, float], tuple[float, float, float]]] = {}

    def frame(self) -> bytes:
        self.boot_ms += 100
        lat, lon, alt_mm = LAT0 + self.boot_ms % 977, LON0 - self.boot_ms % 613, 280_000
        vx, vy, vz = self.boot_ms % 200 - 100, 50, -3
        msg = self.enc.mav.global_position_int_encode(self.boot_ms, lat, lon, alt_mm, 0,
                                                      vx, vy, vz, 0)
        pos = DEFAULT_ORIGIN.to_enu(lat * 1e-7, lon * 1e-7, alt_mm / 1000.0)
        self.sent[self.boot_ms] = (pos, (vy / 100.0, vx / 100.0, -vz / 100.0))
        return self.enc.encode(msg)

    def rx_s(self) -> float:
        """The arrival time matching the last frame (no delay, consistent clock)."""
        return 100.0 + self.boot_ms / 1000.0


def new_bridge() -> BeaconBridge:
    return BeaconBridge(BridgeConfig("udpin:127.0.0.1:0", KEY))


def totals(b: BeaconBridge) -> tuple[int, int, int, int]:
    st_ = b.stats()
    return (st_["datagrams"], st_["accepted"],
            sum(st_["rejected"].values()) + sum(st_["ignored"].values()),
            sum(st_["messages"].values()))


def feed(b: BeaconBridge, data: bytes, rx_s: float) -> None:
    """One datagram; it must be counted, and accepted, verified, rejected or ignored."""
    n0, acc0, rej0, msg0 = totals(b)
    with time_limit(2.0, f"handle_datagram({data[:40].hex()}...)"):
        b.handle_datagram(data, rx_s)
    n1, acc1, rej1, msg1 = totals(b)
    assert n1 == n0 + 1
    assert acc1 > acc0 or rej1 > rej0 or msg1 > msg0, \
        f"datagram {data[:40].hex()} left no trace in the counters"


def drained(b: BeaconBridge) -> list[BeaconFix]:
    out = []
    while not b.fixes.empty():
        out.append(b.fixes.get_nowait())
    return out


def check_fixes_are_genuine(fixes: list[BeaconFix], g: Genuine) -> None:
    seen = set()
    for f in fixes:
        assert f.time_boot_ms in g.sent, f"accepted a fix the beacon never sent: {f}"
        assert f.time_boot_ms not in seen, f"accepted the same fix twice: {f}"
        seen.add(f.time_boot_ms)
        pos, vel = g.sent[f.time_boot_ms]
        assert f.pos == pos and f.vel == vel and f.sysid == SYSID, f"altered fix accepted: {f}"


def then_genuine_is_accepted(b: BeaconBridge, g: Genuine) -> None:
    accepted = b.stats()["accepted"]
    g.boot_ms += 10_000                   # well past anything a mutation may have reached
    b.handle_datagram(g.frame(), g.rx_s())
    assert b.stats()["accepted"] == accepted + 1, b.stats()
    check_fixes_are_genuine(drained(b), g)


# ---- 1. random bytes -----------------------------------------------------------------------
@FUZZ
@given(st.lists(st.binary(max_size=300) | st.binary(min_size=1, max_size=20).map(
    lambda b: b"\xfd" + b), min_size=1, max_size=8))
@example([b""])
@example([b"\xfd"])
@example([b"\xfd\x09\x01\x00\x00\x2a\xdc\x21\x00\x00"])
def test_bridge_survives_random_bytes(datagrams: list[bytes]) -> None:
    b, g = new_bridge(), Genuine()
    try:
        for i, d in enumerate(datagrams):
            feed(b, d, 100.0 + i * 0.01)
        assert b.stats()["accepted"] == 0
        then_genuine_is_accepted(b, g)
    finally:
        b.close()


# ---- 2. mutated genuine signed frames ------------------------------------------------------
@st.composite
def mutated(draw: st.DrawFn, frames: list[bytes]) -> bytes:
    f = bytearray(draw(st.sampled_from(frames)))
    how = draw(st.sampled_from(["flip", "flip_signature", "flip_payload", "truncate", "junk",
                                "concat", "splice", "replay", "set_byte"]))
    if how in ("flip", "flip_signature", "flip_payload"):
        lo, hi = {"flip": (0, len(f)), "flip_signature": (len(f) - 6, len(f)),
                  "flip_payload": (10, len(f) - 15)}[how]
        for _ in range(draw(st.integers(1, 3))):
            i = draw(st.integers(lo, hi - 1))
            f[i] ^= 1 << draw(st.integers(0, 7))
    elif how == "set_byte":
        f[draw(st.integers(0, len(f) - 1))] = draw(st.integers(0, 255))
    elif how == "truncate":
        f = f[:draw(st.integers(0, len(f) - 1))]
    elif how == "junk":
        junk = draw(st.binary(min_size=1, max_size=40))
        f = bytearray(junk + f if draw(st.booleans()) else f + junk)
    elif how == "concat":
        f += draw(st.sampled_from(frames)) + draw(st.binary(max_size=8))
    elif how == "splice":                 # the head of one genuine frame, the tail of another
        other = draw(st.sampled_from(frames))
        cut = draw(st.integers(1, len(f) - 1))
        f = f[:cut] + other[cut:]
    return bytes(f)                       # "replay": the genuine bytes again


def genuine_stream(n: int) -> tuple[Genuine, list[bytes]]:
    g = Genuine()
    return g, [g.frame() for _ in range(n)]


@FUZZ
@given(st.data())
def test_mutated_signed_frames_are_never_accepted_as_altered_fixes(data: Any) -> None:
    g, frames = genuine_stream(4)
    b = new_bridge()
    try:
        b.handle_datagram(frames[0], g.rx_s() - 0.3)
        for i in range(data.draw(st.integers(1, 8))):
            feed(b, data.draw(mutated(frames)), g.rx_s() - 0.3 + 0.01 * i)
        check_fixes_are_genuine(drained(b), g)
        then_genuine_is_accepted(b, g)
    finally:
        b.close()


# ---- 3. structurally valid, correctly signed, random payloads ------------------------------
MSG_IDS = sorted(mavlink2.mavlink_map)
POSITION_IDS = [mavlink2.MAVLINK_MSG_ID_GLOBAL_POSITION_INT, mavlink2.MAVLINK_MSG_ID_GPS_RAW_INT,
                mavlink2.MAVLINK_MSG_ID_FOLLOW_TARGET, mavlink2.MAVLINK_MSG_ID_HEARTBEAT]


def build_frame(msgid: int, payload: bytes, seq: int, sysid: int, compid: int,
                link_id: int, ts: int, key: bytes | None) -> bytes:
    """A MAVLink 2 frame with a correct CRC (CRC_EXTRA of ``msgid`` when known) and, with a
    key, a correct signature."""
    incompat = 0x01 if key is not None else 0x00
    hdr = struct.pack("<BBBBBBBHB", 0xFD, len(payload), incompat, 0, seq & 0xFF, sysid, compid,
                      msgid & 0xFFFF, msgid >> 16)
    crc = x25crc(hdr[1:] + payload)
    cls = mavlink2.mavlink_map.get(msgid)
    if cls is not None:
        crc.accumulate(struct.pack("B", cls.crc_extra))
    frame = hdr + payload + struct.pack("<H", crc.crc)
    if key is None:
        return frame
    import hashlib
    frame += bytes([link_id]) + ts.to_bytes(6, "little")
    return frame + hashlib.sha256(key + frame).digest()[:6]


@st.composite
def keyed_garbage(draw: st.DrawFn, ts0: int) -> bytes:
    msgid = draw(st.sampled_from(POSITION_IDS) | st.sampled_from(MSG_IDS) |
                 st.integers(0, 0xFFFFFF))
    cls = mavlink2.mavlink_map.get(msgid)
    full = cls.unpacker.size if cls is not None else 40
    n = draw(st.integers(0, min(255, full + 4)) | st.just(full) | st.integers(0, 255))
    payload = draw(st.binary(min_size=n, max_size=n))
    return build_frame(msgid, payload, draw(st.integers(0, 255)),
                       draw(st.sampled_from([SYSID, 7, 0, 255])), draw(st.integers(0, 255)),
                       draw(st.integers(0, 3)), ts0 + draw(st.integers(-10, 10**6)),
                       draw(st.sampled_from([KEY, KEY, None, bytes(32)])))


@FUZZ
@given(st.data())
def test_well_formed_frames_with_random_payloads_never_raise(data: Any) -> None:
    ts0 = signing_timestamp()
    b = new_bridge()
    try:
        for i in range(data.draw(st.integers(1, 8))):
            feed(b, data.draw(keyed_garbage(ts0)), time.monotonic() + i * 0.01)
        for f in drained(b):              # whatever a keyed sender got accepted is well formed
            assert all(map(_finite, (*f.pos, *f.vel, f.t_s)))
    finally:
        b.close()


def _finite(v: float) -> bool:
    return v == v and abs(v) != float("inf")
