"""Several worlds at once (``python -m sim --count N``) flown by cflib's own ``Swarm``."""

from __future__ import annotations

import time

import cflib.crtp
import numpy as np
import pytest
from cflib.crazyflie.swarm import CachedCfFactory, Swarm
from cflib.crazyflie.syncCrazyflie import SyncCrazyflie
from cflib.positioning.motion_commander import MotionCommander

from flightctl.link.options import TOC_CACHE_DIR
from flightctl.sitl import Sitl

pytestmark = pytest.mark.sitl
cflib.crtp.init_drivers()

HEIGHTS_M = (0.3, 0.45, 0.6)
SPACING_M = 0.5
MOTION_WORLD, FORWARD_M = 1, 0.3


def _hop(scf: SyncCrazyflie, height_m: float, motion: bool) -> None:
    """What a swarm script does per drone: take off, hold, land; with the high-level
    commander, or (``motion``) cflib's MotionCommander, which also moves 0.3 m forward."""
    if motion:
        mc = MotionCommander(scf)
        mc.take_off(height_m, velocity=0.6)
        mc.forward(FORWARD_M, velocity=0.5)
        mc.land(velocity=0.6)
        return
    hl = scf.cf.high_level_commander
    hl.takeoff(height_m, 1.0)
    time.sleep(1.6)
    hl.land(0.0, 1.0)
    time.sleep(1.4)
    hl.stop()


def test_cflib_swarm_flies_three_worlds_sharing_one_platform(tmp_path):
    """Three worlds, one per port, one platform: cflib's Swarm takes each drone to its own
    height and lands it, one through MotionCommander; each world's ground truth
    shows its own drone, started SPACING_M apart across the shared deck's path, and the
    worlds' clocks started together."""
    truth = tmp_path / "truth.csv"
    TOC_CACHE_DIR.mkdir(parents=True, exist_ok=True)
    with Sitl(["--shared-platform", "--spacing", str(SPACING_M), "--state-noise", "0.0005",
               "--truth-log", str(truth)], count=3) as s:
        assert len(set(s.uris)) == 3
        args = {uri: [h, i == MOTION_WORLD]
                for i, (uri, h) in enumerate(zip(s.uris, HEIGHTS_M, strict=True))}
        with Swarm(s.uris, factory=CachedCfFactory(rw_cache=str(TOC_CACHE_DIR))) as swarm:
            swarm.parallel_safe(_hop, args_dict=args)
        s.stop()
    reports = s.reports
    assert len(reports) == 3 and all(r is not None for r in reports)
    epochs = [r["epoch_monotonic_s"] for r in reports if r is not None]
    assert max(epochs) - min(epochs) < 0.05, "the worlds' clocks start on one signal"
    logs = [truth] + [truth.with_name(f"truth-{i}.csv") for i in (1, 2)]
    starts, decks = [], []
    for i, (log, report, height) in enumerate(zip(logs, reports, HEIGHTS_M, strict=True)):
        assert report is not None
        t = np.loadtxt(log, delimiter=",", skiprows=1)
        pos = t[:, 1:4]
        if i == MOTION_WORLD:
            moved = pos[:, 0].max() - pos[0, 0]
            assert abs(moved - FORWARD_M) < 0.05, f"MotionCommander forward: {moved:.3f} m"
        else:
            assert report["high_level"]["commands"].get("takeoff") == 1, f"world {i}"
        assert abs(pos[:, 2].max() - height) < 0.06, f"world {i} climbed to its own height"
        assert pos[-1, 2] < 0.02 and report["touchdowns"], f"world {i} landed"
        starts.append(pos[0, :2])
        decks.append(t[:, 18:20])
    n = min(len(d) for d in decks)
    assert np.ptp(decks[0][:n], axis=0).max() > 0.5, "the platform moved"
    for deck in decks[1:]:
        assert np.allclose(deck[:n], decks[0][:n]), "one platform, the same in every world"
    gaps = np.diff(np.array(starts), axis=0)
    assert np.allclose(gaps, [[0.0, SPACING_M]] * 2, atol=1e-9), "drones spaced along y"
