"""The SITL's motion capture: a Qualisys RT server, read by the real ``motioncapture`` package
(in a world process: its connect holds the GIL) and, for the protocol's corners, by a raw
socket client speaking the RT protocol as its documentation writes it."""

from __future__ import annotations

import math
import re
import socket
import struct
import subprocess
import sys
import threading
import time

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from sim.mocap import (
    PACKET_COMMAND,
    PACKET_DATA,
    PACKET_ERROR,
    PACKET_EVENT,
    PACKET_XML,
    MocapConfig,
    QtmServer,
    euler_xyz_deg,
    rotation_column_major,
)

motioncapture = pytest.importorskip("motioncapture")

# The server is serviced every millisecond on the wall clock and its frame rate is measured.
pytestmark = pytest.mark.realtime


def test_qtm_euler_angles_are_roll_pitch_yaw_about_rotated_axes():
    rng = np.random.default_rng(3)
    for _ in range(50):
        rot = Rotation.from_rotvec(rng.uniform(-1.2, 1.2, 3))
        x, y, z, w = rot.as_quat()
        ours = euler_xyz_deg(np.array([w, x, y, z]))
        np.testing.assert_allclose(ours, rot.as_euler("XYZ", degrees=True), atol=1e-9)
        cols = np.array(rotation_column_major(np.array([w, x, y, z]))).reshape(3, 3).T
        np.testing.assert_allclose(cols, rot.as_matrix(), atol=1e-12)


def _world(*args: str) -> tuple[subprocess.Popen[str], int]:
    proc = subprocess.Popen([sys.executable, "-m", "sim", "--port", "0", "--mocap", "0",
                             "--exit-after", "20", *args],
                            stdout=subprocess.PIPE, stderr=subprocess.DEVNULL, text=True)
    assert proc.stdout is not None
    line = proc.stdout.readline()
    m = re.search(r"mocap ready on qualisys://127\.0\.0\.1:(\d+)", line)
    assert m, line
    return proc, int(m.group(1))


def test_the_motioncapture_package_reads_the_world_s_bodies_at_its_rate():
    proc, base = _world("--scenario", "line", "--mocap-rate", "100", "--mocap-noise-mm", "0.5")
    try:
        mc = motioncapture.connect("qualisys", {"hostname": "127.0.0.1", "port": str(base)})
        t0 = time.perf_counter()
        frames, cf, deck = 0, [], []
        while time.perf_counter() - t0 < 0.5:
            mc.waitForNextFrame()
            frames += 1
            bodies = mc.rigidBodies
            cf.append(np.array(bodies["cf"].position, dtype=float))
            deck.append(np.array(bodies["deck"].position, dtype=float))
            q = bodies["cf"].rotation
            assert (q.w, q.x, q.y, q.z) == pytest.approx((1.0, 0.0, 0.0, 0.0), abs=1e-6)
    finally:
        proc.terminate()
        proc.wait(10)
    assert 45 <= frames <= 55
    cf_pos, deck_pos = np.array(cf), np.array(deck)
    # the drone waits on the floor 1.1 m behind the deck, the deck's surface is 10 cm up
    np.testing.assert_allclose(cf_pos.mean(axis=0), (-1.1, 0.0, 0.0), atol=5e-4)
    np.testing.assert_allclose(deck_pos.mean(axis=0), (0.0, 0.0, 0.1), atol=5e-4)
    assert 0.3e-3 < cf_pos[:, 0].std() < 0.8e-3, "the configured 0.5 mm of noise"


# ---- the protocol's corners, over a raw socket -------------------------------------------

class _Running:
    """A server in-process, serviced every millisecond on the monotonic clock."""

    def __init__(self, poses) -> None:  # type: ignore[no-untyped-def]
        self.server = QtmServer(MocapConfig(rate_hz=200.0, noise_m=0.0, latency_s=0.0),
                                ("cf", "deck"), poses)
        self._stop = threading.Event()
        self._t0 = time.monotonic()
        self.thread = threading.Thread(target=self._run, daemon=True)
        self.thread.start()

    def _run(self) -> None:
        while not self._stop.is_set():
            self.server.service(time.monotonic() - self._t0)
            time.sleep(0.001)

    def close(self) -> None:
        self._stop.set()
        self.thread.join()
        self.server.close()


def _send(sock: socket.socket, text: str) -> None:
    body = text.encode() + b"\0"
    sock.sendall(struct.pack("<II", 8 + len(body), PACKET_COMMAND) + body)


def _recv(sock: socket.socket) -> tuple[int, bytes]:
    head = b""
    while len(head) < 8:
        chunk = sock.recv(8 - len(head))
        assert chunk, "the server closed the connection"
        head += chunk
    size, kind = struct.unpack("<II", head)
    body = b""
    while len(body) < size - 8:
        body += sock.recv(size - 8 - len(body))
    return kind, body


@pytest.fixture
def qtm():
    pose = (np.array([0.25, -0.5, 1.0]), np.array([math.cos(0.3), 0.0, 0.0, math.sin(0.3)]))
    running = _Running(lambda: {"cf": pose, "deck": None})
    sock = socket.create_connection(("127.0.0.1", running.server.base_port + 1), timeout=2.0)
    yield running, sock
    sock.close()
    running.close()


def test_the_server_greets_negotiates_and_refuses_what_it_does_not_speak(qtm):
    _, sock = qtm
    assert _recv(sock) == (PACKET_COMMAND, b"QTM RT Interface connected\0")
    _send(sock, "Version 1.26")      # a newer SDK starts high and steps down on refusal
    assert _recv(sock) == (PACKET_ERROR, b"Version NOT supported\0")
    _send(sock, "Version 1.19")
    assert _recv(sock) == (PACKET_COMMAND, b"Version set to 1.19\0")
    _send(sock, "GetState")
    assert _recv(sock) == (PACKET_EVENT, bytes([1]))
    _send(sock, "Calibrate")
    assert _recv(sock) == (PACKET_ERROR, b"Parse error\0")
    _send(sock, "GetParameters 6D")
    kind, xml = _recv(sock)
    assert kind == PACKET_XML
    assert b"<Bodies>2</Bodies>" in xml and b"<Name>cf</Name>" in xml \
        and b"<Name>deck</Name>" in xml


def test_frames_stream_over_tcp_with_a_body_out_of_view_as_nan(qtm):
    _, sock = qtm
    _recv(sock)
    _send(sock, "StreamFrames AllFrames 6DEuler 6D")
    kinds, frames = [], []
    while len(frames) < 5:
        kind, body = _recv(sock)
        kinds.append(kind)
        if kind == PACKET_DATA:
            frames.append(body)
    count = struct.unpack_from("<QII", frames[-1])[2]
    assert count == 2
    numbers = [struct.unpack_from("<QII", f)[1] for f in frames]
    assert numbers == list(range(numbers[0], numbers[0] + 5)), "every frame, in order"
    size, kind, bodies = struct.unpack_from("<III", frames[-1], 16)
    assert kind == 6 and bodies == 2 and size == 16 + 2 * 24
    cf = struct.unpack_from("<6f", frames[-1], 32)
    assert cf[:3] == pytest.approx((250.0, -500.0, 1000.0), abs=1e-3)      # mm
    assert cf[3:] == pytest.approx((0.0, 0.0, math.degrees(0.6)), abs=1e-4)
    deck = struct.unpack_from("<6f", frames[-1], 56)
    assert all(math.isnan(v) for v in deck)
    _send(sock, "StreamFrames Stop")


def test_a_packet_claiming_an_absurd_size_drops_the_client_not_the_server(qtm):
    running, sock = qtm
    _recv(sock)
    sock.sendall(struct.pack("<II", 10 ** 9, PACKET_COMMAND))
    sock.settimeout(2.0)
    assert sock.recv(100) == b""
    other = socket.create_connection(("127.0.0.1", running.server.base_port + 1), timeout=2.0)
    try:
        assert _recv(other)[0] == PACKET_COMMAND
    finally:
        other.close()
