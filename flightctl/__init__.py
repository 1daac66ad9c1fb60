"""flightctl: offboard Delta-u MPC flight stack for landing a Crazyflie on a moving platform."""

__version__ = "0.1.0"
