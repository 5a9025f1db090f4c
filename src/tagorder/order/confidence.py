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

Heavy tails (session 19). The errors are not Gaussian. A tag's along-shelf error over its σ
(each run's median error removed) has about unit rms, but it is peaked with long tails: on
the real development sets (24 runs each) the median |z| is 0.44-0.56 on D1, D2 test and D3
(Gaussian 0.67) and 0.70 on D2 train, |z| > 1 for 19-33 % (Gaussian 32 %), |z| > 2 for
0-16 % (4.6 %); the matched D2-geometry room has 0.51 / 27 % / 2.6 %. Under a Gaussian law,
then, most gaps of one or two σ are surer than stated: the real [0.5, 0.8) bin said 0.65
for tags right 86 % of the time, and the simulated one 0.62 for 0.68-0.69 (the robot
settings). With ``dof`` = ν the gap's error is Student's t with ν degrees of freedom and
the same sd (its kernel (1 + z²/ν)^(−(ν+1)/2) in the quadrature, its CDF for the flat
prior). ``default`` takes :data:`ERROR_DOF`; ``tagorder-grouped`` and the rest keep the
Gaussian law.

A t law's tails are polynomial, so against the gamma prior alone a measured gap far beyond
any spacing would be put down to two huge errors, and grow *less* sure the larger it is
(on a 1 m survey 3 cm apart, the gap's sd 5 cm: 0.88 at 10 cm, 0.80 at 20 cm, 0.64 at
50 cm). But such a gap is a real one (a shelf's
end, books taken out). So with ``dof`` the prior on |t| is a mixture: the spacing's gamma
law, and with weight :data:`OTHER_GAP` a uniform law on [0, L], L the survey's span: a
gap's probability tends to 1 as it grows (there: 0.88, 0.81, 0.96); between a spacing's
explanation and a real gap's it may still dip.
(Under the Gaussian law the gamma prior's tail is the heavier one, and it is not needed.)
"""

from __future__ import annotations

import math

import numpy as np

from tagorder.normal import normal_cdf, student_cdf

MIN_TAGS = 5
"""Fewest ranked tags whose spacing is estimated; fewer keep the flat prior."""

MAX_SHAPE = 100.0
"""Largest gamma shape (coefficient of variation 10 %): a survey whose gaps scatter no more
than its errors explain is treated as nearly regularly spaced, never as exactly so. On the
real development sets (6-8 tags 4-8 cm apart) shapes of 30, 100 and 10⁴ gave the same
reliability table to 0.003."""

ERROR_DOF = 4
"""``default``'s gap-error law: Student's t with 4 degrees of freedom (module docstring,
"Heavy tails"). Chosen from ν = 3, 4, 5 and Gaussian on development data (the real
train sets, and the simulated settings at seeds 100-105), by the worst pooled reliability
bin: ν = 3 simulated 0.090 too sure; ν = 4 simulated 0.051 too sure, real train 0.051 too
unsure; ν = 5 real train 0.10 and Gaussian 0.19 too unsure."""

MAX_DOF = 200
"""Most degrees of freedom accepted (the t CDF's sums take ν/2 terms; at 200 the law is
within 0.002 of the Gaussian, which ``None`` gives)."""

OTHER_GAP = 0.01
"""With ``dof``: the prior probability that a gap between neighbours is not a spacing
(module docstring, "Heavy tails")."""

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


def check_dof(dof: int | None) -> int | None:
    """``dof`` if it is None (Gaussian errors) or an integer in [3, :data:`MAX_DOF`] (a
    unit-variance t law needs ν > 2); a ValueError naming it otherwise."""
    if dof is None:
        return None
    if isinstance(dof, bool) or not isinstance(dof, int | np.integer) \
            or not 3 <= dof <= MAX_DOF:
        raise ValueError(f"error_dof must be None (Gaussian) or an integer in [3, {MAX_DOF}], "
                         f"got {dof!r}")
    return int(dof)


def order_probability(gap_m: np.ndarray, sd_m: np.ndarray,
                      prior: tuple[float, float] | None,
                      dof: int | None = None, span_m: float | None = None) -> np.ndarray:
    """P(the true order is the measured one) for each measured gap (module docstring).

    Parameters
    ----------
    gap_m : ndarray, shape (m,)
        Measured gaps, metres, ≥ 0.
    sd_m : ndarray, shape (m,)
        Standard deviation of each gap's error, metres, > 0 and finite.
    prior : (mu_m, var_m2) or None
        :func:`spacing_prior`'s; None is the flat prior, Φ(g/s).
    dof : int or None
        The gap error's law: None Gaussian of sd ``sd_m``; ν ≥ 3 Student's t with ν
        degrees of freedom scaled to the same sd (scale s·√((ν − 2)/ν); module
        docstring, "Heavy tails").
    span_m : float or None
        With a prior and ``dof``: the longest a gap that is not a spacing can be (the
        survey's span, metres), never less than the largest finite gap of ``gap_m`` or the
        mean spacing (which None takes).

    Returns
    -------
    ndarray, shape (m,)
        Probabilities in [0.5, 1].
    """
    g = np.abs(np.asarray(gap_m, dtype=np.float64))
    s = np.asarray(sd_m, dtype=np.float64)
    dof = check_dof(dof)
    if g.size == 0:
        return np.zeros(g.shape, dtype=np.float64)
    if dof is not None:
        s = s * math.sqrt((dof - 2) / dof)  # the t law's scale for an sd of sd_m
    if prior is None:
        if dof is not None:
            return student_cdf(g / s, dof).reshape(g.shape)
        return np.asarray(normal_cdf(g / s), dtype=np.float64).reshape(g.shape)
    mu, var = prior
    shape = MAX_SHAPE if var <= 0 else min(max(mu * mu / var, 1.0), MAX_SHAPE)
    half = _SPAN * mu / math.sqrt(shape)
    lo, hi = max(mu - half, 0.0), mu + half
    t = lo + (np.arange(_GRID) + 0.5) * (hi - lo) / _GRID  # (G,) midpoints, all > 0
    log_q = (shape - 1.0) * np.log(t) - shape * t / mu
    log_q -= log_q.max()
    if dof is None:
        a = -0.5 * ((g[:, None] - t[None, :]) / s[:, None]) ** 2 + log_q[None, :]
        b = -0.5 * ((g[:, None] + t[None, :]) / s[:, None]) ** 2 + log_q[None, :]
        # g ≥ 0 and t > 0: every term of a is at least its term of b, so the largest of
        # all is in a, its sum is ≥ 1 after the shift, and the result is in [0.5, 1]
        top = a.max(axis=1)[:, None]
        sum_a = np.exp(a - top).sum(axis=1)
        sum_b = np.exp(b - top).sum(axis=1)
        return sum_a / (sum_a + sum_b)
    # the t law's tails are polynomial: densities in linear space do not underflow
    w = np.exp(log_q)
    w /= w.sum()  # the gamma law on the grid, total 1
    c = math.exp(math.lgamma(0.5 * (dof + 1)) - math.lgamma(0.5 * dof)) / math.sqrt(dof * math.pi)
    z_a = (g[:, None] - t[None, :]) / s[:, None]
    z_b = (g[:, None] + t[None, :]) / s[:, None]
    dens_a = (c / s) * ((1.0 + z_a * z_a / dof) ** (-0.5 * (dof + 1)) @ w)
    dens_b = (c / s) * ((1.0 + z_b * z_b / dof) ** (-0.5 * (dof + 1)) @ w)
    # a gap that is not a spacing: uniform on [0, L] (module docstring, "Heavy tails"),
    # L never shorter than a gap measured
    finite = g[np.isfinite(g)]
    widest = max(float(finite.max()) if finite.size else 0.0, mu)
    length = max(float(span_m), widest) if span_m is not None and span_m > 0 else widest
    f_g = student_cdf(g / s, dof)
    flat_a = (f_g - student_cdf((g - length) / s, dof)) / length
    flat_b = (student_cdf((g + length) / s, dof) - f_g) / length
    num = (1.0 - OTHER_GAP) * dens_a + OTHER_GAP * flat_a
    den = num + (1.0 - OTHER_GAP) * dens_b + OTHER_GAP * flat_b
    with np.errstate(invalid="ignore"):
        p = np.clip(num / den, 0.5, 1.0)
    # an unbounded error says nothing, as Φ(g/∞) = 0.5 does
    return np.where(np.isinf(s), 0.5, p)
