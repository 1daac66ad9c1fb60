"""One frame for the drone and the deck: the transform from the platform source's frame (a
GPS beacon's ENU at ``--origin``, a rover autopilot's local frame) into the drone's own
(Lighthouse, Loco or motion-capture origin), a yaw about the vertical and an offset, scale 1:

    p_drone = R(yaw) p_source + t,    v_drone = R(yaw) v_source,
    R(yaw) = [[cos, -sin, 0], [sin, cos, 0], [0, 0, 1]].

Measured (``flightctl align``) with the drone resting on the deck's centre while the deck is
driven (any path of at least ``MIN_SPREAD_M``): both sources see the same point, so over the
samples i (the deck's fixes interpolated at the drone's sample times) the least-squares fit

    min over yaw, t of  sum_i |p_drone,i - R(yaw) p_source,i - t|^2

is Kabsch's in the plane: with a_i, b_i the horizontal positions centred on their means,
yaw = atan2(sum a_x b_y - a_y b_x, sum a_x b_x + a_y b_y), t_xy = mean(b) - R mean(a), and
t_z = mean(z_drone - z_source) (the drone's resting height above the deck surface is then 0).
A drone placed off the deck's centre shifts t by that offset: it lands where it was placed.
"""

from __future__ import annotations

import json
import math
import time
from dataclasses import asdict, dataclass, replace
from pathlib import Path
from typing import Any

import numpy as np

from flightctl.errors import ConfigError
from flightctl.types import PlatformFix

MIN_SPREAD_M = 0.3
"""The deck must travel at least this far during the alignment (the yaw is unobservable
from a deck standing still)."""
MAX_RMS_M = 0.05
"""A fit leaving more than this horizontal rms residual is refused: the drone slid on the
deck, or one source's times are off (an RTK beacon's own 2 cm per axis leaves 2.8 cm)."""
DEFAULT_MAX_AGE_S = 12 * 3600.0
"""An alignment older than this is stale: a tripod, a base station or a rover's EKF origin
moves between sessions."""


@dataclass(frozen=True)
class Alignment:
    """The transform of the module docstring and how well it was measured."""

    yaw_rad: float
    offset_m: tuple[float, float, float]
    rms_m: float = 0.0        # horizontal residual of the fit
    samples: int = 0
    spread_m: float = 0.0
    created_unix_s: float = 0.0
    source: str = ""

    def apply(self, pos: np.ndarray, vel: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """A source-frame position [m] and velocity [m/s] in the drone's frame."""
        c, s = math.cos(self.yaw_rad), math.sin(self.yaw_rad)
        rot = np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])
        return rot @ np.asarray(pos, float) + np.asarray(self.offset_m), \
            rot @ np.asarray(vel, float)

    def age_s(self, now_unix_s: float | None = None) -> float:
        return (time.time() if now_unix_s is None else now_unix_s) - self.created_unix_s

    def describe(self) -> dict[str, Any]:
        """JSON-able, with the yaw in degrees beside it for people."""
        return {**asdict(self), "yaw_deg": round(math.degrees(self.yaw_rad), 4)}


IDENTITY = Alignment(0.0, (0.0, 0.0, 0.0), source="identity: the frames are one")


def travel_m(xy: np.ndarray) -> float:
    """How far the deck travelled: the largest extent of its (n, 2+) positions on x or y [m]."""
    xy = np.asarray(xy, float)
    return float(np.ptp(xy[:, :2], axis=0).max()) if xy.shape[0] >= 2 else 0.0


def fit_alignment(drone_xyz: np.ndarray, source_xyz: np.ndarray, source: str = "",
                  now_unix_s: float | None = None) -> Alignment:
    """The least-squares transform (module docstring) from matched (n, 3) positions; raises
    ConfigError when the deck did not travel far enough or the fit does not hold."""
    b, a = np.asarray(drone_xyz, float), np.asarray(source_xyz, float)
    if a.shape != b.shape or a.ndim != 2 or a.shape[1] != 3 or a.shape[0] < 10:
        raise ConfigError(f"alignment: need >= 10 matched positions, got {a.shape[0]}")
    ca, cb = a[:, :2] - a[:, :2].mean(axis=0), b[:, :2] - b[:, :2].mean(axis=0)
    spread = travel_m(a)
    if spread < MIN_SPREAD_M:
        raise ConfigError(f"alignment: the deck moved {spread:.2f} m; drive it at least "
                          f"{MIN_SPREAD_M} m with the drone resting on it")
    cross = float(np.sum(ca[:, 0] * cb[:, 1] - ca[:, 1] * cb[:, 0]))
    dot = float(np.sum(ca[:, 0] * cb[:, 0] + ca[:, 1] * cb[:, 1]))
    yaw = math.atan2(cross, dot)
    c, s = math.cos(yaw), math.sin(yaw)
    rot = np.array([[c, -s], [s, c]])
    t_xy = b[:, :2].mean(axis=0) - rot @ a[:, :2].mean(axis=0)
    t_z = float(np.mean(b[:, 2] - a[:, 2]))
    fit = Alignment(yaw, (float(t_xy[0]), float(t_xy[1]), t_z), samples=a.shape[0],
                    spread_m=spread, source=source,
                    created_unix_s=time.time() if now_unix_s is None else now_unix_s)
    moved = np.array([fit.apply(p, np.zeros(3))[0] for p in a])
    rms = float(np.sqrt(np.mean(np.sum((moved[:, :2] - b[:, :2]) ** 2, axis=1))))
    if rms > MAX_RMS_M:
        raise ConfigError(f"alignment: the fit leaves {rms * 100:.1f} cm rms (over "
                          f"{MAX_RMS_M * 100:.0f} cm): did the drone slide on the deck, or "
                          f"are the beacon's latency and the link's set right?")
    return replace(fit, rms_m=rms)


def write_alignment(fit: Alignment, path: str | Path) -> Path:
    out = Path(path)
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(json.dumps(fit.describe(), indent=2) + "\n")
    return out


def load_alignment(path: str | Path, max_age_s: float = DEFAULT_MAX_AGE_S,
                   now_unix_s: float | None = None) -> Alignment:
    """The alignment ``flightctl align`` wrote; ConfigError (one line) when the file is
    missing, not one, or older than ``max_age_s``."""
    p = Path(path)
    try:
        data = json.loads(p.read_text())
        ox, oy, oz = (float(v) for v in data["offset_m"])
        fit = Alignment(float(data["yaw_rad"]), (ox, oy, oz),
                        float(data.get("rms_m", 0.0)), int(data.get("samples", 0)),
                        float(data.get("spread_m", 0.0)), float(data["created_unix_s"]),
                        str(data.get("source", "")))
    except FileNotFoundError:
        raise ConfigError(f"{p}: no alignment file (flightctl align writes it)") from None
    except (OSError, ValueError, KeyError, TypeError) as exc:
        raise ConfigError(f"{p}: not an alignment file ({exc.__class__.__name__}: {exc})"
                          ) from None
    if not all(math.isfinite(v) for v in (fit.yaw_rad, *fit.offset_m)):
        raise ConfigError(f"{p}: offset_m needs 3 finite values and yaw_rad a finite one")
    age = fit.age_s(now_unix_s)
    if age > max_age_s:
        raise ConfigError(f"{p}: the alignment is {age / 3600:.1f} h old (over "
                          f"{max_age_s / 3600:.1f} h): run flightctl align again")
    return fit


class AlignedFeed:
    """A platform feed whose fixes are moved into the drone's frame by ``alignment``."""

    def __init__(self, feed: Any, alignment: Alignment) -> None:
        self.feed, self.alignment = feed, alignment
        self._seen: tuple[int, PlatformFix] | None = None

    def latest(self) -> PlatformFix | None:
        fix = self.feed.latest()
        if fix is None:
            return None
        if self._seen is not None and self._seen[0] == fix.seq:
            return self._seen[1]
        pos, vel = self.alignment.apply(np.asarray(fix.pos), np.asarray(fix.vel))
        (px, py, pz), (vx, vy, vz) = pos.tolist(), vel.tolist()
        moved = PlatformFix(fix.seq, fix.t_s, (px, py, pz), (vx, vy, vz), fix.landing_ok,
                            fix.sigma_m)
        self._seen = (fix.seq, moved)
        return moved

    def __getattr__(self, name: str) -> Any:
        return getattr(self.feed, name)   # drain_events, stats, heartbeat_age_s, ...
