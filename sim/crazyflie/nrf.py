"""The Crazyflie's radio chip (nRF51) as a ground station sees it: the power commands it
handles itself, never passing them to the STM32 that runs the firmware
(crazyflie2-nrf-firmware main.c, handleBootloaderCmd), and the null packets it acknowledges
while the STM32 is off.

A command is a packet ``[h, 0xFE, cmd, ...]`` with ``h & 0xF3 == 0xF3`` (port 15, channel 3)
and 0xFE the nRF target: cflib's ``PowerSwitch`` sends them, over udp:// from a socket of its
own, and waits 100 ms for any answer to each. On radio the answer is the ack of the packet;
over UDP the SITL answers with what the ack carries: the nRF's address for RESET_INIT, the
battery voltage for GETVBAT, an empty ack (``0xF3``) otherwise.

    0xFF RESET_INIT  -> [0xFF, 0xFE, 0xFF, address 6 bytes]; arms RESET
    0xF0 RESET [1]   reboot the STM32 into the firmware; [0] into its bootloader
    0x01 ALLOFF      everything off (only the power button wakes it: nothing answers after)
    0x02 SYSOFF      the STM32 and the decks off (motors stop); the nRF stays on
    0x03 SYSON       the STM32 on again: it boots (banner, fresh state)
    0x04 GETVBAT     -> [0xFF, 0xFE, 0x04, vbat float32]
    0x05, 0x06       the blue LED on, off
"""

from __future__ import annotations

import struct
from enum import Enum

NRF_TARGET = 0xFE
RESET_INIT, RESET, ALLOFF, SYSOFF, SYSON, GETVBAT = 0xFF, 0xF0, 0x01, 0x02, 0x03, 0x04
ACK = b"\xf3"
NRF_ADDRESS = bytes([0x5A, 0x17, 0xC3, 0x44, 0x9E, 0xE7])
"""NRF_FICR->DEVICEADDR as RESET_INIT reports it (any value: the SITL has no silicon)."""


class Power(Enum):
    ON = "on"
    STM_OFF = "stm_off"
    BOOTLOADER = "bootloader"
    ALL_OFF = "all_off"


def is_nrf_command(datagram: bytes) -> bool:
    return len(datagram) > 2 and datagram[0] & 0xF3 == 0xF3 and datagram[1] == NRF_TARGET


class NrfPower:
    """``handle(datagram, vbat)`` -> (answer or None, "reboot" / "halt" / None)."""

    def __init__(self) -> None:
        self.state = Power.ON
        self.reset_armed = False
        self.events: list[tuple[float, str]] = []
        """(world time [s], what happened): the report's ``power.events``."""

    @property
    def stm_running(self) -> bool:
        return self.state == Power.ON

    def handle(self, datagram: bytes, vbat: float, now_s: float) -> tuple[bytes | None,
                                                                          str | None]:
        if self.state == Power.ALL_OFF:
            return None, None
        cmd = datagram[2]
        if cmd == RESET_INIT:
            self.reset_armed = True
            return bytes([0xFF, NRF_TARGET, RESET_INIT]) + NRF_ADDRESS, None
        if cmd == GETVBAT:
            return bytes([0xFF, NRF_TARGET, GETVBAT]) + struct.pack("<f", vbat), None
        action = None
        if cmd == RESET and self.reset_armed and len(datagram) == 4:
            self.reset_armed = False
            if datagram[3] == 1:
                self.state, action = Power.ON, "reboot"
                self._log(now_s, "reset to firmware")
            else:
                self.state, action = Power.BOOTLOADER, "halt"
                self._log(now_s, "reset to bootloader (not simulated: the STM32 idles until "
                                 "SYSON or a reset to firmware)")
        elif cmd == ALLOFF:
            self.state, action = Power.ALL_OFF, "halt"
            self._log(now_s, "all off")
        elif cmd == SYSOFF and self.state == Power.ON:
            self.state, action = Power.STM_OFF, "halt"
            self._log(now_s, "stm off")
        elif cmd == SYSON and self.state in (Power.STM_OFF, Power.BOOTLOADER):
            self.state, action = Power.ON, "reboot"
            self._log(now_s, "stm on")
        return ACK, action

    def _log(self, now_s: float, what: str) -> None:
        self.events.append((round(now_s, 3), what))
