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


def test_the_installed_wheel_flies_from_its_own_files(tmp_path):
    """Installed (no source tree on the path): the package data resolve inside the install,
    a lock-step landing through the firmware runs, and the generated config reference
    (which reads the dataclasses' source) comes out as in docs/."""
    wheels, site, work = tmp_path / "w", tmp_path / "site", tmp_path / "work"
    work.mkdir()
    r = subprocess.run([sys.executable, "-m", "pip", "wheel", "--no-deps",
                        "--no-build-isolation", "-q", "-w", str(wheels), str(REPO)],
                       capture_output=True, text=True, timeout=300, cwd=tmp_path)
    assert r.returncode == 0, r.stderr[-2000:]
    wheel = next(wheels.glob("flightctl-*.whl"))
    r = subprocess.run([sys.executable, "-m", "pip", "install", "--no-deps", "-q", "--target",
                        str(site), str(wheel)], capture_output=True, text=True, timeout=300)
    assert r.returncode == 0, r.stderr[-2000:]
    env = {"PYTHONPATH": str(site), "PATH": "/usr/bin:/bin", "HOME": str(tmp_path)}

    def run(*args: str) -> subprocess.CompletedProcess[str]:
        return subprocess.run([sys.executable, *args], capture_output=True, text=True,
                              timeout=300, cwd=work, env=env)

    where = run("-c", "import flightctl, sim; from flightctl.fly import DEFAULT_PARAMS; "
                      "from flightctl.vehicle import load_vehicle; load_vehicle(); "
                      "print(flightctl.__file__, sim.__file__, DEFAULT_PARAMS.is_file())")
    assert where.returncode == 0, where.stderr[-2000:]
    assert where.stdout.split() == [str(site / "flightctl" / "__init__.py"),
                                    str(site / "sim" / "__init__.py"), "True"]
    land = run("-m", "flightctl", "sim", "--land", "--through-firmware", "--scenario", "line",
               "--json")
    assert land.returncode == 0, land.stderr[-2000:]
    assert '"landed": true' in land.stdout
    doc = run("-m", "flightctl", "config", "doc")
    assert doc.returncode == 0 and doc.stdout == (REPO / "docs" / "configuration.md").read_text()
