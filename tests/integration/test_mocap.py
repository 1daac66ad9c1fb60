"""A Crazyflie with no positioning deck, positioned by the room's motion capture: the SITL's
Qualisys server read by the real ``motioncapture`` package, the drone's pose sent through
cflib's external-position API over udp://, the deck's body as the platform source. Its
landing is checked with the live view's flight (tests/integration/test_live_view.py); here
what stops it."""

from __future__ import annotations

import json
import socket
import time
from collections.abc import Callable
from dataclasses import replace
from pathlib import Path
from typing import Any

import pytest

from flightctl.flightconfig import FlightConfig
from flightctl.fly import DEFAULT_PARAMS, fly_uri, for_mocap_deck
from flightctl.loop import FlightLoop, WallClock
from flightctl.positioning.mocap import MocapSource
from flightctl.positioning.session import MocapSession
from flightctl.sitl import Sitl
from flightctl.vehicle import load_vehicle

pytest.importorskip("motioncapture")

WORLD = ("--params", str(DEFAULT_PARAMS), "--positioning", "none", "--mocap", "0",
         "--scenario", "line", "--state-noise", "0.0005", "--seed", "3")


def _free_udp_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def _fly(tmp_path: Path, world: tuple[str, ...] = (), cfg: FlightConfig | None = None,
         on_loop: Callable[[FlightLoop], None] | None = None, bound_s: float = 25.0,
         judge_stay: bool = True) -> tuple[dict[str, Any], dict[str, Any]]:
    clock = WallClock()
    stop_at = clock.now() + bound_s
    with Sitl([*WORLD, *world]) as sitl:
        assert sitl.mocap_uri is not None
        session = MocapSession(MocapSource.parse(sitl.mocap_uri), "cf", "deck",
                               lambda m: m - clock.t0).open()
        try:
            _, summary = fly_uri(sitl.uri, session.deck, clock,
                                 for_mocap_deck(cfg or FlightConfig()), load_vehicle(),
                                 tmp_path / "flight.mcap", params_file=DEFAULT_PARAMS,
                                 positioning=session, on_loop=on_loop,
                                 operator_stop=lambda: clock.now() > stop_at)
        finally:
            session.close()
        if judge_stay:
            time.sleep(1.2)   # the world judges whether the drone stayed where it touched down
        report = sitl.stop()
    assert report is not None
    return summary, report


def test_without_positioning_preflight_names_it_and_nothing_flies(tmp_path):
    # the mocap stream runs, but not for this drone's body name: nothing is ever sent
    base = FlightConfig()
    cfg = base.with_(mission=replace(base.mission, preflight_timeout_s=1.5))
    clock = WallClock()
    stop_at = clock.now() + 8.0
    with Sitl(list(WORLD)) as sitl:
        assert sitl.mocap_uri is not None
        session = MocapSession(MocapSource.parse(sitl.mocap_uri), None, "deck",
                               lambda m: m - clock.t0).open()
        try:
            _, summary = fly_uri(sitl.uri, session.deck, clock, for_mocap_deck(cfg),
                                 load_vehicle(), tmp_path / "flight.mcap",
                                 params_file=DEFAULT_PARAMS,
                                 operator_stop=lambda: clock.now() > stop_at)
        finally:
            session.close()
        report = sitl.stop()
    assert [p["name"] for p in summary["phases"]] == ["PREFLIGHT", "STOPPED"]
    assert "estimator_variance" in summary["preflight_failed"]
    assert report is not None and report["touchdowns"] == []
    assert report["positioning"]["extpos_received"] == 0


def test_a_mocap_stall_in_flight_lands_in_place_within_the_positioning_limit(tmp_path):
    control = _free_udp_port()
    fired: list[float] = []

    def stall_in_approach(loop: FlightLoop) -> None:
        inner = loop.event
        sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)

        def event(now: float, kind: str, data: dict[str, Any]) -> None:
            inner(now, kind, data)
            if kind == "phase" and data.get("to") == "APPROACH" and not fired:
                fired.append(now)
                # 1 s: frames flow again before the session closes, so its thread leaves
                # the library and frees the client's fixed UDP port for the next test
                sock.sendto(json.dumps({"kind": "mocap_outage", "duration_s": 1.0}).encode(),
                            ("127.0.0.1", control))
        loop.event = event  # type: ignore[method-assign]

    summary, report = _fly(tmp_path, ("--fault-control", f"127.0.0.1:{control}"),
                           on_loop=stall_in_approach, judge_stay=False)
    assert fired and report["faults"] and report["faults"][0]["kind"] == "mocap_outage"
    stale = [e for e in summary["safety_events"] if e["reason"] == "positioning_stale_200ms"]
    assert stale and stale[0]["action"] == "LAND_IN_PLACE"
    # 200 ms of silence plus the fault's trip over the control socket and one frame
    assert stale[0]["t_s"] - fired[0] <= 0.35
    assert "LAND_IN_PLACE" in [p["name"] for p in summary["phases"]]
    assert summary["final_phase"] == "LANDED"
    assert report["mocap"]["withheld"] > 0
