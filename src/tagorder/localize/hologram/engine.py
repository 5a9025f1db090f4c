"""Problems and images: what every hologram method hands the kernels."""

from __future__ import annotations

from dataclasses import dataclass, replace
from enum import StrEnum

import numpy as np

from tagorder.localize.hologram import fast, kernels, pairs, reference
from tagorder.localize.hologram.grid import Grid
from tagorder.localize.hologram.pairs import PairSet


class Combine(StrEnum):
    """How the virtual antennas' phasors are combined (see :mod:`.kernels`)."""

    GROUPED = "grouped"
    COHERENT = "coherent"
    AUGMENTED = "augmented"
    DIFFERENTIAL = "differential"
    PAIRS = "pairs"


@dataclass(frozen=True, eq=False)
class Problem:
    """One tag's hologram problem: virtual antennas sorted into rows.

    Attributes
    ----------
    ant_xyz_m : ndarray, shape (K, 3)
        Virtual antenna positions (phase centres), survey frame.
    k_rad_m : ndarray, shape (K,)
        Phase per metre of one-way distance: 4π f / c (× 2 in doubled-phase mode).
    theta_rad : ndarray, shape (K,)
        Measured phase of each virtual antenna (× 2 in doubled-phase mode).
    weight : ndarray, shape (K,)
        Non-negative weight of each virtual antenna.
    row_start : ndarray, shape (R + 1,), int64
        Rows (virtual antennas sharing one unknown offset: one antenna port on one
        channel) are ``[row_start[r], row_start[r+1])``.
    combine : Combine
    sigma_rad : float
        Thermal-noise σ of the Gaussian amplitude (AH, DAH).
    robust_reference : bool
        DAH: reference each row to its circular mean (True) or to its first virtual
        antenna as the paper does (False).
    pairs : PairSet, optional
        ``Combine.PAIRS``: the pairs of virtual antennas whose phase differences make the
        image (:mod:`.pairs`; AdaRF L1/L2, the default method).
    """

    ant_xyz_m: np.ndarray
    k_rad_m: np.ndarray
    theta_rad: np.ndarray
    weight: np.ndarray
    row_start: np.ndarray
    combine: Combine = Combine.GROUPED
    sigma_rad: float = 0.1
    robust_reference: bool = True
    pairs: PairSet | None = None

    def __post_init__(self) -> None:
        if (self.combine is Combine.PAIRS) != (self.pairs is not None):
            raise ValueError("a PAIRS problem needs pairs, and only it takes them")

    @property
    def n_virtual(self) -> int:
        return len(self.k_rad_m)

    @property
    def n_rows(self) -> int:
        return len(self.row_start) - 1

    def with_weight(self, weight: np.ndarray) -> Problem:
        return replace(self, weight=np.ascontiguousarray(weight, dtype=np.float64))

    def norm(self) -> float:
        """The image value of a perfect fit (all residuals zero), for normalising to [0, 1]:
        Σ w for every combination (the Gaussian amplitudes of AH/DAH are erfc(0) = 1)."""
        return float(self.weight.sum())


def _as_points(grid: Grid | np.ndarray) -> np.ndarray:
    pts = grid.points() if isinstance(grid, Grid) else np.asarray(grid, dtype=np.float64)
    return np.ascontiguousarray(pts, dtype=np.float64)


PRECISIONS = ("float64", "float32")


def image(problem: Problem, grid: Grid | np.ndarray, *, precision: str = "float64"
          ) -> np.ndarray:
    """The hologram at every grid point (compiled kernel), shape (N,), normalised so a
    perfect fit is 1.

    Grouped and coherent problems are evaluated by :mod:`.fast` (distances shared by the
    channels at one position, phasors by recurrence, vectorised polynomial sin/cos):
    ``precision='float64'`` equals the reference to ~1e-13 relative, ``'float32'`` to
    ~3e-6 relative (peak positions within 0.1 mm; see tests/test_fast_kernels.py).
    The other combinations use :mod:`.kernels` in float64 whatever ``precision`` says.
    """
    if precision not in PRECISIONS:
        raise ValueError(f"precision must be one of {PRECISIONS}, got {precision!r}")
    pts = _as_points(grid)
    p = problem
    args = (pts, p.ant_xyz_m, p.k_rad_m, p.theta_rad, p.weight)
    if p.combine is Combine.PAIRS:
        q = p.pairs
        return pairs.normalise(pairs.pair_kernel(
            pts, q, p.ant_xyz_m, p.k_rad_m,
            dtype=np.float32 if precision == "float32" else np.float64), q)
    if p.combine is Combine.GROUPED or p.combine is Combine.COHERENT:
        out = fast.fast_image(p, pts, dtype=np.float32 if precision == "float32"
                              else np.float64)
    elif p.combine is Combine.AUGMENTED:
        out = kernels.augmented_kernel(*args, p.sigma_rad)
    else:
        out = kernels.differential_kernel(*args, p.row_start, p.sigma_rad, p.robust_reference)
    n = p.norm()
    return out / n if n > 0 else out


def image_reference(problem: Problem, grid: Grid | np.ndarray) -> np.ndarray:
    """The same image from plain numpy (slow; for tests and the speed benchmark)."""
    pts = _as_points(grid)
    p = problem
    args = (pts, p.ant_xyz_m, p.k_rad_m, p.theta_rad, p.weight)
    if p.combine is Combine.PAIRS:
        return pairs.normalise(pairs.pair_reference(pts, p.ant_xyz_m, p.k_rad_m, p.pairs),
                               p.pairs)
    if p.combine is Combine.GROUPED:
        out = reference.grouped(*args, p.row_start)
    elif p.combine is Combine.COHERENT:
        out = reference.coherent(*args)
    elif p.combine is Combine.AUGMENTED:
        out = reference.augmented(*args, p.sigma_rad)
    else:
        out = reference.differential(*args, p.row_start, p.sigma_rad, p.robust_reference)
    n = p.norm()
    return out / n if n > 0 else out
