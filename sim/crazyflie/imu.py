"""The IMU as the stabilizer sees it: noisy gyro and accelerometer samples at 1 kHz through
the sensor task's 2-pole low-pass filters (80 Hz gyro, 30 Hz accelerometer).

Each filter is a 2nd-order Butterworth low-pass by the bilinear transform, in direct form II:
with w = tan(pi fc / fs) and k = 1 + sqrt(2) w + w^2,

    b0 = b2 = w^2 / k,  b1 = 2 b0,  a1 = 2 (w^2 - 1) / k,  a2 = (1 - sqrt(2) w + w^2) / k
    d_k = x_k - a1 d_{k-1} - a2 d_{k-2},   y_k = b0 d_k + b1 d_{k-1} + b2 d_{k-2}

Measurement model (body FLU): gyro = w + b_g + n_g [deg/s], acc = specific force / g + n_a
[g], with white noise n and a constant per-flight gyro bias b_g drawn at boot.
"""

from __future__ import annotations

import math

import numpy as np

RATE_HZ = 1000.0
GYRO_CUTOFF_HZ = 80.0
ACC_CUTOFF_HZ = 30.0


class Lpf2p:
    """One 2-pole low-pass channel (module docstring)."""

    def __init__(self, sample_hz: float, cutoff_hz: float) -> None:
        w = math.tan(math.pi * cutoff_hz / sample_hz)
        k = 1.0 + math.sqrt(2.0) * w + w * w
        self.b0 = w * w / k
        self.b1 = 2.0 * self.b0
        self.b2 = self.b0
        self.a1 = 2.0 * (w * w - 1.0) / k
        self.a2 = (1.0 - math.sqrt(2.0) * w + w * w) / k
        self.d1 = self.d2 = 0.0

    def apply(self, x: float) -> float:
        d0 = x - self.d1 * self.a1 - self.d2 * self.a2
        y = d0 * self.b0 + self.d1 * self.b1 + self.d2 * self.b2
        self.d2, self.d1 = self.d1, d0
        return y


class Imu:
    """Filtered gyro [deg/s] and accelerometer [g] samples, body FLU (module docstring)."""

    def __init__(self, rng: np.random.Generator, gyro_noise_dps: float = 0.0,
                 acc_noise_g: float = 0.0, gyro_bias_dps: float = 0.0) -> None:
        self.rng = rng
        self.gyro_noise, self.acc_noise = gyro_noise_dps, acc_noise_g
        self.bias = tuple(rng.normal(0.0, gyro_bias_dps, 3).tolist()) if gyro_bias_dps > 0 \
            else (0.0, 0.0, 0.0)
        self._gyro = [Lpf2p(RATE_HZ, GYRO_CUTOFF_HZ) for _ in range(3)]
        self._acc = [Lpf2p(RATE_HZ, ACC_CUTOFF_HZ) for _ in range(3)]
        self._draws: list[list[float]] = []
        self._i = 0
        self.gyro: tuple[float, float, float] = (0.0, 0.0, 0.0)
        self.acc: tuple[float, float, float] = (0.0, 0.0, 1.0)

    def _noise(self) -> list[float]:
        if self._i == len(self._draws):
            self._draws = self.rng.standard_normal((1024, 6)).tolist()
            self._i = 0
        w = self._draws[self._i]
        self._i += 1
        return w

    def sample(self, rates_rad_s: tuple[float, float, float],
               specific_force_g: tuple[float, float, float]) -> None:
        """One 1 kHz sample of the true body rates and specific force."""
        w = self._noise() if self.gyro_noise > 0 or self.acc_noise > 0 else [0.0] * 6
        gn, an, b = self.gyro_noise, self.acc_noise, self.bias
        self.gyro = tuple(f.apply(math.degrees(r) + bi + gn * wi)  # type: ignore[assignment]
                          for f, r, bi, wi in zip(self._gyro, rates_rad_s, b, w[:3], strict=True))
        self.acc = tuple(f.apply(a + an * wi)  # type: ignore[assignment]
                         for f, a, wi in zip(self._acc, specific_force_g, w[3:], strict=True))
