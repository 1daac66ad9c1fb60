"""The simulated firmware's services on their own: limits and error codes as log.c has them,
the supervisor's watchdog, the quaternion codec, link impairments."""

from __future__ import annotations

import math
import struct

import numpy as np
import pytest

from flightctl.link.quatcompress import compress, decompress
from sim.crazyflie import supervisor as sup
from sim.crazyflie.crtp import MalformedPacketError, parse
from sim.crazyflie.logsvc import (
    CREATE_V2,
    E2BIG,
    EEXIST,
    ENOENT,
    ENOMEM,
    LOG_MAX_BLOCKS,
    LogService,
)
from sim.crazyflie.toc import LogVariable, pack_value, toc_crc
from sim.impair import ImpairedDirection, Impairments, is_streaming


def _service(n_vars: int = 140) -> LogService:
    return LogService([LogVariable("g", f"v{i}", "float", lambda i=i: float(i))
                       for i in range(n_vars)])


def _create(svc: LogService, block: int, var_ids: list[int], cmd: int = CREATE_V2) -> int:
    spec = b"".join(bytes([7]) + struct.pack("<H", v) for v in var_ids)
    (_, reply), = svc.handle(1, bytes([cmd, block]) + spec, 0)
    assert reply[0] == cmd and reply[1] == block
    return reply[2]


def test_log_block_limits_and_error_codes():
    svc = _service()
    assert _create(svc, 1, list(range(6))) == 0            # 24 bytes
    assert _create(svc, 2, list(range(7))) == E2BIG         # 28 > 26 bytes
    assert _create(svc, 1, [0]) == EEXIST
    assert _create(svc, 3, [999]) == ENOENT
    assert _create(svc, 4, [0], cmd=7) == ENOENT            # append to a missing block
    for b in range(2, LOG_MAX_BLOCKS + 1):
        assert _create(svc, b + 10, [0]) == 0
    assert _create(svc, 200, [0]) == ENOMEM                 # 17th block


def test_log_variable_limit_is_128_in_total():
    svc = LogService([LogVariable("g", f"b{i}", "u8", lambda: 1.0) for i in range(30)])

    def create_u8(block: int, n: int) -> int:
        spec = b"".join(bytes([1]) + struct.pack("<H", v) for v in range(n))
        half = 9 * 3  # one packet holds 9 operations; the rest go in appends
        (_, r), = svc.handle(1, bytes([CREATE_V2, block]) + spec[:half], 0)
        code = r[2]
        for i in range(half, len(spec), half):
            if code:
                break
            (_, r), = svc.handle(1, bytes([7, block]) + spec[i:i + half], 0)
            code = r[2]
        return code

    for b in range(1, 5):
        assert create_u8(b, 26) == 0                        # 4 x 26 = 104 operations
    assert create_u8(5, 24) == 0 and svc.total_ops == 128
    assert create_u8(6, 1) == ENOMEM


def test_log_trailing_partial_operation_is_ignored_like_the_firmware():
    svc = _service()
    spec = bytes([7]) + struct.pack("<H", 0) + bytes([7])   # cflib's dangling type byte
    (_, reply), = svc.handle(1, bytes([CREATE_V2, 5]) + spec, 0)
    assert reply[2] == 0 and len(svc.blocks[5].ops) == 1


def test_log_data_timestamp_period_and_radio_silence_reset():
    svc = _service()
    _create(svc, 1, [3])
    svc.handle(1, bytes([3, 1, 1]), 0)                      # start, 10 ms
    packets = [p for t in range(0, 100) for p in svc.tick(t, last_rx_ms=0)]
    assert len(packets) == 10
    block, ts = packets[1][0], int.from_bytes(packets[1][1:4], "little")
    assert block == 1 and ts == 10 and struct.unpack("<f", packets[1][4:])[0] == 3.0
    assert svc.tick(1101, last_rx_ms=100) == [] and svc.blocks == {}
    assert svc.dropped_resets == 1


def test_toc_crc_changes_with_the_table_and_saturating_pack():
    a = toc_crc([("g", "x", 7), ("g", "y", 7)])
    assert a != toc_crc([("g", "x", 7), ("g", "y", 6)]) != toc_crc([("g", "x", 7)])
    assert struct.unpack("<h", pack_value("<h", 1e9))[0] == 32767
    assert struct.unpack("<B", pack_value("<B", -5))[0] == 0


@pytest.mark.parametrize("datagram,reason", [(b"", "empty"), (bytes(32), "oversize")])
def test_malformed_datagrams_are_classified(datagram, reason):
    with pytest.raises(MalformedPacketError) as err:
        parse(datagram)
    assert err.value.reason == reason


def _run_supervisor(events: list[tuple[int, bool, int | None]]) -> list[sup.State]:
    """(now_ms, motors_on, setpoint_at_ms) -> supervisor state after each 40 ms tick."""
    s = sup.Supervisor()
    last_sp = None
    out = []
    for now, motors, sp in events:
        if sp is not None:
            last_sp = sp
        age = now - last_sp if last_sp is not None else 10 ** 9
        out.append(s.update(sup.Inputs(now, age, motors, False, False)))
    return out


def test_watchdog_levels_out_at_500_ms_and_locks_at_2_s():
    # Level-out keeps the thrust, so the motors run on after the last setpoint at 1 s.
    ticks = [(t, True, t if t <= 1000 else None) for t in range(0, 4000, 40)]
    states = dict(zip([t for t, _, _ in ticks], _run_supervisor(ticks), strict=True))
    assert states[960] == sup.State.FLYING
    assert states[1520] == sup.State.WARNING_LEVEL_OUT
    assert states[3080] in (sup.State.EXCEPT_FREE_FALL, sup.State.LOCKED)
    assert states[3960] == sup.State.LOCKED
    s = sup.Supervisor()
    s.state = sup.State.LOCKED
    assert s.info_bits >> 6 & 1 and not s.info_bits >> 4 & 1


def test_stop_setpoints_until_landed_avoid_the_lock():
    ticks = [(t, t <= 1000, t) for t in range(0, 5000, 40)]  # setpoints keep coming
    states = _run_supervisor(ticks)
    assert sup.State.LOCKED not in states and sup.State.LANDED in states


def test_quaternion_codec_round_trip():
    rng = np.random.default_rng(0)
    for _ in range(200):
        q = rng.normal(size=4)
        q /= np.linalg.norm(q)
        back = np.array(decompress(compress(tuple(q))))
        assert min(np.abs(back - q).max(), np.abs(back + q).max()) < 3e-3


def test_impairments_drop_streams_but_retransmit_requests():
    imp = Impairments(latency_ms=10, loss=0.3, outages=((5.0, 1.0),))
    down = ImpairedDirection(imp, np.random.default_rng(1))
    setpoint, toc_request = bytes([0x3C]) + bytes(14), bytes([0x5C, 3])
    assert is_streaming(setpoint) and not is_streaming(toc_request)
    got = [down.schedule(1.0, is_streaming(setpoint)) for _ in range(1000)]
    assert 200 < sum(t is None for t in got) < 400
    req = [down.schedule(2.0, False) for _ in range(200)]
    assert all(t is not None and t >= 2.0 + 0.010 for t in req) and down.retransmitted > 0
    assert down.schedule(5.5, False) is None and down.blacked_out == 1
    times = [t for t in got + req if t is not None]
    assert times == sorted(times), "delivery must stay in order"
    assert math.isfinite(times[-1])
