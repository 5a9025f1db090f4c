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


def student_cdf(z: float | np.ndarray, dof: int) -> np.ndarray:
    """The CDF of Student's t law with an integer number of degrees of freedom ``dof`` ≥ 1,
    elementwise, as a float64 array of ``z``'s shape (the finite sums of Abramowitz and
    Stegun 26.7.3-4 in θ = atan(z/√ν): no scipy). The law of the standard t, not the
    unit-variance one: scale ``z`` by √(ν/(ν − 2)) for that."""
    if isinstance(dof, bool) or not isinstance(dof, int | np.integer) or dof < 1:
        raise ValueError(f"dof must be a positive integer, got {dof!r}")
    z = np.asarray(z, dtype=np.float64)
    theta = np.arctan(np.abs(z) / math.sqrt(dof))
    s, c2 = np.sin(theta), np.cos(theta) ** 2
    if dof % 2 == 0:
        # A = sin θ (1 + ½ cos²θ + (1·3)/(2·4) cos⁴θ + … up to cos^(ν-2)θ)
        term, total = np.ones_like(z), np.ones_like(z)
        for k in range(1, dof // 2):
            term = term * c2 * (2 * k - 1) / (2 * k)
            total = total + term
        inside = s * total
    else:
        # A = (2/π)(θ + sin θ cos θ (1 + (2/3) cos²θ + … up to cos^(ν-3)θ)), ν > 1
        total = np.zeros_like(z)
        if dof > 1:
            term = np.ones_like(z)
            total = term.copy()
            for k in range(1, (dof - 1) // 2):
                term = term * c2 * (2 * k) / (2 * k + 1)
                total = total + term
            total = total * s * np.sqrt(c2)
        inside = (2.0 / math.pi) * (theta + total)
    return np.where(z >= 0, 0.5 + 0.5 * inside, 0.5 - 0.5 * inside)
