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
    coarse_step_m: float | tuple[float, float, float] = (0.02, 0.03, 0.0),
    fine_step_m: float = 0.002,
    levels: int = 2,
    candidates: int = 3,
    lobe_exclude_m: float = 0.05,
) -> Peak:
    """Coarse-to-fine peak search over ``region_m`` (shape (3, 2)).

    The coarse grid (``coarse_step_m`` per axis; a step of 0 collapses that axis to the
    middle of its range, e.g. height, which the phase along the path hardly depends on)
    is evaluated whole; the ``candidates`` best local maxima (at least ``lobe_exclude_m``
    apart along x) are refined ``levels`` times on grids around them — a collapsed axis
    is searched over its whole range at the first refinement — down to ``fine_step_m``,
    and the best refined peak wins.
    """
    region = np.asarray(region_m, dtype=np.float64)
    span = region[:, 1] - region[:, 0]
    step = np.broadcast_to(np.asarray(coarse_step_m, dtype=np.float64), (3,)).copy()
    collapsed = (step <= 0) & (span > 0)
    creg = region.copy()
    creg[collapsed] = region[collapsed].mean(axis=1, keepdims=True)
    coarse = Grid.regular(creg, tuple(np.where(step > 0, step, 1.0)))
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
    gridded = step > 0
    start = np.where(gridded, step, np.minimum(0.05, span))
    ratio = (fine_step_m / max(float(start.max()), fine_step_m)) ** (1.0 / max(levels, 1))
    top = float(img[picks[0]])
    for idx in picks:
        if float(img[idx]) < 0.7 * top:
            continue  # a lobe this much weaker does not win after refinement
        center = _subgrid(img, coarse, idx)
        cur = start.copy()
        value = float(img[idx])
        for level in range(levels):
            hw = np.where(span > 0, 2.0 * cur, 0.0)
            if level == 0:
                hw = np.where(collapsed, span / 2.0, hw)
            new = np.maximum(cur * ratio, fine_step_m)
            g = Grid.around(center, hw, np.where(level == 0, np.where(collapsed, cur, new),
                                                 new), region)
            pk, _ = find_peak(problem, g)
            evals += pk.evaluations
            center, value, cur = pk.xyz_m, pk.value, new
        if best is None or value > best.value:
            best = Peak(center, value, sharp, 0)
    assert best is not None
    best.evaluations = evals
    return best
