"""The controller's model of the quadrotor: nonlinear dynamics, trim, linearisation."""

from flightctl.model.dynamics import jacobians, motor_wrench, rotation_zyx, state_derivative
from flightctl.model.linear import LinearModel, discretize_zoh, hover_model, hover_trim

__all__ = [
    "LinearModel",
    "discretize_zoh",
    "hover_model",
    "hover_trim",
    "jacobians",
    "motor_wrench",
    "rotation_zyx",
    "state_derivative",
]
