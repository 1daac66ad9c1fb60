"""The live view's cost to the flight loop: SITL flights with no live view, then the same
seeds with the live server on and a Foxglove client subscribed to every channel, each seed
flown both ways in turn (a drift of the machine's speed hits both arms alike); the loop's tick
time (p50 / p99 per flight, then their medians and the median of the per-seed differences) and
what the client received.

    .venv/bin/python tools/live_bench.py [--seeds 5] [--scenario line] [--json]
"""

from __future__ import annotations

import argparse
import json
import socket
import statistics
import sys

import numpy as np

from flightctl.fly import demo
from flightctl.live.client import FoxgloveClient
from flightctl.live.scene import TICK_TOPIC


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__)
    p.add_argument("--seeds", type=int, default=5)
    p.add_argument("--scenario", default="line")
    p.add_argument("--out", default="out/live_bench")
    p.add_argument("--json", action="store_true")
    a = p.parse_args()
    rows = []
    for seed in range(a.seeds):
        for live in (False, True):
            client = None
            address = None
            if live:
                port = _free_port()
                address = ("127.0.0.1", port)
                client = FoxgloveClient(f"ws://127.0.0.1:{port}")
                client.start(wait_s=None)
            s = demo(a.scenario, 1.0, f"{a.out}/{'live' if live else 'off'}-{seed}", seed,
                     plots=False, live=address)
            row = {"live": live, "seed": seed, "landed": s["landed"],
                   "tick_p50_ms": s["tick_ms"]["p50"], "tick_p99_ms": s["tick_ms"]["p99"],
                   "ticks": s["ticks"]}
            if client is not None:
                client.close()
                got = client.topic(TICK_TOPIC)
                delays = [(m.rx_unix_ns - m.log_time_ns) / 1e6 for m in got]
                row["received_ticks"] = len(got)
                row["delay_ms_p50"] = float(np.median(delays)) if delays else None
            rows.append(row)
            print(json.dumps(row), file=sys.stderr, flush=True)
    out = {}
    for live in (False, True):
        r = [x for x in rows if x["live"] == live]
        out["live" if live else "off"] = {
            "flights": len(r), "landed": sum(x["landed"] for x in r),
            "tick_p50_ms": statistics.median(x["tick_p50_ms"] for x in r),
            "tick_p99_ms": statistics.median(x["tick_p99_ms"] for x in r)}
    out["p99_rise_ms"] = out["live"]["tick_p99_ms"] - out["off"]["tick_p99_ms"]
    by_seed = {(x["seed"], x["live"]): x["tick_p99_ms"] for x in rows}
    out["p99_rise_paired_ms"] = statistics.median(
        by_seed[(seed, True)] - by_seed[(seed, False)] for seed in range(a.seeds))
    live_rows = [x for x in rows if x["live"]]
    out["received_fraction_min"] = min(x["received_ticks"] / x["ticks"] for x in live_rows)
    out["delay_ms_p50"] = statistics.median(x["delay_ms_p50"] for x in live_rows
                                            if x["delay_ms_p50"] is not None)
    print(json.dumps(out) if a.json else
          f"landed {out['off']['landed'] + out['live']['landed']}/{len(rows)}; "
          f"tick p99 median: {out['off']['tick_p99_ms']:.3f} ms without the live view, "
          f"{out['live']['tick_p99_ms']:.3f} ms with a client subscribed (rise "
          f"{out['p99_rise_ms']:+.3f} ms, per seed {out['p99_rise_paired_ms']:+.3f} ms); "
          f"p50 {out['off']['tick_p50_ms']:.3f} / "
          f"{out['live']['tick_p50_ms']:.3f} ms; the client got >= "
          f"{100 * out['received_fraction_min']:.1f} % of the ticks, delay p50 "
          f"{out['delay_ms_p50']:.1f} ms")
    return 0


if __name__ == "__main__":
    sys.exit(main())
