"""The simulated world: plant, platform paths, lock-step runner (and later the SITL).

Its physics is written independently of flightctl.model: it shares the vehicle file's numbers,
not the controller's equations (quaternion attitude, explicit motor lag, drag, RK4).
"""
