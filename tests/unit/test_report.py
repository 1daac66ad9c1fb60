"""`flightctl report` reruns what it reports: its rows come from real lock-step runs and each
names the command, the commit and the machine."""

import subprocess
from pathlib import Path

import pytest

from flightctl.cli import main
from flightctl.report import commit, machine

ROOT = Path(__file__).resolve().parents[2]


@pytest.mark.slow
def test_the_report_is_rerun_with_commands_commit_and_machine(tmp_path, capsys):
    out = tmp_path / "headline.md"
    assert main(["report", "--runs", "1", "--no-crazyflow", "--out", str(out)]) == 0
    page = out.read_text()
    head = subprocess.run(["git", "rev-parse", "--short", "HEAD"], capture_output=True,
                          text=True, cwd=ROOT).stdout.strip()
    assert commit().startswith(head) and f"Commit {commit()}" in page
    assert machine() in page and "cores" in machine()
    rows = [line for line in page.splitlines() if line.startswith("| ") and "`flightctl" in line]
    assert [r.split("`")[1] for r in rows] == [
        "flightctl sim --scenario line", "flightctl sim --scenario ellipse",
        "flightctl mc --scenario line --runs 1 --latency-ms 10 --loss 0.02",
        "flightctl mc --scenario ellipse --runs 1 --latency-ms 10 --loss 0.02"]
    assert "1 / 1 landed" in rows[2] and "converged after" in rows[0]
    capsys.readouterr()
    assert main(["report", "--runs", "0", "--out", str(out)]) == 2
    assert capsys.readouterr().err.startswith("flightctl report: error: argument --runs:")
