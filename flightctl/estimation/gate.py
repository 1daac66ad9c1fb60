"""The glitch gate the platform filters share: a fix whose squared Mahalanobis distance
d^2 = y' S^-1 y (innovation y, its covariance S) exceeds a chi-square bound is not fused, but
never more than ``MAX_GATED_IN_ROW`` fixes in a row: a glitch is one fix, a run of them means
the filter has lost the platform, and the filter restarts on the next fix (fusing it with the
ordinary gain would leave the filter gating again and creeping towards the platform)."""

from __future__ import annotations

import numpy as np

GATE_CHI2_6DOF = 22.46        # 99.9 % of chi-square with 6 degrees of freedom
MAX_GATED_IN_ROW = 3


class GlitchGate:
    def __init__(self, chi2: float = GATE_CHI2_6DOF) -> None:
        self.chi2 = chi2
        self.in_row = 0
        self.lockouts = 0
        """Times the run limit forced a fix through."""

    def decide(self, y: np.ndarray, S: np.ndarray) -> str:
        """For the fix with innovation ``y`` and covariance ``S``: 'fuse', 'drop' (a glitch)
        or 'restart' (the filter must start over on this fix)."""
        return self.decide_distance(float(y @ np.linalg.solve(S, y)))

    def decide_distance(self, d2: float) -> str:
        """:meth:`decide` from the squared Mahalanobis distance d^2 = y' S^-1 y itself."""
        if d2 <= self.chi2:
            self.in_row = 0
            return "fuse"
        if self.in_row < MAX_GATED_IN_ROW:
            self.in_row += 1
            return "drop"
        self.in_row = 0
        self.lockouts += 1
        return "restart"
