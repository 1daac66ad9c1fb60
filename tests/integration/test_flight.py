"""The flight loop end to end: lock-step landings, and full flights on the SITL through the
real cflib over udp:// (the world is a separate process; nothing is mocked)."""

from __future__ import annotations

import contextlib
import json
import subprocess
import sys
import time
from dataclasses import replace

import pytest

from flightctl.flightconfig import FlightConfig, PlatformModel
from flightctl.flightlog.recorder import read_log
from flightctl.fly import demo
from flightctl.realtime import loop_cpu, other_cpus
from flightctl.vehicle import load_vehicle
from sim.lockstep_landing import GPS_BEACON, LandingRunConfig, run_landing, run_landing_firmware
from sim.paths import make_path

VEHICLE = load_vehicle()


def _deck_inside(offset):
    dx, dy = offset
    return abs(dx) <= 0.09 and abs(dy) <= 0.04


@pytest.mark.parametrize("scenario", ["line", "ellipse"])
def test_lockstep_landings_with_seed_noise(scenario):
    """Motor-level lock-step, the paper's noise (5 cm / 1 cm/s on vehicle and platform);
    `flightctl mc` flies the hundreds of seeds (docs/results.md)."""
    for seed in range(3):
        s = run_landing(VEHICLE, make_path(scenario, speed_mps=1.0), FlightConfig(),
                        LandingRunConfig(noise="seed", seed=seed))
        assert s["landed"], (seed, s["final_phase"], s["landing_checks"])
        assert _deck_inside(s["touchdown_offset_m"])
        assert s["touchdown_source"] == "ground_truth"
        names = [p["name"] for p in s["phases"]]
        assert names[:3] == ["PREFLIGHT", "TAKEOFF", "APPROACH"] and names[-1] == "LANDED"


def test_line_lands_within_5_s_of_approach():
    s = run_landing(VEHICLE, make_path("line", speed_mps=1.0), FlightConfig(),
                    LandingRunConfig(noise="seed", seed=1))
    assert s["landed"] and s["time_to_land_s"] <= 5.0


@pytest.mark.parametrize("scenario", ["line", "ellipse"])
def test_attitude_setpoints_through_the_simulated_firmware_land(scenario):
    """The radio path without the radio: attitude MPC -> firmware PID -> plant at 1 kHz."""
    for seed in range(2):
        s = run_landing_firmware(VEHICLE, scenario, FlightConfig(),
                                 LandingRunConfig(noise="seed", seed=seed))
        assert s["landed"], (seed, s["final_phase"], s["landing_checks"], s["phases"])
        assert s["tilt_deg"] <= 20.0 and s["rel_speed_mps"][1] <= 0.5


class _Ticks:
    """Collects every tick record of a lock-step run (the recorder interface)."""

    def __init__(self) -> None:
        self.rows: list[str] = []

    def record(self, r, truth=None) -> None:
        # repr: exact floats, and NaN (the unused fourth input) equal to NaN
        self.rows.append(repr((r.t, r.phase, r.x_est.tolist(), r.platform_pos.tolist(),
                               r.target_pos.tolist(), r.iterations, r.u.tolist(), r.command,
                               r.safety_action, r.applied)))

    def event(self, t, kind, data) -> None:
        pass


@pytest.mark.parametrize("platform_model", [PlatformModel.JERK, PlatformModel.ROUTE])
def test_warm_up_before_every_tick_leaves_the_flight_identical(monkeypatch, platform_model):
    """Before a real-time tick FlightLoop fuses the newest platform fix ahead and predicts
    the deck's preview, its calm-deck peaks and the attitude reference, and warm_up reruns
    the last tick's pure stages; here both run before every lock-step tick, and every tick
    must come out bit for bit the same (the jerk predictor's scratch filter and the scratch
    QP included: the OSQP iterations, which follow the real solver's warm start, too; the
    route model runs at a 10 Hz beacon)."""
    import flightctl.loop as loop_module
    import flightctl.stages.deck as deck_module

    # The route model descends once it has learnt the route (10.6 s into this flight).
    fix_hz, seconds = (100.0, 6.0) if platform_model == PlatformModel.JERK else (10.0, 12.0)
    cfg = LandingRunConfig(noise="seed", seed=2, fix_hz=fix_hz, duration_s=seconds)
    flight = FlightConfig().with_(platform_model=platform_model)
    norms_calls = [0]   # the calm-deck peaks predicted: ahead (norms) or by the tick (peak)

    def counting(real):
        def counted(*args):
            norms_calls[0] += 1
            return real(*args)
        return counted

    for name in ("horizontal_acc_norms", "peak_horizontal_acc"):
        monkeypatch.setattr(deck_module, name, counting(getattr(deck_module, name)))
    cold = _Ticks()
    run_landing_firmware(VEHICLE, "ellipse", flight, cfg, recorder=cold)
    cold_calls, norms_calls[0] = norms_calls[0], 0
    real_tick = loop_module.FlightLoop.tick
    warmed: list[int] = []
    stats: list[loop_module.LoopStats] = []

    def tick_after_warm_up(self, now, lateness_s=0.0):
        self.prepare_warm_up()
        self.fuse_ahead(now)
        self.warm_up()
        warmed.append(1)
        stats[:] = [self.stats]
        return real_tick(self, now, lateness_s)

    monkeypatch.setattr(loop_module.FlightLoop, "tick", tick_after_warm_up)
    warm = _Ticks()
    run_landing_firmware(VEHICLE, "ellipse", flight, cfg, recorder=warm)
    assert len(warmed) == len(warm.rows) > 100
    assert warm.rows == cold.rows
    # The ticks flew the preview fuse_ahead prepared (the lock-step latency is constant, so
    # each one starts exactly where the tick needs it), not one of their own; but the first
    # with telemetry, whose latency lead was not known ahead.
    st = stats[0]
    assert st.preview_reused >= len(warm.rows) - 5 and st.preview_redone <= 1, st
    # The descent's calm-deck peaks too: fuse_ahead predicts them once per descending tick
    # (as the cold ticks did themselves), and the ticks do not predict them again.
    assert cold_calls > 20 and cold_calls <= norms_calls[0] <= cold_calls + 5


def test_a_noiseless_ellipse_through_the_firmware_lands_instead_of_waiting_lap_after_lap():
    """Deterministic, each lap is the same: with a fixed 0.45 s calm-deck look-ahead the final
    descent reached the deck a tick after every calm window closed and was climbed back, for
    ever. The look-ahead now shrinks to the time actually left (sink to the TOUCHDOWN height
    plus the idle ramp)."""
    s = run_landing_firmware(VEHICLE, "ellipse", FlightConfig(), LandingRunConfig())
    assert s["landed"], (s["final_phase"], s["phases"])
    assert s["tilt_deg"] <= 20.0 and _deck_inside(s["touchdown_offset_m"])


@pytest.mark.parametrize("scenario", ["line", "ellipse"])
def test_a_deck_estimate_3cm_low_still_lands_through_the_contact_detector(scenario):
    """A beacon whose heights read 3 cm low (a biased GNSS height): the drone stands on the
    deck 3 cm above the estimate, above the 1.5 cm TOUCHDOWN height, with the reference pulling
    it down. The mission's deck_contact row sees it resting and idles the motors; without the
    row it stayed in DESCEND, flying against the deck, and never landed (on the ellipse the
    calm-deck climb-back also lifted it off the deck it stood on)."""
    from flightctl.mission import TRANSITIONS

    assert any(row.condition == "deck_contact" for row in TRANSITIONS)
    s = run_landing_firmware(VEHICLE, scenario, FlightConfig(),
                             LandingRunConfig(noise="seed", seed=1, beacon_bias_m=(0.0, 0.0, -0.03),
                                              beacon_noise_m=0.005, beacon_vel_noise_mps=0.0,
                                              duration_s=20.0))
    assert s["landed"], (s["final_phase"], s["landing_checks"], s["phases"])
    assert s["rel_speed_mps"][1] <= 0.5 and _deck_inside(s["touchdown_offset_m"])
    assert [p["name"] for p in s["phases"]][-3:] == ["DESCEND", "TOUCHDOWN", "LANDED"]


BEACON_10HZ = dict(noise="seed", fix_hz=10.0, **GPS_BEACON)


@pytest.mark.parametrize("seed", [3])
def test_ellipse_landing_through_a_10hz_beacon_with_the_route_model(seed):
    """A GPS-rate beacon (10 Hz, 2 cm, 2 cm/s, 50 ms) on the radio path without the radio: the
    learned route lets the drone land on the ellipse (seeds 0-9: 10 landed since the deck-height
    IMM; before it one touched the deck in DESCEND, before the TOUCHDOWN gate opened)."""
    s = run_landing_firmware(VEHICLE, "ellipse", FlightConfig(),
                             LandingRunConfig(seed=seed, duration_s=25.0, **BEACON_10HZ))
    assert s["landed"], (seed, s["final_phase"], s["landing_checks"], s["phases"])
    assert _deck_inside(s["touchdown_offset_m"]) and s["rel_speed_mps"][1] <= 0.5


@pytest.mark.parametrize("seed", [0, 5])
def test_line_landing_through_a_10hz_beacon(seed):
    """A deck going straight, seen through the 10 Hz GPS-rate beacon: the route model never
    engages on a line, so the turn UKF's preview alone must not run ahead of the deck (with the
    old 60 rad/s^3 turn-jerk noise it ran 5-10 % fast, the drone flew 5.7 cm ahead, never
    passed the 3 cm DESCEND gate and was landed in place off the deck by the geofence)."""
    s = run_landing_firmware(VEHICLE, "line", FlightConfig(),
                             LandingRunConfig(seed=seed, duration_s=12.0, **BEACON_10HZ))
    assert s["landed"], (seed, s["final_phase"], s["landing_checks"], s["phases"])
    assert _deck_inside(s["touchdown_offset_m"]) and s["rel_speed_mps"][1] <= 0.5
    assert s["time_to_land_s"] <= 6.0


def test_the_turn_model_alone_never_descends_through_a_10hz_beacon():
    """Without the route the drone trails the ellipse's turns and the descent gates never
    open: it keeps tracking above the deck (safe) instead of landing."""
    s = run_landing_firmware(VEHICLE, "ellipse",
                             FlightConfig().with_(platform_model=PlatformModel.TURN),
                             LandingRunConfig(seed=3, duration_s=15.0, **BEACON_10HZ))
    assert not s["landed"] and s["final_phase"] == "APPROACH" and not s["touchdowns"]


def test_sitl_ellipse_landing_through_a_signed_10hz_beacon(tmp_path):
    """The real path with the GPS-rate beacon (10 Hz, 2 cm, 2 cm/s, 50 ms, signed, through the
    bridge): cflib over UDP, the route model learned in flight (seeds 0-9: 10 / 10 landed
    in two batches on an unloaded host)."""
    for seed in (0, 1):
        s = demo("ellipse", 1.0, tmp_path / f"seed{seed}", seed=seed, plots=False,
                 beacon_hz=10.0, beacon_noise_m=0.02, beacon_latency_ms=50.0,
                 beacon_vel_noise_mps=0.02)
        if s["landed"]:
            break
        # The suite's longest real-time flight (the route model learns for two laps): on a
        # slow shared host a telemetry gap over 300 ms lands the drone in place, which is the
        # safety rule doing its job, not this path failing; that alone earns a second seed.
        stalls = {e["reason"] for e in s["safety_events"]} & {
            "telemetry_stale_300ms", "telemetry_frozen_300ms"}
        assert stalls, (s["final_phase"], s["landing_checks"], s["phases"], s["safety_events"])
    assert s["landed"], (s["final_phase"], s["landing_checks"], s["phases"], s["safety_events"])
    assert _deck_inside(s["touchdown_offset_m"]) and s["rel_speed_mps"][1] <= 0.5


def _in_a_terminal(argv: list[str], timeout_s: float = 120.0) -> tuple[int, str]:
    """Run ``python -m flightctl ARGV`` with a pseudo-terminal as its stdin, stdout and
    stderr; (exit code, everything it wrote)."""
    import os
    import pty
    import select

    master, slave = pty.openpty()
    proc = subprocess.Popen([sys.executable, "-m", "flightctl", *argv], stdin=slave,
                            stdout=slave, stderr=slave, close_fds=True)
    os.close(slave)
    out = b""
    deadline = time.monotonic() + timeout_s
    try:
        while time.monotonic() < deadline:
            ready, _, _ = select.select([master], [], [], 0.5)
            if ready:
                try:
                    data = os.read(master, 65536)
                except OSError:   # EIO: the child closed the terminal
                    break
                if not data:
                    break
                out += data
            elif proc.poll() is not None:
                break
        code = proc.wait(timeout=max(1.0, deadline - time.monotonic()))
    finally:
        os.close(master)
        if proc.poll() is None:
            proc.kill()
    return code, out.decode(errors="replace")


def test_full_landing_over_udp_through_cflib(tmp_path):
    # `flightctl demo` as a user runs it, in a terminal: each connect step as it happens, in
    # order, then the status line rewritten in place, then the summary (--json).
    code, text = _in_a_terminal(["demo", "--scenario", "line", "--seed", "0", "--json",
                                 "--no-live", "--no-plots", "--out", str(tmp_path)])
    lines = text.replace("\r\n", "\n").split("\n")
    s = json.loads(next(line for line in reversed(lines) if line.startswith('{"')))
    assert code == 0, text[-2000:]
    marks = ["link: connecting to udp://127.0.0.1:", "TOC ", "params: verifying",
             "params: the firmware params match", "platform source: ", "preflight: ",
             "\r\x1b[KAPPROACH", "\r\x1b[KDESCEND"]
    at = [text.find(m) for m in marks]
    assert all(i >= 0 for i in at) and at == sorted(at), list(zip(marks, at, strict=True))
    assert s["landed"], (s["final_phase"], s["landing_checks"], s["phases"])
    assert _deck_inside(s["touchdown_offset_m"])
    # The world's touchdown time, on the loop's clock, falls in the loop's own descent.
    phases = {p["name"]: p["t_s"] for p in s["phases"]}
    touched = phases["APPROACH"] + s["time_to_land_s"]
    assert phases["DESCEND"] < touched <= phases["LANDED"] + 0.05, (touched, s["phases"])
    assert s["sitl"]["supervisor_state"] in ("LANDED", "RESET", "PRE_FLIGHT_CHECKS_NOT_PASSED",
                                             "PRE_FLIGHT_CHECKS_PASSED", "READY_TO_FLY"), \
        "shutdown must leave the drone out of the watchdog trap"
    assert s["sitl"]["estop"] is None
    prio = s["realtime_priority"]
    assert prio["priority"] == FlightConfig().realtime.loop_priority
    assert prio["applied"] or prio["reason"], "a refused SCHED_FIFO must say why"
    companions = prio["companions"]   # cflib's and the beacon's threads, below the loop
    assert companions["priority"] == FlightConfig().realtime.companion_priority < prio["priority"]
    assert companions["applied"] or companions["reason"]
    # The world stands in for the drone: real-time too, or it says why not.
    assert s["sitl"]["scheduling"].startswith("SCHED_FIFO 5") if prio["applied"] \
        else s["sitl"]["scheduling"].startswith("normal")
    # Both raised: the loop's process on one CPU, the world kept off it.
    pinned, cpu = prio["one_cpu"], loop_cpu()
    if prio["applied"] and companions["applied"] and cpu is not None:
        assert pinned == {"applied": True, "cpu": cpu, "reason": ""}
        others = ",".join(map(str, sorted(other_cpus(cpu))))
        assert s["sitl"]["scheduling"].endswith(f", CPUs {others}"), s["sitl"]["scheduling"]
    else:
        assert not pinned["applied"] and pinned["reason"]
    meta, cols = read_log(s["log"])
    assert meta["schema_version"] == 2 and meta["mode"] == "sitl"
    assert meta["firmware_params"]["verified"] is True
    assert {"TAKEOFF", "APPROACH", "DESCEND", "TOUCHDOWN", "LANDED"} <= set(cols["phase"])


def test_radio_outage_during_approach_holds_then_lands_in_place(tmp_path):
    # World time runs ~0.5 s ahead of the loop; the approach starts ~1.3 s into the loop.
    s = demo("line", 1.0, tmp_path, 0, ("--outage", "2.4:0.6"), plots=False)
    reasons = [e["reason"] for e in s["safety_events"]]
    assert "telemetry_stale_100ms" in reasons and "telemetry_stale_300ms" in reasons
    assert "LAND_IN_PLACE" in [p["name"] for p in s["phases"]]
    assert s["final_phase"] == "LANDED"
    assert s["sitl"]["supervisor_state"] != "LOCKED", "our outage must not lock the drone"


def test_low_battery_in_flight_lands_in_place(tmp_path):
    # A small battery that passes preflight and drains below 3.2 V under load within seconds.
    s = demo("line", 1.0, tmp_path, 0, ("--battery-soc", "0.5", "--battery-capacity-mah", "6"),
             plots=False)
    reasons = {e["reason"] for e in s["safety_events"]}
    assert reasons & {"battery_low", "low_power"}, reasons
    assert "LAND_IN_PLACE" in [p["name"] for p in s["phases"]]


def test_operator_stop_sends_the_supervisor_emergency_stop(tmp_path):
    t0 = time.monotonic()
    s = demo("line", 1.0, tmp_path, 0, plots=False,
             operator_stop=lambda: time.monotonic() - t0 > 3.0)
    assert [e for e in s["safety_events"] if e["action"] == "EMERGENCY_STOP"]
    assert s["sitl"]["estop"] == "supervisor e-stop"
    assert s["final_phase"] == "STOPPED"


def test_radio_uri_without_a_crazyradio_fails_fast_with_a_clear_message():
    t0 = time.monotonic()
    out = subprocess.run([sys.executable, "-m", "flightctl", "fly", "--uri",
                          "radio://0/80/2M/E7E7E7E7E7", "--beacon", "udpin:127.0.0.1:0",
                          "--insecure", "--no-alignment"],
                         capture_output=True, text=True, timeout=60)
    assert out.returncode != 0
    assert "no Crazyradio found" in out.stderr and "Traceback" not in out.stderr
    assert time.monotonic() - t0 < 20


def test_a_5m_beacon_glitch_is_gated_out_logged_and_the_landing_goes_on():
    """One fix 5 m east mid-approach: the platform filter refuses it, the loop logs it,
    and the drone still lands on the deck."""
    from sim.paths import make_path

    s = run_landing(load_vehicle(), make_path("line", None, 1.0), FlightConfig(),
                    LandingRunConfig(beacon_glitches=((2.5, 5.0),), duration_s=20.0))
    rejected = [e for e in s["events"] if e["kind"] == "platform_fix_rejected"]
    assert len(rejected) == 1
    assert 2.4 <= rejected[0]["t_s"] <= 2.6 and rejected[0]["pos"][0] > 4.0
    assert s["landed"]


class _RtkFloatUntil:
    """A platform feed whose fixes are not landing grade (RTK float) before ``until_s``."""

    def __init__(self, feed, until_s: float) -> None:
        self.feed, self.until_s = feed, until_s

    def latest(self):

        fix = self.feed.latest()
        return None if fix is None else replace(fix, landing_ok=fix.t_s >= self.until_s)


def _loop_with_float_fix(until_s: float):
    from flightctl.loop import FlightLoop

    class FloatFixLoop(FlightLoop):
        def __init__(self, vehicle, io, feed, *args, **kwargs) -> None:
            super().__init__(vehicle, io, _RtkFloatUntil(feed, until_s), *args, **kwargs)

    return FloatFixLoop


def test_a_fix_that_is_not_landing_grade_is_tracked_but_never_descended_on():
    s = run_landing(VEHICLE, make_path("line", speed_mps=1.0), FlightConfig(),
                    LandingRunConfig(noise="seed", seed=1), loop_class=_loop_with_float_fix(4.0))
    phases = {p["name"]: p["t_s"] for p in s["phases"]}
    assert s["landed"] and phases["APPROACH"] < 2.5, s["phases"]   # tracking from the start
    assert phases["DESCEND"] >= 4.0                                 # the landing waited
    never = run_landing(VEHICLE, make_path("line", speed_mps=1.0),
                        FlightConfig().with_(max_duration_s=8.0),
                        LandingRunConfig(noise="seed", seed=1, duration_s=8.0),
                        loop_class=_loop_with_float_fix(1e9))
    assert "DESCEND" not in {p["name"] for p in never["phases"]} and not never["landed"]


def test_a_rover_autopilot_is_asked_for_its_streams_and_the_landing_waits_for_rtk(tmp_path):
    # The deck's source a simulated ArduPilot rover at its 3 Hz default, RTK float for its
    # first 3 s: the bridge asks for 10 Hz, the drone tracks, and descends only on RTK fixed.
    from flightctl.flightlog.recorder import open_log

    s = demo("line", 1.0, tmp_path, 0, plots=False, autopilot=True, rtk_after_s=3.0,
             beacon_hz=10.0, beacon_noise_m=0.02, beacon_vel_noise_mps=0.02)
    assert s["landed"], (s["final_phase"], s["landing_checks"], s["phases"])
    streams = s["beacon"]["bridge"]["streams"]
    assert streams["GLOBAL_POSITION_INT"]["state"] == "accepted"
    assert s["beacon"]["sent"]["rates_hz"]["GLOBAL_POSITION_INT"] == 10.0
    assert s["beacon"]["bridge"]["rejected"].get("malformed", 0) == 0
    events = open_log(s["log"]).events
    report = [e["report"] for e in events if e["kind"] == "platform_source"]
    assert report and "GLOBAL_POSITION_INT" in report[0] and "not landing grade" in report[0]
    rtk = [e["t"] for e in events if e["kind"] == "platform_fix_quality" and e["landing_ok"]]
    descend = [e["t"] for e in events if e["kind"] == "phase" and e["to"] == "DESCEND"]
    approach = [e["t"] for e in events if e["kind"] == "phase" and e["to"] == "APPROACH"]
    assert rtk and descend and descend[0] >= rtk[0] > approach[0]


@pytest.mark.parametrize("scenario", ["line", "ellipse"])
def test_motor_commands_over_a_10_ms_link_land_through_the_commands_in_flight(scenario):
    # The paper's motor-level path with 10 ms each way: predicted through the commands in
    # flight and their torques it lands; holding the sampled rates instead, it tumbles.
    run = LandingRunConfig(noise="seed", latency_s=0.010, seed=1)
    s = run_landing(VEHICLE, make_path(scenario, speed_mps=1.0), FlightConfig(), run)
    assert s["landed"] and _deck_inside(s["touchdown_offset_m"]), s["phases"]
    held = run_landing(VEHICLE, make_path(scenario, speed_mps=1.0),
                       FlightConfig().with_(motor_latency_compensation=False), run)
    assert not held["landed"]


def test_ctrl_c_while_connecting_leaves_a_log_saying_where_it_stopped(tmp_path):
    import os
    import pty
    import select
    import signal
    import socket

    from flightctl.flightlog.recorder import open_log

    silent = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)   # takes datagrams, answers none
    silent.bind(("127.0.0.1", 0))
    log = tmp_path / "flight.mcap"
    master, slave = pty.openpty()
    proc = subprocess.Popen(
        [sys.executable, "-m", "flightctl", "fly", "--uri",
         f"udp://127.0.0.1:{silent.getsockname()[1]}", "--beacon", "udpin:127.0.0.1:0",
         "--insecure", "--no-live", "--log", str(log)],
        stdin=slave, stdout=slave, stderr=slave, close_fds=True,
        # a pytest started as a background job (no job control) has SIGINT ignored, and an
        # ignored signal stays ignored across exec: give the station a terminal's default
        preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_DFL))
    os.close(slave)
    out = b""
    try:
        deadline = time.monotonic() + 30.0
        while b"link: connecting" not in out and time.monotonic() < deadline:
            if select.select([master], [], [], 0.2)[0]:
                out += os.read(master, 65536)
        assert b"link: connecting" in out, out
        proc.send_signal(signal.SIGINT)
        deadline = time.monotonic() + 10.0    # drain the terminal: a full pty blocks its writer
        while proc.poll() is None and time.monotonic() < deadline:
            if select.select([master], [], [], 0.1)[0]:
                with contextlib.suppress(OSError):
                    out += os.read(master, 65536)
        assert proc.poll() is not None, out.decode(errors="replace")[-3000:]
        code = proc.wait(timeout=1.0)
    finally:
        os.close(master)
        silent.close()
        if proc.poll() is None:
            proc.kill()
    assert code == 130
    stopped = open_log(log)
    assert stopped.summary["stopped_at"] == "link"
    assert stopped.summary["stopped_reason"] == "interrupted (Ctrl-C)"
    assert stopped.rows == [] and stopped.complete
    assert next(e for e in stopped.events if e["kind"] == "stopped")["at"] == "link"
