"""Peak search: coarse grid, then finer grids around the best peaks, then sub-grid
(parabolic) interpolation."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from tagorder.localize.hologram.engine import Problem, image
from tagorder.localize.hologram.grid import Grid


@dataclass
class Peak:
    """The best position found.

    Attributes
    ----------
    xyz_m : ndarray, shape (3,)
    value : float
        Normalised image value at the peak (1 = perfect fit).
    sharpness : float
        1 − (best competing lobe / peak) on the coarse image, in [0, 1].
    evaluations : int
        Kernel evaluations spent (grid points × virtual antennas).
    """

    xyz_m: np.ndarray
    value: float
    sharpness: float
    evaluations: int


def _subgrid(img: np.ndarray, grid: Grid, idx: tuple[int, int, int]) -> np.ndarray:
    """Parabolic interpolation of the peak along each axis with neighbours."""
    pos = np.array([grid.axes[a][idx[a]] for a in range(3)], dtype=np.float64)
    for a in range(3):
        n = grid.shape[a]
        i = idx[a]
        if n < 3 or i == 0 or i == n - 1:
            continue
        lo = list(idx)
        hi = list(idx)
        lo[a] -= 1
        hi[a] += 1
        y0, y1, y2 = img[tuple(lo)], img[idx], img[tuple(hi)]
        den = y0 - 2 * y1 + y2
        if den < 0:
            off = 0.5 * (y0 - y2) / den
            pos[a] += float(np.clip(off, -0.5, 0.5)) * grid.steps_m[a]
    return pos


def find_peak(problem: Problem, grid: Grid) -> tuple[Peak, np.ndarray]:
    """Evaluate ``grid`` and return the interpolated peak and the image, shape grid.shape."""
    img = image(problem, grid).reshape(grid.shape)
    flat = int(np.argmax(img))
    idx = grid.unravel(flat)
    pos = _subgrid(img, grid, idx)
    return Peak(pos, float(img[idx]), 0.0, grid.size * problem.n_virtual), img


def _lobe_sharpness(img: np.ndarray, idx: tuple[int, int, int], exclude_m: float,
                    grid: Grid) -> float:
    """1 − (highest value farther than ``exclude_m`` from the peak along x) / peak."""
    peak = img[idx]
    if peak <= 0:
        return 0.0
    xs = grid.axes[0]
    far = np.abs(xs - xs[idx[0]]) > exclude_m
    if not np.any(far):
        return 1.0
    other = img[far].max()
    return float(np.clip(1.0 - other / peak, 0.0, 1.0))


def search(
    problem: Problem,
    region_m: np.ndarray,
    *,
    coarse_step_m: float = 0.02,
    fine_step_m: float = 0.002,
    levels: int = 2,
    candidates: int = 3,
    lobe_exclude_m: float = 0.05,
) -> Peak:
    """Coarse-to-fine peak search over ``region_m`` (shape (3, 2)).

    The coarse grid is evaluated whole; the ``candidates`` best local maxima (at least
    ``lobe_exclude_m`` apart along x) are refined on grids ``levels`` times finer, down to
    ``fine_step_m``, and the best refined peak wins.
    """
    coarse = Grid.regular(region_m, coarse_step_m)
    img = image(problem, coarse).reshape(coarse.shape)
    evals = coarse.size * problem.n_virtual
    order = np.argsort(img.ravel())[::-1]
    picks: list[tuple[int, int, int]] = []
    for flat in order[: max(50, candidates * 20)]:
        idx = coarse.unravel(int(flat))
        x = coarse.axes[0][idx[0]]
        if all(abs(x - coarse.axes[0][p[0]]) > lobe_exclude_m for p in picks):
            picks.append(idx)
        if len(picks) >= candidates:
            break
    best: Peak | None = None
    sharp = _lobe_sharpness(img, picks[0], lobe_exclude_m, coarse)
    ratio = (fine_step_m / coarse_step_m) ** (1.0 / max(levels, 1))
    for idx in picks:
        center = _subgrid(img, coarse, idx)
        step = coarse_step_m
        value = float(img[idx])
        for _ in range(levels):
            new_step = step * ratio
            hw = np.where(np.array(coarse.shape) > 1, 2.0 * step, 0.0)
            g = Grid.around(center, hw, new_step, region_m)
            pk, _ = find_peak(problem, g)
            evals += pk.evaluations
            center, value, step = pk.xyz_m, pk.value, new_step
        if best is None or value > best.value:
            best = Peak(center, value, sharp, 0)
    assert best is not None
    best.evaluations = evals
    return best
