"""A rover autopilot as the platform source, over real UDP sockets on 127.0.0.1: the bridge
decodes its dialect, asks it for the rates it needs, judges its fixes, keeps their order
through late packets and a reboot, and keeps the signing state across its own restart.

The recorded log (tests/data/rover-sitl.tlog, tools/rover_tlog.py) is judged against what
pymavlink's own tlog reader finds in it, not against the bridge's idea of it."""

from __future__ import annotations

import itertools
import os
import socket
import threading
import time
from pathlib import Path

import numpy as np
import pytest

from flightctl.beacon.bridge import BeaconBridge, BridgeConfig
from flightctl.beacon.mavlink import EKF_POS_HORIZ_ABS, Encoder
from flightctl.beacon.signing import state_path_for
from sim.autopilot import ROVER_LOG, AutopilotConfig, SimAutopilot, record_tlog, rover_drive
from tests.integration.waiting import wait_for

KEY = bytes(range(32))
TLOG = Path(__file__).resolve().parents[1] / "data" / "rover-sitl.tlog"


class _VirtualClock:
    def __init__(self) -> None:
        self.t = 0.0

    def __call__(self) -> float:
        return self.t


def tlog_frames(path: Path) -> list[tuple[float, bytes]]:
    """(arrival time [s since 1970], frame bytes) of every frame, split with pymavlink's own
    parser (the file format: 8-byte big-endian microseconds, then one frame)."""
    os.environ["MAVLINK20"] = "1"
    from pymavlink import mavutil

    log = mavutil.mavlink_connection(str(path), dialect="ardupilotmega")
    out = []
    while (m := log.recv_match()) is not None:
        out.append((m._timestamp, bytes(m.get_msgbuf())))
    return out


def expected_from_log(path: Path) -> dict[str, object]:
    """What the bridge must make of the log, read with pymavlink: every GLOBAL_POSITION_INT
    is a fix when the newest GPS_RAW_INT before it has a 3D fix and the newest
    EKF_STATUS_REPORT an absolute position (else no fix, as is lat = lon = 0); of the fixes,
    those whose boot time is not newer than the newest before it are out of order, except
    on a clock restarted after silence (a reboot)."""
    os.environ["MAVLINK20"] = "1"
    from pymavlink import mavutil

    log = mavutil.mavlink_connection(str(path), dialect="ardupilotmega")
    gps_fix, ekf_ok = 0, False
    fixes, no_fix, late = [], 0, 0
    newest, last_rx = None, None
    while (m := log.recv_match()) is not None:
        kind = m.get_type()
        if kind == "GPS_RAW_INT":
            gps_fix = m.fix_type
        elif kind == "EKF_STATUS_REPORT":
            ekf_ok = bool(m.flags & EKF_POS_HORIZ_ABS)
        elif kind == "GLOBAL_POSITION_INT":
            if (m.lat == 0 and m.lon == 0) or gps_fix < 3 or not ekf_ok:
                no_fix += 1
                continue
            rebooted = last_rx is not None and m._timestamp - last_rx > 2.0
            last_rx = m._timestamp
            if newest is not None and m.time_boot_ms <= newest and not rebooted:
                late += 1
                continue
            newest = m.time_boot_ms
            fixes.append(m.time_boot_ms)
    return {"fixes": fixes, "no_fix": no_fix, "late": late}


def test_the_recorded_log_is_what_the_simulated_autopilot_records():
    assert record_tlog(ROVER_LOG, rover_drive, 45.0) == TLOG.read_bytes(), \
        "tests/data/rover-sitl.tlog is stale: python tools/rover_tlog.py --out it"


def test_a_recorded_rover_log_replays_through_the_bridge_in_its_order():
    frames = tlog_frames(TLOG)
    kinds = {bytes(f)[7] | bytes(f)[8] << 8 for _, f in frames}
    assert {163, 165, 178, 193} <= kinds     # AHRS, HWSTATUS, AHRS2, EKF_STATUS_REPORT
    want = expected_from_log(TLOG)
    assert want["no_fix"] >= 15 and want["late"] == 6 and len(want["fixes"]) > 60
    clock = _VirtualClock()
    t0 = frames[0][0]
    with BeaconBridge(BridgeConfig("udpin:127.0.0.1:0", insecure=True, heartbeat_hz=0.0,
                                   stream_hz=0.0), clock=clock) as bridge, \
            socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as tx:
        for n, (t, frame) in enumerate(frames, 1):
            clock.t = t - t0
            tx.sendto(frame, bridge.address)
            wait_for(lambda n=n: bridge.stats()["datagrams"] >= n)
        st = bridge.stats()
        events = bridge.drain_events()
    fixes = []
    while not bridge.fixes.empty():
        fixes.append(bridge.fixes.get_nowait())
    assert st["rejected"].get("malformed", 0) == 0 and st["ignored"] == {}
    assert [f.time_boot_ms for f in fixes] == want["fixes"]
    assert st["rejected"] == {"no_fix": want["no_fix"], "out_of_order": want["late"]}
    times = [f.t_s for f in fixes]
    assert all(b > a for a, b in itertools.pairwise(times)), "the track went back"
    assert [e for e in events if e[1] == "beacon_rebooted"], "the reboot was not recognised"
    quality = [(e[2]["landing_ok"], e[2]["why"]) for e in events
               if e[1] == "platform_fix_quality"]
    assert quality[:3] == [(False, "3D fix, landing needs RTK fixed"),
                           (False, "RTK float, landing needs RTK fixed"), (True, "RTK fixed")]
    landing = [f for f in fixes if f.landing_ok]
    assert landing and all(f.fix_type == 6 and f.h_acc_m == pytest.approx(0.014)
                           for f in landing)


def _serve(ap: SimAutopilot, bridge: BeaconBridge, seconds: float) -> threading.Thread:
    th = threading.Thread(target=ap.serve, args=(bridge.address, seconds), daemon=True)
    th.start()
    return th


def _drive(t: float) -> tuple[np.ndarray, np.ndarray]:
    return np.array([0.5 * t, 0.0, 0.3]), np.array([0.5, 0.0, 0.0])


def _on_virtual_time(ap: SimAutopilot, cfg: BridgeConfig, seconds: float,
                     step_s: float = 0.005) -> tuple[dict, list]:
    """The autopilot and the bridge over UDP on 127.0.0.1, on one virtual clock: each step
    sends what the autopilot has due, waits until the bridge read it, and hands the
    autopilot what the bridge sent back (its requests). (stats, accepted fixes)."""
    clock = _VirtualClock()
    with BeaconBridge(cfg, clock=clock) as bridge, \
            socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as port:
        port.bind(("127.0.0.1", 0))
        port.setblocking(False)
        sent = 0
        for k in range(round(seconds / step_s) + 1):
            clock.t = k * step_s
            for frame in ap.frames_due(clock.t):
                port.sendto(frame, bridge.address)
                sent += 1
            wait_for(lambda n=sent: bridge.stats()["datagrams"] >= n)
            ap.receive(port, clock.t)
        st = bridge.stats()
    fixes = []
    while not bridge.fixes.empty():
        fixes.append(bridge.fixes.get_nowait())
    return st, fixes


def test_the_bridge_gets_the_rate_it_asked_for_in_real_time():
    with BeaconBridge(BridgeConfig("udpin:127.0.0.1:0", KEY, stream_hz=20.0)) as bridge:
        ap = SimAutopilot(AutopilotConfig(), _drive, KEY)
        th = _serve(ap, bridge, 5.5)
        time.sleep(5.0)              # asked within a second, then a full 3 s rate window
        streams = bridge.stats()["streams"]
        th.join()
    assert ap.rates["GLOBAL_POSITION_INT"] == 20.0 and ap.commands
    assert streams["GLOBAL_POSITION_INT"]["rate_hz"] == pytest.approx(20.0, rel=0.05)
    assert streams["GPS_RAW_INT"]["rate_hz"] >= 0.95 * 5.0
    assert {s["state"] for s in streams.values()} == {"accepted"}


def test_an_autopilot_that_refuses_the_command_is_asked_by_data_stream():
    ap = SimAutopilot(AutopilotConfig(legacy=True), _drive, KEY)
    st, _ = _on_virtual_time(ap, BridgeConfig("udpin:127.0.0.1:0", KEY, stream_hz=20.0), 5.0)
    streams = st["streams"]
    assert ap.rates["GLOBAL_POSITION_INT"] == 20.0
    assert [c[0] for c in ap.commands].count("stream") >= 1
    assert streams["GLOBAL_POSITION_INT"]["rate_hz"] == pytest.approx(20.0, rel=0.05)
    assert {s["state"] for s in streams.values()} == {"legacy"}


def test_a_rebooted_autopilot_is_asked_again_and_its_fixes_carry_on():
    ap = SimAutopilot(AutopilotConfig(reboot_at_s=3.0), _drive, KEY)
    st, fixes = _on_virtual_time(ap, BridgeConfig("udpin:127.0.0.1:0", KEY, stream_hz=20.0),
                                 11.0)
    assert st["reboots"] == 1
    assert st["streams"]["GLOBAL_POSITION_INT"]["rate_hz"] == pytest.approx(20.0, rel=0.05)
    assert len([c for c in ap.commands if c[1] == 33]) >= 2   # asked again after it
    t = [f.t_s for f in fixes]
    assert all(b > a for a, b in itertools.pairwise(t))
    assert max(f.time_boot_ms for f in fixes[-5:]) < 10_000        # the new clock is used
    after = [f for f in fixes if f.time_boot_ms < 10_000]
    assert len(after) >= 0.9 * 20 * (11.0 - 3.0 - 3.0 - 1.0)      # 20 Hz again within 1 s


def _signed_traffic(n: int) -> list[bytes]:
    enc = Encoder(42, 220, KEY)
    return [enc.encode(enc.mav.global_position_int_encode(1000 + 100 * i, 452745000,
                                                          137213000, 280000, 0, 0, 0, 0, 0))
            for i in range(n)]


def _feed(bridge: BeaconBridge, frames: list[bytes]) -> dict:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as tx:
        for n, f in enumerate(frames, 1):
            tx.sendto(f, bridge.address)
            wait_for(lambda n=n: bridge.stats()["datagrams"] >= n)
    return bridge.stats()


def test_replayed_signed_bytes_are_refused_after_a_bridge_restart(tmp_path):
    state = str(state_path_for(tmp_path / "beacon.key"))
    recorded = _signed_traffic(6)
    cfg = BridgeConfig("udpin:127.0.0.1:0", KEY, signing_state=state, heartbeat_hz=0.0)
    with BeaconBridge(cfg) as first:
        assert _feed(first, recorded[:3])["accepted"] == 3
    assert (os.stat(state).st_mode & 0o077) == 0
    with BeaconBridge(cfg) as restarted:    # the same bytes again, and the ones never sent
        st = _feed(restarted, recorded)
    assert st["accepted"] == 0 and st["rejected"] == {"replay": 6}
    # Without the state the restart opens the window: what the file closes.
    with BeaconBridge(BridgeConfig("udpin:127.0.0.1:0", KEY, heartbeat_hz=0.0)) as forgetful:
        assert _feed(forgetful, recorded[:3])["accepted"] == 3


def test_an_autopilot_signing_from_a_saved_clock_is_taken_once_it_adopts_ours():
    # Its clock a day behind: refused as stale until the bridge's signed heartbeats pull it
    # forward, as the MAVLink library does on any newer signed frame it accepts.
    with BeaconBridge(BridgeConfig("udpin:127.0.0.1:0", KEY, stream_hz=10.0)) as bridge:
        ap = SimAutopilot(AutopilotConfig(sign_behind_s=86_400.0), _drive, KEY)
        th = _serve(ap, bridge, 3.0)
        th.join()
        st = bridge.stats()
    assert st["rejected"].get("stale_timestamp", 0) >= 1
    assert st["accepted"] > 10 and ap._sign_offset_s > -60.0


def test_a_mavlink1_port_is_refused_by_name_when_signing():
    os.environ["MAVLINK20"] = "1"
    from pymavlink.dialects.v10 import ardupilotmega as v1

    class Out:
        data = b""

        def write(self, b: bytes) -> None:
            Out.data = bytes(b)

    mav = v1.MAVLink(Out(), srcSystem=42, srcComponent=220)
    mav.send(mav.global_position_int_encode(1000, 452745000, 137213000, 280000, 0, 0, 0, 0, 0))
    with BeaconBridge(BridgeConfig("udpin:127.0.0.1:0", KEY, heartbeat_hz=0.0)) as bridge:
        st = _feed(bridge, [Out.data])
        events = bridge.drain_events()
    assert st["rejected"] == {"mavlink1": 1}
    assert [e[2]["reason"] for e in events if e[1] == "beacon_rejected"] == ["mavlink1"]
