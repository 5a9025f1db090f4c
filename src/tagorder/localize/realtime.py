"""Tagoram in real time (Tagoram §4.3): holograms built incrementally, one read at a time.

Eq. 9–11 are sums over the reads, so each read adds a *sub-hologram* to the running image
(§4.3.2 "incremental generation"): :class:`IncrementalHologram` keeps the running sums
over a grid and adds each chunk of reads to them; :meth:`IncrementalHologram.image`
equals the batch image of the same reads (tested), and
:meth:`IncrementalHologram.estimate` is its peak.

Methods (each read is one virtual antenna A_{m,n}, its row the (antenna port, channel)):

* ``'nh'``: Naive Hologram, eq. 9: |Σ e^{J(θ − h)}| / n.
* ``'ah'``: Augmented Hologram, eq. 10: |Σ 2F(|θ − h|) e^{J(θ − h)}| / n.
* ``'dah'``: Differential Augmented Hologram, eq. 11, each row referenced to its first
  read as the paper does (the robust reference of ``tagoram-dah`` moves with every read,
  so it cannot be built incrementally).
* ``'grouped'``: tagorder's Σ_rows |Σ_{i∈row} e^{J(θ_i − h_i)}| / n, one running sum per row
  and the image updated by |S_new| − |S_old| of the row a read falls in.

``hashtable=True`` (``'nh'``/``'ah'``) is §4.3.1's phase hashtable: a table of grid cells
(relative to an antenna at the origin) sorted by their distance, so the cells whose phase
h(X, A) lies within ±κσ of a read's phase are a few contiguous runs of the table (one per
2π turn: the paper's 4096 phase bins, for every channel at once); only those *candidate
cells* are updated. Candidates are found with the antenna snapped to the grid lattice and
a window widened by the snap error, then each is evaluated exactly, so the hashtable image
is the plain one with every term beyond κσ dropped (``'ah'`` with κ = 3 loses terms
weighted < erfc(3/√2) = 0.27 %). ``'nh'`` with κ = 1 is the paper's literal NH-with-table.

The per-read cost on a 10⁶-cell grid is measured by ``tagorder bench speed``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Literal

import numba as nb
import numpy as np

from tagorder import C_M_S
from tagorder.localize.hologram import Combine, Grid, Problem
from tagorder.localize.hologram.fast import _sincos_reduced, poly_tables
from tagorder.localize.hologram.peak import _subgrid
from tagorder.model import Reads

Method = Literal["nh", "ah", "dah", "grouped"]
METHODS = ("nh", "ah", "dah", "grouped")


# ------------------------------------------------------------------------ grid layout
def _split_grid(grid: Grid) -> tuple[np.ndarray, np.ndarray]:
    """(outer (n_out, 3), inner (n_in, 3)) with cell o·n_in + j = outer[o] + inner[j] in
    the grid's C order; the inner axis is the last one with more than one point."""
    ax = [np.asarray(a, dtype=np.float64) for a in grid.axes]
    sizes = [len(a) for a in ax]
    inner_axis = max((i for i in range(3) if sizes[i] > 1), default=2)
    inner = np.zeros((sizes[inner_axis], 3))
    inner[:, inner_axis] = ax[inner_axis] - ax[inner_axis][0]
    lead = [ax[i] if i < inner_axis else ax[i][:1] for i in range(3)]
    lead[inner_axis] = ax[inner_axis][:1]
    mesh = np.meshgrid(*lead, indexing="ij")
    outer = np.stack([m.ravel() for m in mesh], axis=1)
    return np.ascontiguousarray(outer), np.ascontiguousarray(inner)


# ------------------------------------------------------------------------ kernels
def _amp(r, inv):  # pragma: no cover - replaced by the overload in compiled code
    """2F(|2πr|; σ) = erfc(|2πr|/(σ√2)) with ``inv`` = 2π/(σ√2), in r's precision:
    Abramowitz & Stegun 7.1.26 (|error| < 1.5e-7) with e^{−x²} = (e^{−x²/64})^64 from a
    short series (vectorises: no libm call; in float32 the squarings leave ~2e-6).
    erfc(4.5) < 2e-10 is where it stops."""
    raise NotImplementedError("compiled only")


@nb.extending.overload(_amp, fastmath=True)
def _ol_amp(r, inv):  # pragma: no cover - compiled
    if isinstance(r, nb.types.Float) and r.bitwidth == 32:
        def impl32(r, inv):
            f = np.float32
            x = min(abs(r) * inv, f(4.5))
            t = f(1.0) / (f(1.0) + f(0.3275911) * x)
            p = t * (f(0.254829592) + t * (f(-0.284496736) + t * (f(1.421413741) + t * (
                f(-1.453152027) + t * f(1.061405429)))))
            u = x * x * f(1.0 / 64.0)
            e = f(1.0) - u * (f(1.0) - u * (f(0.5) - u * (f(1.0 / 6.0) - u * (f(
                1.0 / 24.0) - u * (f(1.0 / 120.0) - u * f(1.0 / 720.0))))))
            e = e * e
            e = e * e
            e = e * e
            e = e * e
            e = e * e
            e = e * e
            return p * e
        return impl32

    def impl64(r, inv):
        x = min(abs(r) * inv, 4.5)
        t = 1.0 / (1.0 + 0.3275911 * x)
        p = t * (0.254829592 + t * (-0.284496736 + t * (1.421413741 + t * (
            -1.453152027 + t * 1.061405429))))
        u = x * x * (1.0 / 64.0)
        e = 1.0 - u * (1.0 - u * (0.5 - u * (1.0 / 6.0 - u * (1.0 / 24.0 - u * (
            1.0 / 120.0 - u * (1.0 / 720.0 - u * (1.0 / 5040.0 - u * (1.0 / 40320.0))))))))
        e = e * e
        e = e * e
        e = e * e
        e = e * e
        e = e * e
        e = e * e
        return p * e
    return impl64


@nb.njit(cache=True, fastmath=True, error_model="numpy")
def _coherent_outer(o, outer, inner, ant, kk, th, ref, rkk, rth, mode, tab, q, sr, si,
                    rbuf):  # pragma: no cover - compiled
    """Add reads to one outer line of cells. mode 0: nh, 1: ah, 2: dah (``ref``: the row
    reference's antenna, ``rkk``/``rth`` its turns per metre and phase in turns).
    ``inner`` is (3, n_in)."""
    n_in = inner.shape[1]
    half = q[0]
    base = o * n_in
    srow = sr[base:base + n_in]
    sirow = si[base:base + n_in]
    gx = inner[0]
    gy = inner[1]
    gz = inner[2]
    ox = outer[o, 0]
    oy = outer[o, 1]
    oz = outer[o, 2]
    for i in range(ant.shape[0]):
        ax = ant[i, 0] - ox
        ay = ant[i, 1] - oy
        az = ant[i, 2] - oz
        bx = ref[i, 0] - ox
        by = ref[i, 1] - oy
        bz = ref[i, 2] - oz
        k = kk[i]
        t0 = th[i]
        k1 = rkk[i]
        t1 = rth[i]
        if mode == 2:
            for j in range(n_in):
                dx = gx[j] - ax
                dy = gy[j] - ay
                dz = gz[j] - az
                ex = gx[j] - bx
                ey = gy[j] - by
                ez = gz[j] - bz
                t = (t0 - k * np.sqrt(dx * dx + dy * dy + dz * dz)) - (
                    t1 - k1 * np.sqrt(ex * ex + ey * ey + ez * ez))
                rbuf[j] = t - np.floor(t + half)
        else:
            for j in range(n_in):
                dx = gx[j] - ax
                dy = gy[j] - ay
                dz = gz[j] - az
                t = t0 - k * np.sqrt(dx * dx + dy * dy + dz * dz)
                rbuf[j] = t - np.floor(t + half)
        if mode == 0:
            for j in range(n_in):
                c, s = _sincos_reduced(rbuf[j], q)
                srow[j] += c
                sirow[j] += s
        else:
            for j in range(n_in):
                r = rbuf[j]
                c, s = _sincos_reduced(r, q)
                a = _amp(r, tab)
                srow[j] += a * c
                sirow[j] += a * s


@nb.njit(parallel=True, cache=True, nogil=True)
def coherent_update(outer, inner, ant, kk, th, ref, rkk, rth, mode, tab, q, sr,
                    si):  # pragma: no cover - compiled
    """Add the sub-holograms of reads (``ant`` (m, 3), ``kk`` turns/m, ``th`` turns) to
    the running sums ``sr + j·si`` (float32 or float64, one per cell), in parallel."""
    for o in nb.prange(outer.shape[0]):
        rbuf = np.empty(inner.shape[1], dtype=sr.dtype)
        _coherent_outer(o, outer, inner, ant, kk, th, ref, rkk, rth, mode, tab, q, sr, si,
                        rbuf)


@nb.njit(cache=True, nogil=True)
def coherent_update_serial(outer, inner, ant, kk, th, ref, rkk, rth, mode, tab, q, sr,
                           si):  # pragma: no cover - compiled
    """:func:`coherent_update` on one thread."""
    rbuf = np.empty(inner.shape[1], dtype=sr.dtype)
    for o in range(outer.shape[0]):
        _coherent_outer(o, outer, inner, ant, kk, th, ref, rkk, rth, mode, tab, q, sr, si,
                        rbuf)


@nb.njit(cache=True, fastmath=True)
def _grouped_outer(o, outer, inner, ant, kk, th, row, q, sr, si, tot,
                   rbuf):  # pragma: no cover - compiled
    n_in = inner.shape[1]
    half = q[0]
    base = o * n_in
    gx = inner[0]
    gy = inner[1]
    gz = inner[2]
    trow = tot[base:base + n_in]
    ox = outer[o, 0]
    oy = outer[o, 1]
    oz = outer[o, 2]
    for i in range(ant.shape[0]):
        ax = ant[i, 0] - ox
        ay = ant[i, 1] - oy
        az = ant[i, 2] - oz
        k = kk[i]
        t0 = th[i]
        srow = sr[row[i], base:base + n_in]
        sirow = si[row[i], base:base + n_in]
        for j in range(n_in):
            dx = gx[j] - ax
            dy = gy[j] - ay
            dz = gz[j] - az
            t = t0 - k * np.sqrt(dx * dx + dy * dy + dz * dz)
            rbuf[j] = t - np.floor(t + half)
        for j in range(n_in):
            c, s = _sincos_reduced(rbuf[j], q)
            a = srow[j]
            b = sirow[j]
            old = np.sqrt(a * a + b * b)
            a += c
            b += s
            srow[j] = a
            sirow[j] = b
            trow[j] += np.sqrt(a * a + b * b) - old


@nb.njit(parallel=True, cache=True, nogil=True)
def grouped_update(outer, inner, ant, kk, th, row, q, sr, si, tot):  # pragma: no cover
    """Add reads to their rows' running sums ``sr[row] + j·si[row]`` and the image
    ``tot`` = Σ_rows |S_row| (float64), in parallel."""
    for o in nb.prange(outer.shape[0]):
        rbuf = np.empty(inner.shape[1], dtype=sr.dtype)
        _grouped_outer(o, outer, inner, ant, kk, th, row, q, sr, si, tot, rbuf)


@nb.njit(cache=True, nogil=True)
def grouped_update_serial(outer, inner, ant, kk, th, row, q, sr, si, tot):  # pragma: no cover
    """:func:`grouped_update` on one thread."""
    rbuf = np.empty(inner.shape[1], dtype=sr.dtype)
    for o in range(outer.shape[0]):
        _grouped_outer(o, outer, inner, ant, kk, th, row, q, sr, si, tot, rbuf)


@nb.njit(cache=True, fastmath=True, nogil=True, error_model="numpy")
def table_update(dist, off, lo, hi, cell0, shape, ax0, steps, ant, kk, th, kappa_t, mode,
                 inv, q, sr, si):  # pragma: no cover - compiled
    """Hashtable update of one read: for each run [lo[m], hi[m]) of the distance-sorted
    table, the candidate offsets ``off`` (packed (di, dj, dk)) from the snapped antenna
    lattice point ``cell0``; in-grid cells are evaluated exactly (a vectorised pass over
    the run) and those whose wrapped residual is within ``kappa_t`` turns are added (a
    scalar scatter pass). Returns the number of cells updated."""
    nx, ny, nz = shape[0], shape[1], shape[2]
    mask = (1 << 21) - 1
    bias = 1 << 20
    n = 0
    width = 0
    for m in range(lo.shape[0]):
        width = max(width, hi[m] - lo[m])
    cell = np.empty(width, dtype=np.int64)
    cr = np.empty(width)
    ci = np.empty(width)
    for m in range(lo.shape[0]):
        a0 = lo[m]
        w = hi[m] - a0
        for j in range(w):
            p = off[a0 + j]
            ix = cell0[0] + (p >> 42) - bias
            iy = cell0[1] + ((p >> 21) & mask) - bias
            iz = cell0[2] + (p & mask) - bias
            dx = ax0[0] + ix * steps[0] - ant[0]
            dy = ax0[1] + iy * steps[1] - ant[1]
            dz = ax0[2] + iz * steps[2] - ant[2]
            t = th - kk * math.sqrt(dx * dx + dy * dy + dz * dz)
            r = t - np.floor(t + 0.5)
            c, s = _sincos_reduced(r, q)
            amp = 1.0 if mode == 0 else _amp(r, inv)
            inside = ((ix >= 0) & (ix < nx) & (iy >= 0) & (iy < ny) & (iz >= 0) & (iz < nz)
                      & (abs(r) <= kappa_t))
            cell[j] = (ix * ny + iy) * nz + iz if inside else -1
            cr[j] = amp * c
            ci[j] = amp * s
        for j in range(w):
            g = cell[j]
            if g >= 0:
                sr[g] += cr[j]
                si[g] += ci[j]
                n += 1
    return n


# ------------------------------------------------------------------------ hashtable
_BIAS = 1 << 20


@dataclass
class PhaseTable:
    """§4.3.1's hashtable: lattice offsets from an antenna at the origin, sorted by their
    distance (one table serves every channel: the cells of phase bin [φ, φ + Δφ) at
    wavenumber k are the distance runs [(φ + 2πm)/k, (φ + Δφ + 2πm)/k))."""

    dist: np.ndarray  # (T,) sorted distances of the offsets, metres (float32)
    off: np.ndarray  # (T,) packed offsets (di, dj, dk)
    plane: np.ndarray  # (3,) the continuous offset along degenerate axes
    box: np.ndarray  # (3, 2) offset range covered

    @classmethod
    def build(cls, steps: np.ndarray, box: np.ndarray, plane: np.ndarray) -> PhaseTable:
        rng = [np.arange(box[a, 0], box[a, 1] + 1) for a in range(3)]
        mesh = np.meshgrid(*rng, indexing="ij")
        di, dj, dk = (m.ravel().astype(np.int64) for m in mesh)
        d = np.sqrt((di * steps[0] + plane[0]) ** 2 + (dj * steps[1] + plane[1]) ** 2
                    + (dk * steps[2] + plane[2]) ** 2).astype(np.float32)
        order = np.argsort(d, kind="stable")
        packed = (((di + _BIAS) << 42) | ((dj + _BIAS) << 21) | (dk + _BIAS))[order]
        return cls(d[order], packed, plane, box)


# ------------------------------------------------------------------------ the class
def read_rows(reads: Reads) -> np.ndarray:
    """The row key of each read: (antenna port, channel frequency)."""
    return reads.antenna.astype(np.int64) * 10**12 + np.round(reads.frequency_hz).astype(
        np.int64)


class IncrementalHologram:
    """A Tagoram hologram over a fixed grid, built one chunk of reads at a time.

    Parameters
    ----------
    grid : Grid
        The cells (a 1000 × 1000 plane is 10⁶ cells).
    method : {'nh', 'ah', 'dah', 'grouped'}
        See the module docstring.
    sigma_rad : float
        Thermal-noise σ of the augmented amplitude 2F(·; σ) ('ah'; 'dah' uses σ·√2 as
        eq. 11 does).
    hashtable : bool
        Update only the candidate cells of each read (§4.3.1; 'nh' and 'ah').
    kappa : float
        Candidate window ±κσ of the hashtable; default 1 for 'nh' (the paper's), 3 for 'ah'.
    dtype : np.float32 or np.float64
        Precision of the geometry and the running sums: float64 gives the batch image to
        ~1e-8 (the erfc approximation of 'ah'/'dah'; 'nh'/'grouped' to rounding), float32
        to ~1e-5 at about twice the speed.
    parallel : bool
        Update with the thread pool (about twice as fast on idle cores) or on the calling
        thread (default: steady when other processes share the cores, where a parallel
        region costs a scheduler tick).
    table_margin_m : float, optional
        How far antennas may move along each gridded axis from the first read's antenna
        before the hashtable is rebuilt larger; default half the grid's extent.

    Notes
    -----
    The reads must carry ``antenna_xyz_m``. Images are normalised by the number of reads
    (a perfect fit is 1), as :func:`tagorder.localize.hologram.image` normalises by the
    weight sum of unit weights.
    """

    def __init__(self, grid: Grid, *, method: Method = "dah", sigma_rad: float = 0.1,
                 hashtable: bool = False, kappa: float | None = None,
                 dtype: type = np.float32, parallel: bool = False,
                 table_margin_m: float | None = None) -> None:
        if method not in METHODS:
            raise ValueError(f"method must be one of {METHODS}, got {method!r}")
        if hashtable and method not in ("nh", "ah"):
            raise ValueError("the phase hashtable selects cells by absolute phase; it "
                             f"applies to 'nh' and 'ah', not {method!r} (whose rows' unknown "
                             "offsets move every candidate arc)")
        self.dtype = np.dtype(dtype).type
        if self.dtype not in (np.float32, np.float64):
            raise ValueError(f"dtype must be float32 or float64, got {dtype!r}")
        self.grid = grid
        self.method = method
        self.sigma_rad = float(sigma_rad) * (math.sqrt(2.0) if method == "dah" else 1.0)
        self.hashtable = hashtable
        self.kappa = float(kappa if kappa is not None else (1.0 if method == "nh" else 3.0))
        self.parallel = parallel
        self.table_margin_m = table_margin_m
        outer, inner = _split_grid(grid)
        # geometry in the sums' precision, centred on the grid (float32 keeps ~1e-7 m)
        self._centre = np.array([0.5 * (a[0] + a[-1]) for a in grid.axes])
        self.outer = np.ascontiguousarray(outer - self._centre, dtype=self.dtype)
        self.inner = np.ascontiguousarray(inner.T, dtype=self.dtype)  # (3, n_in)
        n = grid.size
        self.n_reads = 0
        self._q = poly_tables(self.dtype)
        self._q64 = poly_tables(np.float64)
        self._tab = self.dtype(2 * math.pi / (self.sigma_rad * math.sqrt(2.0)))  # see _amp
        self._inv64 = 2 * math.pi / (self.sigma_rad * math.sqrt(2.0))
        self._const = 0.0  # DAH: each row's first read adds exactly 1 to every cell
        if method == "grouped":
            self._rows: dict[int, int] = {}
            self._sr = np.zeros((0, n), dtype=self.dtype)
            self._si = np.zeros((0, n), dtype=self.dtype)
            self._tot = np.zeros(n)
        else:
            self._sr = np.zeros(n, dtype=self.dtype)
            self._si = np.zeros(n, dtype=self.dtype)
        self._refs: dict[int, tuple[np.ndarray, float, float]] = {}
        self._tables: dict[tuple, PhaseTable] = {}
        self.candidates = 0  # cells updated through the hashtable so far

    # ---------------------------------------------------------------- updating
    def update(self, reads: Reads) -> None:
        """Add a chunk of reads (in time order; ``antenna_xyz_m`` resolved)."""
        if reads.antenna_xyz_m is None:
            raise ValueError("reads need antenna_xyz_m (resolve them with "
                             "tagorder.model.geometry.resolve_antenna_positions)")
        m = len(reads)
        if m == 0:
            return
        ant = np.ascontiguousarray(reads.antenna_xyz_m, dtype=np.float64)
        kk = 2.0 * reads.frequency_hz / C_M_S  # turns per metre of round trip (4πf/c / 2π)
        th = np.asarray(reads.phase_rad, dtype=np.float64) / (2 * math.pi)
        rows = read_rows(reads)
        self.n_reads += m
        if self.hashtable:
            for i in range(m):
                self._update_table(ant[i], float(kk[i]), float(th[i]))
            return
        dt = self.dtype
        ant_c = np.ascontiguousarray(ant - self._centre, dtype=dt)
        kk_c = kk.astype(dt)
        th_c = th.astype(dt)
        if self.method == "grouped":
            self._update_grouped(ant_c, kk_c, th_c, rows)
        elif self.method == "dah":
            self._update_dah(ant_c, kk_c, th_c, rows)
        else:
            self._coherent(ant_c, kk_c, th_c, ant_c, kk_c, th_c,
                           0 if self.method == "nh" else 1)

    def _coherent(self, ant, kk, th, ref, rkk, rth, mode) -> None:
        fn = coherent_update if self.parallel else coherent_update_serial
        fn(self.outer, self.inner, ant, kk, th, np.ascontiguousarray(ref), rkk, rth, mode,
           self._tab, self._q, self._sr, self._si)

    def _update_dah(self, ant, kk, th, rows) -> None:
        keep = np.ones(len(rows), dtype=bool)
        ref = np.empty_like(ant)
        rkk = np.empty_like(kk)
        rth = np.empty_like(th)
        for i, r in enumerate(rows.tolist()):
            if r not in self._refs:
                self._refs[r] = (ant[i].copy(), float(kk[i]), float(th[i]))
                self._const += 1.0  # residual 0 against itself: amplitude 1, phasor 1
                keep[i] = False
            a, k1, t1 = self._refs[r]
            ref[i], rkk[i], rth[i] = a, k1, t1
        if keep.any():
            self._coherent(ant[keep], kk[keep], th[keep], ref[keep], rkk[keep], rth[keep], 2)

    def _update_grouped(self, ant, kk, th, rows) -> None:
        idx = np.empty(len(rows), dtype=np.int64)
        for i, r in enumerate(rows.tolist()):
            if r not in self._rows:
                self._rows[r] = len(self._rows)
            idx[i] = self._rows[r]
        need = len(self._rows)
        if need > self._sr.shape[0]:
            grow = need - self._sr.shape[0]
            z = np.zeros((grow, self.grid.size), dtype=self.dtype)
            self._sr = np.concatenate([self._sr, z])
            self._si = np.concatenate([self._si, z])
        fn = grouped_update if self.parallel else grouped_update_serial
        fn(self.outer, self.inner, ant, kk, th, idx, self._q, self._sr, self._si, self._tot)

    # ---------------------------------------------------------------- hashtable
    def _table_for(self, a: np.ndarray) -> tuple[PhaseTable, np.ndarray]:
        g = self.grid
        steps = g.steps_m
        ax0 = np.array([ax[0] for ax in g.axes])
        shape = np.array(g.shape)
        gridded = shape > 1
        lat = np.where(gridded, np.rint((a - ax0) / np.where(gridded, steps, 1.0)), 0)
        lat = lat.astype(np.int64)
        plane = np.where(gridded, 0.0, ax0 - a)
        key = tuple(np.round(plane, 6))
        tab = self._tables.get(key)
        lo = -lat
        hi = shape - 1 - lat
        if tab is None or np.any(lo < tab.box[:, 0]) or np.any(hi > tab.box[:, 1]):
            margin = (np.full(3, self.table_margin_m) if self.table_margin_m is not None
                      else 0.5 * (shape - 1) * steps)
            mg = np.where(gridded, np.ceil(margin / np.where(gridded, steps, 1.0)), 0)
            box = np.stack([lo - mg, hi + mg], axis=1).astype(np.int64)
            if tab is not None:
                box[:, 0] = np.minimum(box[:, 0], tab.box[:, 0])
                box[:, 1] = np.maximum(box[:, 1], tab.box[:, 1])
            tab = PhaseTable.build(np.where(gridded, steps, 0.0), box, plane)
            self._tables[key] = tab
        return tab, lat

    def _update_table(self, a: np.ndarray, kk: float, th: float) -> None:
        g = self.grid
        steps = np.where(np.array(g.shape) > 1, g.steps_m, 0.0)
        ax0 = np.array([ax[0] for ax in g.axes])
        tab, lat = self._table_for(a)
        snap = ax0 + lat * steps
        err = float(np.linalg.norm(np.where(np.array(g.shape) > 1, a - snap, 0.0)))
        # cells with |θ − k·d| ≤ κσ (+ the snap error k·|δ|), as runs of the sorted table
        # |wrap(θ − k·d)| ≤ w (turns) ⇔ d ∈ [(θ − w + m)/k, (θ + w + m)/k] for some m ≥ 0;
        # the table's distances (from the snapped antenna) are within err of the true ones
        w = self.kappa * self.sigma_rad / (2 * math.pi)
        m = np.arange(0, int(math.ceil(kk * float(tab.dist[-1]) + w)) + 1)
        pad = err + 1e-6
        lo = np.searchsorted(tab.dist, ((th - w + m) / kk - pad).astype(np.float32),
                             "left").astype(np.int64)
        hi = np.searchsorted(tab.dist, ((th + w + m) / kk + pad).astype(np.float32),
                             "right").astype(np.int64)
        self.candidates += table_update(
            tab.dist, tab.off, lo, hi, lat, np.array(g.shape, dtype=np.int64), ax0, steps,
            a, kk, th, self.kappa * self.sigma_rad / (2 * math.pi),
            0 if self.method == "nh" else 1, self._inv64, self._q64, self._sr, self._si)

    # ---------------------------------------------------------------- reading
    def image(self) -> np.ndarray:
        """The normalised image, shape ``grid.shape`` (float64)."""
        n = max(self.n_reads, 1)
        if self.method == "grouped":
            img = self._tot / n
        else:
            img = np.hypot(self._sr.astype(np.float64) + self._const,
                           self._si.astype(np.float64)) / n
        return img.reshape(self.grid.shape)

    def estimate(self) -> tuple[np.ndarray, float]:
        """The image's peak: position (3,), metres (sub-grid interpolated), and value."""
        img = self.image()
        idx = self.grid.unravel(int(np.argmax(img)))
        return _subgrid(img, self.grid, idx), float(img[idx])


def batch_problem(reads: Reads, method: Method, *, sigma_rad: float = 0.1) -> Problem:
    """The engine problem whose batch image :class:`IncrementalHologram` builds: one
    virtual antenna per read, rows (antenna port, channel) in order of their first read,
    reads in time order within a row, unit weights."""
    rows = read_rows(reads)
    _, first = np.unique(rows, return_index=True)
    rank = np.empty(len(first), dtype=np.int64)
    rank[np.argsort(first)] = np.arange(len(first))
    _, inv = np.unique(rows, return_inverse=True)
    order = np.lexsort((np.arange(len(rows)), rank[inv]))
    rid = rank[inv][order]
    row_start = np.concatenate(([0], np.cumsum(np.bincount(rid, minlength=len(first)))))
    comb = {"nh": Combine.COHERENT, "ah": Combine.AUGMENTED, "dah": Combine.DIFFERENTIAL,
            "grouped": Combine.GROUPED}[method]
    assert reads.antenna_xyz_m is not None
    return Problem(
        ant_xyz_m=np.ascontiguousarray(reads.antenna_xyz_m[order]),
        k_rad_m=np.ascontiguousarray(4 * math.pi * reads.frequency_hz[order] / C_M_S),
        theta_rad=np.ascontiguousarray(reads.phase_rad[order]),
        weight=np.ones(len(order)),
        row_start=row_start.astype(np.int64),
        combine=comb,
        sigma_rad=sigma_rad * (math.sqrt(2.0) if method == "dah" else 1.0),
        robust_reference=False,
    )
