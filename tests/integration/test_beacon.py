"""The signed MAVLink beacon link over real UDP sockets on 127.0.0.1 (and a pty for serial):
the simulated beacon, the bridge, and what an attacker on the link can and cannot do."""

from __future__ import annotations

import json
import math
import os
import secrets
import socket
import stat
import subprocess
import sys
import time
from collections.abc import Callable

import numpy as np
import pytest

from flightctl.beacon.bridge import BeaconBridge, BridgeConfig
from flightctl.beacon.mavlink import Encoder
from flightctl.beacon.signing import generate_key_file, load_key_file
from flightctl.errors import ConfigError
from flightctl.estimation.turn import TurnFilterConfig, TurnPredictor
from sim.beacon import BeaconConfig, SimBeacon
from sim.paths import make_path
from tests.integration.waiting import wait_for

# Real UDP sockets and the bridge's reader thread on the wall clock (rates, a fix 0.8 s late).
pytestmark = pytest.mark.realtime

KEY = bytes(range(32))
OTHER_KEY = bytes(range(1, 33))
ORIGIN_LAT, ORIGIN_LON = 45.2745, 13.7213


@pytest.fixture
def bridge():
    b = BeaconBridge(BridgeConfig("udpin:127.0.0.1:0", KEY, sysid=42)).start()
    yield b
    b.close()


@pytest.fixture
def tx():
    s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    yield s
    s.close()


class Sender:
    """Sends GLOBAL_POSITION_INT frames as one (sysid, key, clock) over a socket."""

    def __init__(self, sock: socket.socket, addr: tuple[str, int], key: bytes | None,
                 sysid: int = 42, link_id: int = 0,
                 clock: Callable[[], float] = time.time) -> None:
        self.sock, self.addr = sock, addr
        self.enc = Encoder(sysid, 220, key, link_id, clock)
        self.boot_ms = 1000

    def frame(self, north_m: float = 0.0) -> bytes:
        self.boot_ms += 100
        lat = round((ORIGIN_LAT + north_m / 111_150.0) * 1e7)
        msg = self.enc.mav.global_position_int_encode(self.boot_ms, lat, round(ORIGIN_LON * 1e7),
                                                      280_000, 0, 100, 0, 0, 0)
        return self.enc.encode(msg)

    def send(self, data: bytes | None = None) -> bytes:
        data = self.frame() if data is None else data
        self.sock.sendto(data, self.addr)
        return data


def fly_beacons(b: BeaconBridge, t0: float, seconds: float, *beacons: SimBeacon) -> list:
    """Run the simulated beacons in real time from ``t0`` for ``seconds`` into the bridge,
    let the last frames land, and return every fix it accepted."""
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as sock:
        while (now := time.monotonic() - t0) < seconds:
            for beacon in beacons:
                beacon.service(now, sock)
            time.sleep(0.002)
        time.sleep(0.2)
    fixes = []
    while not b.fixes.empty():
        fixes.append(b.fixes.get_nowait())
    return fixes


def processed(b: BeaconBridge, n: int) -> Callable[[], bool]:
    return lambda: b.stats()["datagrams"] >= n


def test_genuine_fix_is_accepted_and_converted_to_enu(bridge, tx):
    s = Sender(tx, bridge.address, KEY)
    s.send(s.frame(north_m=10.0))
    wait_for(lambda: bridge.stats()["accepted"] == 1)
    fix = bridge.fixes.get_nowait()
    assert fix.sysid == 42
    assert fix.pos[1] == pytest.approx(10.0, abs=0.02)   # north, 1e-7 deg is ~1.1 cm
    assert fix.vel == pytest.approx((0.0, 1.0, 0.0))       # vx 100 cm/s north -> vn 1 m/s


def test_unsigned_wrong_key_and_replay_are_rejected_and_counted(bridge, tx):
    genuine = Sender(tx, bridge.address, KEY)
    unsigned = Sender(tx, bridge.address, None)
    wrong = Sender(tx, bridge.address, OTHER_KEY)
    first = genuine.send()
    for _ in range(3):
        unsigned.send()
    for _ in range(4):
        wrong.send()
    genuine.send(first)          # the same signed bytes again
    genuine.send(first)
    genuine.send()               # the genuine stream goes on
    wait_for(processed(bridge, 11))
    st = bridge.stats()
    assert st["accepted"] == 2
    assert st["rejected"] == {"unsigned": 3, "bad_signature": 4, "replay": 2}
    kinds = [e[1] for e in bridge.drain_events()]
    assert "beacon_rejected" in kinds


def test_forged_future_timestamp_does_not_lock_out_the_genuine_stream(bridge, tx):
    genuine = Sender(tx, bridge.address, KEY, link_id=0)
    genuine.send()
    # Same (link, sys, comp) as the genuine stream, signing clock a day ahead, wrong key:
    # pymavlink 2.4.50 would store that timestamp before failing the HMAC.
    forger = Sender(tx, bridge.address, OTHER_KEY, link_id=0, clock=lambda: time.time() + 86400)
    for _ in range(5):
        forger.send()
    for _ in range(5):
        genuine.send()
    wait_for(processed(bridge, 11))
    st = bridge.stats()
    assert st["accepted"] == 6
    assert st["rejected"] == {"bad_signature": 5}


def test_a_correctly_keyed_sender_with_a_clock_far_ahead_is_refused(bridge, tx):
    ahead = Sender(tx, bridge.address, KEY, link_id=3, clock=lambda: time.time() + 3600)
    ahead.send()
    genuine = Sender(tx, bridge.address, KEY, link_id=0)
    genuine.send()
    wait_for(processed(bridge, 2))
    assert bridge.stats()["rejected"] == {"future_timestamp": 1}
    assert bridge.stats()["accepted"] == 1


def test_a_stream_older_than_the_window_is_stale(bridge, tx):
    genuine = Sender(tx, bridge.address, KEY, link_id=0)
    genuine.send()
    old = Sender(tx, bridge.address, KEY, link_id=5, clock=lambda: time.time() - 120)
    old.send()
    wait_for(processed(bridge, 2))
    assert bridge.stats()["rejected"] == {"stale_timestamp": 1}


def test_random_byte_flood_is_counted_as_malformed_and_genuine_keeps_flowing(bridge, tx):
    rng = np.random.default_rng(7)
    genuine = Sender(tx, bridge.address, KEY)
    n_flood = 300
    sent = 0
    for i in range(n_flood):
        tx.sendto(rng.integers(0, 256, int(rng.integers(1, 280)), dtype=np.uint8).tobytes(),
                  bridge.address)
        sent += 1
        if i % 30 == 0:
            genuine.send()
            sent += 1
            wait_for(processed(bridge, sent))  # pace it: the kernel drops what overflows
    wait_for(processed(bridge, n_flood + 10))
    st = bridge.stats()
    assert st["accepted"] == 10
    assert st["rejected"] == {"malformed": n_flood}


def test_other_systems_are_ignored_and_out_of_order_or_stale_fixes_rejected(bridge, tx):
    genuine = Sender(tx, bridge.address, KEY)
    other = Sender(tx, bridge.address, KEY, sysid=7)
    second_link = Sender(tx, bridge.address, KEY, link_id=1)   # same beacon, another radio
    genuine.send()
    other.send()
    genuine.send()
    second_link.send()                           # its time_boot_ms is behind the first link's
    wait_for(processed(bridge, 4))
    time.sleep(0.8)                              # this one arrives 0.8 s later than its peers
    genuine.send()
    wait_for(processed(bridge, 5))
    st = bridge.stats()
    assert st["accepted"] == 2
    assert st["rejected"] == {"out_of_order": 1, "stale_fix": 1}
    assert st["ignored"] == {"other_system": 1}     # counted apart: no alarm
    events = bridge.drain_events()
    assert [e[2]["sysid"] for e in events if e[1] == "beacon_other_system"] == [7]
    assert {e[2]["reason"] for e in events if e[1] == "beacon_rejected"} == \
        {"out_of_order", "stale_fix"}


def test_signing_is_required_unless_insecure_is_explicit(tx):
    with pytest.raises(ConfigError, match="signing is required"):
        BeaconBridge(BridgeConfig("udpin:127.0.0.1:0"))
    with BeaconBridge(BridgeConfig("udpin:127.0.0.1:0", insecure=True)) as b:
        Sender(tx, b.address, None).send()
        wait_for(lambda: b.stats()["accepted"] == 1)


def test_a_second_reader_on_the_same_port_fails_instead_of_stealing_datagrams(bridge):
    port = bridge.address[1]
    with pytest.raises(ConfigError, match="cannot bind"):
        BeaconBridge(BridgeConfig(f"udpin:127.0.0.1:{port}", KEY))


def test_serial_stream_with_frames_split_across_reads():
    master, slave = os.openpty()
    try:
        b = BeaconBridge(BridgeConfig(f"serial:{os.ttyname(slave)}:57600", KEY))
        with b:
            enc = Sender(None, ("", 0), KEY)  # type: ignore[arg-type]
            data = b"".join(enc.frame() for _ in range(3)) + b"\x00\x13junk"
            for i in range(0, len(data), 7):
                os.write(master, data[i:i + 7])
                time.sleep(0.002)
            wait_for(lambda: b.stats()["accepted"] == 3)
    finally:
        os.close(master)
        os.close(slave)


def test_simulated_beacon_end_to_end_with_a_glitch_gated_by_the_estimator():
    path = make_path("line", None, 1.0)
    t0 = time.monotonic()
    with BeaconBridge(BridgeConfig("udpin:127.0.0.1:0", KEY), lambda m: m - t0) as b:
        cfg = BeaconConfig(glitches=((1.0, 5.0),), seed=3)
        beacon = SimBeacon(cfg, lambda t: (path.sample(t).pos, path.sample(t).vel),
                           b.address, KEY)
        est = TurnPredictor(TurnFilterConfig(vertical_sigma_m=0.04))
        fixes = fly_beacons(b, t0, 2.0, beacon)
        st = b.stats()
    assert st["rejected"] == {}
    assert st["messages"]["HEARTBEAT"] == 2 and st["messages"]["GPS_RAW_INT"] == 10
    assert len(fixes) == 20 == st["accepted"]
    assert all(f.fix_type == 6 for f in fixes)
    gated = [f for f in fixes if not est.update(f.t_s, np.array(f.pos), np.array(f.vel))]
    assert len(gated) == 1 and gated[0].pos[0] > 4.0           # the 5 m jump, and only it
    err = [abs(f.pos[0] - path.sample(f.t_s).pos[0]) for f in fixes if f not in gated]
    assert max(err) < 0.1   # measurement time recovered: 2 cm noise, 1 m/s, 50 ms latency


def test_keygen_writes_a_private_32_byte_key_and_refuses_to_overwrite(tmp_path):
    path = generate_key_file(tmp_path / "k.key")
    assert stat.S_IMODE(path.stat().st_mode) == 0o600
    assert len(load_key_file(path)) == 32
    with pytest.raises(ConfigError, match="exists"):
        generate_key_file(path)
    path.chmod(0o644)
    with pytest.raises(ConfigError, match="group/others"):
        load_key_file(path)


def test_monitor_cli_prints_fixes_and_final_stats(tmp_path):
    key = tmp_path / "b.key"
    out = subprocess.run([sys.executable, "-m", "flightctl", "keygen", str(key)],
                         capture_output=True, text=True, timeout=60)
    assert out.returncode == 0, out.stderr
    proc = subprocess.Popen([sys.executable, "-m", "flightctl", "beacon", "monitor", "--listen",
                             "udpin:127.0.0.1:0", "--key-file", str(key), "--count", "3",
                             "--json"], stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                            text=True)
    try:
        line = proc.stderr.readline()
        assert "listening on 127.0.0.1:" in line
        port = int(line.split(":")[1].split()[0])
        with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as sock:
            s = Sender(sock, ("127.0.0.1", port), secrets.token_bytes(32))
            s.send()                                          # wrong key
            s = Sender(sock, ("127.0.0.1", port), load_key_file(key))
            for _ in range(3):
                s.send()
                time.sleep(0.01)
        stdout, _ = proc.communicate(timeout=20)
    finally:
        proc.kill()
    lines = [json.loads(x) for x in stdout.strip().splitlines()]
    assert len(lines) == 4
    assert set(lines[0]) == {"t", "e", "n", "u", "ve", "vn", "vu", "fix", "sysid"}
    assert lines[-1] == {"stats": {"accepted": 3, "rejected": {"bad_signature": 1},
                                   "ignored": {}, "streams": {}, "reboots": 0,
                                   "landing_ok": False,
                                   "fix_quality": "no fix quality: no GPS_RAW_INT"}}


def test_monitor_cli_refuses_to_start_without_a_key_or_insecure():
    out = subprocess.run([sys.executable, "-m", "flightctl", "beacon", "monitor", "--listen",
                          "udpin:127.0.0.1:0", "--count", "1"], capture_output=True, text=True,
                         timeout=60)
    assert out.returncode == 2
    assert "signing is required" in out.stderr and "Traceback" not in out.stderr


@pytest.mark.slow
def test_car_track_replayed_through_the_bridge_turn_model_beats_constant_velocity():
    """The recorded car track as a signed 10 Hz beacon (first 150 s, through real sockets):
    on the turning segments the turn model predicts 0.5 s ahead better than constant
    velocity, and it is no worse at 0.05 s."""
    from pathlib import Path

    from sim.beacon_replay import replay_through_bridge, score_predictors

    gpx = Path(__file__).resolve().parents[1] / "data" / "around-visnjan-with-car.gpx"
    path = make_path(path_file=gpx)
    cfg = BeaconConfig(seed=1)
    fixes = replay_through_bridge(path, 150.0, cfg)
    assert len(fixes) == 1501                      # 0 to 150 s inclusive at 10 Hz
    r = score_predictors(path, fixes, cfg.sigma_h_m, cfg.sigma_v_m, cfg.sigma_vel_mps)["models"]
    assert r["turn"]["0.5"]["turning"]["rms_m"] < 0.9 * r["cv"]["0.5"]["turning"]["rms_m"]
    assert r["turn"]["0.05"]["all"]["rms_m"] <= r["cv"]["0.05"]["all"]["rms_m"]
    assert r["turn"]["0.05"]["all"]["rms_m"] < 0.02


def _circle(t: float) -> tuple[np.ndarray, np.ndarray]:
    """A deck circling at 1 m/s on a 1 m radius (every heading: the body-frame velocity of
    ODOMETRY is rotated through all of them)."""
    return (np.array([math.cos(t), math.sin(t), 0.3]),
            np.array([-math.sin(t), math.cos(t), 0.0]))


@pytest.mark.parametrize("message", ["local_position_ned", "odometry", "att_pos_mocap"])
def test_a_rover_autopilots_local_frame_arrives_as_enu_fixes(message):
    """The simulated beacon as a rover autopilot streaming its local NED position (signed),
    the bridge reading the local frame: ENU position and velocity within the quantisation
    (ATT_POS_MOCAP's velocity is differenced over 0.1 s: the tangent's half a fix earlier, to
    under 1 cm/s on a 1 m/s circle); a GPS stream beside it is only counted."""
    t0 = time.monotonic()
    with BeaconBridge(BridgeConfig("udpin:127.0.0.1:0", KEY, frame="local"),
                      lambda m: m - t0) as b:
        cfg = BeaconConfig(sigma_h_m=0.0, sigma_v_m=0.0, sigma_vel_mps=0.0, latency_s=0.0,
                           message=message)
        gps = SimBeacon(BeaconConfig(sigma_h_m=0.0, sigma_v_m=0.0, sigma_vel_mps=0.0,
                                     sysid=42), _circle, b.address, KEY)
        beacon = SimBeacon(cfg, _circle, b.address, KEY)
        fixes = fly_beacons(b, t0, 1.5, beacon, gps)
        st = b.stats()
    assert st["rejected"] == {}
    assert st["messages"][message.upper()] == 15 and st["messages"]["GLOBAL_POSITION_INT"] > 0
    assert len(fixes) == st["accepted"] == (14 if message == "att_pos_mocap" else 15)
    for f in fixes:
        # The measurement time from the autopilot's boot clock (the beacon booted 37.5 s
        # before the world); the loop-clock stamp within a few ms of it.
        t_meas = f.time_boot_ms / 1000.0 - cfg.boot_offset_s
        assert abs(f.t_s + 0.05 - t_meas) < 0.01
        pos, vel = _circle(t_meas)
        assert np.allclose(f.pos, pos, atol=1e-4), (f.pos, pos)
        if message == "att_pos_mocap":   # the chord's velocity: the tangent half a fix back
            assert np.allclose(f.vel, _circle(t_meas - 0.05)[1], atol=0.01)
        else:
            assert np.allclose(f.vel, vel, atol=1e-4)


def test_the_gps_frame_ignores_local_positions_and_odometry_in_another_frame_is_refused():
    enc = Encoder(42, 1, KEY)
    with BeaconBridge(BridgeConfig("udpin:127.0.0.1:0", KEY)) as b, \
            socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as sock:
        sock.sendto(enc.encode(enc.mav.local_position_ned_encode(1000, 1.0, 2.0, -0.3,
                                                                 0.0, 0.0, 0.0)), b.address)
        wait_for(processed(b, 1))
        assert b.stats()["accepted"] == 0 and b.stats()["rejected"] == {}
    with BeaconBridge(BridgeConfig("udpin:127.0.0.1:0", KEY, frame="local")) as b, \
            socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as sock:
        odo = enc.mav.odometry_encode(1_000_000, 8, 12, 1.0, 2.0, -0.3, [1.0, 0, 0, 0],
                                      0.0, 0.0, 0.0, 0.0, 0.0, 0.0, [math.nan] + [0.0] * 20,
                                      [math.nan] + [0.0] * 20)   # frame 8: LOCAL_ENU
        sock.sendto(enc.encode(odo), b.address)
        wait_for(processed(b, 1))
        assert b.stats()["rejected"] == {"unsupported_frame": 1}
    with pytest.raises(ConfigError, match="platform frame"):
        BridgeConfig("udpin:127.0.0.1:0", KEY, frame="enu")
