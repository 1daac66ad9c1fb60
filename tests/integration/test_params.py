"""``flightctl params pull|push|diff|verify`` against the SITL through the real cflib (udp://)."""

from __future__ import annotations

import argparse
import threading
import time
from pathlib import Path

import pytest
import yaml
from cflib.crazyflie import Crazyflie
from cflib.localization.param_io import ParamFileManager

from flightctl.fly import DEFAULT_PARAMS
from flightctl.link.params import verify_params
from flightctl.params import cli
from flightctl.params.file import load_param_file
from flightctl.sitl import Sitl, SitlError
from tests.integration.cfclient import connect

REPO = Path(__file__).resolve().parents[2]
SITL_FILE = DEFAULT_PARAMS


@pytest.fixture
def sitl():
    with Sitl(["--platform-start", "1000"]) as s:
        yield s


class Params:
    """Runs ``flightctl params ...`` in-process through ``register`` / ``run``."""

    def __init__(self, uri: str, cache: Path, capsys: pytest.CaptureFixture[str]) -> None:
        self.uri, self.cache, self.capsys = uri, cache, capsys

    def __call__(self, action: str, path: Path, *extra: str) -> tuple[int, str, str]:
        parser = argparse.ArgumentParser(prog="flightctl")
        cli.register(parser.add_subparsers(dest="command", required=True))
        args = parser.parse_args(["params", action, "--uri", self.uri, str(path),
                                  "--cache", str(self.cache), *extra])
        self.capsys.readouterr()
        code = args.func(args)
        out = self.capsys.readouterr()
        return code, out.out, out.err


@pytest.fixture
def params(sitl, tmp_path, capsys):
    return Params(sitl.uri, tmp_path / "toc", capsys)


def param_file(tmp_path: Path, entries: dict[str, tuple[bool, float, float | None]],
               name: str = "p.yaml") -> Path:
    """A persistent_param_state file from {name: (is_stored, default, stored)}."""
    doc = {"type": "persistent_param_state", "version": "1",
           "params": {n: {"is_stored": s, "default_value": d, "stored_value": v}
                      for n, (s, d, v) in entries.items()}}
    path = tmp_path / name
    path.write_text(yaml.safe_dump(doc))
    return path


def _wait_for(cond, timeout_s: float = 2.0) -> None:
    deadline = time.monotonic() + timeout_s
    while not cond() and time.monotonic() < deadline:
        time.sleep(0.01)
    assert cond()


def set_on_vehicle(cf: Crazyflie, name: str, value: float, store: bool = False) -> None:
    """Change a param the way cfclient does: set it, and optionally store it."""
    cf.param.set_value(name, value)
    _wait_for(lambda: float(cf.param.get_value(name)) == pytest.approx(value, rel=1e-6))
    if store:
        done = threading.Event()
        cf.param.persistent_store(name, lambda n, ok: ok and done.set())
        assert done.wait(2.0)


def state_on_vehicle(cf: Crazyflie, name: str):
    got: dict[str, object] = {}
    cf.param.persistent_get_state(name, lambda n, st: got.__setitem__(n, st))
    _wait_for(lambda: name in got)
    return got[name]


def test_push_then_verify_round_trips(sitl, params, tmp_path):
    path = param_file(tmp_path, {"pid_rate.roll_kp": (True, 250.0, 280.0),
                                 "pid_attitude.roll_kp": (True, 6.0, 6.5),
                                 "posCtlPid.thrustBase": (True, 36000, 38000),
                                 "pid_rate.yaw_kp": (False, 120.0, None)})
    code, out, _ = params("verify", path)
    assert code == 1 and "pid_rate.roll_kp.is_stored: true in the file, false" in out
    code, out, err = params("push", path)
    assert (code, err) == (0, "")
    assert "pid_rate.roll_kp = 280.0 (stored)" in out
    assert "pid_rate.yaw_kp = 120.0 (not stored: the vehicle's default)" in out
    code, out, err = params("verify", path)
    assert (code, err) == (0, "")
    assert out.strip() == f"{path}: 4 params verified on {sitl.uri}"
    with connect(sitl.uri) as scf:  # seen by a plain cflib client too
        st = state_on_vehicle(scf.cf, "pid_rate.roll_kp")
        assert st.is_stored and st.stored_value == pytest.approx(280.0)
        assert scf.cf.param.get_value("posCtlPid.thrustBase") == "38000"


def test_push_of_a_not_stored_entry_clears_the_stored_value(sitl, params, tmp_path):
    stored = param_file(tmp_path, {"pid_rate.yaw_kp": (True, 120.0, 130.0)}, "a.yaml")
    cleared = param_file(tmp_path, {"pid_rate.yaw_kp": (False, 120.0, None)}, "b.yaml")
    assert params("push", stored)[0] == 0
    assert params("verify", cleared)[0] == 1
    assert params("push", cleared)[0] == 0
    assert params("verify", cleared)[0] == 0
    with connect(sitl.uri) as scf:
        assert not state_on_vehicle(scf.cf, "pid_rate.yaw_kp").is_stored
        assert scf.cf.param.get_value("pid_rate.yaw_kp") == "120.0"


def test_verify_reports_a_param_changed_on_the_vehicle_and_exits_1(sitl, params):
    assert params("push", SITL_FILE)[0] == 0
    with connect(sitl.uri) as scf:
        set_on_vehicle(scf.cf, "pid_attitude.roll_kp", 7.5)               # set, not stored
        set_on_vehicle(scf.cf, "pid_rate.pitch_kp", 300.0, store=True)   # stored
        set_on_vehicle(scf.cf, "pid_rate.yaw_kp", 130.0, store=True)     # not in the file
    code, out, err = params("verify", SITL_FILE)
    assert code == 1
    assert out.splitlines() == [
        "pid_attitude.roll_kp: the vehicle runs with 7.5, the file expects 6.0",
        "pid_rate.pitch_kp.stored_value: 250.0 in the file, 300.0 on the vehicle",
        "pid_rate.pitch_kp: the vehicle runs with 300.0, the file expects 250.0",
        "pid_rate.yaw_kp: stored on the vehicle (130.0) but not in the file",
    ]
    assert err.strip() == f"{SITL_FILE}: 4 mismatch(es) with {sitl.uri}"
    code, out, _ = params("verify", SITL_FILE, "--listed-only")
    assert code == 1 and "yaw_kp" not in out


def test_pull_writes_a_file_that_verify_accepts(tmp_path, capsys):
    with Sitl(["--params", str(SITL_FILE)]) as s:
        params = Params(s.uri, tmp_path / "toc", capsys)
        full, stored = tmp_path / "full.yaml", tmp_path / "out" / "stored.yaml"
        code, out, _ = params("pull", full)
        assert code == 0 and "(5 stored)" in out
        assert params("verify", full)[0] == 0
        assert params("pull", stored, "--stored-only")[0] == 0
        assert params("verify", stored)[0] == 0
    pulled = load_param_file(full)
    assert len(pulled.entries) == 45  # every persistent param of the SITL (6 of them ring.*)
    assert pulled.entries["pid_rate.yaw_kp"].stored_value is None
    assert pulled.entries["pid_rate.roll_ki"].default_value == 500.0
    # the stored-only pull is the file the SITL booted with
    assert load_param_file(stored).entries == load_param_file(SITL_FILE).entries
    assert set(ParamFileManager.read(str(full))) == set(pulled.entries)  # cflib reads it


def test_pull_writes_float32_values_as_short_decimals(sitl, params, tmp_path):
    with connect(sitl.uri) as scf:  # the vehicle holds 0.10000000149011612
        set_on_vehicle(scf.cf, "pid_attitude.yaw_kd", 0.1, store=True)
    path = tmp_path / "p.yaml"
    assert params("pull", path, "--stored-only")[0] == 0
    assert "stored_value: 0.1\n" in path.read_text()
    assert params("verify", path)[0] == 0


def test_diff_prints_the_changed_entry(sitl, params):
    assert params("push", SITL_FILE)[0] == 0
    assert params("diff", SITL_FILE) == (0, "", "")
    with connect(sitl.uri) as scf:
        set_on_vehicle(scf.cf, "pid_attitude.roll_kp", 7.5)
    code, out, _ = params("diff", SITL_FILE)
    assert code == 0
    assert out.splitlines() == [f"--- {SITL_FILE}", f"+++ {sitl.uri}",
                                " pid_attitude.roll_kp:", "-  value: 6.0", "+  value: 7.5"]


def test_unknown_parameter_exits_2_and_nothing_is_written(sitl, params, tmp_path):
    path = param_file(tmp_path, {"pid_rate.roll_kp": (True, 250.0, 280.0),
                                 "pid_rate.rol_kd": (True, 2.5, 3.0)})
    code, out, err = params("push", path)
    assert code == 2 and out == ""
    assert err.strip() == (f"flightctl: error: {path}: params.pid_rate.rol_kd: no such parameter "
                           "in the vehicle's TOC (did you mean pid_rate.roll_kd?)")
    with connect(sitl.uri) as scf:
        assert not state_on_vehicle(scf.cf, "pid_rate.roll_kp").is_stored
    assert params("verify", path)[0] == 2


def test_verify_params_for_the_preflight(sitl, params):
    with connect(sitl.uri) as scf:
        assert len(verify_params(scf.cf, SITL_FILE)) == 5  # nothing stored yet
    assert params("push", SITL_FILE)[0] == 0
    with connect(sitl.uri) as scf:
        assert verify_params(scf.cf, SITL_FILE) == []
        set_on_vehicle(scf.cf, "supervisor.tmblChckEn", 0)
        assert verify_params(scf.cf, SITL_FILE) == [
            "supervisor.tmblChckEn: the vehicle runs with 0, the file expects 1"]


def test_unreachable_vehicle_exits_1(tmp_path, capsys):
    params = Params("udp://127.0.0.1:9", tmp_path / "toc", capsys)
    code, _, err = params("verify", SITL_FILE, "--timeout", "0.5")
    assert code == 1
    # refused at once on loopback; a silent host would hit the 0.5 s deadline instead
    assert err == ("flightctl: error: udp://127.0.0.1:9: connection failed: Error communicating "
                   "with the Crazyflie ([Errno 111] Connection refused)\n")


def test_sitl_refuses_a_corrupt_boot_file_with_the_same_message(tmp_path):
    path = param_file(tmp_path, {"pid_rate.roll_kp": (True, 250.0, 280.0)})
    path.write_text(path.read_text().replace("stored_value: 280.0", "stored_value: '280'"))
    with pytest.raises(SitlError, match=r"params\.pid_rate\.roll_kp\.stored_value must be a "
                                        r"number, got the string '280'"):
        Sitl(["--params", str(path)]).start()
