"""The firmware's 32-bit "smallest three" quaternion compression (quatcompress.h).

Layout: the index of the largest-magnitude component in the top 2 bits, then for each of the
other three (in x, y, z, w order) a sign bit and a 9-bit magnitude scaled by 1/sqrt(2). The
largest component is made positive (q and -q are the same rotation) and rebuilt from the norm.
"""

from __future__ import annotations

import math

_MASK = (1 << 9) - 1
_SQRT1_2 = math.sqrt(0.5)


def compress(q_xyzw: tuple[float, float, float, float]) -> int:
    largest = max(range(4), key=lambda i: abs(q_xyzw[i]))
    negate = q_xyzw[largest] < 0
    comp = largest
    for i in range(4):
        if i != largest:
            negbit = (q_xyzw[i] < 0) ^ negate
            mag = int(_MASK * (abs(q_xyzw[i]) / _SQRT1_2) + 0.5)
            comp = (comp << 10) | (int(negbit) << 9) | min(mag, _MASK)
    return comp & 0xFFFFFFFF


def decompress(comp: int) -> tuple[float, float, float, float]:
    largest = comp >> 30
    q = [0.0, 0.0, 0.0, 0.0]
    sum_squares = 0.0
    for i in (3, 2, 1, 0):
        if i != largest:
            mag = comp & _MASK
            negbit = (comp >> 9) & 1
            comp >>= 10
            q[i] = _SQRT1_2 * mag / _MASK * (-1.0 if negbit else 1.0)
            sum_squares += q[i] * q[i]
    q[largest] = math.sqrt(max(0.0, 1.0 - sum_squares))
    return (q[0], q[1], q[2], q[3])
