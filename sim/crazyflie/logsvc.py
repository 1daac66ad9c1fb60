"""The firmware's log subsystem (log.c): TOC, blocks, periodic data packets.

Control channel (1) replies are ``[cmd, block_id, errno]``; data packets (channel 2) are
``[block_id, t_ms (24-bit LE), values...]`` packed in each operation's fetch type.
"""

from __future__ import annotations

import struct
from dataclasses import dataclass, field

from sim.crazyflie.toc import LOG_FORMAT_BY_CODE, LogVariable, toc_crc, toc_item

TOC_CH, CONTROL_CH, DATA_CH = 0, 1, 2
CMD_TOC_ELEMENT, CMD_TOC_INFO, CMD_GET_ITEM_V2, CMD_GET_INFO_V2 = 0, 1, 2, 3
CREATE, APPEND, DELETE, START, STOP, RESET, CREATE_V2, APPEND_V2, START_V2 = range(9)

LOG_MAX_LEN = 26
LOG_MAX_BLOCKS = 16
LOG_MAX_OPS = 128
RADIO_ACTIVITY_TIMEOUT_MS = 1000
ENOENT, E2BIG, ENOEXEC, ENOMEM, EEXIST = 2, 7, 8, 12, 17


@dataclass
class _Block:
    ident: int
    ops: list[tuple[LogVariable, int]] = field(default_factory=list)
    period_ms: int = 0
    next_due_ms: int = 0
    running: bool = False

    @property
    def size(self) -> int:
        return sum(struct.calcsize(LOG_FORMAT_BY_CODE[code]) for _, code in self.ops)


class LogService:
    """Answers log requests and produces the due data packets each millisecond."""

    def __init__(self, variables: list[LogVariable]) -> None:
        self.variables = variables
        self.crc = toc_crc((v.group, v.name, v.type_code) for v in variables)
        self.blocks: dict[int, _Block] = {}
        self.dropped_resets = 0
        self.toc_item_requests = 0

    @property
    def total_ops(self) -> int:
        return sum(len(b.ops) for b in self.blocks.values())

    def handle(self, channel: int, data: bytes, now_ms: int) -> list[tuple[int, bytes]]:
        """Replies as (channel, payload); a malformed request gets an error reply, never
        silence, because cflib does not resend over UDP."""
        if not data:
            raise ValueError("empty log request")
        if channel == TOC_CH:
            return [(TOC_CH, self._toc(data))]
        if channel == CONTROL_CH:
            return [(CONTROL_CH, self._control(data, now_ms))]
        raise ValueError(f"log channel {channel} takes no requests")

    def _toc(self, data: bytes) -> bytes:
        cmd = data[0]
        n = len(self.variables)
        if cmd == CMD_GET_INFO_V2:
            return struct.pack("<BHIBB", cmd, n, self.crc, LOG_MAX_BLOCKS, LOG_MAX_OPS)
        if cmd == CMD_TOC_INFO:
            return struct.pack("<BBIBB", cmd, min(n, 255), self.crc, LOG_MAX_BLOCKS, LOG_MAX_OPS)
        if cmd in (CMD_GET_ITEM_V2, CMD_TOC_ELEMENT):
            self.toc_item_requests += 1
            if cmd == CMD_GET_ITEM_V2:
                if len(data) < 3:
                    raise ValueError("log TOC item request without a 16-bit id")
                (ident,) = struct.unpack_from("<H", data, 1)
            else:
                if len(data) < 2:
                    raise ValueError("log TOC item request without an id")
                ident = data[1]
            if ident >= n:
                return struct.pack("<BH", cmd, ident)
            v = self.variables[ident]
            body = toc_item(ident, v.type_code, v.group, v.name)
            return bytes([cmd]) + (body if cmd == CMD_GET_ITEM_V2 else body[:1] + body[2:])
        raise ValueError(f"unknown log TOC command {cmd}")

    def _control(self, data: bytes, now_ms: int) -> bytes:
        cmd = data[0]
        if cmd == RESET:
            self.reset()
            return bytes([RESET, 0, 0])
        if len(data) < 2:
            return bytes([cmd, 0, ENOEXEC])
        ident = data[1]
        if cmd in (CREATE_V2, APPEND_V2):
            return bytes([cmd, ident, self._create_or_append(cmd, ident, data[2:])])
        if cmd in (CREATE, APPEND):
            return bytes([cmd, ident, ENOEXEC])  # V1 block commands are gone from the firmware
        block = self.blocks.get(ident)
        if block is None:
            return bytes([cmd, ident, ENOENT])
        if cmd == DELETE:
            del self.blocks[ident]
        elif cmd in (START, START_V2):
            if cmd == START:
                period = (data[2] if len(data) > 2 else 0) * 10
            else:
                period = struct.unpack_from("<H", data, 2)[0] if len(data) >= 4 else 0
            block.period_ms, block.running, block.next_due_ms = period, True, now_ms
        elif cmd == STOP:
            block.running = False
        else:
            return bytes([cmd, ident, ENOEXEC])
        return bytes([cmd, ident, 0])

    def _create_or_append(self, cmd: int, ident: int, spec: bytes) -> int:
        # The firmware counts (len - 2) / 3 whole operations and ignores a trailing partial
        # one; cflib relies on it (it leaves a dangling type byte when a packet fills up).
        spec = spec[: len(spec) - len(spec) % 3]
        if cmd == CREATE_V2:
            if ident in self.blocks:
                return EEXIST
            if len(self.blocks) >= LOG_MAX_BLOCKS:
                return ENOMEM
            block = _Block(ident)
        else:
            existing = self.blocks.get(ident)
            if existing is None:
                return ENOENT
            block = existing
        new_ops: list[tuple[LogVariable, int]] = []
        for i in range(0, len(spec), 3):
            log_type, var_id = spec[i], struct.unpack_from("<H", spec, i + 1)[0]
            if var_id == 0xFFFF or var_id >= len(self.variables):
                return ENOENT  # raw memory addresses are not simulated
            fetch = log_type & 0x0F
            if fetch not in LOG_FORMAT_BY_CODE:
                return ENOEXEC
            new_ops.append((self.variables[var_id], fetch))
        size = block.size + sum(struct.calcsize(LOG_FORMAT_BY_CODE[c]) for _, c in new_ops)
        if size > LOG_MAX_LEN:
            return E2BIG
        if self.total_ops + len(new_ops) > LOG_MAX_OPS:
            return ENOMEM
        block.ops.extend(new_ops)
        self.blocks[ident] = block
        return 0

    def reset(self) -> None:
        self.blocks.clear()

    def tick(self, now_ms: int, last_rx_ms: int) -> list[bytes]:
        """Data packets due at ``now_ms``; all blocks are deleted after 1 s of radio silence,
        as the firmware does."""
        if self.blocks and now_ms - last_rx_ms > RADIO_ACTIVITY_TIMEOUT_MS:
            self.reset()
            self.dropped_resets += 1
            return []
        out = []
        for block in self.blocks.values():
            if not block.running or now_ms < block.next_due_ms:
                continue
            stamp = (now_ms & 0xFFFFFF).to_bytes(3, "little")
            payload = bytes([block.ident]) + stamp + b"".join(
                var.pack(code) for var, code in block.ops)
            out.append(payload)
            if block.period_ms <= 0:
                block.running = False
            else:
                block.next_due_ms += block.period_ms
                if block.next_due_ms <= now_ms:  # fell behind (stall): skip, do not burst
                    block.next_due_ms = now_ms + block.period_ms
        return out
