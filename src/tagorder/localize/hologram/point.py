"""Serial, single-point versions of the grouped objective for continuous refinement
(a parallel kernel called on one point pays its thread start-up on every call)."""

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
