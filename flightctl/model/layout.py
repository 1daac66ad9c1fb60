"""The 12-state layout used by the controller's model, and the only place its indices live.

State x = [x y z vx vy vz phi theta psi p q r]:
position [m] and velocity [m/s] in world ENU; ZYX Euler angles roll phi, pitch theta, yaw psi
[rad] of the body (FLU) in the world; body angular rates p q r [rad/s] about body x y z.
Input u = [m1 m2 m3 m4], normalised motor commands in [0, 1].
"""

from __future__ import annotations

NX = 12
NU = 4
STATE_NAMES = ("x", "y", "z", "vx", "vy", "vz", "phi", "theta", "psi", "p", "q", "r")
INPUT_NAMES = ("m1", "m2", "m3", "m4")

POS = slice(0, 3)
VEL = slice(3, 6)
ATT = slice(6, 9)
RATE = slice(9, 12)
IX, IY, IZ = 0, 1, 2
IVX, IVY, IVZ = 3, 4, 5
IPHI, ITHETA, IPSI = 6, 7, 8
IP, IQ, IR = 9, 10, 11
