"""The SITL's motion-capture system: a Qualisys Track Manager (QTM) real-time server.

What a lab's QTM PC does, on 127.0.0.1: it tracks rigid bodies (the drone ``cf``, the deck
``deck``) and streams their poses over the QTM RT protocol (version 1.8-1.19, the
little-endian port), which the ``motioncapture`` package (libmotioncapture, Crazyswarm2's
client) reads with ``motioncapture.connect("qualisys", {"hostname": HOST, "port": BASE})``.
As QTM, the server listens on BASE + 1 (BASE itself is QTM's protocol-1.0 port, which this
server does not serve).

The protocol (Qualisys RT protocol documentation; every packet little endian):

    packet  = size:u32 (header included) | type:u32 | payload
    types   : 0 error, 1 command, 2 XML, 3 data, 6 event (payload: one event byte)
    data    = timestamp:u64 [us] | frame:u32 | components:u32 | component*
    component = size:u32 | type:u32 | count:u32 | drop_rate:u16 | out_of_sync:u16 | items
    6DEuler item = x, y, z [mm], a1, a2, a3 [deg]: float32 each; R = Rx(a1) Ry(a2) Rz(a3)
    6D item      = x, y, z [mm], the rotation matrix (9 float32, column major)

A body out of view is sent as NaN, as QTM does. Frames are captured every 1 / rate_hz on the
world's clock, with Gaussian position noise (``noise_m``) and sent ``latency_s`` later (QTM's
processing and network delay).
"""

from __future__ import annotations

import contextlib
import math
import socket
import struct
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np

PROTOCOL_MIN = (1, 8)
PROTOCOL_MAX = (1, 19)

PACKET_ERROR, PACKET_COMMAND, PACKET_XML, PACKET_DATA, PACKET_EVENT = 0, 1, 2, 3, 6
EVENT_CONNECTED = 1
COMPONENT_3D_NO_LABELS, COMPONENT_6D, COMPONENT_6D_EULER = 2, 5, 6
COMPONENTS = {"3dnolabels": COMPONENT_3D_NO_LABELS, "6d": COMPONENT_6D,
              "6deuler": COMPONENT_6D_EULER}
WELCOME = "QTM RT Interface connected"
MAX_COMMAND_BYTES = 4096

Pose = tuple[np.ndarray, np.ndarray]          # position [m], quaternion [w, x, y, z]
PoseSource = Callable[[], dict[str, Pose | None]]


@dataclass(frozen=True)
class MocapConfig:
    """The simulated capture: where it listens, the bodies it tracks, how often and how well."""

    host: str = "127.0.0.1"
    base_port: int = 0            # 0: any free pair (the server listens on base + 1)
    rate_hz: float = 100.0
    noise_m: float = 0.0005       # position noise sigma per axis (a calibrated lab system)
    latency_s: float = 0.005
    seed: int = 0

    def __post_init__(self) -> None:
        if not (1.0 <= self.rate_hz <= 1000.0):
            raise ValueError(f"mocap rate must be within [1, 1000] Hz, got {self.rate_hz}")
        if not (0.0 <= self.noise_m <= 0.1 and math.isfinite(self.noise_m)):
            raise ValueError(f"mocap noise must be within [0, 0.1] m, got {self.noise_m}")
        if not (0.0 <= self.latency_s <= 1.0 and math.isfinite(self.latency_s)):
            raise ValueError(f"mocap latency must be within [0, 1] s, got {self.latency_s}")


def packet(kind: int, payload: bytes) -> bytes:
    return struct.pack("<II", 8 + len(payload), kind) + payload


def command_packet(text: str) -> bytes:
    return packet(PACKET_COMMAND, text.encode() + b"\0")


def error_packet(text: str) -> bytes:
    return packet(PACKET_ERROR, text.encode() + b"\0")


def euler_xyz_deg(quat_wxyz: np.ndarray) -> tuple[float, float, float]:
    """QTM's default Euler angles (roll, pitch, yaw about rotated axes) of a quaternion:
    R = Rx(a1) Ry(a2) Rz(a3), so a2 = asin(R02), a1 = atan2(-R12, R22), a3 = atan2(-R01, R00)."""
    w, x, y, z = (float(v) for v in quat_wxyz)
    r00 = 1 - 2 * (y * y + z * z)
    r01 = 2 * (x * y - w * z)
    r02 = 2 * (x * z + w * y)
    r12 = 2 * (y * z - w * x)
    r22 = 1 - 2 * (x * x + y * y)
    a2 = math.asin(max(-1.0, min(1.0, r02)))
    return (math.degrees(math.atan2(-r12, r22)), math.degrees(a2),
            math.degrees(math.atan2(-r01, r00)))


def rotation_column_major(quat_wxyz: np.ndarray) -> tuple[float, ...]:
    w, x, y, z = (float(v) for v in quat_wxyz)
    r = ((1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)),
         (2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)),
         (2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)))
    return tuple(r[i][j] for j in range(3) for i in range(3))


def parameters_xml(bodies: tuple[str, ...], version: tuple[int, int]) -> str:
    """``GetParameters 6D``: the rigid bodies QTM has defined (one marker point at the origin
    each: the server streams poses, not markers), Euler angles named as QTM's default."""
    body_xml = "".join(
        f"<Body><Name>{name}</Name><RGBColor>255</RGBColor>"
        f"<Point><X>0</X><Y>0</Y><Z>0</Z></Point></Body>" for name in bodies)
    tag = f"QTM_Parameters_Ver_{version[0]}.{version[1]}"
    return (f"<{tag}><The_6D><Bodies>{len(bodies)}</Bodies>{body_xml}"
            "<Euler><First>Roll</First><Second>Pitch</Second><Third>Yaw</Third></Euler>"
            f"</The_6D></{tag}>")


@dataclass
class _Client:
    sock: socket.socket
    version: tuple[int, int] = (1, 1)
    inbox: bytes = b""
    components: tuple[int, ...] = ()
    udp_target: tuple[str, int] | None = None    # None with components: stream over TCP
    divisor: int = 1
    frames_sent: int = 0

    @property
    def streaming(self) -> bool:
        return bool(self.components)


@dataclass
class MocapStats:
    frames: int = 0
    sent: int = 0
    withheld: int = 0           # captured during an outage, never sent
    clients: int = 0
    commands: int = 0
    refused_commands: list[str] = field(default_factory=list)


class QtmServer:
    """The QTM RT server inside the world's loop: ``sockets()`` for its select, ``service(now)``
    every iteration (accepts, answers commands, captures and sends frames); returns when it
    next needs to run."""

    def __init__(self, cfg: MocapConfig, bodies: tuple[str, ...], poses: PoseSource) -> None:
        self.cfg, self.bodies, self.poses = cfg, bodies, poses
        self.rng = np.random.default_rng(cfg.seed)
        self.listener = self._listen(cfg.host, cfg.base_port)
        self.base_port = int(self.listener.getsockname()[1]) - 1
        self.udp = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.udp.bind((cfg.host, 0))
        self.clients: list[_Client] = []
        self.stats = MocapStats()
        self.outages: list[tuple[float, float]] = []    # (start, duration) [s]: no frames
        self._next_frame_s = 0.0
        self._frame = 0
        self._pending: deque[tuple[float, int, int, dict[str, Pose | None]]] = deque()
        self._now_s = 0.0
        self.captured: deque[tuple[float, tuple[float, float, float]]] = deque(maxlen=200)
        """(capture time, the drone's reported position as float32 [m]) of the latest frames,
        for the world to time the external position that comes back."""

    @staticmethod
    def _listen(host: str, base_port: int) -> socket.socket:
        if base_port:
            return QtmServer._bind_listener(host, base_port + 1)
        for _ in range(20):   # any free port P whose P - 1 is a port number too
            sock = QtmServer._bind_listener(host, 0)
            if sock.getsockname()[1] > 1:
                return sock
            sock.close()
        raise OSError("no free port pair for the mocap server")

    @staticmethod
    def _bind_listener(host: str, port: int) -> socket.socket:
        sock = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
        sock.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        sock.bind((host, port))
        sock.listen(4)
        sock.setblocking(False)
        return sock

    @property
    def uri(self) -> str:
        return f"qualisys://{self.cfg.host}:{self.base_port}"

    def sockets(self) -> list[socket.socket]:
        return [self.listener, *(c.sock for c in self.clients)]

    def close(self) -> None:
        for c in self.clients:
            c.sock.close()
        self.clients = []
        self.listener.close()
        self.udp.close()

    # ---- the loop ---------------------------------------------------------------------
    def service(self, now_s: float) -> float:
        self._now_s = now_s
        self._accept()
        for client in list(self.clients):
            self._read(client)
        period = 1.0 / self.cfg.rate_hz
        if now_s >= self._next_frame_s:
            self._capture(now_s)
            self._next_frame_s += period * max(1, math.floor((now_s - self._next_frame_s)
                                                             / period) + 1)
        while self._pending and self._pending[0][0] <= now_s:
            _, frame, stamp_us, bodies = self._pending.popleft()
            self._send_frame(frame, stamp_us, bodies)
        wake = self._next_frame_s
        if self._pending:
            wake = min(wake, self._pending[0][0])
        return wake

    def _accept(self) -> None:
        while True:
            try:
                sock, _ = self.listener.accept()
            except (BlockingIOError, InterruptedError):
                return
            except OSError:
                return
            sock.setblocking(False)
            sock.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
            client = _Client(sock)
            self.clients.append(client)
            self.stats.clients += 1
            self._send(client, command_packet(WELCOME))

    def _read(self, client: _Client) -> None:
        while True:
            try:
                data = client.sock.recv(4096)
            except (BlockingIOError, InterruptedError):
                break
            except OSError:
                data = b""
            if not data:
                self._drop(client)
                return
            client.inbox += data
        while len(client.inbox) >= 8:
            size, kind = struct.unpack_from("<II", client.inbox)
            if size < 8 or size > MAX_COMMAND_BYTES:
                self._drop(client)
                return
            if len(client.inbox) < size:
                return
            body, client.inbox = client.inbox[8:size], client.inbox[size:]
            if kind == PACKET_COMMAND:
                self.stats.commands += 1
                self._command(client, body.rstrip(b"\0").decode(errors="replace").strip())
            else:
                self._send(client, error_packet("Command parse error"))

    def _drop(self, client: _Client) -> None:
        with contextlib.suppress(OSError):
            client.sock.close()
        if client in self.clients:
            self.clients.remove(client)

    def _send(self, client: _Client, data: bytes) -> None:
        try:
            client.sock.sendall(data)
        except (BlockingIOError, OSError):
            self._drop(client)

    # ---- commands ---------------------------------------------------------------------
    def _command(self, client: _Client, text: str) -> None:
        words = text.split()
        verb = words[0].lower() if words else ""
        if verb == "version":
            self._version(client, words[1:])
        elif verb == "qtmversion":
            self._send(client, command_packet("QTM Version is flightctl SITL (RT protocol "
                                              f"{PROTOCOL_MAX[0]}.{PROTOCOL_MAX[1]})"))
        elif verb == "byteorder":
            self._send(client, command_packet("Byte order is little endian"))
        elif verb in ("getstate", "getlastevent"):
            self._send(client, packet(PACKET_EVENT, bytes([EVENT_CONNECTED])))
        elif verb == "getparameters":
            groups = {w.lower() for w in words[1:]}
            if groups & {"6d", "all"}:
                self._send(client, packet(PACKET_XML, parameters_xml(
                    self.bodies, client.version).encode() + b"\0"))
            else:
                self._refuse(client, text, "Parse error")
        elif verb == "streamframes":
            self._stream(client, text, words[1:])
        elif verb == "getcurrentframe":
            components = self._components(words[1:])
            if components is None:
                self._refuse(client, text, "Parse error")
            else:
                self._send(client, self._data_packet(self._frame, int(self._now_s * 1e6),
                                                     self._measure(), components))
        else:
            self._refuse(client, text, "Parse error")

    def _refuse(self, client: _Client, text: str, reason: str) -> None:
        self.stats.refused_commands.append(text[:80])
        self._send(client, error_packet(reason))

    def _version(self, client: _Client, args: list[str]) -> None:
        if not args:
            v = client.version
            self._send(client, command_packet(f"Version is {v[0]}.{v[1]}"))
            return
        try:
            major, minor = (int(p) for p in args[0].split("."))
        except ValueError:
            self._send(client, error_packet("Parse error"))
            return
        if PROTOCOL_MIN <= (major, minor) <= PROTOCOL_MAX:
            client.version = (major, minor)
            self._send(client, command_packet(f"Version set to {major}.{minor}"))
        else:
            self._send(client, error_packet("Version NOT supported"))

    @staticmethod
    def _components(words: list[str]) -> tuple[int, ...] | None:
        out = []
        for w in words:
            kind = COMPONENTS.get(w.lower())
            if kind is None:
                return None
            out.append(kind)
        return tuple(out) if out else None

    def _stream(self, client: _Client, text: str, args: list[str]) -> None:
        """StreamFrames Stop | (AllFrames | Frequency:N | FrequencyDivisor:N)
        [UDP[:ADDRESS]:PORT] COMPONENT..."""
        if args and args[0].lower() == "stop":
            client.components = ()
            return
        if not args:
            self._refuse(client, text, "Parse error")
            return
        rate, rest = args[0].lower(), args[1:]
        divisor = 1
        try:
            if rate.startswith("frequencydivisor:"):
                divisor = max(1, int(rate.split(":", 1)[1]))
            elif rate.startswith("frequency:"):
                divisor = max(1, round(self.cfg.rate_hz / float(rate.split(":", 1)[1])))
            elif rate != "allframes":
                raise ValueError(rate)
        except (ValueError, ZeroDivisionError):
            self._refuse(client, text, "Parse error")
            return
        target = None
        if rest and rest[0].lower().startswith("udp"):
            parts = rest[0].split(":")
            peer = client.sock.getpeername()[0]
            try:
                target = (parts[1], int(parts[2])) if len(parts) == 3 else (peer, int(parts[1]))
            except (IndexError, ValueError):
                self._refuse(client, text, "Parse error")
                return
            rest = rest[1:]
        components = self._components(rest)
        if components is None:
            self._refuse(client, text, "Parse error")
            return
        client.components, client.udp_target, client.divisor = components, target, divisor

    # ---- frames -----------------------------------------------------------------------
    def _measure(self) -> dict[str, Pose | None]:
        out: dict[str, Pose | None] = {}
        for name, pose in self.poses().items():
            if pose is None:
                out[name] = None
                continue
            pos, quat = pose
            noise = self.rng.standard_normal(3) * self.cfg.noise_m if self.cfg.noise_m else 0.0
            out[name] = (np.asarray(pos, dtype=float) + noise, np.asarray(quat, dtype=float))
        return out

    def _capture(self, now_s: float) -> None:
        self._frame += 1
        self.stats.frames += 1
        bodies = self._measure()
        drone = bodies.get(self.bodies[0])
        if drone is not None:
            x, y, z = (float(v) for v in
                       np.asarray(drone[0] * 1000.0, dtype=np.float32) / np.float32(1000.0))
            self.captured.append((now_s, (x, y, z)))
        if any(start <= now_s < start + dur for start, dur in self.outages):
            self.stats.withheld += 1
            return
        self._pending.append((now_s + self.cfg.latency_s, self._frame, int(now_s * 1e6), bodies))

    def _data_packet(self, frame: int, stamp_us: int, bodies: dict[str, Pose | None],
                     components: tuple[int, ...]) -> bytes:
        parts = []
        for kind in components:
            items = b""
            count = 0
            if kind in (COMPONENT_6D, COMPONENT_6D_EULER):
                for name in self.bodies:
                    pose = bodies.get(name)
                    count += 1
                    if pose is None:
                        n = 6 if kind == COMPONENT_6D_EULER else 12
                        items += struct.pack(f"<{n}f", *([math.nan] * n))
                        continue
                    mm = tuple(float(v) * 1000.0 for v in pose[0])
                    rot = euler_xyz_deg(pose[1]) if kind == COMPONENT_6D_EULER \
                        else rotation_column_major(pose[1])
                    items += struct.pack(f"<{3 + len(rot)}f", *mm, *rot)
            parts.append(struct.pack("<IIIHH", 16 + len(items), kind, count, 0, 0) + items)
        return packet(PACKET_DATA, struct.pack("<QII", stamp_us, frame, len(parts))
                      + b"".join(parts))

    def _send_frame(self, frame: int, stamp_us: int, bodies: dict[str, Pose | None]) -> None:
        for client in list(self.clients):
            if not client.streaming or frame % client.divisor:
                continue
            data = self._data_packet(frame, stamp_us, bodies, client.components)
            if client.udp_target is not None:
                with contextlib.suppress(OSError):
                    self.udp.sendto(data, client.udp_target)
            else:
                self._send(client, data)
            client.frames_sent += 1
            self.stats.sent += 1
