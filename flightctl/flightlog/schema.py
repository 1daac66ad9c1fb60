"""The flight log's tick layout: one place names every column, its unit and its meaning.

Units are SI, positions in the world ENU frame (x east, y north, z up) relative to the
flight's origin, body rates in FLU, angles in radians (ZYX Euler: roll, pitch, yaw). The
column set is the same for every flight (lock-step, SITL or real); a value a run does not
have is NaN in memory and ``null`` on disk.
"""

from __future__ import annotations

from typing import Any

SCHEMA_VERSION = 2
FRAMES = "world ENU (x east, y north, z up) from the origin; body FLU; angles rad, ZYX Euler"

STATE = ("x", "y", "z", "vx", "vy", "vz", "roll", "pitch", "yaw", "p", "q", "r")
_STATE_UNITS = ("m",) * 3 + ("m/s",) * 3 + ("rad",) * 3 + ("rad/s",) * 3
XYZ = ("x", "y", "z")
MOTORS = ("1", "2", "3", "4")


def _state(prefix: str, what: str) -> list[tuple[str, str, str]]:
    return [(f"{prefix}_{n}", u, f"{what}: {n}") for n, u in zip(STATE, _STATE_UNITS, strict=True)]


def _vec(prefix: str, names: tuple[str, ...], unit: str, what: str) -> list[tuple[str, str, str]]:
    return [(f"{prefix}{n}", unit, f"{what}: {n}") for n in names]


# (name, unit, description); "" unit for dimensionless or text
FIELDS: tuple[tuple[str, str, str], ...] = (
    ("t", "s", "loop time of the tick (0 at the loop's start)"),
    ("phase", "", "mission phase after this tick"),
    *_state("est", "vehicle estimate, latency-compensated to when the setpoint acts"),
    *_state("meas", "raw vehicle telemetry (newest sample)"),
    *_vec("truth_", XYZ, "m", "ground-truth vehicle position (lock-step simulation only)"),
    *_vec("truth_v", XYZ, "m/s", "ground-truth vehicle velocity (lock-step simulation only)"),
    ("telemetry_age_s", "s", "age of the newest telemetry sample"),
    ("vbat_v", "V", "battery voltage from telemetry"),
    *_vec("fix_", XYZ, "m", "newest accepted platform fix, position"),
    *_vec("fix_v", XYZ, "m/s", "newest accepted platform fix, velocity"),
    ("fix_t", "s", "measurement time of that fix on the loop clock"),
    *_vec("platform_", XYZ, "m", "platform estimate at the state's time"),
    *_vec("platform_v", XYZ, "m/s", "platform velocity estimate"),
    ("platform_age_s", "s", "age of the newest accepted fix"),
    *_vec("target_", XYZ, "m", "reference position (mission guidance)"),
    *_vec("target_v", XYZ, "m/s", "reference velocity"),
    ("mpc_applied", "", "mpc | hold | fallback | none: what produced the command"),
    ("solver_status", "", "OSQP status of this tick's solve"),
    ("iterations", "", "OSQP iterations"),
    ("solve_ms", "ms", "QP update and solve time"),
    *_vec("u", MOTORS, "", "planned input u (motor command 0..1, or attitude model input)"),
    *_vec("du", MOTORS, "", "planned input increment du"),
    ("cmd", "", "setpoint kind sent: stop | attitude | motors | hover"),
    ("cmd_roll", "rad", "roll setpoint sent"),
    ("cmd_pitch", "rad", "pitch setpoint sent"),
    ("cmd_yaw_rate", "rad/s", "yaw-rate setpoint sent"),
    ("cmd_thrust_n", "N", "collective thrust setpoint sent"),
    *_vec("cmd_m", MOTORS, "", "motor setpoint sent (0..1)"),
    ("safety_action", "", "the safety monitor's action this tick"),
    ("compute_ms", "ms", "wall time of the tick's computation"),
    ("lateness_ms", "ms", "how late the tick started against its schedule"),
)
COLUMNS: tuple[str, ...] = tuple(f[0] for f in FIELDS)
UNITS: dict[str, str] = {f[0]: f[1] for f in FIELDS}
TEXT_COLUMNS = frozenset({"phase", "mpc_applied", "solver_status", "cmd", "safety_action"})
INT_COLUMNS = frozenset({"iterations"})


def tick_json_schema() -> dict[str, Any]:
    """JSON Schema of one tick message (what Foxglove and PlotJuggler show per field)."""
    props: dict[str, Any] = {}
    for name, unit, desc in FIELDS:
        if name in TEXT_COLUMNS:
            kind: Any = "string"
        elif name in INT_COLUMNS:
            kind = "integer"
        else:
            kind = ["number", "null"]  # null: not available or not finite
        props[name] = {"type": kind, "description": f"{desc}" + (f" [{unit}]" if unit else "")}
    return {"title": "flightctl.Tick", "type": "object", "properties": props,
            "required": list(COLUMNS)}


EVENT_JSON_SCHEMA: dict[str, Any] = {
    "title": "flightctl.Event", "type": "object",
    "properties": {"t": {"type": "number", "description": "loop time [s]"},
                   "kind": {"type": "string", "description": "event kind (safety, phase, ...)"}},
    "required": ["t", "kind"],
}
