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
near-regular spacing (a = :data:`MAX_SHAPE`). numpy only (the CLI's locate path avoids
importing scipy).
"""

from __future__ import annotations

import math

import numpy as np

MIN_TAGS = 5
"""Fewest ranked tags whose spacing is estimated; fewer keep the flat prior."""

MAX_SHAPE = 1.0e4
"""Largest gamma shape (coefficient of variation 1 %): a survey whose gaps scatter no more
than its errors explain is treated as regularly spaced, not as exactly so."""

_GRID = 256
_SPAN = 8.0  # the grid covers the mean ± this many prior standard deviations


def spacing_prior(x_m: np.ndarray) -> tuple[float, float] | None:
    """The mean and variance of the true gap between neighbours, from sorted positions.

    The mean is the span over the number of gaps. The variance comes from how the spread
    of differences between tags k apart grows with k: with independent gaps of variance
    v, var(x_{i+k} − x_i) = k·v + c, c the placement errors' share (the same for every k
    where the errors of tags a few apart are alike); the least-squares slope over
    k = 1 … K (K = n/3, between 2 and 6) estimates v, never below 0.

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
    mu = float(x[-1] - x[0]) / (n - 1)
    if not mu > 0:
        return None
    ks = np.arange(1, max(2, min(6, n // 3)) + 1)
    spread = np.array([np.var(x[k:] - x[:-k]) for k in ks])
    slope = float(np.polyfit(ks.astype(np.float64), spread, 1)[0])
    return mu, max(slope, 0.0)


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
        from tagorder.normal import normal_cdf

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
