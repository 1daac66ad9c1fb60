"""What one SITL world step (1 ms: firmware tick, plant, deck, truth) costs in CPU, without
sockets or real time.

    .venv/bin/python tools/world_step_cost.py [--batches 15] [--steps 1000] [--state-noise M]

Steps a default world (the demo's ellipse deck, drone at rest, the demo's onboard-estimate
noise unless ``--state-noise 0``) and prints the thread-CPU time per step over batches of
``--steps``: min and median (the min is the machine's best case, the median what a busy host
gives). A world must stay well under 1 ms per step to keep real time.
"""

from __future__ import annotations

import argparse
import time

from flightctl.fly import DEMO_STATE_NOISE_M
from sim.world import World, WorldConfig


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__)
    p.add_argument("--batches", type=int, default=15)
    p.add_argument("--steps", type=int, default=1000)
    p.add_argument("--state-noise", type=float, default=DEMO_STATE_NOISE_M,
                   help="onboard-estimate position noise [m] (velocity 10x per s, as the demo)")
    a = p.parse_args()
    world = World(WorldConfig(state_noise_m=a.state_noise, state_noise_mps=10 * a.state_noise))
    k = 0
    for k in range(200):  # past the start-up transients
        world.step(k)
    per_step_us = []
    for _ in range(a.batches):
        t = time.thread_time()
        for _ in range(a.steps):
            k += 1
            world.step(k)
        per_step_us.append((time.thread_time() - t) / a.steps * 1e6)
    per_step_us.sort()
    median = per_step_us[len(per_step_us) // 2]
    print(f"world step: min {per_step_us[0]:.1f} us, median {median:.1f} us over "
          f"{a.batches} x {a.steps} steps")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
