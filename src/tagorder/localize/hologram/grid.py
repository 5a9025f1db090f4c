"""Regular 2D/3D grids of candidate tag positions, one layout: (N, 3) points."""

from __future__ import annotations

import math
from dataclasses import dataclass
from functools import cached_property

import numpy as np


@dataclass(frozen=True, eq=False)
class Grid:
    """A regular grid, points in C order over (x, y, z).

    Attributes
    ----------
    axes : tuple of three ndarrays
        Coordinates along x, y, z in metres (an axis of length 1 is a known coordinate:
        a 2D grid).
    """

    axes: tuple[np.ndarray, np.ndarray, np.ndarray]

    @classmethod
    def regular(cls, region_m: np.ndarray, step_m: float | tuple[float, float, float]) -> Grid:
        """A grid covering ``region_m`` (shape (3, 2): lo/hi per axis) at ``step_m``.

        A degenerate axis (lo == hi) becomes a single point. Each axis is centred on its
        range so the ends are covered symmetrically.
        """
        region = np.asarray(region_m, dtype=np.float64)
        if region.shape != (3, 2):
            raise ValueError(f"region_m must have shape (3, 2), got {region.shape}")
        steps = np.broadcast_to(np.asarray(step_m, dtype=np.float64), (3,))
        if np.any(steps <= 0):
            raise ValueError(f"grid steps must be positive, got {steps}")
        return cls._from_ranges(region.tolist(), steps.tolist())

    @classmethod
    def _from_ranges(cls, region: list[list[float]], steps: list[float]) -> Grid:
        """:meth:`regular` on Python floats (the same IEEE arithmetic, without a numpy call
        per scalar: the refinement builds ten grids per tag)."""
        axes = []
        for (lo, hi), st in zip(region, steps, strict=True):
            if hi < lo:
                raise ValueError(f"grid range [{lo}, {hi}] is empty")
            n = math.floor((hi - lo) / st + 1e-9) + 1
            mid = 0.5 * (lo + hi)
            axes.append(mid + (np.arange(n) - (n - 1) / 2.0) * st)
        return cls(tuple(axes))  # type: ignore[arg-type]

    @classmethod
    def around(cls, center_m: np.ndarray, half_width_m: np.ndarray,
               step_m: float | np.ndarray, region_m: np.ndarray | None = None) -> Grid:
        """A finer grid centred on ``center_m`` (coarse-to-fine refinement), clipped to
        ``region_m``. Axes with zero half-width stay single points."""
        c = np.broadcast_to(np.asarray(center_m, dtype=np.float64), (3,)).tolist()
        hw = np.broadcast_to(np.asarray(half_width_m, dtype=np.float64), (3,)).tolist()
        st = np.broadcast_to(np.asarray(step_m, dtype=np.float64), (3,)).tolist()
        reg = [[c[a] - hw[a], c[a] + hw[a]] for a in range(3)]
        if region_m is not None:
            r = np.asarray(region_m, dtype=np.float64).tolist()
            for a in range(3):
                lo = max(reg[a][0], r[a][0])
                hi = min(reg[a][1], r[a][1])
                reg[a] = [lo, max(hi, lo)]
        steps = [st[a] if hw[a] > 0 else 1.0 for a in range(3)]
        if any(not v > 0 for v in steps):
            raise ValueError(f"grid steps must be positive, got {steps}")
        return cls._from_ranges(reg, steps)

    @cached_property
    def shape(self) -> tuple[int, int, int]:
        return tuple(len(a) for a in self.axes)  # type: ignore[return-value]

    @property
    def size(self) -> int:
        return int(np.prod(self.shape))

    @property
    def steps_m(self) -> np.ndarray:
        return np.array([a[1] - a[0] if len(a) > 1 else 0.0 for a in self.axes])

    def points(self) -> np.ndarray:
        """All grid points, shape (N, 3), C order over (x, y, z) (computed once, read-only)."""
        return self._points

    @cached_property
    def _points(self) -> np.ndarray:
        x, y, z = self.axes
        pts = np.empty((len(x), len(y), len(z), 3))
        pts[..., 0] = x[:, None, None]
        pts[..., 1] = y[None, :, None]
        pts[..., 2] = z[None, None, :]
        pts = pts.reshape(-1, 3)
        pts.flags.writeable = False
        return pts

    def unravel(self, flat_index: int) -> tuple[int, int, int]:
        """(ix, iy, iz) of a C-order flat index."""
        _, ny, nz = self.shape
        ixy, iz = divmod(int(flat_index), nz)
        ix, iy = divmod(ixy, ny)
        return ix, iy, iz
