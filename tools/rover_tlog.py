"""Write the telemetry log of the simulated rover autopilot (sim/autopilot.py ROVER_LOG):
ArduPilot-dialect traffic at a port's default rates with no GPS at first, RTK float and
fixed, a GPS dropout, late packets and a reboot. tests/data/rover-sitl.tlog is its output.

    python tools/rover_tlog.py --out tests/data/rover-sitl.tlog
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from sim.autopilot import ROVER_LOG, record_tlog, rover_drive


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--out", required=True, help="the .tlog to write")
    p.add_argument("--seconds", type=float, default=45.0, help="length of the drive [s]")
    args = p.parse_args()
    data = record_tlog(ROVER_LOG, rover_drive, args.seconds)
    Path(args.out).write_bytes(data)
    print(f"wrote {args.out}: {len(data)} bytes over {args.seconds:g} s")
    return 0


if __name__ == "__main__":
    sys.exit(main())
