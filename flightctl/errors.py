"""Exceptions of flightctl. Each subclasses the builtin that fits, so callers may catch either."""


class ConfigError(ValueError):
    """A configuration, vehicle or path file is malformed; the message names the file and key."""


class SolverError(RuntimeError):
    """A QP could not be set up (not raised for an ordinary failed solve: that is a status)."""


class PreflightError(RuntimeError):
    """The vehicle failed a preflight check (e.g. its firmware params differ from the file)."""
