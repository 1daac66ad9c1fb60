"""The descent check of a vehicle short of climb (DeckStage.deck_acc in APPROACH): the deck's
peak acceleration over what was seen in the last FlightConfig.follow_memory_s and what is
predicted over the descent, so that a predictor blind to the coming turn cannot send it down
into one."""

from __future__ import annotations

import math

from flightctl.flightconfig import FlightConfig, PlatformModel
from flightctl.mission import Phase
from flightctl.stages.deck import SEEN_GAP_S, DeckStage
from flightctl.stages.records import LoopStats
from flightctl.types import PlatformFix
from sim.paths import make_path

TS = 0.01
HOVER = 0.4


class _PathFeed:
    """A clean fix of a named path at the clock on every call."""

    def __init__(self, scenario: str, clock: list[float]) -> None:
        self.clock, self.seq = clock, 0
        self.path = make_path(scenario, speed_mps=1.0)

    def latest(self) -> PlatformFix:
        self.seq += 1
        s = self.path.sample(self.clock[0])
        return PlatformFix(self.seq, self.clock[0], tuple(s.pos), tuple(s.vel))  # type: ignore


def _deck(scenario: str, clock: list[float],
          model: PlatformModel = PlatformModel.JERK) -> DeckStage:
    cfg = FlightConfig(platform_model=model, platform_sigma_m=0.01, platform_sigma_mps=0.01)
    return DeckStage(_PathFeed(scenario, clock), cfg, 30, TS, LoopStats(),
                     lambda t, kind, data: None)


def _fly(scenario: str, seconds: float, check_from_s: float = 0.0,
         model: PlatformModel = PlatformModel.JERK) -> list[tuple[float, float | None]]:
    clock = [0.0]
    deck = _deck(scenario, clock, model)
    out = []
    for k in range(round(seconds / TS)):
        clock[0] = k * TS
        deck.estimate(clock[0])
        if clock[0] >= check_from_s:
            out.append((clock[0], deck.deck_acc(clock[0], HOVER, Phase.APPROACH,
                                                descent_check=True)))
    return out


def test_a_turning_deck_stays_unfollowable_between_its_turns():
    memory = FlightConfig().follow_memory_s
    peaks = _fly("ellipse", memory + 6.0)
    assert all(a == math.inf for t, a in peaks if t < memory - TS)   # not watched long enough
    watched = [a for t, a in peaks if t >= memory]
    assert watched and all(a is not None for a in watched)
    # The ellipse's ends (8 m/s^2 at 1 m/s) are remembered over its flatter sides (1 m/s^2),
    # which a jerk predictor, extrapolating, sees as calm.
    assert min(watched) > 6.0, min(watched)  # type: ignore[type-var]


def test_a_straight_deck_becomes_followable_once_watched_long_enough():
    memory = FlightConfig().follow_memory_s
    peaks = _fly("line", memory + 4.0, check_from_s=3.0)   # the line's start is over by 3 s
    assert peaks[0][1] == math.inf
    late = [a for t, a in peaks if t >= 3.0 + memory]
    assert late and max(late) < 0.5, max(late)  # type: ignore[type-var]


def test_a_gap_in_the_checks_restarts_the_record():
    clock = [0.0]
    deck = _deck("line", clock)
    memory = deck.cfg.follow_memory_s
    for k in range(round((3.0 + memory + 0.5) / TS)):
        clock[0] = k * TS
        deck.estimate(clock[0])
        if clock[0] >= 3.0:
            last = deck.deck_acc(clock[0], HOVER, Phase.APPROACH, descent_check=True)
    assert last is not None and last < 0.5
    clock[0] += SEEN_GAP_S + 0.05            # an abort: no APPROACH checks for a while
    deck.estimate(clock[0])
    assert deck.deck_acc(clock[0], HOVER, Phase.APPROACH, descent_check=True) == math.inf
    # Without the check (a vehicle with climb to spare) APPROACH predicts nothing.
    assert deck.deck_acc(clock[0], HOVER, Phase.APPROACH) is None


def test_an_unknown_height_counts_as_a_deck_it_cannot_follow():
    clock = [0.0]
    deck = _deck("line", clock)
    deck.estimate(0.0)
    assert deck.deck_acc(0.0, math.nan, Phase.APPROACH, descent_check=True) == math.inf
