"""The standard normal CDF without importing scipy (0.3–0.6 s on a fresh process; the CLI's
``locate`` path needs only Φ)."""

from __future__ import annotations

import math

import numpy as np

_ERFC = np.frompyfunc(math.erfc, 1, 1)


def normal_cdf(z: float | np.ndarray) -> float | np.ndarray:
    """Φ(z) = ½ erfc(−z/√2), elementwise; a float for a scalar, float64 array otherwise
    (same shape as ``z``). Exact to double precision (``math.erfc``); meant for the few
    values per tag the ordering needs, not for big arrays."""
    if np.ndim(z) == 0:
        return 0.5 * math.erfc(-float(z) / math.sqrt(2.0))
    return 0.5 * _ERFC(-np.asarray(z, dtype=np.float64) / math.sqrt(2.0)).astype(np.float64)
