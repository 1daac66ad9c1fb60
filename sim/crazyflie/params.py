"""The firmware's parameter subsystem (param_logic.c): TOC, read, write, set by name, persistence.

Channels: 0 TOC, 1 read ``[id u16] -> [id u16, status, value]``, 2 write ``[id u16, value]``
echoed, 3 misc (set by name, extended type, persistent store/get-state/clear, default value).
Deviation from the firmware, on purpose: a write to a read-only parameter or with a wrong value
size is refused by echoing the unchanged value (the firmware stays silent, which would block
cflib's serialised param queue forever over UDP).
"""

from __future__ import annotations

import struct
from collections.abc import Iterable

from sim.crazyflie.toc import EXTENDED_PERSISTENT, PARAM_TYPES, Param, toc_crc, toc_item

TOC_CH, READ_CH, WRITE_CH, MISC_CH = 0, 1, 2, 3
SET_BY_NAME, VALUE_UPDATED, GET_EXTENDED_TYPE = 0, 1, 2
PERSISTENT_STORE, PERSISTENT_GET_STATE, PERSISTENT_CLEAR = 3, 4, 5
GET_DEFAULT, GET_EXTENDED_TYPE_V2, GET_DEFAULT_V2 = 6, 7, 8
ENOENT, EACCES, EINVAL, ENOEXEC = 2, 13, 22, 8


class ParamService:
    """Holds the parameter table; ``version`` increments on every accepted change so the
    onboard controllers can reload their gains."""

    def __init__(self, params: Iterable[Param]) -> None:
        self.params = list(params)
        self.by_name = {p.full_name: p for p in self.params}
        if len(self.by_name) != len(self.params):
            raise ValueError("duplicate parameter names in the TOC")
        self.crc = toc_crc((p.group, p.name, p.type_byte) for p in self.params) ^ 0x5A5A5A5A
        self.version = 0
        self.refused_writes = 0
        self.toc_item_requests = 0

    def value(self, full_name: str) -> float:
        return self.by_name[full_name].value

    def set(self, full_name: str, value: float) -> None:
        """Set a value from inside the firmware (boot files, tests)."""
        self.by_name[full_name].value = float(value)
        self.version += 1

    def store_at_boot(self, full_name: str, value: float) -> None:
        """Apply a stored (persistent) value as the firmware does when it boots."""
        p = self.by_name[full_name]
        if not p.persistent:
            raise ValueError(f"{full_name} is not a persistent parameter")
        p.stored = p.value = float(value)
        self.version += 1

    def handle(self, channel: int, data: bytes) -> list[tuple[int, bytes]]:
        if not data:
            raise ValueError("empty param request")
        if channel == TOC_CH:
            return [(TOC_CH, self._toc(data))]
        if channel == READ_CH:
            return [(READ_CH, self._read(data))]
        if channel == WRITE_CH:
            return [(WRITE_CH, self._write(data))]
        return [(MISC_CH, self._misc(data))]

    def _param(self, data: bytes, offset: int) -> tuple[int, Param | None]:
        if len(data) < offset + 2:
            raise ValueError("param request without a 16-bit id")
        (ident,) = struct.unpack_from("<H", data, offset)
        return ident, self.params[ident] if ident < len(self.params) else None

    def _toc(self, data: bytes) -> bytes:
        cmd, n = data[0], len(self.params)
        if cmd == 3:
            return struct.pack("<BHI", cmd, n, self.crc)
        if cmd == 1:
            return struct.pack("<BBI", cmd, min(n, 255), self.crc)
        if cmd == 2:
            self.toc_item_requests += 1
            ident, p = self._param(data, 1)
            if p is None:
                return struct.pack("<BH", cmd, ident)
            return bytes([cmd]) + toc_item(ident, p.type_byte, p.group, p.name)
        raise ValueError(f"unknown param TOC command {cmd}")

    def _read(self, data: bytes) -> bytes:
        ident, p = self._param(data, 0)
        if p is None:
            return struct.pack("<HB", ident, ENOENT)
        return struct.pack("<HB", ident, 0) + p.pack()

    def _write(self, data: bytes) -> bytes:
        ident, p = self._param(data, 0)
        if p is None:
            self.refused_writes += 1
            return struct.pack("<H", ident)
        try:
            value = p.unpack(data[2:])
        except ValueError:
            value = None
        if p.read_only or value is None:
            self.refused_writes += 1
        else:
            p.value = value
            self.version += 1
        return struct.pack("<H", ident) + p.pack()

    def _misc(self, data: bytes) -> bytes:
        cmd = data[0]
        if cmd == SET_BY_NAME:
            return self._set_by_name(data)
        if cmd in (GET_EXTENDED_TYPE, GET_EXTENDED_TYPE_V2, PERSISTENT_STORE,
                   PERSISTENT_GET_STATE, PERSISTENT_CLEAR, GET_DEFAULT, GET_DEFAULT_V2):
            ident, p = self._param(data, 1)
            head = struct.pack("<BH", cmd, ident)
            if p is None:
                return head + bytes([ENOENT])
            if cmd == GET_EXTENDED_TYPE:
                return head + bytes([EXTENDED_PERSISTENT if p.persistent else 0])
            if cmd == GET_EXTENDED_TYPE_V2:
                return head + bytes([0, EXTENDED_PERSISTENT if p.persistent else 0])
            if cmd == GET_DEFAULT:
                return head + p.pack(p.default)
            if cmd == GET_DEFAULT_V2:
                return head + bytes([0]) + p.pack(p.default)
            if not p.persistent:
                return head + bytes([ENOENT])
            if cmd == PERSISTENT_STORE:
                p.stored = p.value
                return head + bytes([0])
            if cmd == PERSISTENT_CLEAR:
                p.stored = None
                return head + bytes([0])
            if p.stored is None:
                return head + bytes([0]) + p.pack(p.default)
            return head + bytes([1]) + p.pack(p.default) + p.pack(p.stored)
        return bytes([cmd, ENOEXEC])

    def _set_by_name(self, data: bytes) -> bytes:
        parts = data[1:].split(b"\0", 2)
        if len(parts) < 3 or not parts[2]:
            return bytes([SET_BY_NAME, EINVAL])
        group, name, rest = parts
        echo = bytes([SET_BY_NAME]) + group + b"\0" + name + b"\0"
        p = self.by_name.get(f"{group.decode(errors='replace')}.{name.decode(errors='replace')}")
        if p is None:
            return echo + bytes([ENOENT])
        if p.read_only:
            self.refused_writes += 1
            return echo + bytes([EACCES])
        if rest[0] & 0x0F != PARAM_TYPES[p.type_name][0]:
            return echo + bytes([EINVAL])
        try:
            p.value = p.unpack(rest[1:])
        except ValueError:
            return echo + bytes([EINVAL])
        self.version += 1
        return echo + bytes([0])
