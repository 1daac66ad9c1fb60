"""The deck's preview and the attitude reference made ahead of a real-time tick
(FlightLoop.fuse_ahead) and used by it: moved to the tick's own time, or predicted again."""

from __future__ import annotations

import numpy as np
import pytest

from flightctl.control.attitude_mpc import AttitudeLoopModel, AttitudeMpc, AttitudeMpcConfig
from flightctl.control.reference import TargetPreview
from flightctl.estimation.platform import JerkPredictor
from flightctl.estimation.route import RoutePredictor
from flightctl.estimation.shift import MAX_SHIFT_S, shift_preview
from flightctl.estimation.turn import TurnFilterConfig, TurnPredictor
from flightctl.flightconfig import FlightConfig, PlatformModel
from flightctl.loop import FlightLoop
from flightctl.types import Command, PlatformFix, VehicleObservation
from flightctl.vehicle import load_vehicle
from sim.paths import make_path

VEHICLE = load_vehicle()
TS, N = 0.01, 30


def test_a_constant_jerk_deck_shifts_exactly():
    t = TS * np.arange(N + 1)[:, None]
    p0, v0 = np.array([1.0, -2.0, 0.1]), np.array([0.5, 1.0, 0.0])
    a0, j = np.array([0.3, -0.8, 0.0]), np.array([2.0, 5.0, -1.0])

    def at(t0: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        tt = t0 + t
        return (p0 + tt * (v0 + tt * (a0 / 2 + tt * j / 6)), v0 + tt * (a0 + tt * j / 2),
                a0 + tt * j)

    for dt in (-MAX_SHIFT_S, 0.0007, MAX_SHIFT_S):
        moved = shift_preview(*at(0.2), dt, TS)
        for got, want in zip(moved, at(0.2 + dt), strict=True):
            np.testing.assert_allclose(got, want, rtol=0, atol=1e-13)


def _fed(predictor: TurnPredictor | RoutePredictor | JerkPredictor, hz: float,
         seconds: float) -> float:
    """Feed clean ellipse fixes at ``hz`` for ``seconds``; the last fix time."""
    path = make_path("ellipse", speed_mps=1.0)
    t = 0.0
    for k in range(round(seconds * hz)):
        t = k / hz
        s = path.sample(t)
        assert predictor.update(t, s.pos, s.vel)
    return t


@pytest.mark.parametrize("kind", ["turn", "route"])
def test_a_shifted_turn_or_route_preview_matches_predicting_it_again(kind):
    """On the ellipse at 1 m/s (|a| up to 8 m/s^2 at its tight ends, the jerk there ~50
    m/s^3) a preview moved by up to MAX_SHIFT_S agrees with the one predicted at the later
    time to the shift's own bound (flightctl.estimation.shift) plus the turn model's
    substep error."""
    turn = TurnPredictor(TurnFilterConfig(pos_sigma_m=0.02, vel_sigma_mps=0.02))
    predictor: TurnPredictor | RoutePredictor = turn if kind == "turn" else RoutePredictor(turn)
    t_fix = _fed(predictor, 10.0, 30.0)
    if kind == "route":
        assert predictor.model is not None        # the route is learnt: its model predicts
    t0 = t_fix + 0.06
    made = predictor.predict(t0, N, TS)
    for dt in (-MAX_SHIFT_S, 0.0004, MAX_SHIFT_S):
        assert predictor.preview_start(t0 + dt, TS) - predictor.preview_start(t0, TS) \
            == pytest.approx(dt, abs=1e-12)
        moved = shift_preview(*made, dt, TS)
        again = predictor.predict(t0 + dt, N, TS)
        assert np.abs(moved[0] - again[0]).max() < 2e-6      # m
        assert np.abs(moved[1] - again[1]).max() < 2e-5      # m/s
        assert np.abs(moved[2] - again[2]).max() < 0.01      # m/s^2 (measured: 0.007)


def test_the_jerk_preview_starts_on_its_fix_grid_so_a_near_time_reuses_it_as_made():
    jp = JerkPredictor(TS, 0.005, 0.005)
    t_fix = _fed(jp, 100.0, 5.0)
    start = jp.preview_start(t_fix + 0.031, TS)
    assert start == pytest.approx(t_fix + 0.03, abs=1e-12)
    assert jp.preview_start(t_fix + 0.0335, TS) == start      # the same whole step
    for a, b in zip(jp.predict(t_fix + 0.031, N, TS), jp.predict(t_fix + 0.0335, N, TS),
                    strict=True):
        assert np.array_equal(a, b)
    assert jp.preview_start(t_fix + 0.036, TS) == pytest.approx(t_fix + 0.04, abs=1e-12)


class _HoveringVehicle:
    """A sample per observe, stamped at the clock, hovering still at 0.5 m."""

    def __init__(self, clock: list[float]) -> None:
        self.clock, self.seq = clock, 0

    def observe(self) -> VehicleObservation:
        self.seq += 1
        state = np.zeros(12)
        state[2] = 0.5
        return VehicleObservation(self.seq, self.clock[0], state, True, vbat_v=4.0,
                                  flying=True)

    def send(self, cmd: Command) -> None:
        pass

    @property
    def link_ok(self) -> bool:
        return True


class _EllipseFeed:
    """A fresh clean ellipse fix stamped at the clock on every call."""

    def __init__(self, clock: list[float]) -> None:
        self.clock, self.seq = clock, 0
        self.path = make_path("ellipse", speed_mps=1.0)

    def latest(self) -> PlatformFix:
        self.seq += 1
        s = self.path.sample(self.clock[0])
        return PlatformFix(self.seq, self.clock[0], tuple(s.pos), tuple(s.vel))  # type: ignore


@pytest.mark.parametrize("model", [PlatformModel.JERK, PlatformModel.TURN])
def test_a_tick_uses_the_prepared_preview_moved_to_its_time_or_predicts_it_again(model):
    """fuse_ahead(t) prepares the preview for t plus the last latency lead; the tick at its
    own clock reading uses it as made (the jerk predictor's: its rows from a step before to a
    step after the expected start, so a tick 12 ms late still finds its rows), shifted (turn
    model: start up to MAX_SHIFT_S away), or predicts it again (further): each time its deck
    row is the deck predicted at the tick's time, and a tick that fused its own fix never
    reads a stale prepared one."""
    clock = [0.0]
    loop = FlightLoop(VEHICLE, _HoveringVehicle(clock), _EllipseFeed(clock),
                      FlightConfig(platform_model=model, platform_sigma_m=0.01,
                                   platform_sigma_mps=0.01))
    for k in range(60):                      # lock-step ticks: the filter learns the deck
        clock[0] = k * TS
        loop.tick(clock[0])
    late = {PlatformModel.JERK: (0.0, 0.012, 0.03), PlatformModel.TURN: (0.0, 0.0015, 0.005)}
    for k, lateness in enumerate(late[model]):
        t_next = (60 + k) * TS
        clock[0] = t_next - 0.0015                 # the warm-up window
        loop.fuse_ahead(t_next)
        clock[0] = t_next + lateness
        rec = loop.tick(clock[0], lateness_s=lateness)
        want, _, _ = loop.deck.preview(clock[0] + loop.vehicle_stage.ahead)
        if model == PlatformModel.JERK:
            assert np.array_equal(rec.platform_pos, want[0])   # the very same rows
        else:
            np.testing.assert_allclose(rec.platform_pos, want[0], rtol=0, atol=1e-6)
    st = loop.stats
    counts = (st.preview_reused, st.preview_shifted, st.preview_redone)
    assert counts == ((2, 0, 1) if model == PlatformModel.JERK else (1, 1, 1))
    clock[0] = 0.64
    loop.fuse_ahead(0.64)
    loop.deck.fused_ahead = False          # as if that fusion had failed: the tick fuses its own
    clock[0] = 0.65
    loop.tick(0.65)
    assert loop.deck.prepared is None
    assert (st.preview_reused, st.preview_shifted, st.preview_redone) == counts


def test_the_attitude_reference_is_reused_only_for_the_very_same_acceleration(monkeypatch):
    """prepare_reference (fuse_ahead's) and each tick keep the attitude part of the reference
    for the last two accelerations: a tick whose preview has one of them reuses it (a fixed
    target, TAKEOFF's zeros, every tick, though fuse_ahead prepares the deck's in between);
    any other acceleration is computed; the results equal a fresh MPC's bit for bit."""
    mpc = AttitudeMpc(VEHICLE, AttitudeLoopModel(), AttitudeMpcConfig())
    fresh = AttitudeMpc(VEHICLE, AttitudeLoopModel(), AttitudeMpcConfig())
    computed: list[int] = []
    real = mpc._attitude_reference
    monkeypatch.setattr(mpc, "_attitude_reference",
                        lambda acc: computed.append(1) or real(acc))
    n = mpc.N + 1
    rng = np.random.default_rng(3)
    pos, vel = rng.normal(size=(n, 3)), rng.normal(size=(n, 3))

    def target(acc: np.ndarray) -> TargetPreview:
        return TargetPreview(pos=pos, vel=vel, acc=acc.copy(), floor_z=np.zeros(n))

    deck = rng.normal(scale=2.0, size=(n, 3))
    mpc.prepare_reference(deck)
    xr, w_ff = mpc.reference(target(deck))
    assert len(computed) == 1 and not w_ff.flags.writeable
    assert all(np.array_equal(a, b) for a, b in zip((xr, w_ff), fresh.reference(target(deck)),
                                                   strict=True))
    zeros = np.zeros((n, 3))
    for k in range(4):                      # TAKEOFF: the deck prepared, the zeros flown
        mpc.prepare_reference(deck + k + 1)
        xr, w_ff = mpc.reference(target(zeros))
        assert all(np.array_equal(a, b) for a, b in
                   zip((xr, w_ff), fresh.reference(target(zeros)), strict=True))
    assert len(computed) == 1 + 4 + 1       # each new deck acceleration, the zeros once
    other = deck * 0.5
    xr, w_ff = mpc.reference(target(other))
    assert len(computed) == 7
    assert all(np.array_equal(a, b) for a, b in zip((xr, w_ff), fresh.reference(target(other)),
                                                   strict=True))
