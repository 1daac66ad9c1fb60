"""Every script in tools/ is documented and runs: `--help` prints its usage and the options
it documents, from a fresh interpreter in the project root (as the docs run them)."""

import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[2]
TOOLS = sorted((ROOT / "tools").glob("*.py"))


def test_the_machine_probes_are_gone_and_every_kept_tool_is_in_the_docs():
    names = {t.name for t in TOOLS}
    assert not names & {"vm_stall_probe.py", "cold_tick_probe.py", "world_step_cost.py",
                        "tick_stages.py"}
    docs = "".join(p.read_text() for p in (ROOT / "docs").glob("*.md"))
    assert [n for n in sorted(names) if f"tools/{n}" not in docs] == []


@pytest.mark.slow   # a Python start-up per tool
@pytest.mark.parametrize("tool", TOOLS, ids=lambda p: p.name)
def test_the_tool_documents_its_usage(tool):
    out = subprocess.run([sys.executable, str(tool), "--help"], cwd=ROOT, capture_output=True,
                         text=True, timeout=120)
    assert out.returncode == 0, out.stderr
    assert out.stdout.startswith("usage:") and len(out.stdout.splitlines()) >= 3


def _load_tool(name: str):  # type: ignore[no-untyped-def]
    import importlib.util
    spec = importlib.util.spec_from_file_location(name, ROOT / "tools" / f"{name}.py")
    assert spec is not None and spec.loader is not None
    module = importlib.util.module_from_spec(spec)
    sys.modules[name] = module        # its dataclasses look their module up
    spec.loader.exec_module(module)
    return module


def test_the_examples_runner_retargets_radio_uris_and_judges_from_ground_truth(tmp_path):
    import numpy as np

    tool = _load_tool("run_cflib_examples")
    source = "a = 'radio://0/70/2M'\nb = \"radio://1/80/250K\"\nc = 'radio://0/1/2M'\n"
    out = tool._retarget(source, ["udp://127.0.0.1:1", "udp://127.0.0.1:2"])
    assert out == ("a = 'udp://127.0.0.1:1'\nb = \"udp://127.0.0.1:2\"\n"
                   "c = 'radio://0/1/2M'\n"), "in order, the rest left as they were"
    (tmp_path / "examples" / "motors").mkdir(parents=True)
    (tmp_path / "examples" / "motors" / "ramp.py").write_text("")
    (tmp_path / "ramp.py").write_text("")
    assert tool.find(tmp_path, "motors/ramp.py") == tmp_path / "examples" / "motors" / "ramp.py"
    t = np.linspace(0.0, 4.0, 401)
    z = np.where(t < 2.0, t / 2.0, np.maximum(0.0, 1.0 - (t - 2.0)))
    truth = np.zeros((len(t), 23))
    truth[:, 0], truth[:, 3] = t, z
    truth[:, 1] = np.where(t > 1.0, 0.5, 0.0)
    run = tool.Run(0, "", [None], [truth], ["udp://x"])
    assert tool.flew(1.0)(run) is None
    assert tool.flew(1.0, waypoints=[(0.5, 0.0, 1.0)])(run) is None
    assert "missed (1.00, 0.00, 1.00)" in tool.flew(1.0, waypoints=[(1.0, 0.0, 1.0)])(run)
    assert "peaked at 1.00 m" in tool.flew(0.5)(run)
    assert tool.ran_clean(run) == "world 0 wrote no report"
