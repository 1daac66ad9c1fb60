"""The persistent_param_state YAML model (cflib's format, version '1') and its validation.

A file looks like what cflib's ``ParamFileManager.write`` produces::

    type: persistent_param_state
    version: '1'
    params:
      pid_rate.roll_kp: {is_stored: true, default_value: 250.0, stored_value: 250.0}

Every entry needs the three keys cflib's own reader needs (``is_stored`` a boolean,
``default_value`` a number, ``stored_value`` a number when stored, a number or null when not),
so every file accepted here is one cflib and cfclient read too. The checks are stricter than
cflib's: unknown or duplicate keys, a ``version`` that is not the string '1', non-numbers and
non-finite numbers are errors. Each error is one line naming the file and the entry, e.g.
``firmware_params/x.yaml: params.pid_rate.roll_kp.stored_value must be a number, got the
string '250'`` (a ``ParamFileError``, which is a ``ConfigError``: the CLI exits 2 on it).

``check_against_toc`` adds the checks that need the vehicle's parameter table (the name
exists, is persistent and writable, the value fits its C type); it takes plain ``ParamSpec``
values so that both the cflib side (``flightctl.link.params``) and the SITL (``sim.paramfile``)
use it. This module does not import cflib.
"""

from __future__ import annotations

import difflib
import math
import struct
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import yaml

from flightctl.errors import ConfigError

FILE_TYPE = "persistent_param_state"
FILE_VERSION = "1"
TOP_KEYS = ("type", "version", "params")
ENTRY_KEYS = ("is_stored", "default_value", "stored_value")

Number = int | float


class ParamFileError(ConfigError):
    """A param file is unreadable or malformed, or does not fit the vehicle's TOC."""


@dataclass(frozen=True)
class ParamEntry:
    """One ``group.name`` entry: the persistent state the file asks for."""

    name: str
    is_stored: bool
    default_value: Number
    stored_value: Number | None
    """The stored value; None when ``is_stored`` is false (a number there is ignored)."""

    @property
    def expected_value(self) -> Number:
        """The value the firmware runs with after boot: stored if stored, else the default."""
        if self.is_stored and self.stored_value is not None:
            return self.stored_value
        return self.default_value


@dataclass(frozen=True)
class ParamFile:
    """A validated param file; ``entries`` keeps the file's order."""

    source: str
    entries: dict[str, ParamEntry]

    def stored(self) -> dict[str, Number]:
        """{group.name: stored value} of the entries with ``is_stored: true``."""
        return {n: e.stored_value for n, e in self.entries.items()
                if e.is_stored and e.stored_value is not None}


@dataclass(frozen=True)
class ParamSpec:
    """What the vehicle's TOC says about one parameter (cflib's C type names)."""

    ctype: str
    persistent: bool
    read_only: bool


# C type -> (struct format, integer?, lowest, highest)
CTYPES: dict[str, tuple[str, bool, float, float]] = {
    "uint8_t": ("<B", True, 0, 2**8 - 1),
    "uint16_t": ("<H", True, 0, 2**16 - 1),
    "uint32_t": ("<I", True, 0, 2**32 - 1),
    "uint64_t": ("<Q", True, 0, 2**64 - 1),
    "int8_t": ("<b", True, -(2**7), 2**7 - 1),
    "int16_t": ("<h", True, -(2**15), 2**15 - 1),
    "int32_t": ("<i", True, -(2**31), 2**31 - 1),
    "int64_t": ("<q", True, -(2**63), 2**63 - 1),
    "FP16": ("<e", False, -65504.0, 65504.0),
    "float": ("<f", False, -3.4028234663852886e38, 3.4028234663852886e38),
    "double": ("<d", False, -math.inf, math.inf),
}


_FLOAT_MAX = 1.7976931348623157e308


# ---- reading ------------------------------------------------------------------------------
MAX_YAML_DEPTH = 32  # a param file nests 4 deep; deeper is not a param file


class _UniqueKeyLoader(yaml.SafeLoader):
    """A SafeLoader that refuses a key given twice in one mapping (PyYAML keeps the last) and a
    document nested deeper than ``MAX_YAML_DEPTH`` (PyYAML would recurse until Python's limit,
    which takes seconds for a few kilobytes of ``[``)."""

    _depth = 0

    def compose_node(self, parent: Any, index: Any) -> Any:
        self._depth += 1
        try:
            if self._depth > MAX_YAML_DEPTH:
                raise yaml.composer.ComposerError(
                    None, None, f"nested too deeply (more than {MAX_YAML_DEPTH} levels)",
                    self.peek_event().start_mark)
            return super().compose_node(parent, index)
        finally:
            self._depth -= 1


def _construct_unique_mapping(loader: _UniqueKeyLoader, node: yaml.MappingNode) -> dict[Any, Any]:
    seen: set[Any] = set()
    for key_node, _ in node.value:
        key = loader.construct_object(key_node)
        try:
            duplicate = key in seen
        except TypeError:  # unhashable key: construct_mapping reports it
            continue
        if duplicate:
            raise yaml.constructor.ConstructorError(
                None, None, f"duplicate key {key!r}", key_node.start_mark)
        seen.add(key)
    return loader.construct_mapping(node)


_UniqueKeyLoader.add_constructor(yaml.resolver.BaseResolver.DEFAULT_MAPPING_TAG,
                                 _construct_unique_mapping)


def _yaml_problem(exc: yaml.YAMLError) -> str:
    """One line: what is wrong and on which line."""
    if isinstance(exc, yaml.MarkedYAMLError) and exc.problem_mark is not None:
        return f"line {exc.problem_mark.line + 1}: {exc.problem}"
    return " ".join(str(exc).split())


def _kind(value: object) -> str:
    """How a YAML value reads in an error message."""
    if value is None:
        return "null"
    if isinstance(value, bool):
        return f"the boolean {str(value).lower()}"
    if isinstance(value, int):
        return f"the integer {value}"
    if isinstance(value, float):
        return f"the number {value!r}"
    if isinstance(value, str):
        return f"the string {value!r}"
    if isinstance(value, list):
        return "a list"
    if isinstance(value, dict):
        return "a mapping"
    return type(value).__name__


def load_param_file(path: str | Path) -> ParamFile:
    """Read and validate a param file; raises ``ParamFileError`` naming the file and entry."""
    source = str(path)
    try:
        text = Path(path).read_text()
    except (OSError, UnicodeDecodeError) as exc:
        raise ParamFileError(f"{source}: cannot read param file: {exc}") from exc
    try:
        doc = yaml.load(text, Loader=_UniqueKeyLoader)  # a SafeLoader subclass: safe
    except yaml.YAMLError as exc:
        raise ParamFileError(f"{source}: not valid YAML: {_yaml_problem(exc)}") from exc
    except RecursionError as exc:
        raise ParamFileError(f"{source}: not valid YAML: nested too deeply") from exc
    except ValueError as exc:  # e.g. an integer longer than Python's 4300-digit limit
        raise ParamFileError(f"{source}: not valid YAML: {' '.join(str(exc).split())}") from exc
    return parse_param_document(doc, source)


def parse_param_document(doc: object, source: str) -> ParamFile:
    """Validate an already-loaded YAML document; ``source`` names it in errors."""
    if not isinstance(doc, dict):
        got = "an empty file" if doc is None else _kind(doc)
        raise ParamFileError(f"{source}: expected a mapping with keys type, version, params at "
                             f"the top level, got {got}")
    _check_keys(doc, TOP_KEYS, f"{source}:", "top-level key")
    if doc["type"] != FILE_TYPE:
        raise ParamFileError(f"{source}: type must be {FILE_TYPE!r}, got {_kind(doc['type'])}")
    if doc["version"] != FILE_VERSION:
        raise ParamFileError(f"{source}: version must be the string {FILE_VERSION!r} (quoted), "
                             f"got {_kind(doc['version'])}")
    params = doc["params"]
    if not isinstance(params, dict):
        raise ParamFileError(f"{source}: params must be a mapping of group.name entries, got "
                             f"{_kind(params)}")
    entries = {}
    for name, raw in params.items():
        entry = _parse_entry(name, raw, source)
        entries[entry.name] = entry
    return ParamFile(source, entries)


def _check_keys(mapping: dict[object, object], expected: tuple[str, ...], where: str,
                what: str) -> None:
    """An unknown key, then a missing one, is an error naming it and ``where``."""
    for key in mapping:
        if key not in expected:
            raise ParamFileError(f"{where} unknown {what} {key!r} (expected "
                                 f"{', '.join(expected)})")
    for key in expected:
        if key not in mapping:
            raise ParamFileError(f"{where} missing {what} {key!r}")


def _parse_entry(name: object, raw: object, source: str) -> ParamEntry:
    if not isinstance(name, str) or name.count(".") != 1 or "" in name.split("."):
        raise ParamFileError(f"{source}: params key {name!r} is not 'group.name'")
    where = f"{source}: params.{name}"
    if not isinstance(raw, dict):
        raise ParamFileError(f"{where} must be a mapping with keys {', '.join(ENTRY_KEYS)}, got "
                             f"{_kind(raw)}")
    _check_keys(raw, ENTRY_KEYS, f"{where}:", "key")
    is_stored = raw["is_stored"]
    if not isinstance(is_stored, bool):
        raise ParamFileError(f"{where}.is_stored must be true or false, got {_kind(is_stored)}")
    default = _number(raw["default_value"], f"{where}.default_value")
    stored_raw = raw["stored_value"]
    if stored_raw is None and not is_stored:
        return ParamEntry(name, is_stored, default, None)
    stored = _number(stored_raw, f"{where}.stored_value", "" if is_stored else " or null")
    return ParamEntry(name, is_stored, default, stored if is_stored else None)


def _number(value: object, where: str, alternative: str = "") -> Number:
    if not isinstance(value, int | float) or isinstance(value, bool):
        raise ParamFileError(f"{where} must be a number{alternative}, got {_kind(value)}")
    if isinstance(value, float) and not math.isfinite(value):
        raise ParamFileError(f"{where} must be a finite number, got {value!r}")
    return value


# ---- against the vehicle's TOC --------------------------------------------------------------
def check_against_toc(pf: ParamFile, toc: Mapping[str, ParamSpec]) -> None:
    """Raise ``ParamFileError`` for the first entry the vehicle cannot hold as written."""
    for name, entry in pf.entries.items():
        where = f"{pf.source}: params.{name}"
        spec = toc.get(name)
        if spec is None:
            close = difflib.get_close_matches(name, list(toc), n=1)
            hint = f" (did you mean {close[0]}?)" if close else ""
            raise ParamFileError(f"{where}: no such parameter in the vehicle's TOC{hint}")
        if spec.read_only:
            raise ParamFileError(f"{where}: read-only on the vehicle, it cannot be stored")
        if not spec.persistent:
            raise ParamFileError(f"{where}: not a persistent parameter on the vehicle (a param "
                                 "file holds persistent state only)")
        if spec.ctype not in CTYPES:
            raise ParamFileError(f"{where}: the vehicle reports an unknown type {spec.ctype!r}")
        _check_fits(entry.default_value, spec.ctype, f"{where}.default_value")
        if entry.stored_value is not None:
            _check_fits(entry.stored_value, spec.ctype, f"{where}.stored_value")


def _check_fits(value: Number, ctype: str, where: str) -> None:
    _, integer, lo, hi = CTYPES[ctype]
    if integer:
        # an int needs no is_integer() check (float() of a huge one overflows)
        if (isinstance(value, float) and not value.is_integer()) or not lo <= value <= hi:
            raise ParamFileError(f"{where} must be an integer from {int(lo)} to {int(hi)} "
                                 f"({ctype} on the vehicle), got {value!r}")
    elif not lo <= value <= hi or (isinstance(value, int) and abs(value) > _FLOAT_MAX):
        raise ParamFileError(f"{where} must be within +-{hi:g} ({ctype} on the vehicle), got "
                             f"{value!r}")


# ---- values as the firmware holds them ------------------------------------------------------
def firmware_value(ctype: str, value: Number) -> Number:
    """``value`` as a parameter of C type ``ctype`` holds it (an int, or rounded to float32 or
    float16), so that a file's 0.1 equals the vehicle's 0.10000000149011612."""
    fmt, integer, _, _ = CTYPES[ctype]
    if integer:
        return int(value)
    if fmt == "<d":
        return float(value)
    return float(struct.unpack(fmt, struct.pack(fmt, float(value)))[0])


def tidy_value(ctype: str, value: Number) -> Number:
    """The shortest decimal that a parameter of type ``ctype`` holds as ``value`` (for writing
    files people read: 0.1 instead of 0.10000000149011612)."""
    held = firmware_value(ctype, value)
    if isinstance(held, int):
        return held
    for digits in range(1, 18):
        short = float(f"{held:.{digits}g}")
        if firmware_value(ctype, short) == held:
            return short
    return held


def same_value(ctype: str, a: Number, b: Number) -> bool:
    """Whether ``a`` and ``b`` are the same value for a parameter of type ``ctype``."""
    return firmware_value(ctype, a) == firmware_value(ctype, b)
