"""Touchdown records: the first contact after flight, judged against the deck.

A contact counts as a touchdown after at least 0.3 s airborne. Its offset is in the deck frame
(x along the heading); speeds are relative to the surface touched (vertical: downward
positive); tilt is the angle between body z and world z; ``stayed`` is filled 1 s later.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from sim.plant import Impact, QuadrotorPlant
from sim.platform import DeckPose, MovingPlatform

MIN_AIRBORNE_S = 0.3
STAY_CHECK_S = 1.0
MARGIN_M = 0.01


@dataclass
class Touchdown:
    t_s: float
    surface: str
    offset_m: tuple[float, float]
    rel_speed_mps: tuple[float, float]   # horizontal, vertical (downward positive)
    tilt_deg: float
    inside_deck: bool                    # centre inside the deck with a 1 cm margin
    stayed: bool | None = None           # still on the deck 1 s later (None: not yet known)


class TouchdownTracker:
    def __init__(self, platform: MovingPlatform) -> None:
        self.platform = platform
        self.touchdowns: list[Touchdown] = []
        self._last_impact: Impact | None = None
        self._airborne_since: float | None = None

    def update(self, t: float, plant: QuadrotorPlant, pose: DeckPose) -> None:
        if not plant.contact:
            if self._airborne_since is None:
                self._airborne_since = t
        elif plant.impact is not None and plant.impact is not self._last_impact:
            self._last_impact = plant.impact
            if self._airborne_since is not None and t - self._airborne_since > MIN_AIRBORNE_S:
                self.touchdowns.append(self._touchdown(plant.impact, pose))
            self._airborne_since = None
        for td in self.touchdowns:
            if td.stayed is None and t - td.t_s >= STAY_CHECK_S:
                pos = plant.state.pos
                td.stayed = bool(td.surface == "deck" and plant.contact_surface == "deck"
                                 and self.platform.inside(pose, pos[0], pos[1], MARGIN_M))

    def _touchdown(self, imp: Impact, pose: DeckPose) -> Touchdown:
        dx, dy = pose.to_deck(imp.pos[0], imp.pos[1])
        _, qx, qy, _ = imp.quat
        tilt = math.degrees(math.acos(max(-1.0, min(1.0, 1 - 2 * (qx * qx + qy * qy)))))
        inside = imp.surface == "deck" and self.platform.inside(pose, imp.pos[0], imp.pos[1],
                                                                MARGIN_M)
        return Touchdown(imp.t_s, imp.surface, (dx, dy),
                         (math.hypot(imp.rel_vel[0], imp.rel_vel[1]), -imp.rel_vel[2]), tilt,
                         inside)
