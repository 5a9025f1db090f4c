"""Joint refinement of neighbouring tags from their phase differences.

Two books a couple of centimetres apart see nearly the same multipath, the same antenna
phase-centre error and the same odometry error: their phase residuals at the same reader
position and channel are strongly correlated. So tag b's phases are corrected by tag a's
residual phase at the matching (antenna, channel, position) cell — with a placed at its own
estimate — and b is located again: the common errors cancel and what remains measures the
*relative* position x_b − x_a. All pairwise relative positions and the absolute estimates
are then combined by least squares (a weak prior on the absolute estimates fixes the common
shift) and the tags are ranked by the result.
"""

from __future__ import annotations

from dataclasses import dataclass, replace

import numpy as np
from scipy.sparse import lil_matrix
from scipy.sparse.linalg import lsqr

from tagorder import C_M_S
from tagorder.localize.hologram import Combine, Grid, find_peak
from tagorder.localize.preprocess import VirtualArray


@dataclass(frozen=True, eq=False)
class Cells:
    """A tag's virtual antennas keyed by (row antenna, row frequency, position cell)."""

    key: np.ndarray  # (K,) int64 cell key of each virtual antenna
    va: VirtualArray


def cell_keys(va: VirtualArray, cell_m: float) -> np.ndarray:
    """An integer key per virtual antenna: its antenna port, channel and quantised
    position (so two tags' bins read from the same place on the same channel match)."""
    q = np.floor(va.xyz_m / cell_m).astype(np.int64) + (1 << 15)
    f = np.round(va.freq_hz / 1e4).astype(np.int64)
    ant = np.repeat(va.row_antenna, np.diff(va.row_start)).astype(np.int64)
    return ((((ant * 1_000_003 + f) * 65_536 + q[:, 0]) * 65_536 + q[:, 1]) * 65_536
            + q[:, 2])


def residual_phasor(va: VirtualArray, xyz_m: np.ndarray) -> np.ndarray:
    """Each virtual antenna's phasor de-rotated by the model at ``xyz_m`` (unit modulus)."""
    d = np.linalg.norm(va.xyz_m - xyz_m[None, :], axis=1)
    z = va.phasor * np.exp(-1j * va.mult * 4 * np.pi * va.freq_hz / C_M_S * d)
    return z / np.maximum(np.abs(z), 1e-12)


def corrected_estimate(a: Cells, xyz_a: np.ndarray, b: Cells, xyz_b: np.ndarray,
                       region_m: np.ndarray, weight_b: np.ndarray, *,
                       half_width_m: float = 0.02, step_m: float = 0.002,
                       min_cells: int = 12) -> np.ndarray | None:
    """Tag b located again with its phases corrected by tag a's residuals, or None when
    the two share fewer than ``min_cells`` cells."""
    if a.va.mult != b.va.mult:
        return None
    ra = residual_phasor(a.va, xyz_a)
    uk, inv = np.unique(a.key, return_inverse=True)
    mean_a = np.bincount(inv, ra.real, len(uk)) + 1j * np.bincount(inv, ra.imag, len(uk))
    pos = np.searchsorted(uk, b.key)
    pos = np.clip(pos, 0, len(uk) - 1)
    hit = uk[pos] == b.key
    if hit.sum() < min_cells:
        return None
    corr = np.where(hit, mean_a[pos], 0)
    corr = corr / np.maximum(np.abs(corr), 1e-12)
    va = b.va
    phasor = va.phasor * np.conj(corr)
    w = np.where(hit, weight_b, 0.0)
    vb = replace(va, phasor=phasor)
    prob = vb.problem(Combine.GROUPED, w)
    hw = np.where(region_m[:, 1] > region_m[:, 0], half_width_m, 0.0)
    hw[2] = 0.0
    g = Grid.around(xyz_b, hw, np.array([step_m, 2.5 * step_m, step_m]), region_m)
    pk, _ = find_peak(prob, g)
    return pk.xyz_m


def joint_positions(x_abs: np.ndarray, pairs: list[tuple[int, int, float]], *,
                    prior_weight: float = 0.1) -> np.ndarray:
    """Least-squares positions from absolute estimates (weight ``prior_weight``) and
    relative ones (i, j, x_j − x_i) (weight 1)."""
    n = len(x_abs)
    m = n + len(pairs)
    a = lil_matrix((m, n))
    rhs = np.zeros(m)
    for i in range(n):
        a[i, i] = prior_weight
        rhs[i] = prior_weight * x_abs[i]
    for r, (i, j, dx) in enumerate(pairs, start=n):
        a[r, i] = -1.0
        a[r, j] = 1.0
        rhs[r] = dx
    return lsqr(a.tocsr(), rhs, atol=1e-12, btol=1e-12)[0]
