"""The SITL's memory subsystem on the wire (CRTP port 4), as crtp_mem.c answers."""

from __future__ import annotations

import struct

import pytest

from sim.crazyflie.memory import (
    EIO,
    TYPE_DECK_MEM,
    TYPE_EEPROM,
    TYPE_OW,
    MemorySubsystem,
    config_block,
)


def test_info_lists_the_memories_and_a_short_answer_past_the_last():
    mems = MemorySubsystem(("flow2",))
    (ch, nbr), = mems.handle(0, bytes([1]))
    assert ch == 0 and nbr[0] == 1 and nbr[1] == len(mems.mems) == 6
    (_, info), = mems.handle(0, bytes([2, 0]))
    assert struct.unpack("<BBBI", info[:7]) == (2, 0, TYPE_EEPROM, 0x1FFF)
    assert len(info) == 15, "type, size and the 8-byte serial"
    (_, ow), = mems.handle(0, bytes([2, 3]))
    assert ow[2] == TYPE_OW and ow[7] == 0x2D, "the deck's 1-wire memory, its serial"
    assert mems.handle(0, bytes([2, 6])) == [(0, bytes([2, 6]))], "no such memory"
    with pytest.raises(ValueError):
        mems.handle(0, bytes([9]))


def test_reads_and_writes_refuse_a_range_past_the_end_with_eio():
    mems = MemorySubsystem(())
    (_, reply), = mems.handle(1, struct.pack("<BIB", 0, 0, 21))
    assert reply[5] == 0 and reply[6:] == config_block(), "the config block at 0"
    (_, reply), = mems.handle(1, struct.pack("<BIB", 1, 4090, 10))
    assert reply == struct.pack("<BI", 1, 4090) + bytes([EIO]), "no data after EIO"
    (_, reply), = mems.handle(2, struct.pack("<BI", 1, 4080) + bytes(16))
    assert reply[5] == 0 and len(reply) == 6
    (_, reply), = mems.handle(2, struct.pack("<BI", 1, 4088) + bytes(16))
    assert reply[5] == EIO
    deck = next(i for i, m in enumerate(mems.mems) if m.type == TYPE_DECK_MEM)
    (_, reply), = mems.handle(1, struct.pack("<BIB", deck, 0, 1))
    assert reply[6:] == bytes([3]), "the deck memory's info section version"
    (_, reply), = mems.handle(2, struct.pack("<BI", deck, 0x10000000) + b"\x01")
    assert reply[5] == EIO, "no deck firmware is written"
    (_, reply), = mems.handle(1, struct.pack("<BIB", 77, 0, 4))
    assert reply[5] == EIO, "an unknown id"
    assert mems.counters.refused == {"read_trajectory": 1, "write_trajectory": 1,
                                     "write_deck": 1, "read_unknown": 1}
    (_, reply), = mems.handle(2, struct.pack("<BI", 2, 16) + bytes([16, 17, 99]))
    assert reply[5] == 0 and mems.tester.write_errors == 1, "the tester counts bad bytes"
