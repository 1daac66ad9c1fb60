"""The frame alignment: the fit recovers a transform from the two tracks of a drone riding the
deck, refuses what it cannot measure, and a stale or broken file stops a flight in one line."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest

from flightctl.alignment import (
    IDENTITY,
    AlignedFeed,
    Alignment,
    fit_alignment,
    load_alignment,
    write_alignment,
)
from flightctl.errors import ConfigError
from flightctl.types import PlatformFix

TRUE = Alignment(math.radians(3.0), (0.05, -0.03, 0.02))


def _tracks(seed: int, n: int = 400, sigma: float = 0.02, length: float = 4.0
            ) -> tuple[np.ndarray, np.ndarray]:
    """The deck driven along a line with a bend (source frame) and the drone riding it (drone
    frame), the source's fixes noisy as an RTK beacon's."""
    rng = np.random.default_rng(seed)
    s = np.linspace(0.0, length, n)
    source = np.column_stack([s, 0.3 * np.sin(s), np.full(n, 0.1)])
    drone = np.array([TRUE.apply(p, np.zeros(3))[0] for p in source])
    noisy = source + rng.normal(0.0, sigma, source.shape) * [1.0, 1.0, 2.0]
    return drone + rng.normal(0.0, 0.002, drone.shape), noisy


@pytest.mark.parametrize("seed", range(5))
def test_the_fit_recovers_yaw_and_offset_from_the_two_tracks(seed: int) -> None:
    drone, source = _tracks(seed)
    fit = fit_alignment(drone, source, "test", now_unix_s=1000.0)
    assert abs(math.degrees(fit.yaw_rad - TRUE.yaw_rad)) < 0.2
    assert np.allclose(fit.offset_m[:2], TRUE.offset_m[:2], atol=0.006)
    assert abs(fit.offset_m[2] - TRUE.offset_m[2]) < 0.01   # 400 fixes of 4 cm height noise
    assert 0.02 < fit.rms_m < 0.035 and fit.samples == 400 and fit.spread_m > 3.9


def test_a_deck_that_hardly_moved_or_a_drone_that_slid_is_refused() -> None:
    drone, source = _tracks(0, length=0.2)
    with pytest.raises(ConfigError, match=r"the deck moved 0\.2\d m"):
        fit_alignment(drone, source)
    drone, source = _tracks(0)
    drone[::2, 1] += 0.15            # a drone rocking 15 cm across the deck
    with pytest.raises(ConfigError, match="cm rms"):
        fit_alignment(drone, source)
    with pytest.raises(ConfigError, match=">= 10 matched"):
        fit_alignment(drone[:5], source[:5])


def test_the_file_round_trips_and_a_stale_missing_or_broken_one_is_one_line(tmp_path) -> None:
    drone, source = _tracks(1)
    fit = fit_alignment(drone, source, "test", now_unix_s=1000.0)
    path = write_alignment(fit, tmp_path / "a.json")
    back = load_alignment(path, now_unix_s=1000.0 + 3600.0)
    assert back == fit and json.loads(path.read_text())["yaw_deg"] == pytest.approx(
        math.degrees(fit.yaw_rad), abs=1e-4)
    cases = {"stale": (path, "h old"), "missing": (tmp_path / "nope.json", "no alignment file")}
    bad = tmp_path / "bad.json"
    bad.write_text('{"yaw_rad": 0.1, "offset_m": [1, 2], "created_unix_s": 1000}')
    cases["short"] = (bad, "not an alignment file")
    nan = tmp_path / "nan.json"
    nan.write_text('{"yaw_rad": NaN, "offset_m": [1, 2, 3], "created_unix_s": 1000}')
    cases["nan"] = (nan, "finite")
    for p, what in cases.values():
        with pytest.raises(ConfigError) as err:
            load_alignment(p, now_unix_s=1000.0 + 13 * 3600.0)
        assert what in str(err.value) and "\n" not in str(err.value) and str(p) in str(err.value)


class _Feed:
    def __init__(self) -> None:
        self.fix = PlatformFix(7, 1.5, (1.0, 0.0, 0.1), (1.0, 0.0, 0.0))

    def latest(self) -> PlatformFix:
        return self.fix

    def stats(self) -> dict[str, int]:
        return {"accepted": 7}


def test_the_aligned_feed_moves_fixes_into_the_drones_frame() -> None:
    feed = AlignedFeed(_Feed(), Alignment(math.pi / 2, (0.5, 0.0, -0.1)))
    fix = feed.latest()
    assert fix is not None and (fix.seq, fix.t_s) == (7, 1.5)
    assert np.allclose(fix.pos, (0.5, 1.0, 0.0)) and np.allclose(fix.vel, (0.0, 1.0, 0.0))
    assert feed.latest() is fix and feed.stats() == {"accepted": 7}   # once per fix
    same = AlignedFeed(_Feed(), IDENTITY).latest()
    assert same is not None and same.pos == (1.0, 0.0, 0.1)
