"""What ``flightctl logs show`` and ``logs list`` say about one flight log."""

from __future__ import annotations

from collections import Counter
from pathlib import Path
from typing import Any

import numpy as np

from flightctl.flightlog.recorder import FlightLog, LogReadError, open_log
from flightctl.stats import p50_p99_max

DEADLINE_MS = 10.0  # one tick at 100 Hz


def phase_spans(t: np.ndarray, phase: np.ndarray) -> list[dict[str, Any]]:
    """Consecutive runs of one phase: ``{"name", "t_start_s", "t_end_s"}``."""
    spans: list[dict[str, Any]] = []
    for k in range(len(t)):
        if not spans or spans[-1]["name"] != phase[k]:
            spans.append({"name": str(phase[k]), "t_start_s": float(t[k]),
                          "t_end_s": float(t[k])})
        spans[-1]["t_end_s"] = float(t[k])
    return spans


def describe(log: FlightLog) -> dict[str, Any]:
    """Summary of a flight from its log alone: phases, landing, safety events, timing."""
    cols = log.columns()
    h = log.header
    t = cols["t"]
    compute = cols["compute_ms"]
    events = Counter(e.get("kind", "?") for e in log.events)
    rejected: Counter[str] = Counter()
    for e in log.events:
        if e.get("kind") == "beacon_rejected":
            rejected[str(e.get("reason", "?"))] += int(e.get("count", 1))
    s = log.summary or {}
    return {
        "file": str(log.path),
        "complete": log.complete,
        "condition": log.condition,
        "schema_version": h.get("schema_version"),
        "mode": h.get("mode", "?"),
        "scenario": h.get("scenario"),
        "uri": h.get("uri"),
        "versions": h.get("versions", {}),
        "git": h.get("git"),
        "firmware_params": h.get("firmware_params"),
        "attachments": sorted(log.attachments),
        "ticks": int(t.size),
        "duration_s": float(t[-1] - t[0]) if t.size else 0.0,
        "phases": phase_spans(t, cols["phase"]),
        "final_phase": str(cols["phase"][-1]) if t.size else None,
        "landed": s.get("landed"),
        "stopped_at": s.get("stopped_at"),
        "stopped_reason": s.get("stopped_reason"),
        "touchdown_offset_m": s.get("touchdown_offset_m"),
        "rel_speed_mps": s.get("rel_speed_mps"),
        "touchdown_source": s.get("touchdown_source"),
        "safety_events": [{"t_s": e.get("t"), "action": e.get("action"),
                           "reason": e.get("reason")}
                          for e in log.events if e.get("kind") == "safety"],
        "events": dict(events),
        "beacon_rejected": dict(rejected),
        "compute_ms": p50_p99_max(compute),
        "solve_ms": p50_p99_max(cols["solve_ms"]),
        "lateness_ms": p50_p99_max(cols["lateness_ms"]),
        "overruns": int(np.sum(compute > DEADLINE_MS)),
        "solver_status": dict(Counter(str(v) for v in cols["solver_status"])),
        "applied": dict(Counter(str(v) for v in cols["mpc_applied"])),
    }


def format_description(d: dict[str, Any]) -> str:
    """The human-readable ``logs show`` text."""
    lines = [f"{d['file']}: {d['mode']} flight"
             + (f", {d['scenario']}" if d.get("scenario") else "")
             + (f", {d['uri']}" if d.get("uri") else "")
             + ("" if d["condition"] == "complete" else f"  ({d['condition']})")]
    v = d["versions"]
    lines.append(f"  flightctl {v.get('flightctl', '?')}, cflib {v.get('cflib', '?')}, "
                 f"git {d.get('git') or '?'}; schema v{d['schema_version']}")
    fp = d.get("firmware_params") or {}
    if fp.get("file"):
        lines.append(f"  firmware params {fp['file']}: "
                     f"{'verified' if fp.get('verified') else 'NOT verified'}")
    lines.append(f"  {d['ticks']} ticks over {d['duration_s']:.2f} s; attachments: "
                 + (", ".join(d["attachments"]) or "none"))
    lines.append("  phases: " + " -> ".join(f"{p['name']}@{p['t_start_s']:.2f}"
                                           for p in d["phases"]))
    if d.get("stopped_at"):
        lines.append(f"  stopped before the flight, at step {d['stopped_at']}: "
                     f"{d.get('stopped_reason')}")
    if d["landed"] is None:
        lines.append(f"  landing: not recorded (final phase {d['final_phase']})")
    else:
        verdict = "LANDED on the deck" if d["landed"] else "NOT landed"
        extra = ""
        if d.get("touchdown_offset_m"):
            dx, dy = d["touchdown_offset_m"]
            extra = (f": offset dx {dx * 100:+.1f} cm, dy {dy * 100:+.1f} cm "
                     f"({d.get('touchdown_source')})")
        lines.append(f"  landing: {verdict}{extra}")
    lines.append(f"  safety events: {len(d['safety_events'])}")
    for e in d["safety_events"][:12]:
        lines.append(f"    {e['t_s']:.2f} s {e['action']}: {e['reason']}")
    if d["beacon_rejected"]:
        lines.append("  beacon frames rejected: " + ", ".join(
            f"{k} {n}" for k, n in sorted(d["beacon_rejected"].items())))
    c, sv, la = d["compute_ms"], d["solve_ms"], d["lateness_ms"]
    lines.append(f"  tick compute p50 {c['p50']:.2f} ms, p99 {c['p99']:.2f} ms, max "
                 f"{c['max']:.1f} ms; overruns (> {DEADLINE_MS:.0f} ms) {d['overruns']}")
    lines.append(f"  QP solve p50 {sv['p50']:.2f} ms, p99 {sv['p99']:.2f} ms; lateness p99 "
                 f"{la['p99']:.2f} ms")
    lines.append("  solver status: " + ", ".join(f"{k} {n}" for k, n in
                                                 sorted(d["solver_status"].items())))
    return "\n".join(lines)


def list_logs(root: str | Path) -> list[dict[str, Any]]:
    """One line of facts per ``*.mcap`` flight log under ``root`` (newest first)."""
    base = Path(root)
    files = [base] if base.is_file() else sorted(base.rglob("*.mcap"))
    out = []
    for f in sorted(files, key=lambda p: p.stat().st_mtime, reverse=True):
        try:
            d = describe(open_log(f))
        except LogReadError as exc:
            out.append({"file": str(f), "error": str(exc)})
            continue
        out.append({k: d[k] for k in ("file", "mode", "scenario", "ticks", "duration_s",
                                      "final_phase", "landed", "complete",
                                      "condition")})
    return out
