"""Differential (pair) holograms: likelihoods of phase *differences* between two virtual
antennas of one row (one antenna port on one channel), as AdaRF's L1 and L2 holograms
(Proc. ACM IMWUT 2019) and tagorder's default use them. (The model phase of each antenna is
its own k_i·d_i, so the sums stay exact if a caller pairs antennas of two wavenumbers.)

For a pair (a, b) of one row and a candidate position X the measured difference
Δθ_ab = wrap(θ_b − θ_a) is compared with the modelled k·(|X − A_b| − |X − A_a|); the
row's unknown offset cancels exactly, and so does any error that is the same at both
antennas (a slowly varying multipath term changes little over a short gap). With
r_ab(X) = wrap(Δθ_ab − k·(d_b − d_a)):

* ``Pairs.COSINE``: Σ w_ab cos r_ab, normalised by Σ w — AdaRF's L1 (the log of its
  exp-likelihood up to a constant), a von Mises likelihood of the differences.
* ``Pairs.ABSOLUTE``: exp(−Σ w_ab |r_ab| / Σ w) — AdaRF's L2 (a Laplace likelihood; the
  exponent is normalised so a perfect fit is 1, which leaves the argmax unchanged).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from functools import cached_property

import numba as nb
import numpy as np

from tagorder.localize.hologram.fast import (
    TILE,
    TWO_PI,
    _grid_soa,
    _sincos_reduced,
    poly_tables,
)

COSINE = 0
HALF = np.float32(0.5)
"""0.5 typed float32: exact, and keeps float32 arithmetic in float32 (a float64 literal
promotes it)."""
ABSOLUTE = 1


@dataclass(frozen=True, eq=False)
class PairSet:
    """Pairs of virtual antennas (indices into a Problem's arrays).

    Attributes
    ----------
    a, b : ndarray, shape (P,), int64
        The two virtual antennas of each pair (same row, so the same wavenumber).
    dtheta_rad : ndarray, shape (P,)
        Measured difference wrap(θ_b − θ_a).
    weight : ndarray, shape (P,)
    mode : int
        :data:`COSINE` or :data:`ABSOLUTE`.
    """

    a: np.ndarray
    b: np.ndarray
    dtheta_rad: np.ndarray
    weight: np.ndarray
    mode: int = COSINE

    def __post_init__(self) -> None:
        if self.mode not in (COSINE, ABSOLUTE):
            raise ValueError(f"mode must be COSINE (0) or ABSOLUTE (1), got {self.mode!r}")
        n = len(self.a)
        for name in ("b", "dtheta_rad", "weight"):
            if len(getattr(self, name)) != n:
                raise ValueError(f"PairSet.{name} has {len(getattr(self, name))} entries, "
                                 f"expected {n}")

    def __len__(self) -> int:
        return len(self.a)

    @cached_property
    def cos_sin(self) -> tuple[np.ndarray, np.ndarray]:
        """cos and sin of :attr:`dtheta_rad`, shape (P,) each (computed once per set: a
        search evaluates the same pairs on about ten grids)."""
        return np.cos(self.dtheta_rad), np.sin(self.dtheta_rad)


TOLERANCE_M = 0.004
"""How much shorter than its gap a pair may be, metres (:func:`make_pairs`)."""


def make_pairs(theta_rad: np.ndarray, path_m: np.ndarray, row_start: np.ndarray, *,
               gap_m: float | tuple[float, ...] | list[float], tolerance_m: float = TOLERANCE_M,
               weight: np.ndarray | None = None, mode: int = COSINE,
               max_gap_m: float | None = None) -> PairSet:
    """Pair each virtual antenna with the first one of its row at least ``gap_m`` (less
    ``tolerance_m``) further along the path, provided it is within reach: 2·``gap_m`` (a
    hole in the coverage makes no pair), or, with ``max_gap_m``, up to 1.5 times the row's
    typical revisit distance (the median of its steps longer than half the gap: in
    continuous motion a hopping reader comes back to a channel only every several
    centimetres, while a stop-and-go row steps by its stop spacing), capped at
    ``max_gap_m``.

    Parameters
    ----------
    theta_rad, path_m : ndarray, shape (K,)
        Phase and path coordinate of each virtual antenna (sorted by path within a row).
    row_start : ndarray, shape (R + 1,)
    gap_m : float or sequence of float
        One gap, or several: the pairs of each gap in turn, in one set (one compiled call).
    weight : ndarray, shape (K,), optional
        Per virtual antenna; a pair's weight is the product of its two (default 1).
    """
    gaps = np.atleast_1d(np.asarray(gap_m, dtype=np.float64))
    if not len(gaps) or not np.all(gaps > tolerance_m) or not tolerance_m >= 0:
        raise ValueError(f"gap_m must exceed tolerance_m ({tolerance_m:g} m), got {gap_m!r}")
    if max_gap_m is not None and not max_gap_m >= 0:
        raise ValueError(f"max_gap_m must be a non-negative path distance, got {max_gap_m!r}")
    theta = np.ascontiguousarray(theta_rad, dtype=np.float64)
    w_ant = (np.ones(len(theta)) if weight is None
             else np.ascontiguousarray(weight, dtype=np.float64))
    a, b, cos_x, sin_x, w = _pair_set(
        theta, np.ascontiguousarray(path_m, dtype=np.float64),
        np.ascontiguousarray(row_start, dtype=np.int64), w_ant, gaps, float(tolerance_m),
        -1.0 if max_gap_m is None else float(max_gap_m))
    # wrap(θ_b − θ_a) as np.angle(np.exp(1j·x)) gives it (numpy's exp of 1j·x is
    # (cos x, sin x) exactly; numpy's arctan2 is kept: libm's differs in the last bit)
    return PairSet(a, b, np.arctan2(sin_x, cos_x), w, mode)


@nb.njit(cache=True, nogil=True)
def _pair_set(theta, path, rs, w_ant, gaps, tol, max_gap):  # pragma: no cover - compiled
    """:func:`make_pairs` for each gap in turn: (a, b, cos x, sin x, weight), x = θ_b − θ_a
    and weight = w_a · w_b. Each row's steps are sorted once for every gap (the median of
    those above half a gap is that of a suffix: the same values as sorting them per gap)."""
    n_rows = len(rs) - 1
    n_ant = len(path)
    off = np.zeros(n_rows + 1, dtype=np.int64)  # row r's sorted steps: srt[off[r]:off[r+1]]
    for r in range(n_rows):
        off[r + 1] = off[r] + max(rs[r + 1] - rs[r] - 1, 0)
    srt = np.empty(off[n_rows])
    for r in range(n_rows):
        for i in range(off[r + 1] - off[r]):
            srt[off[r] + i] = path[rs[r] + i + 1] - path[rs[r] + i]
        if off[r + 1] > off[r]:
            srt[off[r]:off[r + 1]] = np.sort(srt[off[r]:off[r + 1]])
    a_parts = []
    b_parts = []
    n = 0
    for g in range(len(gaps)):
        gap = gaps[g]
        reach = np.full(n_rows, 2.0 * gap)
        if max_gap >= 0 and n_ant > 1:
            for r in range(n_rows):
                row_steps = srt[off[r]:off[r + 1]]
                j0 = np.searchsorted(row_steps, 0.5 * gap, side="right")
                m = len(row_steps) - j0
                if m:
                    med = 0.5 * (row_steps[j0 + (m - 1) // 2] + row_steps[j0 + m // 2])
                    reach[r] = max(reach[r], 1.5 * med)
            for r in range(n_rows):
                reach[r] = min(reach[r], max_gap)
        pa, pb = _pairs_within(path, rs, gap, tol, reach)
        a_parts.append(pa)
        b_parts.append(pb)
        n += len(pa)
    a = np.empty(n, dtype=np.int64)
    b = np.empty(n, dtype=np.int64)
    m = 0
    for g in range(len(a_parts)):
        k = len(a_parts[g])
        a[m:m + k] = a_parts[g]
        b[m:m + k] = b_parts[g]
        m += k
    cos_x = np.empty(n)
    sin_x = np.empty(n)
    w = np.empty(n)
    for p in range(n):
        x = theta[b[p]] - theta[a[p]]
        cos_x[p] = math.cos(x)
        sin_x[p] = math.sin(x)
        w[p] = w_ant[a[p]] * w_ant[b[p]]
    return a, b, cos_x, sin_x, w


@nb.njit(cache=True, nogil=True)
def _pair_indices(path, rs, gap, tol, max_gap):  # pragma: no cover - compiled
    """One gap's pairs (a, b) as :func:`make_pairs` makes them, each row's reach from the
    median of its steps longer than gap / 2 sorted per gap (:func:`_pair_set` sorts the
    steps once for every gap; the tests check the two agree). The arithmetic is numpy's
    former one step by step, so the pairs are the same to the bit; ``max_gap`` < 0 means
    none."""
    n = len(path)
    n_rows = len(rs) - 1
    reach = np.full(n_rows, 2.0 * gap)
    if max_gap >= 0 and n > 1:
        steps = np.empty(n)
        for r in range(n_rows):
            c = 0
            for i in range(rs[r], rs[r + 1] - 1):
                st = path[i + 1] - path[i]
                if st > 0.5 * gap:
                    steps[c] = st
                    c += 1
            if c:
                srt = np.sort(steps[:c])
                med = 0.5 * (srt[(c - 1) // 2] + srt[c // 2])
                reach[r] = max(reach[r], 1.5 * med)
        for r in range(n_rows):
            reach[r] = min(reach[r], max_gap)
    return _pairs_within(path, rs, gap, tol, reach)


@nb.njit(cache=True, nogil=True)
def _pairs_within(path, rs, gap, tol, reach):  # pragma: no cover - compiled
    """Each antenna paired with the first of its row at least gap − tol ahead if within
    its row's ``reach``. Virtual antennas are sorted by (row, path), so the key runs up and
    one pointer finds what ``np.searchsorted`` found; unsorted input (not a virtual array)
    falls back to a binary search where the key steps down, with no guarantee beyond
    searchsorted's own on unsorted keys."""
    n = len(path)
    n_rows = len(rs) - 1
    row = np.empty(n, dtype=np.int64)
    for r in range(n_rows):
        for i in range(rs[r], rs[r + 1]):
            row[i] = r
    if n == 0:
        return np.empty(0, dtype=np.int64), np.empty(0, dtype=np.int64)
    pmin = path.min()
    span = (path.max() - pmin) + 4.0 * gap + 1.0
    key = np.empty(n)
    for i in range(n):
        key[i] = row[i] * span + (path[i] - pmin)
    a = np.empty(n, dtype=np.int64)
    b = np.empty(n, dtype=np.int64)
    m = 0
    j = 0
    for i in range(n):
        v = key[i] + gap - tol
        if i and v < key[i - 1] + gap - tol:  # not sorted: binary search, as before
            j = np.searchsorted(key, v)
        while j < n and key[j] < v:  # searchsorted (left): the first key >= v
            j += 1
        if j < n and row[j] == row[i] and path[j] - path[i] <= reach[row[i]]:
            a[m] = i
            b[m] = j
            m += 1
    return a[:m].copy(), b[:m].copy()


@nb.njit(cache=True, fastmath=True, nogil=True)
def _cosine_tiles(g, a, kk, pa, pb, cd, sd, w, q, tile_n):  # pragma: no cover - compiled
    """Σ_p w_p cos r_p on every tile of ``tile_n`` grid points of ``g``, shape (N·tile_n,).

    ``g`` (3, N·tile_n) and ``a`` (3, K) float64, ``kk`` turns per metre; sin/cos by
    :mod:`.fast`'s vectorising polynomials in the precision of ``q``
    (:func:`~.fast.poly_tables`), sums in float64. One function, its scratch and output
    allocated here and its tile index running from 0: LLVM then vectorises the loops over
    a tile (a tile function taking the scratch as arguments, called from a ``prange``
    loop, or a loop over tiles from an argument ``t0``, whose indices might be negative,
    ran 3.5–6× slower on one thread with identical sums). The tile width may be an
    argument: :data:`~.fast.TILE` (64) runs as fast as the constant did, and the compiled
    search (:mod:`.pairsearch`) passes 32 for its 27-point grids, which 64 would pad to
    more than twice their size.
    """
    n_ant = a.shape[1]
    out = np.empty(g.shape[1])
    re = np.empty((n_ant, tile_n), dtype=q.dtype)
    im = np.empty((n_ant, tile_n), dtype=q.dtype)
    rr = np.empty(tile_n, dtype=q.dtype)
    acc = np.zeros(tile_n)
    for tile in range(g.shape[1] // tile_n):
        base = tile * tile_n
        for i in range(n_ant):
            ax = a[0, i]
            ay = a[1, i]
            az = a[2, i]
            ki = kk[i]
            for j in range(tile_n):
                dx = g[0, base + j] - ax
                dy = g[1, base + j] - ay
                dz = g[2, base + j] - az
                t = ki * math.sqrt(dx * dx + dy * dy + dz * dz)
                rr[j] = t - np.floor(t + HALF)  # turns in [-0.5, 0.5), cast to the scratch dtype
            for j in range(tile_n):
                c, s = _sincos_reduced(rr[j], q)
                re[i, j] = c
                im[i, j] = s
        for j in range(tile_n):
            acc[j] = 0.0
        for p in range(pa.shape[0]):
            ia = pa[p]
            ib = pb[p]
            wc = w[p] * cd[p]
            ws = w[p] * sd[p]
            for j in range(tile_n):
                # Re[e^{jΔθ} e^{-j k d_b} e^{+j k d_a}]
                xr = re[ib, j] * re[ia, j] + im[ib, j] * im[ia, j]
                xi = re[ib, j] * im[ia, j] - im[ib, j] * re[ia, j]
                acc[j] += wc * xr - ws * xi
        for j in range(tile_n):
            out[base + j] = acc[j]
    return out


PARALLEL_TILES = 64
"""Grids of at least this many tiles are split over threads (:func:`pair_kernel`)."""


def _cosine_sums(g: np.ndarray, a: np.ndarray, kk: np.ndarray, pairs: PairSet,
                 q: np.ndarray) -> np.ndarray:
    """:func:`_cosine_tiles` over the whole grid: one call, or for a grid of at least
    :data:`PARALLEL_TILES` tiles, contiguous copies of tile ranges on
    ``numba.get_num_threads()`` threads (the kernel releases the GIL). Shape (N·TILE,)."""
    n_tiles = g.shape[1] // TILE
    rest = (a, kk, pairs.a, pairs.b, *pairs.cos_sin, pairs.weight, q, TILE)
    kernel = _cosine_tiles
    n_threads = min(nb.get_num_threads(), n_tiles // max(PARALLEL_TILES // 2, 1))
    if n_tiles < PARALLEL_TILES or n_threads < 2:
        return kernel(g, *rest)
    from concurrent.futures import ThreadPoolExecutor

    edges = np.linspace(0, n_tiles, n_threads + 1).astype(np.int64) * TILE
    chunks = [np.ascontiguousarray(g[:, lo:hi]) for lo, hi in zip(edges[:-1], edges[1:],
                                                                   strict=True)]
    with ThreadPoolExecutor(n_threads) as pool:
        return np.concatenate(list(pool.map(lambda c: kernel(c, *rest), chunks)))


@nb.njit(parallel=True, cache=True, fastmath=True)
def _absolute_kernel(grid, ant, k, pa, pb, dtheta, w):  # pragma: no cover - compiled
    n_grid = grid.shape[0]
    n_ant = ant.shape[0]
    out = np.empty(n_grid)
    two_pi = 2.0 * math.pi
    for g in nb.prange(n_grid):
        gx, gy, gz = grid[g, 0], grid[g, 1], grid[g, 2]
        ph = np.empty(n_ant)
        for i in range(n_ant):
            dx = gx - ant[i, 0]
            dy = gy - ant[i, 1]
            dz = gz - ant[i, 2]
            ph[i] = k[i] * math.sqrt(dx * dx + dy * dy + dz * dz)
        total = 0.0
        for p in range(pa.shape[0]):
            r = dtheta[p] - (ph[pb[p]] - ph[pa[p]]) + math.pi
            r = r - two_pi * math.floor(r / two_pi) - math.pi
            total += w[p] * abs(r)
        out[g] = total
    return out


def pair_kernel(grid: np.ndarray, pairs: PairSet, ant: np.ndarray, k: np.ndarray, *,
                dtype: type = np.float64) -> np.ndarray:
    """Raw sums over ``grid`` (N, 3): Σ_p w_p·cos r_p for COSINE pairs (one polynomial
    sincos per virtual antenna and grid point, vectorised over a tile of points, then a
    complex product per pair: no trigonometry per pair), Σ_p w_p·|wrap r_p| for ABSOLUTE
    ones; shape (N,). ``dtype`` float32 runs the COSINE polynomials in single precision
    (twice the SIMD width; distances, phase reduction and sums stay float64: single
    precision there too was 2x faster but moved `default`'s tags on the simulated aisle,
    whose depth ridge is flat, by 0.03-0.14 mm median and flipped lobes on 1 %)."""
    if pairs.mode == COSINE:
        center = grid.mean(axis=0) if len(grid) else np.zeros(3)
        g, n = _grid_soa(grid, center)
        a = np.ascontiguousarray((ant - center).T)
        out = _cosine_sums(g, a, np.ascontiguousarray(k / TWO_PI), pairs, poly_tables(dtype))
        return out[:n]
    return _absolute_kernel(grid, ant, k, pairs.a, pairs.b, pairs.dtheta_rad, pairs.weight)


def pair_reference(grid: np.ndarray, ant: np.ndarray, k: np.ndarray, pairs: PairSet
                   ) -> np.ndarray:
    """The same sum as :func:`pair_kernel` in plain numpy (tests, benchmarks)."""
    d = np.linalg.norm(grid[:, None, :] - ant[None, :, :], axis=2)
    ph = k[None, :] * d
    r = pairs.dtheta_rad[None, :] - (ph[:, pairs.b] - ph[:, pairs.a])
    if pairs.mode == COSINE:
        return (pairs.weight[None, :] * np.cos(r)).sum(axis=1)
    return (pairs.weight[None, :] * np.abs(np.angle(np.exp(1j * r)))).sum(axis=1)


def normalise(raw: np.ndarray, pairs: PairSet) -> np.ndarray:
    """Kernel sums → image values, 1 for a perfect fit."""
    n = float(pairs.weight.sum())
    if n <= 0:
        return np.zeros_like(raw)
    return raw / n if pairs.mode == COSINE else np.exp(-raw / n)
