"""Compiled hologram kernels (numba, parallel over grid points, no temporaries).

Every kernel evaluates, for each grid point X and each virtual antenna i (rows of
virtual antennas that share one unknown phase offset are contiguous,
``row_start[r]:row_start[r+1]``), the residual phase ``r_i(X) = θ_i − k_i·|X − A_i|``
and combines the phasors ``e^{j r_i}``:

* ``grouped``: Σ_rows |Σ_{i∈row} w_i e^{j r_i}|  — each row's unknown offset cancels
  (the maximum-likelihood combination when every row has its own offset).
* ``coherent``: |Σ_i w_i e^{j r_i}|  — Tagoram NH (eq. 9), MobiTagbot eq. 3/4/6.
* ``augmented``: |Σ_i w_i·2F(|wrap r_i|; σ)·e^{j r_i}|  — Tagoram AH (eq. 10).
* ``differential``: Tagoram DAH (eq. 11), the difference taken against a per-row
  reference (the row's first virtual antenna, or the robust circular mean of the row).

The plain numpy versions of the same sums are in :mod:`.reference`; tests prove agreement.
:func:`tagorder.localize.hologram.engine.image` evaluates grouped and coherent problems with
the faster kernels of :mod:`.fast`; ``grouped_kernel`` and ``coherent_kernel`` here are the
straightforward compiled baseline that the fast ones are tested and benchmarked against.
"""

from __future__ import annotations

import math

import numba as nb
import numpy as np

_SQRT2 = math.sqrt(2.0)


@nb.njit(cache=True, fastmath=False, inline="always")
def _wrap(a: float) -> float:
    return (a + math.pi) % (2.0 * math.pi) - math.pi


@nb.njit(cache=True, inline="always")
def _gauss_sf2(x: float, sigma: float) -> float:
    # 2·F(x; 0, σ) with F the upper tail of N(0, σ): erfc(x / (σ√2)).
    return math.erfc(x / (sigma * _SQRT2))


@nb.njit(parallel=True, cache=True, fastmath=True)
def grouped_kernel(grid, ant, k, theta, w, row_start):  # pragma: no cover - compiled
    n_grid = grid.shape[0]
    n_rows = row_start.shape[0] - 1
    out = np.empty(n_grid)
    for g in nb.prange(n_grid):
        gx, gy, gz = grid[g, 0], grid[g, 1], grid[g, 2]
        total = 0.0
        for r in range(n_rows):
            sr = 0.0
            si = 0.0
            for i in range(row_start[r], row_start[r + 1]):
                dx = gx - ant[i, 0]
                dy = gy - ant[i, 1]
                dz = gz - ant[i, 2]
                ph = theta[i] - k[i] * math.sqrt(dx * dx + dy * dy + dz * dz)
                sr += w[i] * math.cos(ph)
                si += w[i] * math.sin(ph)
            total += math.sqrt(sr * sr + si * si)
        out[g] = total
    return out


@nb.njit(parallel=True, cache=True, fastmath=True)
def coherent_kernel(grid, ant, k, theta, w):  # pragma: no cover - compiled
    n_grid = grid.shape[0]
    n = ant.shape[0]
    out = np.empty(n_grid)
    for g in nb.prange(n_grid):
        gx, gy, gz = grid[g, 0], grid[g, 1], grid[g, 2]
        sr = 0.0
        si = 0.0
        for i in range(n):
            dx = gx - ant[i, 0]
            dy = gy - ant[i, 1]
            dz = gz - ant[i, 2]
            ph = theta[i] - k[i] * math.sqrt(dx * dx + dy * dy + dz * dz)
            sr += w[i] * math.cos(ph)
            si += w[i] * math.sin(ph)
        out[g] = math.sqrt(sr * sr + si * si)
    return out


@nb.njit(parallel=True, cache=True, fastmath=True)
def augmented_kernel(grid, ant, k, theta, w, sigma):  # pragma: no cover - compiled
    n_grid = grid.shape[0]
    n = ant.shape[0]
    out = np.empty(n_grid)
    for g in nb.prange(n_grid):
        gx, gy, gz = grid[g, 0], grid[g, 1], grid[g, 2]
        sr = 0.0
        si = 0.0
        for i in range(n):
            dx = gx - ant[i, 0]
            dy = gy - ant[i, 1]
            dz = gz - ant[i, 2]
            # h − θ as in Tagoram: the sign of the residual does not change |·|.
            ph = _wrap(theta[i] - k[i] * math.sqrt(dx * dx + dy * dy + dz * dz))
            a = w[i] * _gauss_sf2(abs(ph), sigma)
            sr += a * math.cos(ph)
            si += a * math.sin(ph)
        out[g] = math.sqrt(sr * sr + si * si)
    return out


@nb.njit(parallel=True, cache=True, fastmath=True)
def differential_kernel(grid, ant, k, theta, w, row_start, sigma, robust):  # pragma: no cover
    n_grid = grid.shape[0]
    n_rows = row_start.shape[0] - 1
    out = np.empty(n_grid)
    for g in nb.prange(n_grid):
        gx, gy, gz = grid[g, 0], grid[g, 1], grid[g, 2]
        sr = 0.0
        si = 0.0
        for r in range(n_rows):
            a0 = row_start[r]
            a1 = row_start[r + 1]
            if robust:
                mr = 0.0
                mi = 0.0
                for i in range(a0, a1):
                    dx = gx - ant[i, 0]
                    dy = gy - ant[i, 1]
                    dz = gz - ant[i, 2]
                    ph = theta[i] - k[i] * math.sqrt(dx * dx + dy * dy + dz * dz)
                    mr += w[i] * math.cos(ph)
                    mi += w[i] * math.sin(ph)
                ref = math.atan2(mi, mr)
            else:
                dx = gx - ant[a0, 0]
                dy = gy - ant[a0, 1]
                dz = gz - ant[a0, 2]
                ref = theta[a0] - k[a0] * math.sqrt(dx * dx + dy * dy + dz * dz)
            for i in range(a0, a1):
                dx = gx - ant[i, 0]
                dy = gy - ant[i, 1]
                dz = gz - ant[i, 2]
                ph = _wrap(theta[i] - k[i] * math.sqrt(dx * dx + dy * dy + dz * dz) - ref)
                a = w[i] * _gauss_sf2(abs(ph), sigma)
                sr += a * math.cos(ph)
                si += a * math.sin(ph)
        out[g] = math.sqrt(sr * sr + si * si)
    return out
