"""Measure how often this machine's clock jumps while a pure-Python loop spins.

    .venv/bin/python tools/vm_stall_probe.py [SECONDS]

No numpy, no I/O: any gap over 3 ms between two consecutive clock reads is time the process
was not running. Compare with the overruns of `flightctl sim --json`.
"""

from __future__ import annotations

import sys
import time


def main() -> int:
    seconds = float(sys.argv[1]) if len(sys.argv) > 1 else 10.0
    gaps = []
    end = time.perf_counter() + seconds
    prev = time.perf_counter()
    while prev < end:
        now = time.perf_counter()
        if now - prev > 0.003:
            gaps.append((now - prev) * 1e3)
        prev = now
    worst = max(gaps, default=0.0)
    print(f"{len(gaps)} gaps over 3 ms in {seconds:.0f} s; worst {worst:.1f} ms; "
          f"over 10 ms: {sum(g > 10 for g in gaps)}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
