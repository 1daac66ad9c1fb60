"""The SITL Crazyflie without a positioning deck: its position is what the ground station
sends as external position (CRTP port 6, as cflib encodes it), fused with the IMU."""

from __future__ import annotations

import math
import struct

import numpy as np
import pytest

from sim.crazyflie.crtp import Port, encode
from sim.crazyflie.extpos import MAX_COVARIANCE, PREDICT_DT_S, ExternalPositionEstimator
from sim.crazyflie.firmware import Sensors, SimulatedCrazyflie


def test_external_positions_converge_the_filter_and_their_absence_lets_it_grow():
    f = ExternalPositionEstimator()
    assert f.p_pp == [MAX_COVARIANCE, MAX_COVARIANCE, 1.0], "100 m / 1 m initial std"
    rng = np.random.default_rng(0)
    truth = (0.4, -1.2, 0.3)
    for k in range(100):          # one second of 100 Hz mocap at 1 cm
        f.predict((0.0, 0.0, 0.0))
        f.update(tuple(t + 0.01 * rng.standard_normal() for t in truth), 0.01, k * 10)
    assert max(f.p_pp) < 1e-4 and max(f.p_vv) < 4e-3   # 1 cm, 6 cm/s
    for i in range(3):   # within 3 sigma of the filter's own uncertainty
        assert abs(f.pos[i] - truth[i]) < 3 * math.sqrt(f.p_pp[i])
    # the stream stops: the uncertainty passes the 10 cm the ground station flies on within
    # 1.5-4 s of dead reckoning (the safety config's "about 2 s")
    for k in range(1, 1000):  # noqa: B007 (k is the answer)
        f.predict((0.0, 0.0, 0.0))
        if math.sqrt(f.p_pp[0]) > 0.1:
            break
    assert 1.5 <= k * PREDICT_DT_S <= 4.0


def test_a_non_finite_external_position_is_not_fused():
    f = ExternalPositionEstimator()
    f.update((1.0, 2.0, 3.0), 0.01, 0)
    before = (list(f.pos), list(f.p_pp))
    f.update((math.nan, 0.0, 0.0), 0.01, 10)
    f.update((0.0, 0.0, 0.0), math.inf, 20)
    assert (f.pos, f.p_pp) == before and f.updates == 1


def _sensors(pos: tuple[float, float, float]) -> Sensors:
    return Sensors(np.array(pos), np.zeros(3), np.array([1.0, 0.0, 0.0, 0.0]), np.zeros(3),
                   np.zeros(3), (0.0, 0.0, 1.0))


def test_the_firmware_fuses_extpos_and_extpose_packets_as_cflib_sends_them():
    fw = SimulatedCrazyflie(np.random.default_rng(1), positioning="none")
    here = (0.7, 0.2, 0.45)
    for ms in range(50):
        fw.tick(ms, _sensors(here))
    var_x = fw.position_variance(0)
    assert var_x == MAX_COVARIANCE, "nothing sent yet: no positioning"
    for ms in range(50, 300):
        if ms % 10 == 0:
            pose = ms % 20 == 0
            data = struct.pack("<Bfffffff", 8, *here, 0.0, 0.0, 0.0, 1.0) if pose \
                else struct.pack("<fff", *here)
            fw.receive(encode(Port.LOCALIZATION, 1 if pose else 0, data), ms)
        fw.tick(ms, _sensors(here))
    assert fw.extpos_received == 25 and fw.extpos.updates == 25
    assert fw.est.pos == pytest.approx(here, abs=0.01)
    assert fw.position_variance(0) < 1e-4
    bad = struct.pack("<Bfffffff", 8, *here, math.nan, 0.0, 0.0, 1.0)
    fw.receive(encode(Port.LOCALIZATION, 1, bad), 300)
    assert fw.counters.malformed["bad_localization"] == 1
    assert fw.extpos.updates == 25


def test_kalman_reset_estimation_returns_the_filter_to_its_start():
    fw = SimulatedCrazyflie(np.random.default_rng(1), positioning="none")
    fw.receive(encode(Port.LOCALIZATION, 0, struct.pack("<fff", 1.0, 1.0, 1.0)), 0)
    assert fw.extpos.updates == 1
    ident = [p.full_name for p in fw.params.params].index("kalman.resetEstimation")
    fw.receive(encode(Port.PARAM, 2, struct.pack("<HB", ident, 1)), 10)
    assert fw.extpos.updates == 0 and fw.extpos.pos == [0.0, 0.0, 0.0]
    assert fw.params.value("kalman.resetEstimation") == 0, "the firmware clears the flag"


def test_a_deck_positioned_crazyflie_keeps_its_own_estimate():
    fw = SimulatedCrazyflie(np.random.default_rng(1), state_noise_m=0.001)
    fw.receive(encode(Port.LOCALIZATION, 0, struct.pack("<fff", 5.0, 5.0, 5.0)), 0)
    fw.tick(1, _sensors((0.0, 0.0, 0.0)))
    assert fw.extpos_received == 1 and fw.extpos.updates == 0
    assert max(abs(v) for v in fw.est.pos) < 0.01
