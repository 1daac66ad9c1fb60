"""Crash-safe flight log as MCAP: one JSON message per tick and per event.

Why MCAP: Foxglove and PlotJuggler open it directly (JSON messages with a JSON Schema per
channel), it carries attachments (the vehicle and config files that flew) and metadata, and
its records are self-delimiting, so a file cut short by a crash reads up to the last complete
record. ``read_log`` / ``load_dataframe`` give numpy columns or a pandas DataFrame in one call,
``flightctl logs export --csv`` a CSV with one row per tick.

Layout:
- metadata record ``flightctl`` with key ``header``: JSON with ``schema_version``, ``units``,
  ``frames``, ``columns``, versions (flightctl, cflib, pymavlink, osqp, numpy), git describe,
  the config that flew and the caller's meta (mode, uri, scenario ...);
- attachments: the vehicle TOML, the firmware params YAML, the config as JSON (when given);
- channel ``/flightctl/tick`` (schema ``flightctl.Tick``, :mod:`flightctl.flightlog.schema`);
- channel ``/flightctl/event`` (``{"t", "kind", ...}``): phase changes, safety actions,
  rejected beacon frames, shutdown;
- at a clean close, metadata ``flightctl.summary`` and the MCAP summary section.

Crash safety: the writer finishes its chunk and flushes to the OS every ``FLUSH_EVERY`` ticks
and at every event, so ``kill -9`` loses at most the last 50 ms (the bound is 0.1 s); the OS
keeps what was flushed when the process dies.
"""

from __future__ import annotations

import dataclasses
import io
import json
import math
import struct
import subprocess
import threading
import time
from collections.abc import Iterator
from enum import Enum
from importlib import metadata
from pathlib import Path
from typing import IO, Any

import numpy as np
from mcap.exceptions import EndOfFile, McapError
from mcap.records import Attachment, Channel, Footer, Message, Metadata
from mcap.stream_reader import StreamReader
from mcap.writer import CompressionType, Writer

from flightctl.errors import ConfigError
from flightctl.flightlog.schema import (
    COLUMNS,
    EVENT_JSON_SCHEMA,
    FRAMES,
    INT_COLUMNS,
    SCHEMA_VERSION,
    TEXT_COLUMNS,
    UNITS,
    tick_json_schema,
)
from flightctl.vehicle import Vehicle, vehicle_file_text

MCAP_MAGIC = b"\x89MCAP0\r\n"
RECORD_LIMIT = 64 * 1024 * 1024  # bytes: a corrupt length field must not allocate gigabytes
FLUSH_EVERY = 5     # ticks: a crash loses at most 50 ms of rows (the bound is 0.1 s)
TICK_TOPIC = "/flightctl/tick"
EVENT_TOPIC = "/flightctl/event"
HEADER_KEY = "flightctl"
SUMMARY_KEY = "flightctl.summary"


class LogReadError(ConfigError):
    """A file that is not a readable flightctl log; the message names the file and why."""


def library_versions() -> dict[str, str]:
    """Versions of the packages that shape a flight, for the log header."""
    out = {}
    for name in ("flightctl", "cflib", "pymavlink", "osqp", "numpy", "scipy", "filterpy"):
        try:
            out[name] = metadata.version(name)
        except metadata.PackageNotFoundError:
            out[name] = "not installed"
    return out


def git_describe() -> str:
    """``git describe --always --dirty`` of the source tree, or "unknown" (an installed copy)."""
    try:
        out = subprocess.run(["git", "describe", "--always", "--dirty"], capture_output=True,
                             text=True, timeout=5, cwd=Path(__file__).parent)
        return out.stdout.strip() or "unknown"
    except (OSError, subprocess.SubprocessError):
        return "unknown"


def _clean(v: Any) -> Any:
    """A value as strict JSON: non-finite floats become null, numpy scalars plain numbers,
    dataclasses dicts, enums their values, paths strings. Floats and strings, nearly every
    value of a tick row, are tested first (a row has 78 values, 100 rows a second)."""
    if isinstance(v, float):   # numpy float64 included
        return float(v) if math.isfinite(v) else None
    if isinstance(v, str) or v is None:
        return v
    if dataclasses.is_dataclass(v) and not isinstance(v, type):
        return _clean(dataclasses.asdict(v))
    if isinstance(v, Enum):
        return _clean(v.value)
    if isinstance(v, Path):
        return str(v)
    if isinstance(v, np.floating):
        f = float(v)
        return f if math.isfinite(f) else None
    if isinstance(v, np.integer):
        return int(v)
    if isinstance(v, dict):
        return {str(k): _clean(x) for k, x in v.items()}
    if isinstance(v, list | tuple | np.ndarray):
        return [_clean(x) for x in v]
    return v


class LogWriter:
    """Writes rows (dicts over :data:`COLUMNS`) and events into one MCAP file."""

    def __init__(self, path: str | Path, meta: dict[str, Any],
                 attachments: dict[str, Path | bytes] | None = None,
                 t0_unix_s: float | None = None) -> None:
        """``t0_unix_s``: the Unix time of loop time 0 (default: now), the messages' clock."""
        self.path = Path(path)
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self._f: IO[bytes] = open(self.path, "wb")  # noqa: SIM115 - closed in close()
        self._w = Writer(self._f, compression=CompressionType.NONE)
        self._w.start(profile="", library=f"flightctl {library_versions()['flightctl']}")
        self.t0_unix_s = time.time() if t0_unix_s is None else t0_unix_s
        header = {"schema_version": SCHEMA_VERSION, "units": UNITS, "frames": FRAMES,
                  "columns": list(COLUMNS), "versions": library_versions(),
                  "git": git_describe(),
                  "t0_unix_s": self.t0_unix_s, **_clean(meta)}
        self._w.add_metadata(HEADER_KEY, {"header": json.dumps(header)})
        for name, content in (attachments or {}).items():
            data = content.read_bytes() if isinstance(content, Path) else content
            self._w.add_attachment(int(self.t0_unix_s * 1e9), int(self.t0_unix_s * 1e9), name,
                                   _media_type(name), data)
        tick_schema = self._w.register_schema("flightctl.Tick", "jsonschema",
                                              json.dumps(tick_json_schema()).encode())
        event_schema = self._w.register_schema("flightctl.Event", "jsonschema",
                                               json.dumps(EVENT_JSON_SCHEMA).encode())
        self._tick = self._w.register_channel(TICK_TOPIC, "json", tick_schema)
        self._event = self._w.register_channel(EVENT_TOPIC, "json", event_schema)
        self._w.flush()
        self.rows = 0
        self.events = 0
        self.closed = False
        # The live publisher writes its Foxglove channels from a thread of its own.
        self._lock = threading.Lock()
        self._extra_sequence: dict[int, int] = {}

    def add_channel(self, topic: str, schema_name: str, schema_encoding: str,
                    schema_data: bytes, message_encoding: str) -> int:
        """One more channel (the live view's Foxglove topics) beside the tick and event ones;
        its id for :meth:`write_message`."""
        with self._lock:
            schema = self._w.register_schema(schema_name, schema_encoding, schema_data)
            channel = self._w.register_channel(topic, message_encoding, schema)
            self._extra_sequence[channel] = 0
            return int(channel)

    def write_message(self, channel: int, t: float, data: bytes) -> None:
        """A message on a channel of :meth:`add_channel`, at loop time ``t``."""
        with self._lock:
            if self.closed:
                return
            seq = self._extra_sequence[channel]
            self._extra_sequence[channel] = seq + 1
            self._w.add_message(channel, self._stamp(t), data, self._stamp(t), seq)

    def stamp_ns(self, t: float) -> int:
        """Loop time ``t`` as the log's message time (Unix ns)."""
        return self._stamp(t)

    def _stamp(self, t: float) -> int:
        return int((self.t0_unix_s + t) * 1e9)

    def write_row(self, row: dict[str, Any]) -> None:
        """One tick; ``row`` maps every column to its value (missing ones are written null)."""
        t = float(row["t"])
        data = json.dumps({c: _clean(row.get(c)) for c in COLUMNS}).encode()
        with self._lock:
            self._w.add_message(self._tick, self._stamp(t), data, self._stamp(t), self.rows)
            self.rows += 1
            if self.rows % FLUSH_EVERY == 0:
                self._w.flush()

    def event(self, t: float, kind: str, data: dict[str, Any]) -> None:
        msg = json.dumps({"t": round(t, 4), "kind": kind, **_clean(data)}).encode()
        with self._lock:
            self._w.add_message(self._event, self._stamp(t), msg, self._stamp(t), self.events)
            self.events += 1
            self._w.flush()

    def close(self, summary: dict[str, Any] | None = None) -> None:
        with self._lock:
            if self.closed:
                return
            self.closed = True
            if summary is not None:
                self._w.add_metadata(SUMMARY_KEY, {"summary": json.dumps(_clean(summary))})
            self._w.finish()
            self._f.close()

    def __enter__(self) -> LogWriter:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


def _media_type(name: str) -> str:
    suffix = Path(name).suffix.lower()
    return {".toml": "application/toml", ".yaml": "application/yaml",
            ".yml": "application/yaml", ".json": "application/json"}.get(suffix,
                                                                        "application/octet-stream")


to_json_value = _clean


def flight_attachments(vehicle: Vehicle, config: Any,
                       params_file: str | Path | None = None) -> dict[str, Path | bytes]:
    """The files that flew, to carry inside the log: vehicle TOML, config, firmware params."""
    out: dict[str, Path | bytes] = {
        f"vehicle/{Path(vehicle.source).name}": vehicle_file_text(vehicle).encode(),
        "config/flight_config.json": json.dumps(_clean(config), indent=2).encode()}
    if params_file is not None:
        out[f"firmware_params/{Path(params_file).name}"] = Path(params_file)
    return out


class FlightRecorder(LogWriter):
    """The flight loop's recorder: :class:`flightctl.loop.TickRecord` -> one row."""

    def record(self, r: Any, truth: tuple[Any, Any] | None = None) -> None:
        """One tick; ``truth`` = (position, velocity) of the simulated vehicle, if known."""
        c = r.command
        motors = c.motors if c.motors is not None else (math.nan,) * 4
        tp, tv = truth if truth is not None else ((math.nan,) * 3, (math.nan,) * 3)
        values: list[Any] = [
            r.t, r.phase, *r.x_est, *r.meas, *tp, *tv, r.telemetry_age_s, r.vbat_v, *r.fix_pos,
            *r.fix_vel, r.fix_t, *r.platform_pos, *r.platform_vel, r.platform_age_s,
            *r.target_pos, *r.target_vel, r.applied, r.solver_status, int(r.iterations),
            r.solve_ms, *r.u, *r.du, c.kind.value, c.roll_rad, c.pitch_rad, c.yaw_rate_rads,
            c.thrust_n, *motors, r.safety_action, r.compute_ms, r.lateness_ms]
        self.write_row(dict(zip(COLUMNS, values, strict=True)))


# ---- reading ----------------------------------------------------------------------------
class FlightLog:
    """Everything in one log file: header, attachments, tick rows, events, summary."""

    def __init__(self, path: Path, header: dict[str, Any], rows: list[dict[str, Any]],
                 events: list[dict[str, Any]], attachments: dict[str, bytes],
                 summary: dict[str, Any] | None, complete: bool, truncated: bool = False,
                 damage: list[tuple[int, int]] | None = None, bad_messages: int = 0) -> None:
        self.path, self.header, self.rows, self.events = path, header, rows, events
        self.attachments, self.summary, self.complete = attachments, summary, complete
        self.truncated, self.damage = truncated, damage or []
        self.bad_messages = bad_messages

    @property
    def condition(self) -> str:
        """'complete', 'cut short' (a crash: no clean close) or 'damaged' (unreadable bytes or
        messages in the middle; what is on both sides is read), with the detail."""
        if self.damage or self.bad_messages:
            spans = ", ".join(f"{a}-{b}" for a, b in self.damage[:3])
            where = f"bytes {spans} unreadable" if self.damage else ""
            msgs = f"{self.bad_messages} messages unreadable" if self.bad_messages else ""
            detail = "; ".join(x for x in (where, msgs) if x)
            return f"damaged ({detail}; {len(self.rows)} ticks read around it)"
        if not self.complete:
            return "cut short (no clean close, e.g. a crash)"
        return "complete"

    def columns(self) -> dict[str, np.ndarray]:
        """Column arrays: floats (NaN for null), ints, or strings for the text columns."""
        names = [n for n in (self.header.get("columns") or COLUMNS) if isinstance(n, str)]
        cols: dict[str, np.ndarray] = {}
        for name in names:
            values = [r.get(name) for r in self.rows]
            if name in TEXT_COLUMNS:
                cols[name] = np.array(["" if v is None else str(v) for v in values])
            elif name in INT_COLUMNS:
                cols[name] = np.array([v if isinstance(v, int) and not isinstance(v, bool)
                                       and abs(v) < 2 ** 62
                                       else 0 for v in values], dtype=np.int64)
            else:
                cols[name] = np.array([v if _is_number(v) else math.nan for v in values],
                                      float)
        return cols


# MCAP opcodes a record may start with after damage (resynchronisation candidates).
_RESYNC_OPCODES = frozenset({0x02, 0x06, 0x07, 0x09, 0x0C, 0x0F})
_EXPECTED_ERRORS = (McapError, EOFError, ValueError, KeyError, IndexError, struct.error,
                    OverflowError, MemoryError, UnicodeDecodeError, AttributeError, TypeError)


@dataclasses.dataclass
class ScanResult:
    """How the byte stream read: ``truncated`` (it ends inside a record: cut short) and the
    byte ranges ``damage`` skipped because nothing there parsed (damaged in the middle)."""

    truncated: bool = False
    damage: list[tuple[int, int]] = dataclasses.field(default_factory=list)


def _parse(blob: bytes) -> list[Any] | None:
    """The records of one top-level record's bytes (a chunk's inner records, CRC checked), or
    None when they do not parse."""
    out: list[Any] = []
    try:
        for rec in StreamReader(io.BytesIO(blob), skip_magic=True, validate_crcs=True,
                                record_size_limit=RECORD_LIMIT).records:
            out.append(rec)
    except EndOfFile:
        return out
    except _EXPECTED_ERRORS:
        return None
    return out   # a footer ends the reader without EndOfFile


def _header(data: bytes, pos: int) -> tuple[int, int] | None:
    """(opcode, end offset) of the record framed at ``pos``, or None past the data."""
    if pos + 9 > len(data):
        return None
    return data[pos], pos + 9 + int.from_bytes(data[pos + 1:pos + 9], "little")


def _resync(data: bytes, start: int) -> tuple[int, list[Any]] | None:
    """The first offset from ``start`` where a whole record parses, with its records."""
    for q in range(start, len(data) - 8):
        if data[q] not in _RESYNC_OPCODES:
            continue
        framed = _header(data, q)
        if framed is None or framed[1] > len(data) or framed[1] - q > RECORD_LIMIT:
            continue
        recs = _parse(data[q:framed[1]])
        if recs:
            return q, recs
    return None


def _records(f: IO[bytes], path: Path, scan: ScanResult) -> Iterator[Any]:
    """Every MCAP record that parses, in order. A record torn at the end (a crash) ends the
    stream (``scan.truncated``); one that does not parse in the middle is skipped up to the
    next record that does (``scan.damage``), so what follows damage is read too."""
    data = f.read()
    if data[:8] != MCAP_MAGIC:
        raise LogReadError(f"{path}: not an MCAP flight log (starts {data[:8]!r})")
    pos = 8
    while pos < len(data):
        framed = _header(data, pos)
        if framed is None or (framed[1] > len(data) and framed[1] - pos <= RECORD_LIMIT):
            scan.truncated = True       # the last record is incomplete: cut short
            return
        recs = _parse(data[pos:framed[1]]) if framed[1] <= len(data) else None
        if recs is None:
            found = _resync(data, pos + 1)
            if found is None:
                scan.truncated = True   # nothing readable after it: a torn tail
                return
            scan.damage.append((pos, found[0]))
            pos, recs = found[0], found[1]
            framed = _header(data, pos)
            assert framed is not None
        yield from recs
        if any(isinstance(r, Footer) for r in recs):
            return
        pos = framed[1]


def _json_object(data: bytes | str) -> dict[str, Any] | None:
    """A JSON object, or None for anything else (a corrupt record)."""
    try:
        value = json.loads(data)
    except (ValueError, UnicodeDecodeError, RecursionError):
        return None
    return value if isinstance(value, dict) else None


def open_log(path: str | Path) -> FlightLog:
    """Read a log written by :class:`LogWriter`, complete or cut short by a crash.

    A file cut short (a crash's torn tail) reads up to its last whole record: ``truncated``.
    A file damaged in the middle reads on both sides of the damage: the byte ranges no record
    parsed in are ``damage``, the messages whose JSON did not decode ``bad_messages``.
    ``complete``: it was closed cleanly (its footer is there). A missing or corrupt header is a
    :class:`LogReadError` naming the file."""
    p = Path(path)
    if not p.is_file():
        raise LogReadError(f"{p}: no such log file")
    header: dict[str, Any] | None = None
    rows: list[dict[str, Any]] = []
    events: list[dict[str, Any]] = []
    attachments: dict[str, bytes] = {}
    summary = None
    complete = False
    bad = 0
    channels: dict[int, str] = {}
    scan = ScanResult()
    with open(p, "rb") as f:
        for rec in _records(f, p, scan):
            if isinstance(rec, Message):
                topic = channels.get(rec.channel_id)
                if topic not in (TICK_TOPIC, EVENT_TOPIC):
                    continue
                obj = _json_object(rec.data)
                if obj is None or (topic == TICK_TOPIC and not _is_tick(obj)):
                    bad += 1     # one damaged message; the next ones are read on
                    continue
                (rows if topic == TICK_TOPIC else events).append(obj)
            elif isinstance(rec, Channel):
                channels[rec.id] = rec.topic
            elif isinstance(rec, Metadata):
                if rec.name == HEADER_KEY:
                    header = _json_object(rec.metadata.get("header", ""))
                    if header is None:
                        raise LogReadError(f"{p}: corrupt '{HEADER_KEY}' header metadata")
                elif rec.name == SUMMARY_KEY:
                    summary = _json_object(rec.metadata.get("summary", ""))
            elif isinstance(rec, Attachment):
                attachments[str(rec.name)] = bytes(rec.data)
            elif isinstance(rec, Footer):
                complete = True
    if header is None and scan.truncated and not rows:
        raise LogReadError(f"{p}: cut short before its '{HEADER_KEY}' header "
                           f"({p.stat().st_size} bytes): no flight in it")
    if header is None:
        raise LogReadError(f"{p}: an MCAP file but not a flightctl log (no '{HEADER_KEY}' "
                           "metadata)")
    if not isinstance(header.get("columns", []), list):
        raise LogReadError(f"{p}: corrupt '{HEADER_KEY}' header: 'columns' is not a list")
    return FlightLog(p, header, rows, events, attachments, summary, complete,
                     scan.truncated, scan.damage, bad)


def _is_number(v: object) -> bool:
    return isinstance(v, int | float) and not isinstance(v, bool) and math.isfinite(v)


def _is_tick(obj: dict[str, Any]) -> bool:
    return _is_number(obj.get("t"))


def read_log(path: str | Path) -> tuple[dict[str, Any], dict[str, np.ndarray]]:
    """(header, column arrays) of a flight log; text columns stay strings."""
    log = open_log(path)
    return log.header, log.columns()


def load_dataframe(path: str | Path) -> Any:
    """The tick table as a pandas DataFrame (one row per tick, one column per field)."""
    import pandas as pd

    log = open_log(path)
    return pd.DataFrame(log.columns())


def plot_arrays(cols: dict[str, np.ndarray]) -> dict[str, np.ndarray]:
    """The arrays :func:`flightctl.plots.tracking_figures` draws, from log columns."""
    def stack(*names: str) -> np.ndarray:
        return np.column_stack([cols[n] for n in names])

    return {
        "t": cols["t"], "pos": stack("est_x", "est_y", "est_z"),
        "vel": stack("est_vx", "est_vy", "est_vz"),
        "target_pos": stack("target_x", "target_y", "target_z"),
        "target_vel": stack("target_vx", "target_vy", "target_vz"),
        "meas_pos": stack("meas_x", "meas_y", "meas_z"),
        "u": stack("u1", "u2", "u3", "u4"), "du": stack("du1", "du2", "du3", "du4"),
        "compute_ms": cols["compute_ms"], "solve_ms": cols["solve_ms"],
        "phase": cols["phase"],
    }
