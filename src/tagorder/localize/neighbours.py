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

from tagorder import C_M_S
from tagorder.localize.hologram import Combine, Grid, Problem, find_peak
from tagorder.localize.preprocess import VirtualArray


def cell_keys(va: VirtualArray, cell_m: float) -> np.ndarray:
    """An integer key per virtual antenna: its antenna port, channel and quantised
    position (so two tags' bins read from the same place on the same channel match)."""
    q = np.floor(va.xyz_m / cell_m).astype(np.int64) + (1 << 15)
    f = np.round(va.freq_hz / 1e4).astype(np.int64)
    ant = np.repeat(va.row_antenna, np.diff(va.row_start)).astype(np.int64)
    return ((((ant * 1_000_003 + f) * 65_536 + q[:, 0]) * 65_536 + q[:, 1]) * 65_536
            + q[:, 2])


def row_keys(va: VirtualArray) -> np.ndarray:
    """An integer key per virtual antenna naming its row across tags: its antenna port and
    channel (10 kHz), shape (K,), int64."""
    ant = np.repeat(va.row_antenna, np.diff(va.row_start)).astype(np.int64)
    return ant * 1_000_003 + np.round(va.freq_hz / 1e4).astype(np.int64)


def residual_phasor(va: VirtualArray, xyz_m: np.ndarray) -> np.ndarray:
    """Each virtual antenna's phasor de-rotated by the model at ``xyz_m`` (unit modulus)."""
    d = np.linalg.norm(va.xyz_m - xyz_m[None, :], axis=1)
    z = va.phasor * np.exp(-1j * va.mult * 4 * np.pi * va.freq_hz / C_M_S * d)
    return z / np.maximum(np.abs(z), 1e-12)


@dataclass(frozen=True, eq=False)
class ResidualTable:
    """A placed tag's residual phasors summed per cell, at its own estimate (what a
    neighbour's phases are corrected by).

    Attributes
    ----------
    key : ndarray, shape (C,), int64
        Distinct cell keys (:func:`cell_keys`), sorted.
    total : ndarray, shape (C,), complex
        Sum of the residual phasors in each cell.
    mult : int
        The tag's phase multiplier (1, or 2 with the π ambiguity).
    row : ndarray, shape (C,), int64
        The row of each cell (:func:`row_keys`: antenna port and channel).
    """

    key: np.ndarray
    total: np.ndarray
    mult: int
    row: np.ndarray


@dataclass(frozen=True, eq=False)
class JointTag:
    """What the joint refinement needs of one placed tag (built where it was placed).

    Attributes
    ----------
    problem : Problem
        Its grouped problem with the weights its own estimate used (positions, k and rows
        are reused by every relocation).
    phasor : ndarray, shape (K,), complex
        Its virtual antennas' phasors (:class:`~tagorder.localize.preprocess.VirtualArray`).
    mult : int
        Phase multiplier.
    region_m : ndarray, shape (3, 2)
    key : ndarray, shape (K,), int64
        Cell key of each virtual antenna.
    table : ResidualTable
        Its residuals at its own estimate.
    """

    problem: Problem
    phasor: np.ndarray
    mult: int
    region_m: np.ndarray
    key: np.ndarray
    table: ResidualTable


def joint_tag(va: VirtualArray, problem: Problem, region_m: np.ndarray,
              xyz_m: np.ndarray, cell_m: float) -> JointTag:
    """A placed tag's :class:`JointTag`: ``problem`` is its grouped problem of ``va`` with
    the weights its estimate ``xyz_m`` used."""
    if problem.combine is not Combine.GROUPED or problem.n_virtual != len(va):
        raise ValueError("joint_tag needs the tag's grouped problem of these virtual antennas")
    key = cell_keys(va, cell_m)
    return JointTag(problem, va.phasor, va.mult, region_m, key,
                    residual_table(va, xyz_m, key))


def residual_table(va: VirtualArray, xyz_m: np.ndarray, key: np.ndarray) -> ResidualTable:
    """The tag's residual phasors at ``xyz_m`` summed per cell (``key``: its virtual
    antennas' :func:`cell_keys`)."""
    r = residual_phasor(va, xyz_m)
    uk, first, inv = np.unique(key, return_index=True, return_inverse=True)
    total = np.bincount(inv, r.real, len(uk)) + 1j * np.bincount(inv, r.imag, len(uk))
    return ResidualTable(uk, total, va.mult, row_keys(va)[first])


def shared_cells(a: ResidualTable, key: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Where each of the cell keys ``key`` sits in ``a`` (a non-empty table, keys sorted)
    and whether ``a`` has that cell: (index into ``a``, hit), shapes (len(key),)."""
    pos = np.clip(np.searchsorted(a.key, key), 0, len(a.key) - 1)
    return pos, a.key[pos] == key


def residual_correlation(a: ResidualTable, b: ResidualTable, *, min_row_cells: int = 5,
                         min_cells: int = 12) -> float | None:
    """Correlation of two placed tags' residual phases over the cells both were read in.

    Each tag's residual (its phasors de-rotated at its own estimate, per cell) is taken
    about its own offset per row over those shared cells (the per-row model's residual),
    and the correlation is Σ r_a r_b / √(Σ r_a² Σ r_b²) over all of them. Near 1: the
    two tags see the same error (a reflector both see alike), which moves them together
    and not against each other; near 0: each tag's error is its own (the real
    recordings: 0.15-0.4 at the true positions, issue 9). Rows with fewer than
    ``min_row_cells`` shared cells are left out: about its own offset a row of n cells
    keeps n − 1 degrees of freedom, so thin rows add noise (independent errors, rows of
    two cells: sd 0.22 of the correlation; of five: 0.14) and little else; without the
    filter a tenth of the matched room's read rate switched some surveys of
    ``default``'s item 10 (8 -> 13 false alarms on 20 dev shelves). None where fewer
    than ``min_cells`` remain, the two tags' phase multipliers differ, or either
    residual is zero. ``a``'s keys must be sorted (as :func:`residual_table` makes
    them); ``b``'s may come in any order."""
    if a.mult != b.mult or len(a.key) == 0 or len(b.key) == 0:
        return None
    pos, hit = shared_cells(a, b.key)
    hit = np.flatnonzero(hit)
    rows, inv, cnt = np.unique(b.row[hit], return_inverse=True, return_counts=True)
    hit = hit[cnt[inv] >= min_row_cells]
    if len(hit) < min_cells:
        return None
    rows, inv = np.unique(b.row[hit], return_inverse=True)

    def about_rows(z: np.ndarray) -> np.ndarray:
        z = z / np.maximum(np.abs(z), 1e-300)
        s = np.bincount(inv, z.real, len(rows)) + 1j * np.bincount(inv, z.imag, len(rows))
        return np.angle(z * np.conj(s[inv]))

    ra, rb = about_rows(a.total[pos[hit]]), about_rows(b.total[hit])
    den = float(np.sqrt((ra ** 2).sum() * (rb ** 2).sum()))
    return float((ra * rb).sum()) / den if den > 0 else None


def relocation_grid(b: JointTag, xyz_b: np.ndarray, *, half_width_m: float = 0.02,
                    step_m: float = 0.002) -> Grid:
    """The grid tag b is located again on: ±``half_width_m`` along x and y around its own
    estimate (``step_m`` along x, 2.5 × that along y), its height kept."""
    region_m = b.region_m
    hw = np.where(region_m[:, 1] > region_m[:, 0], half_width_m, 0.0)
    hw[2] = 0.0
    return Grid.around(xyz_b, hw, np.array([step_m, 2.5 * step_m, step_m]), region_m)


def corrected_estimate(a: ResidualTable, b: JointTag, xyz_b: np.ndarray, *,
                       grid: Grid | None = None, min_cells: int = 12) -> np.ndarray | None:
    """Tag b located again on ``grid`` (default :func:`relocation_grid`) with its phases
    corrected by tag a's residuals, or None when the two share fewer than ``min_cells``
    cells."""
    if a.mult != b.mult or len(a.key) == 0:
        return None
    pos, hit = shared_cells(a, b.key)
    if hit.sum() < min_cells:
        return None
    corr = np.where(hit, a.total[pos], 0)
    corr = corr / np.maximum(np.abs(corr), 1e-12)
    p = b.problem
    prob = replace(p, theta_rad=np.ascontiguousarray(np.angle(b.phasor * np.conj(corr))),
                   weight=np.where(hit, p.weight, 0.0))
    pk, _ = find_peak(prob, grid if grid is not None else relocation_grid(b, xyz_b))
    return pk.xyz_m


RelocateTask = tuple[int, JointTag, np.ndarray, list[tuple[int, ResidualTable, float]]]
"""(j, tag j, its position, [(i, tag i's residual table, x_i), ...])."""


def relocate(task: RelocateTask) -> list[tuple[int, int, float]]:
    """Tag j located again against each neighbour i: the relative positions
    (i, j, x_j − x_i) of :func:`joint_positions` (a picklable unit of work)."""
    j, b, xyz_b, neighbours = task
    grid = relocation_grid(b, xyz_b)
    out = []
    for i, table, x_i in neighbours:
        p = corrected_estimate(table, b, xyz_b, grid=grid)
        if p is not None:
            out.append((i, j, float(p[0] - x_i)))
    return out


def joint_positions(x_abs: np.ndarray, pairs: list[tuple[int, int, float]], *,
                    prior_weight: float = 0.1) -> np.ndarray:
    """Least-squares positions from absolute estimates (weight ``prior_weight``) and
    relative ones (i, j, x_j − x_i) (weight 1); the pairs are used in sorted order, so
    the result does not depend on the order they were computed in."""
    pairs = sorted(pairs)
    n = len(x_abs)
    m = n + len(pairs)
    ij = np.array([(i, j) for i, j, _ in pairs], dtype=np.int64).reshape(-1, 2)
    r = np.arange(n, m)
    rows = np.concatenate([np.arange(n), r, r])
    cols = np.concatenate([np.arange(n), ij[:, 0], ij[:, 1]])
    vals = np.concatenate([np.full(n, prior_weight), -np.ones(len(pairs)),
                           np.ones(len(pairs))])
    from scipy.sparse import coo_matrix  # here: scipy.sparse costs ~0.2 s to import
    from scipy.sparse.linalg import lsqr

    a = coo_matrix((vals, (rows, cols)), shape=(m, n)).tocsr()
    rhs = np.concatenate([prior_weight * np.asarray(x_abs, dtype=np.float64),
                          [dx for _, _, dx in pairs]])
    return lsqr(a, rhs, atol=1e-12, btol=1e-12)[0]
