"""The probability that two measured neighbours are in their true order, with the survey's
own spacing as the prior on the true gap (session 17).

With a flat prior on the true signed gap t between two tags measured g ≥ 0 apart (errors
Gaussian, sd s of the difference), P(t > 0 | g) = Φ(g/s). But items on a shelf are not
anywhere: they stand about one spacing apart, rarely at zero. Where the spacing is
comparable to s that matters: on the real recordings (tags 8 cm apart, s ≈ 5 cm) the flat
prior said 0.67 for tags that were in order 89 % of the time
(``bench/results/real.md``, reliability). So the prior on |t| is a gamma law whose mean
and variance are the survey's (:func:`spacing_prior`), the same on either side of zero,
and

    P(t > 0 | g) = ∫₀^∞ N(g − t; s) q(t) dt / ∫₀^∞ [N(g − t; s) + N(g + t; s)] q(t) dt,

by quadrature on a fixed grid (:func:`order_probability`). Nothing here is fitted to data:
the prior is the survey's own mean and variance of gaps, its shape held between the
exponential (a = 1, the maximum-entropy law of a positive gap with a known mean) and
near-regular spacing (a = :data:`MAX_SHAPE`). Where the gaps really scatter as an
exponential law (items dropped at random, not stood side by side) the product of two gap
probabilities is too sure under either prior (synthetic shelves of 8 tags: 0.12 in
[0.8, 0.95)), this one no more than the flat one. numpy only (the CLI's locate path avoids
importing scipy).
"""

from __future__ import annotations

import math

import numpy as np

from tagorder.normal import normal_cdf

MIN_TAGS = 5
"""Fewest ranked tags whose spacing is estimated; fewer keep the flat prior."""

MAX_SHAPE = 100.0
"""Largest gamma shape (coefficient of variation 10 %): a survey whose gaps scatter no more
than its errors explain is treated as nearly regularly spaced, never as exactly so. On the
real development sets (6-8 tags 4-8 cm apart) shapes of 30, 100 and 10⁴ gave the same
reliability table to 0.003."""

_GRID = 256
_SPAN = 8.0  # the grid covers the mean ± this many prior standard deviations


def _lag_bias(n: int, k: int) -> float:
    """E[var_k] / v for a random walk of n points with independent gaps of variance v:
    ``np.var`` of the N = n − k overlapping lag-k differences, each of variance k·v, less
    the variance of their mean, (v/N²)·Σ_ij max(0, k − |i − j|)."""
    big_n = n - k
    d = np.arange(1, min(k - 1, big_n - 1) + 1)
    overlap = big_n * k + 2.0 * float(np.sum((big_n - d) * (k - d)))
    return k - overlap / big_n ** 2


def spacing_prior(x_m: np.ndarray) -> tuple[float, float] | None:
    """The mean and variance of the true gap between neighbours, from sorted positions.

    The mean is the spread of the inner tags over their number of gaps: the positions of
    ranks ⌊0.1 (n − 1)⌋ and ⌈0.9 (n − 1)⌉, so that from 11 tags on a stray tag beyond
    either end of the shelf (or one placed far off) does not widen it (below 11 tags these
    are the ends). The variance comes from how the
    spread of differences between tags k apart grows with k: with independent gaps of
    variance v, the sample variance of the lag-k differences has expectation v·b_k + c,
    b_k = k less the variance of their mean (:func:`_lag_bias`: overlapping differences of
    a short survey share most of their gaps, so a plain slope over k comes out at about
    half of v on average for 12 tags, a third in the median), c the placement errors'
    share; least squares over k = 1 … K (K = n/3, between 2 and 6) gives v, never below 0.
    c is taken as the same for every k; for white errors of σ it is 2σ²(1 − k/N²), which
    biases v low where σ² is large against it (a regular shelf then looks more regular
    still). Modelling that k-dependence from the tags' σ's (its scale fitted) changed no
    pooled reliability bin by more than 0.006 on the real sets or on the dev settings
    (session 17), so it is not done. With n ≤ 8 there are two lags, so the estimate is
    noisy (its sd about 1.6-5 times v for gamma-4 gaps) and 0 in 20-50 % of surveys.

    Parameters
    ----------
    x_m : ndarray, shape (n,)
        Positions along the shelf, metres, ascending.

    Returns
    -------
    (mu_m, var_m2) or None
        None for fewer than :data:`MIN_TAGS` tags, non-finite positions or no span.
    """
    x = np.asarray(x_m, dtype=np.float64)
    n = len(x)
    if n < MIN_TAGS or not np.all(np.isfinite(x)):
        return None
    lo, hi = math.floor(0.1 * (n - 1)), math.ceil(0.9 * (n - 1))
    mu = float(x[hi] - x[lo]) / (hi - lo)
    if not mu > 0:
        return None
    ks = np.arange(1, max(2, min(6, n // 3)) + 1)
    spread = np.array([np.var(x[k:] - x[:-k]) for k in ks])
    design = np.column_stack([[_lag_bias(n, int(k)) for k in ks], np.ones(len(ks))])
    v = float(np.linalg.lstsq(design, spread, rcond=None)[0][0])
    return mu, max(v, 0.0)


def order_probability(gap_m: np.ndarray, sd_m: np.ndarray,
                      prior: tuple[float, float] | None) -> np.ndarray:
    """P(the true order is the measured one) for each measured gap (module docstring).

    Parameters
    ----------
    gap_m : ndarray, shape (m,)
        Measured gaps, metres, ≥ 0.
    sd_m : ndarray, shape (m,)
        Standard deviation of each gap's error, metres, > 0 and finite.
    prior : (mu_m, var_m2) or None
        :func:`spacing_prior`'s; None is the flat prior, Φ(g/s).

    Returns
    -------
    ndarray, shape (m,)
        Probabilities in [0.5, 1].
    """
    g = np.abs(np.asarray(gap_m, dtype=np.float64))
    s = np.asarray(sd_m, dtype=np.float64)
    if prior is None:
        return np.asarray(normal_cdf(g / s), dtype=np.float64).reshape(g.shape)
    mu, var = prior
    shape = MAX_SHAPE if var <= 0 else min(max(mu * mu / var, 1.0), MAX_SHAPE)
    half = _SPAN * mu / math.sqrt(shape)
    lo, hi = max(mu - half, 0.0), mu + half
    t = lo + (np.arange(_GRID) + 0.5) * (hi - lo) / _GRID  # (G,) midpoints, all > 0
    log_q = (shape - 1.0) * np.log(t) - shape * t / mu
    log_q -= log_q.max()
    a = -0.5 * ((g[:, None] - t[None, :]) / s[:, None]) ** 2 + log_q[None, :]
    b = -0.5 * ((g[:, None] + t[None, :]) / s[:, None]) ** 2 + log_q[None, :]
    # g ≥ 0 and t > 0: every term of a is at least its term of b, so the largest of all
    # is in a, its sum is ≥ 1 after the shift, and the result is in [0.5, 1]
    top = a.max(axis=1)[:, None]
    sum_a = np.exp(a - top).sum(axis=1)
    sum_b = np.exp(b - top).sum(axis=1)
    return sum_a / (sum_a + sum_b)
