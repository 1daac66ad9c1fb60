"""What every fuzz target shares: the hypothesis settings and the hang guard."""

from __future__ import annotations

import contextlib
import os
import signal
from collections.abc import Iterator

from hypothesis import HealthCheck, settings

EXAMPLES = int(os.environ.get("FLIGHTCTL_FUZZ_EXAMPLES", "500"))
"""Cases per file, frame and datagram fuzz target (the CLI fuzzer runs its own 2000):
FLIGHTCTL_FUZZ_EXAMPLES=5000 make test searches deeper than the suite's time budget allows."""
# derandomized and without a database: every CI run tries the same cases
FUZZ = settings(max_examples=EXAMPLES, deadline=None, derandomize=True, database=None,
                suppress_health_check=[HealthCheck.too_slow, HealthCheck.data_too_large])


@contextlib.contextmanager
def time_limit(seconds: float, what: str) -> Iterator[None]:
    """A hang fails the example instead of blocking the run (SIGALRM, main thread)."""
    def on_alarm(signum: int, frame: object) -> None:
        raise AssertionError(f"{what} did not return within {seconds} s (hang)")

    old = signal.signal(signal.SIGALRM, on_alarm)
    signal.setitimer(signal.ITIMER_REAL, seconds)
    try:
        yield
    finally:
        signal.setitimer(signal.ITIMER_REAL, 0)
        signal.signal(signal.SIGALRM, old)
