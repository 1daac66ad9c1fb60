"""Record golden traces from the real Crazyflie firmware's own code.

    python tools/firmware_traces.py --firmware PATH [--build] [--out tests/data/firmware]

PATH is a crazyflie-firmware checkout at a release tag, with its submodules (vendor/CMSIS).
``--build`` runs ``make cf2_defconfig`` and ``make bindings_python`` in it first (needs gcc,
swig and the Python headers). What is recorded, each file naming the firmware's tag, commit
and the command that made it:

- ``controller_pid.json.gz``: controllerPid + powerDistribution (legacy) + powerDistributionCap,
  through the official ``cffirmware`` bindings, over a closed-loop sequence of attitude and
  rate steps, saturations, setpoint-mode switches, thrust-lock and level-out segments. Each
  step stores the controller's inputs and outputs.
- ``thrust_model.json.gz``: motorsCompensateBatteryVoltage (motors.c) over a grid of commands and
  supply voltages, with the platform's thrust constants.
- ``imu_filter.json.gz``: the 2-pole low-pass (filter.c) at the gyro's 80 Hz and the
  accelerometer's 30 Hz cut-off, 1 kHz, over a step, a chirp and noise.
- ``supervisor.json.gz``: supervisorStateUpdate (supervisor_state_machine.c) for every state and
  every combination of the condition bits.

Functions the bindings do not export are compiled from the checkout into a temporary shared
library and called through ctypes; nothing of the firmware is written into this project but
the numbers. The replay tests are ``tests/unit/test_firmware_conformance.py``.
"""

from __future__ import annotations

import argparse
import ctypes
import gzip
import json
import math
import os
import re
import subprocess
import sys
import tempfile
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

from sim.crazyflie.fwtypes import (  # noqa: E402
    AxisMode,
    FwModes,
    FwSetpoint,
    FwState,
    level_out,
)

OUT_DEFAULT = REPO / "tests" / "data" / "firmware"
INCLUDES = ["src/modules/interface", "src/modules/interface/controller", "src/utils/interface",
            "src/hal/interface", "src/config", "src/drivers/interface",
            "src/platform/interface", "build/include/generated"]


def fail(msg: str) -> None:
    print(f"firmware_traces: {msg}", file=sys.stderr)
    raise SystemExit(2)


def git(fw: Path, *args: str) -> str:
    return subprocess.run(["git", "-C", str(fw), *args], capture_output=True, text=True,
                          check=False).stdout.strip()


def provenance(fw: Path, argv: list[str]) -> dict[str, str]:
    return {"firmware": "bitcraze/crazyflie-firmware",
            "tag": git(fw, "describe", "--tags", "--always"),
            "commit": git(fw, "rev-parse", "HEAD"),
            "config": "cf2_defconfig",
            "command": "python tools/firmware_traces.py " + " ".join(argv)}


def build(fw: Path) -> None:
    for target in ("cf2_defconfig", "bindings_python"):
        print(f"make {target} in {fw} ...", flush=True)
        r = subprocess.run(["make", target], cwd=fw, capture_output=True, text=True,
                           check=False)
        if r.returncode != 0:
            fail(f"make {target} failed in {fw}:\n{r.stderr[-2000:]}")


def compile_library(fw: Path, sources: list[str], harness: str, tmp: Path,
                    extra_includes: tuple[Path, ...] = ()) -> ctypes.CDLL:
    """Compile firmware sources plus a harness of our own into a shared library."""
    h = tmp / "harness.c"
    h.write_text(harness)
    so = tmp / f"lib{abs(hash(harness)) % 10**8}.so"
    cmd = ["gcc", "-shared", "-fPIC", "-O2", "-DUNIT_TEST_MODE",
           *[f"-I{d}" for d in extra_includes], *[f"-I{fw / i}" for i in INCLUDES],
           "-o", str(so), str(h),
           *[str(fw / s) for s in sources], "-lm"]
    r = subprocess.run(cmd, capture_output=True, text=True, check=False)
    if r.returncode != 0:
        fail(f"compiling {sources or 'the harness'} failed:\n{r.stderr[-3000:]}")
    return ctypes.CDLL(str(so))


def extract_function(path: Path, name: str) -> str:
    """The text of one C function definition of ``path`` (brace matched)."""
    text = path.read_text()
    m = re.search(rf"^[^\n;]*\b{name}\s*\([^)]*\)\s*\{{", text, re.M)
    if m is None:
        fail(f"{path}: no definition of {name}")
        raise AssertionError
    depth, i = 0, m.end() - 1
    while True:
        if text[i] == "{":
            depth += 1
        elif text[i] == "}":
            depth -= 1
            if depth == 0:
                return text[m.start():i + 1]
        i += 1


# ---- controller traces --------------------------------------------------------------------
def segments() -> list[tuple[str, int, FwSetpoint]]:
    """(name, steps at 1 kHz, setpoint) of the recorded sequence."""
    ang = FwModes(roll=AxisMode.ABS, pitch=AxisMode.ABS, yaw=AxisMode.VELOCITY)
    rate_roll = FwModes(roll=AxisMode.VELOCITY, pitch=AxisMode.ABS, yaw=AxisMode.VELOCITY)
    rate_both = FwModes(roll=AxisMode.VELOCITY, pitch=AxisMode.VELOCITY, yaw=AxisMode.VELOCITY)
    yaw_abs = FwModes(roll=AxisMode.ABS, pitch=AxisMode.ABS, yaw=AxisMode.ABS)
    hover = 36000.0
    s: list[tuple[str, int, FwSetpoint]] = [
        ("stopped", 100, FwSetpoint()),
        ("thrust-lock-zero", 50, FwSetpoint(ang)),
        ("hover-level", 300, FwSetpoint(ang, thrust=hover)),
        ("roll-step-10", 400, FwSetpoint(ang, roll=10.0, thrust=hover)),
        ("pitch-step-minus-15", 400, FwSetpoint(ang, pitch=-15.0, thrust=hover)),
        ("roll-pitch-back", 300, FwSetpoint(ang, thrust=hover)),
        ("yaw-rate-200", 1800, FwSetpoint(ang, yaw_rate=200.0, thrust=hover)),
        ("yaw-abs-170", 600, FwSetpoint(yaw_abs, yaw=170.0, thrust=hover)),
        ("yaw-abs-minus-170", 600, FwSetpoint(yaw_abs, yaw=-170.0, thrust=hover)),
        ("saturate-roll-60-high-thrust", 300, FwSetpoint(ang, roll=60.0, thrust=58000.0)),
        ("level-high-thrust", 300, FwSetpoint(ang, thrust=58000.0)),
        ("low-thrust-pitch-30", 200, FwSetpoint(ang, pitch=30.0, thrust=4000.0)),
        ("hover-again", 300, FwSetpoint(ang, thrust=hover)),
        ("roll-rate-mode-150", 300, FwSetpoint(rate_roll, roll_rate=150.0, thrust=hover)),
        ("both-rate-mode", 300, FwSetpoint(rate_both, roll_rate=-100.0, pitch_rate=80.0,
                                           thrust=hover)),
        ("back-to-angle", 500, FwSetpoint(ang, roll=-5.0, pitch=5.0, thrust=hover)),
        ("thrust-cut", 60, FwSetpoint(ang, roll=-5.0, pitch=5.0)),
        ("thrust-restored", 400, FwSetpoint(ang, roll=8.0, thrust=40000.0)),
    ]
    lvl = level_out(FwSetpoint(ang, roll=8.0, yaw_rate=30.0, thrust=40000.0))
    s += [("level-out", 500, lvl),
          ("mode-flip-every-10ms", 400, FwSetpoint(ang, roll=12.0, thrust=38000.0)),
          ("null-setpoint", 100, FwSetpoint())]
    return s


def flip_modes(k: int, sp: FwSetpoint) -> FwSetpoint:
    """Alternate angle and roll-rate mode every 10 ms (a reset at every flip)."""
    if (k // 10) % 2 == 0:
        return sp
    return FwSetpoint(FwModes(roll=AxisMode.VELOCITY, pitch=AxisMode.ABS,
                              yaw=AxisMode.VELOCITY), roll_rate=40.0, thrust=sp.thrust)


class AttitudePlant:
    """A rough rigid-body attitude model that closes the loop so the inputs look like a
    flight (the traces store the inputs: its accuracy does not matter). Thrust per motor
    c / 65535 x 0.12 N, X layout with d = 32.5 mm, J = 16.6e-6 kg m^2, yaw torque 0.006 f."""

    def __init__(self, rng: np.random.Generator) -> None:
        self.rng = rng
        self.euler = np.zeros(3)       # roll, pitch (FLU, nose down +), yaw [rad]
        self.rates = np.zeros(3)       # body FLU [rad/s]
        self.f = np.zeros(4)

    def step(self, pwm: tuple[int, int, int, int], dt: float = 0.001) -> None:
        cmd = np.asarray(pwm, float) / 65535.0 * 0.12
        self.f += (cmd - self.f) * (dt / 0.02)
        d, j = 0.0325, 16.6e-6
        f1, f2, f3, f4 = self.f
        tx = d * (-f1 - f2 + f3 + f4)
        ty = d * (-f1 + f2 + f3 - f4)
        tz = 0.006 * (-f1 + f2 - f3 + f4)
        acc = np.array([tx / j, ty / j, tz / (1.8 * j)]) - 2.0 * self.rates
        self.rates += acc * dt
        self.euler += self.rates * dt
        self.euler[2] = (self.euler[2] + math.pi) % (2 * math.pi) - math.pi

    def sensed(self) -> FwState:
        # Rounded to 1e-4 so that the stored decimals are the very inputs the firmware saw.
        noise = self.rng.normal(0.0, 0.3, 3)
        g = np.round(np.degrees(self.rates) + noise, 4)
        r, p, y = np.round(np.degrees(self.euler), 4)
        return FwState(float(r), float(-p), float(y), (0.0, 0.0, 0.5), (0.0, 0.0, 0.0),
                       (float(g[0]), float(g[1]), float(g[2])))


def record_controller(argv: list[str], fw_path: Path) -> dict[str, object]:
    from sim.crazyflie.real_firmware import RealPidController

    ctl = RealPidController()
    plant = AttitudePlant(np.random.default_rng(7))
    cols: dict[str, list[object]] = {name: [] for name in CONTROLLER_COLUMNS}
    tick = 1
    marks = []
    for name, n, sp0 in segments():
        marks.append({"name": name, "start": tick - 1, "steps": n})
        for k in range(n):
            sp = flip_modes(k, sp0) if name == "mode-flip-every-10ms" else sp0
            st = plant.sensed()
            control = ctl.step(sp, st, tick)
            uncapped = ctl.mix()
            pwm = ctl.cap(uncapped)
            m = sp.modes
            row = {"tick": tick,
                   "modes": [int(m.x), int(m.y), int(m.z), int(m.roll), int(m.pitch), int(m.yaw)],
                   "sp_attitude": [sp.roll, sp.pitch, sp.yaw],
                   "sp_rate": [sp.roll_rate, sp.pitch_rate, sp.yaw_rate], "sp_thrust": sp.thrust,
                   "attitude": [st.roll, st.pitch, st.yaw], "gyro": list(st.gyro),
                   "control": list(control), "uncapped": list(uncapped), "pwm": list(pwm)}
            for key, value in row.items():
                cols[key].append(value)
            plant.step(pwm if control[0] > 0 else (0, 0, 0, 0))
            tick += 1
    return {"provenance": provenance(fw_path, argv), "segments": marks,
            "state_pos": [0.0, 0.0, 0.5], "state_vel": [0.0, 0.0, 0.0],
            "columns": cols}


CONTROLLER_COLUMNS = ("tick", "modes", "sp_attitude", "sp_rate", "sp_thrust", "attitude",
                      "gyro", "control", "uncapped", "pwm")


# ---- thrust model -------------------------------------------------------------------------
def record_thrust_model(argv: list[str], fw: Path, tmp: Path) -> dict[str, object]:
    body = extract_function(fw / "src/drivers/src/motors.c", "motorsCompensateBatteryVoltage")
    harness = "\n".join([
        "#include <stdint.h>", "#include <math.h>", '#include "autoconf.h"',
        '#include "platform_defaults.h"', "#define ASSERT(e) ((void)0)",
        "#define NBR_OF_MOTORS 4", body,
        "float vmotor[4] = {VMOTOR2THRUST0, VMOTOR2THRUST1, VMOTOR2THRUST2, VMOTOR2THRUST3};",
        "float thrust_min = THRUST_MIN; float thrust_max = THRUST_MAX;",
        "int compensated = CONFIG_ENABLE_THRUST_BAT_COMPENSATED;"])
    lib = compile_library(fw, [], harness, tmp)
    f = lib.motorsCompensateBatteryVoltage
    f.restype = ctypes.c_float
    f.argtypes = [ctypes.c_uint32, ctypes.c_float, ctypes.c_float]
    voltages = [1.9, 2.0, 3.0, 3.3, 3.5, 3.7, 3.9, 4.1, 4.2]
    commands = [*list(range(0, 65536, 128)), 65535]
    table = [[float(f(0, float(c), v)) for c in commands] for v in voltages]
    vm = (ctypes.c_float * 4).in_dll(lib, "vmotor")
    return {"provenance": provenance(fw, argv),
            "constants": {"vmotor2thrust": [float(x) for x in vm],
                          "thrust_min_n": float(ctypes.c_float.in_dll(lib, "thrust_min").value),
                          "thrust_max_n": float(ctypes.c_float.in_dll(lib, "thrust_max").value),
                          "battery_compensated": bool(
                              ctypes.c_int.in_dll(lib, "compensated").value)},
            "voltages_v": voltages, "commands": commands, "ratio": table}


# ---- IMU filters --------------------------------------------------------------------------
class Lpf2p(ctypes.Structure):
    _fields_ = [(n, ctypes.c_float) for n in ("a1", "a2", "b0", "b1", "b2", "d1", "d2")]


def record_imu_filter(argv: list[str], fw: Path, tmp: Path) -> dict[str, object]:
    lib = compile_library(fw, ["src/utils/src/filter.c"], '#include "filter.h"\n', tmp)
    lib.lpf2pInit.argtypes = [ctypes.POINTER(Lpf2p), ctypes.c_float, ctypes.c_float]
    lib.lpf2pApply.argtypes = [ctypes.POINTER(Lpf2p), ctypes.c_float]
    lib.lpf2pApply.restype = ctypes.c_float
    rng = np.random.default_rng(3)
    t = np.arange(3000) * 1e-3
    x = np.where(t >= 0.1, 100.0, 0.0)
    x = x + 40.0 * np.sin(2 * np.pi * (5 + 100 * t) * t) * (t > 1.0) + rng.normal(0, 5, t.size)
    out: dict[str, object] = {"provenance": provenance(fw, argv), "rate_hz": 1000.0,
                              "input": x.tolist()}
    for name, cutoff in (("gyro_80hz", 80.0), ("acc_30hz", 30.0)):
        d = Lpf2p()
        lib.lpf2pInit(ctypes.byref(d), 1000.0, cutoff)
        out[name] = [float(lib.lpf2pApply(ctypes.byref(d), float(v))) for v in x]
    return out


# ---- supervisor ---------------------------------------------------------------------------
SUPERVISOR_HARNESS = """
#include <stdbool.h>
#include <stdint.h>
#include "supervisor_state_machine.h"
int nr_states = supervisorState_NrOfStates;
int nr_conditions = supervisorCondition_NrOfConditions;
"""


def record_supervisor(argv: list[str], fw: Path, tmp: Path) -> dict[str, object]:
    stubs = tmp / "stubs"
    stubs.mkdir(exist_ok=True)
    (stubs / "debug.h").write_text("#define DEBUG_PRINT(...) ((void)0)\n")
    (stubs / "cfassert.h").write_text("#define ASSERT(e) ((void)0)\n"
                                      "#define ASSERT_FAILED() ((void)0)\n")
    lib = compile_library(fw, ["src/modules/src/supervisor_state_machine.c"],
                          SUPERVISOR_HARNESS, tmp, (stubs,))
    lib.supervisorStateUpdate.restype = ctypes.c_int
    lib.supervisorStateUpdate.argtypes = [ctypes.c_int, ctypes.c_uint32]
    n_states = ctypes.c_int.in_dll(lib, "nr_states").value
    n_cond = ctypes.c_int.in_dll(lib, "nr_conditions").value
    lib.supervisorGetStateName.restype = ctypes.c_char_p
    lib.supervisorGetConditionName.restype = ctypes.c_char_p
    table = ["".join(f"{lib.supervisorStateUpdate(s, bits):x}" for bits in range(1 << n_cond))
             for s in range(n_states)]
    return {"provenance": provenance(fw, argv),
            "states": [lib.supervisorGetStateName(s).decode() for s in range(n_states)],
            "conditions": [lib.supervisorGetConditionName(c).decode() for c in range(n_cond)],
            "next_state_hex": table,
            "layout": "next_state_hex[state][condition bits], one hex digit each"}


def main(argv: list[str] | None = None) -> int:
    argv = sys.argv[1:] if argv is None else argv
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--firmware", type=Path, required=True,
                    help="crazyflie-firmware checkout at a release tag, with submodules")
    ap.add_argument("--build", action="store_true",
                    help="run make cf2_defconfig && make bindings_python there first")
    ap.add_argument("--out", type=Path, default=OUT_DEFAULT)
    args = ap.parse_args(argv)
    fw = args.firmware.resolve()
    if not (fw / "src/modules/src/controller/controller_pid.c").is_file():
        fail(f"{fw}: not a crazyflie-firmware checkout (no controller_pid.c)")
    if args.build:
        build(fw)
    if not any((fw / "build").glob("_cffirmware*.so")):
        fail(f"{fw}/build has no cffirmware bindings: rerun with --build")
    os.environ["CFFIRMWARE_PATH"] = str(fw / "build")
    args.out.mkdir(parents=True, exist_ok=True)
    rec_argv = ["--firmware", "PATH", *(["--build"] if args.build else [])]
    with tempfile.TemporaryDirectory() as tmpdir:
        tmp = Path(tmpdir)
        traces = {"controller_pid.json": lambda: record_controller(rec_argv, fw),
                  "thrust_model.json": lambda: record_thrust_model(rec_argv, fw, tmp),
                  "imu_filter.json": lambda: record_imu_filter(rec_argv, fw, tmp),
                  "supervisor.json": lambda: record_supervisor(rec_argv, fw, tmp)}
        for name, make in traces.items():
            data = make()
            path = args.out / f"{name}.gz"
            # mtime=0: the same traces give the same bytes.
            with gzip.GzipFile(path, "wb", mtime=0) as f:
                f.write((json.dumps(data, separators=(",", ":")) + "\n").encode())
            print(f"wrote {path}", flush=True)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
