"""The measurement log-likelihood an IMM weighs its models by, written out for filterpy's
filters (filterpy builds a scipy multivariate_normal per call: 0.2 ms each, two per fix):

    log N(y; 0, S) = -(y' S^-1 y + log det S + dim_z log 2 pi) / 2,

from the innovation y, S and S^-1 the filter's last update computed.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np

_LOG_2PI = math.log(2.0 * math.pi)


class WrittenOutLikelihood:
    """Mixin before a filterpy filter class (KalmanFilter, UnscentedKalmanFilter): its
    ``log_likelihood`` in the closed form above, cached like filterpy's; a covariance that is
    not positive definite or a non-finite innovation falls back to filterpy's own handling."""

    _log_likelihood: float | None
    y: Any
    S: Any
    SI: Any

    @property
    def log_likelihood(self) -> float:
        if self._log_likelihood is None:
            y = np.ravel(self.y)
            sign, log_det = np.linalg.slogdet(self.S)
            if not (sign > 0 and math.isfinite(log_det) and np.isfinite(y).all()):
                return float(super().log_likelihood)  # type: ignore[misc]
            self._log_likelihood = -0.5 * (float(y @ self.SI @ y) + log_det
                                           + y.size * _LOG_2PI)
        return float(self._log_likelihood)
