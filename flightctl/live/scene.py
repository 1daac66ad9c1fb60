"""One tick as Foxglove messages, the same for the live view and the flight log.

Frames: ``world`` (ENU, the drone's positioning frame), ``drone`` (body FLU: the estimate's
position and its ZYX attitude), ``deck`` (the deck estimate's surface centre, x along its
heading, the direction of its velocity). Topics:

- ``/tf`` (foxglove.FrameTransforms): world -> drone, world -> deck;
- ``/scene`` (foxglove.SceneUpdate): the deck's box, the drone, the MPC's target, the platform
  prediction over the horizon and the MPC's planned path (when it computes one);
- ``/flight/tick`` (JSON): what a plot wants per tick (errors, commands, thrust, battery,
  link, phase, solve time);
- ``/flight/log`` (foxglove.Log): the loop's events (phases, safety actions).

The quaternion of a ZYX attitude (roll phi, pitch theta, yaw psi):

    w = c(phi/2) c(theta/2) c(psi/2) + s(phi/2) s(theta/2) s(psi/2)
    x = s(phi/2) c(theta/2) c(psi/2) - c(phi/2) s(theta/2) s(psi/2)
    y = c(phi/2) s(theta/2) c(psi/2) + s(phi/2) c(theta/2) s(psi/2)
    z = c(phi/2) c(theta/2) s(psi/2) - s(phi/2) s(theta/2) c(psi/2)
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np
from foxglove.messages import (
    Color,
    CubePrimitive,
    FrameTransform,
    FrameTransforms,
    LinePrimitive,
    LinePrimitiveLineType,
    Log,
    LogLevel,
    Point3,
    Pose,
    Quaternion,
    SceneEntity,
    SceneUpdate,
    SpherePrimitive,
    Timestamp,
    Vector3,
)

TF_TOPIC, SCENE_TOPIC, TICK_TOPIC, LOG_TOPIC = "/tf", "/scene", "/flight/tick", "/flight/log"
FOXGLOVE_TOPICS: dict[str, Any] = {TF_TOPIC: FrameTransforms, SCENE_TOPIC: SceneUpdate,
                                   LOG_TOPIC: Log}
"""The Foxglove-schema topics and their message types (protobuf, the SDK's schemas)."""
DRONE_SIZE_M = (0.092, 0.092, 0.03)      # a Crazyflie 2.x, motor to motor
MIN_HEADING_SPEED_MPS = 0.05
WARNING_EVENTS = ("safety", "abort", "overrun_streak", "stage_exception")

TICK_JSON_SCHEMA: dict[str, Any] = {
    "type": "object", "title": "flightctl.LiveTick",
    "properties": {name: {"type": kind} for name, kind in (
        ("t", "number"), ("phase", "string"), ("error_x_m", "number"), ("error_y_m", "number"),
        ("error_z_m", "number"), ("distance_m", "number"), ("height_above_deck_m", "number"),
        ("roll_cmd_rad", "number"), ("pitch_cmd_rad", "number"),
        ("yaw_rate_cmd_rads", "number"), ("thrust_cmd_n", "number"), ("battery_v", "number"),
        ("telemetry_age_s", "number"), ("platform_age_s", "number"), ("solve_ms", "number"),
        ("compute_ms", "number"), ("safety_action", "string"), ("solver_status", "string"))}}


def stamp(t_ns: int) -> Timestamp:
    return Timestamp(sec=t_ns // 1_000_000_000, nsec=t_ns % 1_000_000_000)


def zyx_quaternion(phi: float, theta: float, psi: float) -> Quaternion:
    cr, sr = math.cos(phi / 2), math.sin(phi / 2)
    cp, sp = math.cos(theta / 2), math.sin(theta / 2)
    cy, sy = math.cos(psi / 2), math.sin(psi / 2)
    return Quaternion(x=sr * cp * cy - cr * sp * sy, y=cr * sp * cy + sr * cp * sy,
                      z=cr * cp * sy - sr * sp * cy, w=cr * cp * cy + sr * sp * sy)


def _finite(v: Any) -> bool:
    return v is not None and bool(np.all(np.isfinite(np.asarray(v, float))))


def _num(v: float) -> float | None:
    return float(v) if math.isfinite(v) else None


def _vec3(v: Any) -> Vector3:
    return Vector3(x=float(v[0]), y=float(v[1]), z=float(v[2]))


def _line(points: Any, rgba: tuple[float, float, float, float], width: float) -> LinePrimitive:
    pts = [Point3(x=float(p[0]), y=float(p[1]), z=float(p[2])) for p in points
           if np.all(np.isfinite(p))]
    return LinePrimitive(type=LinePrimitiveLineType.LineStrip, thickness=width,
                         scale_invariant=True, points=pts, color=Color(r=rgba[0], g=rgba[1],
                                                                       b=rgba[2], a=rgba[3]))


def planned_positions(r: Any) -> np.ndarray | None:
    """The MPC's predicted positions of tick record ``r`` (N+1, 3), computed here when the
    controller left them to be (``r.plan``); None when it planned nothing."""
    plan = getattr(r, "plan", None)
    if plan is not None:
        return np.asarray(plan.positions())
    if r.plan_pos is not None and np.isfinite(r.plan_pos[1:]).any():
        return np.asarray(r.plan_pos)
    return None


class SceneBuilder:
    """Builds each tick's messages; remembers the deck's last heading (a deck at rest keeps
    the one it had)."""

    def __init__(self, deck_length_m: float = 0.2, deck_width_m: float = 0.1) -> None:
        self.deck_size = (deck_length_m, deck_width_m, 0.01)
        self.deck_heading = 0.0

    def transforms(self, r: Any, t_ns: int) -> FrameTransforms | None:
        x = r.x_est
        if not _finite(x[:3]) or not _finite(x[6:9]):
            return None
        ts = stamp(t_ns)
        out = [FrameTransform(timestamp=ts, parent_frame_id="world", child_frame_id="drone",
                              translation=_vec3(x[:3]),
                              rotation=zyx_quaternion(float(x[6]), float(x[7]), float(x[8])))]
        if _finite(r.platform_pos):
            v = r.platform_vel
            if _finite(v) and math.hypot(v[0], v[1]) >= MIN_HEADING_SPEED_MPS:
                self.deck_heading = math.atan2(float(v[1]), float(v[0]))
            out.append(FrameTransform(timestamp=ts, parent_frame_id="world",
                                      child_frame_id="deck", translation=_vec3(r.platform_pos),
                                      rotation=zyx_quaternion(0.0, 0.0, self.deck_heading)))
        return FrameTransforms(transforms=out)

    def scene(self, r: Any, t_ns: int) -> SceneUpdate:
        ts = stamp(t_ns)
        box = Pose(position=Vector3(x=0.0, y=0.0, z=-self.deck_size[2] / 2),
                   orientation=Quaternion(x=0.0, y=0.0, z=0.0, w=1.0))
        ident = Pose(position=Vector3(x=0.0, y=0.0, z=0.0),
                     orientation=Quaternion(x=0.0, y=0.0, z=0.0, w=1.0))
        entities = [
            SceneEntity(timestamp=ts, frame_id="deck", id="deck", frame_locked=True,
                        cubes=[CubePrimitive(pose=box, size=_vec3(self.deck_size),
                                             color=Color(r=0.2, g=0.6, b=1.0, a=0.8))]),
            SceneEntity(timestamp=ts, frame_id="drone", id="drone", frame_locked=True,
                        cubes=[CubePrimitive(pose=ident, size=_vec3(DRONE_SIZE_M),
                                             color=Color(r=1.0, g=0.5, b=0.1, a=0.9))]),
        ]
        if _finite(r.target_pos):
            entities.append(SceneEntity(
                timestamp=ts, frame_id="world", id="target",
                spheres=[SpherePrimitive(pose=Pose(position=_vec3(r.target_pos),
                                                   orientation=Quaternion(x=0.0, y=0.0, z=0.0,
                                                                          w=1.0)),
                                         size=Vector3(x=0.03, y=0.03, z=0.03),
                                         color=Color(r=0.1, g=0.9, b=0.2, a=0.9))]))
        lines = []
        if r.preview_pos is not None:
            lines.append(_line(r.preview_pos, (0.2, 0.6, 1.0, 1.0), 2.0))
        plan = planned_positions(r)
        if plan is not None:
            lines.append(_line(plan, (1.0, 0.5, 0.1, 1.0), 2.0))
        if lines:
            entities.append(SceneEntity(timestamp=ts, frame_id="world", id="horizon",
                                        lines=lines))
        return SceneUpdate(entities=entities)

    @staticmethod
    def tick(r: Any) -> dict[str, Any]:
        x, deck, c = r.x_est, r.platform_pos, r.command
        err = (x[:3] - deck) if _finite(x[:3]) and _finite(deck) else np.full(3, math.nan)
        return {"t": round(float(r.t), 4), "phase": r.phase,
                "error_x_m": _num(err[0]), "error_y_m": _num(err[1]), "error_z_m": _num(err[2]),
                "distance_m": _num(float(math.hypot(err[0], err[1]))),
                "height_above_deck_m": _num(err[2]),
                "roll_cmd_rad": _num(c.roll_rad), "pitch_cmd_rad": _num(c.pitch_rad),
                "yaw_rate_cmd_rads": _num(c.yaw_rate_rads), "thrust_cmd_n": _num(c.thrust_n),
                "battery_v": _num(r.vbat_v), "telemetry_age_s": _num(r.telemetry_age_s),
                "platform_age_s": _num(r.platform_age_s), "solve_ms": _num(r.solve_ms),
                "compute_ms": _num(r.compute_ms), "safety_action": r.safety_action,
                "solver_status": r.solver_status}

    @staticmethod
    def log(t_ns: int, kind: str, data: dict[str, Any]) -> Log:
        level = LogLevel.Warning if kind in WARNING_EVENTS else LogLevel.Info
        detail = ", ".join(f"{k}={v}" for k, v in data.items())
        return Log(timestamp=stamp(t_ns), level=level, message=f"{kind}: {detail}",
                   name="flightctl")
