"""The flight core's one-way boundary: what flies a real Crazyflie never imports the
simulator, the benchmarks, the fault injectors or the Monte Carlo drivers, at module level or
inside a function. ``make lint`` runs this file too."""

import ast
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]
CORE = ("flightctl/loop.py", "flightctl/stages", "flightctl/runner.py", "flightctl/control",
        "flightctl/estimation", "flightctl/mission",
        "flightctl/safety", "flightctl/link", "flightctl/beacon", "flightctl/flightlog",
        "flightctl/positioning",
        "flightctl/model", "flightctl/types.py", "flightctl/vehicle.py",
        "flightctl/flightconfig.py", "flightctl/realtime.py", "flightctl/errors.py")
FORBIDDEN = ("sim", "flightctl.bench", "flightctl.faults", "flightctl.montecarlo",
             "flightctl.mc_cli", "flightctl.cli", "flightctl.fly", "tests", "tools")


def _core_files() -> list[Path]:
    files: list[Path] = []
    for entry in CORE:
        p = ROOT / entry
        files.extend(sorted(p.rglob("*.py")) if p.is_dir() else [p])
    return files


def _imports(path: Path) -> list[tuple[int, str]]:
    out = []
    for node in ast.walk(ast.parse(path.read_text(), str(path))):
        if isinstance(node, ast.Import):
            out.extend((node.lineno, a.name) for a in node.names)
        elif isinstance(node, ast.ImportFrom) and node.module and node.level == 0:
            out.append((node.lineno, node.module))
    return out


def _violations(files: list[Path]) -> list[str]:
    bad = []
    for f in files:
        for line, name in _imports(f):
            if any(name == m or name.startswith(m + ".") for m in FORBIDDEN):
                bad.append(f"{f.name}:{line}: imports {name}")
    return bad


def test_the_flight_core_imports_no_simulator_bench_or_fault_code():
    files = _core_files()
    assert len(files) > 40
    assert _violations(files) == []


def test_the_check_sees_an_import_hidden_in_a_function(tmp_path):
    probe = tmp_path / "probe.py"
    probe.write_text("import simple\n\ndef f():\n    from sim.world import World\n"
                     "    import flightctl.bench\n    from flightctl.control import mpc\n")
    assert _violations([probe]) == ["probe.py:4: imports sim.world",
                                    "probe.py:5: imports flightctl.bench"]
