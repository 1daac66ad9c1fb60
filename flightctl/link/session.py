"""Open a cflib ``Crazyflie`` for parameter work, with a deadline.

cflib's ``open_link`` (and ``SyncCrazyflie``) wait without a timeout; this waits for
``fully_connected`` (TOCs fetched, every parameter value read once) for at most
``timeout_s`` and raises ``LinkError`` (the flight link's error type) otherwise. No log blocks
are started: parameter commands only need the param port.
"""

from __future__ import annotations

import logging
import threading
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path

import cflib.crtp
from cflib.crazyflie import Crazyflie

from flightctl.link.crazyflie import LinkError


def _init_drivers() -> None:
    if not cflib.crtp.CLASSES:  # init_drivers appends to this list on every call
        cflib.crtp.init_drivers()
    # cflib logs link errors with tracebacks; ours is the one-line LinkError
    logging.getLogger("cflib").setLevel(logging.CRITICAL)


def _reason(text: str) -> str:
    """cflib's failure message (first line, and the exception line if it has one)."""
    lines = [line.strip() for line in text.strip().splitlines() if line.strip()]
    if not lines:
        return "unknown error"
    cause = next((line.removeprefix("Exception:") for line in lines[1:]
                  if line.startswith("Exception:")), "")
    return f"{lines[0]} ({cause})" if cause else lines[0]


@contextmanager
def open_crazyflie(uri: str, timeout_s: float = 15.0,
                   cache_dir: str | Path | None = None) -> Iterator[Crazyflie]:
    """``with open_crazyflie("udp://127.0.0.1:1234") as cf: ...``; closes the link on exit.
    ``cache_dir`` is cflib's TOC cache (None: fetch the TOC every time)."""
    if not (uri.startswith("radio://") or uri.startswith("udp://")):
        raise LinkError(f"unsupported URI {uri!r}: use radio://... or udp://...")
    _init_drivers()
    if cache_dir is not None:
        Path(cache_dir).mkdir(parents=True, exist_ok=True)
    cf = Crazyflie(rw_cache=str(cache_dir)) if cache_dir is not None else Crazyflie()
    done = threading.Event()
    failure: list[str] = []

    def failed(_uri: str, msg: str) -> None:
        failure.append(str(msg))
        done.set()

    cf.fully_connected.add_callback(lambda _uri: done.set())
    cf.connection_failed.add_callback(failed)
    try:
        cf.open_link(uri)
        if not done.wait(timeout_s):
            raise LinkError(f"{uri}: not fully connected within {timeout_s:.1f} s (no answer "
                            "to the TOC/param fetch)")
        if failure:
            if "Crazyradio" in failure[0]:
                raise LinkError(f"no Crazyradio found for {uri}: plug in the dongle and check "
                                "its USB permissions (udev rules)")
            raise LinkError(f"{uri}: connection failed: {_reason(failure[0])}")
        yield cf
    finally:
        cf.close_link()
