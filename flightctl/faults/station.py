"""The ground station of one fault scenario, as its own process:
``python -m flightctl.faults.station SPEC.json``.

It flies the real stack exactly as ``flightctl demo`` does (:func:`flightctl.fly.fly_uri` over
cflib ``udp://``, the signed beacon through the pymavlink bridge), and fires the scenario's
actions when the loop reaches their phase: a JSON fault datagram to the SITL world's
``--fault-control`` port, or a real signal to itself (SIGINT is the operator's Ctrl-C, SIGKILL
is ``kill -9``). Compute faults go into the loop as a :class:`ComputeFaults`. It writes
``result.json`` (summary, every loop event, bridge and link counters, when each action fired)
and, before a signal, ``fired.json`` (a SIGKILL leaves no result).
"""

from __future__ import annotations

import dataclasses
import json
import os
import signal
import socket
import sys
import time
from pathlib import Path
from typing import Any

from flightctl.beacon.bridge import BeaconBridge, BridgeConfig
from flightctl.beacon.signing import load_key_file
from flightctl.faults.inject import ComputeFaults, FaultWindow
from flightctl.flightconfig import FlightConfig, PlatformModel
from flightctl.fly import DEFAULT_PARAMS, fly_uri
from flightctl.loop import FlightLoop, TickRecord, WallClock
from flightctl.vehicle import load_vehicle

BEACON_NOISE_M = 0.005
BEACON_LATENCY_MS = 20.0


def compute_faults(spec: dict[str, Any] | None) -> ComputeFaults | None:
    """A :class:`ComputeFaults` from its JSON form (None: no compute faults)."""
    if not spec:
        return None

    def window(key: str) -> FaultWindow | None:
        w = spec.get(key)
        return FaultWindow(w["phase"], float(w.get("delay_s", 0.0)),
                           float(w.get("duration_s", 0.5))) if w else None

    return ComputeFaults(solver_fail=window("solver_fail"),
                         raise_in_stage=window("raise_in_stage"), hog=window("hog"),
                         hog_ms=float(spec.get("hog_ms", 15.0)))


class Actions:
    """Fires each action once, at the first tick ``delay_s`` after its phase was entered."""

    def __init__(self, spec: dict[str, Any], out: Path) -> None:
        self.pending: list[dict[str, Any]] = list(spec.get("actions", []))
        self.control = tuple(spec["control"]) if spec.get("control") else None
        self.out = out
        self.entered: dict[str, float] = {}
        self.fired: list[dict[str, Any]] = []
        self.loop: FlightLoop | None = None
        self._sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)

    def on_tick(self, rec: TickRecord) -> None:
        self.entered.setdefault(rec.phase, rec.t)
        for action in list(self.pending):
            since = self.entered.get(action["phase"])
            if since is not None and rec.t - since >= float(action.get("delay_s", 0.0)):
                self.pending.remove(action)
                self._fire(action, rec.t)

    def _fire(self, action: dict[str, Any], t: float) -> None:
        record = {"t_s": t, "monotonic_s": time.monotonic(), **action}
        self.fired.append(record)
        if self.loop is not None:
            self.loop.event(t, "fault_injected", {k: v for k, v in action.items()
                                                  if k not in ("t_s", "monotonic_s")})
        if action["type"] == "sitl" and self.control is not None:
            self._sock.sendto(json.dumps(action["fault"]).encode(), self.control)
        elif action["type"] == "signal":
            path = self.out / "fired.json"
            with open(path, "w") as f:
                json.dump(self.fired, f)
                f.flush()
                os.fsync(f.fileno())
            os.kill(os.getpid(), getattr(signal, action["signal"]))


def run(spec: dict[str, Any]) -> dict[str, Any]:
    """Fly the scenario described by ``spec`` (see the runner) and return the result."""
    out = Path(spec["out_dir"])
    vehicle = load_vehicle()
    cfg = FlightConfig().with_(platform_model=PlatformModel.JERK,
                               platform_sigma_m=BEACON_NOISE_M,
                               platform_sigma_mps=BEACON_NOISE_M,
                               max_duration_s=float(spec.get("max_duration_s", 30.0)))
    clock = WallClock()
    bridge = BeaconBridge(BridgeConfig(f"udpin:127.0.0.1:{spec['bridge_port']}",
                                       load_key_file(spec["key_file"]),
                                       latency_s=BEACON_LATENCY_MS / 1e3),
                          lambda m: m - clock.t0)
    events: list[dict[str, Any]] = []
    actions = Actions(spec, out)
    faults = compute_faults(spec.get("compute"))

    def on_loop(loop: FlightLoop) -> None:
        event, record = loop.event, loop.record

        def capture(t: float, kind: str, data: dict[str, Any]) -> None:
            events.append({"t_s": round(t, 4), "kind": kind, **data})
            event(t, kind, data)

        def tick(rec: TickRecord) -> None:
            record(rec)
            actions.on_tick(rec)

        loop.event, loop.record = capture, tick
        loop.faults = faults
        actions.loop = loop

    with bridge:
        loop, summary = fly_uri(spec["uri"], bridge, clock, cfg, vehicle, spec["log_path"],
                                {"mode": "sitl", "fault_scenario": spec["name"]},
                                params_file=DEFAULT_PARAMS, on_loop=on_loop)
    link = getattr(loop.io, "link", None)
    link_stats = dataclasses.asdict(link.stats) if link is not None else {}
    last_rx = getattr(link, "_last_state_rx", None)
    return {"summary": summary, "events": events, "bridge": bridge.stats(),
            "link": link_stats, "fired": actions.fired,
            "last_state_rx_s": last_rx - clock.t0 if last_rx is not None else None,
            "clock_t0_monotonic_s": clock.t0, "stage_failures": loop.stage_failures,
            "compute_counts": faults.counts if faults is not None else {}}


def main(argv: list[str] | None = None) -> int:
    args = sys.argv[1:] if argv is None else argv
    spec = json.loads(Path(args[0]).read_text())
    result = run(spec)
    Path(spec["result_path"]).write_text(json.dumps(result, default=str))
    return 0


if __name__ == "__main__":
    sys.exit(main())
