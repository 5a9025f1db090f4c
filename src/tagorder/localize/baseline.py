"""The default method's baseline choice: short pairs where the error is smooth, long pairs
where it is white.

A pair image of phase differences between virtual antennas a *gap* apart trades two
errors (``bench/results/README.md``, "The adaptive baseline (session 9)"):

- a phase error that is a smooth function of the reader position (the real recordings:
  0.7–0.9 rad rms, changing 0.13 rad per 2 cm) largely cancels in short-gap differences
  and biases long ones, which span it;
- white noise (a fast-moving reader's few reads per bin) does not shrink with the gap,
  while a pair's sensitivity to x grows with it, so long gaps average it down and short
  ones amplify it.

Which one a survey has is read from its tags' own residuals. At a tag's short-gap peak the
per-virtual-antenna residuals e (each row's circular mean removed) give an error model
(:func:`va_covariance`): a scale s_i, the rms residual of the virtual antenna's band of
|u|, and a correlation ρ of the scaled residuals e/s by path lag, separately for two
virtual antennas of one row and of two rows (channels) of one antenna (1 − D/2 of their
empirical variogram D; each pair's difference wrapped as a phase before scaling).
Linearised at the peak, the estimate of x is Σ_i c_i e_i, with c the net influence of
each virtual antenna's phase on x (in x and depth, as
:func:`~tagorder.localize.default.sandwich_sigma_x`); each row's coefficients sum to zero
(every pair adds +a_p at one end and −a_p at the other), so the row offsets drop out. Its
variance is cᵀΣc with Σ_ij = s_i s_j ρ(τ_ij) within one antenna, 0 across antennas
(:func:`predicted_var_x`): white residuals give Σ s² c², a smooth error the correlated
part, with no model of either fitted. That is computed for the short and the long pair
set of every tag (of a sample, on a large survey: below).

The survey then takes the long pairs only if *significantly* more than half its tags
predict a smaller error with them (:func:`prefer_long`: a one-sided sign test at level
:data:`SIGN_TEST_ALPHA`; ties count against them), so one tag's noisy variogram cannot
switch a whole shelf, and the short pairs that won on the real sets stay the rule unless
the survey's own data say otherwise. The test needs tens of tags, not thousands: on a
survey of more than :data:`SAMPLE_TAGS` tags only a sample of about that many compute the
predictions (:func:`in_sample`, by a hash of the EPC, so a streamed survey samples the
same tags), and the long pairs need a majority of 55 % of them.
"""

from __future__ import annotations

import math
import zlib

import numba as nb
import numpy as np
from scipy.special import bdtrc

from tagorder.localize.hologram import Problem
from tagorder.localize.preprocess import VirtualArray

__all__ = ["LAG_BIN_M", "SAMPLE_TAGS", "SIGN_TEST_ALPHA", "U_EDGES", "in_sample",
           "predicted_var_x", "prefer_long", "sign_test_p", "va_covariance"]

LAG_BIN_M = 0.01
"""Width of the variogram's lag bins, metres."""

SIGN_TEST_ALPHA = 0.05
"""Level of the sign test (conventional; not fitted to any data)."""

SAMPLE_TAGS = 256
"""About how many tags of a large survey compute the baseline predictions (all of a
survey of up to this many). At 256 tags the sign test takes the long pairs from 142 (55 %)."""

U_EDGES = (0.0, 0.15, 0.3, 0.45, 0.6, 0.75, 1.0)
"""Bands of |u| (u: the sine of the angle off broadside) in which the residual's scale is
measured (those of ``tagorder bench realism``'s profile, and the rest)."""

MIN_BAND = 8
"""Fewest virtual antennas in a band for its own scale (else the tag's overall rms)."""


@nb.njit(cache=True, nogil=True)
def _unit_and_depth(ant, xyz):  # pragma: no cover - compiled
    """Unit vectors from each antenna to ``xyz``, shape (K, 3) (norms floored at 1 µm),
    and the unit depth direction (0, ey, ez): from the antennas' mean height and depth to
    the tag, across the track ((1, 0) when the tag is on the track's axis)."""
    n_ant = ant.shape[0]
    u = np.empty((n_ant, 3))
    my = 0.0
    mz = 0.0
    for i in range(n_ant):
        vx = xyz[0] - ant[i, 0]
        vy = xyz[1] - ant[i, 1]
        vz = xyz[2] - ant[i, 2]
        d = max(math.sqrt(vx * vx + vy * vy + vz * vz), 1e-6)
        u[i, 0] = vx / d
        u[i, 1] = vy / d
        u[i, 2] = vz / d
        my += ant[i, 1]
        mz += ant[i, 2]
    ey = xyz[1] - my / max(n_ant, 1)
    ez = xyz[2] - mz / max(n_ant, 1)
    en = math.sqrt(ey * ey + ez * ez)
    if en > 1e-9:
        ey /= en
        ez /= en
    else:
        ey, ez = 1.0, 0.0
    return u, ey, ez


@nb.njit(cache=True, nogil=True)
def _pair_gradients(ant, k, a, b, w, xyz):  # pragma: no cover - compiled
    """Each pair's g = ∂(k_b d_b − k_a d_a)/∂(x, depth) at ``xyz`` (two arrays, shape
    (P,)) and the weighted information H = Σ w g gᵀ (hxx, hxe, hee), summed in pair order;
    depth as :func:`_unit_and_depth`."""
    u, ey, ez = _unit_and_depth(ant, xyz)
    n = len(a)
    gx = np.empty(n)
    ge = np.empty(n)
    hxx = 0.0
    hxe = 0.0
    hee = 0.0
    for p in range(n):
        i = a[p]
        j = b[p]
        gx[p] = k[j] * u[j, 0] - k[i] * u[i, 0]
        ge[p] = (k[j] * u[j, 1] - k[i] * u[i, 1]) * ey + (k[j] * u[j, 2] - k[i] * u[i, 2]) * ez
        hxx += w[p] * gx[p] * gx[p]
        hxe += w[p] * gx[p] * ge[p]
        hee += w[p] * ge[p] * ge[p]
    return gx, ge, hxx, hxe, hee


@nb.njit(cache=True, nogil=True)
def _va_residuals(ant, k, theta, row_start, xyz):  # pragma: no cover - compiled
    """wrap(θ_i − k_i d_i) of each virtual antenna, less its row's circular mean."""
    e = np.empty(ant.shape[0])
    for r in range(len(row_start) - 1):
        s0 = row_start[r]
        s1 = row_start[r + 1]
        cs = 0.0
        sn = 0.0
        for i in range(s0, s1):
            dx = ant[i, 0] - xyz[0]
            dy = ant[i, 1] - xyz[1]
            dz = ant[i, 2] - xyz[2]
            v = theta[i] - k[i] * math.sqrt(dx * dx + dy * dy + dz * dz)
            e[i] = v
            cs += math.cos(v)
            sn += math.sin(v)
        m = math.atan2(sn, cs)
        for i in range(s0, s1):
            v = e[i] - m
            e[i] = math.atan2(math.sin(v), math.cos(v))
    return e


@nb.njit(cache=True, nogil=True)
def _variogram(e, scale, path, group, row, bin_m, n_bins):  # pragma: no cover - compiled
    """Sums and counts of (e_i/s_i − e'_j/s_j)² by lag bin, [0]: one row, [1]: two rows of
    one antenna (``group``); e'_j = e_j + 2πn, the turn that brings it within π of e_i (the
    residuals are phases; their scaled values are not, so the wrap comes first)."""
    s = np.zeros((2, n_bins))
    c = np.zeros((2, n_bins))
    n = len(e)
    for i in range(n):
        for j in range(i + 1, n):
            if group[i] != group[j]:
                continue
            q = min(int(abs(path[i] - path[j]) / bin_m), n_bins - 1)
            t = 0 if row[i] == row[j] else 1
            ej = e[j]
            if e[i] - ej > math.pi:
                ej += 2.0 * math.pi
            elif e[i] - ej < -math.pi:
                ej -= 2.0 * math.pi
            d = e[i] / scale[i] - ej / scale[j]
            s[t, q] += d * d
            c[t, q] += 1.0
    return s, c


def _rows_and_antennas(va: VirtualArray) -> tuple[np.ndarray, np.ndarray]:
    """Each virtual antenna's row and antenna (the variogram's and the quadratic form's
    grouping), int64, shape (K,) each."""
    rows = np.repeat(np.arange(len(va.row_start) - 1, dtype=np.int64), np.diff(va.row_start))
    return rows, np.ascontiguousarray(np.asarray(va.row_antenna)[rows], dtype=np.int64)


def va_covariance(prob: Problem, va: VirtualArray, xyz_m: np.ndarray, *,
                  bin_m: float = LAG_BIN_M) -> tuple[np.ndarray, np.ndarray]:
    """The tag's residual error model at ``xyz_m``: a scale per virtual antenna and a
    correlation by path lag (module docstring).

    Returns
    -------
    scale_rad : ndarray, shape (K,)
        The rms residual of the virtual antenna's band of |u| (:data:`U_EDGES`; u the sine
        of the angle off broadside from the antenna to ``xyz_m``).
    corr : ndarray, shape (2, n_bins)
        Correlation of the scaled residuals e/scale of two virtual antennas of one antenna
        (the second taken within π of the first before scaling) by lag bin (``bin_m``;
        the last bin also every longer lag): [0] of one row, [1] of two rows, 1 − D/2 of
        their variogram D, clipped to [−1, 1]. Empty bins take the
        value interpolated between their filled neighbours; with no pair of two rows, [1]
        is [0].
    """
    xyz = np.ascontiguousarray(xyz_m, dtype=np.float64)
    e = _va_residuals(prob.ant_xyz_m, prob.k_rad_m, prob.theta_rad,
                      np.ascontiguousarray(prob.row_start, dtype=np.int64), xyz)
    v = xyz[None, :] - prob.ant_xyz_m
    abs_u = np.abs(v[:, 0]) / np.maximum(np.linalg.norm(v, axis=1), 1e-9)
    band = np.clip(np.digitize(abs_u, U_EDGES) - 1, 0, len(U_EDGES) - 2)
    total = float(np.sqrt(np.mean(e ** 2))) if len(e) else 0.0
    scale = np.full(len(e), max(total, 1e-6))
    for bb in range(len(U_EDGES) - 1):
        m = band == bb
        if m.sum() >= MIN_BAND:
            scale[m] = max(float(np.sqrt(np.mean(e[m] ** 2))), 1e-6)
    path = np.ascontiguousarray(va.path_m, dtype=np.float64)
    span = float(path.max() - path.min()) if len(path) else 0.0
    n_bins = int(span / bin_m) + 2
    rows, group = _rows_and_antennas(va)
    sm, c = _variogram(e, scale, path, group, rows, float(bin_m), n_bins)
    corr = np.zeros((2, n_bins))
    for t in range(2):
        ok = c[t] > 0
        if ok.any():
            d = np.interp(np.arange(n_bins), np.flatnonzero(ok), sm[t][ok] / c[t][ok])
            corr[t] = np.clip(1.0 - 0.5 * d, -1.0, 1.0)
        elif t == 1:
            corr[1] = corr[0]
    return scale, corr


@nb.njit(cache=True, nogil=True)
def _influence(ant, k, a, b, w, xyz):  # pragma: no cover - compiled
    """Net linearised influence c of each virtual antenna's phase on x (x and depth fitted;
    c[i] sums +H⁻¹g_p·w_p over pairs ending at i and − over pairs starting there), and
    False where x and depth are not separable."""
    gx, ge, hxx, hxe, hee = _pair_gradients(ant, k, a, b, w, xyz)
    n = len(a)
    c = np.zeros(ant.shape[0])
    det = hxx * hee - hxe * hxe
    if not det > 1e-12 * max(hxx * hee, 1e-300):
        return c, False
    h0 = hee / det
    h1 = -hxe / det
    for p in range(n):
        v = w[p] * (h0 * gx[p] + h1 * ge[p])
        c[b[p]] += v
        c[a[p]] -= v
    return c, True


@nb.njit(cache=True, nogil=True)
def _quadratic_forms(cs, scale, corr, path, group, row, bin_m):  # pragma: no cover
    """cᵀΣc for each row of ``cs`` (shape (n_forms, K)) in one pass over the pairs of
    virtual antennas (module docstring)."""
    n_forms, n_ant = cs.shape
    n_bins = corr.shape[1]
    var = np.zeros(n_forms)
    cw = np.empty((n_forms, n_ant))
    for f in range(n_forms):
        for i in range(n_ant):
            cw[f, i] = cs[f, i] * scale[i]
    for i in range(n_ant):
        for f in range(n_forms):
            var[f] += cw[f, i] * cw[f, i]
        for j in range(i + 1, n_ant):
            if group[i] != group[j]:
                continue
            q = min(int(abs(path[i] - path[j]) / bin_m), n_bins - 1)
            r = corr[0, q] if row[i] == row[j] else corr[1, q]
            for f in range(n_forms):
                var[f] += 2.0 * cw[f, i] * cw[f, j] * r
    return var


def predicted_var_x(probs: list[Problem], va: VirtualArray, xyz_m: np.ndarray,
                    model: tuple[np.ndarray, np.ndarray], *,
                    bin_m: float = LAG_BIN_M) -> np.ndarray:
    """Predicted variance of x of each pair problem's estimate at ``xyz_m``, m², shape
    (len(probs),), under the residual error model ``model`` (:func:`va_covariance`;
    module docstring). All problems share ``va``'s virtual antennas; one pass serves all.

    inf where a problem's pairs carry no information on x. A value can be ≤ 0 where the
    empirical correlation is not a valid one (few, noisy lags): :func:`prefer_long` leaves
    such a tag out.
    """
    scale, corr = model
    xyz = np.ascontiguousarray(xyz_m, dtype=np.float64)
    cs = np.zeros((len(probs), len(va)))
    ok = np.zeros(len(probs), dtype=bool)
    for f, prob in enumerate(probs):
        ps = prob.pairs
        assert ps is not None
        cs[f], ok[f] = _influence(prob.ant_xyz_m, prob.k_rad_m, ps.a, ps.b, ps.weight, xyz)
    rows, group = _rows_and_antennas(va)
    var = _quadratic_forms(cs, np.ascontiguousarray(scale, dtype=np.float64),
                           np.ascontiguousarray(corr, dtype=np.float64),
                           np.ascontiguousarray(va.path_m, dtype=np.float64), group,
                           rows, float(bin_m))
    return np.where(ok, var, np.inf)


def in_sample(epc: str, n_tags: int | None, *, sample: int = SAMPLE_TAGS) -> bool:
    """Whether tag ``epc`` of a survey of ``n_tags`` tags computes its baseline
    predictions: every tag where ``n_tags`` is at most ``sample`` or unknown (None), else
    those whose EPC's CRC-32 falls in the first sample/n_tags of its range (about
    ``sample`` tags, the same ones however the survey is split or streamed)."""
    if n_tags is None or n_tags <= sample:
        return True
    return zlib.crc32(epc.upper().encode()) < sample / n_tags * 2.0 ** 32


def sign_test_p(k: int, m: int) -> float:
    """One-sided sign test: P(K ≥ k) for K ~ Binomial(m, 1/2) (1 when m = 0 or k ≤ 0;
    scipy's binomial tail, so a survey of any size)."""
    if m <= 0 or k <= 0:
        return 1.0
    if k > m:
        return 0.0
    return float(bdtrc(k - 1, m, 0.5))


def prefer_long(var_short: np.ndarray, var_long: np.ndarray, *,
                alpha: float = SIGN_TEST_ALPHA) -> tuple[bool, int, int, float]:
    """Whether a survey should take its long pairs.

    Parameters
    ----------
    var_short, var_long : ndarray, shape (n_tags,)
        Each tag's predicted variance of x with the short and the long pairs, m²
        (:func:`predicted_var_x`; NaN where a tag has no long pairs).

    Returns
    -------
    (long, k, m, p)
        ``long`` when k of the m tags with both values finite and positive predict a
        smaller error with the long pairs, and the sign test's p (:func:`sign_test_p`)
        is below ``alpha``.
    """
    vs = np.asarray(var_short, dtype=np.float64)
    vl = np.asarray(var_long, dtype=np.float64)
    ok = np.isfinite(vs) & np.isfinite(vl) & (vs > 0) & (vl > 0)
    m = int(ok.sum())
    k = int((vl[ok] < vs[ok]).sum())
    p = sign_test_p(k, m)
    return bool(p < alpha), k, m, p
