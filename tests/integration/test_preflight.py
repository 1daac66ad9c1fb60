"""`flightctl fly` verifies the vehicle's firmware params before anything flies."""

from __future__ import annotations

import yaml

from flightctl.cli import main
from flightctl.fly import DEFAULT_PARAMS
from flightctl.sitl import Sitl


def test_fly_refuses_a_vehicle_whose_firmware_params_differ(tmp_path, capsys):
    data = yaml.safe_load(DEFAULT_PARAMS.read_text())
    data["params"]["pid_rate.roll_kp"]["stored_value"] = 200.0  # someone retuned it
    other = tmp_path / "retuned.yaml"
    other.write_text(yaml.safe_dump(data))
    log = tmp_path / "flight.mcap"
    with Sitl(["--params", str(other)]) as sitl:
        code = main(["fly", "--uri", sitl.uri, "--beacon", "udpin:127.0.0.1:0", "--insecure",
                     "--log", str(log), "--params", str(DEFAULT_PARAMS)])
        report = sitl.stop()
    err = capsys.readouterr().err
    assert code == 1
    assert "pid_rate.roll_kp" in err and "flightctl params push" in err
    assert not log.exists(), "nothing flew, so no flight log"
    assert report is not None and report["touchdowns"] == []
    assert report["supervisor_state"] != "FLYING"


def test_fly_flies_past_preflight_when_the_params_match(tmp_path, capsys):
    # The same check passes on a vehicle booted with the file; the run then stops at once
    # because no beacon fix ever arrives (no platform): preflight must not be what stopped it.
    from flightctl.beacon.bridge import BeaconBridge, BridgeConfig
    from flightctl.flightconfig import FlightConfig
    from flightctl.flightlog.recorder import open_log
    from flightctl.fly import fly_uri
    from flightctl.loop import WallClock
    from flightctl.vehicle import load_vehicle

    clock = WallClock()
    bridge = BeaconBridge(BridgeConfig("udpin:127.0.0.1:0", None, insecure=True),
                          lambda m: m - clock.t0)
    log = tmp_path / "flight.mcap"
    stop_at = clock.now() + 1.5
    with bridge, Sitl(["--params", str(DEFAULT_PARAMS)]) as sitl:
        fly_uri(sitl.uri, bridge, clock, FlightConfig(), load_vehicle(), log,
                params_file=DEFAULT_PARAMS, operator_stop=lambda: clock.now() > stop_at)
    header = open_log(log).header
    assert header["firmware_params"]["verified"] is True
    assert header["firmware_params"]["file"] == str(DEFAULT_PARAMS)
    assert len(header["firmware_params"]["sha256"]) == 64
