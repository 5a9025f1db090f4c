"""Serial, single-point versions of the grouped objective for continuous refinement
(a parallel kernel called on one point pays its thread start-up on every call), and a
compiled Nelder–Mead on it (scipy's costs ~35 µs of Python per evaluation, ten times
the evaluation itself)."""

from __future__ import annotations

import math

import numba as nb
import numpy as np

from tagorder.localize.hologram.engine import Combine, Problem


@nb.njit(cache=True, fastmath=True)
def grouped_point(px, py, pz, ant, k, theta, w, row_start):  # pragma: no cover - compiled
    total = 0.0
    for r in range(row_start.shape[0] - 1):
        sr = 0.0
        si = 0.0
        for i in range(row_start[r], row_start[r + 1]):
            dx = px - ant[i, 0]
            dy = py - ant[i, 1]
            dz = pz - ant[i, 2]
            ph = theta[i] - k[i] * math.sqrt(dx * dx + dy * dy + dz * dz)
            sr += w[i] * math.cos(ph)
            si += w[i] * math.sin(ph)
        total += math.sqrt(sr * sr + si * si)
    return total


def grouped_value(problem: Problem, xyz_m: np.ndarray) -> float:
    """The normalised grouped image at one point (the same sum as the grouped kernel)."""
    if problem.combine is not Combine.GROUPED:
        raise ValueError("grouped_value needs a GROUPED problem")
    p = problem
    v = grouped_point(float(xyz_m[0]), float(xyz_m[1]), float(xyz_m[2]), p.ant_xyz_m,
                      p.k_rad_m, p.theta_rad, p.weight, p.row_start)
    n = p.norm()
    return v / n if n > 0 else v


@nb.njit(cache=True, fastmath=True)
def _neg_grouped(v, x0, free, lo, hi, ant, k, theta, w, row_start, norm):  # pragma: no cover
    p = x0.copy()
    for i in range(free.shape[0]):
        p[free[i]] = v[i]
    for a in range(3):
        p[a] = min(max(p[a], lo[a]), hi[a])
    return -grouped_point(p[0], p[1], p[2], ant, k, theta, w, row_start) / norm


@nb.njit(cache=True)
def _nelder_mead(x0, free, lo, hi, ant, k, theta, w, row_start, norm, step, xatol, fatol,
                 maxiter):  # pragma: no cover - compiled
    n = free.shape[0]
    sim = np.empty((n + 1, n))
    fsim = np.empty(n + 1)
    for j in range(n + 1):
        for i in range(n):
            sim[j, i] = x0[free[i]]
        if j > 0:
            sim[j, j - 1] += step
        fsim[j] = _neg_grouped(sim[j], x0, free, lo, hi, ant, k, theta, w, row_start, norm)
    order = np.argsort(fsim, kind="mergesort")
    sim = sim[order]
    fsim = fsim[order]
    it = 1  # scipy counts from 1: at most maxiter - 1 passes, nit = passes + 1
    while it < maxiter:
        dx = 0.0
        df = 0.0
        for j in range(1, n + 1):
            df = max(df, abs(fsim[0] - fsim[j]))
            for i in range(n):
                dx = max(dx, abs(sim[j, i] - sim[0, i]))
        if dx <= xatol and df <= fatol:
            break
        xbar = np.zeros(n)
        for j in range(n):
            xbar += sim[j]
        xbar /= n
        xr = 2.0 * xbar - sim[n]
        fxr = _neg_grouped(xr, x0, free, lo, hi, ant, k, theta, w, row_start, norm)
        shrink = False
        if fxr < fsim[0]:
            xe = 3.0 * xbar - 2.0 * sim[n]
            fxe = _neg_grouped(xe, x0, free, lo, hi, ant, k, theta, w, row_start, norm)
            if fxe < fxr:
                sim[n] = xe
                fsim[n] = fxe
            else:
                sim[n] = xr
                fsim[n] = fxr
        elif fxr < fsim[n - 1]:
            sim[n] = xr
            fsim[n] = fxr
        else:
            if fxr < fsim[n]:
                xc = 1.5 * xbar - 0.5 * sim[n]
                fxc = _neg_grouped(xc, x0, free, lo, hi, ant, k, theta, w, row_start, norm)
                if fxc <= fxr:
                    sim[n] = xc
                    fsim[n] = fxc
                else:
                    shrink = True
            else:
                xcc = 0.5 * xbar + 0.5 * sim[n]
                fxcc = _neg_grouped(xcc, x0, free, lo, hi, ant, k, theta, w, row_start, norm)
                if fxcc < fsim[n]:
                    sim[n] = xcc
                    fsim[n] = fxcc
                else:
                    shrink = True
            if shrink:
                for j in range(1, n + 1):
                    sim[j] = sim[0] + 0.5 * (sim[j] - sim[0])
                    fsim[j] = _neg_grouped(sim[j], x0, free, lo, hi, ant, k, theta, w,
                                           row_start, norm)
        it += 1
        order = np.argsort(fsim, kind="mergesort")
        sim = sim[order]
        fsim = fsim[order]
    out = x0.copy()
    for i in range(n):
        out[free[i]] = sim[0, i]
    for a in range(3):
        out[a] = min(max(out[a], lo[a]), hi[a])
    return out, -fsim[0], it


def refine_grouped(problem: Problem, x0_m: np.ndarray, region_m: np.ndarray, *,
                   step_m: float = 0.003, xatol_m: float = 5e-5, fatol: float = 1e-9,
                   maxiter: int = 600) -> tuple[np.ndarray, float, int]:
    """Maximise the normalised grouped image from ``x0_m`` by Nelder–Mead inside ``region_m``.

    The algorithm and stopping rule of ``scipy.optimize.minimize(method='Nelder-Mead')``
    (reflection 1, expansion 2, contraction ½, shrink ½; stop when every vertex is within
    ``xatol_m`` of the best and every value within ``fatol``), compiled, over the axes
    whose range in ``region_m`` (shape (3, 2)) is not a point, starting from a simplex of
    ``step_m`` edges; points outside the region are evaluated at their clipped position.

    Returns
    -------
    xyz_m : ndarray, shape (3,)
    value : float
        Normalised grouped image at ``xyz_m``.
    iterations : int
        As scipy's ``nit``.
    """
    if problem.combine is not Combine.GROUPED:
        raise ValueError("refine_grouped needs a GROUPED problem")
    region = np.asarray(region_m, dtype=np.float64)
    free = np.flatnonzero(region[:, 1] > region[:, 0]).astype(np.int64)
    x0 = np.clip(np.asarray(x0_m, dtype=np.float64), region[:, 0], region[:, 1])
    if len(free) == 0:
        return x0, grouped_value(problem, x0), 0
    p = problem
    n = p.norm()
    xyz, value, it = _nelder_mead(x0, free, region[:, 0].copy(), region[:, 1].copy(),
                                  p.ant_xyz_m, p.k_rad_m, p.theta_rad, p.weight, p.row_start,
                                  n if n > 0 else 1.0, step_m, xatol_m, fatol, maxiter)
    return xyz, float(value), int(it)
