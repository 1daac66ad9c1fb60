"""Replay a platform path as the signed beacon, through the real bridge, faster than real time,
and score platform predictors on the fixes it accepted.

The beacon (:class:`sim.beacon.SimBeacon`) sends over a UDP socket on 127.0.0.1 to a
:class:`~flightctl.beacon.bridge.BeaconBridge`; both run on a virtual clock that advances only
once the bridge has read every datagram sent so far, so a 514 s drive replays in seconds with
the timing the bridge would have seen live. Scoring: after fusing each fix measured at t, the
predictor's position at t + h is compared with the path's truth (horizontal error), split into
turning (|turn rate| >= ``TURNING_RADPS`` and speed >= ``MIN_SPEED_MPS`` at t + h) and straight.
"""

from __future__ import annotations

import math
import secrets
import socket
import time
from collections.abc import Callable
from typing import Any

import numpy as np

from flightctl.beacon.bridge import BeaconBridge, BeaconFix, BridgeConfig
from flightctl.estimation.cv import ConstantVelocityPredictor
from flightctl.estimation.turn import TurnFilterConfig, TurnPredictor
from sim.beacon import SimBeacon

TURNING_RADPS = 0.1
MIN_SPEED_MPS = 1.0
HORIZONS_S = (0.05, 0.1, 0.5)


class _VirtualClock:
    def __init__(self) -> None:
        self.t = 0.0

    def __call__(self) -> float:
        return self.t


def replay_through_bridge(path: Any, duration_s: float, beacon_cfg: Any,
                          progress: Callable[[float], None] | None = None) -> list[BeaconFix]:
    """Every fix the bridge accepted while the beacon replayed ``path`` for ``duration_s``."""
    key = secrets.token_bytes(32)
    clock = _VirtualClock()
    fixes: list[BeaconFix] = []
    with BeaconBridge(BridgeConfig("udpin:127.0.0.1:0", key, latency_s=beacon_cfg.latency_s,
                                   heartbeat_hz=0.0), clock=clock) as bridge:
        beacon = SimBeacon(beacon_cfg, lambda t: (path.sample(t).pos, path.sample(t).vel),
                           bridge.address, key)
        with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as sock:
            t = 0.0
            while t <= duration_s + beacon_cfg.latency_s + 0.1:
                clock.t = t
                nxt = beacon.service(t, sock, measure=t <= duration_s)
                deadline = time.monotonic() + 2.0
                while bridge.stats()["datagrams"] < beacon.frames_out and \
                        time.monotonic() < deadline:
                    time.sleep(0.0002)
                while not bridge.fixes.empty():
                    fixes.append(bridge.fixes.get_nowait())
                if progress is not None:
                    progress(t)
                t = max(t + 1e-4, nxt)
    return fixes


def _turn_rate(path: Any, t: float) -> tuple[float, float]:
    s = path.sample(t)
    v2 = float(s.vel[0] ** 2 + s.vel[1] ** 2)
    if v2 < 1e-6:
        return 0.0, 0.0
    return float((s.vel[0] * s.acc[1] - s.vel[1] * s.acc[0]) / v2), math.sqrt(v2)


def score_predictors(path: Any, fixes: list[BeaconFix], sigma_h_m: float, sigma_v_m: float,
                     sigma_vel_mps: float) -> dict[str, Any]:
    """rms / p95 horizontal prediction error per model and horizon, all / turning / straight."""
    models: dict[str, Any] = {
        "cv": ConstantVelocityPredictor(sigma_h_m, sigma_vel_mps, vertical_sigma_m=sigma_v_m),
        "turn": TurnPredictor(TurnFilterConfig.road(sigma_h_m, sigma_v_m, sigma_vel_mps)),
    }
    errors: dict[str, dict[float, list[tuple[float, bool]]]] = {
        m: {h: [] for h in HORIZONS_S} for m in models}
    t0 = fixes[0].t_s if fixes else 0.0
    for f in fixes:
        t = f.t_s - t0
        for name, est in models.items():
            if not est.update(t, np.asarray(f.pos), np.asarray(f.vel)) or t < 5.0:
                continue
            for h in HORIZONS_S:
                steps = round(h / 0.01)
                pos, _, _ = est.predict(t, steps, 0.01)
                truth = path.sample(t + h).pos
                w, speed = _turn_rate(path, t + h)
                turning = abs(w) >= TURNING_RADPS and speed >= MIN_SPEED_MPS
                errors[name][h].append((float(np.hypot(*(pos[-1, :2] - truth[:2]))), turning))
    out: dict[str, Any] = {"fixes": len(fixes), "horizons_s": list(HORIZONS_S), "models": {}}
    for name in models:
        per: dict[str, Any] = {}
        for h in HORIZONS_S:
            e = np.array([x for x, _ in errors[name][h]])
            turn = np.array([x for x, tr in errors[name][h] if tr])
            straight = np.array([x for x, tr in errors[name][h] if not tr])
            per[str(h)] = {
                sel: {"rms_m": float(np.sqrt(np.mean(v ** 2))) if v.size else None,
                      "p95_m": float(np.percentile(v, 95)) if v.size else None, "n": int(v.size)}
                for sel, v in (("all", e), ("turning", turn), ("straight", straight))}
        out["models"][name] = per
    out["rejected_by_gate"] = {n: m.rejected for n, m in models.items()}
    return out
