"""The p50 / p99 / max summary used by the flight summary, the log report and the benchmarks."""

from __future__ import annotations

import numpy as np


def p50_p99_max(values: np.ndarray) -> dict[str, float]:
    """p50, p99 and max of the finite entries of ``values``, in their own units (zeros when
    there are none: an empty flight, or a log column that is all NaN)."""
    a = np.asarray(values, float)
    a = a[np.isfinite(a)]
    if not a.size:
        return {"p50": 0.0, "p99": 0.0, "max": 0.0}
    return {"p50": float(np.percentile(a, 50)), "p99": float(np.percentile(a, 99)),
            "max": float(a.max())}
