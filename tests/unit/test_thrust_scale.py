"""The thrust-scale estimator on synthetic flights with a known truth."""

from __future__ import annotations

import itertools
import math

import numpy as np
import pytest

from flightctl.estimation.thrust_scale import ThrustScaleEstimator

M, G, T_MAX = 0.028, 9.81, 0.439


def fly(true_s: float, seconds: float, thrust_n: float = 0.26, noise_mps: float = 0.01,
        clear: bool = True, seed: int = 0) -> ThrustScaleEstimator:
    """Telemetry at 100 Hz of a vehicle whose rotors give true_s x the sent thrust; the
    station sends its corrected thrust for an effective ``thrust_n``."""
    rng = np.random.default_rng(seed)
    est = ThrustScaleEstimator(M, G, T_MAX)
    vz, t = 0.0, 0.0
    for _ in range(int(seconds * 100)):
        sent = est.correct(thrust_n)
        est.sent(t, sent)
        vz += (true_s * sent / M - G) * 0.01
        t += 0.01
        est.observe(t, vz + rng.normal(0.0, noise_mps), 0.0, 0.0, clear)
    return est


@pytest.mark.parametrize("true_s", [0.7, 0.87, 1.0, 1.3])
def test_converges_to_the_true_scale_within_three_seconds(true_s: float) -> None:
    est = fly(true_s, 3.0)
    assert est.scale == pytest.approx(true_s, abs=0.03)
    assert est.updates > 250


def test_learns_nothing_near_a_surface() -> None:
    est = fly(0.7, 3.0, clear=False)
    assert est.scale == 1.0 and est.updates == 0


def test_a_saturated_thrust_is_not_evidence() -> None:
    est = ThrustScaleEstimator(M, G, T_MAX)
    for k in range(200):
        est.sent(k * 0.01, T_MAX)
        est.observe(k * 0.01 + 0.01, 0.0, 0.0, 0.0, True)   # no climb at full thrust
    assert est.scale == 1.0


def test_a_vehicle_stuck_on_the_floor_ramps_its_thrust_up_until_it_would_lift() -> None:
    est = ThrustScaleEstimator(M, G, T_MAX)
    asked = 1.2 * M * G                                        # 20 % above hover, effective
    scales = []
    for k in range(300):
        est.sent(k * 0.01, est.correct(asked))
        est.observe(k * 0.01 + 0.01, 0.0, 0.0, 0.0, False, stuck_on_floor=True)
        scales.append(est.scale)
    assert all(b <= a for a, b in itertools.pairwise(scales))
    # it would lift as soon as s_hat is below the floor's bound (s < g / H at 1.2 x hover).
    assert scales[-1] < 1.0 / 1.2 * 1.01 and scales[-1] >= est.cfg.bounds[0]
    assert scales[10] > 0.9, "the ramp is gradual, not a jump"


def test_correct_divides_and_clips() -> None:
    est = ThrustScaleEstimator(M, G, T_MAX)
    est.scale = 0.8
    assert est.correct(0.2) == pytest.approx(0.25)
    assert est.correct(1.0) == T_MAX and est.correct(-1.0) == 0.0
    assert math.isfinite(est.var)
