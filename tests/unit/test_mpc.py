import numpy as np
import pytest

from flightctl.control.condensed import SolverSettings
from flightctl.control.config import Terminal, preset
from flightctl.control.mpc import Applied, MpcController
from flightctl.control.reference import TargetPreview
from flightctl.model import hover_model
from flightctl.vehicle import load_vehicle

V = load_vehicle()
M = hover_model(V, 0.01)
UNTIMED = SolverSettings(time_limit_s=10.0)  # no practical wall-clock limit


def _preview(N, offset=(0.0, 0.0, 0.0), vel=(0.0, 0.0, 0.0), floor=-10.0):
    t = np.arange(N + 1)[:, None] * 0.01
    pos = np.asarray(offset) + np.asarray(vel) * t
    return TargetPreview(pos=pos, vel=np.tile(vel, (N + 1, 1)), acc=np.zeros((N + 1, 3)),
                         floor_z=np.full(N + 1, floor))


@pytest.mark.parametrize("name", ["default", "paper"])
@pytest.mark.parametrize("terminal", [Terminal.DARE, Terminal.DARE_PLUS_Q])
def test_presets_build_and_solve(name, terminal):
    # No wall-clock limit: a cold first solve on a loaded machine must not read as a failure.
    c = MpcController(V, M, preset(name, terminal=terminal, solver=UNTIMED))
    # The target is below the vehicle: the paper's hard e_z >= 0 is feasible.
    r = c.step(np.zeros(12), _preview(c.N, offset=(0.3, 0.0, -0.2)))
    assert r.applied is Applied.MPC and r.solver_status == "solved"
    assert r.predicted_x.shape == (c.N + 1, 12)


def test_default_unconstrained_loop_is_stable():
    c = MpcController(V, M, preset("default"))
    assert c.fallback.closed_loop_radius() < 1.0


def test_constraints_hold_on_every_predicted_step():
    c = MpcController(V, M, preset("default", solver=UNTIMED))
    x = np.zeros(12)
    x[0], x[3] = -1.0, -1.0  # far behind and moving away: the increments saturate
    r = c.step(x, _preview(c.N, floor=0.0))
    assert r.applied is Applied.MPC
    du = r.planned_du
    assert np.all(np.abs(du) <= c.cfg.du_max + 1e-4)
    assert np.max(np.abs(du)) > 0.9 * c.cfg.du_max  # the bound is active, not vacuous
    u = M.trim_u + np.cumsum(du, axis=0)
    assert np.all(u >= -1e-4) and np.all(u <= 1 + 1e-4)
    # The soft floor e_z >= 0 holds at the imposed steps when it can be met.
    assert np.min(r.predicted_x[1:, 2]) > -0.01


def test_a_failed_solve_is_never_applied_and_leads_to_the_fallback():
    # No wall-clock limit: a loaded machine must not fail the unforced solves too.
    cfg = preset("default", fallback_after=3, solver=UNTIMED)
    c = MpcController(V, M, cfg)
    x = np.zeros(12)
    x[0] = 0.2
    c.step(x, _preview(c.N))
    u_before = c.u_prev.copy()
    r = c.step(x, _preview(c.N), force_failure=True)
    assert r.applied is Applied.HOLD and np.array_equal(r.u, u_before)
    assert np.array_equal(r.du, np.zeros(4))
    c.step(x, _preview(c.N), force_failure=True)
    r = c.step(x, _preview(c.N), force_failure=True)
    assert r.applied is Applied.FALLBACK and c.failed_solves == 3
    assert np.all(np.abs(r.du) <= cfg.du_max + 1e-12) and not np.array_equal(r.u, u_before)
    r = c.step(x, _preview(c.N))
    assert r.applied is Applied.MPC and r.failures_in_row == 0


def test_an_infeasible_paper_qp_is_held_not_applied():
    c = MpcController(V, M, preset("paper", solver=UNTIMED))
    x = np.zeros(12)
    x[2], x[5] = -0.5, -3.0  # below the platform and falling: e_z >= 0 is hard there
    u_before = c.u_prev.copy()
    r = c.step(x, _preview(c.N))
    assert r.applied is Applied.HOLD and r.solver_status != "solved"
    assert np.array_equal(r.u, u_before)


def test_wrong_preview_length_is_an_error():
    c = MpcController(V, M, preset("default"))
    with pytest.raises(ValueError, match="horizon"):
        c.step(np.zeros(12), _preview(c.N - 1))


def test_feedforward_rates_invert_the_euler_kinematics():
    from flightctl.control.reference import FeedforwardBuilder
    from flightctl.model.dynamics import euler_rate_matrix

    N = 10
    t = np.arange(N + 1)[:, None] * 0.01
    acc = np.column_stack([3 * np.sin(5 * t[:, 0]), 2 * np.cos(4 * t[:, 0]), np.zeros(N + 1)])
    prev = TargetPreview(pos=np.zeros((N + 1, 3)), vel=np.zeros((N + 1, 3)), acc=acc,
                         floor_z=np.zeros(N + 1))
    xr, _ = FeedforwardBuilder(V, 0.01).build(prev)
    eta_dot = np.gradient(xr[:, 6:9], 0.01, axis=0)
    for k in range(N + 1):
        np.testing.assert_allclose(euler_rate_matrix(xr[k, 6], xr[k, 7]) @ xr[k, 9:12],
                                   eta_dot[k], atol=1e-9)


def test_preview_smoother_passes_consistent_predictions_and_spreads_jumps():
    from flightctl.control.reference import PreviewSmoother

    ts, n = 0.01, 11
    sm = PreviewSmoother(blend=0.3, max_acc_mps2=8.0)

    def pred(t0, offset=0.0):
        t = t0 + ts * np.arange(n)
        pos = np.column_stack([t + offset, np.zeros(n), np.zeros(n)])
        vel = np.column_stack([np.ones(n), np.zeros(n), np.zeros(n)])
        acc = np.column_stack([np.zeros(n), np.full(n, 20.0), np.zeros(n)])
        return pos, vel, acc

    for k in range(5):  # a consistent (constant-velocity) prediction passes unchanged
        p, v, a = sm(*pred(k * ts))
        assert np.allclose(p, pred(k * ts)[0]) and np.allclose(v[:, 0], 1.0)
        assert np.allclose(np.linalg.norm(a[:, :2], axis=1), 8.0)  # capped horizontally
    p, _, _ = sm(*pred(5 * ts, offset=0.1))  # a fix moves the deck 10 cm: spread, not a step
    assert np.allclose(p[:, 0] - pred(5 * ts)[0][:, 0], 0.03)


def test_tilt_bound_is_a_soft_row_with_its_own_slack():
    """Roll and pitch are bounded over the horizon by soft rows whose slack is not the floor's
    (a tilt violation must not let the plan sink through the floor)."""
    import dataclasses

    from flightctl.control.condensed import SolverSettings

    N = 10
    prev = TargetPreview(pos=np.tile([0.4, 0.4, 0.0], (N + 1, 1)), vel=np.zeros((N + 1, 3)),
                         acc=np.zeros((N + 1, 3)), floor_z=np.full(N + 1, -1.0))
    slow_ok = SolverSettings(time_limit_s=1.0)  # behaviour, not timing (loaded hosts stall)

    def worst_tilt(max_tilt):
        cfg = preset("default", solver=slow_ok, max_tilt_rad=max_tilt)
        mpc = MpcController(V, M, cfg)
        x, worst = np.zeros(12), 0.0
        for _ in range(40):
            r = mpc.step(x, prev)
            assert r.applied is Applied.MPC
            x = r.predicted_x[1]
            worst = max(worst, float(np.abs(r.predicted_x[:, 6:8]).max()))
        return mpc, worst

    free, worst_free = worst_tilt(None)
    bound, worst_bound = worst_tilt(0.15)
    assert preset("default").max_tilt_rad is None  # opt-in (see the config)
    assert free.qp.n_slack == 1 and bound.qp.n_slack == 2
    assert bound.form.rows.S.shape[0] == 5 and bound.form.rows.groups == (0, 1, 1, 1, 1)
    assert worst_free > 0.25            # about 17 deg unbounded
    assert worst_bound <= 0.15 + 0.04   # soft: within about 2 deg of the bound (free: 17)
    assert dataclasses.is_dataclass(bound.cfg)


def test_the_native_osqp_path_answers_as_the_public_wrapper_does():
    # Two controllers, one forced onto the wrapper's update/solve: same answers every tick
    # (including the infeasible paper QP's status), from bounds with +-inf in them.
    from flightctl.control import condensed

    for name, x0 in (("default", (-1.0, 0.0, 0.0)), ("paper", (0.0, 0.0, -0.5))):
        fast, public = (MpcController(V, M, preset(name, solver=UNTIMED)) for _ in range(2))
        assert fast.qp._native is not None
        public.qp._native = None
        x = np.zeros(12)
        x[0:3] = x0
        for k in range(12):
            x[3] = -0.5 + 0.1 * k
            pv = _preview(fast.N, offset=(0.1 * k, 0.0, -0.1), floor=-0.2)
            a, b = fast.step(x, pv), public.step(x, pv)
            assert (a.solver_status, a.iterations, a.applied) == \
                (b.solver_status, b.iterations, b.applied)
            assert np.array_equal(a.u, b.u) and np.array_equal(a.planned_du, b.planned_du)

    class Hooked(condensed.osqp.OSQP):   # a subclass hooking update keeps the public path
        def update(self, **kw):
            return super().update(**kw)

    hooked = Hooked()
    hooked.setup(P=None, q=np.zeros(1), A=None, l=None, u=None, verbose=False)
    assert condensed._native_solver(hooked) is None


def test_a_slow_osqp_setup_does_not_fail_the_first_solve():
    # OSQP charges its setup time to the first solve's time limit. An unblocked N = 100 QP
    # sets up far slower than it solves; with a limit between the two, the first tick's solve
    # must still run (the QP spends the first-run accounting when it is built).
    cfg = preset("default", horizon=100, move_blocks=(1,) * 100, solver=UNTIMED)
    probe = MpcController(V, M, cfg)
    setup_s = probe.qp._native.info.setup_time
    probe.step(np.zeros(12), _preview(100, offset=(0.1, 0.0, 0.0)))
    solve_s = probe.step(np.zeros(12), _preview(100, offset=(0.1, 0.0, 0.0))).solve_time_s
    assert setup_s > 2.5 * solve_s, (setup_s, solve_s)   # else the test proves nothing
    # Setup + solve exceeds this limit; a solve alone is well inside it (>= 1.9x).
    limit = SolverSettings(time_limit_s=0.75 * setup_s)
    c = MpcController(V, M, preset("default", horizon=100, move_blocks=(1,) * 100,
                                   solver=limit))
    r = c.step(np.zeros(12), _preview(100, offset=(0.1, 0.0, 0.0)))
    assert r.applied is Applied.MPC and r.iterations > 0, r.solver_status


@pytest.mark.parametrize("kind", ["motor", "paper", "attitude"])
def test_a_rehearsal_applies_nothing_and_warm_starts_the_same_step(kind):
    """``rehearse`` solves the QP ``step`` would solve and changes no controller state: the
    step after it gives the same command as a fresh controller's, from the rehearsal's answer."""
    from flightctl.control.attitude_mpc import AttitudeLoopModel, AttitudeMpc, AttitudeMpcConfig

    def make():
        if kind == "attitude":
            return AttitudeMpc(V, AttitudeLoopModel(), AttitudeMpcConfig(solver=UNTIMED))
        return MpcController(V, M, preset("paper" if kind == "paper" else "default",
                                          solver=UNTIMED))

    x = np.zeros(12)
    target = _preview(make().N, offset=(0.3, -0.2, 0.4 if kind != "paper" else -0.2))
    fresh, rehearsed = make(), make()
    cold = fresh.step(x, target)
    u_prev = rehearsed.u_prev.copy()
    plan = rehearsed.rehearse(x, target)
    assert plan.ok and plan.iterations == cold.iterations
    assert np.array_equal(rehearsed.u_prev, u_prev) and rehearsed.failures_in_row == 0
    assert rehearsed.failed_solves == 0
    warm = rehearsed.step(x, target)
    assert warm.applied is Applied.MPC and warm.iterations < cold.iterations
    assert np.allclose(warm.u, cold.u, atol=2e-3)


def test_the_attitude_setpoint_keeps_the_planned_horizontal_acceleration_while_sinking():
    """The plan's horizontal acceleration is g tan(theta_c) at hover thrust; sinking at a_z
    leaves g + a_z to tilt, so the pitch sent grows until (g + a_z) tan(theta) is the same."""
    import math

    from flightctl.control.attitude_mpc import AttitudeLoopModel, AttitudeMpc, AttitudeMpcConfig

    v = load_vehicle()
    mpc = AttitudeMpc(v, AttitudeLoopModel(), AttitudeMpcConfig())
    g = v.gravity_mps2
    roll, pitch, thrust = mpc.setpoint(np.array([0.1, 0.3, 0.0]))
    assert (roll, pitch) == pytest.approx((0.1, 0.3))          # level flight: unchanged
    assert thrust == pytest.approx(mpc.thrust_n(np.array([0.1, 0.3, 0.0])))
    _, pitch, thrust = mpc.setpoint(np.array([0.0, 0.3, -4.0]))
    assert (g - 4.0) * math.tan(pitch) == pytest.approx(g * math.tan(0.3))
    assert thrust * math.cos(pitch) == pytest.approx(v.mass_kg * (g - 4.0))
    _, pitch, _ = mpc.setpoint(np.array([0.0, 0.7, -6.0]))
    assert pitch == pytest.approx(mpc.u_max[0])                # never past the tilt limit
