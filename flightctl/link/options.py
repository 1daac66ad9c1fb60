"""Connection options shared by the commands that talk to a Crazyflie (no cflib import, so
building the CLI stays cheap)."""

from __future__ import annotations

import argparse
from pathlib import Path

# cflib caches a TOC by its CRC: the second connect to the same firmware skips the fetch.
TOC_CACHE_DIR = Path.home() / ".cache" / "flightctl" / "cflib-toc"


def add_connection_options(p: argparse.ArgumentParser) -> None:
    """``--timeout S``, ``--cache DIR`` and ``--no-cache``."""
    p.add_argument("--timeout", type=float, default=15.0, metavar="S",
                   help="connect deadline per attempt [s] (default 15)")
    p.add_argument("--cache", default=str(TOC_CACHE_DIR), metavar="DIR",
                   help="cflib TOC cache directory (default %(default)s)")
    p.add_argument("--no-cache", action="store_true", help="fetch the TOC, cache nothing")


def cache_dir(args: argparse.Namespace) -> str | None:
    """The cache directory the options ask for (None: no cache)."""
    return None if args.no_cache else str(args.cache)
