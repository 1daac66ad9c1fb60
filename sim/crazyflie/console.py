"""The firmware's console (console.c, CRTP port 0): the text a Crazyflie prints, and the boot
banner a CF2.0 prints as it starts (system.c and the modules it initialises, in that order).

The firmware buffers characters into one packet and sends it at a newline or at 30 bytes,
so each packet holds at most one line and a longer line is split. The packets wait in the
firmware's 200-packet transmit queue until a client talks to the Crazyflie, which is how a
client that connects after boot still sees the banner.
"""

from __future__ import annotations

from collections import deque

MAX_PAYLOAD = 30
TX_QUEUE = 200
ESTIMATORS = {0: "None", 1: "Complementary", 2: "Kalman", 3: "Error State UKF"}
CONTROLLERS = {0: "None", 1: "PID", 2: "Mellinger", 3: "INDI", 4: "Brescianini", 5: "Lee"}
DECKS_NEEDING_KALMAN = {"lighthouse", "loco", "flow2"}
DECK_DRIVERS_WITH_TEST = {"lighthouse": False, "loco": True, "flow2": True, "zranger2": True,
                          "multiranger": True, "usd": True, "ledring": False, "ai": True}
BUILD = "Build 0:000000000000 (flightctl-sitl) CLEAN"
"""Where the firmware prints its git revision and tag: the SITL says what it is instead."""


def boot_banner(decks: tuple[str, ...], deck_names: dict[str, str], estimator: int,
                controller: int, mcu_id: tuple[int, int, int], free_heap: int) -> list[str]:
    """The lines, in the order a CF2.0 (MPU9250, AK8963, LPS25H; brushed motors) prints them.

    ``estimator`` is the one the stabilizer starts with (Kalman when a deck needs it, else
    ``stabilizer.estimator``); the sensor lines carry no module prefix, as in the firmware.
    """
    lines = ["SYS: ----------------------------",
             "SYS: Crazyflie 2.0 is up and running!",
             f"SYS: {BUILD}",
             "SYS: I am 0x{:08X}{:08X}{:08X} and I have 1024KB of flash!".format(*mcu_id),
             "CFGBLK: v1, verification [OK]",
             f"DECK_CORE: {len(decks)} deck(s) found"]
    lines += [f"DECK_CORE: Calling INIT on driver {deck_names[d]} for deck {i}"
              for i, d in enumerate(decks)]
    lines += ["MPU9250 I2C connection [OK].", "AK8963 I2C connection [OK].",
              "LPS25H I2C connection [OK].",
              f"ESTIMATOR: Using {ESTIMATORS.get(estimator, 'OutOfTree')} ({estimator}) estimator",
              f"CONTROLLER: Using {CONTROLLERS.get(controller, 'OutOfTree')} ({controller}) "
              "controller",
              "MTR-DRV: Using brushed motor driver",
              "SYS: About to run tests in system.c.",
              "EEPROM: I2C connection [OK].",
              "STORAGE: Storage check [OK].",
              "AK8963: Self test [OK]."]
    lines += [f"DECK_CORE: Deck {i} test [OK]." for i, d in enumerate(decks)
              if DECK_DRIVERS_WITH_TEST.get(d)]
    lines += ["SYS: Self test passed!", "STAB: Wait for sensor calibration...",
              f"SYS: Free heap: {free_heap} bytes", "STAB: Starting stabilizer loop"]
    return lines


def boot_estimator(decks: tuple[str, ...], configured: int) -> int:
    """deckGetRequiredEstimator: a positioning deck forces the Kalman filter (2)."""
    return 2 if DECKS_NEEDING_KALMAN & set(decks) else configured


class Console:
    """The console's transmit side: ``print(text)`` queues packets; ``pop()`` gives the next
    one once a client has been heard (None otherwise)."""

    def __init__(self) -> None:
        self.queue: deque[bytes] = deque()
        self.dropped = 0

    def print(self, text: str) -> None:
        data = text.encode("utf-8")
        packets: list[bytes] = []
        for line in data.splitlines(keepends=True):
            while line:
                cut = MAX_PAYLOAD
                if len(line) > cut:   # never split a UTF-8 character across packets
                    while cut > 0 and (line[cut] & 0xC0) == 0x80:
                        cut -= 1
                packets.append(line[:cut])
                line = line[cut:]
        for p in packets:
            if len(self.queue) >= TX_QUEUE:
                self.dropped += 1
                continue
            self.queue.append(p)

    def pop(self) -> bytes | None:
        return self.queue.popleft() if self.queue else None
