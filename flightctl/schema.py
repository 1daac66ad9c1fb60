"""Typed, range-checked reading of TOML tables.

A schema maps each section to its keys; each key has a type, an optional range and a unit.
Validation is strict: an unknown section or key, a missing key, a wrong type or a value out of
range is a :class:`~flightctl.errors.ConfigError` naming the file and the dotted key.
"""

from __future__ import annotations

import math
import tomllib
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from flightctl.errors import ConfigError


@dataclass(frozen=True)
class Field:
    """One key: its kind ('float', 'int', 'str', 'bool', 'floats', 'bools'), range, length, unit."""

    kind: str
    lo: float | None = None
    hi: float | None = None
    length: int | None = None
    unit: str = ""
    choices: tuple[str, ...] = ()
    required: bool = True
    default: Any = None


Schema = Mapping[str, Mapping[str, Field]]


def read_toml(path: Path) -> dict[str, Any]:
    """Parse a TOML file, turning syntax and I/O errors into ConfigError naming the file."""
    try:
        with path.open("rb") as fh:
            return tomllib.load(fh)
    except FileNotFoundError as exc:
        raise ConfigError(f"{path}: no such file") from exc
    except tomllib.TOMLDecodeError as exc:
        raise ConfigError(f"{path}: not valid TOML: {exc}") from exc
    except UnicodeDecodeError as exc:
        raise ConfigError(f"{path}: not valid TOML: not UTF-8 text (byte {exc.start})") from exc
    except RecursionError as exc:
        raise ConfigError(f"{path}: not valid TOML: arrays or tables nested too deeply") from exc
    except ValueError as exc:  # e.g. an integer longer than Python's 4300-digit limit
        raise ConfigError(f"{path}: not valid TOML: {' '.join(str(exc).split())}") from exc
    except OSError as exc:
        raise ConfigError(f"{path}: cannot read: {exc}") from exc


def _check_number(where: str, value: Any, field: Field, integral: bool) -> float | int:
    if isinstance(value, bool) or not isinstance(value, int | float):
        raise ConfigError(f"{where}: expected a number, got {type(value).__name__} {value!r}")
    if integral and not isinstance(value, int):
        raise ConfigError(f"{where}: expected an integer, got {value!r}")
    if isinstance(value, float) and not math.isfinite(value):  # ints are finite; huge ones
        raise ConfigError(f"{where}: must be finite, got {value!r}")  # overflow isfinite()
    unit = f" {field.unit}" if field.unit else ""
    if field.lo is not None and value < field.lo:
        raise ConfigError(f"{where}: {value!r}{unit} is below the minimum {field.lo}{unit}")
    if field.hi is not None and value > field.hi:
        raise ConfigError(f"{where}: {value!r}{unit} is above the maximum {field.hi}{unit}")
    if integral:
        return value
    try:
        return float(value)
    except OverflowError:
        raise ConfigError(f"{where}: an integer of {len(str(abs(value)))} digits is too large "
                          f"for a float") from None


def check_value(where: str, value: Any, field: Field) -> Any:
    """Validate one value against its field; return it normalised (floats as float, lists)."""
    if field.kind == "float":
        return _check_number(where, value, field, integral=False)
    if field.kind == "int":
        return _check_number(where, value, field, integral=True)
    if field.kind == "str":
        if not isinstance(value, str):
            raise ConfigError(f"{where}: expected a string, got {value!r}")
        if field.choices and value not in field.choices:
            raise ConfigError(f"{where}: {value!r} is not one of {', '.join(field.choices)}")
        return value
    if field.kind == "bool":
        if not isinstance(value, bool):
            raise ConfigError(f"{where}: expected true or false, got {value!r}")
        return value
    if field.kind in ("floats", "bools"):
        if not isinstance(value, list):
            raise ConfigError(f"{where}: expected a list, got {value!r}")
        if field.length is not None and len(value) != field.length:
            raise ConfigError(f"{where}: expected {field.length} entries, got {len(value)}")
        item = Field("float" if field.kind == "floats" else "bool", field.lo, field.hi,
                     unit=field.unit)
        return [check_value(f"{where}[{i}]", v, item) for i, v in enumerate(value)]
    raise ConfigError(f"{where}: schema has unknown kind {field.kind!r}")  # pragma: no cover


def validate(source: str, data: Mapping[str, Any], schema: Schema,
             partial: bool = False) -> dict[str, dict[str, Any]]:
    """Check ``data`` (parsed TOML) against ``schema``; return section -> key -> value.

    With ``partial`` every key is optional and missing ones take their defaults (for override
    files); otherwise a key without a default that is missing is an error.
    """
    out: dict[str, dict[str, Any]] = {}
    for section in data:
        if section not in schema:
            raise ConfigError(f"{source}: unknown section [{section}] "
                              f"(known: {', '.join(schema)})")
        if not isinstance(data[section], Mapping):
            raise ConfigError(f"{source}: {section} must be a table [{section}]")
    for section, fields in schema.items():
        table = data.get(section, {})
        for key in table:
            if key not in fields:
                raise ConfigError(f"{source}: unknown key {section}.{key} "
                                  f"(known: {', '.join(fields)})")
        values: dict[str, Any] = {}
        for key, field in fields.items():
            where = f"{source}: {section}.{key}"
            if key in table:
                values[key] = check_value(where, table[key], field)
            elif field.default is not None or partial or not field.required:
                values[key] = field.default
            else:
                raise ConfigError(f"{where}: missing (expected {field.kind}"
                                  f"{' in ' + field.unit if field.unit else ''})")
        out[section] = values
    return out
