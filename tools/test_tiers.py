"""Run the whole test suite (``make test``), as two concurrent pytest sessions where the host
allows it.

The suite has two kinds of test: the real-time tier (``-m "sitl or realtime"``: a world
process flown over cflib in real time, sockets and threads at their rates) and everything
else (unit, lock-step, fuzz), which depends on no clock.
The real-time tier mostly waits on the world's clock, so on two or more CPUs the other tier
runs beside it. The worlds and the flight loops run under SCHED_FIFO (as
:class:`flightctl.sitl.Sitl` and ``fly`` ask), and the real-time tier's own process (the tests'
cflib clients) at nice -10, so neither the other tier nor another load on the machine slows
a simulated drone or its client, while the other tier shares the CPU with that load on equal
terms (at nice 10, beside a 2-process load, it would get about a tenth of a core). Where
SCHED_FIFO is refused (no root or CAP_SYS_NICE) or there is one CPU, the suite runs as one
session instead, as it would with ``FLIGHTCTL_TEST_SERIAL=1``.

The real-time tier prints as it runs; the other tier's output goes to
``out/test-logs/not-realtime.log`` and is printed when both have finished. The exit code is the
first non-zero one of the two sessions (pytest's own codes: 5, nothing collected, is a
failure too).

    python tools/test_tiers.py [--serial] [PYTEST ARGS...]
"""

from __future__ import annotations

import argparse
import contextlib
import os
import subprocess
import sys
import time
from pathlib import Path

from flightctl.realtime import realtime_priority
from flightctl.sitl import WORLD_PRIORITY

REPO = Path(__file__).resolve().parents[1]
LOG = REPO / "out" / "test-logs" / "not-realtime.log"
SERIAL_ENV = "FLIGHTCTL_TEST_SERIAL"
REALTIME_TIER_NICE = -10
REALTIME = "sitl or realtime"   # the markers of the raised tier


def concurrent_tiers() -> tuple[bool, str]:
    """Whether the two tiers may run at once here, and why not when they may not."""
    if os.environ.get(SERIAL_ENV) == "1":
        return False, f"{SERIAL_ENV}=1"
    cpus = len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else os.cpu_count()
    if (cpus or 1) < 2:
        return False, "one CPU"
    with realtime_priority(WORLD_PRIORITY) as outcome:
        pass
    if not outcome.applied:
        return False, f"the worlds cannot run under SCHED_FIFO ({outcome.reason})"
    return True, ""


def _raise_priority() -> None:
    with contextlib.suppress(OSError):   # refused: the tier runs at the normal priority
        os.nice(REALTIME_TIER_NICE)


def main(argv: list[str]) -> int:
    parser = argparse.ArgumentParser(
        prog="tools/test_tiers.py",
        description="The whole test suite: the real-time tier (sitl, realtime) and the rest "
                    "side by side where the worlds get SCHED_FIFO, else one pytest session. "
                    "Other arguments go to pytest.")
    parser.add_argument("--serial", action="store_true",
                        help=f"one pytest session (as {SERIAL_ENV}=1)")
    args, rest = parser.parse_known_args(argv)
    pytest = [sys.executable, "-m", "pytest", "-q", *rest]
    together, why = (False, "--serial") if args.serial else concurrent_tiers()
    if not together:
        print(f"test_tiers: one session ({why})", flush=True)
        return subprocess.call(pytest, cwd=REPO)
    LOG.parent.mkdir(parents=True, exist_ok=True)
    print(f"test_tiers: the real-time tier here (nice {REALTIME_TIER_NICE}), the rest beside "
          f"it (output in {LOG.relative_to(REPO)} and below when done)", flush=True)
    t0 = time.monotonic()
    with LOG.open("w") as log:
        other = subprocess.Popen([*pytest, "-m", f"not ({REALTIME})"], cwd=REPO, stdout=log,
                                 stderr=subprocess.STDOUT)
        try:
            realtime_rc = subprocess.call([*pytest, "-m", REALTIME], cwd=REPO,
                                          preexec_fn=_raise_priority)
            other_rc = other.wait()
        except KeyboardInterrupt:
            other.terminate()
            other.wait()
            raise
    print(f"\n---- the other tier (not {REALTIME}), exit {other_rc} ----", flush=True)
    sys.stdout.write(LOG.read_text())
    print(f"test_tiers: real-time tier exit {realtime_rc}, other tier exit {other_rc}, "
          f"{time.monotonic() - t0:.0f} s in all", flush=True)
    return realtime_rc or other_rc


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
