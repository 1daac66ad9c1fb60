"""crazyflow's system-identified Crazyflie as a child process (its dependencies do not fit
beside cflib's: scipy >= 1.17 against cflib's ~= 1.14, plus jax).

Run with the Python of an environment that has ``crazyflow``; nothing here imports flightctl::

    python crazyflow_server.py MODEL DRONE CHUNK

It writes one JSON line (the model's parameters), then answers requests on stdin/stdout, all
little-endian float64:

    request  (21): state (14) | command (4) | disturbance force (3)
    answer   (CHUNK x 14): the state after each of CHUNK steps of DT_S

with state = position [m] (3) | quaternion x, y, z, w (4) | velocity [m/s] (3) | body angular
velocity [rad/s] (3) | thrust state [N] (1), command = roll, pitch, yaw [rad] (crazyflow's
"xyz" Euler angles) | collective thrust [N], disturbance force in the world frame [N].

Each step is one classical Runge-Kutta step of crazyflow's own dynamics function,

    x_{k+1} = x_k + h/6 (k1 + 2 k2 + 2 k3 + k4),   k_i = f(x_k + c_i h k_{i-1}, u, d)

followed by renormalising the quaternion. For models without rotor dynamics (``so_rpy``) the
thrust state is the command itself.
"""

from __future__ import annotations

import importlib
import importlib.metadata
import json
import struct
import sys

DT_S = 0.001
STATE_LEN = 14
REQUEST_LEN = STATE_LEN + 4 + 3


def build(model: str, drone: str, chunk: int):  # type: ignore[no-untyped-def]
    import jax
    jax.config.update("jax_enable_x64", True)
    import jax.numpy as jnp
    from crazyflow.dynamics.core import load_params, parametrize

    module = importlib.import_module(f"crazyflow.dynamics.{model}")
    fn = parametrize(module.dynamics, drone, xp=jnp)
    rotor = bool(module.dynamics.__dynamics_features__["rotor_dynamics"])

    def deriv(x, cmd, dist):  # type: ignore[no-untyped-def]
        pos, quat, vel, w = x[0:3], x[3:7], x[7:10], x[10:13]
        if rotor:
            out = fn(pos=pos, quat=quat, vel=vel, ang_vel=w, cmd=cmd,
                     rotor_vel=jnp.full(4, x[13]), dist_f=dist)
            thrust_dot = out[4][0]
        else:
            out = fn(pos=pos, quat=quat, vel=vel, ang_vel=w, cmd=cmd, dist_f=dist)
            thrust_dot = 0.0
        return jnp.concatenate([out[0], out[1], out[2], out[3], jnp.atleast_1d(thrust_dot)])

    def step(x, cmd, dist):  # type: ignore[no-untyped-def]
        h = DT_S
        k1 = deriv(x, cmd, dist)
        k2 = deriv(x + 0.5 * h * k1, cmd, dist)
        k3 = deriv(x + 0.5 * h * k2, cmd, dist)
        k4 = deriv(x + h * k3, cmd, dist)
        y = x + (h / 6.0) * (k1 + 2 * k2 + 2 * k3 + k4)
        y = y.at[3:7].set(y[3:7] / jnp.linalg.norm(y[3:7]))
        if not rotor:
            y = y.at[13].set(cmd[3])
        return y

    @jax.jit
    def advance(request):  # type: ignore[no-untyped-def]
        x0, cmd, dist = request[:STATE_LEN], request[STATE_LEN:STATE_LEN + 4], request[-3:]

        def body(x, _):  # type: ignore[no-untyped-def]
            y = step(x, cmd, dist)
            return y, y

        return jax.lax.scan(body, x0, None, length=chunk)[1]

    p = load_params(model, drone)
    info = {"model": model, "drone": drone, "chunk": chunk, "rotor_dynamics": rotor,
            "mass_kg": float(p["mass"]), "thrust_min_n": float(p["thrust_min"]),
            "thrust_max_n": float(p["thrust_max"]),
            "crazyflow": importlib.metadata.version("crazyflow")}
    import numpy as np
    warm = np.zeros(REQUEST_LEN)
    warm[6] = 1.0
    advance(warm).block_until_ready()
    return advance, info


def main() -> int:
    import os

    import numpy as np
    # The answers own the original stdout; anything the libraries print (mujoco does, on
    # import) goes to stderr.
    out = os.fdopen(os.dup(1), "wb")
    os.dup2(2, 1)
    model, drone, chunk = sys.argv[1], sys.argv[2], int(sys.argv[3])
    advance, info = build(model, drone, chunk)
    inp = sys.stdin.buffer
    out.write((json.dumps(info) + "\n").encode())
    out.flush()
    size = 8 * REQUEST_LEN
    while True:
        data = inp.read(size)
        if len(data) < size:
            return 0
        request = np.array(struct.unpack(f"<{REQUEST_LEN}d", data))
        states = np.asarray(advance(request), dtype="<f8")
        out.write(states.tobytes())
        out.flush()


if __name__ == "__main__":
    sys.exit(main())
