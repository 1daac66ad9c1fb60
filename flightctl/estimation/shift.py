"""Moving a platform preview a little later in time, without predicting it again.

A preview computed ahead of a tick (:meth:`flightctl.loop.FlightLoop.fuse_ahead`) was made for
the time the tick was expected to need; the tick's own time differs by its lateness and the
newest latency estimate (typically under 0.5 ms). Over such a shift ``dt`` every row k moves
along its own jerk, taken from the preview's accelerations by differences over the step ts,
j_k = (a_{k+1} - a_k) / ts (the last row: j_N = j_{N-1}):

    p' = p + v dt + a dt^2 / 2 + j dt^3 / 6,   v' = v + a dt + j dt^2 / 2,   a' = a + j dt.

Exact for a deck at constant jerk; otherwise off by about the deck's snap S times dt ts / 2 in
acceleration (the ellipse's tight ends at 1 m/s, ~2000 m/s^4 at 2 ms and ts = 10 ms: 0.02
m/s^2 of up to 8), and by far less in velocity and position.
"""

from __future__ import annotations

import numpy as np

MAX_SHIFT_S = 0.002
"""A prepared preview further than this from the tick's time is predicted again [s]."""


def shift_preview(pos: np.ndarray, vel: np.ndarray, acc: np.ndarray, dt: float, ts: float
                  ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The rows (k = 0..N, ``ts`` apart) ``dt`` seconds later (module docstring); new
    arrays."""
    jdt = np.empty_like(acc)
    if acc.shape[0] > 1:
        np.subtract(acc[1:], acc[:-1], out=jdt[:-1])
        jdt[-1] = jdt[-2]
        jdt *= dt / ts                                  # j dt
    else:
        jdt[:] = 0.0
    return (pos + dt * (vel + (0.5 * dt) * (acc + jdt / 3.0)),
            vel + dt * (acc + 0.5 * jdt), acc + jdt)
