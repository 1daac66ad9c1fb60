"""The configuration reference: every field of :class:`flightctl.flightconfig.FlightConfig`,
walked recursively, with its TOML key, default (or effective value), unit and description.

The description of a field is the string literal that follows it in its dataclass (an
attribute docstring) or, failing that, the comment on its line or in the block of comments
right above it; the unit comes from the name's SI suffix (``_m``, ``_mps``, ``_s``, ...).
``docs/configuration.md`` is :func:`markdown` of the defaults; a test keeps it fresh.
"""

from __future__ import annotations

import ast
import dataclasses
import enum
import inspect
import io
import textwrap
import tokenize
from dataclasses import dataclass
from functools import cache
from typing import Any

UNITS = (("_mps2", "m/s^2"), ("_radps", "rad/s"), ("_mps", "m/s"), ("_rad", "rad"),
         ("_deg", "deg"), ("_kgm2", "kg m^2"), ("_kg", "kg"), ("_hz", "Hz"), ("_ms", "ms"),
         ("_m", "m"), ("_s", "s"), ("_n", "N"), ("_v", "V"))


@dataclass(frozen=True)
class FieldDoc:
    key: str            # dotted TOML key
    value: Any
    unit: str
    description: str


def unit_of(name: str) -> str:
    """The SI unit a field's name ends in ('' when it names none)."""
    for suffix, unit in UNITS:
        if name.endswith(suffix):
            return unit
    return ""


@cache
def _descriptions(cls: type) -> dict[str, str]:
    """field name -> its description in ``cls``'s source (module docstring)."""
    try:
        source = textwrap.dedent(inspect.getsource(cls))
    except (OSError, TypeError):
        return {}
    lines = source.splitlines()
    comments: dict[int, str] = {}
    for tok in tokenize.generate_tokens(io.StringIO(source).readline):
        if tok.type == tokenize.COMMENT:
            comments[tok.start[0]] = tok.string.lstrip("#").strip()
    body = ast.parse(source).body[0]
    assert isinstance(body, ast.ClassDef)
    out: dict[str, str] = {}
    stmts = body.body
    for i, node in enumerate(stmts):
        if not (isinstance(node, ast.AnnAssign) and isinstance(node.target, ast.Name)):
            continue
        name, text = node.target.id, ""
        nxt = stmts[i + 1] if i + 1 < len(stmts) else None
        if isinstance(nxt, ast.Expr) and isinstance(nxt.value, ast.Constant) \
                and isinstance(nxt.value.value, str):
            text = nxt.value.value
        elif node.lineno in comments:
            text = comments[node.lineno]
        else:
            above: list[str] = []
            j = node.lineno - 1
            while j >= 1 and lines[j - 1].strip().startswith("#"):
                above.insert(0, comments.get(j, ""))
                j -= 1
            text = " ".join(above)
        out[name] = " ".join(text.split())
    return out


def _first_sentence(text: str) -> str:
    """The description up to its first full stop (the reference's one line)."""
    for i, ch in enumerate(text):
        if ch == "." and (i + 1 == len(text) or text[i + 1] == " ") \
                and not text[:i].lower().endswith(("e.g", "i.e", "vs")):
            return text[:i + 1]
    return text


def walk(obj: Any, prefix: str = "") -> list[FieldDoc]:
    """Every leaf field of the dataclass ``obj``, depth first in declaration order."""
    rows: list[FieldDoc] = []
    docs = _descriptions(type(obj))  # type: ignore[arg-type]
    for f in dataclasses.fields(obj):
        value = getattr(obj, f.name)
        key = f"{prefix}{f.name}"
        if dataclasses.is_dataclass(value) and not isinstance(value, type):
            rows.extend(walk(value, key + "."))
        else:
            rows.append(FieldDoc(key, value, unit_of(f.name), docs.get(f.name, "")))
    return rows


def toml_value(value: Any) -> str:
    """``value`` as a flight config file writes it."""
    if isinstance(value, enum.Enum):
        return toml_value(value.value)
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, str):
        return f'"{value}"'
    if value is None:
        return "(none)"
    if isinstance(value, tuple | list):
        return "[" + ", ".join(toml_value(v) for v in value) + "]"
    return repr(value)


def show(obj: Any) -> str:
    """The effective configuration, one ``key = value  # unit`` line per field."""
    out = []
    for row in walk(obj):
        unit = f"  # {row.unit}" if row.unit else ""
        out.append(f"{row.key} = {toml_value(row.value)}{unit}")
    return "\n".join(out) + "\n"


HEADER = """# Configuration reference

Every field of the flight configuration, with the value that flies by default. A flight
config file (`flightctl fly --config FILE`, `demo --config FILE`) overrides any of them: the
key's dotted parts are TOML tables (`mission.wait_height_m = 0.08` is `wait_height_m = 0.08`
under `[mission]`). `flightctl config show [--config FILE]` prints the effective values.
Units are SI; frames world ENU and body FLU unless a description says otherwise.

This file is generated: `flightctl config doc > docs/configuration.md`.
"""


def markdown(obj: Any) -> str:
    """The reference page of :data:`HEADER` and one table row per field."""
    lines = [HEADER, "| key | default | unit | description |", "|---|---|---|---|"]
    for row in walk(obj):
        text = _first_sentence(row.description).replace("|", "\\|")
        lines.append(f"| `{row.key}` | `{toml_value(row.value)}` | {row.unit or '-'} | "
                     f"{text} |")
    return "\n".join(lines) + "\n"
