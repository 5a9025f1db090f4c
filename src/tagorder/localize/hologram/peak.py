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
    pos = [float(grid.axes[a][idx[a]]) for a in range(3)]
    steps = grid.steps_m
    y1 = img[idx]  # numpy scalars: the image's own precision, as before
    for a in range(3):
        n = grid.shape[a]
        i = idx[a]
        if n < 3 or i == 0 or i == n - 1:
            continue
        lo = list(idx)
        hi = list(idx)
        lo[a] -= 1
        hi[a] += 1
        y0, y2 = img[tuple(lo)], img[tuple(hi)]
        den = y0 - 2 * y1 + y2
        if den < 0:
            off = 0.5 * (y0 - y2) / den
            pos[a] += float(min(max(off, -0.5), 0.5)) * float(steps[a])
    return np.array(pos, dtype=np.float64)


def find_peak(problem: Problem, grid: Grid, *, precision: str = "float64"
              ) -> tuple[Peak, np.ndarray]:
    """Evaluate ``grid`` and return the interpolated peak and the image, shape grid.shape.

    ``precision`` is the kernel's arithmetic (:func:`.engine.image`)."""
    img = image(problem, grid, precision=precision).reshape(grid.shape)
    flat = int(np.argmax(img))
    idx = grid.unravel(flat)
    pos = _subgrid(img, grid, idx)
    return Peak(pos, float(img[idx]), 0.0, grid.size * problem.n_virtual), img


def _lobes(img: np.ndarray, grid: Grid, n: int, exclude_m: float) -> list[tuple[int, int, int]]:
    """The ``n`` highest grid points at least ``exclude_m`` apart along x, best first."""
    picks: list[tuple[int, int, int]] = []
    flat = img.ravel()
    top = np.argsort(flat, kind="stable")[::-1][: max(50, n * 20)]
    ix = np.unravel_index(top, grid.shape)
    xs = grid.axes[0][ix[0]]
    taken: list[float] = []
    for r in range(len(top)):
        if all(abs(xs[r] - x) > exclude_m for x in taken):
            picks.append((int(ix[0][r]), int(ix[1][r]), int(ix[2][r])))
            taken.append(float(xs[r]))
            if len(picks) >= n:
                break
    return picks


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
    candidates: int = 3,
    lobe_exclude_m: float = 0.05,
    sweep_step_m: float = 0.05,
    refine_ratio: float = 3.0,
    precision: str = "float32",
) -> Peak:
    """Coarse-to-fine peak search over ``region_m`` (shape (3, 2); x is the path axis).

    1. **Coarse grid** at ``coarse_step_m`` per axis; a step of 0 *collapses* that axis to
       the middle of its range (height, by default: the phase along the path hardly depends
       on it). The ``candidates`` highest points at least ``lobe_exclude_m`` apart along x
       are the candidate lobes; a lobe below 0.7 of the best is dropped.
    2. **Sweep** (only when an axis is collapsed): for each lobe, every free axis but x
       (x too, if x itself is collapsed) over its whole range — at the coarse step,
       ``sweep_step_m`` for a collapsed one — at the lobe's x (where a profile seen from a
       straight path is symmetric: its x hardly depends on depth and height). A tag seen
       from a straight path is constrained mostly in its distance from the path, so the
       image has a flat ridge along a circle in (y, z); sweeping y and z together follows
       the ridge, where refining a box around the coarse point (the previous schedule)
       stopped on its side.
    3. **Refinement** around the best point: grids of ±1 current step at step / ``refine_ratio``
       (7 points per free axis, fewer where the step is clamped at ``fine_step_m`` or the
       grid at the region's edge) until ``fine_step_m``, then parabolic sub-grid
       interpolation. The best refined lobe wins.

    ``precision`` is the kernels' arithmetic on the grids ('float32' moves peaks by at most
    0.006 mm on the benchmark's tags: ``bench/results/speed.json``, ``float32``); the
    default method polishes the peak in float64, the papers' methods report it as found.
    On the benchmark's tags this finds the full 5 mm grid's peak on every tag with about
    1/1500 of its evaluations (``coarse_to_fine``).
    """
    if refine_ratio <= 1 or fine_step_m <= 0 or sweep_step_m <= 0:
        raise ValueError("search needs refine_ratio > 1, fine_step_m > 0 and sweep_step_m > 0")
    region = np.asarray(region_m, dtype=np.float64)
    span = region[:, 1] - region[:, 0]
    free = span > 0
    step = np.broadcast_to(np.asarray(coarse_step_m, dtype=np.float64), (3,)).copy()
    collapsed = (step <= 0) & free
    creg = region.copy()
    creg[collapsed] = region[collapsed].mean(axis=1, keepdims=True)
    coarse = Grid.regular(creg, tuple(np.where(step > 0, step, 1.0)))
    img = image(problem, coarse, precision=precision).reshape(coarse.shape)
    evals = coarse.size * problem.n_virtual
    picks = _lobes(img, coarse, candidates, lobe_exclude_m)
    sharp = _lobe_sharpness(img, picks[0], lobe_exclude_m, coarse)
    top = float(img[picks[0]])
    start = np.where(step > 0, step, np.minimum(sweep_step_m, np.maximum(span, 1e-9)))
    best: Peak | None = None
    for idx in picks:
        if idx != picks[0] and float(img[idx]) < top - 0.3 * abs(top):
            continue  # a lobe this much weaker does not win after refinement
            # (the best lobe is always refined: an image can be negative everywhere)
        center = _subgrid(img, coarse, idx)
        value = float(img[idx])
        if collapsed.any():
            hw = span / 2.0
            mid = region.mean(axis=1)
            if not collapsed[0]:  # the lobe's x hardly depends on depth and height
                hw[0] = 0.0
                mid[0] = center[0]
            pk, _ = find_peak(problem, Grid.around(mid, hw, start, region), precision=precision)
            evals += pk.evaluations
            center, value = pk.xyz_m, pk.value
        cur = start.copy()
        while np.any(cur[free] > fine_step_m + 1e-12):
            new = np.minimum(cur, np.maximum(cur / refine_ratio, fine_step_m))
            g = Grid.around(center, np.where(free, cur, 0.0), new, region)
            pk, _ = find_peak(problem, g, precision=precision)
            evals += pk.evaluations
            center, value, cur = pk.xyz_m, pk.value, new
        if best is None or value > best.value:
            best = Peak(center, value, sharp, 0)
    assert best is not None
    best.evaluations = evals
    return best
