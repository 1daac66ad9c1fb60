"""Run one fault scenario on the SITL and collect what happened (:class:`Run`).

Per scenario: a signing key, two free loopback UDP ports (the bridge, the world's fault
control), the SITL world as a subprocess (``python -m sim`` with the demo's beacon settings
and the scenario's options), then the ground station as another subprocess
(:mod:`flightctl.faults.station`: the real fly loop over cflib ``udp://`` and the real
pymavlink bridge). After the station exits (or is killed) the world runs ``settle_s`` longer,
is stopped, and its report (touchdowns, supervisor history, faults applied) is kept.
"""

from __future__ import annotations

import json
import math
import signal
import socket
import subprocess
import sys
import time
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from flightctl.beacon.signing import generate_key_file
from flightctl.fly import DEFAULT_PARAMS, DEMO_STATE_NOISE_M, DEMO_WORLD_PRIORITY, world_cpu_args
from flightctl.landing import judge_touchdown
from flightctl.sitl import Sitl

STATION_TIMEOUT_S = 90.0
LOCK_STATES = ("EXCEPT_FREE_FALL", "LOCKED")


def free_udp_port() -> int:
    """A free UDP port on 127.0.0.1 (bound and released; loopback only)."""
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


@dataclass
class Run:
    """Everything one scenario run produced (times on the loop clock unless named _world)."""

    name: str
    returncode: int | None
    result: dict[str, Any] | None
    report: dict[str, Any]
    log_path: Path
    fired: list[dict[str, Any]]
    stderr: str = ""
    wall_s: float = 0.0
    notes: list[str] = field(default_factory=list)

    # ---- the ground station's view ------------------------------------------------------
    @property
    def summary(self) -> dict[str, Any]:
        return (self.result or {}).get("summary") or {}

    @property
    def events(self) -> list[dict[str, Any]]:
        return (self.result or {}).get("events") or []

    @property
    def final_phase(self) -> str:
        return str(self.summary.get("final_phase", "none"))

    @property
    def phases(self) -> list[str]:
        return [p["name"] for p in self.summary.get("phases", [])]

    @property
    def safety(self) -> list[dict[str, Any]]:
        return [e for e in self.events if e["kind"] == "safety"]

    def reasons(self, after_s: float = -math.inf) -> list[str]:
        """Safety reasons raised (not cleared) at or after ``after_s``, in order."""
        return [e["reason"] for e in self.safety
                if e["t_s"] >= after_s and not e["reason"].endswith("_cleared")]

    def first(self, prefixes: Sequence[str], after_s: float = -math.inf) -> float | None:
        """Loop time of the first safety event whose reason starts with one of ``prefixes``."""
        for e in self.safety:
            if e["t_s"] >= after_s and e["reason"].startswith(tuple(prefixes)):
                return float(e["t_s"])
        return None

    def first_reason(self, after_s: float = -math.inf) -> str:
        """The first safety reason raised at or after ``after_s`` ('' if none)."""
        found = self.reasons(after_s)
        return found[0] if found else ""

    def kinds(self, kind: str) -> list[dict[str, Any]]:
        return [e for e in self.events if e["kind"] == kind]

    @property
    def fired_t(self) -> float | None:
        """Loop time the first action fired."""
        return float(self.fired[0]["t_s"]) if self.fired else None

    @property
    def bridge(self) -> dict[str, Any]:
        return (self.result or {}).get("bridge") or {}

    @property
    def link(self) -> dict[str, Any]:
        return (self.result or {}).get("link") or {}

    # ---- the world's ground truth -----------------------------------------------------
    @property
    def estop(self) -> str | None:
        return self.report.get("estop")

    @property
    def supervisor_history(self) -> list[tuple[float, str]]:
        return [(float(t), str(s)) for t, s in self.report.get("supervisor_history", [])]

    @property
    def world_faults(self) -> list[dict[str, Any]]:
        return list(self.report.get("faults", []))

    def locks(self) -> list[float]:
        """World times the watchdog lock (ExceptFreeFall) or any lock began."""
        return [t for t, s in self.supervisor_history if s in LOCK_STATES]

    def locked_by_us(self) -> bool:
        """The drone was locked and neither the operator's e-stop nor an injected radio
        outage of 2 s or more (the watchdog's own doing) explains it."""
        if self.estop is not None:
            return self.estop not in ("supervisor e-stop", "legacy e-stop")
        long_outages = [(f["start_s"], f["end_s"]) for f in self.world_faults
                        if f["kind"] == "outage" and f["end_s"] - f["start_s"] >= 2.0]
        for t in self.locks():
            if not any(start + 1.9 <= t <= end + 0.3 for start, end in long_outages):
                return True
        return False

    @property
    def touchdown(self) -> dict[str, Any] | None:
        tds = self.report.get("touchdowns") or []
        return tds[0] if tds else None

    @property
    def landed_on_deck(self) -> bool:
        """LANDED, and the ground truth's first touchdown meets the landing definition."""
        td = self.touchdown
        return self.final_phase == "LANDED" and td is not None and \
            bool(judge_touchdown(td)["success"])

    @property
    def came_down(self) -> str:
        """'deck', 'floor', or 'air' from the first touchdown record."""
        td = self.touchdown
        return str(td.get("surface", "?")) if td else "air"

    def world_time(self, monotonic_s: float) -> float | None:
        epoch = self.report.get("epoch_monotonic_s")
        return monotonic_s - float(epoch) if epoch is not None else None


def sitl_args(key_path: Path, bridge_port: int, control_port: int,
              extra: Sequence[str] = ()) -> list[str]:
    """The demo's world: line path at 1 m/s, 100 Hz signed FOLLOW_TARGET beacon, 5 mm, 20 ms,
    the demo's onboard-estimate noise and scheduling. Noiseless, a drone resting on the floor
    sent bit-identical telemetry, judged frozen at takeoff, and some runs landed in place before
    the fault could fire; normally scheduled on a slow machine, the world's telemetry came late
    enough to push a fault's detection past the 100 ms bound (about one run in three each)."""
    return ["--scenario", "line", "--speed", "1.0", "--seed", "0",
            "--beacon", f"127.0.0.1:{bridge_port}", "--beacon-key-file", str(key_path),
            "--beacon-rate", "100", "--beacon-noise", "0.005", "--beacon-vel-noise", "0",
            "--beacon-follow-target", "--beacon-latency-ms", "20",
            "--params", str(DEFAULT_PARAMS), "--state-noise", str(DEMO_STATE_NOISE_M),
            "--realtime", str(DEMO_WORLD_PRIORITY), *world_cpu_args(None),
            "--fault-control", f"127.0.0.1:{control_port}", *extra]


def run_scenario(name: str, out_dir: Path, world_args: Sequence[str] = (),
                 actions: Sequence[dict[str, Any]] = (), compute: dict[str, Any] | None = None,
                 settle_s: float = 1.2, max_duration_s: float = 30.0) -> Run:
    """Fly one scenario (module docstring) and return its :class:`Run`."""
    out = out_dir / name
    out.mkdir(parents=True, exist_ok=True)
    for stale in ("result.json", "fired.json"):
        (out / stale).unlink(missing_ok=True)
    key = generate_key_file(out / "beacon.key", overwrite=True)
    bridge_port, control_port = free_udp_port(), free_udp_port()
    log_path = out / "flight.mcap"
    spec = {"name": name, "out_dir": str(out), "bridge_port": bridge_port, "key_file": str(key),
            "control": ["127.0.0.1", control_port], "actions": list(actions),
            "compute": compute, "log_path": str(log_path),
            "result_path": str(out / "result.json"), "max_duration_s": max_duration_s}
    t0 = time.monotonic()
    rc: int | None = None
    stderr = ""
    with Sitl(sitl_args(key, bridge_port, control_port, world_args)) as world:
        spec["uri"] = world.uri
        (out / "spec.json").write_text(json.dumps(spec, indent=2))
        proc = subprocess.Popen([sys.executable, "-m", "flightctl.faults.station",
                                 str(out / "spec.json")], stdout=subprocess.PIPE,
                                stderr=subprocess.PIPE, text=True)
        try:
            _, stderr = proc.communicate(timeout=STATION_TIMEOUT_S)
        except subprocess.TimeoutExpired:
            proc.send_signal(signal.SIGINT)
            try:
                _, stderr = proc.communicate(timeout=10)
            except subprocess.TimeoutExpired:
                proc.kill()
                _, stderr = proc.communicate()
            stderr = "station timed out\n" + stderr
        rc = proc.returncode
        time.sleep(settle_s)  # the world judges "stayed on the deck"; the watchdog acts
    report = world.report or {}
    (out / "report.json").write_text(json.dumps(report, indent=2))
    (out / "station.stderr").write_text(stderr)
    result_path = out / "result.json"
    result = json.loads(result_path.read_text()) if result_path.exists() else None
    fired_path = out / "fired.json"
    fired = (result or {}).get("fired") or \
        (json.loads(fired_path.read_text()) if fired_path.exists() else [])
    return Run(name, rc, result, report, log_path, fired, stderr[-4000:],
               time.monotonic() - t0)
