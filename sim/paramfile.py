"""Read a firmware_params file (cflib's persistent_param_state YAML, version '1') for the SITL
to apply at boot. The parsing and validation are flightctl's (``flightctl.params.file``, the
one parser of these files), checked against the SITL's own parameter table, so a bad file
gives the same one-line error naming the file and the entry as ``flightctl params``."""

from __future__ import annotations

from collections.abc import Iterable
from pathlib import Path

from flightctl.params.file import ParamSpec, check_against_toc, load_param_file
from sim.crazyflie.tables import default_params
from sim.crazyflie.toc import Param

# The SITL's type names -> cflib's C type names (ParamTocElement.types).
CTYPE = {"u8": "uint8_t", "u16": "uint16_t", "u32": "uint32_t", "u64": "uint64_t",
         "i8": "int8_t", "i16": "int16_t", "i32": "int32_t", "i64": "int64_t",
         "fp16": "FP16", "float": "float", "double": "double"}


def toc_specs(params: Iterable[Param]) -> dict[str, ParamSpec]:
    """The SITL's parameter table as flightctl's ``ParamSpec`` values."""
    return {p.full_name: ParamSpec(CTYPE[p.type_name], p.persistent, p.read_only)
            for p in params}


def read_stored_params(path: str | Path,
                       params: Iterable[Param] | None = None) -> dict[str, float]:
    """{group.name: stored value} for every entry with ``is_stored: true``; raises
    ``ConfigError`` for a malformed file or an entry the table (default: the SITL's) lacks."""
    pf = load_param_file(path)
    check_against_toc(pf, toc_specs(default_params() if params is None else params))
    return {name: float(value) for name, value in pf.stored().items()}
