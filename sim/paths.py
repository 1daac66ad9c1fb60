"""Platform paths: where the landing platform's deck centre is at time t (world ENU, SI).

Each path gives position, velocity and acceleration. The closed curves (ellipse, figure-8) are
parametrised by arc length so that the platform moves at exactly the requested speed:
with r(theta) the curve, s'(theta) = |r'(theta)|, theta'(s) = 1/|r'|, theta''(s) = -(r'.r'')/|r'|^4,

    v = r' theta'(s) V,     a = (r'' theta'(s)^2 + r' theta''(s)) V^2.

File paths (CSV ``t,x,y[,z]`` in s and m; GPX tracks converted to ENU at their first point with
pymap3d) are interpolated with a shape-preserving cubic (PCHIP), so they never overshoot
between fixes; after the last sample the platform stays put.
"""

from __future__ import annotations

import csv
import math
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from flightctl.errors import ConfigError

SCENARIOS = ("line", "ellipse", "figure8")


@dataclass(frozen=True)
class PathSample:
    pos: np.ndarray
    vel: np.ndarray
    acc: np.ndarray


class PlatformPath:
    """Base class: ``sample(t)`` gives the deck centre's motion at time t [s]."""

    name = "path"

    def sample(self, t: float) -> PathSample:  # pragma: no cover - interface
        raise NotImplementedError


class LinePath(PlatformPath):
    """Straight line along +x from the origin at constant speed."""

    name = "line"

    def __init__(self, speed_mps: float) -> None:
        self.speed = speed_mps

    def sample(self, t: float) -> PathSample:
        return PathSample(np.array([self.speed * t, 0.0, 0.0]),
                          np.array([self.speed, 0.0, 0.0]), np.zeros(3))


CurvePoint = Callable[[float], tuple[float, float, float, float, float, float]]


class ArcLengthCurve(PlatformPath):
    """A closed plane curve r(theta) travelled at constant speed (see the module docstring).

    ``point(theta)`` gives (x, y, x', y', x'', y'') at one theta in scalar arithmetic (the world
    samples the deck at 1 kHz, where numpy's small-array overhead dominated its step);
    ``dr`` is the same first derivative on an array of theta, for the arc-length table."""

    def __init__(self, point: CurvePoint, dr: Callable[[np.ndarray], np.ndarray],
                 speed_mps: float, samples: int = 20001) -> None:
        self.point, self.speed = point, speed_mps
        theta = np.linspace(0.0, 2.0 * np.pi, samples)
        ds = np.linalg.norm(dr(theta), axis=0)
        s = np.concatenate([[0.0], np.cumsum(0.5 * (ds[1:] + ds[:-1]) * np.diff(theta))])
        self.length = float(s[-1])
        self._s, self._theta = s, theta
        self.origin = point(0.0)[0:2]

    def sample(self, t: float) -> PathSample:
        s = (self.speed * t) % self.length
        th = float(np.interp(s, self._s, self._theta))
        x, y, dx, dy, ddx, ddy = self.point(th)
        n2 = dx * dx + dy * dy
        dth = 1.0 / math.sqrt(n2)
        ddth = -(dx * ddx + dy * ddy) / (n2 * n2)
        v2 = self.speed * self.speed
        return PathSample(
            np.array([x - self.origin[0], y - self.origin[1], 0.0]),
            np.array([dx * dth * self.speed, dy * dth * self.speed, 0.0]),
            np.array([(ddx * dth * dth + dx * ddth) * v2, (ddy * dth * dth + dy * ddth) * v2,
                      0.0]))


def ellipse_path(speed_mps: float, major_m: float = 1.0, minor_m: float = 0.5) -> ArcLengthCurve:
    """The paper's ellipse: axes 1 m by 0.5 m (semi-axes a = 0.5, b = 0.25), counter-clockwise,
    starting at the end of the major axis (moved to the origin):
    r = (a cos th, b sin th), r' = (-a sin th, b cos th), r'' = (-a cos th, -b sin th)."""
    a, b = major_m / 2.0, minor_m / 2.0

    def point(th: float) -> tuple[float, float, float, float, float, float]:
        c, s = math.cos(th), math.sin(th)
        return a * c, b * s, -a * s, b * c, -a * c, -b * s

    c = ArcLengthCurve(point, lambda th: np.vstack([-a * np.sin(th), b * np.cos(th)]),
                       speed_mps)
    c.name = "ellipse"
    return c


def figure8_path(speed_mps: float, width_m: float = 2.0) -> ArcLengthCurve:
    """Lemniscate of Gerono x = A sin(theta), y = A sin(theta) cos(theta), A = width/2:
    r' = (A cos th, A cos 2th), r'' = (-A sin th, -2 A sin 2th)."""
    A = width_m / 2.0

    def point(th: float) -> tuple[float, float, float, float, float, float]:
        s, c = math.sin(th), math.cos(th)
        s2, c2 = math.sin(2 * th), math.cos(2 * th)
        return A * s, A * s * c, A * c, A * c2, -A * s, -2 * A * s2

    c = ArcLengthCurve(point, lambda th: np.vstack([A * np.cos(th), A * np.cos(2 * th)]),
                       speed_mps)
    c.name = "figure8"
    return c


class SampledPath(PlatformPath):
    """A path through timed samples, PCHIP-interpolated, at rest after the last sample."""

    def __init__(self, name: str, t: np.ndarray, xyz: np.ndarray, time_scale: float = 1.0
                 ) -> None:
        # Imported here: scipy.interpolate costs 0.8 s to import, and a SITL world that flies
        # a named scenario (every test's) never needs it.
        from scipy.interpolate import PchipInterpolator

        self.name = name
        t = (t - t[0]) * time_scale
        self.t_end = float(t[-1])
        self._interp = PchipInterpolator(t, xyz - xyz[0], axis=0, extrapolate=False)
        self._d1 = self._interp.derivative(1)
        self._d2 = self._interp.derivative(2)
        self._end = xyz[-1] - xyz[0]

    def sample(self, t: float) -> PathSample:
        if t >= self.t_end:
            return PathSample(self._end.copy(), np.zeros(3), np.zeros(3))
        t = max(t, 0.0)
        return PathSample(np.asarray(self._interp(t), float), np.asarray(self._d1(t), float),
                          np.asarray(self._d2(t), float))


MAX_COORDINATE_M = 1e5
"""A path is in a local frame (metres from its origin); farther is a unit or frame mistake."""
MAX_DURATION_S = 1e6


def _check_samples(source: str, t: np.ndarray, xyz: np.ndarray) -> None:
    if t.size < 2:
        raise ConfigError(f"{source}: a path needs at least 2 samples, got {t.size}")
    bad = np.flatnonzero(~np.isfinite(np.column_stack([t, xyz])).all(axis=1))
    if bad.size:
        raise ConfigError(f"{source}: sample {bad[0] + 1} has a NaN or infinite value")
    far = np.flatnonzero(np.abs(xyz).max(axis=1) > MAX_COORDINATE_M)
    if far.size:
        raise ConfigError(f"{source}: sample {far[0] + 1} is {np.abs(xyz[far[0]]).max():.3g} m "
                          f"from the origin (at most {MAX_COORDINATE_M:g} m: a local frame)")
    if t.max() - t.min() > MAX_DURATION_S:
        raise ConfigError(f"{source}: the samples span {t.max() - t.min():.3g} s (at most "
                          f"{MAX_DURATION_S:g} s)")
    # The interpolator sees times and positions relative to the first sample: a difference
    # may overflow, and a step may round away (|t| near 2**52).
    with np.errstate(over="ignore", invalid="ignore"):
        rel = np.column_stack([t - t[0], xyz - xyz[0]])
    bad = np.flatnonzero(~np.isfinite(rel).all(axis=1))
    if bad.size:
        raise ConfigError(f"{source}: sample {bad[0] + 1} is too far from the first sample")
    step = np.diff(rel[:, 0])
    if np.any(step <= 0):
        i = int(np.flatnonzero(step <= 0)[0])
        raise ConfigError(f"{source}: time does not increase at sample {i + 2} "
                          f"(t = {t[i + 1]} after {t[i]})")


def _interpolated(source: str, name: str, t: np.ndarray, xyz: np.ndarray) -> SampledPath:
    """The PCHIP path, refused when its velocity or acceleration overflows between two
    samples (a huge jump in a tiny time step) instead of giving NaN or raising at run time."""
    path: SampledPath | None = None
    with np.errstate(all="ignore"):
        try:
            path = SampledPath(name, t, xyz)
            coef = np.concatenate([p.c for p in (path._interp, path._d1, path._d2)])
            bad = np.flatnonzero(~np.isfinite(coef).all(axis=(0, 2)))
        except ValueError:  # PCHIP's own slopes overflowed
            path = None
            slope = np.diff(xyz, axis=0) / np.diff(t)[:, None]
            bad = np.flatnonzero(~np.isfinite(slope).all(axis=1))
    if path is None or bad.size:
        i = int(bad[0]) if bad.size else 0
        raise ConfigError(f"{source}: samples {i + 1} to {i + 2} move too far in too little "
                          f"time to interpolate (t = {t[i]} to {t[i + 1]})")
    return path


def load_csv_path(path: Path, scale: float = 1.0) -> SampledPath:
    """CSV with a header ``t,x,y`` or ``t,x,y,z`` (s, m); positions multiplied by ``scale``."""
    source = str(path)
    try:
        with path.open(newline="", encoding="utf-8") as fh:
            reader = csv.reader(fh)
            rows = list(reader)
    except OSError as exc:
        raise ConfigError(f"{source}: cannot read: {exc}") from exc
    except UnicodeDecodeError as exc:
        raise ConfigError(f"{source}: not UTF-8 text (byte {exc.start})") from exc
    except csv.Error as exc:  # e.g. a field over the csv module's size limit
        raise ConfigError(f"{source}: line {reader.line_num}: {exc}") from exc
    if not rows:
        raise ConfigError(f"{source}: empty file")
    header = [h.strip().lower() for h in rows[0]]
    for col in ("t", "x", "y"):
        if col not in header:
            raise ConfigError(f"{source}: missing column {col!r} in header {rows[0]}")
    cols = [header.index(c) for c in ("t", "x", "y")]
    has_z = "z" in header
    if has_z:
        cols.append(header.index("z"))
    values = []
    for lineno, row in enumerate(rows[1:], start=2):
        if not row or all(not c.strip() for c in row):
            continue
        try:
            values.append([float(row[c]) for c in cols])
        except (ValueError, IndexError) as exc:
            raise ConfigError(f"{source}: line {lineno}: cannot read a number "
                              f"from {row}") from exc
    arr = np.array(values, float).reshape(-1, len(cols))
    if not has_z:
        arr = np.column_stack([arr, np.zeros(len(arr))])
    with np.errstate(over="ignore"):
        xyz = arr[:, 1:] * scale
    _check_samples(source, arr[:, 0], xyz)
    return _interpolated(source, path.stem, arr[:, 0], xyz)


def load_gpx_path(path: Path, scale: float = 1.0) -> SampledPath:
    """A GPX track (gpxpy), converted to ENU at its first point (pymap3d) and scaled.

    Elevation is dropped (the deck stays level): a car's GPS altitude noise is metres.
    """
    import gpxpy
    import gpxpy.gpx
    import pymap3d

    source = str(path)
    try:
        gpx = gpxpy.parse(path.read_text(encoding="utf-8"))
    except OSError as exc:
        raise ConfigError(f"{source}: cannot read: {exc}") from exc
    except UnicodeDecodeError as exc:
        raise ConfigError(f"{source}: not UTF-8 text (byte {exc.start})") from exc
    except gpxpy.gpx.GPXException as exc:
        raise ConfigError(f"{source}: not a valid GPX file: {' '.join(str(exc).split())}"
                          ) from exc
    points = [p for trk in gpx.tracks for seg in trk.segments for p in seg.points]
    if any(p.time is None for p in points):
        raise ConfigError(f"{source}: every track point needs a <time>")
    if len({p.time.utcoffset() is None for p in points}) > 1:  # type: ignore[union-attr]
        raise ConfigError(f"{source}: track point times mix UTC offsets and local times")
    if len(points) < 2:
        raise ConfigError(f"{source}: a path needs at least 2 track points, got {len(points)}")
    t0 = points[0].time
    t = np.array([(p.time - t0).total_seconds() for p in points])  # type: ignore[operator]
    lat = np.array([p.latitude for p in points], float)
    lon = np.array([p.longitude for p in points], float)
    bad = np.flatnonzero(~((np.abs(lat) <= 90.0) & (np.abs(lon) <= 180.0)))
    if bad.size:  # NaN and inf included; checked before the conversion warns about them
        i = int(bad[0])
        raise ConfigError(f"{source}: track point {i + 1}: lat {lat[i]}, lon {lon[i]} is not "
                          f"a position (latitude -90..90, longitude -180..180)")
    e, n, _ = pymap3d.geodetic2enu(lat, lon, 0.0, lat[0], lon[0], 0.0)
    with np.errstate(over="ignore"):
        xyz = np.column_stack([e, n, np.zeros_like(e)]) * scale
    _check_samples(source, t, xyz)
    return _interpolated(source, path.stem, t, xyz)


def make_path(scenario: str | None = None, path_file: str | Path | None = None,
              speed_mps: float = 1.0, path_scale: float = 1.0) -> PlatformPath:
    """A named scenario, or a CSV/GPX file."""
    if path_file is not None:
        p = Path(path_file)
        if p.suffix.lower() == ".gpx":
            return load_gpx_path(p, path_scale)
        return load_csv_path(p, path_scale)
    if not speed_mps > 0:
        raise ConfigError(f"--speed must be positive, got {speed_mps}")
    if scenario == "line":
        return LinePath(speed_mps)
    if scenario == "ellipse":
        return ellipse_path(speed_mps)
    if scenario == "figure8":
        return figure8_path(speed_mps)
    raise ConfigError(f"unknown scenario {scenario!r} (known: {', '.join(SCENARIOS)})")
