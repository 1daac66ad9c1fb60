"""The platform link's judgement, on a virtual clock: a source's clock and the order of its
fixes, the fix quality, the stream requests, and a bursty link through the real bridge."""

from __future__ import annotations

import pytest

from flightctl.beacon.bridge import BeaconBridge, BridgeConfig
from flightctl.beacon.mavlink import (
    EKF_GPS_GLITCHING,
    EKF_POS_HORIZ_ABS,
    MAV_AUTOPILOT_ARDUPILOTMEGA,
    MAV_AUTOPILOT_INVALID,
    MAV_AUTOPILOT_PX4,
    MAV_CMD_SET_MESSAGE_INTERVAL,
    MAV_RESULT_ACCEPTED,
    MAV_RESULT_UNSUPPORTED,
    Encoder,
)
from flightctl.beacon.quality import FixQuality, QualityConfig
from flightctl.beacon.streams import StreamRequester
from flightctl.beacon.timing import BootClock

KEY = bytes(range(32))


# ---- the clock and the order --------------------------------------------------------------
def test_fixes_in_order_are_used_and_a_duplicate_or_a_late_one_is_not():
    c = BootClock()
    assert c.admit(10_000, 5.00, 0.0)[0] is None
    assert c.admit(10_100, 5.10, 0.1)[0] is None
    assert c.admit(10_100, 5.11, 0.0)[0] == "out_of_order"           # the same fix again
    assert c.admit(10_050, 5.12, 0.0)[0] == "out_of_order"           # late, 50 ms behind


def test_a_burst_of_packets_late_by_more_than_a_second_is_no_reboot():
    c = BootClock()
    t = 0.0
    for k in range(20):                                              # 10 Hz, on time
        t = 1.0 + 0.1 * k
        assert c.admit(100_000 + 100 * k, t, 0.1)[0] is None
    newest = c.last_boot_ms
    for k in range(3):                                               # 1.5 s late, together
        assert c.admit(newest - 1500 + 100 * k, t + 0.01 * (k + 1), 0.01)[0] == "out_of_order"
    assert c.admit(newest + 100, t + 0.1, 0.07)[0] is None           # the old clock goes on
    assert c.reboots == 0


def test_a_reboot_is_recognised_from_silence_or_from_its_clock_carrying_on():
    silent = BootClock()
    silent.admit(300_000, 10.0, 0.1)
    assert silent.admit(2_000, 13.0, 3.0)[0] is None and silent.reboots == 1
    quick = BootClock()                                              # no silence to go by
    quick.admit(300_000, 10.0, 0.1)
    verdicts = [quick.admit(500 + 100 * k, 10.1 + 0.1 * k, 0.1)[0] for k in range(7)]
    assert verdicts[:5] == ["out_of_order"] * 5 and verdicts[5:] == [None, None]
    assert quick.reboots == 1


def test_a_bursty_link_loses_nothing_to_staleness_after_its_first_burst():
    # Five 10 Hz fixes held back and sent together every 1.2 s: the oldest of each burst is
    # 1.2 s old, and the link has shown that jitter from its second burst on.
    enc = Encoder(42, 220, KEY)
    b = BeaconBridge(BridgeConfig("udpin:127.0.0.1:0", KEY, heartbeat_hz=0.0, stream_hz=0.0))
    try:
        boot = 10_000
        for burst in range(20):
            rx = 100.0 + 1.2 * burst
            for _ in range(5):
                boot += 240
                msg = enc.mav.global_position_int_encode(boot, 452745000, 137213000, 280000,
                                                         0, 0, 0, 0, 0)
                b.handle_datagram(enc.encode(msg), rx)
        st = b.stats()
    finally:
        b.close()
    assert st["rejected"].get("stale_fix", 0) <= 4 and st["accepted"] >= 96


# ---- the fix quality -----------------------------------------------------------------------
@pytest.mark.parametrize(("reports", "reject", "landing", "why"), [
    ([], None, False, "no fix quality: no GPS_RAW_INT"),
    ([("gps", 6, 14, 18)], None, True, "RTK fixed"),
    ([("gps", 5, 250, 18)], None, False, "RTK float, landing needs RTK fixed"),
    ([("gps", 3, 2500, 12)], None, False, "3D fix, landing needs RTK fixed"),
    ([("gps", 6, 120, 18)], None, False, "h_acc 12.0 cm > 5.0 cm"),
    ([("gps", 6, 14, 4)], None, False, "4 satellites < 6"),
    ([("gps", 6, 0, 255)], None, True, "RTK fixed"),                  # nothing reported
    ([("gps", 1, 0, 0)], "no_fix", False, "no fix"),
    ([("gps", 6, 14, 18), ("ekf", EKF_POS_HORIZ_ABS | EKF_GPS_GLITCHING)], "no_fix", False,
     "estimator: GPS glitching"),
    ([("gps", 6, 14, 18), ("ekf", 0)], "no_fix", False, "estimator: no absolute position"),
    ([("old_gps", 6, 14, 18)], None, False, "no fix quality: GPS_RAW_INT older than 2 s"),
])
def test_the_fix_quality_names_what_a_landing_waits_for(reports, reject, landing, why):
    q = FixQuality(QualityConfig())
    for r in reports:
        if r[0] == "ekf":
            q.ekf_status(1, 10.0, r[1])
        else:
            q.gps_raw(1, 7.0 if r[0] == "old_gps" else 10.0, r[1], r[2], r[3])
    j = q.judge(1, 10.2)
    assert (j.reject, j.landing_ok, j.why) == (reject, landing, why)


# ---- the stream requests ------------------------------------------------------------------
def _mav():
    return Encoder(245, 191).mav


def _asked(msgs):
    return sorted((int(m.param1), round(m.param2)) for m in msgs
                  if m.get_type() == "COMMAND_LONG"
                  and m.command == MAV_CMD_SET_MESSAGE_INTERVAL)


def test_only_an_autopilot_is_asked_and_in_its_own_dialect():
    r = StreamRequester("global", 10.0)
    r.heartbeat(42, 220, MAV_AUTOPILOT_INVALID, 0.0)           # a GPS beacon: nothing
    assert r.poll(_mav(), 0.0) == []
    r.heartbeat(1, 1, MAV_AUTOPILOT_ARDUPILOTMEGA, 0.0)
    # GLOBAL_POSITION_INT 10 Hz, GPS_RAW_INT 5 Hz, EKF_STATUS_REPORT 2 Hz
    assert _asked(r.poll(_mav(), 0.0)) == [(24, 200_000), (33, 100_000), (193, 500_000)]
    px4 = StreamRequester("local", 30.0)
    px4.heartbeat(1, 1, MAV_AUTOPILOT_PX4, 0.0)
    assert _asked(px4.poll(_mav(), 0.0)) == [(32, 33_333)]     # LOCAL_POSITION_NED


def test_unanswered_or_refused_requests_fall_back_to_data_streams():
    r = StreamRequester("global", 10.0)
    r.heartbeat(1, 1, MAV_AUTOPILOT_ARDUPILOTMEGA, 0.0)
    mav = _mav()
    sent = [len(_asked(r.poll(mav, t))) for t in (0.0, 0.5, 1.0, 2.0)]
    assert sent == [3, 0, 3, 3]                                # asked again every second
    legacy = [m for m in r.poll(mav, 3.0) if m.get_type() == "REQUEST_DATA_STREAM"]
    assert sorted((m.req_stream_id, m.req_message_rate) for m in legacy) == \
        [(2, 5), (6, 10), (12, 2)]                           # EXTENDED_STATUS, POSITION, EXTRA3
    refused = StreamRequester("global", 10.0)
    refused.heartbeat(1, 1, MAV_AUTOPILOT_ARDUPILOTMEGA, 0.0)
    refused.poll(mav, 0.0)
    refused.acked(MAV_CMD_SET_MESSAGE_INTERVAL, MAV_RESULT_UNSUPPORTED, 0.01)
    out = refused.poll(mav, 0.02)
    assert [m.req_stream_id for m in out if m.get_type() == "REQUEST_DATA_STREAM"] == [6]


def test_an_accepted_stream_is_asked_again_only_when_its_rate_falls():
    r = StreamRequester("global", 10.0)
    r.heartbeat(1, 1, MAV_AUTOPILOT_ARDUPILOTMEGA, 0.0)
    mav = _mav()
    r.poll(mav, 0.0)
    for _ in range(3):
        r.acked(MAV_CMD_SET_MESSAGE_INTERVAL, MAV_RESULT_ACCEPTED, 0.05)
    for k in range(60):                                        # 10 Hz arrives, then stops
        r.arrived("GLOBAL_POSITION_INT", 0.1 + 0.1 * k)
        r.arrived("GPS_RAW_INT", 0.1 + 0.1 * k)
        r.arrived("EKF_STATUS_REPORT", 0.1 + 0.1 * k)
    assert r.rate_hz("GLOBAL_POSITION_INT", 6.0) == pytest.approx(10.0)
    assert _asked(r.poll(mav, 5.1)) == []                      # at its rate: left alone
    assert _asked(r.poll(mav, 10.2)) == [(24, 200_000), (33, 100_000), (193, 500_000)]
