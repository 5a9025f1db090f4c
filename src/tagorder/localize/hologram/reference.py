"""Plain numpy versions of the kernels' sums (the ground truth the tests compare against)."""

from __future__ import annotations

import numpy as np


def residuals(grid: np.ndarray, ant: np.ndarray, k: np.ndarray, theta: np.ndarray) -> np.ndarray:
    """``θ_i − k_i·|X_g − A_i|``, shape (G, K)."""
    d = np.linalg.norm(grid[:, None, :] - ant[None, :, :], axis=2)
    return theta[None, :] - k[None, :] * d


def _wrap(a: np.ndarray) -> np.ndarray:
    return np.angle(np.exp(1j * a))


def grouped(grid, ant, k, theta, w, row_start) -> np.ndarray:
    z = w[None, :] * np.exp(1j * residuals(grid, ant, k, theta))
    sums = np.add.reduceat(z, row_start[:-1], axis=1)
    return np.abs(sums).sum(axis=1)


def coherent(grid, ant, k, theta, w) -> np.ndarray:
    z = w[None, :] * np.exp(1j * residuals(grid, ant, k, theta))
    return np.abs(z.sum(axis=1))


def augmented(grid, ant, k, theta, w, sigma) -> np.ndarray:
    r = _wrap(residuals(grid, ant, k, theta))
    from scipy.special import erfc  # lazily: scipy.special costs ~0.3 s to import

    a = w[None, :] * erfc(np.abs(r) / (sigma * np.sqrt(2.0)))
    return np.abs((a * np.exp(1j * r)).sum(axis=1))


def differential(grid, ant, k, theta, w, row_start, sigma, robust) -> np.ndarray:
    r = residuals(grid, ant, k, theta)
    row_of = np.repeat(np.arange(len(row_start) - 1), np.diff(row_start))
    if robust:
        means = np.add.reduceat(w[None, :] * np.exp(1j * r), row_start[:-1], axis=1)
        ref = np.angle(means)[:, row_of]
    else:
        ref = r[:, row_start[:-1]][:, row_of]
    d = _wrap(r - ref)
    from scipy.special import erfc  # lazily: scipy.special costs ~0.3 s to import

    a = w[None, :] * erfc(np.abs(d) / (sigma * np.sqrt(2.0)))
    return np.abs((a * np.exp(1j * d)).sum(axis=1))
