"""`pip install .` ships what `fly` and `demo` read at run time."""

from __future__ import annotations

import subprocess
import sys
import zipfile
from pathlib import Path

REPO = Path(__file__).resolve().parents[2]


def test_the_wheel_carries_the_vehicle_file_and_the_firmware_params(tmp_path):
    r = subprocess.run([sys.executable, "-m", "pip", "wheel", "--no-deps",
                        "--no-build-isolation", "-q", "-w", str(tmp_path), str(REPO)],
                       capture_output=True, text=True, timeout=300, cwd=tmp_path)
    assert r.returncode == 0, r.stderr[-2000:]
    wheel = next(tmp_path.glob("flightctl-*.whl"))
    names = set(zipfile.ZipFile(wheel).namelist())
    for needed in ("flightctl/data/crazyflie2.toml",
                   "flightctl/data/firmware_params/crazyflie2.yaml",
                   "flightctl/fly.py", "sim/world.py"):
        assert needed in names, f"{needed} missing from {wheel.name}"
