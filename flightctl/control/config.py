"""Frozen MPC configuration and its two presets."""

from __future__ import annotations

from dataclasses import dataclass, field, replace
from enum import Enum

from flightctl.control.condensed import SolverSettings


class Formulation(Enum):
    """Which QP the controller builds."""

    ERROR_STATE = "error_state"
    """Default: deviation from a flat-output reference preview plus the last command."""
    PAPER = "paper"
    """The seed paper verbatim: [dx, e_p, e_v, p, v, u] with the reference held constant."""


class Terminal(Enum):
    """Terminal penalty P_N on the last predicted state."""

    DARE = "dare"
    """Riccati solution (the paper: of the unaugmented system, padded with zeros)."""
    DARE_PLUS_Q = "dare+q"
    """The Riccati solution plus the stage weight (the paper's second variant)."""


@dataclass(frozen=True)
class MpcConfig:
    """Everything the MPC is built from; nothing in it changes after construction.

    Weights are per unit of SI state error (m, m/s, rad, rad/s) and of motor command.
    """

    formulation: Formulation = Formulation.ERROR_STATE
    """The motor-level MPC's QP: error_state (default) or the paper's verbatim."""
    horizon: int = 10
    """Prediction horizon of the motor-level MPC, in control steps."""
    move_blocks: tuple[int, ...] | None = None
    """Steps per block of held input increments (none: one per step)."""
    ts_s: float = 0.01
    """Control period (the loop's tick)."""
    terminal: Terminal = Terminal.DARE
    """Terminal penalty: the Riccati solution (dare) or it plus the stage weight."""
    q_pos: tuple[float, float, float] = (150.0, 150.0, 150.0)
    """Weight on the position error (per m), chosen with q_vel by a lock-step sweep (line
    convergence, ellipse rms, solve p99: ``flightctl tune``)."""
    q_vel: tuple[float, float, float] = (6.0, 6.0, 6.0)
    """Weight on the velocity error (per m/s)."""
    q_att: tuple[float, float, float] = (5.0, 5.0, 5.0)
    """Weight on the attitude error (per rad)."""
    q_rate: tuple[float, float, float] = (0.3, 0.3, 0.3)
    """Weight on the body-rate error (per rad/s)."""
    r_du: float = 200.0
    """Weight on the motor command increments."""
    r_u: float = 0.0
    """Weight on the motor commands themselves."""
    du_max: float = 0.05
    """Bound on each motor command's change per tick (normalised command)."""
    max_position_error_m: float = 0.4
    """Position error the plan sees at most."""
    floor_soft_weights: tuple[float, float] = (1e4, 1e2)
    """Linear and quadratic weights of the soft floor row."""
    # Soft bound on |roll| and |pitch| over the horizon, with its own slack (None: none; e.g.
    # 0.8 leaves the feedback 6 deg above the feedforward's clip ff_max_tilt_rad). Off by
    # default: it holds in the plan, but with N = 30 the ellipse diverged with it (no failed
    # solve) and through a 10 Hz beacon it did not stop the flips (the turn-rate prior did).
    max_tilt_rad: float | None = None
    tilt_soft_weights: tuple[float, float] = (1e4, 1e2)
    """Linear and quadratic weights of the soft tilt row."""
    ff_max_tilt_rad: float = 0.7
    """Clip of the feedforward's tilt."""
    # The feedforward command is taken this far ahead in the preview (None: the vehicle's
    # motor time constant): a first-order motor produces at t the thrust commanded at t - tau.
    ff_lead_s: float | None = None
    # Bound on each motor's feedforward command around the collective (the torque share).
    ff_max_differential: float | None = 0.1
    fallback_after: int = 3
    """Failed solves in a row after which the controller holds the hover."""
    solver: SolverSettings = field(default_factory=SolverSettings)
    # Paper formulation weights (Q1 on e_p, Q2 on e_v, R on du).
    paper_q1: float = 200.0
    paper_q2: float = 1.0
    """The paper formulation's weight Q2 on the velocity error."""
    paper_r: float = 0.01
    """The paper formulation's weight R on the command increments."""

    def with_(self, **changes: object) -> MpcConfig:
        return replace(self, **changes)  # type: ignore[arg-type]


def default_move_blocks(N: int) -> tuple[int, ...]:
    """Move blocks 1, 1, 2, 2, 2, 4, 4, 4, 8, 8, 8, ... cut to sum to N: fine near the present,
    coarse far out (N = 20 gives 8 blocks, so 32 variables instead of 80)."""
    pattern = [1, 1, 2, 2, 2]
    size = 4
    while sum(pattern) < N:
        pattern += [size] * 3
        size *= 2
    out: list[int] = []
    for b in pattern:
        if sum(out) >= N:
            break
        out.append(min(b, N - sum(out)))
    return tuple(out)


PRESETS: dict[str, MpcConfig] = {
    "default": MpcConfig(),
    "paper": MpcConfig(formulation=Formulation.PAPER, horizon=5),
}


def preset(name: str, **overrides: object) -> MpcConfig:
    """A preset by name ('default' or 'paper') with optional field overrides."""
    if name not in PRESETS:
        raise ValueError(f"unknown MPC preset {name!r} (known: {', '.join(PRESETS)})")
    return PRESETS[name].with_(**overrides)
