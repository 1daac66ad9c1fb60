"""A flight configuration file (TOML): overrides of :class:`FlightConfig`'s defaults.

Tables mirror the dataclasses (``[mission]``, ``[safety]``, ``[mpc]``, ``[mpc.solver]``, ...);
keys are the field names, in the fields' SI units; enums are given by value
(``platform_model = "turn"``); tuples as arrays. Anything not given keeps its default. An
unknown key, a value of the wrong type or a non-finite number is a :class:`ConfigError`
naming the file and the dotted key. Example::

    platform_model = "route"
    max_duration_s = 60.0

    [mission]
    wait_height_m = 0.08

    [safety]
    battery_land_v = 3.3
"""

from __future__ import annotations

import dataclasses
import enum
import math
import tomllib
import types
import typing
from pathlib import Path
from typing import Any

from flightctl.errors import ConfigError
from flightctl.flightconfig import FlightConfig


def load_flight_config(path: str | Path) -> FlightConfig:
    """The defaults with the file's overrides applied and checked (module docstring)."""
    path = Path(path)
    try:
        data = tomllib.loads(path.read_text(encoding="utf-8"))
    except FileNotFoundError:
        raise ConfigError(f"{path}: no such flight config file") from None
    except (tomllib.TOMLDecodeError, UnicodeDecodeError) as exc:
        raise ConfigError(f"{path}: not valid TOML: {exc}") from None
    return _apply(FlightConfig(), data, str(path), "")


def _apply(obj: Any, table: dict[str, Any], source: str, prefix: str) -> Any:
    """``obj`` (a frozen dataclass) with ``table``'s keys replaced, recursively."""
    fields = {f.name: f for f in dataclasses.fields(obj)}
    hints = typing.get_type_hints(type(obj))
    changes: dict[str, Any] = {}
    for key, value in table.items():
        where = f"{prefix}{key}"
        if key not in fields:
            known = ", ".join(sorted(fields))
            raise ConfigError(f"{source}: unknown key {where!r} (known here: {known})")
        current = getattr(obj, key)
        if dataclasses.is_dataclass(current):
            if not isinstance(value, dict):
                raise ConfigError(f"{source}: {where!r} must be a table, got {value!r}")
            changes[key] = _apply(current, value, source, f"{where}.")
        else:
            changes[key] = _convert(value, hints[key], source, where)
    try:
        return dataclasses.replace(obj, **changes)
    except (ValueError, TypeError) as exc:  # a dataclass's own checks (__post_init__)
        raise ConfigError(f"{source}: {prefix.rstrip('.') or 'top level'}: {exc}") from None


def _convert(value: Any, hint: Any, source: str, where: str) -> Any:
    """``value`` as the field type ``hint`` (float, int, bool, str, Enum, tuple, optional)."""
    args = typing.get_args(hint)
    if typing.get_origin(hint) in (typing.Union, types.UnionType):
        options = [a for a in args if a is not type(None)]
        if len(options) == 1:
            return _convert(value, options[0], source, where)
    origin = typing.get_origin(hint)
    if origin is tuple:
        if not isinstance(value, list):
            raise ConfigError(f"{source}: {where!r} must be an array, got {value!r}")
        if len(args) == 2 and args[1] is Ellipsis:
            return tuple(_convert(v, args[0], source, f"{where}[{i}]")
                         for i, v in enumerate(value))
        if len(value) != len(args):
            raise ConfigError(f"{source}: {where!r} needs {len(args)} values, got {len(value)}")
        return tuple(_convert(v, a, source, f"{where}[{i}]")
                     for i, (v, a) in enumerate(zip(value, args, strict=True)))
    if isinstance(hint, type) and issubclass(hint, enum.Enum):
        allowed = [m.value for m in hint]
        if value not in allowed:
            raise ConfigError(f"{source}: {where!r} must be one of {allowed}, got {value!r}")
        return hint(value)
    if hint is bool:
        if not isinstance(value, bool):
            raise ConfigError(f"{source}: {where!r} must be true or false, got {value!r}")
        return value
    if hint is int:
        if isinstance(value, bool) or not isinstance(value, int):
            raise ConfigError(f"{source}: {where!r} must be an integer, got {value!r}")
        return value
    if hint is float:
        if isinstance(value, bool) or not isinstance(value, int | float):
            raise ConfigError(f"{source}: {where!r} must be a number, got {value!r}")
        if not math.isfinite(value):
            raise ConfigError(f"{source}: {where!r} must be finite, got {value!r}")
        return float(value)
    if hint is str:
        if not isinstance(value, str):
            raise ConfigError(f"{source}: {where!r} must be a string, got {value!r}")
        return value
    raise ConfigError(f"{source}: {where!r} cannot be set from a file (type {hint})")
