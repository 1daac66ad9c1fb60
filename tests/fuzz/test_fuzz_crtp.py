"""Fuzzing the SITL firmware's CRTP datagram handler (``SimulatedCrazyflie.receive``).

In process: random datagrams of 0..40 bytes, and structured ones (a valid header of every port
and channel the firmware implements with random or nearly valid payloads). Property: ``receive``
never raises or hangs, every datagram is counted exactly once (handled, or malformed by
reason), the onboard loop keeps running afterwards, and a valid request still gets its correct
answer. End to end: 1000 random datagrams over real UDP (127.0.0.1) into a running SITL world,
then the unmodified cflib ``SyncCrazyflie`` connects over udp:// and fetches both TOCs.
"""

from __future__ import annotations

import contextlib
import math
import random
import socket
import struct
import time

import numpy as np
import pytest
from hypothesis import example, given
from hypothesis import strategies as st

from sim.crazyflie import supervisor as sup
from sim.crazyflie.crtp import MAX_PAYLOAD, Port
from sim.crazyflie.firmware import Sensors, SimulatedCrazyflie
from sim.crazyflie.tables import default_params
from tests.fuzz.support import FUZZ, time_limit

pytestmark = pytest.mark.slow   # a search of thousands of cases: make test, not test-fast

# ---- strategies ---------------------------------------------------------------------------
IMPLEMENTED = (Port.PARAM, Port.COMMANDER, Port.MEM, Port.LOG, Port.LOCALIZATION,
               Port.COMMANDER_GENERIC, Port.SUPERVISOR, Port.PLATFORM, Port.LINK)
N_LOG_VARS = 65
PARAM_NAMES = [p.full_name for p in default_params()]
N_PARAMS = len(PARAM_NAMES)

floats32 = st.floats(width=32, allow_nan=True, allow_infinity=True)
f32 = floats32.map(lambda v: struct.pack("<f", v))
small_id = st.integers(0, 0xFFFF) | st.integers(0, N_PARAMS + 2) | st.integers(0, N_LOG_VARS + 2)


def header(port: int, channel: int, reserved: int = 0) -> int:
    return (port & 0x0F) << 4 | (reserved & 0x03) << 2 | (channel & 0x03)


@st.composite
def structured_header(draw: st.DrawFn) -> bytes:
    """A valid header of any port (implemented or not), reserved bits as cflib may set them,
    and a payload of up to 30 bytes."""
    port = draw(st.sampled_from(IMPLEMENTED) | st.integers(0, 15))
    return bytes([header(port, draw(st.integers(0, 3)), draw(st.integers(0, 3)))]) + \
        draw(st.binary(max_size=MAX_PAYLOAD))


@st.composite
def log_request(draw: st.DrawFn) -> bytes:
    ch = draw(st.sampled_from([0, 1, 2, 3]))
    cmd = draw(st.integers(0, 9) | st.integers(0, 255))
    if ch == 1 and draw(st.booleans()):   # block create/append with nearly valid operations
        ops = draw(st.lists(st.tuples(st.integers(0, 255),
                                      st.integers(0, N_LOG_VARS + 2) | st.just(0xFFFF)),
                            max_size=10))
        body = bytes([draw(st.integers(0, 255))]) + b"".join(
            bytes([t]) + struct.pack("<H", v) for t, v in ops)
    else:
        body = draw(st.binary(max_size=4)) if draw(st.booleans()) else \
            struct.pack("<H", draw(small_id))
    return bytes([header(Port.LOG, ch), cmd]) + body[:MAX_PAYLOAD - 1]


@st.composite
def param_request(draw: st.DrawFn) -> bytes:
    ch = draw(st.integers(0, 3))
    ident = struct.pack("<H", draw(small_id))
    value = draw(f32 | st.binary(max_size=9) | st.integers(0, 255).map(lambda v: bytes([v])))
    if ch == 0:
        payload = bytes([draw(st.integers(0, 5))]) + ident
    elif ch == 1:
        payload = ident
    elif ch == 2:
        payload = ident + value
    elif draw(st.booleans()):             # set by name: a real or mangled name, any type byte
        name = draw(st.sampled_from(PARAM_NAMES) | st.text(max_size=12))
        group, _, short = name.partition(".")
        payload = bytes([0]) + group.encode()[:12] + b"\0" + short.encode()[:12] + b"\0" + \
            bytes([draw(st.integers(0, 255))]) + value
    else:
        payload = bytes([draw(st.integers(0, 10))]) + ident
    return bytes([header(Port.PARAM, ch)]) + payload[:MAX_PAYLOAD]


@st.composite
def commander_request(draw: st.DrawFn) -> bytes:
    if draw(st.booleans()):               # legacy RPYT: 3 floats and a u16, or a wrong length
        body = b"".join(draw(st.lists(f32, min_size=3, max_size=3))) + \
            struct.pack("<H", draw(st.integers(0, 0xFFFF)))
        if draw(st.booleans()):
            body = body[:draw(st.integers(0, 16))]
        return bytes([header(Port.COMMANDER, draw(st.integers(0, 3)))]) + body
    ch = draw(st.integers(0, 3))
    kind = draw(st.sampled_from([0, 7, 8, 10]) | st.integers(0, 255))
    body = bytes([kind]) + b"".join(draw(st.lists(f32, min_size=0, max_size=5)))
    if ch == 1 and draw(st.booleans()):   # meta command: 5 bytes
        body = bytes([draw(st.integers(0, 2))]) + draw(st.binary(min_size=3, max_size=5))
    return bytes([header(Port.COMMANDER_GENERIC, ch)]) + body[:MAX_PAYLOAD]


@st.composite
def small_port_request(draw: st.DrawFn) -> bytes:
    """Supervisor (port 9), localization e-stop (6), memory (4), platform (13), link (15)."""
    port = draw(st.sampled_from([Port.SUPERVISOR, Port.LOCALIZATION, Port.MEM, Port.PLATFORM,
                                 Port.LINK]))
    ch = draw(st.integers(0, 3))
    cmd = draw(st.integers(0, 0x0D) | st.integers(0, 255))
    tail = draw(st.binary(max_size=MAX_PAYLOAD - 1))
    payload = draw(st.sampled_from([b"", bytes([cmd]), bytes([cmd]) + tail]))
    return bytes([header(port, ch)]) + payload


raw_datagram = st.binary(max_size=40) | st.binary(min_size=MAX_PAYLOAD + 1, max_size=40)
datagram = st.one_of(raw_datagram, structured_header(), log_request(), param_request(),
                     commander_request(), small_port_request())


# ---- the property -------------------------------------------------------------------------
def _hover() -> Sensors:
    return Sensors(np.array([0.0, 0.0, 0.5]), np.zeros(3), np.array([1.0, 0.0, 0.0, 0.0]),
                   np.zeros(3), np.zeros(3), (0.0, 0.0, 1.0))


REFERENCE = SimulatedCrazyflie(np.random.default_rng(0))
LOG_TOC_INFO = bytes([header(Port.LOG, 0), 3])
PARAM_TOC_INFO = bytes([header(Port.PARAM, 0), 3])
EXPECTED_LOG_INFO = REFERENCE.receive(LOG_TOC_INFO, 0)
EXPECTED_PARAM_INFO = REFERENCE.receive(PARAM_TOC_INFO, 0)


def _counted(fw: SimulatedCrazyflie) -> int:
    return sum(fw.counters.malformed.values()) + sum(fw.counters.handled.values())


@FUZZ
@given(st.lists(datagram, min_size=1, max_size=12))
@example([b""])
@example([bytes(40)])
@example([bytes([header(Port.SUPERVISOR, 1)])])                    # port 9 without a command
@example([bytes([header(Port.PARAM, 2)]) + struct.pack("<H", 0) + struct.pack("<f", math.nan)])
def test_firmware_survives_any_datagram(datagrams: list[bytes]) -> None:
    fw = SimulatedCrazyflie(np.random.default_rng(0))
    fw.supervisor.state = sup.State.READY_TO_FLY   # armed: setpoints reach the loops
    fw.supervisor.armed = True
    sensors = _hover()
    now = 0
    for d in datagrams:
        before = _counted(fw)
        malformed = dict(fw.counters.malformed)
        with time_limit(1.0, f"receive({d.hex()})"):
            replies = fw.receive(d, now)
        assert _counted(fw) == before + 1, f"datagram {d.hex()} was not counted exactly once"
        assert all(isinstance(r, bytes) and 1 <= len(r) <= MAX_PAYLOAD + 1 for r in replies)
        if not d:
            assert fw.counters.malformed["empty"] == malformed.get("empty", 0) + 1
        elif len(d) > MAX_PAYLOAD + 1:
            assert fw.counters.malformed["oversize"] == malformed.get("oversize", 0) + 1
        with time_limit(1.0, "tick"):                   # the onboard loop runs on
            for _ in range(5):                          # rate, attitude and position loops
                fw.tick(now, sensors)
                now += 1
    hover = bytes([header(Port.COMMANDER_GENERIC, 0), 10]) + struct.pack("<ffff", 0, 0, 0, 0.5)
    for _ in range(30):                                 # then a valid hover setpoint flies
        if now % 10 == 0:
            fw.receive(hover, now)
        fw.tick(now, sensors)
        now += 1
    assert all(isinstance(m, int) and 0 <= m <= 65535 for m in fw.motors)
    assert fw.receive(LOG_TOC_INFO, now) == EXPECTED_LOG_INFO
    assert fw.receive(PARAM_TOC_INFO, now) == EXPECTED_PARAM_INFO
    assert fw.receive(bytes([0xFC, 1, 2, 3]), now) == [bytes([0xF0, 1, 2, 3])]


# ---- end to end over UDP ------------------------------------------------------------------
def _junk(rng: random.Random, n: int) -> list[bytes]:
    """``n`` random datagrams: raw bytes, and random payloads behind valid headers."""
    out = []
    for _ in range(n):
        if rng.random() < 0.5:
            out.append(rng.randbytes(rng.randrange(0, 41)))
        else:
            port = rng.choice([int(p) for p in IMPLEMENTED])
            out.append(bytes([header(port, rng.randrange(4), rng.randrange(4))]) +
                       rng.randbytes(rng.randrange(0, MAX_PAYLOAD + 1)))
    return out


def test_sitl_world_survives_1000_random_datagrams_then_cflib_connects(tmp_path):
    from flightctl.sitl import Sitl
    from tests.integration.cfclient import connect

    junk = _junk(random.Random(8), 1000)
    with Sitl() as s:
        with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as sock:
            sock.setblocking(False)
            for i, d in enumerate(junk):
                sock.sendto(d, ("127.0.0.1", s.port))
                if i % 50 == 49:
                    time.sleep(0.02)    # pace: the world reads at 1 kHz, the kernel drops excess
                    with contextlib.suppress(BlockingIOError):
                        while sock.recv(64):
                            pass
        time.sleep(0.2)
        assert s.proc is not None and s.proc.poll() is None, "the SITL world died"
        with connect(s.uri, str(tmp_path)) as scf:
            scf.wait_for_params()
            assert scf.is_link_open()
            assert scf.cf.log.toc.get_element_by_complete_name("stateEstimate.x") is not None
            assert scf.cf.param.get_value("pid_rate.roll_kp") is not None
    report = s.report
    assert report is not None
    counted = sum(report["malformed"].values())
    assert counted >= 300, f"only {counted} of the junk datagrams were counted as malformed"
    assert report["uplink"]["received"] >= 800
