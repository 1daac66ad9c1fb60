"""Write a built-in scenario, its geometry scaled, as a CSV path (t,x,y) for `--path`.

    .venv/bin/python tools/scaled_path.py --scenario ellipse --scale 4 --speed 2 \
        --out out/ellipse_x4_2mps.csv [--seconds 60]
    .venv/bin/flightctl mc --path out/ellipse_x4_2mps.csv --runs 500 --noise seed \
        --latency-ms 10 --loss 0.02

Why: the paper's ellipse (axes 1 m x 0.5 m) at 2 m/s needs 32 m/s^2 at the ends of its major
axis (v^2 a / b^2), more than the Crazyflie's thrust gives and four times what friction holds
a landed drone with. Scaled by s the peak acceleration at speed v is v^2 / s times the unit
ellipse's: x4 at 2 m/s has the 8 m/s^2 of the paper's ellipse at 1 m/s. Prints the peak.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np

from sim.paths import ellipse_path, figure8_path


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--scenario", choices=("ellipse", "figure8"), default="ellipse")
    p.add_argument("--scale", type=float, default=1.0, help="geometry scale")
    p.add_argument("--speed", type=float, default=1.0, help="[m/s]")
    p.add_argument("--seconds", type=float, default=60.0)
    p.add_argument("--out", required=True)
    a = p.parse_args()
    if not (a.scale > 0 and a.speed > 0 and a.seconds > 0):
        p.error("--scale, --speed and --seconds must be positive")
    if a.scenario == "ellipse":
        path = ellipse_path(a.speed, major_m=1.0 * a.scale, minor_m=0.5 * a.scale)
    else:
        path = figure8_path(a.speed, width_m=2.0 * a.scale)
    t = np.arange(0.0, a.seconds, 0.01)
    samples = [path.sample(float(tk)) for tk in t]
    out = Path(a.out)
    out.parent.mkdir(parents=True, exist_ok=True)
    with out.open("w", encoding="utf-8") as fh:
        fh.write("t,x,y\n")
        for tk, s in zip(t, samples, strict=True):
            fh.write(f"{tk:.3f},{s.pos[0]:.6f},{s.pos[1]:.6f}\n")
    peak = max(float(np.linalg.norm(s.acc)) for s in samples)
    print(f"{out}: {a.scenario} x{a.scale:g} at {a.speed:g} m/s, {len(t)} rows, "
          f"peak acceleration {peak:.1f} m/s^2")
    return 0


if __name__ == "__main__":
    sys.exit(main())
