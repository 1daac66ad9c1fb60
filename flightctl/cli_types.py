"""Argument types and the parser every command line of the project uses: a bad value is one
line naming the flag and the allowed range, exit 2, before any socket opens or file is written.

    flightctl model: error: argument --ts: must be a finite number in (0, 1], got 'nan'
"""

from __future__ import annotations

import argparse
import math
import os
import re
import sys
from collections.abc import Callable
from typing import Any, NoReturn


def one_line(text: str) -> str:
    """``text`` with every unprintable character escaped: an error stays one line whatever
    file name or value it quotes."""
    return "".join(c if c.isprintable() else repr(c)[1:-1] for c in text)


_NUMBER = r"[-+]?(?:\d+\.?\d*|\.\d+)(?:[eE][-+]?\d+)?"
NEGATIVE_VALUE = re.compile(rf"^-(?:\d+\.?\d*|\.\d+)(?:[eE][-+]?\d+)?(?:,{_NUMBER})*$")
"""A value, not an option: a negative number or a comma list that starts with one
(``--origin -35.36,149.16,584``); argparse alone takes only a lone negative number so."""


class OneLineParser(argparse.ArgumentParser):
    """An ArgumentParser whose errors are one line (``PROG: error: MESSAGE``) and exit 2; the
    usage stays in ``--help``. A negative number or comma list after an option is its value
    (:data:`NEGATIVE_VALUE`), written with a space or an ``=``."""

    def __init__(self, *args: Any, **kwargs: Any) -> None:
        super().__init__(*args, **kwargs)
        self._negative_number_matcher = NEGATIVE_VALUE

    def error(self, message: str) -> NoReturn:
        self.exit(2, f"{self.prog}: error: {one_line(message)}\n")


def _bounds(lo: float | None, hi: float | None, lo_open: bool, hi_open: bool) -> str:
    left = "(" if lo_open or lo is None else "["
    right = ")" if hi_open or hi is None else "]"
    a = "-inf" if lo is None else (str(lo) if isinstance(lo, int) else f"{lo:g}")
    b = "inf" if hi is None else (str(hi) if isinstance(hi, int) else f"{hi:g}")
    return f"{left}{a}, {b}{right}"


def _ranged(convert: Callable[[str], Any], what: str, lo: float | None, hi: float | None,
            lo_open: bool, hi_open: bool) -> Callable[[str], Any]:
    """An argparse type: ``convert(text)``, finite and within the bounds, else one message."""
    message = f"must be {what} in {_bounds(lo, hi, lo_open, hi_open)}"

    def parse(text: str) -> Any:
        try:
            v = convert(text)
        except ValueError:
            v = None
        ok = v is not None and math.isfinite(v) \
            and (lo is None or (v > lo if lo_open else v >= lo)) \
            and (hi is None or (v < hi if hi_open else v <= hi))
        if not ok:
            raise argparse.ArgumentTypeError(f"{message}, got {text!r}")
        return v
    return parse


def number(lo: float | None = None, hi: float | None = None, lo_open: bool = False,
           hi_open: bool = False) -> Callable[[str], float]:
    """A finite float within the bounds (None: unbounded on that side)."""
    return _ranged(float, "a finite number", lo, hi, lo_open, hi_open)


def integer(lo: int | None = None, hi: int | None = None) -> Callable[[str], int]:
    """An integer within [lo, hi]."""
    return _ranged(int, "an integer", lo, hi, False, False)


def finite_vector(n: int, limit: float = 1e3) -> Callable[[str], tuple[float, ...]]:
    """``n`` comma-separated finite numbers, each within +-limit."""
    def parse(text: str) -> tuple[float, ...]:
        parts = text.split(",")
        try:
            values = tuple(float(p) for p in parts)
        except ValueError:
            values = ()
        if len(values) != n or not all(math.isfinite(v) and abs(v) <= limit for v in values):
            raise argparse.ArgumentTypeError(
                f"must be {n} comma-separated finite numbers within +-{limit:g}, got {text!r}")
        return values
    return parse


def uri(text: str) -> str:
    """A Crazyflie link URI cflib opens: radio://, udp:// or usb://."""
    if not text.startswith(("radio://", "udp://", "usb://")) or text.endswith("://"):
        raise argparse.ArgumentTypeError(
            f"must be a link URI (radio://0/80/2M/E7E7E7E7E7, udp://HOST:PORT, usb://0), "
            f"got {text!r}")
    return text


def quiet_broken_pipe(main: Callable[[], int]) -> int:
    """Run ``main``; output piped into a reader that closed early (``| head``) ends quietly."""
    try:
        return main()
    except BrokenPipeError:
        # Point stdout at /dev/null so the interpreter's final flush does not raise again.
        devnull = os.open(os.devnull, os.O_WRONLY)
        os.dup2(devnull, sys.stdout.fileno())
        return 0
