"""The live view: a SITL flight served over the Foxglove SDK's WebSocket server, watched by a
client speaking the Foxglove WebSocket protocol; the flight log holds the same channels with
the same Foxglove schemas, and the shipped layout names only channels that exist. The flight
is a Crazyflie without a positioning deck, on the room's motion capture: its landing is
checked here too."""

from __future__ import annotations

import base64
import json
import socket
import time
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from google.protobuf import descriptor_pb2, descriptor_pool, message_factory
from mcap.reader import make_reader

from flightctl.flightconfig import FlightConfig
from flightctl.flightlog.recorder import open_log
from flightctl.fly import DEFAULT_PARAMS, FOXGLOVE_LAYOUT, fly_uri, for_mocap_deck
from flightctl.live.client import FoxgloveClient
from flightctl.live.scene import LOG_TOPIC, SCENE_TOPIC, TF_TOPIC, TICK_TOPIC
from flightctl.loop import WallClock
from flightctl.positioning.mocap import MocapSource
from flightctl.positioning.session import MocapSession
from flightctl.sitl import Sitl
from flightctl.vehicle import load_vehicle

pytest.importorskip("motioncapture")

FOXGLOVE_TOPICS = (TF_TOPIC, SCENE_TOPIC, LOG_TOPIC)
MOCAP_WORLD = ("--params", str(DEFAULT_PARAMS), "--positioning", "none", "--mocap", "0",
               "--scenario", "line", "--state-noise", "0.0005", "--seed", "3")


def _check_the_mocap_flight(summary: dict[str, Any], report: dict[str, Any], log: Path) -> None:
    """Landed on the deck, every pose the station sent fused onboard, timed from capture."""
    touchdowns = [t for t in report["touchdowns"] if t["surface"] == "deck"]
    assert touchdowns and touchdowns[0]["stayed"], report["touchdowns"]
    assert summary["final_phase"] == "LANDED" and not summary["safety_events"]
    fw = report["positioning"]
    assert fw["source"] == "none" and fw["extpos_fused"] == fw["extpos_received"] > 300
    mocap = report["mocap"]
    assert mocap["extpos"]["matched"] == fw["extpos_received"]
    assert mocap["extpos"]["unmatched"] == 0
    assert 5.0 <= mocap["extpos"]["latency_ms"]["p50"] <= 20.0   # 5 ms of it is the mocap's
    flight = summary["positioning"]["extpos_in_flight"]
    assert flight["api"] == "extpose" and flight["rate_hz"] == pytest.approx(100.0, rel=0.05)
    assert flight["gap_ms"]["p50"] == pytest.approx(10.0, abs=1.0)
    events = [e for e in open_log(log).events if e.get("kind") == "positioning"]
    assert events and "external pose" in json.dumps(events[0])


def _free_tcp_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def _decoder(schema_name: str, descriptor_set: bytes) -> Any:
    fds = descriptor_pb2.FileDescriptorSet.FromString(descriptor_set)
    pool = descriptor_pool.DescriptorPool()
    for fd in fds.file:
        pool.Add(fd)
    return message_factory.GetMessageClass(pool.FindMessageTypeByName(schema_name))


def test_a_live_flight_reaches_a_foxglove_client_and_its_log_has_the_same_channels(tmp_path):
    # One SITL flight for two things: the live view, and a Crazyflie with no positioning deck
    # flown on the room's motion capture (tests/integration/test_mocap.py has its failures).
    port = _free_tcp_port()
    client = FoxgloveClient(f"ws://127.0.0.1:{port}")
    clock = WallClock()
    log = tmp_path / "flight.mcap"
    stop_at = clock.now() + 25.0
    with Sitl(list(MOCAP_WORLD)) as sitl:
        assert sitl.mocap_uri is not None
        session = MocapSession(MocapSource.parse(sitl.mocap_uri), "cf", "deck",
                               lambda m: m - clock.t0).open()
        client.start(wait_s=None)   # connects as soon as the flight's server is up
        try:
            _, summary = fly_uri(sitl.uri, session.deck, clock, for_mocap_deck(FlightConfig()),
                                 load_vehicle(), log, params_file=DEFAULT_PARAMS,
                                 positioning=session, live=("127.0.0.1", port),
                                 operator_stop=lambda: clock.now() > stop_at)
        finally:
            session.close()
        time.sleep(1.2)   # the world judges whether the drone stayed where it touched down
        report = sitl.stop()
    time.sleep(0.2)
    client.close()
    assert report is not None
    _check_the_mocap_flight(summary, report, log)
    assert summary["live"]["address"] == f"ws://127.0.0.1:{port}"
    assert summary["live"]["dropped"] == 0 and summary["live"]["errors"] == 0

    # every channel advertised with its Foxglove schema; the main ones carry nearly every tick
    assert client.error is None or "ConnectionClosed" in client.error, client.error
    assert client.connected, (client.attempts, client.frames)
    advertised = {ch["topic"]: ch for ch in client.channels.values()}
    assert set(advertised) == {TF_TOPIC, SCENE_TOPIC, LOG_TOPIC, TICK_TOPIC}, client.frames
    ticks = open_log(log).rows
    received = client.topic(TICK_TOPIC)
    assert len(received) >= 0.95 * len(ticks), (len(received), len(ticks))
    assert len(client.topic(TF_TOPIC)) >= 0.95 * len(ticks)
    delays_ms = [(m.rx_unix_ns - m.log_time_ns) / 1e6 for m in received]
    assert float(np.median(delays_ms)) <= 50.0

    properties = json.loads(advertised[TICK_TOPIC]["schema"])["properties"]
    phases = set()
    for m in received:
        tick = json.loads(m.payload)
        assert set(tick) <= set(properties)
        phases.add(tick["phase"])
    assert {"APPROACH", "DESCEND", "LANDED"} <= phases
    tf_type = _decoder(advertised[TF_TOPIC]["schemaName"],
                       base64.b64decode(advertised[TF_TOPIC]["schema"]))
    last = tf_type.FromString(client.topic(TF_TOPIC)[-1].payload)
    frames = {t.child_frame_id: t for t in last.transforms}
    assert set(frames) == {"drone", "deck"} and frames["drone"].parent_frame_id == "world"
    # the drone sits on the deck at the end: the two transforms nearly coincide
    d, k = frames["drone"].translation, frames["deck"].translation
    assert abs(d.x - k.x) < 0.05 and abs(d.y - k.y) < 0.05 and abs(d.z - k.z) < 0.05
    scene_type = _decoder(advertised[SCENE_TOPIC]["schemaName"],
                          base64.b64decode(advertised[SCENE_TOPIC]["schema"]))
    scene = scene_type.FromString(client.topic(SCENE_TOPIC)[-1].payload)
    deck = next(e for e in scene.entities if e.id == "deck")
    assert (deck.cubes[0].size.x, deck.cubes[0].size.y) == (0.2, 0.1)   # the 10 x 20 cm deck
    # the horizon entity: the platform prediction and the MPC's planned path over the
    # horizon; the plan starts at the drone and, over the deck, ends over the deck's predicted
    # place (the attitude MPC's own states are computed on the publisher thread)
    phase_at = {m.log_time_ns: json.loads(m.payload)["phase"] for m in received
                if json.loads(m.payload)["solver_status"] == "solved"}
    drone_at = {m.log_time_ns: next(t.translation for t in tf_type.FromString(m.payload)
                                    .transforms if t.child_frame_id == "drone")
                for m in client.topic(TF_TOPIC)}
    end_gaps: list[float] = []
    for m in client.topic(SCENE_TOPIC):
        horizon = [e for e in scene_type.FromString(m.payload).entities if e.id == "horizon"]
        if phase_at.get(m.log_time_ns) not in ("APPROACH", "DESCEND"):
            continue
        assert horizon and len(horizon[0].lines) == 2, m.log_time_ns
        preview, plan = ([(p.x, p.y, p.z) for p in line.points] for line in horizon[0].lines)
        assert len(plan) == len(preview) == 31   # N + 1 of the attitude MPC
        d = drone_at[m.log_time_ns]
        assert np.allclose(plan[0], (d.x, d.y, d.z), atol=1e-6)
        if phase_at[m.log_time_ns] == "DESCEND":
            end_gaps.append(float(np.hypot(*np.subtract(plan[-1][:2], preview[-1][:2]))))
    assert len(end_gaps) >= 10
    # the plan's end is a tracked state, not the reference: near the deck's predicted place
    assert np.median(end_gaps) < 0.03 and max(end_gaps) < 0.10, end_gaps

    # the log: the same topics, schemas and encodings, as many transforms as ticks
    with open(log, "rb") as f:
        s = make_reader(f).get_summary()
    assert s is not None
    in_log = {ch.topic: (s.schemas[ch.schema_id], ch, s.statistics.channel_message_counts[cid])
              for cid, ch in s.channels.items()}
    for topic in FOXGLOVE_TOPICS:
        schema, channel, _ = in_log[topic]
        assert schema.name == advertised[topic]["schemaName"]
        assert channel.message_encoding == advertised[topic]["encoding"] == "protobuf"
        assert schema.data == base64.b64decode(advertised[topic]["schema"])
    assert in_log[TF_TOPIC][2] == in_log[TICK_TOPIC][2] == len(ticks)

    # the shipped layout plots and shows only channels the flight has
    layout = json.loads(Path(FOXGLOVE_LAYOUT).read_text())
    referenced = set()
    for panel in layout["configById"].values():
        for p in panel.get("paths", []):
            topic, _, field = p["value"].partition(".")
            referenced.add(topic)
            assert field in properties, p["value"]
        referenced.update(t for t in panel.get("topics", {}))
        if "topicToRender" in panel:
            referenced.add(panel["topicToRender"])
    assert referenced and referenced <= set(in_log)
