"""The persistent_param_state YAML parser: every corrupt file names the file and the entry."""

from __future__ import annotations

import argparse
import subprocess
import sys
import textwrap
from pathlib import Path

import pytest
from cflib.crazyflie.param import PersistentParamState
from cflib.localization.param_io import ParamFileManager

from flightctl.errors import ConfigError
from flightctl.fly import DEFAULT_PARAMS
from flightctl.params import cli
from flightctl.params.file import (
    FILE_TYPE,
    FILE_VERSION,
    ParamFileError,
    ParamSpec,
    check_against_toc,
    firmware_value,
    load_param_file,
    same_value,
    tidy_value,
)
from sim.crazyflie.tables import default_params
from sim.paramfile import read_stored_params, toc_specs

REPO = Path(__file__).resolve().parents[2]
SITL_FILE = DEFAULT_PARAMS

GOOD_ENTRY = "  pid_rate.roll_kp: {is_stored: true, default_value: 250.0, stored_value: 280.0}\n"
HEAD = "type: persistent_param_state\nversion: '1'\n"


def write(tmp_path: Path, text: str) -> Path:
    path = tmp_path / "x.yaml"
    path.write_text(textwrap.dedent(text))
    return path


def error_of(path: Path) -> str:
    with pytest.raises(ParamFileError) as info:
        load_param_file(path)
    message = str(info.value)
    assert "\n" not in message
    assert message.startswith(f"{path}: ")
    return message


def test_the_sitl_file_loads():
    pf = load_param_file(SITL_FILE)
    assert pf.stored()["pid_rate.roll_kp"] == 250.0
    assert pf.stored()["supervisor.tmblChckEn"] == 1
    assert all(e.is_stored for e in pf.entries.values())


def test_format_constants_are_cflibs():
    assert (FILE_TYPE, FILE_VERSION) == (ParamFileManager.TYPE, ParamFileManager.VERSION)


def test_a_file_written_by_cflib_reads_back(tmp_path):
    path = tmp_path / "cflib.yaml"
    ParamFileManager.write(str(path), {
        "pid_rate.roll_kp": PersistentParamState(True, 250.0, 280.0),
        "pid_rate.yaw_kp": PersistentParamState(False, 120.0, None)})
    pf = load_param_file(path)
    assert pf.entries["pid_rate.roll_kp"].expected_value == 280.0
    assert pf.entries["pid_rate.yaw_kp"].stored_value is None
    assert pf.entries["pid_rate.yaw_kp"].expected_value == 120.0
    assert pf.stored() == {"pid_rate.roll_kp": 280.0}
    # and what we accept, cflib's reader accepts too
    assert ParamFileManager.read(str(path))["pid_rate.roll_kp"].stored_value == 280.0


CORRUPT = [
    ("version as an integer", "type: persistent_param_state\nversion: 1\nparams: {}\n",
     "version must be the string '1' (quoted), got the integer 1"),
    ("version 2", "type: persistent_param_state\nversion: '2'\nparams: {}\n",
     "version must be the string '1' (quoted), got the string '2'"),
    ("wrong type", "type: param_state\nversion: '1'\nparams: {}\n",
     "type must be 'persistent_param_state', got the string 'param_state'"),
    ("no version", "type: persistent_param_state\nparams: {}\n",
     "missing top-level key 'version'"),
    ("unknown top-level key", HEAD + "params: {}\ncomment: hi\n",
     "unknown top-level key 'comment'"),
    ("params a list", HEAD + "params: [pid_rate.roll_kp]\n",
     "params must be a mapping of group.name entries, got a list"),
    ("name without group", HEAD + "params:\n  roll_kp: {is_stored: false, default_value: 1, "
     "stored_value: null}\n", "params key 'roll_kp' is not 'group.name'"),
    ("entry a number", HEAD + "params:\n  pid_rate.roll_kp: 250\n",
     "params.pid_rate.roll_kp must be a mapping with keys is_stored, default_value, "
     "stored_value, got the integer 250"),
    ("missing default", HEAD + "params:\n  pid_rate.roll_kp: {is_stored: true, "
     "stored_value: 280.0}\n", "params.pid_rate.roll_kp: missing key 'default_value'"),
    ("unknown entry key", HEAD + "params:\n  pid_rate.roll_kp: {is_stored: true, "
     "default_value: 250.0, stored_value: 280.0, value: 1}\n",
     "params.pid_rate.roll_kp: unknown key 'value'"),
    ("is_stored a string", HEAD + "params:\n  pid_rate.roll_kp: {is_stored: 'yes', "
     "default_value: 250.0, stored_value: 280.0}\n",
     "params.pid_rate.roll_kp.is_stored must be true or false, got the string 'yes'"),
    ("is_stored an integer", HEAD + "params:\n  pid_rate.roll_kp: {is_stored: 1, "
     "default_value: 250.0, stored_value: 280.0}\n",
     "params.pid_rate.roll_kp.is_stored must be true or false, got the integer 1"),
    ("stored_value a string", HEAD + "params:\n  pid_rate.roll_kp: {is_stored: true, "
     "default_value: 250.0, stored_value: '280.0'}\n",
     "params.pid_rate.roll_kp.stored_value must be a number, got the string '280.0'"),
    ("stored_value null but stored", HEAD + "params:\n  pid_rate.roll_kp: {is_stored: true, "
     "default_value: 250.0, stored_value: null}\n",
     "params.pid_rate.roll_kp.stored_value must be a number, got null"),
    ("stored_value a boolean", HEAD + "params:\n  supervisor.tmblChckEn: {is_stored: true, "
     "default_value: 1, stored_value: true}\n",
     "params.supervisor.tmblChckEn.stored_value must be a number, got the boolean true"),
    ("stored_value a string when not stored", HEAD + "params:\n  pid_rate.roll_kp: "
     "{is_stored: false, default_value: 250.0, stored_value: 'x'}\n",
     "params.pid_rate.roll_kp.stored_value must be a number or null, got the string 'x'"),
    ("default_value a string", HEAD + "params:\n  pid_rate.roll_kp: {is_stored: true, "
     "default_value: high, stored_value: 280.0}\n",
     "params.pid_rate.roll_kp.default_value must be a number, got the string 'high'"),
    ("nan", HEAD + "params:\n  pid_rate.roll_kp: {is_stored: true, default_value: 250.0, "
     "stored_value: .nan}\n",
     "params.pid_rate.roll_kp.stored_value must be a finite number, got nan"),
    ("duplicate entry", HEAD + "params:\n" + GOOD_ENTRY + GOOD_ENTRY,
     "not valid YAML: line 5: duplicate key 'pid_rate.roll_kp'"),
    ("bad YAML", HEAD + "params:\n  pid_rate.roll_kp: {is_stored: true\n",
     "not valid YAML: line"),
    ("nested 40 deep in flow style", HEAD + "params: " + "[" * 40 + "]" * 40 + "\n",
     "not valid YAML: line 3: nested too deeply (more than 32 levels)"),
    ("nested 40 deep by indentation", HEAD + "params:\n" + "".join(
        " " * i + "k:\n" for i in range(1, 41)),
     "not valid YAML: line 34: nested too deeply (more than 32 levels)"),
    ("empty file", "", "expected a mapping with keys type, version, params at the top level, "
     "got an empty file"),
]


@pytest.mark.parametrize("text,expected", [c[1:] for c in CORRUPT], ids=[c[0] for c in CORRUPT])
def test_corrupt_file_names_the_entry(tmp_path, text, expected):
    path = write(tmp_path, text)
    assert expected in error_of(path)


def test_error_is_a_config_error_and_the_sitl_reader_gives_the_same(tmp_path):
    path = write(tmp_path, HEAD + "params:\n  pid_rate.roll_kp: {is_stored: true, "
                           "default_value: 250.0, stored_value: '280'}\n")
    with pytest.raises(ConfigError) as from_sim:
        read_stored_params(path)
    assert str(from_sim.value) == error_of(path)


def test_missing_file_names_it(tmp_path):
    assert "cannot read param file" in error_of(tmp_path / "nope.yaml")


# ---- against the TOC (the SITL's table as the vehicle) ----------------------------------------
SITL_TOC = toc_specs(default_params())

TOC_CASES = [
    ("unknown parameter", "pid_rate.roll_kpp: {is_stored: true, default_value: 250.0, "
     "stored_value: 280.0}", "params.pid_rate.roll_kpp: no such parameter in the vehicle's TOC "
     "(did you mean pid_rate.roll_kp?)"),
    ("read-only", "firmware.revision0: {is_stored: true, default_value: 0, stored_value: 1}",
     "params.firmware.revision0: read-only on the vehicle"),
    ("not persistent", "flightmode.stabModeYaw: {is_stored: true, default_value: 0, "
     "stored_value: 1}", "params.flightmode.stabModeYaw: not a persistent parameter"),
    ("controller is not persistent on a real Crazyflie", "stabilizer.controller: {is_stored: "
     "true, default_value: 1, stored_value: 1}",
     "params.stabilizer.controller: not a persistent parameter"),
    ("uint8 out of range", "supervisor.tmblChckEn: {is_stored: true, default_value: 1, "
     "stored_value: 300}", "params.supervisor.tmblChckEn.stored_value must be an integer from "
     "0 to 255 (uint8_t on the vehicle), got 300"),
    ("uint8 not an integer", "supervisor.tmblChckEn: {is_stored: true, default_value: 1, "
     "stored_value: 0.5}", "params.supervisor.tmblChckEn.stored_value must be an integer"),
    ("float out of float32 range", "pid_rate.roll_kp: {is_stored: true, default_value: 250.0, "
     "stored_value: 1.0e+39}", "params.pid_rate.roll_kp.stored_value must be within"),
]


@pytest.mark.parametrize("entry,expected", [c[1:] for c in TOC_CASES],
                         ids=[c[0] for c in TOC_CASES])
def test_entry_that_does_not_fit_the_toc_names_it(tmp_path, entry, expected):
    path = write(tmp_path, HEAD + "params:\n  " + entry + "\n")
    pf = load_param_file(path)
    with pytest.raises(ParamFileError) as info:
        check_against_toc(pf, SITL_TOC)
    assert str(info.value).startswith(f"{path}: ")
    assert expected in str(info.value)


def test_the_sitl_file_fits_the_sitl_toc():
    check_against_toc(load_param_file(SITL_FILE), SITL_TOC)


def test_float32_values_compare_and_tidy():
    held = firmware_value("float", 0.1)
    assert held != 0.1 and held == pytest.approx(0.1)
    assert same_value("float", 0.1, held)
    assert not same_value("float", 0.1, 0.1001)
    assert tidy_value("float", held) == 0.1
    assert tidy_value("uint8_t", 1.0) == 1 and isinstance(tidy_value("uint8_t", 1.0), int)
    assert same_value("uint16_t", 36000, 36000.0)
    spec = ParamSpec("FP16", True, False)
    assert spec.ctype == "FP16" and tidy_value("FP16", firmware_value("FP16", 0.1)) == 0.1


# ---- the CLI refuses a corrupt file before it connects ---------------------------------------
def parse(argv: list[str]) -> argparse.Namespace:
    parser = argparse.ArgumentParser(prog="flightctl")
    cli.register(parser.add_subparsers(dest="command", required=True))
    return parser.parse_args(argv)


@pytest.mark.parametrize("action", ["push", "diff", "verify"])
def test_cli_corrupt_file_exits_2_with_one_line(tmp_path, capsys, action):
    path = write(tmp_path, "type: persistent_param_state\nversion: 1\nparams: {}\n")
    # nothing listens on port 9: the file is rejected before any connect is tried
    args = parse(["params", action, "--uri", "udp://127.0.0.1:9", str(path), "--no-cache"])
    assert args.func is cli.run
    assert cli.run(args) == 2
    err = capsys.readouterr().err
    assert err == (f"flightctl: error: {path}: version must be the string '1' (quoted), got the "
                   "integer 1\n")


def test_cli_in_a_subprocess_prints_no_traceback(tmp_path):
    path = write(tmp_path, HEAD + "params:\n  pid_rate.roll_kp: {is_stored: true, "
                           "default_value: 250.0, stored_value: '280'}\n")
    code = ("import argparse, sys; from flightctl.params import cli; "
            "p = argparse.ArgumentParser(); cli.register(p.add_subparsers(dest='c')); "
            "a = p.parse_args(sys.argv[1:]); sys.exit(a.func(a))")
    proc = subprocess.run([sys.executable, "-c", code, "params", "verify", "--uri",
                           "udp://127.0.0.1:9", str(path)], capture_output=True, text=True,
                          cwd=REPO, timeout=60)
    assert proc.returncode == 2
    assert "Traceback" not in proc.stderr
    assert proc.stderr.strip() == (f"flightctl: error: {path}: params.pid_rate.roll_kp."
                                   "stored_value must be a number, got the string '280'")


def test_cli_bad_uri_exits_1(tmp_path, capsys):
    args = parse(["params", "verify", "--uri", "tcp://x", str(SITL_FILE), "--no-cache"])
    assert cli.run(args) == 1
    assert "unsupported URI" in capsys.readouterr().err
