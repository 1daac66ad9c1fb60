"""Run the lock-step tracking scenarios for both presets and print the tracking results table.

    .venv/bin/python tools/results_table.py            # markdown table on stdout
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys

SCENARIOS = [
    ("line 1 m/s, no noise", ["--scenario", "line"]),
    ("line 1 m/s, seed noise", ["--scenario", "line", "--noise", "seed"]),
    ("ellipse 1 m/s, no noise", ["--scenario", "ellipse"]),
    ("figure8 1 m/s", ["--scenario", "figure8"]),
    ("GPX car track x0.1, 60 s", ["--path", "tests/data/around-visnjan-with-car.gpx",
                                  "--path-scale", "0.1", "--duration", "60"]),
]


def main() -> int:
    argparse.ArgumentParser(description=__doc__,
                            formatter_class=argparse.RawDescriptionHelpFormatter).parse_args()
    print("| scenario | preset | converged_s | rms_error_m (last 3 s) | min_error_m "
          "| solve p50 / p99 ms | overruns | failed solves | diverged |")
    print("|---|---|---|---|---|---|---|---|---|")
    for label, args in SCENARIOS:
        for preset in ("default", "paper"):
            cmd = [sys.executable, "-m", "flightctl", "sim", *args, "--preset", preset, "--json"]
            out = json.loads(subprocess.run(cmd, check=True, capture_output=True,
                                            text=True).stdout)
            conv = "never" if out["converged_s"] is None else f"{out['converged_s']:.2f}"
            s = out["solve_ms"]
            rms = out["rms_error_m"]
            rms_text = f"{rms:.4f}" if rms < 100 else "diverged"
            print(f"| {label} | {preset} (N={out['horizon']}) | {conv} | {rms_text} | "
                  f"{out['min_error_m']:.4f} | {s['p50']:.3f} / {s['p99']:.3f} | "
                  f"{out['overruns']} | {out['failed_solves']} | {out['diverged']} |")
    return 0


if __name__ == "__main__":
    sys.exit(main())
