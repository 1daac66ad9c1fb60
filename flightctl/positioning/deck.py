"""The deck's mocap body as the platform source (a lab's moving platform under the same
motion-capture system as the drone: one frame, nothing to align).

The fix is the body's position (its origin on the deck's surface centre) and a velocity from
the least-squares parabola through the positions of the last ``window_s``, taken at the
newest sample (t = 0):

    p(t) ~ c0 + c1 t + c2 t^2  over the window,   v = c1

A straight-line slope would lag by half the window: 0.4 m/s at the paper's ellipse ends
(8 m/s^2); the parabola follows a constant acceleration exactly, at the price of noise: for N
samples of white noise sigma at interval dt about sigma sqrt(192 / N^3) / dt (0.5 mm at
100 Hz over 0.1 s: 2 cm/s).
"""

from __future__ import annotations

import threading
from collections import deque
from collections.abc import Callable

import numpy as np

from flightctl.positioning.mocap import MocapPose
from flightctl.types import PlatformFix

DEFAULT_WINDOW_S = 0.1
MIN_SAMPLES = 4


class MocapDeckFeed:
    """A :class:`~flightctl.positioning.mocap.MocapStream` subscriber and a platform feed
    (``latest()``), on the loop's clock through ``to_loop_time(time.monotonic())``."""

    def __init__(self, to_loop_time: Callable[[float], float],
                 window_s: float = DEFAULT_WINDOW_S) -> None:
        self.to_loop_time = to_loop_time
        self.window_s = window_s
        self._samples: deque[tuple[float, tuple[float, float, float]]] = deque()
        self._fix: PlatformFix | None = None
        self._seq = 0
        self._lock = threading.Lock()

    def __call__(self, pose: MocapPose) -> None:
        samples = self._samples
        samples.append((pose.rx_s, pose.pos))
        while samples and pose.rx_s - samples[0][0] > self.window_s:
            samples.popleft()
        if len(samples) < MIN_SAMPLES:
            return
        t = np.array([s[0] for s in samples]) - pose.rx_s
        p = np.array([s[1] for s in samples])
        if float(t[-1] - t[0]) <= 0.0:
            return
        basis = np.column_stack((np.ones_like(t), t, t * t))
        coef, *_ = np.linalg.lstsq(basis, p, rcond=None)
        vel = coef[1]
        self._seq += 1
        fix = PlatformFix(self._seq, self.to_loop_time(pose.rx_s), pose.pos,
                          (float(vel[0]), float(vel[1]), float(vel[2])))
        with self._lock:
            self._fix = fix

    def latest(self) -> PlatformFix | None:
        with self._lock:
            return self._fix
