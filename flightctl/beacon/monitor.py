"""``flightctl beacon monitor``: print every accepted beacon fix, then the accept/reject counts.

With ``--json`` each accepted fix is one line ``{"t", "e", "n", "u", "ve", "vn", "vu", "fix",
"sysid"}`` (t: measurement time [s] since the monitor started; ENU metres and m/s at the
origin) and the last line is ``{"stats": {"accepted": N, "rejected": {reason: N}, "ignored":
{reason: N}, "streams": {message: {"asked_hz", "rate_hz", "state"}}, "reboots": N,
"landing_ok": bool, "fix_quality": str}}``; without it the counts are followed by the source's
streams and fix quality and what each rejection means.
"""

from __future__ import annotations

import json
import queue
import signal
import sys
import time
from typing import Any, TextIO

from flightctl.beacon.bridge import REJECTION_HINTS, BeaconBridge, BeaconFix, BridgeConfig


class _StopRequestedError(Exception):
    pass


def _raise_stop(*_: Any) -> None:
    raise _StopRequestedError


def fix_record(fix: BeaconFix, t0: float) -> dict[str, Any]:
    e, n, u = fix.pos
    ve, vn, vu = fix.vel
    return {"t": round(fix.t_s - t0, 4), "e": round(e, 4), "n": round(n, 4), "u": round(u, 4),
            "ve": round(ve, 3), "vn": round(vn, 3), "vu": round(vu, 3), "fix": fix.fix_type,
            "sysid": fix.sysid}


def source_line(stats: dict[str, Any]) -> str:
    """One line on the platform source: each requested stream's measured rate against the
    asked one, and the newest fix's quality."""
    streams = stats.get("streams") or {}
    rates = ", ".join(f"{name} {s['rate_hz']:.1f} Hz (asked {s['asked_hz']:g}, {s['state']})"
                      for name, s in streams.items()) or "nothing asked (not an autopilot)"
    quality = stats.get("fix_quality")
    landing = "no fix yet" if quality is None else \
        f"fix {quality}: {'landing grade' if stats.get('landing_ok') else 'not landing grade'}"
    return f"platform source: {stats.get('accepted', 0)} fixes; {landing}; streams: {rates}"


def settled_stats(bridge: BeaconBridge, timeout_s: float = 5.0) -> dict[str, Any]:
    """The bridge's stats once the source is settled: a fix accepted and every requested
    stream at 80 % of its asked rate or refused for good (``timeout_s`` at most)."""
    deadline = time.monotonic() + timeout_s
    while True:
        s = bridge.stats()
        streams = s["streams"].values()
        settled = s["accepted"] and all(v["rate_hz"] >= 0.8 * v["asked_hz"] for v in streams)
        if settled or time.monotonic() >= deadline:
            return s
        time.sleep(0.1)


def rejection_lines(rejected: dict[str, int]) -> list[str]:
    """Per rejection reason seen: its count and what it means at the bench."""
    return [f"  {reason} {n}: {REJECTION_HINTS.get(reason, '')}".rstrip(": ")
            for reason, n in rejected.items()]


def run_monitor(cfg: BridgeConfig, count: int | None = None, duration_s: float | None = None,
                as_json: bool = False, out: TextIO = sys.stdout, ready: TextIO = sys.stderr
                ) -> dict[str, Any]:
    """Listen until ``count`` fixes, ``duration_s`` seconds or SIGINT/SIGTERM; return stats."""
    t0 = time.monotonic()
    previous = signal.signal(signal.SIGTERM, _raise_stop)
    shown = 0
    bridge = BeaconBridge(cfg)
    host, port = bridge.address
    print(f"beacon monitor listening on {host}:{port}"
          f"{' (INSECURE: unsigned accepted)' if cfg.insecure else ''}", file=ready, flush=True)
    try:
        with bridge:
            while (count is None or shown < count) and \
                    (duration_s is None or time.monotonic() - t0 < duration_s):
                try:
                    fix = bridge.fixes.get(timeout=0.1)
                except queue.Empty:
                    continue
                shown += 1
                rec = fix_record(fix, t0)
                if as_json:
                    print(json.dumps(rec), file=out, flush=True)
                else:
                    print(f"{rec['t']:9.3f} s  sys {rec['sysid']:3d} fix {rec['fix']:2d}  "
                          f"E {rec['e']:+9.3f} N {rec['n']:+9.3f} U {rec['u']:+7.3f} m  "
                          f"v {rec['ve']:+6.2f} {rec['vn']:+6.2f} {rec['vu']:+6.2f} m/s",
                          file=out, flush=True)
    except (KeyboardInterrupt, _StopRequestedError):
        pass
    finally:
        signal.signal(signal.SIGTERM, previous)
    s = bridge.stats()
    stats = {k: s[k] for k in ("accepted", "rejected", "ignored", "streams", "reboots",
                               "landing_ok", "fix_quality")}
    if as_json:
        print(json.dumps({"stats": stats}), file=out, flush=True)
    else:
        rej = ", ".join(f"{k} {v}" for k, v in stats["rejected"].items()) or "none"
        ign = ", ".join(f"{k} {v}" for k, v in stats["ignored"].items()) or "none"
        print(f"accepted {stats['accepted']}; rejected: {rej}; ignored: {ign}", file=out,
              flush=True)
        for line in [source_line(s), *rejection_lines(stats["rejected"])]:
            print(line, file=out, flush=True)
    return stats
