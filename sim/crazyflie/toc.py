"""Typed tables of contents for the simulated firmware's log variables and parameters.

Type codes are the firmware's: log (log.h) 1 u8, 2 u16, 3 u32, 4 i8, 5 i16, 6 i32, 7 float,
8 fp16; param (param.h) bits 0-1 size, bit 2 float, bit 3 unsigned, flags 0x10 extended,
0x40 read-only. The TOC CRC is chained as the firmware computes it: for every entry, group
markers included, crc = crc32(prev_crc (4 bytes LE) + type byte + name).
"""

from __future__ import annotations

import struct
import zlib
from collections.abc import Callable, Iterable
from dataclasses import dataclass

LOG_TYPES: dict[str, tuple[int, str]] = {
    "u8": (1, "<B"), "u16": (2, "<H"), "u32": (3, "<I"), "i8": (4, "<b"),
    "i16": (5, "<h"), "i32": (6, "<i"), "float": (7, "<f"), "fp16": (8, "<e"),
}
LOG_FORMAT_BY_CODE = {code: fmt for code, fmt in LOG_TYPES.values()}

PARAM_TYPES: dict[str, tuple[int, str]] = {
    "u8": (0x08, "<B"), "u16": (0x09, "<H"), "u32": (0x0A, "<I"), "u64": (0x0B, "<Q"),
    "i8": (0x00, "<b"), "i16": (0x01, "<h"), "i32": (0x02, "<i"), "i64": (0x03, "<q"),
    "fp16": (0x05, "<e"), "float": (0x06, "<f"), "double": (0x07, "<d"),
}
PARAM_EXTENDED = 0x10
PARAM_READ_ONLY = 0x40
EXTENDED_PERSISTENT = 1
_GROUP_MARKER = 0x80


@dataclass(frozen=True)
class LogVariable:
    """A log TOC entry; ``read`` returns its current value in SI-at-the-firmware's-units."""

    group: str
    name: str
    type_name: str
    read: Callable[[], float]

    @property
    def type_code(self) -> int:
        return LOG_TYPES[self.type_name][0]

    def pack(self, fetch_code: int | None = None) -> bytes:
        """The value in the fetch type (the TOC type when none is given), little-endian,
        saturated to the type's range so a wild value cannot raise inside the firmware."""
        code = self.type_code if fetch_code is None else fetch_code
        return pack_value(LOG_FORMAT_BY_CODE[code], self.read())


@dataclass
class Param:
    """A parameter with its value, default and optional persistent stored value."""

    group: str
    name: str
    type_name: str
    default: float
    read_only: bool = False
    persistent: bool = False
    value: float = 0.0
    stored: float | None = None

    def __post_init__(self) -> None:
        self.value = self.default

    @property
    def full_name(self) -> str:
        return f"{self.group}.{self.name}"

    @property
    def fmt(self) -> str:
        return PARAM_TYPES[self.type_name][1]

    @property
    def type_byte(self) -> int:
        code = PARAM_TYPES[self.type_name][0]
        if self.persistent:
            code |= PARAM_EXTENDED
        if self.read_only:
            code |= PARAM_READ_ONLY
        return code

    def pack(self, value: float | None = None) -> bytes:
        return pack_value(self.fmt, self.value if value is None else value)

    def unpack(self, raw: bytes) -> float:
        """Decode a written value; raise ValueError when the length does not match the type."""
        size = struct.calcsize(self.fmt)
        if len(raw) != size:
            raise ValueError(f"{self.full_name}: {len(raw)} value bytes, type needs {size}")
        (value,) = struct.unpack(self.fmt, raw)
        return float(value)


def pack_value(fmt: str, value: float) -> bytes:
    """Pack ``value`` in ``fmt`` with integer saturation and NaN passed through for floats."""
    kind = fmt[-1]
    if kind in "fed":
        return struct.pack(fmt, float(value))
    size = struct.calcsize(fmt)
    signed = kind.islower()
    bits = 8 * size
    lo, hi = (-(1 << (bits - 1)), (1 << (bits - 1)) - 1) if signed else (0, (1 << bits) - 1)
    v = float(value)
    iv = 0 if v != v else round(max(lo, min(hi, v)))  # inf saturates, never raises
    return struct.pack(fmt, iv)


def toc_crc(entries: Iterable[tuple[str, str, int]]) -> int:
    """Chained CRC32 over the TOC: each group marker then each (type, name) entry."""
    crc = 0
    current_group = None
    for group, name, type_code in entries:
        if group != current_group:
            crc = zlib.crc32(struct.pack("<I", crc) + bytes([_GROUP_MARKER]) + group.encode(), 0)
            current_group = group
        crc = zlib.crc32(struct.pack("<I", crc) + bytes([type_code & 0xFF]) + name.encode(), 0)
    return crc & 0xFFFFFFFF


def toc_item(ident: int, type_code: int, group: str, name: str) -> bytes:
    """A TOC item reply body after the command byte: id u16, type, group NUL, name NUL."""
    body = struct.pack("<HB", ident, type_code) + group.encode() + b"\0" + name.encode() + b"\0"
    if len(body) > 29:
        raise ValueError(f"TOC entry {group}.{name} does not fit one CRTP packet")
    return body
