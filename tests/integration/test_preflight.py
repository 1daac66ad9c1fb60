"""`flightctl fly` verifies the vehicle's firmware params before anything flies."""

from __future__ import annotations

import yaml

from flightctl.cli import main
from flightctl.flightlog.recorder import open_log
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
    # nothing flew; the log says where it stopped and why
    stopped = open_log(log)
    assert stopped.rows == [] and stopped.summary["stopped_at"] == "params"
    assert "pid_rate.roll_kp" in stopped.summary["stopped_reason"] or \
        "firmware params differ" in stopped.summary["stopped_reason"]
    assert [e["step"] for e in stopped.events if e["kind"] == "connect_step"] == ["link"]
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


def test_a_preflight_that_times_out_names_the_checks_still_failing(tmp_path):
    # No beacon fix ever arrives: PREFLIGHT gives up and says it was the platform feed, in
    # the summary and in the log's phase event.
    from dataclasses import replace

    from flightctl.beacon.bridge import BeaconBridge, BridgeConfig
    from flightctl.flightconfig import FlightConfig
    from flightctl.flightlog.recorder import open_log
    from flightctl.fly import fly_uri
    from flightctl.loop import WallClock
    from flightctl.vehicle import load_vehicle

    base = FlightConfig()
    cfg = base.with_(mission=replace(base.mission, preflight_timeout_s=1.0))
    clock = WallClock()
    bridge = BeaconBridge(BridgeConfig("udpin:127.0.0.1:0", None, insecure=True),
                          lambda m: m - clock.t0)
    log = tmp_path / "flight.mcap"
    stop_at = clock.now() + 8.0   # a bound, in case PREFLIGHT never gave up
    with bridge, Sitl(["--params", str(DEFAULT_PARAMS)]) as sitl:
        _, summary = fly_uri(sitl.uri, bridge, clock, cfg, load_vehicle(), log,
                             params_file=DEFAULT_PARAMS,
                             operator_stop=lambda: clock.now() > stop_at)
    assert [p["name"] for p in summary["phases"]] == ["PREFLIGHT", "STOPPED"]
    # (a telemetry gap at that very tick on a busy host adds "telemetry" to the list)
    assert "platform_feed" in summary["preflight_failed"]
    gave_up = [e for e in open_log(log).events if e.get("condition") == "preflight_timeout"]
    assert len(gave_up) == 1 and gave_up[0]["failed_checks"] == summary["preflight_failed"]
