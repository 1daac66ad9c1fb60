"""The firmware's memory subsystem (mem.c, crtp_mem.c) on CRTP port 4, the memories cflib's
``Memory`` enumerates at connect and its examples read and write.

Channel 0 (info): ``[1]`` -> ``[1, n]``; ``[2, id]`` -> ``[2, id, type, size u32, serial 8]``,
or ``[2, id]`` alone for an id past the last. Channel 1 (read): ``<BIB`` (id, address, length)
-> ``[id, address u32, status, data]``; channel 2 (write): ``<BI`` + data ->
``[id, address u32, status]``. Status 0 is success, EIO (5) a refused address range or an
unknown id, with no data (as the firmware answers both).

The memories, in the firmware's registration order: the I2C EEPROM (its config block,
configblockeeprom.c) when the config block is read at boot, the high-level commander's
trajectory memory (commanderInit), the memory tester (memInit), then deckInit's: one 1-wire
memory per attached deck (its identity: vid, pid, board name), the deck memory (its info
section lists the decks with a firmware memory: the Lighthouse deck's FPGA, the AI deck's
ESP32 and GAP8), the deck-controller DFU memory (none attached on a CF2: reads fail), and the
memories the deck drivers register (the LED ring's LEDs and timings, the Lighthouse
deck's base-station geometry and calibration, the Loco deck's anchor list).
"""

from __future__ import annotations

import struct
import zlib
from collections import Counter
from dataclasses import dataclass, field

STATUS_OK, EIO = 0, 5
INFO_NBR, INFO_DETAILS = 1, 2
NO_SERIAL = bytes(8)

TYPE_EEPROM, TYPE_OW, TYPE_LED12, TYPE_TRAJ, TYPE_LOCO2 = 0x00, 0x01, 0x10, 0x12, 0x13
TYPE_LH, TYPE_TESTER, TYPE_LEDMEM, TYPE_DECK_MEM, TYPE_DECKCTRL_DFU = 0x14, 0x15, 0x17, 0x19, 0x20
TYPE_NAMES = {TYPE_EEPROM: "eeprom", TYPE_OW: "one_wire", TYPE_LED12: "led_ring",
              TYPE_TRAJ: "trajectory", TYPE_LOCO2: "loco2", TYPE_LH: "lighthouse",
              TYPE_TESTER: "tester", TYPE_LEDMEM: "led_timings", TYPE_DECK_MEM: "deck",
              TYPE_DECKCTRL_DFU: "deckctrl_dfu"}

EEPROM_SIZE = 0x1FFF                  # eeprom.h (sic: one byte short of the 8 KiB part)
CONFIG_MAGIC = 0x43427830             # "0xBC" read as a little-endian u32
RADIO_CHANNEL, RADIO_DATARATE, RADIO_ADDRESS = 80, 2, 0xE7E7E7E7E7
TRAJECTORY_MEMORY_SIZE = 4096
TESTER_SIZE = 0x1000
OW_SIZE = 112
LH_MAX_BASE_STATIONS = 4              # CONFIG_DECK_LIGHTHOUSE_MAX_N_BS default
LH_CALIB_START, LH_PAGE = 0x1000, 0x100
LH_GEOMETRY_SIZE, LH_CALIBRATION_SIZE = 52, 64   # sizeof(baseStationGeometry_t), (..Calibration_t)
LED_RING_LEDS, LED_TIMINGS = 12, 10
DECK_MEM_MAX_SIZE, DECK_MAX_COUNT = 0x10000000, 4
DECK_INFO_SIZE, DECK_INFO_VERSION, DECK_COMMAND_BASE = 0x20, 3, 0x1000
DECKCTRL_DFU_SIZE = 0x18000

DECK_IDENTITY = {"lighthouse": (0x10, "bcLighthouse4"), "loco": (0x06, "bcLoco"),
                 "flow2": (0x0F, "bcFlow2"), "zranger2": (0x0E, "bcZRanger2"),
                 "multiranger": (0x0C, "bcMultiranger"), "usd": (0x08, "bcUSD"),
                 "ledring": (0x01, "bcLedRing"), "ai": (0x12, "bcAI")}
"""Each deck's 1-wire identity (vid 0xBC, pid, driver name), from its deck driver."""

LIGHTHOUSE_BITSTREAM = (0x563A0D3E, 104092)   # the FPGA image the deck must run (crc, size)
DECK_FIRMWARE_MEMORIES = {"lighthouse": [("", LIGHTHOUSE_BITSTREAM)],
                          "ai": [("esp32", (0, 0)), ("gap8", (0, 0))]}
"""The decks whose driver has a deck memory (memoryDef, memoryDefSecondary): the memory's id
suffix and the firmware it requires (hash, length)."""


def config_block(channel: int = RADIO_CHANNEL, speed: int = RADIO_DATARATE,
                 pitch_trim: float = 0.0, roll_trim: float = 0.0,
                 address: int = RADIO_ADDRESS) -> bytes:
    """The EEPROM config block v1: magic, version 1, radio channel and data rate, pitch and
    roll trim, radio address (upper byte, lower u32), and a modulo-256 checksum of the rest."""
    body = struct.pack("<IBBBffBI", CONFIG_MAGIC, 1, channel, speed, pitch_trim, roll_trim,
                       address >> 32, address & 0xFFFFFFFF)
    return body + bytes([sum(body) % 256])


def one_wire_image(pid: int, name: str, revision: str = "A") -> bytes:
    """A deck's 1-wire EEPROM: header 0xEB, used pins u32, vid, pid, crc8; then version 0,
    length, the elements (1: board name, 2: revision) and crc8 (crc8 = low byte of CRC-32)."""
    header = struct.pack("<BIBB", 0xEB, 0, 0xBC, pid)
    header += bytes([zlib.crc32(header) & 0xFF])
    elements = b"".join(struct.pack("BB", key, len(text)) + text.encode("latin-1")
                        for key, text in ((1, name), (2, revision)))
    tlv = struct.pack("BB", 0, len(elements)) + elements
    image = header + tlv + bytes([zlib.crc32(tlv) & 0xFF])
    return image.ljust(OW_SIZE, b"\xff")


@dataclass
class Memory:
    """One registered memory: its bytes, and which ranges it accepts."""
    type: int
    data: bytearray
    serial: bytes = NO_SERIAL
    writable: bool = True
    readable: bool = True

    @property
    def size(self) -> int:
        return len(self.data)

    def read(self, addr: int, length: int) -> bytes | None:
        if not self.readable or addr + length > self.size:
            return None
        return bytes(self.data[addr:addr + length])

    def write(self, addr: int, chunk: bytes) -> bool:
        if not self.writable or addr + len(chunk) > self.size:
            return False
        self.data[addr:addr + len(chunk)] = chunk
        return True


class TesterMemory(Memory):
    """The memory tester (mem.c): byte a reads as a mod 256; a write counts the bytes that
    break that pattern (``memTst.errCntW`` on the firmware)."""

    def __init__(self) -> None:
        super().__init__(TYPE_TESTER, bytearray(TESTER_SIZE))
        self.write_errors = 0

    def read(self, addr: int, length: int) -> bytes | None:
        if addr + length > self.size:
            return None
        return bytes((addr + i) & 0xFF for i in range(length))

    def write(self, addr: int, chunk: bytes) -> bool:
        if addr + len(chunk) > self.size:
            return False
        self.write_errors += sum(b != (addr + i) & 0xFF for i, b in enumerate(chunk))
        return True


class PagedMemory(Memory):
    """Pages of ``record`` bytes every ``page`` bytes (the Lighthouse memory: geometry from
    0, calibration from 0x1000); an access must stay within one record."""

    def __init__(self, type_: int, regions: list[tuple[int, int, int, int]], size: int) -> None:
        super().__init__(type_, bytearray(size))
        self.regions = regions          # (start, page, record, count)

    def _inside(self, addr: int, length: int) -> bool:
        for start, page, record, count in self.regions:
            if start <= addr < start + page * count:
                return (addr - start) % page + length <= record
        return False

    def read(self, addr: int, length: int) -> bytes | None:
        return super().read(addr, length) if self._inside(addr, length) else None

    def write(self, addr: int, chunk: bytes) -> bool:
        return super().write(addr, chunk) if self._inside(addr, len(chunk)) else False


class DeckMemory(Memory):
    """The deck memory (deck_memory.c): at 0 the info section (version 3, then two 32-byte
    infos per deck: bitfields, required hash and length, base address, name), at 0x1000 the
    command section; deck i's memories at (2 i + 1) and (2 i + 2) x 0x10000000. The
    simulated decks' memories are started but hold no image: a read within the required
    length gives erased flash (0xFF), a write (a firmware upgrade) is refused."""

    def __init__(self, decks: tuple[str, ...]) -> None:
        super().__init__(TYPE_DECK_MEM, bytearray(0), writable=False)
        self.decks = decks[:DECK_MAX_COUNT]

    @property
    def size(self) -> int:
        return DECK_MEM_MAX_SIZE * (DECK_MAX_COUNT + 1)

    def _infos(self) -> bytes:
        out = bytearray([DECK_INFO_VERSION])
        for i, deck in enumerate(self.decks):
            infos = bytearray(2 * DECK_INFO_SIZE)
            for j, (suffix, (crc, length)) in enumerate(DECK_FIRMWARE_MEMORIES.get(deck, [])):
                base = (2 * i + 1 + j) * DECK_MEM_MAX_SIZE
                name = DECK_IDENTITY[deck][1] + (f":{suffix}" if suffix else "")
                valid_started_rw = 1 | 2 | 4 | 8 | (16 if deck == "lighthouse" else 0)
                info = struct.pack("<BBIII", valid_started_rw, 0, crc, length, base)
                info += name.encode()[:17].ljust(18, b"\0")
                infos[j * DECK_INFO_SIZE:(j + 1) * DECK_INFO_SIZE] = info
            out += infos
        return bytes(out)

    def read(self, addr: int, length: int) -> bytes | None:
        if addr < DECK_COMMAND_BASE:
            infos = self._infos()
            return infos[addr:addr + length].ljust(length, b"\0")
        slot, offset = divmod(addr, DECK_MEM_MAX_SIZE)
        deck, j = divmod(slot - 1, 2)
        if slot == 0 or deck >= len(self.decks):
            return None
        memories = DECK_FIRMWARE_MEMORIES.get(self.decks[deck], [])
        if j >= len(memories) or offset + length > memories[j][1][1]:
            return None
        return b"\xff" * length     # the image is not simulated: erased flash

    def write(self, addr: int, chunk: bytes) -> bool:
        return False


@dataclass
class MemoryCounters:
    reads: Counter[str] = field(default_factory=Counter)
    writes: Counter[str] = field(default_factory=Counter)
    refused: Counter[str] = field(default_factory=Counter)


class MemorySubsystem:
    """``handle(channel, data)`` answers one port-4 packet; ``trajectory`` is the bytes the
    high-level commander flies uploaded trajectories from."""

    def __init__(self, decks: tuple[str, ...]) -> None:
        unknown = [d for d in decks if d not in DECK_IDENTITY]
        if unknown:
            raise ValueError(f"unknown deck {unknown[0]!r}")
        eeprom = bytearray(b"\xff" * EEPROM_SIZE)
        block = config_block()
        eeprom[:len(block)] = block
        self.eeprom = Memory(TYPE_EEPROM, eeprom)
        self.trajectory = bytearray(TRAJECTORY_MEMORY_SIZE)
        self.tester = TesterMemory()
        self.mems: list[Memory] = [self.eeprom, Memory(TYPE_TRAJ, self.trajectory),
                                   self.tester]
        for i, deck in enumerate(decks):
            pid, name = DECK_IDENTITY[deck]
            serial = bytes([0x2D, i + 1, 0xBC, pid, 0, 0, 0, 0x5A])   # DS28E05 family 0x2D
            self.mems.append(Memory(TYPE_OW, bytearray(one_wire_image(pid, name)), serial))
        self.mems.append(DeckMemory(decks))
        self.mems.append(Memory(TYPE_DECKCTRL_DFU, bytearray(DECKCTRL_DFU_SIZE),
                                readable=False, writable=False))
        for deck in decks:
            self.mems.extend(self._driver_memories(deck))
        self.counters = MemoryCounters()

    @staticmethod
    def _driver_memories(deck: str) -> list[Memory]:
        if deck == "ledring":
            return [Memory(TYPE_LED12, bytearray(LED_RING_LEDS * 2)),
                    Memory(TYPE_LEDMEM, bytearray(LED_TIMINGS * 4))]
        if deck == "lighthouse":
            n = LH_MAX_BASE_STATIONS
            return [PagedMemory(TYPE_LH, [(0, LH_PAGE, LH_GEOMETRY_SIZE, n),
                                          (LH_CALIB_START, LH_PAGE, LH_CALIBRATION_SIZE, n)],
                                LH_CALIB_START + n * LH_CALIBRATION_SIZE)]
        if deck == "loco":
            return [Memory(TYPE_LOCO2, bytearray(0x1000 + 0x100 * 256), writable=False)]
        return []

    def config(self) -> dict[str, float]:
        """The config block as stored (what the next boot would use)."""
        magic, version, channel, speed, pitch, roll, upper, lower = struct.unpack(
            "<IBBBffBI", bytes(self.eeprom.data[:20]))
        ok = magic == CONFIG_MAGIC and sum(self.eeprom.data[:20]) % 256 == self.eeprom.data[20]
        return {"valid": ok, "version": version, "radio_channel": channel,
                "radio_speed": speed, "pitch_trim": pitch, "roll_trim": roll,
                "radio_address": (upper << 32) | lower}

    def handle(self, ch: int, data: bytes) -> list[tuple[int, bytes]]:
        if ch == 0:
            if data[0] == INFO_NBR:
                return [(0, bytes([INFO_NBR, len(self.mems)]))]
            if data[0] == INFO_DETAILS:
                mem_id = data[1]
                if mem_id >= len(self.mems):
                    return [(0, bytes([INFO_DETAILS, mem_id]))]
                info = self.mems[mem_id]
                return [(0, struct.pack("<BBBI", INFO_DETAILS, mem_id, info.type, info.size)
                         + info.serial)]
            raise ValueError(f"unknown memory info command {data[0]}")
        if ch == 1:
            mem_id, addr, length = struct.unpack("<BIB", data[:6])
            m: Memory | None = self.mems[mem_id] if mem_id < len(self.mems) else None
            chunk = m.read(addr, length) if m is not None else None
            head = struct.pack("<BI", mem_id, addr)
            name = TYPE_NAMES.get(m.type, "unknown") if m is not None else "unknown"
            if chunk is None:
                self.counters.refused[f"read_{name}"] += 1
                return [(1, head + bytes([EIO]))]
            self.counters.reads[name] += 1
            return [(1, head + bytes([STATUS_OK]) + chunk)]
        if ch == 2:
            mem_id, addr = struct.unpack("<BI", data[:5])
            target = self.mems[mem_id] if mem_id < len(self.mems) else None
            ok = target is not None and target.write(addr, bytes(data[5:]))
            name = TYPE_NAMES.get(target.type, "unknown") if target is not None else "unknown"
            (self.counters.writes if ok else self.counters.refused)[
                name if ok else f"write_{name}"] += 1
            return [(2, data[:5] + bytes([STATUS_OK if ok else EIO]))]
        raise ValueError(f"memory channel {ch} does not exist")
