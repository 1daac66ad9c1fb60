"""Closed-loop behaviour of the default preset on the nonlinear plant (the tracking targets).

These assert behaviour (convergence, tracking error, no failed solves), not timing: timing is
measured by `flightctl sim --json` and reported in the README.
"""

import numpy as np
import pytest

from flightctl.control.config import preset
from flightctl.vehicle import load_vehicle
from sim.lockstep import LockstepConfig, LockstepRun
from sim.paths import make_path

V = load_vehicle()


def _run(scenario=None, path_file=None, scale=1.0, noise="none", seed=0, duration=10.0,
         name="default"):
    path = make_path(scenario, path_file, 1.0, scale)
    run = LockstepRun(V, path, preset(name), LockstepConfig(duration_s=duration, noise=noise,
                                                             seed=seed))
    return run.run()


def test_line_converges_within_two_seconds():
    m, _ = _run("line")
    assert m["converged_s"] is not None and m["converged_s"] <= 2.0
    assert m["rms_error_m"] < 0.01 and not m["diverged"] and m["failed_solves"] == 0


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_line_with_seed_noise(seed):
    m, _ = _run("line", noise="seed", seed=seed)
    assert m["converged_s"] is not None and m["converged_s"] <= 3.0
    assert m["rms_error_m"] <= 0.03


def test_ellipse_is_tracked_without_divergence():
    m, trace = _run("ellipse")
    a = trace.arrays()
    # A solve can hit OSQP's 5 ms time limit when the host stalls; such a tick is held (never
    # applied), so allow a couple.
    assert not m["diverged"] and m["failed_solves"] <= 2
    # The target is rms <= 2 cm; the paper's best was a minimum of 8 cm, never converging.
    assert m["rms_error_m"] <= 0.02
    err = np.linalg.norm(a["pos"] - a["target_pos"], axis=1)[a["t"] >= 3.0]
    assert err.max() < 0.08


def test_figure8_and_gpx_track():
    m, _ = _run("figure8")
    assert not m["diverged"] and m["converged_s"] is not None and m["rms_error_m"] <= 0.03
    from pathlib import Path

    gpx = Path(__file__).parents[1] / "data" / "around-visnjan-with-car.gpx"
    m, _ = _run(path_file=gpx, scale=0.1, duration=30.0)
    assert m["converged_s"] is not None and m["rms_error_m"] <= 0.03


def test_paper_preset_runs_and_reports_its_divergence_honestly():
    # Seed notes: the literal formulation (reference held over N = 5, hard e_z >= 0) diverges.
    m, trace = _run("line", name="paper", duration=5.0)
    a = trace.arrays()
    assert m["diverged"] and m["converged_s"] is None
    assert m["failed_solves"] > 0 and m["failed_solves"] == m["held_ticks"] + m["fallback_ticks"]
    assert "mpc" in set(a["applied"])


def test_forced_failures_are_held_and_counted():
    path = make_path("line")
    run = LockstepRun(V, path, preset("default"),
                      LockstepConfig(duration_s=3.0, force_failures_at=(150, 151)))
    m, trace = run.run()
    assert m["failed_solves"] == 2 and m["held_ticks"] == 2
    a = trace.arrays()
    assert np.array_equal(a["u"][150], a["u"][149]) and np.array_equal(a["u"][151], a["u"][149])
    assert m["converged_s"] is not None


def test_ellipse_with_a_10hz_beacon_estimates_the_deck_within_the_targets():
    """The GPS-rate beacon: ellipse 1 m/s, 10 Hz, sigma 2 cm, 50 ms latency: the platform
    estimate at each fix <= 1.5 cm rms and 50 ms ahead <= 2 cm rms (3D)."""
    from sim.beacon import BeaconConfig
    from sim.lockstep import LockstepConfig, LockstepRun

    run = LockstepRun(load_vehicle(), make_path("ellipse", None, 1.0), preset("default"),
                      LockstepConfig(duration_s=6.0, beacon=BeaconConfig(seed=7)))
    m = run._platform_metrics(_beacon_only(run))
    assert m["fixes"] >= 59
    assert m["estimate_rms_m"] <= 0.015
    assert m["ahead_50ms_rms_m"] <= 0.02


def _beacon_only(run):
    """Advance the beacon over the run without flying (the estimator metrics need only the
    delivered fixes and the truth); returns the trace arrays the metrics read."""
    import numpy as np

    t = np.arange(0.0, run.cfg.duration_s, run.ts)
    est = []
    for tk in t:
        s = run.path.sample(tk)
        pp, _, _ = run._platform_preview(tk, s.pos, s.vel)
        est.append(pp[0])
    truth = np.array([run.path.sample(tk).pos for tk in t])
    return {"t": t, "platform_est": np.array(est), "target_pos": truth}


class _ExactPreviewRun(LockstepRun):
    """The platform's exact future as the preview: isolates the controller from the predictor."""

    def _platform_preview(self, t, p_pos, p_vel):
        s = [self.path.sample(t + k * self.ts) for k in range(self.mpc.N + 1)]
        return (np.array([x.pos for x in s]), np.array([x.vel for x in s]),
                np.array([x.acc for x in s]))


def test_ellipse_with_the_exact_preview_meets_issue_2():
    """The feedforward leads the motors by their time constant: given the deck's exact future,
    the ellipse (8 m/s^2 at the ends) converges within 3 s to sub-cm tracking. Without the
    lead it converged only at 9.99 s (velocity error 0.23 m/s at the ends), rms 1.39 cm."""
    run = _ExactPreviewRun(V, make_path("ellipse", None, 1.0), preset("default"),
                           LockstepConfig(duration_s=10.0))
    m, trace = run.run()
    a = trace.arrays()
    assert m["converged_s"] is not None and m["converged_s"] <= 3.0
    assert m["rms_error_m"] <= 0.006
    vel_err = np.linalg.norm(a["vel"] - a["target_vel"], axis=1)[a["t"] >= 3.0]
    assert vel_err.max() < 0.1


def test_ellipse_with_the_estimated_preview_meets_issue_2():
    """The ellipse target from the controller's own prediction (no future of the path):
    converged_s <= 3 s and rms <= 2 cm. Before the turn rate's second derivative (w'') entered
    the prediction it converged only at 9.85 s: the preview's acceleration 0.1 s ahead was
    up to 4.4 m/s^2 off where the curvature peaks, and the velocity error reached 0.14 m/s at
    every end of the major axis. Tilt stays below 50 deg."""
    m, trace = _run("ellipse")
    a = trace.arrays()
    assert m["converged_s"] is not None and m["converged_s"] <= 3.0, m["converged_s"]
    assert not m["diverged"] and m["rms_error_m"] <= 0.01
    vel_err = np.linalg.norm(a["vel"] - a["target_vel"], axis=1)[a["t"] >= 3.0]
    assert vel_err.max() < 0.1
    tilt = np.degrees(np.arccos(np.cos(a["euler"][:, 0]) * np.cos(a["euler"][:, 1])))
    assert tilt.max() < 50.0


@pytest.mark.parametrize("seed", [0, 2])
def test_ellipse_through_a_10hz_beacon_tracks_within_3cm_with_the_route_model(seed):
    """The GPS-rate beacon (10 Hz, 2 cm, 2 cm/s, 50 ms), default preset: the learned route
    (flightctl.estimation.route) predicts the turns no local model sees. Measured over seeds
    0-9: 0.7-1.2 cm rms (last 3 s), the deck estimate 0.8-1.3 cm in 3D (seed 2 is the worst
    horizontally); with the turn UKF alone 14.7-16.9 cm, and it flipped the vehicle before the
    turn-rate prior."""
    from sim.beacon import BeaconConfig

    run = LockstepRun(V, make_path("ellipse", None, 1.0), preset("default"),
                      LockstepConfig(duration_s=10.0, seed=seed,
                                     beacon=BeaconConfig(seed=seed + 7)))
    m, trace = run.run()
    a = trace.arrays()
    tilt = np.degrees(np.arccos(np.cos(a["euler"][:, 0]) * np.cos(a["euler"][:, 1])))
    assert not m["diverged"] and tilt.max() < 70.0
    assert m["rms_error_m"] <= 0.03, m["rms_error_m"]
    assert m["platform"]["model"] == "route" and m["platform"]["ahead_50ms_rms_m"] <= 0.02
    assert m["platform"]["estimate_rms_m"] <= 0.015, m["platform"]
    assert run.beacon_platform.model is not None  # the route was learned and trusted


def test_ellipse_through_a_10hz_beacon_with_the_turn_model_alone_stays_up():
    """The fallback on its own: no flip (it flipped on every seed before the turn-rate
    prior), but about 15 cm of tracking error."""
    from sim.beacon import BeaconConfig

    run = LockstepRun(V, make_path("ellipse", None, 1.0), preset("default"),
                      LockstepConfig(duration_s=8.0, beacon=BeaconConfig(seed=7),
                                     platform_model="turn"))
    m, trace = run.run()
    a = trace.arrays()
    tilt = np.degrees(np.arccos(np.cos(a["euler"][:, 0]) * np.cos(a["euler"][:, 1])))
    assert not m["diverged"] and tilt.max() < 70.0
    assert m["rms_error_m"] <= 0.25


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_random_platform_motions_are_tracked_without_divergence(seed):
    # Turns either way, stops, reversals, speed changes (sim/path_family.py); the platform
    # is seen only through its noisy fixes. tools/path_family.py runs 200 of them.
    from sim.path_family import family_path

    path = family_path(seed, 12.0)
    metrics, trace = LockstepRun(load_vehicle(), path, preset("default"),
                                 LockstepConfig(duration_s=12.0, noise="seed",
                                                seed=seed)).run()
    a = trace.arrays()
    err = np.linalg.norm(a["pos"] - a["target_pos"], axis=1)
    horiz = np.linalg.norm((a["pos"] - a["target_pos"])[:, :2], axis=1)
    entry = int(np.flatnonzero(horiz < 0.05)[0])
    assert not metrics["diverged"] and a["t"][entry] < 3.0
    assert float(np.sqrt(np.mean(err[entry:] ** 2))) <= 0.03
