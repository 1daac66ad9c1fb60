"""The console banner, reboots and power commands through cflib's own Console and
PowerSwitch over udp:// (no mocks), and the radio log group cflib users read."""

from __future__ import annotations

import socket
import time

import pytest
from cflib.crazyflie import Crazyflie
from cflib.crazyflie.syncCrazyflie import SyncCrazyflie
from cflib.utils.callbacks import Syncer
from cflib.utils.power_switch import PowerSwitch

from flightctl.link.options import TOC_CACHE_DIR
from flightctl.sitl import Sitl
from tests.integration.cfclient import Recorder

pytestmark = pytest.mark.sitl


def _session(uri: str, text: list[str]) -> SyncCrazyflie:
    cf = Crazyflie(rw_cache=str(TOC_CACHE_DIR))
    cf.console.receivedChar.add_callback(text.append)
    return SyncCrazyflie(uri, cf=cf)


def _wait_for_line(text: list[str], line: str, timeout_s: float = 2.0) -> list[str]:
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        lines = "".join(text).splitlines()
        if line in lines:
            return lines
        time.sleep(0.02)
    raise AssertionError(f"no {line!r} on the console: {''.join(text)!r}")


def test_banner_reboot_and_power_cycle_as_the_firmware_does_them():
    TOC_CACHE_DIR.mkdir(parents=True, exist_ok=True)
    with Sitl(["--platform-start", "1000", "--decks", "lighthouse,ledring"]) as s:
        text: list[str] = []
        with _session(s.uri, text) as scf:
            lines = _wait_for_line(text, "STAB: Starting stabilizer loop")
            assert lines[:2] == ["SYS: ----------------------------",
                                 "SYS: Crazyflie 2.0 is up and running!"]
            assert "DECK_CORE: 2 deck(s) found" in lines
            assert "ESTIMATOR: Using Kalman (2) estimator" in lines, "a Lighthouse deck"
            p = scf.cf.param
            syncer = Syncer()
            p.set_value("ring.effect", "3")
            p.persistent_store("ring.effect", lambda *a: syncer.success_cb())
            syncer.wait()
            p.set_value("pid_rate.roll_kp", "200")
            rec = Recorder(scf.cf, ["radio.isConnected", "radio.numRxUc", "radio.rssi"], 10).start()
            time.sleep(0.3)
            rec.stop()
            last = rec.samples[-1][1]
            assert last["radio.isConnected"] == 1 and last["radio.rssi"] == 40
            counts = [d["radio.numRxUc"] for _, d in rec.samples]
            assert counts[-1] > counts[0] > 0, "each datagram received counts"

        PowerSwitch(s.uri).reboot_to_fw()
        text.clear()
        with _session(s.uri, text) as scf:
            _wait_for_line(text, "SYS: Self test passed!")
            p = scf.cf.param
            assert p.get_value("ring.effect") == "3", "a persistent param survives a reboot"
            assert p.get_value("pid_rate.roll_kp") == "250.0", "the rest is back to defaults"

        switch = PowerSwitch(s.uri)
        switch.stm_power_down()
        probe = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        probe.settimeout(0.3)
        probe.sendto(bytes([0x5C, 0x00]), ("127.0.0.1", s.port))   # a log TOC request
        with pytest.raises(TimeoutError):
            probe.recv(64)
        probe.sendto(b"\xff", ("127.0.0.1", s.port))               # a scan's null packet
        assert probe.recv(64) == b"\xf3", "the nRF still answers while the STM32 is off"
        probe.close()
        switch.stm_power_up()
        switch.close()
        text.clear()
        with _session(s.uri, text) as scf:
            _wait_for_line(text, "SYS: Self test passed!")
        report = s.stop()
    assert report is not None
    power = report["power"]
    assert power["state"] == "on" and power["boots"] == 3
    assert [what for _, what in power["events"]] == [
        "reset to firmware", "boot", "stm off", "stm on", "boot"]
    assert power["dropped_while_stm_off"] == 2
    assert report["console_dropped"] == 0 and report["malformed"] == {}
