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


@pytest.mark.parametrize("tool", TOOLS, ids=lambda p: p.name)
def test_the_tool_documents_its_usage(tool):
    out = subprocess.run([sys.executable, str(tool), "--help"], cwd=ROOT, capture_output=True,
                         text=True, timeout=120)
    assert out.returncode == 0, out.stderr
    assert out.stdout.startswith("usage:") and len(out.stdout.splitlines()) >= 3
