"""kill -9 of `flightctl fly` mid-flight over cflib: the log stays readable, short by <= 0.1 s."""

from __future__ import annotations

import os
import signal
import socket
import subprocess
import sys
import time

from flightctl.beacon.signing import generate_key_file
from flightctl.flightlog.recorder import LogReadError, open_log
from flightctl.fly import DEFAULT_PARAMS
from flightctl.sitl import Sitl

CRASH_BOUND_S = 0.1


def _free_udp_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def _wait_for_phase(path, phase: str, proc: subprocess.Popen, timeout_s: float) -> None:
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        assert proc.poll() is None, proc.stderr.read() if proc.stderr else "fly exited"
        try:
            if any(r["phase"] == phase for r in open_log(path).rows[-50:]):
                return
        except LogReadError:
            pass  # not written yet
        time.sleep(0.1)
    raise AssertionError(f"no {phase} within {timeout_s} s")


def test_kill_9_mid_flight_leaves_a_readable_log(tmp_path):
    key = generate_key_file(tmp_path / "beacon.key")
    port = _free_udp_port()
    log_path = tmp_path / "flight.mcap"
    world = ["--scenario", "line", "--beacon", f"127.0.0.1:{port}", "--beacon-key-file",
             str(key), "--beacon-rate", "100", "--beacon-noise", "0.005",
             "--beacon-follow-target", "--beacon-latency-ms", "20", "--params",
             str(DEFAULT_PARAMS)]
    with Sitl(world) as sitl:
        proc = subprocess.Popen(
            [sys.executable, "-m", "flightctl.cli", "fly", "--uri", sitl.uri, "--beacon",
             f"udpin:127.0.0.1:{port}", "--key-file", str(key), "--beacon-latency-ms", "20",
             "--log", str(log_path)], stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
        try:
            _wait_for_phase(log_path, "APPROACH", proc, timeout_s=30.0)
            time.sleep(0.5)  # well into the approach: airborne, moving
            killed_at = time.monotonic()
            os.kill(proc.pid, signal.SIGKILL)
            proc.wait(timeout=10)
        finally:
            if proc.poll() is None:
                proc.kill()
        time.sleep(2.5)  # the firmware's watchdog: level at 0.5 s, motors off at 2 s
        report = sitl.stop()
    assert proc.returncode == -signal.SIGKILL
    log = open_log(log_path)
    assert not log.complete and log.summary is None
    assert log.header["firmware_params"]["verified"] is True
    last = log.rows[-1]
    loop_t_at_kill = killed_at - log.header["clock_t0_monotonic_s"]
    # a late tick runs behind the clock: that delay is not log loss
    lost_s = loop_t_at_kill - last["t"] - (last["lateness_ms"] or 0.0) / 1e3
    assert lost_s <= CRASH_BOUND_S + 0.01, f"the log misses {lost_s:.3f} s before the kill"
    assert last["phase"] == "APPROACH" and last["est_z"] > 0.2, "killed while airborne"
    assert report is not None
    assert report["supervisor_state"] == "LOCKED", \
        "with the ground station gone the firmware's 2 s watchdog must stop the motors"
