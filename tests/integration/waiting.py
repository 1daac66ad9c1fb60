"""Waiting for a background reader (the beacon bridge's thread) to catch up, with a deadline."""

from __future__ import annotations

import time
from collections.abc import Callable


def wait_for(pred: Callable[[], bool], timeout: float = 3.0, poll_s: float = 0.0002) -> None:
    """Return once ``pred()`` holds; fail the test after ``timeout`` seconds."""
    deadline = time.monotonic() + timeout
    while not pred():
        if time.monotonic() > deadline:
            raise AssertionError("timed out waiting for the bridge")
        time.sleep(poll_s)
