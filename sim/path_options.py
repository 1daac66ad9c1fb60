"""The ``--speed`` option beside ``--path`` (every CLI that flies a platform path has both):
a named scenario moves at ``--speed``; a path file at its own timestamps. No numpy here, so a
CLI can use it before it imports anything heavy."""

from __future__ import annotations

from pathlib import Path

from flightctl.errors import ConfigError

DEFAULT_SPEED_MPS = 1.0
SPEED_HELP = ("platform speed along a named scenario [m/s] (default 1); a --path file moves "
              "at its own timestamps")


def platform_speed(path_file: str | Path | None, speed_mps: float | None) -> float:
    """The value of a ``--speed`` option (None: not given): the default 1 m/s when not
    given. A path file moves at its own timestamps, so ``--speed`` beside ``--path`` is
    refused instead of being silently ignored."""
    if path_file is not None and speed_mps is not None:
        raise ConfigError(f"--speed {speed_mps:g} does not apply with --path {path_file}: the "
                          f"file's timestamps set the platform's speed (--path-scale scales "
                          f"the path, and with it the speed)")
    return DEFAULT_SPEED_MPS if speed_mps is None else speed_mps
