"""A 1S LiPo that sags with load: v = ocv(soc) - i R, soc' = -i / capacity.

Current draw i = i_idle + i_hover (F / F_hover)^1.5 with F the total thrust (hover ~2.2 A,
about 7 min on 250 mAh). pm.state follows pm_stm32f4.c: lowPower after 1 s below 3.2 V,
shutDown after 5 s below 3.0 V.
"""

from __future__ import annotations

import enum

import numpy as np

OCV_SOC = np.array([0.0, 0.05, 0.1, 0.2, 0.4, 0.6, 0.8, 0.9, 1.0])
OCV_V = np.array([3.0, 3.3, 3.45, 3.6, 3.72, 3.82, 3.95, 4.05, 4.2])
LOW_VOLTAGE_V, LOW_TIMEOUT_S = 3.2, 1.0
SHUTDOWN_VOLTAGE_V, SHUTDOWN_TIMEOUT_S = 3.0, 5.0


class PmState(enum.IntEnum):
    BATTERY = 0
    CHARGING = 1
    CHARGED = 2
    LOW_POWER = 3
    SHUT_DOWN = 4


class Battery:
    def __init__(self, soc: float = 1.0, capacity_mah: float = 250.0,
                 resistance_ohm: float = 0.25, idle_a: float = 0.12, hover_a: float = 2.1) -> None:
        if not 0.0 <= soc <= 1.0:
            raise ValueError(f"battery state of charge must be in [0, 1], got {soc}")
        self.soc = soc
        self.capacity_c = capacity_mah * 3.6
        self.r = resistance_ohm
        self.idle_a, self.hover_a = idle_a, hover_a
        self.current_a = idle_a
        self.voltage = self.ocv()
        self.state = PmState.BATTERY
        self._low_s = self._shutdown_s = 0.0

    def ocv(self) -> float:
        return float(np.interp(self.soc, OCV_SOC, OCV_V))

    def update(self, dt_s: float, thrust_ratio: float) -> None:
        """Advance by ``dt_s`` at total thrust = ``thrust_ratio`` x hover thrust."""
        self.current_a = self.idle_a + self.hover_a * max(0.0, thrust_ratio) ** 1.5
        self.soc = max(0.0, self.soc - self.current_a * dt_s / self.capacity_c)
        self.voltage = self.ocv() - self.current_a * self.r
        self._low_s = self._low_s + dt_s if self.voltage < LOW_VOLTAGE_V else 0.0
        self._shutdown_s = self._shutdown_s + dt_s if self.voltage < SHUTDOWN_VOLTAGE_V else 0.0
        if self._shutdown_s > SHUTDOWN_TIMEOUT_S:
            self.state = PmState.SHUT_DOWN
        elif self.state != PmState.SHUT_DOWN and self._low_s > LOW_TIMEOUT_S:
            self.state = PmState.LOW_POWER

    @property
    def level_percent(self) -> int:
        return round(100 * self.soc)
