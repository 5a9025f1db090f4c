"""Fast hologram kernels for the grouped and coherent combinations.

The kernels of :mod:`.kernels` evaluate, per grid point X and virtual antenna i, one
distance, one ``sin``/``cos`` pair (libm, scalar) and one complex accumulate, in float64.
Here the same sums are evaluated with three changes, each proved equal by the tests:

1. **Layout (positions × channels).** The preprocess bins put the same antenna position on
   several rows (one row per antenna port and channel: at a stop every channel is read at
   the same place). :func:`layout` collects the distinct positions ``P`` and the channels
   ``N`` of a problem into a dense complex weight matrix ``W[p, n] = Σ w_i e^{jθ_i}`` (zero
   where a channel was not read at a position), grouped into *blocks* of positions that
   share their rows (one block per antenna port): the grouped image is
   ``Σ_blocks Σ_n |Σ_{p∈block} W[p, n] e^{−j k_n |X − A_p|}|``, the coherent one
   ``|Σ_p Σ_n W[p, n] e^{−j k_n |X − A_p|}|``. One distance per (grid point, position) is
   shared by every channel.
2. **Phasors by recurrence.** When the channels are evenly spaced, ``k_n = k_0 + n Δk``
   (gaps allowed: missing channels are zero columns),
   ``e^{−j k_n d} = e^{−j k_0 d} · (e^{−j Δk d})^n``: two ``sin``/``cos`` pairs per
   (grid point, position) and one complex multiply per channel.
3. **Vectorised arithmetic.** ``sin``/``cos`` are polynomials after reduction in turns
   (no libm call, so LLVM vectorises the loop over a tile of grid points). Distances and
   the reduction of k·d to [−½, ½) turns are always float64 (a float32 phase of ~15 turns
   would carry 3e-6 rad of rounding); the polynomials, the recurrence and the row sums
   run in float64 (|error| < 3e-15) or float32 (image within ~1e-7 of float64, peaks
   within 0.1 mm: ``tests/test_fast_kernels.py``); per-row magnitudes add in float64.

Problems whose virtual antennas share no positions (continuous motion: every bin has its
own mean position) are evaluated by :func:`direct_kernel`, the same per-virtual-antenna
sum as :mod:`.kernels` but tiled and vectorised. :func:`fast_image` picks the cheaper by a
cost model (:func:`choose`); small grids run on one thread (:data:`SERIAL_EVALUATIONS`).
Coordinates are shifted to the grid's centre first, so a survey far along x loses
nothing.
"""

from __future__ import annotations

import math
import weakref
from collections import OrderedDict
from dataclasses import dataclass

import numba as nb
import numpy as np
from numpy.polynomial import chebyshev as _cheb
from numpy.polynomial import polynomial as _poly

TILE = 64
"""Grid points per tile (one SIMD-friendly inner loop; accumulators stay in L1)."""

TWO_PI = 2.0 * math.pi


# ------------------------------------------------------------------------ sin/cos polys
def _fit_even(f, deg: int, hi: float) -> np.ndarray:
    """Power-basis coefficients in u of the Chebyshev interpolant of ``f`` on [0, hi]."""
    n = deg + 1
    xc = np.cos(np.pi * (np.arange(n) + 0.5) / n)
    c = _cheb.cheb2poly(_cheb.chebfit(xc, f((xc + 1) / 2 * hi), deg))
    out = np.zeros(n)
    lin = np.array([-1.0, 2.0 / hi])
    acc = np.array([1.0])
    for i in range(n):
        out[: len(acc)] += c[i] * acc
        acc = _poly.polymul(acc, lin)
    return out


def _coefficients(deg_s: int, deg_c: int) -> tuple[np.ndarray, np.ndarray]:
    """sin(x) = x·S(x²), cos(x) = C(x²) on |x| ≤ π/2, padded to 9 and 10 coefficients."""
    hi = (math.pi / 2) ** 2
    s = _fit_even(lambda u: np.sin(np.sqrt(u)) / np.sqrt(u), deg_s, hi)
    c = _fit_even(lambda u: np.cos(np.sqrt(u)), deg_c, hi)
    s = np.concatenate([s, np.zeros(9 - len(s))])
    c = np.concatenate([c, np.zeros(10 - len(c))])
    return s, c


_S64, _C64 = _coefficients(7, 7)  # |error| < 3e-15 on |x| ≤ π/2
_S32, _C32 = _coefficients(4, 5)  # |error| < 7e-9, below float32's resolution
_N64 = 8  # coefficients used per polynomial in float64
_N32 = 5  # ... and in float32 (6 for cos)


def poly_tables(dtype: type) -> np.ndarray:
    """The constants a kernel needs, in its dtype: [0.5, 0.25, 1, 2π, S(9), C(10)]
    (one read-only array per dtype)."""
    key = np.dtype(dtype)
    if key not in _TABLES:
        s, c = (_S32, _C32) if key == np.float32 else (_S64, _C64)
        t = np.concatenate([[0.5, 0.25, 1.0, TWO_PI], s, c]).astype(key)
        t.flags.writeable = False
        _TABLES[key] = t
    return _TABLES[key]


_TABLES: dict[np.dtype, np.ndarray] = {}


def _sincos_reduced(r, q):  # pragma: no cover - replaced by the overload in compiled code
    """(cos 2πr, sin 2πr) for r ∈ [−0.5, 0.5] turns from polynomials, in r's precision;
    ``q`` = :func:`poly_tables` of that precision."""
    raise NotImplementedError("compiled only")


@nb.extending.overload(_sincos_reduced, fastmath=True)
def _ol_sincos_reduced(r, q):  # pragma: no cover - compiled
    single = isinstance(r, nb.types.Float) and r.bitwidth == 32

    def impl32(r, q):
        half = q[0]
        quarter = q[1]
        one = q[2]
        big = abs(r) > quarter
        h = half if r > 0 else -half
        v = h - r if big else r  # [-0.25, 0.25]: sin(π − x) = sin x, cos(π − x) = −cos x
        sgn = -one if big else one
        x = q[3] * v
        u = x * x
        s = (((q[8] * u + q[7]) * u + q[6]) * u + q[5]) * u + q[4]
        c = ((((q[18] * u + q[17]) * u + q[16]) * u + q[15]) * u + q[14]) * u + q[13]
        return sgn * c, x * s

    def impl64(r, q):
        half = q[0]
        quarter = q[1]
        one = q[2]
        big = abs(r) > quarter
        h = half if r > 0 else -half
        v = h - r if big else r
        sgn = -one if big else one
        x = q[3] * v
        u = x * x
        s = q[11]
        s = s * u + q[10]
        s = s * u + q[9]
        s = s * u + q[8]
        s = s * u + q[7]
        s = s * u + q[6]
        s = s * u + q[5]
        s = s * u + q[4]
        c = q[20]
        c = c * u + q[19]
        c = c * u + q[18]
        c = c * u + q[17]
        c = c * u + q[16]
        c = c * u + q[15]
        c = c * u + q[14]
        c = c * u + q[13]
        return sgn * c, x * s

    return impl32 if single else impl64


# ------------------------------------------------------------------------ kernels
# Each kernel is a tile function (one TILE of grid points, written so LLVM vectorises the
# loops over the tile) and two drivers: parallel over tiles, and serial for small grids
# (a parallel region costs a thread wake-up, milliseconds on a loaded machine).
#
# Precision: distances and the reduction of the phase to [−0.5, 0.5) turns are always
# float64 (a float32 phase of ~15 turns would carry 3e-6 rad of rounding); the
# polynomials, recurrences and accumulators run in the weights' dtype; per-row
# magnitudes are summed in float64.
@nb.njit(cache=True, fastmath=True)
def _dense_tile(tile, g, a, block_start, kk0, dkk, kk, wr, wi, even, coherent, q,
                out):  # pragma: no cover - compiled
    n_ch = wr.shape[1]
    n_blocks = block_start.shape[0] - 1
    dt = wr.dtype
    base = tile * TILE
    acc_r = np.zeros((n_ch, TILE), dtype=dt)
    acc_i = np.zeros((n_ch, TILE), dtype=dt)
    zr = np.empty(TILE, dtype=dt)
    zi = np.empty(TILE, dtype=dt)
    ur = np.empty(TILE, dtype=dt)
    ui = np.empty(TILE, dtype=dt)
    r0 = np.empty(TILE, dtype=dt)
    r1 = np.empty(TILE, dtype=dt)
    dd = np.empty(TILE)
    tot = np.zeros(TILE)
    tot_r = np.zeros(TILE)
    tot_i = np.zeros(TILE)
    gx = np.empty(TILE)
    gy = np.empty(TILE)
    gz = np.empty(TILE)
    for j in range(TILE):
        gx[j] = g[0, base + j]
        gy[j] = g[1, base + j]
        gz[j] = g[2, base + j]
    for b in range(n_blocks):
        for p in range(block_start[b], block_start[b + 1]):
            ax = a[0, p]
            ay = a[1, p]
            az = a[2, p]
            for j in range(TILE):
                dx = gx[j] - ax
                dy = gy[j] - ay
                dz = gz[j] - az
                d = math.sqrt(dx * dx + dy * dy + dz * dz)
                dd[j] = d
                t0 = kk0 * d
                t1 = dkk * d
                r0[j] = t0 - np.floor(t0 + 0.5)
                r1[j] = t1 - np.floor(t1 + 0.5)
            for j in range(TILE):
                c0, s0 = _sincos_reduced(r0[j], q)
                zr[j] = c0
                zi[j] = -s0
                c1, s1 = _sincos_reduced(r1[j], q)
                ur[j] = c1
                ui[j] = -s1
            for n in range(n_ch):
                wa = wr[p, n]
                wb = wi[p, n]
                if not even and n > 0:
                    kn = kk[n]
                    for j in range(TILE):
                        t0 = kn * dd[j]
                        r0[j] = t0 - np.floor(t0 + 0.5)
                    for j in range(TILE):
                        c0, s0 = _sincos_reduced(r0[j], q)
                        zr[j] = c0
                        zi[j] = -s0
                step = even and n + 1 < n_ch
                if (wa != 0 or wb != 0) and step:  # accumulate, then advance
                    for j in range(TILE):
                        xr = zr[j]
                        xi = zi[j]
                        acc_r[n, j] += wa * xr - wb * xi
                        acc_i[n, j] += wa * xi + wb * xr
                        zr[j] = xr * ur[j] - xi * ui[j]
                        zi[j] = xr * ui[j] + xi * ur[j]
                elif wa != 0 or wb != 0:
                    for j in range(TILE):
                        acc_r[n, j] += wa * zr[j] - wb * zi[j]
                        acc_i[n, j] += wa * zi[j] + wb * zr[j]
                elif step:
                    for j in range(TILE):
                        xr = zr[j]
                        xi = zi[j]
                        zr[j] = xr * ur[j] - xi * ui[j]
                        zi[j] = xr * ui[j] + xi * ur[j]
        for n in range(n_ch):
            if coherent:
                for j in range(TILE):
                    tot_r[j] += acc_r[n, j]
                    tot_i[j] += acc_i[n, j]
            else:
                for j in range(TILE):
                    tot[j] += np.sqrt(acc_r[n, j] * acc_r[n, j] + acc_i[n, j] * acc_i[n, j])
            for j in range(TILE):
                acc_r[n, j] = 0
                acc_i[n, j] = 0
    for j in range(TILE):
        if coherent:
            out[base + j] = math.sqrt(tot_r[j] * tot_r[j] + tot_i[j] * tot_i[j])
        else:
            out[base + j] = tot[j]


@nb.njit(parallel=True, cache=True, nogil=True)
def dense_kernel(g, a, block_start, kk0, dkk, kk, wr, wi, even, coherent,
                 q):  # pragma: no cover - compiled
    """Grouped/coherent image over a positions × channels layout, parallel over tiles.

    Parameters
    ----------
    g : (3, G) float64 grid points (G a multiple of TILE), centred.
    a : (3, P) float64 distinct antenna positions, same centre.
    block_start : (B + 1,) int64, positions of block b are ``block_start[b]:block_start[b+1]``.
    kk0, dkk : float, turns per metre of column 0 and the spacing (``even``).
    kk : (N,) float64 turns per metre of every column (used when not ``even``).
    wr, wi : (P, N) real and imaginary parts of the complex weights, float32 or float64:
        the arithmetic precision.
    even : bool, use the recurrence.
    coherent : bool, |Σ| over everything instead of Σ_blocks Σ_n |·|.
    q : poly_tables(dtype of wr).

    Returns
    -------
    (G,) float64
    """
    out = np.empty(g.shape[1], dtype=np.float64)
    for tile in nb.prange(g.shape[1] // TILE):
        _dense_tile(tile, g, a, block_start, kk0, dkk, kk, wr, wi, even, coherent, q, out)
    return out


@nb.njit(cache=True, nogil=True)
def dense_kernel_serial(g, a, block_start, kk0, dkk, kk, wr, wi, even, coherent,
                        q):  # pragma: no cover - compiled
    """:func:`dense_kernel` on one thread."""
    out = np.empty(g.shape[1], dtype=np.float64)
    for tile in range(g.shape[1] // TILE):
        _dense_tile(tile, g, a, block_start, kk0, dkk, kk, wr, wi, even, coherent, q, out)
    return out


@nb.njit(cache=True, fastmath=True)
def _direct_tile(tile, g, a, kk, wr, wi, row_start, coherent, q, out):  # pragma: no cover
    n_rows = row_start.shape[0] - 1
    dt = wr.dtype
    base = tile * TILE
    acc_r = np.zeros(TILE, dtype=dt)
    acc_i = np.zeros(TILE, dtype=dt)
    rr = np.empty(TILE, dtype=dt)
    tot = np.zeros(TILE)
    gx = np.empty(TILE)
    gy = np.empty(TILE)
    gz = np.empty(TILE)
    for j in range(TILE):
        gx[j] = g[0, base + j]
        gy[j] = g[1, base + j]
        gz[j] = g[2, base + j]
    for r in range(n_rows):
        for i in range(row_start[r], row_start[r + 1]):
            ax = a[0, i]
            ay = a[1, i]
            az = a[2, i]
            ki = kk[i]
            wa = wr[i]
            wb = wi[i]
            for j in range(TILE):
                dx = gx[j] - ax
                dy = gy[j] - ay
                dz = gz[j] - az
                t = ki * math.sqrt(dx * dx + dy * dy + dz * dz)
                rr[j] = t - np.floor(t + 0.5)
            for j in range(TILE):
                c, s = _sincos_reduced(rr[j], q)
                # (wa + j wb)(c − j s)
                acc_r[j] += wa * c + wb * s
                acc_i[j] += wb * c - wa * s
        if not coherent:
            for j in range(TILE):
                tot[j] += math.sqrt(acc_r[j] * acc_r[j] + acc_i[j] * acc_i[j])
                acc_r[j] = 0
                acc_i[j] = 0
    for j in range(TILE):
        if coherent:
            out[base + j] = math.sqrt(float(acc_r[j]) ** 2 + float(acc_i[j]) ** 2)
        else:
            out[base + j] = tot[j]


@nb.njit(parallel=True, cache=True, nogil=True)
def direct_kernel(g, a, kk, wr, wi, row_start, coherent, q):  # pragma: no cover - compiled
    """Grouped/coherent image, one term per virtual antenna (no shared positions).

    ``a`` is (3, K) float64 per virtual antenna, ``kk`` (K,) float64 turns per metre,
    ``wr + j·wi`` the complex weights w·e^{jθ} (their dtype is the arithmetic precision),
    rows ``row_start``; other arguments as :func:`dense_kernel`.
    """
    out = np.empty(g.shape[1], dtype=np.float64)
    for tile in nb.prange(g.shape[1] // TILE):
        _direct_tile(tile, g, a, kk, wr, wi, row_start, coherent, q, out)
    return out


@nb.njit(cache=True, nogil=True)
def direct_kernel_serial(g, a, kk, wr, wi, row_start, coherent, q):  # pragma: no cover
    """:func:`direct_kernel` on one thread."""
    out = np.empty(g.shape[1], dtype=np.float64)
    for tile in range(g.shape[1] // TILE):
        _direct_tile(tile, g, a, kk, wr, wi, row_start, coherent, q, out)
    return out


# ------------------------------------------------------------------------ layout
@dataclass(frozen=True, eq=False)
class Layout:
    """A problem's virtual antennas as distinct positions × channels.

    Attributes
    ----------
    pos_xyz_m : ndarray, shape (P, 3)
        Distinct antenna positions, sorted by block.
    block_start : ndarray, shape (B + 1,), int64
        Block b (one antenna port: the positions that share a set of rows) holds positions
        ``block_start[b]:block_start[b+1]``. The coherent combination uses one block.
    k_rad_m : ndarray, shape (N,)
        Phase per metre of each column (channel); evenly spaced when ``even``.
    even : bool
        ``k_rad_m[n] = k_rad_m[0] + n·(k_rad_m[1] − k_rad_m[0])`` (columns fill the gaps).
    weight : ndarray, shape (P, N), complex128
        Σ w_i e^{jθ_i} of the virtual antennas at each position and channel, 0 if none.
    n_virtual : int
        Virtual antennas of the problem (the evaluations per grid point it stands for).
    """

    pos_xyz_m: np.ndarray
    block_start: np.ndarray
    k_rad_m: np.ndarray
    even: bool
    weight: np.ndarray
    n_virtual: int

    @property
    def fill(self) -> float:
        """Fraction of the P × N cells holding a virtual antenna."""
        return self.n_virtual / max(self.weight.size, 1)


def _even_columns(k: np.ndarray, *, max_columns: int) -> np.ndarray | None:
    """Column index of each distinct k when they lie on one evenly spaced comb, else None."""
    if len(k) == 1:
        return np.zeros(1, dtype=np.int64)
    dk = float(np.min(np.diff(k)))
    if dk <= 0:
        return None
    n = (k - k[0]) / dk
    col = np.rint(n).astype(np.int64)
    if np.max(np.abs(n - col)) > 1e-6 or col[-1] + 1 > max_columns:
        return None
    return col


def _row_blocks(pos_id: np.ndarray, row_of: np.ndarray, n_pos: int, n_rows: int) -> np.ndarray:
    """Connected components of the positions–rows graph: block id per position."""
    from scipy.sparse import coo_matrix
    from scipy.sparse.csgraph import connected_components

    n = n_pos + n_rows
    m = coo_matrix((np.ones(len(pos_id)), (pos_id, n_pos + row_of)), shape=(n, n))
    _, lab = connected_components(m, directed=False)
    _, blk = np.unique(lab[:n_pos], return_inverse=True)
    return blk


@dataclass(frozen=True, eq=False)
class _Structure:
    """The weight-independent part of a layout (reused when only the weights change)."""

    pos_xyz_m: np.ndarray
    block_start: np.ndarray
    k_rad_m: np.ndarray
    even: bool
    cell: np.ndarray  # flat index into (P, N) of every virtual antenna
    shape: tuple[int, int]


def _distinct_rows(xyz: np.ndarray) -> int:
    order = np.lexsort(xyz.T[::-1])
    s = xyz[order]
    return 1 + int(np.count_nonzero(np.any(s[1:] != s[:-1], axis=1))) if len(s) else 0


def _structure(ant_xyz_m: np.ndarray, k_rad_m: np.ndarray, row_start: np.ndarray,
               coherent: bool) -> _Structure | None:
    upos, pos_id = np.unique(ant_xyz_m, axis=0, return_inverse=True)
    pos_id = pos_id.ravel()
    uk, ch = np.unique(k_rad_m, return_inverse=True)
    ch = ch.ravel()
    cols = _even_columns(uk, max_columns=max(4 * len(uk), 8))
    even = cols is not None
    if even:
        n_cols = int(cols[-1]) + 1
        kcol = uk[0] + (uk[1] - uk[0]) * np.arange(n_cols) if len(uk) > 1 else uk.copy()
        col = cols[ch]
    else:
        n_cols = len(uk)
        kcol = uk
        col = ch
    n_pos = len(upos)
    if coherent:
        blk = np.zeros(n_pos, dtype=np.int64)
    else:
        n_rows = len(row_start) - 1
        row_of = np.repeat(np.arange(n_rows), np.diff(row_start))
        row_ch = np.unique(np.stack([row_of, ch], 1), axis=0)
        if np.any(np.diff(row_ch[:, 0]) == 0):
            return None  # a row with two channels
        blk = _row_blocks(pos_id, row_of, n_pos, n_rows)
        # each (block, column) pair must belong to exactly one row (a row lies in one
        # block: blocks are the components of the positions-rows graph)
        pairs = np.unique(np.stack([blk[pos_id], col, row_of], 1), axis=0)
        if len(np.unique(pairs[:, :2], axis=0)) != len(pairs):
            return None
    order = np.argsort(blk, kind="stable")
    rank = np.empty(n_pos, dtype=np.int64)
    rank[order] = np.arange(n_pos)
    n_blocks = int(blk.max()) + 1
    block_start = np.concatenate(([0], np.cumsum(np.bincount(blk, minlength=n_blocks))))
    return _Structure(upos[order], block_start.astype(np.int64), kcol, even,
                      rank[pos_id] * n_cols + col, (n_pos, n_cols))


def _with_weights(st: _Structure, theta_rad: np.ndarray, weight: np.ndarray,
                  n_virtual: int) -> Layout:
    z = weight * np.exp(1j * theta_rad)
    size = st.shape[0] * st.shape[1]
    w = (np.bincount(st.cell, z.real, size) + 1j * np.bincount(st.cell, z.imag, size))
    return Layout(st.pos_xyz_m, st.block_start, st.k_rad_m, st.even,
                  w.reshape(st.shape), n_virtual)


def layout(ant_xyz_m: np.ndarray, k_rad_m: np.ndarray, theta_rad: np.ndarray,
           weight: np.ndarray, row_start: np.ndarray, *, coherent: bool) -> Layout | None:
    """The positions × channels layout of a problem, or None where it does not apply.

    For the grouped combination every row must be one channel of one block (a row's
    virtual antennas share one k, and no block holds two rows of one channel); otherwise
    the per-row magnitudes could not be formed from the dense matrix and None is returned.
    Virtual antennas at one position and channel (in one row) add their complex weights.
    """
    if len(k_rad_m) == 0:
        return None
    st = _structure(ant_xyz_m, k_rad_m, row_start, coherent)
    return None if st is None else _with_weights(st, theta_rad, weight, len(k_rad_m))


# ------------------------------------------------------------------------ front end
# Cost model (relative, from the benchmark on AVX-512): per (grid point, position) two
# polynomial sin/cos pairs and a distance, per (grid point, cell) a complex multiply-add;
# per (grid point, virtual antenna) on the direct path a distance and one sin/cos pair.
_COST_POSITION = 3.0
_COST_CELL = 1.0
_COST_DIRECT = 3.0

# Structures are cached by the identity of the positions, k and row arrays (shared by the
# problems that only differ in their weights, e.g. robust reweighting; the cache holds the
# arrays, so an id cannot be reused while cached); layouts on the problem object.
_STRUCTURE_CACHE = 64
_structures: OrderedDict = OrderedDict()
_layouts: weakref.WeakKeyDictionary = weakref.WeakKeyDictionary()
_NONE = ("none",)


def _grid_soa(points: np.ndarray, center: np.ndarray) -> tuple[np.ndarray, int]:
    """Centred grid points as (3, G') float64, G' padded up to a multiple of TILE."""
    n = len(points)
    n_pad = -(-n // TILE) * TILE
    g = np.empty((3, n_pad))
    g[:, :n] = (points - center).T
    if n_pad > n:
        g[:, n:] = g[:, n - 1: n]
    return g, n


def _dense_cost(n_pos: int, n_cols: int) -> float:
    return n_pos * (_COST_POSITION + _COST_CELL * n_cols)


_UNBUILT = ("unbuilt",)


def _cache_structure(key: tuple, p, st, worth: bool) -> None:
    _structures[key] = (p.ant_xyz_m, p.k_rad_m, p.row_start, st, worth)
    while len(_structures) > _STRUCTURE_CACHE:
        _structures.popitem(last=False)


def problem_layout(problem, *, worthwhile: bool = False) -> Layout | None:
    """:func:`layout` of an engine Problem (cached), or None where it does not apply.

    With ``worthwhile``, None also where the direct evaluation is cheaper (positions not
    shared by channels: continuous motion), found without building the layout.
    """
    from tagorder.localize.hologram.engine import Combine

    p = problem
    hit = _layouts.get(p)
    if hit is not None:
        return None if hit is _NONE or (worthwhile and not hit[1]) else hit[0]
    if p.combine not in (Combine.GROUPED, Combine.COHERENT) or p.n_virtual == 0:
        _layouts[p] = _NONE
        return None
    coherent = p.combine is Combine.COHERENT
    key = (id(p.ant_xyz_m), id(p.k_rad_m), id(p.row_start), coherent)
    cached = _structures.get(key)
    if cached is not None:
        try:
            _structures.move_to_end(key)
        except KeyError:  # evicted by another thread meanwhile: still valid here
            pass
        st, worth = cached[3], cached[4]
    else:
        n_pos = _distinct_rows(p.ant_xyz_m)
        n_ch = len(np.unique(p.k_rad_m))
        st, worth = _UNBUILT, _dense_cost(n_pos, n_ch) < _COST_DIRECT * p.n_virtual
    if st is _UNBUILT:
        if worthwhile and not worth:
            # remember the decision (the problems of one tag share their arrays), not a
            # layout: a later call without ``worthwhile`` may still build it
            _cache_structure(key, p, _UNBUILT, worth)
            return None
        st = _structure(p.ant_xyz_m, p.k_rad_m, p.row_start, coherent)
        if st is not None:
            worth = _dense_cost(*st.shape) < _COST_DIRECT * p.n_virtual
        _cache_structure(key, p, st, worth)
    if st is None:
        _layouts[p] = _NONE
        return None
    lay = _with_weights(st, p.theta_rad, p.weight, p.n_virtual)
    _layouts[p] = (lay, worth)
    return None if worthwhile and not worth else lay


def supports(problem) -> bool:
    """Whether :func:`fast_image` evaluates this problem (grouped or coherent)."""
    from tagorder.localize.hologram.engine import Combine

    return problem.combine in (Combine.GROUPED, Combine.COHERENT)


def choose(problem) -> str:
    """'dense' or 'direct': the cheaper evaluation of ``problem`` by the cost model."""
    return "direct" if problem_layout(problem, worthwhile=True) is None else "dense"


SERIAL_EVALUATIONS = 4_000_000
"""Below this many evaluations (grid points × virtual antennas, ~6 ms of one core) a kernel
runs on one thread. A parallel region waits for its slowest thread: on cores shared with
other processes that is a scheduler tick (4–8 ms measured on the 2-core benchmark machine),
so only calls that long gain from the pool (the default method on the 20-tag preset:
0.31 s with this threshold, 0.6–1.0 s at 2·10⁵; bench/results/speed.json)."""


def fast_image(problem, points: np.ndarray, *, dtype: type = np.float32,
               path: str | None = None) -> np.ndarray:
    """Un-normalised grouped/coherent image of ``problem`` at ``points`` (N, 3).

    Parameters
    ----------
    problem : engine.Problem
        combine GROUPED or COHERENT.
    points : ndarray, shape (N, 3), float64
    dtype : np.float32 or np.float64
        Arithmetic precision of the kernel (the output is float64).
    path : {'dense', 'direct'} or None
        Force an evaluation; None picks the cheaper (:func:`choose`).

    Returns
    -------
    ndarray, shape (N,), float64
    """
    from tagorder.localize.hologram.engine import Combine

    if not supports(problem):
        raise ValueError(f"fast_image evaluates grouped/coherent problems, got "
                         f"{problem.combine!r}")
    dtype = np.dtype(dtype).type
    if dtype not in (np.float32, np.float64):
        raise ValueError(f"dtype must be float32 or float64, got {dtype!r}")
    coherent = problem.combine is Combine.COHERENT
    path = choose(problem) if path is None else path
    if path not in ("dense", "direct"):
        raise ValueError(f"path must be 'dense' or 'direct', got {path!r}")
    points = np.asarray(points, dtype=np.float64)
    if len(points) == 0:
        return np.empty(0)
    center = 0.5 * (points.min(axis=0) + points.max(axis=0))
    g, n = _grid_soa(points, center)
    q = poly_tables(dtype)
    serial = n * problem.n_virtual < SERIAL_EVALUATIONS
    if path == "dense":
        lay = problem_layout(problem)
        if lay is None:
            raise ValueError("this problem has no positions × channels layout")
        a = np.ascontiguousarray((lay.pos_xyz_m - center).T)
        kk = lay.k_rad_m / TWO_PI
        dkk = (lay.k_rad_m[1] - lay.k_rad_m[0]) / TWO_PI if len(kk) > 1 else 0.0
        fn = dense_kernel_serial if serial else dense_kernel
        out = fn(g, a, lay.block_start, float(kk[0]), float(dkk), kk,
                 np.ascontiguousarray(lay.weight.real, dtype=dtype),
                 np.ascontiguousarray(lay.weight.imag, dtype=dtype), lay.even, coherent, q)
    else:
        a = np.ascontiguousarray((problem.ant_xyz_m - center).T)
        z = problem.weight * np.exp(1j * problem.theta_rad)
        fn = direct_kernel_serial if serial else direct_kernel
        out = fn(g, a, np.ascontiguousarray(problem.k_rad_m / TWO_PI), z.real.astype(dtype),
                 z.imag.astype(dtype), np.ascontiguousarray(problem.row_start, dtype=np.int64),
                 coherent, q)
    return out[:n]
