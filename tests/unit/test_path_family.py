"""The random platform motions: feasible for a ground vehicle (curvature, braking, jerk),
varied (turns both ways, stops, reversals), and the same for the same seed."""

from __future__ import annotations

import numpy as np

from sim.path_family import A_BRAKE, A_DRIVE, A_LAT, DT_S, R_MIN, family_path


def test_every_motion_is_one_a_ground_vehicle_can_drive():
    kinds: set[str] = set()
    sides = set()
    for seed in range(20):
        p = family_path(seed, 20.0)
        speed = np.linalg.norm(p.vel, axis=1)
        acc = p.acc[:, :2]
        heading = np.where(speed[:, None] > 1e-6, p.vel[:, :2] / np.maximum(speed, 1e-9)[:, None],
                           0.0)
        along = np.einsum("ij,ij->i", acc, heading)
        lateral = heading[:, 0] * acc[:, 1] - heading[:, 1] * acc[:, 0]
        moving = speed > 0.05
        assert np.all(np.abs(lateral[moving]) <= A_LAT * 1.05 + 0.05), seed
        assert np.all(np.abs(lateral[moving]) / speed[moving] ** 2 <= 1.0 / R_MIN + 0.1), seed
        assert along.min() >= -A_BRAKE - 1e-6 and along.max() <= A_DRIVE + 1e-6, seed
        jerk = np.linalg.norm(np.diff(acc, axis=0), axis=1) / DT_S
        assert jerk.max() < 40.0, (seed, jerk.max())
        assert np.isfinite(p.pos).all() and p.duration_s == 20.0
        kinds |= {s.kind for s in p.segments}
        sides |= {np.sign(s.kappa) for s in p.segments if s.kind == "turn"}
    assert kinds == {"straight", "turn", "stop", "reverse", "speed"} and sides == {-1.0, 1.0}


def test_a_seed_gives_the_same_motion():
    a, b = family_path(7), family_path(7)
    assert np.array_equal(a.pos, b.pos) and a.segments == b.segments
    assert not np.array_equal(a.pos, family_path(8).pos)
    s = a.sample(3.001)
    assert np.allclose(s.pos, (a.pos[1500] + a.pos[1501]) / 2, atol=1e-6)
