"""Drive the real cfclient (PyQt6, offscreen) against a SITL world and report what it showed.

Run by tests/integration/test_cfclient.py with the interpreter of the cfclient environment
(``make cfclient``); it imports only cfclient, cflib and PyQt6, never flightctl:

    python cfclient_gui.py --uri udp://127.0.0.1:PORT --out DIR

It connects as a user would (the connect button's code path), then, tab by tab:
Parameters (every parameter's value cell), Tuning (types a value into the yaw kd box),
Plotter (selects each default log configuration in turn and waits for its data), Console
(the text shown). A screenshot of each tab goes to DIR; one JSON line on stdout says what was
seen. Modal dialogs are recorded instead of shown (they would block offscreen).
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

# This folder holds tests/integration/cfclient.py (cflib helpers): off the path, so that
# ``import cfclient`` finds the real one.
sys.path[:] = [p for p in sys.path if Path(p or ".").resolve() != Path(__file__).parent.resolve()]

TUNED_PARAM, TUNED_VALUE = "pid_rate.yaw_kd", 1.5
BANNER = "Crazyflie 2.0 is up and running!"


def _pump(app: Any, until: Callable[[], bool], timeout_s: float) -> bool:
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        app.processEvents()
        if until():
            return True
        time.sleep(0.01)
    app.processEvents()
    return until()


def main() -> int:
    p = argparse.ArgumentParser()
    p.add_argument("--uri", required=True)
    p.add_argument("--out", type=Path, required=True)
    args = p.parse_args()
    args.out.mkdir(parents=True, exist_ok=True)
    os.environ.setdefault("QT_QPA_PLATFORM", "offscreen")

    from PyQt6.QtCore import QModelIndex
    from PyQt6.QtWidgets import QApplication, QMessageBox

    dialogs: list[str] = []

    def record(*a: Any, **_: Any) -> Any:
        dialogs.append(" | ".join(str(x) for x in a[1:3]))
        return QMessageBox.StandardButton.Ok

    for name in ("critical", "about", "warning", "information", "question"):
        setattr(QMessageBox, name, staticmethod(record))
    QMessageBox.exec = lambda self: dialogs.append(self.text()) or 0   # type: ignore

    app = QApplication([])
    from cfclient.ui.main import MainUI

    w = MainUI()
    w.show()
    result: dict[str, Any] = {"dialogs": dialogs}
    if not _pump(app, lambda: w.uiState == 0, 20.0):
        result["error"] = f"cfclient never idle (state {w.uiState})"
        print(json.dumps(result), flush=True)
        os._exit(1)
    w._connectivity_manager.set_interfaces([args.uri], 0)
    w._connect()
    cf = w.cf
    connected = _pump(app, lambda: w.uiState == 2 and cf.param.is_updated, 30.0)
    result["connected"] = connected
    if not connected:
        result["error"] = f"not connected (state {w.uiState})"
        print(json.dumps(result), flush=True)
        os._exit(1)
    tabs = w.loaded_tab_toolboxes

    def shot(name: str) -> None:
        tab = tabs[name]
        w._tab_toolbox_show_as_tab(tab)
        w.tab_widget.setCurrentWidget(tab)
        _pump(app, lambda: False, 0.4)
        w.grab().save(str(args.out / f"{name.lower().replace(' ', '_')}.png"))

    # Parameters: every value cell filled (the tab fills them from cflib's param cache).
    model = tabs["Parameters"]._model

    def empty() -> list[str]:
        return [f"{g.name}.{c.name}" for g in model._nodes for c in g.children
                if c.value in ("", None)]
    _pump(app, lambda: bool(model._nodes) and not empty(), 10.0)
    result["params_shown"] = sum(len(g.children) for g in model._nodes)
    result["params_without_value"] = empty()
    tabs["Parameters"].paramTree.expandAll()
    shot("Parameters")

    # Tuning: type a value into a gain box, as a user does.
    tuning = tabs["Tuning"]
    shot("Tuning")
    tuning.mappers[TUNED_PARAM].slider.input.setValue(TUNED_VALUE)
    _pump(app, lambda: cf.param.get_value(TUNED_PARAM) == str(TUNED_VALUE), 3.0)
    result["tuned"] = {TUNED_PARAM: cf.param.get_value(TUNED_PARAM)}

    # Plotter: every default configuration starts and delivers data.
    plot = tabs["Plotter"]
    shot("Plotter")
    counts: dict[str, int] = {}
    configs = [plot._model.get_config(i) for i in range(plot._model.rowCount(QModelIndex()))]
    for lg in configs:
        lg.data_received_cb.add_callback(
            lambda ts, data, conf: counts.__setitem__(conf.name, counts.get(conf.name, 0) + 1))
    for i, lg in enumerate(configs):
        plot.dataSelector.setCurrentIndex(i)
        _pump(app, lambda lg=lg: counts.get(lg.name, 0) >= 3, 5.0)
    w.tab_widget.setCurrentWidget(plot)
    _pump(app, lambda: False, 0.6)
    w.grab().save(str(args.out / "plotter_running.png"))
    result["plot_configs"] = {lg.name: counts.get(lg.name, 0) for lg in configs}

    # Console: the boot banner, then a button's request answered on the console.
    console = tabs["Console"]
    shot("Console")
    _pump(app, lambda: BANNER in console.console.toPlainText(), 5.0)
    console._dumpSystemLoadButton.click()
    _pump(app, lambda: "system.taskDump" in console.console.toPlainText(), 3.0)
    shot("Console")
    result["console"] = console.console.toPlainText()

    shot("Flight Control")
    result["screenshots"] = sorted(p.name for p in args.out.glob("*.png"))
    print(json.dumps(result), flush=True)
    sys.stdout.flush()
    os._exit(0)


if __name__ == "__main__":
    sys.exit(main())
