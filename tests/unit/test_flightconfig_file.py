"""Flight config files: overrides of the defaults, and errors that name the file and key."""

import dataclasses
import enum
import subprocess
import sys

import pytest

from flightctl.errors import ConfigError
from flightctl.flightconfig import FlightConfig, PlatformModel
from flightctl.flightconfig_file import load_flight_config


def _toml_value(v):
    if isinstance(v, enum.Enum):
        v = v.value
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, str):
        return f'"{v}"'
    if isinstance(v, tuple):
        return "[" + ", ".join(_toml_value(x) for x in v) + "]"
    return repr(v)


def _dump(obj, prefix=""):
    """Every field of ``obj`` as TOML (None fields left out: TOML has no null)."""
    scalars, tables = [], []
    for f in dataclasses.fields(obj):
        v = getattr(obj, f.name)
        if dataclasses.is_dataclass(v):
            tables.append(f"\n[{prefix}{f.name}]\n" + _dump(v, f"{prefix}{f.name}."))
        elif v is not None:
            scalars.append(f"{f.name} = {_toml_value(v)}")
    return "\n".join(scalars) + "".join(tables)


def test_every_default_written_out_loads_back_unchanged(tmp_path):
    path = tmp_path / "all.toml"
    path.write_text(_dump(FlightConfig()))
    assert load_flight_config(path) == FlightConfig()


def test_overrides_apply_and_the_rest_keeps_its_defaults(tmp_path):
    path = tmp_path / "f.toml"
    path.write_text('platform_model = "turn"\nmax_duration_s = 60\n[mission]\n'
                    'wait_height_m = 0.1\n[mpc]\nq_pos = [100.0, 100.0, 120.0]\n')
    cfg = load_flight_config(path)
    assert cfg.platform_model is PlatformModel.TURN and cfg.max_duration_s == 60.0
    assert cfg.mission.wait_height_m == 0.1 and cfg.mpc.q_pos == (100.0, 100.0, 120.0)
    assert cfg.mission.max_aborts == FlightConfig().mission.max_aborts
    assert cfg.safety == FlightConfig().safety


@pytest.mark.parametrize("text, names", [
    ("[mission]\nwait_hieght_m = 0.1\n", "'mission.wait_hieght_m'"),
    ("max_duration_s = \"long\"\n", "'max_duration_s' must be a number"),
    ("max_duration_s = nan\n", "'max_duration_s' must be finite"),
    ("platform_model = \"kalman\"\n",
     "'platform_model' must be one of ['turn', 'jerk', 'imm', 'route']"),
    ("[safety]\ngeofence_min_m = [1.0, 2.0]\n", "'safety.geofence_min_m' needs 3 values"),
    ("[mpc]\nhorizon = 10.5\n", "'mpc.horizon' must be an integer"),
    ("mission = 3\n", "'mission' must be a table"),
    ("max_duration_s = = 3\n", "not valid TOML"),
])
def test_bad_files_name_the_file_and_the_key(tmp_path, text, names):
    path = tmp_path / "bad.toml"
    path.write_text(text)
    with pytest.raises(ConfigError) as err:
        load_flight_config(path)
    assert str(path) in str(err.value) and names in str(err.value)


def test_fly_refuses_a_bad_config_before_touching_the_link(tmp_path):
    path = tmp_path / "bad.toml"
    path.write_text("[safety]\nbatery_min_v = 3.4\n")
    out = subprocess.run([sys.executable, "-m", "flightctl", "fly", "--uri",
                          "udp://127.0.0.1:9", "--insecure", "--beacon", "udpin:127.0.0.1:0",
                          "--config", str(path), "--log", str(tmp_path / "f.mcap")],
                         capture_output=True, text=True, timeout=60)
    assert out.returncode != 0
    assert "safety.batery_min_v" in out.stderr and str(path) in out.stderr
    assert not (tmp_path / "f.mcap").exists()


def test_the_readme_example_loads(tmp_path):
    from pathlib import Path

    readme = (Path(__file__).parents[2] / "README.md").read_text()
    block = readme.split("## Flight config files", 1)[1].split("```toml\n", 1)[1]
    path = tmp_path / "example.toml"
    path.write_text(block.split("```", 1)[0])
    cfg = load_flight_config(path)
    assert cfg.platform_model is PlatformModel.TURN and cfg.safety.geofence_min_m[0] == -5.0
