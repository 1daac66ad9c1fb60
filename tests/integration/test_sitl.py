"""The SITL through the unmodified cflib over udp:// (no mocks)."""

from __future__ import annotations

import contextlib
import itertools
import os
import random
import socket
import statistics
import struct
import time
from pathlib import Path

import pytest
import yaml
from cflib.localization.param_io import ParamFileManager
from cflib.utils.param_file_helper import ParamFileHelper

from flightctl.fly import DEFAULT_PARAMS
from flightctl.realtime import realtime_priority
from flightctl.sitl import WORLD_PRIORITY, Sitl, ran_realtime
from flightctl.vehicle import load_vehicle
from tests.integration.cfclient import (
    SUPERVISOR_FLYING_BIT,
    SUPERVISOR_LOCKED_BIT,
    Recorder,
    connect,
    stream,
)

REPO = Path(__file__).resolve().parents[2]


@pytest.fixture
def sitl():
    with Sitl(["--platform-start", "1000"]) as s:
        yield s


COLD_CONNECT_TRIES = 3
"""A cold connect is ~120 request/answer round trips (0.1 s on an idle machine, 0.4 s with
every core busy); CI once saw 1.1 s on a loaded runner. The fastest of up to three must be
< 1 s; the spread is measured by ``flightctl bench --sitl``."""


def _cold_connect_s(uri: str, cache: Path) -> float:
    t0 = time.monotonic()
    with connect(uri, str(cache)) as scf:
        connected = time.monotonic() - t0
        scf.wait_for_params()
        fully = time.monotonic() - t0
        assert connected <= fully
        assert scf.cf.param.get_value("pid_rate.roll_kp") == "250.0"
    assert list(cache.glob("*.json")), "rw_cache wrote no TOC files"
    return fully


def test_connect_fast_and_toc_cache_hit_on_second_connect(tmp_path):
    times: list[float] = []
    with Sitl() as s:
        while len(times) < COLD_CONNECT_TRIES and (not times or min(times) >= 1.0):
            cache = tmp_path / f"cold{len(times)}"
            times.append(_cold_connect_s(s.uri, cache))
        with connect(s.uri, str(cache)) as scf:
            scf.wait_for_params()
            assert scf.cf.log.toc.get_element_by_complete_name("stateEstimate.x") is not None
    report = s.report
    assert report is not None
    assert min(times) < 1.0, f"fully connected after {times} s"
    # Each cold connect fetched both TOCs item by item once; the warm one hit the cache.
    assert report["toc_item_requests"]["log"] == len(times) * report["log_variables"]
    assert report["toc_item_requests"]["param"] == len(times) * report["params"]


def test_the_world_asks_for_real_time_scheduling_or_says_why_not():
    with realtime_priority(WORLD_PRIORITY) as granted:
        pass
    with Sitl(["--platform-start", "1000"]) as s:
        assert s.cmd.count("--realtime") == 1
    assert s.report is not None
    scheduling = s.report["scheduling"]
    assert scheduling == f"SCHED_FIFO {WORLD_PRIORITY}" if granted.applied \
        else scheduling.startswith("normal (SCHED_FIFO refused"), scheduling
    assert ran_realtime(s.report) is granted.applied
    # A world told its own priority keeps it; None asks for the normal policy.
    assert Sitl(["--realtime", "7"]).cmd.count("--realtime") == 1
    assert "--realtime" not in Sitl(realtime=None).cmd


def test_sync_logger_10ms_block_delivers_at_least_95_per_second(sitl):
    with connect(sitl.uri) as scf:
        rec = Recorder(scf.cf, ["stateEstimate.x", "stateEstimate.z", "pm.vbat",
                                "supervisor.info"]).start()
        time.sleep(0.3)
        t0 = time.monotonic()
        time.sleep(3.0)
        n = len([1 for t, _ in rec.samples if t0 <= t < t0 + 3.0])
        rec.stop()
    assert n >= 3 * 95, f"{n} samples in 3 s"


def test_param_read_write_persist_and_param_file_upload(sitl, tmp_path):
    upload = tmp_path / "upload.yaml"
    ParamFileManager.write(str(upload), {})  # the real cflib writer; we fill it below
    doc = yaml.safe_load(upload.read_text())
    doc["params"] = {"pid_rate.roll_kp": {"default_value": 250.0, "is_stored": True,
                                          "stored_value": 280.0},
                     "supervisor.tmblChckEn": {"default_value": 1, "is_stored": True,
                                               "stored_value": 0}}
    upload.write_text(yaml.safe_dump(doc))
    with connect(sitl.uri) as scf:
        cf = scf.cf
        scf.wait_for_params()
        cf.param.set_value("pid_attitude.roll_kp", 7.5)
        deadline = time.monotonic() + 2
        while cf.param.get_value("pid_attitude.roll_kp") != "7.5" and time.monotonic() < deadline:
            time.sleep(0.01)
        assert cf.param.get_value("pid_attitude.roll_kp") == "7.5"
        with pytest.raises(AttributeError):
            cf.param.set_value("firmware.revision0", 1)
        assert ParamFileHelper(cf).store_params_from_file(str(upload))
        states: dict[str, object] = {}
        # cflib matches get-state replies by command only, so ask one at a time.
        for name in ("pid_rate.roll_kp", "supervisor.tmblChckEn", "pid_rate.yaw_kp"):
            cf.param.persistent_get_state(name, lambda n, st: states.__setitem__(n, st))
            deadline = time.monotonic() + 2
            while name not in states and time.monotonic() < deadline:
                time.sleep(0.01)
        roll = states["pid_rate.roll_kp"]
        assert roll.is_stored and roll.stored_value == pytest.approx(280.0)  # type: ignore
        assert roll.default_value == pytest.approx(250.0)  # type: ignore[attr-defined]
        assert states["supervisor.tmblChckEn"].stored_value == 0  # type: ignore[attr-defined]
        assert not states["pid_rate.yaw_kp"].is_stored  # type: ignore[attr-defined]


def test_read_only_param_write_is_refused_on_the_wire(sitl):
    """A raw write to a read-only param echoes the unchanged value and is counted."""
    with connect(sitl.uri) as scf:
        scf.wait_for_params()
        element = scf.cf.param.toc.get_element_by_complete_name("firmware.revision0")
        ident = element.ident
    s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    s.settimeout(1.0)
    s.connect(("127.0.0.1", sitl.port))
    s.send(bytes([0x2E]) + struct.pack("<HI", ident, 1234))
    reply = s.recv(64)
    s.close()
    assert reply[0] >> 4 == 2 and reply[0] & 3 == 2
    assert struct.unpack("<HI", reply[1:7]) == (ident, 0x5117E000)
    report = sitl.stop()
    assert report["refused_param_writes"] == 1


def test_boot_params_file_is_applied(tmp_path):
    params = DEFAULT_PARAMS
    got: dict[str, object] = {}
    with Sitl(["--params", str(params)]) as s, connect(s.uri) as scf:
        scf.cf.param.persistent_get_state("pid_rate.roll_kp",
                                          lambda n, st: got.__setitem__(n, st))
        deadline = time.monotonic() + 2
        while not got and time.monotonic() < deadline:
            time.sleep(0.01)
    assert got["pid_rate.roll_kp"].is_stored  # type: ignore[attr-defined]


def _flight_vars() -> list[str]:
    return ["stateEstimate.z", "stateEstimate.roll", "motor.m1", "motor.m3",
            "supervisor.info"]


def _expected_climb_acc(thrust_cmd: int) -> float:
    """a = (4 f(c) - m g) / m with f the firmware's battery-compensated thrust map,
    f(c) = c / 65535 x 0.12 N per rotor."""
    v = load_vehicle()
    return (4 * v.rotor_thrust_for_command(thrust_cmd) - v.mass_kg * v.gravity_mps2) / v.mass_kg


def _mean_acc(rec: Recorder, t0: float, t1: float) -> float:
    pts = [(t, d["stateEstimate.vz"]) for t, d in rec.samples if t0 + 0.1 <= t <= t1 - 0.05]
    (ta, va), (tb, vb) = pts[0], pts[-1]
    return (vb - va) / (tb - ta)


def test_scripted_legacy_flight_behaves_physically(sitl):
    with connect(sitl.uri) as scf:
        cf = scf.cf
        rec = Recorder(cf, [*_flight_vars(), "stateEstimate.vz"]).start()
        stream(cf, 0.1, thrust=0)                  # release the thrust lock
        stream(cf, 0.3, thrust=20000)              # below hover: stays on the floor
        z_ground = rec.last("stateEstimate.z")
        t_climb = time.monotonic()
        stream(cf, 0.8, thrust=44000)              # above hover: accelerates up
        t_hold = time.monotonic()
        flying = int(rec.last("supervisor.info"))
        stream(cf, 1.2, thrust=30000)              # below hover: decelerates
        t_end = time.monotonic()
        stream(cf, 2.0, thrust=0)
        rec.stop()
    assert z_ground == pytest.approx(0.0, abs=1e-3)
    assert flying >> SUPERVISOR_FLYING_BIT & 1
    # Radio timing blurs the phase edges; the measured accelerations still match the thrust
    # curve within 25 %.
    assert _mean_acc(rec, t_climb, t_hold) == pytest.approx(_expected_climb_acc(44000), rel=0.25)
    assert _mean_acc(rec, t_hold, t_end) == pytest.approx(_expected_climb_acc(30000), rel=0.25)
    assert max(rec.series("motor.m1", since=t_climb)) > 40000
    roll = rec.series("stateEstimate.roll", since=t_climb)
    assert max(abs(r) for r in roll) < 5.0, "a level climb must stay level"


def test_attitude_and_imu_telemetry_carry_noise_in_flight(sitl):
    """A real Crazyflie's estimate and IMU are never exact: consecutive in-flight samples of
    stabilizer.* differ, the gyro at hover scatters about zero, and the accelerometer reads
    about 1 g with noise."""
    names = ["stabilizer.roll", "stabilizer.pitch", "stabilizer.yaw", "gyro.x", "acc.z"]
    with connect(sitl.uri) as scf:
        cf = scf.cf
        stream(cf, 0.1, thrust=0)
        stream(cf, 0.6, thrust=44000)                 # off the floor
        rec = Recorder(cf, names).start()
        t0 = time.monotonic()
        stream(cf, 1.0, thrust=38000)                 # about hover
        rec.stop()
        stream(cf, 0.5, thrust=0)
    for name in names[:3]:
        values = rec.series(name, since=t0)
        assert len(values) > 50
        repeats = sum(a == b for a, b in itertools.pairwise(values))
        assert repeats == 0, f"{name}: {repeats} bit-identical consecutive samples in flight"
    gyro = rec.series("gyro.x", since=t0)
    assert 0.01 < float(statistics.pstdev(gyro)) < 5.0
    acc = rec.series("acc.z", since=t0)
    assert 0.5 < statistics.mean(acc) < 1.5 and statistics.pstdev(acc) > 1e-3


def test_watchdog_levels_out_at_500ms_and_locks_at_2s(sitl):
    with connect(sitl.uri) as scf:
        cf = scf.cf
        rec = Recorder(cf, _flight_vars()).start()
        stream(cf, 0.1, thrust=0)
        stream(cf, 0.8, thrust=42000)
        stream(cf, 0.4, roll=8.0, thrust=38000)    # tilted when the stream stops
        roll_before = rec.last("stateEstimate.roll")
        t_stop = time.monotonic()
        # Only the latency ping keeps the radio alive: no setpoints.
        time.sleep(1.2)
        roll_leveled = rec.last("stateEstimate.roll")
        m_mid = rec.last("motor.m1")
        time.sleep(1.4)
        info_end = int(rec.last("supervisor.info"))
        m_end = [rec.last("motor.m1"), rec.last("motor.m3")]
        rec.stop()
    assert roll_before > 4.0
    assert abs(roll_leveled) < 1.5, "WarningLevelOut must level the attitude"
    assert m_mid > 10000, "WarningLevelOut keeps the thrust"
    assert m_end == [0, 0]
    assert info_end >> SUPERVISOR_LOCKED_BIT & 1, "2 s without setpoints locks the drone"
    assert time.monotonic() - t_stop > 2.0


def test_emergency_stop_stops_motors_and_latches(sitl):
    with connect(sitl.uri) as scf:
        cf = scf.cf
        rec = Recorder(cf, _flight_vars()).start()
        stream(cf, 0.1, thrust=0)
        stream(cf, 0.5, thrust=42000)
        assert rec.last("motor.m1") > 30000
        cf.supervisor.send_emergency_stop()
        stream(cf, 0.5, thrust=42000)              # setpoints keep coming: motors stay off
        m = rec.series("motor.m1")[-10:]
        info = int(rec.last("supervisor.info"))
        rec.stop()
    assert all(v == 0 for v in m)
    assert info >> SUPERVISOR_LOCKED_BIT & 1
    assert sitl.stop()["estop"] == "supervisor e-stop"


def test_malformed_datagrams_are_counted_and_never_stall(sitl):
    s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    s.settimeout(1.0)
    s.connect(("127.0.0.1", sitl.port))
    rng = random.Random(7)
    junk = [b"", bytes(40), bytes([0xA0, 1, 2]), bytes([0x5C]), bytes([0x2D, 1]),
            bytes([0x3C, 1, 2, 3]), bytes([0x7C, 0x08, 1]), bytes([0x9D, 0x7E])]
    junk += [bytes(rng.randrange(256) for _ in range(rng.randrange(1, 31))) for _ in range(300)]
    for j in junk:
        s.send(j)
    time.sleep(0.2)
    s.send(bytes([0xFC, 1, 2, 3]))                  # echo still answers
    deadline = time.monotonic() + 1.0
    reply = b""
    while time.monotonic() < deadline:
        reply = s.recv(64)
        if reply == bytes([0xF0, 1, 2, 3]):
            break
    s.close()
    with connect(sitl.uri) as scf:                # and a real client still connects
        scf.wait_for_params()
    report = sitl.stop()
    assert reply == bytes([0xF0, 1, 2, 3])
    m = report["malformed"]
    assert m["empty"] == 1 and m["oversize"] == 1
    assert sum(m.values()) >= 8


def test_touchdown_on_the_floor_is_recorded(sitl):
    with connect(sitl.uri) as scf:
        cf = scf.cf
        stream(cf, 0.1, thrust=0)
        stream(cf, 0.8, thrust=42000)
        stream(cf, 2.0, thrust=33000)
        stream(cf, 2.2, thrust=0)
    report = sitl.stop()
    assert report["touchdowns"], "no touchdown recorded"
    td = report["touchdowns"][0]
    assert td["surface"] == "floor" and not td["inside_deck"]
    assert td["rel_speed_mps"][1] > 0


@pytest.mark.skipif(os.environ.get("FLIGHTCTL_SKIP_SCAN") == "1", reason="scan disabled")
def test_cflib_scan_finds_the_sitl():
    import cflib.crtp
    free = None
    for port in range(19850, 19860):
        probe = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        try:
            probe.bind(("127.0.0.1", port))
            free = port
            break
        except OSError:
            continue
        finally:
            probe.close()
    if free is None:
        pytest.skip("every scan port 19850-19859 is taken on this machine")
    with Sitl(port=free) as s:
        found = [uri for uri, _ in cflib.crtp.scan_interfaces() if uri.startswith("udp://")]
    assert s.uri in found


def test_link_round_trip_is_the_median_of_recent_pings_not_cflibs_p95():
    """The loop compensates with the median of the last 20 ping round trips: with 20 ms of
    latency each way it reads about 40 ms, and a burst of slow answers (as during a busy
    connect) does not move it, where cflib's own p95 over 100 pings would jump."""
    from cflib.crtp.crtpstack import CRTPPacket, CRTPPort

    from flightctl.link.crazyflie import RTT_WINDOW, CrazyflieLink
    from flightctl.link.options import TOC_CACHE_DIR

    with Sitl(["--platform-start", "1000", "--latency-ms", "20"]) as s:
        # the TOC from the cache: fetched item by item over 40 ms round trips it took 6 s
        TOC_CACHE_DIR.mkdir(parents=True, exist_ok=True)
        link = CrazyflieLink(s.uri, load_vehicle(), cache_dir=str(TOC_CACHE_DIR))
        link.connect()
        try:
            deadline = time.monotonic() + 10.0
            while len(link.stats.round_trips_s) < RTT_WINDOW and time.monotonic() < deadline:
                link.send_stop()
                time.sleep(0.05)
            assert len(link.stats.round_trips_s) >= RTT_WINDOW, "cflib pings every 100 ms"
            assert 0.04 <= link.round_trip_s <= 0.12
            steady = link.round_trip_s
            for _ in range(5):   # five echoes answered 0.5 s late
                late = CRTPPacket()
                late.set_header(CRTPPort.LINKCTRL, 0)
                late.data = struct.pack("<Bd", 0, time.time() - 0.5)
                link._on_ping_echo(late)
            assert max(link.stats.round_trips_s[-5:]) >= 0.5
            assert link.round_trip_s <= steady + 0.03
        finally:
            link.shutdown(timeout_s=3.0)


def test_sitl_bench_times_cold_and_warm_connects_and_the_stream():
    from flightctl.bench import sitl_rt

    result = sitl_rt.run(seconds=0.5, probe_s=0.0, connects=1)
    conn = result["connect"]
    assert conn["cold_ms"]["n"] == 1
    assert 0.0 < conn["cold_ms"]["p50"] == conn["cold_ms"]["max"]
    assert conn["warm_ms"] is not None and conn["warm_ms"] > 0.0
    assert result["physics_steps"] >= 450
    assert min(result["log_samples_per_s"]) > 50.0
    # The cold connect and the stream's (no cache) fetched both TOCs; the warm one hit the
    # cache.
    for toc in ("log", "param"):
        assert result["toc_item_requests"][toc] == 2 * result["toc_size"][toc]
    cold = result["machine_cold_start"]
    assert cold["back_to_back_us"] > 0.0 and cold["after_sleep_us"] > 0.0


def test_a_world_whose_flightctl_was_killed_exits_and_says_why(tmp_path):
    """flightctl starts the world with --exit-with-parent: a flight killed with SIGKILL (no
    chance to stop it) must not leave a world burning a core behind it; the world notices
    within a second, writes its report and exits."""
    import json
    import signal
    import subprocess
    import sys

    report = tmp_path / "report.json"
    parent = subprocess.Popen(
        [sys.executable, "-c",
         "import sys, time\n"
         "from flightctl.sitl import Sitl\n"
         f"s = Sitl(['--platform-start', '1000'])\n"
         f"s.report_path = __import__('pathlib').Path({str(report)!r})\n"
         "s.cmd[s.cmd.index('--report') + 1] = str(s.report_path)\n"
         "s.start()\n"
         "print(s.proc.pid, flush=True)\n"
         "time.sleep(60)\n"],
        stdout=subprocess.PIPE, text=True, cwd=REPO)
    assert parent.stdout is not None
    world_pid = int(parent.stdout.readline())
    os.kill(world_pid, 0)                               # the world is up
    parent.send_signal(signal.SIGKILL)
    parent.wait(timeout=5)
    try:
        deadline = time.monotonic() + 5.0
        while time.monotonic() < deadline and not report.exists():
            time.sleep(0.05)
        assert report.exists(), "the orphaned world kept running"
        assert json.loads(report.read_text())["exit_reason"] == "parent_gone"
        deadline = time.monotonic() + 5.0
        while _running(world_pid) and time.monotonic() < deadline:
            time.sleep(0.05)
        assert not _running(world_pid), "the world wrote its report but did not exit"
    finally:
        if _running(world_pid):
            os.kill(world_pid, signal.SIGKILL)


def _running(pid: int) -> bool:
    """Whether ``pid`` still runs (a zombie nobody reaped has exited)."""
    try:
        state = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[0]
    except FileNotFoundError:
        return False
    except OSError:                       # no /proc: ask the kernel
        try:
            os.kill(pid, 0)
        except ProcessLookupError:
            return False
        return True
    return state != "Z"


def test_a_burst_of_2000_datagrams_is_received_whole():
    """cflib's TOC fetches and bandwidth test send bursts; the world's receive buffer takes
    2000 datagrams sent back to back (the default one held 256 and dropped the rest)."""
    import socket

    from sim.world import RECEIVE_BUFFER_BYTES

    with Sitl(["--platform-start", "1000"]) as s:
        sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        # the echoes wait here until the burst is sent: room for all of them, so that a
        # loaded host cannot drop them on the test's side of the link
        sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, RECEIVE_BUFFER_BYTES)
        try:
            for i in range(2000):   # null packets; big-endian so that no payload starts
                # with 0xFE, the nRF's own command target (0xFE 0x01 is its power-off)
                sock.sendto(bytes([0xF3]) + i.to_bytes(2, "big"), ("127.0.0.1", s.port))
            sock.settimeout(1.0)
            echoes = 0
            with contextlib.suppress(TimeoutError):
                while True:   # the answers to the null packets (the console's banner too)
                    echoes += sock.recvfrom(64)[0][:1] == b"\xf3"
        finally:
            sock.close()
        report = s.stop()
    assert report is not None and report["uplink"]["received"] == 2000
    assert echoes == 2000


def test_cflibs_position_hl_commander_flies_the_sitl(tmp_path):
    """The firmware's high-level commander: cflib's PositionHlCommander takes off, goes to a
    point and lands, judged from the world's ground truth; the start of a trajectory never
    defined is counted by name, not dropped in silence."""
    import numpy as np
    from cflib.crazyflie import Crazyflie
    from cflib.crazyflie.syncCrazyflie import SyncCrazyflie
    from cflib.positioning.position_hl_commander import PositionHlCommander

    from flightctl.link.options import TOC_CACHE_DIR

    truth = tmp_path / "truth.csv"
    TOC_CACHE_DIR.mkdir(parents=True, exist_ok=True)
    with Sitl(["--platform-start", "1000", "--state-noise", "0.0005",
               "--truth-log", str(truth)]) as s:
        with SyncCrazyflie(s.uri, cf=Crazyflie(rw_cache=str(TOC_CACHE_DIR))) as scf:
            with PositionHlCommander(scf, default_height=0.5, default_velocity=0.5,
                                     controller=PositionHlCommander.CONTROLLER_PID) as pc:
                pc.go_to(-0.6, 0.3, 0.5)
            scf.cf.high_level_commander.start_trajectory(1, 1.0)
            time.sleep(0.1)
        report = s.stop()
    assert report is not None
    hl = report["high_level"]
    assert hl["commands"]["takeoff"] == 1 and hl["commands"]["go_to"] >= 1
    assert hl["commands"]["land"] == 1
    assert hl["unsupported"] == {"start_undefined_trajectory": 1}
    assert "FLYING" in [state for _, state in report["supervisor_history"]]
    t = np.loadtxt(truth, delimiter=",", skiprows=1)
    pos = t[:, 1:4]
    assert 0.45 <= pos[:, 2].max() <= 0.56, "took off to the default height"
    assert np.linalg.norm(pos - np.array([-0.6, 0.3, 0.5]), axis=1).min() < 0.06
    assert pos[-1, 2] < 0.02 and report["touchdowns"], "landed on the floor"


def test_cflib_finds_the_decks_the_ring_and_resets_the_estimator():
    """What cflib's examples and cfclient read at connect: deck.* (here a Flow v2 and a LED
    ring attached, no Lighthouse), ring.* (persistent effect), and reset_estimator's
    kalman.resetEstimation, which the firmware acts on and clears."""
    from cflib.crazyflie import Crazyflie
    from cflib.crazyflie.syncCrazyflie import SyncCrazyflie

    from flightctl.link.options import TOC_CACHE_DIR

    TOC_CACHE_DIR.mkdir(parents=True, exist_ok=True)
    with Sitl(["--platform-start", "1000", "--decks", "flow2,ledring", "--state-noise",
               "0.0005"]) as s:
        with SyncCrazyflie(s.uri, cf=Crazyflie(rw_cache=str(TOC_CACHE_DIR))) as scf:
            p = scf.cf.param
            assert p.get_value("deck.bcFlow2") == "1" and p.get_value("deck.bcLedRing") == "1"
            assert p.get_value("deck.bcLighthouse4") == "0"
            assert p.get_value("ring.effect") == "6"
            assert p.toc.get_element_by_complete_name("ring.effect").is_persistent()
            assert not p.toc.get_element_by_complete_name("deck.bcFlow2").is_persistent()
            p.set_value("kalman.resetEstimation", "1")   # as cflib's reset_estimator does
            assert p.get_value("kalman.resetEstimation") == "0", "the firmware clears it"
        report = s.stop()
    assert report is not None and report["refused_param_writes"] == 0
