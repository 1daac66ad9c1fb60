"""The real cfclient (2026.8.1, PyQt6 on Qt's offscreen platform) against the SITL, as a user
clicks through it: every parameter has a value, a Tuning-tab edit reaches the world, every
default Plotter configuration starts and delivers data, the Console tab shows the boot
banner. Screenshots of each tab go to ``out/test-artifacts/cfclient/`` (or
``$FLIGHTCTL_TEST_ARTIFACTS/cfclient``).

cfclient pins its own numpy and scipy, so it lives in an environment of its own:
``make test`` creates it (``make cfclient``); this test fails, saying so, when it is
missing."""

from __future__ import annotations

import json
import os
import shutil
import subprocess
from pathlib import Path

import pytest
from cflib.crazyflie import Crazyflie
from cflib.crazyflie.syncCrazyflie import SyncCrazyflie

from flightctl.link.options import TOC_CACHE_DIR
from flightctl.sitl import Sitl
from tests.integration import cfclient as _drivers  # noqa: F401  (cflib's drivers loaded)

pytestmark = pytest.mark.sitl

REPO = Path(__file__).resolve().parents[2]
DRIVER = Path(__file__).with_name("cfclient_gui.py")
PYTHON_ENV = "FLIGHTCTL_CFCLIENT_PYTHON"
DEFAULT_PLOTTER_CONFIGS = 17
"""cfclient/configs/log: stabilizer, PID_tuning (4), PID_tuning_components (12)."""


def _cfclient_python() -> str:
    python = os.environ.get(PYTHON_ENV) or str(REPO / ".venv-cfclient" / "bin" / "python")
    if not Path(python).is_file():
        pytest.fail(f"no cfclient environment at {python}: run `make cfclient` (or set "
                    f"{PYTHON_ENV})", pytrace=False)
    return python


def _artifacts() -> Path:
    root = Path(os.environ.get("FLIGHTCTL_TEST_ARTIFACTS", REPO / "out" / "test-artifacts"))
    out = root / "cfclient"
    shutil.rmtree(out, ignore_errors=True)
    return out


def test_cfclient_shows_every_param_tunes_plots_and_prints_the_banner(tmp_path):
    python = _cfclient_python()
    out = _artifacts()
    home = tmp_path / "home"
    env = dict(os.environ, QT_QPA_PLATFORM="offscreen", HOME=str(home),
               XDG_CONFIG_HOME=str(home / ".config"), PYTHONPATH="")
    with Sitl(["--platform-start", "1000", "--state-noise", "0.0005"]) as s:
        run = subprocess.run([python, str(DRIVER), "--uri", s.uri, "--out", str(out)],
                             env=env, capture_output=True, text=True, timeout=180)
        lines = [x for x in run.stdout.splitlines() if x.startswith("{")]
        assert run.returncode == 0 and lines, run.stdout[-2000:] + run.stderr[-2000:]
        seen = json.loads(lines[-1])
        TOC_CACHE_DIR.mkdir(parents=True, exist_ok=True)
        with SyncCrazyflie(s.uri, cf=Crazyflie(rw_cache=str(TOC_CACHE_DIR))) as scf:
            world_value = scf.cf.param.get_value("pid_rate.yaw_kd")
        report = s.stop()
    print(f"cfclient screenshots: {out}")
    assert seen["connected"] and seen["dialogs"] == [], seen["dialogs"]
    assert seen["params_shown"] >= 80 and seen["params_without_value"] == []
    assert seen["tuned"] == {"pid_rate.yaw_kd": "1.5"} and world_value == "1.5", \
        "the Tuning tab's edit reached the world"
    plots = {name: n for name, n in seen["plot_configs"].items()
             if name == "stabilizer" or name.startswith("PID_tuning")}
    assert len(plots) == DEFAULT_PLOTTER_CONFIGS, sorted(plots)
    assert all(n >= 3 for n in plots.values()), plots
    assert "SYS: Crazyflie 2.0 is up and running!" in seen["console"]
    assert "SYS: system.taskDump" not in seen["console"]
    assert "SITL: system.taskDump: not simulated" in seen["console"], "the button is answered"
    for tab in ("parameters", "tuning", "plotter", "plotter_running", "console",
                "flight_control"):
        assert (out / f"{tab}.png").stat().st_size > 10_000, tab
    assert report is not None and report["malformed"] == {}
    assert report["refused_param_writes"] == 0
