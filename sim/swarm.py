"""``python -m sim --count N``: N worlds at once, for swarm scripts (cflib's ``Swarm``).

Each world is a ``python -m sim`` process of its own (one Crazyflie, its physics at 1 kHz on
its own clock) on port BASE + i (BASE 19850 by default: cflib's and cfclient's UDP scan looks
at 19850-19859), with seed SEED + i. Two layouts:

- separate platforms (default): every world is a copy of the one asked for, its own deck;
- ``--shared-platform``: one platform, the same in every world (the same scenario and seed,
  the worlds' clocks started together), the drones started ``--spacing`` apart across its
  path: drone i at start + (0, i s). Only world 0 runs the platform's beacon.

The drones do not see each other (no collisions, no downwash). The worlds start their
clocks on one signal once all are bound, so their platforms move in step to within a
millisecond. SIGINT or SIGTERM stops them all; each prints its own exit line, prefixed.
"""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import threading
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass

SCAN_FIRST_PORT, SCAN_PORTS = 19850, 10
MAX_WORLDS = 32
BOUND_TIMEOUT_S = 60.0
READY_PREFIX = "SITL ready on "
BOUND_PREFIX = "SITL bound on "

VALUED = {"--port", "--seed", "--start", "--report", "--truth-log", "--beacon",
          "--fault-control", "--mocap", "--count", "--spacing"}
"""The options whose value the swarm replaces per world (or refuses)."""


@dataclass(frozen=True)
class SwarmLayout:
    count: int
    base_port: int
    seed: int
    start_xy_m: tuple[float, float]
    shared_platform: bool
    spacing_m: float
    report: str | None
    truth_log: str | None
    fault_control: tuple[str, int] | None

    def port(self, i: int) -> int:
        return 0 if self.base_port == 0 else self.base_port + i

    def start(self, i: int) -> tuple[float, float]:
        x, y = self.start_xy_m
        return (x, y + i * self.spacing_m) if self.shared_platform else (x, y)


def _numbered(path: str | None, i: int) -> str | None:
    """``out/report.json`` -> ``out/report-1.json`` for world 1 (world 0 keeps the name)."""
    if path is None or i == 0:
        return path
    root, ext = os.path.splitext(path)
    return f"{root}-{i}{ext}"


def _without(argv: Sequence[str], names: set[str], flags: set[str]) -> list[str]:
    """``argv`` without the options in ``names`` (with their values) and ``flags``."""
    out: list[str] = []
    skip = False
    for a in argv:
        if skip:
            skip = False
            continue
        name = a.split("=", 1)[0]
        if name in flags:
            continue
        if name in names:
            skip = "=" not in a
            continue
        out.append(a)
    return out


def world_argv(argv: Sequence[str], layout: SwarmLayout, i: int) -> list[str]:
    """The ``python -m sim`` arguments of world i."""
    keep_beacon = layout.shared_platform and i == 0
    names = VALUED - ({"--beacon"} if keep_beacon else set())
    args = _without(argv, names, {"--shared-platform"})
    x, y = layout.start(i)
    args += ["--port", str(layout.port(i)), "--seed", str(layout.seed + i),
             "--start", f"{x!r},{y!r}", "--wait-for-go", "--exit-with-parent"]
    for flag, path in (("--report", layout.report), ("--truth-log", layout.truth_log)):
        numbered = _numbered(path, i)
        if numbered is not None:
            args += [flag, numbered]
    if layout.fault_control is not None:
        host, port = layout.fault_control
        args += ["--fault-control", f"{host}:{port + i}"]
    return args


class _World:
    def __init__(self, i: int, argv: list[str]) -> None:
        self.i = i
        self.proc = subprocess.Popen([sys.executable, "-m", "sim", *argv],
                                     stdin=subprocess.PIPE, stdout=subprocess.PIPE,
                                     text=True, bufsize=1)
        self.uri: str | None = None
        self.bound = threading.Event()
        self.reader = threading.Thread(target=self._read, daemon=True)
        self.reader.start()

    def _read(self) -> None:
        assert self.proc.stdout is not None
        for line in self.proc.stdout:
            line = line.rstrip("\n")
            if line.startswith(BOUND_PREFIX):
                self.uri = line[len(BOUND_PREFIX):].split()[0]
                self.bound.set()
                continue
            print(f"[world {self.i}] {line}", flush=True)
        self.bound.set()   # it ended before binding: the waiter sees uri None

    def go(self) -> None:
        assert self.proc.stdin is not None
        self.proc.stdin.write("go\n")
        self.proc.stdin.flush()


def run_swarm(argv: Sequence[str], layout: SwarmLayout) -> int:
    """Start the worlds, start their clocks together, wait for them all; 0 when every world
    exited cleanly, else the first failing code."""
    if layout.base_port and layout.base_port + layout.count - 1 > 65535:
        print(f"sim: error: --port {layout.base_port} with --count {layout.count} runs past "
              f"port 65535", file=sys.stderr)
        return 2
    worlds = [_World(i, world_argv(argv, layout, i)) for i in range(layout.count)]

    def stop(*_: object) -> None:
        for w in worlds:
            if w.proc.poll() is None:
                w.proc.send_signal(signal.SIGINT)

    signal.signal(signal.SIGINT, stop)
    signal.signal(signal.SIGTERM, stop)
    if "--exit-with-parent" in argv:
        parent = os.getppid()
        threading.Thread(target=_stop_when_orphaned, args=(parent, stop), daemon=True).start()
    deadline = time.monotonic() + BOUND_TIMEOUT_S
    for w in worlds:
        w.bound.wait(max(0.0, deadline - time.monotonic()))
    failed = [w for w in worlds if w.uri is None]
    if failed:
        stop()
        for w in worlds:
            w.proc.wait()
        codes = [w.proc.returncode for w in failed]
        print(f"sim: error: world {failed[0].i} did not start (exit {codes[0]})",
              file=sys.stderr)
        return next((c for c in codes if c), 1)
    for w in worlds:
        w.go()
    for w in worlds:
        print(f"{READY_PREFIX}{w.uri} (world {w.i} of {layout.count})", flush=True)
    outside = [w.uri for w in worlds if w.uri and not _in_scan_range(w.uri)]
    if outside:
        print(f"sim: note: {len(outside)} world(s) outside the UDP scan range "
              f"{SCAN_FIRST_PORT}-{SCAN_FIRST_PORT + SCAN_PORTS - 1} (cfclient's scan will not "
              f"list them; connect by URI)", file=sys.stderr, flush=True)
    code = 0
    for w in worlds:
        rc = w.proc.wait()
        w.reader.join(1.0)
        code = code or rc
    return code


def _stop_when_orphaned(parent: int, stop: Callable[[], None]) -> None:
    while os.getppid() == parent:
        time.sleep(0.5)
    stop()


def _in_scan_range(uri: str) -> bool:
    port = int(uri.rsplit(":", 1)[1])
    return SCAN_FIRST_PORT <= port < SCAN_FIRST_PORT + SCAN_PORTS
