"""CRTP framing as the Crazyflie firmware and cflib's UDP driver use it.

One UDP datagram carries one CRTP packet: ``[header][payload 0..30 bytes]`` with
``header = port << 4 | (reserved bits 2-3) | channel``. cflib sets the reserved bits when it
sends; the firmware replies without them and cflib accepts either form.
"""

from __future__ import annotations

import enum
from dataclasses import dataclass

MAX_PAYLOAD = 30


class Port(enum.IntEnum):
    """CRTP ports (crtp.h)."""

    CONSOLE = 0
    PARAM = 2
    COMMANDER = 3
    MEM = 4
    LOG = 5
    LOCALIZATION = 6
    COMMANDER_GENERIC = 7
    SETPOINT_HL = 8
    SUPERVISOR = 9
    PLATFORM = 13
    LINK = 15


class MalformedPacketError(ValueError):
    """A datagram that is not a valid CRTP packet; ``reason`` is a stable code for counting."""

    def __init__(self, reason: str, detail: str) -> None:
        super().__init__(f"{reason}: {detail}")
        self.reason = reason


@dataclass(frozen=True)
class Packet:
    port: int
    channel: int
    data: bytes

    @property
    def is_null(self) -> bool:
        """The link-layer null packet (port 15, channel 3) used to poll and to scan."""
        return self.port == Port.LINK and self.channel == 3


def parse(datagram: bytes) -> Packet:
    """Split a datagram into (port, channel, payload); raise MalformedPacketError if not."""
    if not datagram:
        raise MalformedPacketError("empty", "zero-length datagram")
    if len(datagram) > MAX_PAYLOAD + 1:
        raise MalformedPacketError("oversize", f"{len(datagram)} bytes > {MAX_PAYLOAD + 1}")
    header = datagram[0]
    return Packet((header & 0xF0) >> 4, header & 0x03, bytes(datagram[1:]))


def encode(port: int, channel: int, data: bytes) -> bytes:
    """Frame a reply the way the firmware does: ``CRTP_HEADER(port, ch) = port << 4 | ch``."""
    if len(data) > MAX_PAYLOAD:
        raise ValueError(f"CRTP payload of {len(data)} bytes exceeds {MAX_PAYLOAD}")
    return bytes([((port & 0x0F) << 4) | (channel & 0x03)]) + bytes(data)
