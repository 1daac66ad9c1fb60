"""Decoder for the Crazyflie uSD-card deck binary log (``usddeck.c``, file versions 1 and 2).

Pure: no cflib, no I/O beyond :func:`read_usd` reading the file. Layout decoded (all integers
little-endian, no padding anywhere)::

    u8   magic            0xBC
    u16  version          1 or 2 (current firmware writes 2)
    u16  numEventTypes
    numEventTypes times:
        u16  eventId      0xFFFF = "fixedFrequency" (periodic log); else an event-trigger id
        char name[]       NUL-terminated
        u16  numVars
        numVars times:
            char var[]    NUL-terminated "name(T)": event-trigger payload variables first
                          (bare name), then log variables ("group.name"); T is one of
                          B b H h I i f e (u8 i8 u16 i16 u32 i32 float32 float16)
    records, until the trailer:
        u16  eventId
        u32 (v1, ms since boot) | u64 (v2, µs since boot)  timestamp
        the variables' values, packed in header order
    u32  CRC32 (zlib polynomial, init and final xor 0xFFFFFFFF) of every byte before it

Units: timestamps are converted to seconds since the Crazyflie booted (``t_s``); values are
returned as logged, in the firmware's units, with the dtype of their type code.

Every malformation raises :class:`UsdFormatError` naming what was wrong and the byte offset.
"""

from __future__ import annotations

import re
import struct
import zlib
from dataclasses import dataclass
from pathlib import Path

import numpy as np

MAGIC = 0xBC
FIXED_FREQUENCY_ID = 0xFFFF
TIME_KEY = "t_s"
CRC_SIZE = 4
MIN_SIZE = 1 + 2 + 2 + CRC_SIZE
TYPE_CODES: dict[str, str] = {
    "B": "<u1", "b": "<i1", "H": "<u2", "h": "<i2",
    "I": "<u4", "i": "<i4", "f": "<f4", "e": "<f2",
}
# version -> (timestamp dtype, seconds per tick)
TIMESTAMPS: dict[int, tuple[str, float]] = {1: ("<u4", 1e-3), 2: ("<u8", 1e-6)}
_U16 = struct.Struct("<H")
_VAR_RE = re.compile(r"^(?P<name>.+)\((?P<code>.)\)$", re.DOTALL)


class UsdFormatError(ValueError):
    """The file is not a well-formed uSD log; ``offset`` is the byte offset of the problem."""

    def __init__(self, reason: str, offset: int) -> None:
        super().__init__(f"{reason} (byte offset {offset})")
        self.reason = reason
        self.offset = offset


@dataclass(frozen=True)
class Variable:
    """One logged value of an event type: its name and struct type code (B b H h I i f e)."""

    name: str
    type_code: str

    @property
    def dtype(self) -> np.dtype:
        return np.dtype(TYPE_CODES[self.type_code])


@dataclass(frozen=True)
class EventType:
    """An event type declared in the header: id, name and the variables each record carries."""

    event_id: int
    name: str
    variables: tuple[Variable, ...]

    @property
    def is_fixed_frequency(self) -> bool:
        return self.event_id == FIXED_FREQUENCY_ID

    @property
    def payload_size(self) -> int:
        """Bytes of values in one record (after the id and the timestamp)."""
        return sum(v.dtype.itemsize for v in self.variables)


@dataclass(frozen=True)
class UsdLog:
    """A decoded uSD log.

    ``events[name]`` maps ``"t_s"`` (float64 seconds since boot) and each variable name to a
    numpy array with one entry per record of that event type, in file order. Every event type
    of the header has an entry, possibly with empty arrays.
    """

    version: int
    event_types: dict[int, EventType]
    events: dict[str, dict[str, np.ndarray]]
    crc: int

    def count(self, name: str) -> int:
        return len(self.events[name][TIME_KEY])


class _Reader:
    """Bounds-checked cursor over ``data[:end]``: every short read is a UsdFormatError."""

    def __init__(self, data: bytes, pos: int, end: int) -> None:
        self.data, self.pos, self.end = data, pos, end

    def need(self, n: int, what: str) -> None:
        if self.pos + n > self.end:
            left = max(self.end - self.pos, 0)
            raise UsdFormatError(f"truncated file: {what} needs {n} bytes, only {left} left "
                                 "before the CRC trailer", self.pos)

    def u16(self, what: str) -> int:
        self.need(2, what)
        (value,) = _U16.unpack_from(self.data, self.pos)
        self.pos += 2
        return int(value)

    def cstring(self, what: str) -> str:
        stop = self.data.find(b"\0", self.pos, self.end)
        if stop < 0:
            raise UsdFormatError(f"truncated file: {what} has no terminating NUL before the "
                                 "CRC trailer", self.pos)
        raw = self.data[self.pos:stop]
        try:
            text = raw.decode("ascii")
        except UnicodeDecodeError as exc:
            raise UsdFormatError(f"{what} is not ASCII: {raw!r}", self.pos) from exc
        self.pos = stop + 1
        return text


def _unique(name: str, taken: set[str]) -> str:
    """``name``, or ``name#2``, ``name#3``... if already used (``t_s`` is always taken)."""
    candidate, k = name, 1
    while candidate in taken:
        k += 1
        candidate = f"{name}#{k}"
    taken.add(candidate)
    return candidate


def _parse_variable(r: _Reader, what: str, taken: set[str]) -> Variable:
    start = r.pos
    text = r.cstring(what)
    m = _VAR_RE.match(text)
    if m is None:
        raise UsdFormatError(f"{what} {text!r} is not of the form 'name(T)'", start)
    code = m.group("code")
    if code not in TYPE_CODES:
        raise UsdFormatError(f"unknown type code {code!r} in {what} {text!r} "
                             f"(known: {' '.join(TYPE_CODES)})", start)
    return Variable(_unique(m.group("name"), taken), code)


def _parse_event_type(r: _Reader, index: int) -> EventType:
    what = f"event type #{index}"
    event_id = r.u16(f"{what} id")
    name = r.cstring(f"{what} name")
    n_vars = r.u16(f"{what} ({name!r}) variable count")
    taken = {TIME_KEY}
    variables = tuple(_parse_variable(r, f"variable #{j} of event type {name!r}", taken)
                      for j in range(n_vars))
    return EventType(event_id, name, variables)


def _check_start(data: bytes) -> None:
    """Magic byte and minimum length (magic, version, event type count, CRC: 9 bytes)."""
    if not data:
        raise UsdFormatError("empty file: no magic byte", 0)
    if data[0] != MAGIC:
        raise UsdFormatError(f"bad magic 0x{data[0]:02X}, expected 0x{MAGIC:02X}: "
                             "not a Crazyflie uSD log", 0)
    if len(data) < MIN_SIZE:
        raise UsdFormatError(f"truncated file: {len(data)} bytes, a uSD log has at least "
                             f"{MIN_SIZE} (magic, version, event type count, CRC)", len(data))


def _parse_header(r: _Reader) -> tuple[int, dict[int, EventType]]:
    """Version and event types (after the magic byte); leaves ``r`` at the first record."""
    r.pos = 1
    version = r.u16("version")
    if version not in TIMESTAMPS:
        raise UsdFormatError(f"unsupported version {version} (supported: "
                             f"{', '.join(map(str, TIMESTAMPS))})", 1)
    n_types = r.u16("event type count")
    types: dict[int, EventType] = {}
    names: set[str] = set()
    for i in range(n_types):
        start = r.pos
        et = _parse_event_type(r, i)
        if et.event_id in types or et.name in names:
            raise UsdFormatError(f"event type #{i} duplicates id 0x{et.event_id:04X} or name "
                                 f"{et.name!r}", start)
        types[et.event_id] = et
        names.add(et.name)
    return version, types


def _record_error(r: _Reader, types: dict[int, EventType], index: int) -> UsdFormatError:
    """The error for the record at ``r.pos``: no room for its id, or an unknown id."""
    if r.end - r.pos < 2:
        return UsdFormatError(f"truncated file: record #{index} event id needs 2 bytes, only "
                              f"{r.end - r.pos} left before the CRC trailer", r.pos)
    (event_id,) = _U16.unpack_from(r.data, r.pos)
    known = ", ".join(f"0x{e:04X}" for e in types) or "none"
    return UsdFormatError(f"record #{index}: unknown event id 0x{event_id:04X} "
                          f"(header declares {known})", r.pos)


def _scan_records(r: _Reader, types: dict[int, EventType],
                  ts_size: int) -> dict[int, list[int]]:
    """Offsets of each event type's records, checking ids and lengths (the hot loop)."""
    offsets: dict[int, list[int]] = {eid: [] for eid in types}
    sizes = {eid: 2 + ts_size + et.payload_size for eid, et in types.items()}
    data, pos, end, unpack = r.data, r.pos, r.end, _U16.unpack_from
    while pos < end:
        event_id = unpack(data, pos)[0] if pos + 2 <= end else -1
        size = sizes.get(event_id)
        if size is None or pos + size > end:
            r.pos = pos
            index = sum(map(len, offsets.values()))
            if size is None:
                raise _record_error(r, types, index)
            r.need(size, f"record #{index} ({types[event_id].name!r})")
        offsets[event_id].append(pos)
        pos += size
    r.pos = pos
    return offsets


def _columns(data: bytes, et: EventType, starts: list[int], version: int
             ) -> dict[str, np.ndarray]:
    ts_dtype, scale = TIMESTAMPS[version]
    fields = [("id", "<u2"), ("ts", ts_dtype)]
    fields += [(f"v{j}", v.dtype.str) for j, v in enumerate(et.variables)]
    rec = np.dtype(fields)  # packed: no alignment padding, like the firmware's ring buffer
    blob = b"".join(data[s:s + rec.itemsize] for s in starts)
    table = np.frombuffer(blob, dtype=rec)
    cols = {TIME_KEY: table["ts"].astype(np.float64) * scale}
    for j, v in enumerate(et.variables):
        cols[v.name] = table[f"v{j}"].astype(v.dtype.newbyteorder("="))
    return cols


def decode_usd(data: bytes, *, verify_crc: bool = True) -> UsdLog:
    """Decode a whole uSD log file's bytes (layout in the module docstring).

    With ``verify_crc=False`` a CRC mismatch is tolerated (e.g. a log cut by a power loss whose
    last bytes happen to end on a record boundary); structural errors are always raised.
    """
    _check_start(data)
    body_end = len(data) - CRC_SIZE
    computed = zlib.crc32(data[:body_end])
    stored = int.from_bytes(data[body_end:], "little")
    try:
        r = _Reader(data, 1, body_end)
        version, types = _parse_header(r)
        offsets = _scan_records(r, types, np.dtype(TIMESTAMPS[version][0]).itemsize)
    except UsdFormatError as exc:
        if stored == computed:
            raise
        raise UsdFormatError(f"{exc.reason}; the CRC does not match either (file cut short "
                             "or corrupt)", exc.offset) from exc
    if verify_crc and stored != computed:
        raise UsdFormatError(f"bad CRC: stored 0x{stored:08X}, computed 0x{computed:08X} over "
                             f"bytes 0..{body_end - 1} (file corrupt or cut short)", body_end)
    events = {et.name: _columns(data, et, offsets[eid], version) for eid, et in types.items()}
    return UsdLog(version, types, events, computed)


def read_usd(path: str | Path, *, verify_crc: bool = True) -> UsdLog:
    """Read and decode a uSD log file (see :func:`decode_usd`)."""
    return decode_usd(Path(path).read_bytes(), verify_crc=verify_crc)
