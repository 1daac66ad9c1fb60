"""How good a GPS platform fix is, from what the source reports beside it.

Reports, per source, each used while younger than ``report_timeout_s``:

- GPS_RAW_INT: fix type, ``h_acc`` (horizontal accuracy, mm; 0 = not reported), satellites
  (255 = not reported);
- EKF_STATUS_REPORT (ArduPilot) or ESTIMATOR_STATUS (PX4): the estimator's flags.

A fix is **refused** (``no_fix``) when the fresh GPS_RAW_INT says less than ``min_fix_type``
(a 3D fix), or the estimator reports no absolute horizontal position or a GPS glitch: the
autopilot then dead-reckons, and GLOBAL_POSITION_INT goes on without a GPS under it.

A fix is **landing grade** when a fresh GPS_RAW_INT reports at least ``landing_fix_type`` (RTK
fixed: centimetres; RTK float and a plain 3D fix are decimetres to metres, more than the 10 cm
deck), ``h_acc`` at most ``max_h_acc_m`` where reported and at least ``min_satellites`` where
reported. Otherwise the fix is tracked, and :attr:`Judgement.why` says why the landing waits.
Without any GPS_RAW_INT the quality is unknown, and that is not landing grade either.

Each fix carries ``sigma_m``, the reported ``h_acc`` when there is one: the predictor weighs it
(never below its configured sigma).
"""

from __future__ import annotations

from dataclasses import dataclass

from flightctl.beacon.mavlink import (
    EKF_GPS_GLITCHING,
    EKF_POS_HORIZ_ABS,
    EKF_UNINITIALIZED,
    ESTIMATOR_GPS_GLITCH,
    ESTIMATOR_POS_HORIZ_ABS,
    GPS_FIX_NAMES,
    GPS_FIX_TYPE_3D,
    GPS_FIX_TYPE_RTK_FIXED,
)

UNKNOWN_SATELLITES = 255


@dataclass(frozen=True)
class QualityConfig:
    """Fix-quality thresholds (module docstring)."""

    min_fix_type: int = GPS_FIX_TYPE_3D
    landing_fix_type: int = GPS_FIX_TYPE_RTK_FIXED
    max_h_acc_m: float = 0.05
    min_satellites: int = 6
    report_timeout_s: float = 2.0


@dataclass(frozen=True)
class Judgement:
    """One fix's quality: refused (``reject`` names why), else tracked, landing grade or not."""

    reject: str | None
    landing_ok: bool
    why: str
    fix_type: int | None
    sigma_m: float | None


@dataclass
class _Reports:
    gps: tuple[float, int, float | None, int | None] | None = None   # rx, type, h_acc, sats
    estimator: tuple[float, bool, str] | None = None                 # rx, ok, what is wrong


def fix_name(fix_type: int) -> str:
    return GPS_FIX_NAMES.get(fix_type, f"fix type {fix_type}")


class FixQuality:
    """The reports of every source, and the judgement of a fix (module docstring)."""

    def __init__(self, cfg: QualityConfig) -> None:
        self.cfg = cfg
        self._reports: dict[int, _Reports] = {}

    def gps_raw(self, src: int, rx_s: float, fix_type: int, h_acc_mm: int,
                satellites: int) -> None:
        """A GPS_RAW_INT report."""
        self._reports.setdefault(src, _Reports()).gps = (
            rx_s, int(fix_type), h_acc_mm / 1000.0 if h_acc_mm else None,
            None if satellites == UNKNOWN_SATELLITES else int(satellites))

    def ekf_status(self, src: int, rx_s: float, flags: int) -> None:
        """ArduPilot's EKF_STATUS_REPORT flags."""
        bad = "uninitialised" if flags & EKF_UNINITIALIZED else \
            "GPS glitching" if flags & EKF_GPS_GLITCHING else \
            "no absolute position" if not flags & EKF_POS_HORIZ_ABS else ""
        self._reports.setdefault(src, _Reports()).estimator = (rx_s, not bad, bad)

    def estimator_status(self, src: int, rx_s: float, flags: int) -> None:
        """PX4's ESTIMATOR_STATUS flags."""
        bad = "GPS glitch" if flags & ESTIMATOR_GPS_GLITCH else \
            "no absolute position" if not flags & ESTIMATOR_POS_HORIZ_ABS else ""
        self._reports.setdefault(src, _Reports()).estimator = (rx_s, not bad, bad)

    def judge(self, src: int, rx_s: float) -> Judgement:
        """The quality of a GPS fix from ``src`` arriving at ``rx_s``."""
        c = self.cfg
        r = self._reports.get(src, _Reports())
        gps = r.gps if r.gps is not None and rx_s - r.gps[0] <= c.report_timeout_s else None
        est = r.estimator if r.estimator is not None and \
            rx_s - r.estimator[0] <= c.report_timeout_s else None
        fix_type = gps[1] if gps is not None else None
        sigma = gps[2] if gps is not None else None
        if fix_type is not None and fix_type < c.min_fix_type:
            return Judgement("no_fix", False, fix_name(fix_type), fix_type, sigma)
        if est is not None and not est[1]:
            return Judgement("no_fix", False, f"estimator: {est[2]}", fix_type, sigma)
        if gps is None:
            why = "no fix quality: no GPS_RAW_INT" if r.gps is None else \
                f"no fix quality: GPS_RAW_INT older than {c.report_timeout_s:g} s"
            return Judgement(None, False, why, None, None)
        _, _, h_acc, sats = gps
        assert fix_type is not None
        if fix_type < c.landing_fix_type:
            return Judgement(None, False, f"{fix_name(fix_type)}, landing needs "
                             f"{fix_name(c.landing_fix_type)}", fix_type, sigma)
        if h_acc is not None and h_acc > c.max_h_acc_m:
            return Judgement(None, False, f"h_acc {h_acc * 100:.1f} cm > "
                             f"{c.max_h_acc_m * 100:.1f} cm", fix_type, sigma)
        if sats is not None and sats < c.min_satellites:
            return Judgement(None, False, f"{sats} satellites < {c.min_satellites}",
                             fix_type, sigma)
        return Judgement(None, True, fix_name(fix_type), fix_type, sigma)
