"""The deck stage: platform fixes -> the deck's preview over the horizon, and the calm-deck
check's peak acceleration while descending.

Each new fix (stamped with its measurement time on the loop clock) is fused into the platform
predictor (route, turn or jerk model, :class:`flightctl.flightconfig.PlatformModel`); the
preview is predicted from the time the next setpoint acts, each row's acceleration capped at
``max_target_acc_mps2`` (a fix glitch must not become a violent feedforward).

In real time the fusion and the predictions can run before the tick (:meth:`DeckStage.
fuse_ahead`), off the path from telemetry to setpoint; the tick then uses what was prepared,
moved to its own time when it starts up to MAX_SHIFT_S away (:mod:`flightctl.estimation.
shift`), else predicts again. A lock-step tick fuses and predicts its own.
"""

from __future__ import annotations

import math
from collections import deque
from collections.abc import Callable
from typing import Any

import numpy as np

from flightctl.estimation.imm import ImmTurnPredictor
from flightctl.estimation.platform import (
    JerkPredictor,
    horizontal_acc_norms,
    peak_horizontal_acc,
)
from flightctl.estimation.route import RoutePredictor
from flightctl.estimation.shift import MAX_SHIFT_S, shift_preview
from flightctl.estimation.turn import TurnFilterConfig, TurnPredictor
from flightctl.flightconfig import FlightConfig, PlatformModel
from flightctl.mission import Phase
from flightctl.stages.records import LoopStats, PlatformFeed
from flightctl.types import PlatformFix

DECK_ACC_PHASES = (Phase.DESCEND, Phase.TOUCHDOWN)   # the phases that check the deck is calm
DECK_ACC_STEP_S = 0.05   # the touchdown window's prediction step
SEEN_GAP_S = 0.1         # a longer gap between descent checks restarts the observed record

Preview = tuple[np.ndarray, np.ndarray, np.ndarray]


def make_predictor(cfg: FlightConfig, ts: float) -> TurnPredictor | RoutePredictor | JerkPredictor:
    """The platform predictor ``cfg.platform_model`` names."""
    if cfg.platform_model == PlatformModel.JERK:
        return JerkPredictor(ts, cfg.platform_sigma_m, cfg.platform_sigma_mps)
    # A GNSS height is about twice as noisy as its horizontal fix (the simulated beacon's
    # too): filtered as the horizontal's, a 10 Hz RTK deck height kept 1.3 cm rms of error
    # (p99 4.2) against 0.8 (3.4), and a touchdown cut that far above the deck drops the drone.
    turn_cfg = TurnFilterConfig(pos_sigma_m=max(cfg.platform_sigma_m, 1e-3),
                                vel_sigma_mps=max(cfg.platform_sigma_mps, 1e-3),
                                vertical_sigma_m=2.0 * max(cfg.platform_sigma_m, 1e-3))
    if cfg.platform_model == PlatformModel.TURN:
        return TurnPredictor(turn_cfg)
    imm = ImmTurnPredictor(turn_cfg)
    return imm if cfg.platform_model == PlatformModel.IMM else RoutePredictor(imm)


class DeckStage:
    """The stage of the module docstring. ``fix`` is the newest accepted fix."""

    def __init__(self, feed: PlatformFeed, cfg: FlightConfig, N: int, ts: float,
                 stats: LoopStats, event: Callable[[float, str, dict[str, Any]], None]) -> None:
        self.feed, self.cfg, self.N, self.ts = feed, cfg, N, ts
        self.stats, self.event = stats, event
        self.predictor = make_predictor(cfg, ts)
        self.fuse_after_tick = not isinstance(self.predictor, JerkPredictor)
        """Fuse the next tick's fix right after a tick instead of just before the next: the
        10 Hz beacon's turn UKF and route model take 1.5-3.6 ms a fix, longer than the
        warm-up window."""
        # The jerk predictor's previews start on whole steps behind its fix (preview_start).
        self.on_grid = isinstance(self.predictor, JerkPredictor)
        self.fix: PlatformFix | None = None
        self.fix_seq = -1   # the newest fix seen (accepted or not)
        self.fused_ahead = False
        self.prepared: tuple[float, np.ndarray, np.ndarray, np.ndarray] | None = None
        """(start time, pos, vel, acc): the preview :meth:`fuse_ahead` made for the next tick."""
        self._seen: deque[tuple[float, float]] = deque()
        """(time, |a_xy|) of the deck as estimated at each APPROACH descent check."""
        self._seen_since = -math.inf
        self.prepared_deck: tuple[float, np.ndarray] | None = None
        """(start time, running peak of |a_xy| at 50 ms steps) made for the next tick's
        :meth:`deck_acc`."""

    def estimate(self, now: float) -> float:
        """Fuse a new fix unless :meth:`fuse_ahead` already did for this tick; the age [s] of
        the newest accepted one."""
        if self.fused_ahead:
            self.fused_ahead = False
        else:
            # The one place that drops what fuse_ahead prepared: it was made before this
            # fusion (or by a fuse_ahead that raised) and is not this tick's.
            self.prepared = self.prepared_deck = None
            self._fuse_newest_fix(now)
        return now - self.fix.t_s if self.fix is not None else math.inf

    def fuse_ahead(self, t_next: float, ahead_s: float, phase: Phase,
                   prepare_reference: Callable[[np.ndarray], None]) -> None:
        """Fuse the newest fix now, before the tick at ``t_next`` (which then does not; a fix
        arriving in between waits for the next tick), and predict for the time that tick will
        need (``t_next + ahead_s``): the preview, on the jerk path the controller's reference
        for it (``prepare_reference``), and, descending, the calm-deck check's peaks."""
        self.prepared = self.prepared_deck = None
        self._fuse_newest_fix(t_next)
        self.fused_ahead = True
        if self.fix is None:
            return
        t_state = t_next + ahead_s
        p = self.predictor
        if self.on_grid:
            # Rows from a step earlier to a step later than expected: a tick whose time rounds
            # to the next or the last step takes its rows from the same arrays.
            start = p.preview_start(t_state - self.ts, self.ts)
            pp, pv, pa = self.preview(t_state - self.ts, self.N + 2)
            k = round((p.preview_start(t_state, self.ts) - start) / self.ts)
            prepare_reference(pa[k:k + self.N + 1])
        else:
            # Not the reference: a real-time tick's time is never the expected one to the bit,
            # and a shifted preview's acceleration is another one.
            start = p.preview_start(t_state, self.ts)
            pp, pv, pa = self.preview(t_state)
        self.prepared = (start, pp, pv, pa)
        if phase in DECK_ACC_PHASES:
            steps = max(1, round(self.cfg.touchdown_window_s / DECK_ACC_STEP_S))
            norms = horizontal_acc_norms(p, t_state, steps, DECK_ACC_STEP_S)
            self.prepared_deck = (p.preview_start(t_state, DECK_ACC_STEP_S),
                                  np.maximum.accumulate(norms))

    def tick_preview(self, t_state: float) -> Preview:
        """The preview from ``t_state``: the one :meth:`fuse_ahead` prepared (on the jerk
        grid: its rows from this start), moved here if it starts up to MAX_SHIFT_S away, else
        predicted now."""
        prepared, self.prepared = self.prepared, None
        if prepared is not None:
            start, pp, pv, pa = prepared
            dt = self.predictor.preview_start(t_state, self.ts) - start
            if self.on_grid:
                k, n = round(dt / self.ts), self.N + 1
                if abs(dt - k * self.ts) < 1e-9 and 0 <= k <= pp.shape[0] - n:
                    self.stats.preview_reused += 1
                    return pp[k:k + n], pv[k:k + n], pa[k:k + n]
            elif dt == 0.0:
                self.stats.preview_reused += 1
                return pp, pv, pa
            elif abs(dt) <= MAX_SHIFT_S:
                self.stats.preview_shifted += 1
                return shift_preview(pp, pv, pa, dt, self.ts)
            self.stats.preview_redone += 1
        return self.preview(t_state)

    def _fuse_newest_fix(self, now: float) -> None:
        drain = getattr(self.feed, "drain_events", None)
        if drain is not None:
            for _, kind, data in drain():
                self.event(now, kind, data)
        fix = self.feed.latest()
        if fix is not None and fix.seq != self.fix_seq:
            self.fix_seq = fix.seq
            if self.predictor.update(fix.t_s, np.asarray(fix.pos), np.asarray(fix.vel),
                                     fix.sigma_m):
                self.fix = fix
            else:
                self.event(now, "platform_fix_rejected", {"t_s": fix.t_s, "pos": fix.pos})

    def deck_acc(self, now: float, height_m: float, phase: Phase,
                 descent_check: bool = False) -> float | None:
        """Peak predicted horizontal deck acceleration over a window ahead: in DESCEND and
        TOUCHDOWN the touchdown window; in APPROACH, when ``descent_check`` asks (a vehicle
        whose thrust bounds what it can follow), the whole descent from ``height_m`` above the
        deck, (h - h_wait) / descend_speed_mps + (h_wait - h_touchdown) /
        final_descend_speed_mps; otherwise None (it costs a longer prediction).

        The touchdown window is touchdown_window_s, or less once the touchdown is nearer: the
        time left to sink from ``height_m`` (above the deck) to the TOUCHDOWN height at the
        final descent rate, plus the motors' idle ramp. A drone a few mm above the TOUCHDOWN
        height is down within a tick or two; climbing it back because the deck turns 0.45 s
        later kept a noiseless lock-step ellipse from ever landing (it reached the deck a tick
        after each calm window closed).

        The running peaks over the whole window may come from :meth:`fuse_ahead`: used when
        they start where this window does, or (a continuous-time predictor) up to
        MAX_SHIFT_S away, by which a peak over 50 ms steps moves by at most the deck's jerk
        times the shift (0.1 m/s^2 at the 1 m/s ellipse's ends, ~50 m/s^3, against the 2.5
        m/s^2 calm-deck limit)."""
        prepared, self.prepared_deck = self.prepared_deck, None
        mc = self.cfg.mission
        if phase is Phase.APPROACH and descent_check:
            if not math.isfinite(height_m):
                return math.inf
            window = max(0.0, height_m - mc.wait_height_m) / mc.descend_speed_mps \
                + (mc.wait_height_m - mc.touchdown_height_m) / mc.final_descend_speed_mps
            return self._observed_and_predicted_peak(
                now, max(1, math.ceil(window / DECK_ACC_STEP_S)))
        if phase not in DECK_ACC_PHASES:
            return None
        left = max(0.0, height_m - mc.touchdown_height_m) / mc.final_descend_speed_mps \
            + mc.touchdown_idle_s if math.isfinite(height_m) else math.inf
        steps = max(1, round(min(self.cfg.touchdown_window_s, left) / DECK_ACC_STEP_S))
        if prepared is not None and steps < prepared[1].size and abs(
                self.predictor.preview_start(now, DECK_ACC_STEP_S) - prepared[0]) <= MAX_SHIFT_S:
            return float(prepared[1][steps])
        return peak_horizontal_acc(self.predictor, now, steps, DECK_ACC_STEP_S)

    def _observed_and_predicted_peak(self, now: float, steps: int) -> float:
        """max |a_xy| of the deck over the last follow_memory_s (as estimated at each call:
        APPROACH ticks) and predicted over ``steps`` of DECK_ACC_STEP_S ahead; inf until the
        calls have covered follow_memory_s without a gap of more than SEEN_GAP_S. A predictor
        blind to a coming turn (the turn and jerk models extrapolate) still says a deck that
        turned hard a moment ago may do so again."""
        norms = horizontal_acc_norms(self.predictor, now, steps, DECK_ACC_STEP_S)
        seen, memory = self._seen, self.cfg.follow_memory_s
        if not seen or now - seen[-1][0] > SEEN_GAP_S:
            seen.clear()
            self._seen_since = now
        seen.append((now, float(norms[0])))
        while seen[0][0] < now - memory:
            seen.popleft()
        if now - self._seen_since < memory - 1e-9:
            return math.inf
        return max(float(norms.max()), max(a for _, a in seen))

    def preview(self, now: float, steps: int | None = None) -> Preview:
        """The deck over the horizon (or ``steps``) from now, predicted by the platform model.
        Each row is capped on its own, so any rows of a longer preview are those of a shorter
        one starting there."""
        pp, pv, pa = self.predictor.predict(now, self.N if steps is None else steps, self.ts)
        cap = self.cfg.max_target_acc_mps2
        norm2 = (pa * pa).sum(axis=1)
        if norm2.max() > cap * cap:
            pa = pa * np.minimum(1.0, cap / np.sqrt(np.maximum(norm2, 1e-18)))[:, None]
        return pp, pv, pa
