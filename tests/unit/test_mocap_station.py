"""The station's side of motion capture: which systems ``--mocap`` names, the deck body as a
platform source, the drone's pose forwarded through cflib's external-position API."""

from __future__ import annotations

import math

import numpy as np
import pytest
from cflib.crazyflie import Crazyflie

from flightctl.errors import ConfigError
from flightctl.positioning.deck import MocapDeckFeed
from flightctl.positioning.extpos import ExternalPoseSender
from flightctl.positioning.mocap import MocapPose, MocapSource


@pytest.mark.parametrize(("text", "system", "host", "port", "lib"), [
    ("qualisys://10.0.0.5:22222", "qualisys", "10.0.0.5", 22222,
     {"hostname": "10.0.0.5", "port": "22222"}),
    ("qualisys://qtm-pc", "qualisys", "qtm-pc", None, {"hostname": "qtm-pc"}),
    ("optitrack://192.168.1.2:1510", "optitrack", "192.168.1.2", 1510,
     {"hostname": "192.168.1.2", "port_command": "1510"}),
    ("vicon://vicon.lab", "vicon", "vicon.lab", None, {"hostname": "vicon.lab"}),
])
def test_a_mocap_source_names_the_library_s_own_options(text, system, host, port, lib):
    src = MocapSource.parse(text)
    assert (src.system, src.host, src.port) == (system, host, port)
    assert src.library_config() == lib
    assert MocapSource.parse(str(src)) == src


@pytest.mark.parametrize(("text", "why"), [
    ("mocap", "SYSTEM://HOST"), ("phasespace://h", "SYSTEM://HOST"),
    ("qualisys://", "SYSTEM://HOST"), ("qualisys://h:x", "must be a number"),
    ("qualisys://h:0", "within [1, 65534]"), ("vrpn://h:3883", "takes no port"),
    ("qualisys://:22222", "no host"),
])
def test_a_bad_mocap_source_is_one_clear_error(text, why):
    with pytest.raises(ConfigError) as err:
        MocapSource.parse(text)
    assert why in str(err.value) and str(err.value).startswith("--mocap:")


def _poses(track, hz=100.0, seconds=2.0, noise=0.0005, seed=0):  # type: ignore[no-untyped-def]
    rng = np.random.default_rng(seed)
    for k in range(int(hz * seconds)):
        t = k / hz
        p = np.asarray(track(t)) + rng.standard_normal(3) * noise
        yield t, MocapPose(100.0 + t, (float(p[0]), float(p[1]), float(p[2])),
                           (1.0, 0.0, 0.0, 0.0))


@pytest.mark.parametrize(("track", "velocity", "tolerance"), [
    # straight at 1 m/s: the fit's noise only
    (lambda t: (t, 0.5 * t, 0.1), lambda t: (1.0, 0.5, 0.0), 0.02),
    # the paper's ellipse end: radius 0.125 m at 1 m/s, 8 m/s^2 (a straight-line slope over
    # the same 0.1 s lags 0.4 m/s here)
    (lambda t: (0.125 * math.cos(8 * t), 0.125 * math.sin(8 * t), 0.1),
     lambda t: (-math.sin(8 * t), math.cos(8 * t), 0.0), 0.06),
])
def test_the_deck_body_gives_its_velocity_without_lag(track, velocity, tolerance):
    feed = MocapDeckFeed(lambda m: m - 100.0)
    errors, seqs = [], []
    for t, pose in _poses(track):
        feed(pose)
        fix = feed.latest()
        if fix is None or t < 0.2:
            continue
        assert fix.t_s == pytest.approx(t)
        assert fix.pos == pose.pos
        errors.append(np.subtract(fix.vel, velocity(t)))
        seqs.append(fix.seq)
    rms = float(np.sqrt(np.mean(np.square(errors))))
    assert rms < tolerance
    assert seqs == sorted(set(seqs)), "one new fix per frame"


def test_the_pose_sender_goes_through_cflib_at_most_at_its_rate():
    cf = Crazyflie()      # no link open: cflib drops the packets, the sender counts them
    sender = ExternalPoseSender(lambda: cf, max_rate_hz=100.0)
    for k in range(300):  # a 300 Hz system
        sender(MocapPose(50.0 + k / 300.0, (0.1, 0.2, 0.3), (1.0, 0.0, 0.0, 0.0)))
    assert 95 <= sender.sent <= 101 and sender.sent + sender.skipped_rate == 300
    assert sender.rate_hz() == pytest.approx(100.0, rel=0.01)
    gone = ExternalPoseSender(lambda: None)
    gone(MocapPose(1.0, (0.0, 0.0, 0.0), (1.0, 0.0, 0.0, 0.0)))
    assert (gone.sent, gone.skipped_no_link) == (0, 1)
    assert gone.age_s() == math.inf, "never sent: preflight's positioning check fails"
