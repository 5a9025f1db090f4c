"""The coarse-to-fine peak search of :func:`.peak.search`, compiled whole for COSINE pair
problems (the default method and AdaRF's L1), and the default method's leaner schedule.

:func:`.peak.search` spends much of a tag's time in Python between kernel calls: about ten
grids per tag, each built, laid out, evaluated and argmax-ed from Python, 2-4 ms of
interpreter work per tag beside the kernel's own. :func:`pair_search` runs a schedule in one
compiled call, on the same kernel (:func:`.pairs._cosine_tiles`):

* ``lean=False``: :func:`.peak.search`'s schedule (its docstring): the same grids
  (:meth:`.Grid.regular`, :meth:`.Grid.around`), lobes, sweep, refinement and parabolic
  sub-grid steps. The one difference in arithmetic is the centre each grid is shifted to
  before the kernel (the mean of its axes rather than numpy's pairwise mean of its points),
  which moves image values by ~1e-15 relative; the peaks found are the same
  (``tests/test_pair_search.py``).
* ``lean=True`` (the default method's): the same coarse grid and sweep, with two changes
  made for pair images, which are smooth (a pair's modelled difference k·Δd changes slowly
  with the position: no fringes at the wavelength):

  1. **Lobes are local maxima** of the coarse image's profile along x (its maximum over y
     and z at each x), best first, at least ``lobe_exclude_m`` apart. The Python schedule
     takes the best *points* 5 cm apart, which on a broad peak are that peak's own
     shoulders: two of its three refinements climbed back to the same peak.
  2. **Compass refinement**: grids of 3 points per free axis at ±step around the best point
     (then the parabolic sub-grid step), the step halved from the coarse step down to
     ``fine_step_m``: 27 points a level instead of 343.

  3. Optionally (``coarse_precision='float32'``, the default method's) the coarse grid and
     the height sweep, which only choose where to refine, in single precision (distances
     included); the refinement stays in float64.
  4. Optionally (``stencil='cross'``, the default method's) compass steps on a cross of at
     most 11 points instead of the 27-point cube: the centre, ±step along each free axis
     and the four height-depth diagonals (the range ridge runs across y and z), then the
     best point or, if the centre is best, a parabolic step along each axis.

  On the development sets (``bench/results/README.md``, "The compiled search") this, from
  the default method's coarser grid, moved `default`'s positions by at most 3.4 mm and
  changed no set's exact or ±1 order beyond 2 of 300 tags, with 1/8 of the kernel
  evaluations.

Numba's cache checks only the calling function's own file: after editing the kernel
(:func:`.pairs._cosine_tiles`, :mod:`.fast`'s polynomials or ``TILE``), clear the
``__pycache__`` ``*.nbi``/``*.nbc`` files, or this module keeps the old kernel compiled in
(a fresh clone, as CI runs, has no cache).
"""

from __future__ import annotations

import math

import numba as nb
import numpy as np

from tagorder.localize.hologram.engine import PRECISIONS
from tagorder.localize.hologram.fast import TILE, TWO_PI, poly_tables
from tagorder.localize.hologram.pairs import COSINE, PairSet, _cosine_tiles
from tagorder.localize.hologram.peak import Peak

__all__ = ["pair_search"]

_PROTO = {"float64": np.zeros(1), "float32": np.zeros(1, dtype=np.float32)}

CROSS_TILE = 16
"""Tile width for the compass cross (at most 11 points)."""

SMALL_TILE = 32
"""Tile width for grids of at most this many points (a compass step's 27), instead of
:data:`~.fast.TILE`: padding 27 points to 64 more than doubled their cost."""


@nb.njit(cache=True, nogil=True)
def _axis(lo, hi, st):  # pragma: no cover - compiled
    """:meth:`.Grid._from_ranges` for one axis."""
    n = int(math.floor((hi - lo) / st + 1e-9)) + 1
    mid = 0.5 * (lo + hi)
    out = np.empty(n)
    for i in range(n):
        out[i] = mid + (i - (n - 1) / 2.0) * st
    return out


@nb.njit(cache=True, nogil=True)
def _image(ax, ay, az, ant, kk, pa, pb, cd, sd, w, q, wsum, proto):  # pragma: no cover
    """Normalised pair image on the grid ``ax × ay × az`` (C order), shape (nx·ny·nz,);
    the grid, antennas and wavenumbers centred and cast to ``proto``'s dtype (float64, or
    float32 for the coarse stages of the lean schedule)."""
    nx, ny, nz = len(ax), len(ay), len(az)
    n = nx * ny * nz
    px = np.empty(n)
    py = np.empty(n)
    pz = np.empty(n)
    p = 0
    for i in range(nx):
        for j in range(ny):
            for k in range(nz):
                px[p] = ax[i]
                py[p] = ay[j]
                pz[p] = az[k]
                p += 1
    return _points_image(px, py, pz, ax.mean(), ay.mean(), az.mean(), ant, kk, pa, pb, cd,
                         sd, w, q, wsum, proto)


@nb.njit(cache=True, nogil=True)
def _points_image(px, py, pz, cx, cy, cz, ant, kk, pa, pb, cd, sd, w, q, wsum,
                  proto):  # pragma: no cover - compiled
    """Normalised pair image at the points (px, py, pz), shape (n,), everything centred on
    (cx, cy, cz) (see :func:`_image`)."""
    n = len(px)
    tile_n = CROSS_TILE if n <= CROSS_TILE else SMALL_TILE if n <= SMALL_TILE else TILE
    n_pad = -(-n // tile_n) * tile_n
    g = np.empty((3, n_pad), dtype=proto.dtype)
    for r in range(n):
        g[0, r] = px[r] - cx
        g[1, r] = py[r] - cy
        g[2, r] = pz[r] - cz
    for r in range(n, n_pad):
        g[0, r] = g[0, n - 1]
        g[1, r] = g[1, n - 1]
        g[2, r] = g[2, n - 1]
    a = np.empty((3, ant.shape[0]), dtype=proto.dtype)
    for i in range(ant.shape[0]):
        a[0, i] = ant[i, 0] - cx
        a[1, i] = ant[i, 1] - cy
        a[2, i] = ant[i, 2] - cz
    raw = _cosine_tiles(g, a, kk.astype(proto.dtype), pa, pb, cd, sd, w, q, tile_n)
    out = np.empty(n)
    for r in range(n):
        out[r] = raw[r] / wsum
    return out


@nb.njit(cache=True, nogil=True)
def _cross_peak(center, step, free, region, ant, kk, pa, pb, cd, sd, w, q, wsum,
                proto):  # pragma: no cover - compiled
    """One compass step on the cross (the centre, ±``step`` along each free axis and, when
    height and depth are both free, the four (y, z) diagonals: 11 points, inside
    ``region``): the best point, or, when the centre is best, the centre moved by each
    axis's parabolic step (as :func:`_subgrid`) where both neighbours were evaluated.
    Returns (position (3,), value, evaluations)."""
    px = np.empty(11)
    py = np.empty(11)
    pz = np.empty(11)
    px[0], py[0], pz[0] = center[0], center[1], center[2]
    slot = np.full((3, 2), -1, dtype=np.int64)
    n = 1
    for d in range(3):
        if not free[d]:
            continue
        for side in range(2):
            v = center[d] + (step[d] if side else -step[d])
            if v < region[d, 0] - 1e-12 or v > region[d, 1] + 1e-12:
                continue
            px[n], py[n], pz[n] = center[0], center[1], center[2]
            if d == 0:
                px[n] = v
            elif d == 1:
                py[n] = v
            else:
                pz[n] = v
            slot[d, side] = n
            n += 1
    if free[1] and free[2]:  # the (y, z) diagonals: the range ridge runs across y and z
        for sy in (-1.0, 1.0):
            for sz in (-1.0, 1.0):
                vy = center[1] + sy * step[1]
                vz = center[2] + sz * step[2]
                if (region[1, 0] - 1e-12 <= vy <= region[1, 1] + 1e-12
                        and region[2, 0] - 1e-12 <= vz <= region[2, 1] + 1e-12):
                    px[n], py[n], pz[n] = center[0], vy, vz
                    n += 1
    img = _points_image(px[:n], py[:n], pz[:n], center[0], center[1], center[2], ant, kk,
                        pa, pb, cd, sd, w, q, wsum, proto)
    b = int(np.argmax(img))
    pos = np.array([px[b], py[b], pz[b]])
    if b == 0:
        for d in range(3):
            lo, hi = slot[d, 0], slot[d, 1]
            if lo < 0 or hi < 0:
                continue
            den = img[lo] - 2 * img[0] + img[hi]
            if den < 0:
                off = 0.5 * (img[lo] - img[hi]) / den
                pos[d] += min(max(off, -0.5), 0.5) * step[d]
    return pos, img[b], n * ant.shape[0]


@nb.njit(cache=True, nogil=True)
def _subgrid(img, ax, ay, az, ix, iy, iz):  # pragma: no cover - compiled
    """:func:`.peak._subgrid`: parabolic interpolation along each axis, shape (3,)."""
    nx, ny, nz = len(ax), len(ay), len(az)
    idx = (ix, iy, iz)
    dims = (nx, ny, nz)
    pos = np.array([ax[ix], ay[iy], az[iz]])
    steps = np.array([ax[1] - ax[0] if nx > 1 else 0.0, ay[1] - ay[0] if ny > 1 else 0.0,
                      az[1] - az[0] if nz > 1 else 0.0])
    y1 = img[(ix * ny + iy) * nz + iz]
    for d in range(3):
        i = idx[d]
        if dims[d] < 3 or i == 0 or i == dims[d] - 1:
            continue
        if d == 0:
            lo = ((ix - 1) * ny + iy) * nz + iz
            hi = ((ix + 1) * ny + iy) * nz + iz
        elif d == 1:
            lo = (ix * ny + iy - 1) * nz + iz
            hi = (ix * ny + iy + 1) * nz + iz
        else:
            lo = (ix * ny + iy) * nz + iz - 1
            hi = (ix * ny + iy) * nz + iz + 1
        y0 = img[lo]
        y2 = img[hi]
        den = y0 - 2 * y1 + y2
        if den < 0:
            off = 0.5 * (y0 - y2) / den
            pos[d] += min(max(off, -0.5), 0.5) * steps[d]
    return pos


@nb.njit(cache=True, nogil=True)
def _around(center, half, step, region):  # pragma: no cover - compiled
    """:meth:`.Grid.around` clipped to ``region`` (3, 2): the three axes."""
    axes = []
    for d in range(3):
        lo = max(center[d] - half[d], region[d, 0])
        hi = min(center[d] + half[d], region[d, 1])
        hi = max(hi, lo)
        axes.append(_axis(lo, hi, step[d] if half[d] > 0 else 1.0))
    return axes[0], axes[1], axes[2]


@nb.njit(cache=True, nogil=True)
def _find_peak(ax, ay, az, ant, kk, pa, pb, cd, sd, w, q, wsum, proto):  # pragma: no cover
    """:func:`.peak.find_peak`: (position (3,), value, evaluations)."""
    img = _image(ax, ay, az, ant, kk, pa, pb, cd, sd, w, q, wsum, proto)
    flat = int(np.argmax(img))
    ny, nz = len(ay), len(az)
    ix, rem = divmod(flat, ny * nz)
    iy, iz = divmod(rem, nz)
    pos = _subgrid(img, ax, ay, az, ix, iy, iz)
    return pos, img[flat], len(img) * ant.shape[0]


@nb.njit(cache=True, nogil=True)
def _coarser_than(cur, free, fine_step):  # pragma: no cover - compiled
    """Whether a free axis's step is still above ``fine_step``."""
    for d in range(3):
        if free[d] and cur[d] > fine_step + 1e-12:
            return True
    return False


@nb.njit(cache=True, nogil=True)
def _search(ant, kk, pa, pb, cd, sd, w, q, wsum, region, coarse_step, fine_step,
            candidates, lobe_exclude, sweep_step, refine_ratio, lean, coarse_proto,
            proto, cross, cross_below):  # pragma: no cover
    """:func:`.peak.search` (its docstring); returns (xyz (3,), value, sharpness, evals)."""
    span = region[:, 1] - region[:, 0]
    free = span > 0
    collapsed = (coarse_step <= 0) & free
    any_collapsed = collapsed.any()
    creg = region.copy()
    cst = np.empty(3)
    for d in range(3):
        if collapsed[d]:
            m = 0.5 * (region[d, 0] + region[d, 1])
            creg[d, 0] = m
            creg[d, 1] = m
        cst[d] = coarse_step[d] if coarse_step[d] > 0 else 1.0
    ax = _axis(creg[0, 0], creg[0, 1], cst[0])
    ay = _axis(creg[1, 0], creg[1, 1], cst[1])
    az = _axis(creg[2, 0], creg[2, 1], cst[2])
    img = _image(ax, ay, az, ant, kk, pa, pb, cd, sd, w, q, wsum, coarse_proto)
    evals = len(img) * ant.shape[0]
    ny, nz = len(ay), len(az)
    # lobes: the best points at least lobe_exclude apart along x, best first; with
    # ``lean``, only local maxima of the image's profile along x (its maximum over
    # y and z per x): the best point 5 cm beside a broad peak is that peak's shoulder
    if lean:
        nx = len(ax)
        arg = np.empty(nx, dtype=np.int64)
        prof = np.empty(nx)
        for i in range(nx):
            b = i * ny * nz
            arg[i] = b
            for r in range(b, b + ny * nz):
                if img[r] > img[arg[i]]:
                    arg[i] = r
            prof[i] = img[arg[i]]
        peaks = []
        for i in range(nx):
            if (i == 0 or prof[i] >= prof[i - 1]) and (i == nx - 1 or prof[i] > prof[i + 1]):
                peaks.append(arg[i])
        if len(peaks) == 0:  # no strict maximum (NaN values): the best point
            peaks.append(int(np.argmax(img)))
        order = np.array(peaks, dtype=np.int64)
        order = order[np.argsort(-img[order], kind="mergesort")]
    else:  # stable, as peak._lobes: ties rank as numpy ranks them
        order = np.argsort(img, kind="mergesort")[::-1][: max(50, candidates * 20)]
    picks = np.empty(candidates, dtype=np.int64)
    n_picks = 0
    for r in range(len(order)):
        xr = ax[order[r] // (ny * nz)]
        ok = True
        for t in range(n_picks):
            if not abs(xr - ax[picks[t] // (ny * nz)]) > lobe_exclude:
                ok = False
                break
        if ok:
            picks[n_picks] = order[r]
            n_picks += 1
            if n_picks >= candidates:
                break
    # sharpness: 1 - (best farther than lobe_exclude along x) / peak
    top = img[picks[0]]
    x0 = ax[picks[0] // (ny * nz)]
    sharp = 0.0
    if top > 0:
        other = -np.inf
        for r in range(len(img)):
            if abs(ax[r // (ny * nz)] - x0) > lobe_exclude and img[r] > other:
                other = img[r]
        sharp = 1.0 if other == -np.inf else min(max(1.0 - other / top, 0.0), 1.0)
    start = np.empty(3)
    for d in range(3):
        start[d] = coarse_step[d] if coarse_step[d] > 0 else min(sweep_step, max(span[d], 1e-9))
    best = np.zeros(3)
    best_value = -np.inf
    have = False
    zero = np.zeros(3)
    for t in range(n_picks):
        fi = picks[t]
        if t > 0 and img[fi] < top - 0.3 * abs(top):
            continue
        ix, rem = divmod(fi, ny * nz)
        iy, iz = divmod(rem, nz)
        center = _subgrid(img, ax, ay, az, ix, iy, iz)
        value = img[fi]
        if any_collapsed:
            hw = span / 2.0
            mid = np.empty(3)
            for d in range(3):
                mid[d] = 0.5 * (region[d, 0] + region[d, 1])
            if not collapsed[0]:
                hw[0] = 0.0
                mid[0] = center[0]
            gx, gy, gz = _around(mid, hw, start, region)
            center, value, e = _find_peak(gx, gy, gz, ant, kk, pa, pb, cd, sd, w, q, wsum,
                                          coarse_proto)
            evals += e
        cur = start.copy()
        while lean:
            # compass steps: 3 points per free axis at ±cur (their 27-point grid, or with
            # ``cross`` the cross of at most 11), then half the step, until fine_step
            if cross and not _coarser_than(cur, free, cross_below):
                center, value, e = _cross_peak(center, cur, free, region, ant, kk, pa, pb,
                                               cd, sd, w, q, wsum, proto)
            else:
                hw = np.where(free, cur, zero)
                gx, gy, gz = _around(center, hw, cur, region)
                center, value, e = _find_peak(gx, gy, gz, ant, kk, pa, pb, cd, sd, w, q,
                                              wsum, proto)
            evals += e
            if not _coarser_than(cur, free, fine_step):
                break
            cur = np.maximum(cur / 2.0, fine_step)
        while not lean:
            if not _coarser_than(cur, free, fine_step):
                break
            new = np.minimum(cur, np.maximum(cur / refine_ratio, fine_step))
            hw = np.where(free, cur, zero)
            gx, gy, gz = _around(center, hw, new, region)
            center, value, e = _find_peak(gx, gy, gz, ant, kk, pa, pb, cd, sd, w, q, wsum,
                                          proto)
            evals += e
            cur = new
        if not have or value > best_value:
            best = center
            best_value = value
            have = True
    return best, best_value, sharp, evals


def pair_search(ant_xyz_m: np.ndarray, k_rad_m: np.ndarray, pairs: PairSet,
                region_m: np.ndarray, *,
                coarse_step_m: float | tuple[float, float, float] = (0.02, 0.03, 0.0),
                fine_step_m: float = 0.002, candidates: int = 3,
                lobe_exclude_m: float = 0.05, sweep_step_m: float = 0.05,
                refine_ratio: float = 3.0, precision: str = "float32",
                lean: bool = False, coarse_precision: str = "float64",
                stencil: str = "cube", cross_below_m: float = 0.01) -> Peak:
    """The coarse-to-fine search of a COSINE pair problem in one compiled call.

    Parameters
    ----------
    ant_xyz_m : ndarray, shape (K, 3)
    k_rad_m : ndarray, shape (K,)
    pairs : PairSet
        COSINE pairs (raises ValueError otherwise) with a positive total weight.
    region_m : ndarray, shape (3, 2)
    coarse_step_m, fine_step_m, candidates, lobe_exclude_m, sweep_step_m, refine_ratio,
    precision
        As :func:`.peak.search`.
    lean : bool
        The default method's schedule (module docstring) instead of :func:`.peak.search`'s.
    stencil : {'cube', 'cross'}
        The lean schedule's compass steps: the 27-point grid around the best point, or,
        once every free axis's step is at most ``cross_below_m``, the cross of at most 11
        points (module docstring, item 4; the default method runs it from the coarse step
        down, ``cross_below_m=1``).
    cross_below_m : float
        With ``stencil='cross'``: the step (m) from which on the cross replaces the cube.
    coarse_precision : {'float64', 'float32'}
        Precision of the distances on the coarse grid and the height sweep (the stages
        that pick where to refine, and whose image gives the peak's ``sharpness``); the
        refinement always runs in float64.

    Returns
    -------
    Peak
    """
    if pairs.mode != COSINE:
        raise ValueError("pair_search takes COSINE pairs (AdaRF L2 uses peak.search)")
    if precision not in PRECISIONS:
        raise ValueError(f"precision must be one of {PRECISIONS}, got {precision!r}")
    if refine_ratio <= 1 or fine_step_m <= 0 or sweep_step_m <= 0 or candidates < 1:
        raise ValueError("pair_search needs refine_ratio > 1, fine_step_m > 0, "
                         "sweep_step_m > 0 and candidates >= 1")
    if stencil not in ("cube", "cross"):
        raise ValueError(f"stencil must be 'cube' or 'cross', got {stencil!r}")
    if coarse_precision not in ("float64", "float32"):
        raise ValueError(f"coarse_precision must be 'float64' or 'float32', "
                         f"got {coarse_precision!r}")
    wsum = float(pairs.weight.sum())
    if not wsum > 0:
        raise ValueError("pair_search needs pairs of positive total weight")
    q = poly_tables(np.float32 if precision == "float32" else np.float64)
    cd, sd = pairs.cos_sin
    step = np.broadcast_to(np.asarray(coarse_step_m, dtype=np.float64), (3,)).copy()
    xyz, value, sharp, evals = _search(
        np.ascontiguousarray(ant_xyz_m, dtype=np.float64),
        np.ascontiguousarray(k_rad_m / TWO_PI), pairs.a, pairs.b, cd, sd, pairs.weight, q,
        wsum, np.ascontiguousarray(region_m, dtype=np.float64), step, float(fine_step_m),
        int(candidates), float(lobe_exclude_m), float(sweep_step_m), float(refine_ratio),
        bool(lean), _PROTO[coarse_precision], _PROTO["float64"], stencil == "cross",
        float(cross_below_m))
    return Peak(np.asarray(xyz), float(value), float(sharp), int(evals))
