"""Launch and stop the SITL world (``python -m sim``) as a child process.

flightctl never imports the simulator: it starts it like any other Crazyflie (a process that
answers on udp://HOST:PORT) and reads its exit report (JSON) when it stops.
"""

from __future__ import annotations

import json
import re
import signal
import subprocess
import sys
import tempfile
import time
from collections.abc import Sequence
from pathlib import Path
from types import TracebackType
from typing import Any

READY = re.compile(r"SITL ready on (udp://[\d.]+:(\d+))")


class SitlError(RuntimeError):
    """The SITL did not start, or stopped without a report."""


class Sitl:
    """``with Sitl(["--scenario", "line"]) as s: fly(s.uri)``; ``s.report`` after exit."""

    def __init__(self, args: Sequence[str] = (), port: int = 0, startup_timeout_s: float = 20.0,
                 python: str = sys.executable) -> None:
        self._tmp = tempfile.TemporaryDirectory(prefix="flightctl-sitl-")
        self.report_path = Path(self._tmp.name) / "report.json"
        self.cmd = [python, "-m", "sim", "--port", str(port), "--report", str(self.report_path),
                    "--exit-with-parent", *args]
        self.startup_timeout_s = startup_timeout_s
        self.proc: subprocess.Popen[str] | None = None
        self.uri = ""
        self.port = 0
        self.report: dict[str, Any] | None = None
        self.exit_line = ""

    def start(self) -> str:
        self.proc = subprocess.Popen(self.cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                                     text=True)
        assert self.proc.stdout is not None
        deadline = time.monotonic() + self.startup_timeout_s
        while time.monotonic() < deadline:
            line = self.proc.stdout.readline()
            if not line:
                err = self.proc.stderr.read() if self.proc.stderr else ""
                raise SitlError(f"SITL exited before it was ready: {err.strip()}")
            m = READY.search(line)
            if m:
                self.uri, self.port = m.group(1), int(m.group(2))
                return self.uri
        self.stop()
        raise SitlError(f"SITL not ready within {self.startup_timeout_s} s")

    def stop(self, timeout_s: float = 10.0) -> dict[str, Any] | None:
        """SIGTERM the world, wait for it, and load its report."""
        if self.proc is None:
            return self.report
        if self.proc.poll() is None:
            self.proc.send_signal(signal.SIGTERM)
        try:
            out, _ = self.proc.communicate(timeout=timeout_s)
        except subprocess.TimeoutExpired:
            self.proc.kill()
            out, _ = self.proc.communicate()
        self.exit_line = out.strip()
        if self.report_path.exists():
            self.report = json.loads(self.report_path.read_text())
        self.proc = None
        return self.report

    def __enter__(self) -> Sitl:
        self.start()
        return self

    def __exit__(self, et: type[BaseException] | None, ev: BaseException | None,
                 tb: TracebackType | None) -> None:
        self.stop()
        self._tmp.cleanup()
