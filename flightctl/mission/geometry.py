"""Plane geometry the mission predicates use (world ENU, metres, seconds)."""

from __future__ import annotations

import math
from collections.abc import Sequence


def horizontal_error(vehicle_pos_m: Sequence[float], deck_pos_m: Sequence[float]) -> float:
    """Horizontal (x-y) distance from the vehicle to the deck centre [m], world ENU."""
    return math.hypot(vehicle_pos_m[0] - deck_pos_m[0], vehicle_pos_m[1] - deck_pos_m[1])


def relative_speed(vehicle_vel_mps: Sequence[float], deck_vel_mps: Sequence[float]) -> float:
    """Horizontal (x-y) speed of the vehicle relative to the deck [m/s], world ENU."""
    return math.hypot(vehicle_vel_mps[0] - deck_vel_mps[0], vehicle_vel_mps[1] - deck_vel_mps[1])


def deck_frame_offset(vehicle_xy: Sequence[float], deck_xy: Sequence[float],
                      deck_heading_rad: float) -> tuple[float, float]:
    """The vehicle's horizontal offset from the deck centre in the deck frame [m].

    The deck frame's x axis points along the deck heading, y 90 degrees to its left; the heading
    is measured in world ENU from +x (east) counter-clockwise (towards north), in radians.
    """
    ex, ey = vehicle_xy[0] - deck_xy[0], vehicle_xy[1] - deck_xy[1]
    c, s = math.cos(deck_heading_rad), math.sin(deck_heading_rad)
    return c * ex + s * ey, -s * ex + c * ey
