"""``flightctl params pull|push|diff|verify --uri URI FILE``.

Exit status: 0 done (``diff`` also when it printed differences, as ``git diff`` does);
1 ``verify`` found a mismatch, or the vehicle could not be reached or refused a request;
2 the file is malformed or does not fit the vehicle's TOC (one line naming the file and the
entry, no traceback). The file is checked before connecting, and against the TOC before
anything is written. See ``flightctl.link.params`` for what each action compares and writes.
"""

from __future__ import annotations

import argparse
import sys
from collections.abc import Callable
from pathlib import Path
from typing import TYPE_CHECKING

from flightctl.errors import ConfigError
from flightctl.link.options import add_connection_options, cache_dir

if TYPE_CHECKING:  # cflib is imported when an action runs, not when the CLI is built
    from cflib.crazyflie import Crazyflie

    from flightctl.link.params import Difference
    from flightctl.params.file import ParamFile

EXIT_OK, EXIT_MISMATCH, EXIT_LINK, EXIT_USAGE = 0, 1, 1, 2

"""cflib's TOC cache, the one ``fly`` uses: a second connect to the same firmware is fast."""

_HELP = {
    "pull": "write the persistent state of every persistent param on the vehicle to FILE",
    "push": "set and store the values in FILE on the vehicle (is_stored: false clears)",
    "diff": "print how the vehicle differs from FILE (exit 0 either way)",
    "verify": "list mismatches between FILE and the vehicle; exit 1 on any",
}


def register(subparsers: argparse._SubParsersAction[argparse.ArgumentParser]
             ) -> argparse.ArgumentParser:
    """Add the ``params`` subcommand to a CLI's subparsers; it dispatches through
    ``set_defaults(func=run)``. Returns the ``params`` parser."""
    parser = subparsers.add_parser(
        "params", help="pull, push, diff or verify a firmware param file (cflib YAML)",
        description="Firmware param files: cflib's persistent_param_state YAML (version '1').")
    actions = parser.add_subparsers(dest="params_action", required=True, metavar="ACTION")
    for name, text in _HELP.items():
        a = actions.add_parser(name, help=text, description=text)
        a.add_argument("--uri", required=True, help="radio://... or udp://HOST:PORT")
        a.add_argument("file", metavar="FILE", help="persistent_param_state YAML file")
        add_connection_options(a)
        if name == "pull":
            a.add_argument("--stored-only", action="store_true",
                           help="write only the params stored on the vehicle")
        if name in ("diff", "verify"):
            a.add_argument("--listed-only", action="store_true",
                           help="skip the check for params stored on the vehicle but not in "
                                "FILE")
    parser.set_defaults(func=run)
    return parser


def run(args: argparse.Namespace) -> int:
    """Run one ``params`` action from parsed arguments; returns the exit status."""
    from flightctl.link.crazyflie import LinkError
    from flightctl.link.session import open_crazyflie
    from flightctl.params.file import load_param_file

    action = _ACTIONS[args.params_action]
    cache = cache_dir(args)
    try:
        pf = None if args.params_action == "pull" else load_param_file(args.file)
        with open_crazyflie(args.uri, args.timeout, cache) as cf:
            return action(cf, args, pf)
    except ConfigError as exc:
        print(f"flightctl: error: {exc}", file=sys.stderr)
        return EXIT_USAGE
    except LinkError as exc:
        print(f"flightctl: error: {exc}", file=sys.stderr)
        return EXIT_LINK


def _pull(cf: Crazyflie, args: argparse.Namespace, _: ParamFile | None) -> int:
    from flightctl.link import params as ops

    states = ops.pull(cf, args.file, stored_only=args.stored_only)
    stored = sum(1 for s in states.values() if s.is_stored)
    print(f"{args.file}: wrote {len(states)} persistent params from {args.uri} "
          f"({stored} stored)")
    return EXIT_OK


def _push(cf: Crazyflie, args: argparse.Namespace, pf: ParamFile | None) -> int:
    from flightctl.link import params as ops

    assert pf is not None
    for line in ops.push(cf, pf):
        print(line)
    print(f"{args.file}: pushed {len(pf.entries)} params to {args.uri}")
    return EXIT_OK


def _diff(cf: Crazyflie, args: argparse.Namespace, pf: ParamFile | None) -> int:
    from flightctl.link import params as ops

    assert pf is not None
    diffs = ops.compare(cf, pf, include_unlisted=not args.listed_only)
    for line in format_diff(diffs, args.file, args.uri):
        print(line)
    return EXIT_OK


def _verify(cf: Crazyflie, args: argparse.Namespace, pf: ParamFile | None) -> int:
    from flightctl.link import params as ops

    assert pf is not None
    diffs = ops.compare(cf, pf, include_unlisted=not args.listed_only)
    for d in diffs:
        print(d.describe())
    if diffs:
        print(f"{args.file}: {len(diffs)} mismatch(es) with {args.uri}", file=sys.stderr)
        return EXIT_MISMATCH
    print(f"{args.file}: {len(pf.entries)} params verified on {args.uri}")
    return EXIT_OK


_ACTIONS: dict[str, Callable[[Crazyflie, argparse.Namespace, ParamFile | None], int]] = {
    "pull": _pull, "push": _push, "diff": _diff, "verify": _verify}


def format_diff(diffs: list[Difference], file_label: str | Path,
                vehicle_label: str) -> list[str]:
    """Differences grouped by param, ``-`` the file's side and ``+`` the vehicle's (empty
    when there are none)."""
    from flightctl.link.params import show_value

    if not diffs:
        return []
    lines = [f"--- {file_label}", f"+++ {vehicle_label}"]
    current = ""
    for d in diffs:
        if d.name != current:
            current = d.name
            lines.append(f" {d.name}:" + (" (not in the file)" if d.field == "unlisted" else ""))
        if d.field == "unlisted":
            lines.append(f"+  stored_value: {d.vehicle}")
            continue
        lines.append(f"-  {d.field}: {show_value(d.file)}")
        lines.append(f"+  {d.field}: {show_value(d.vehicle)}")
    return lines
