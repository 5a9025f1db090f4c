"""P(a book is in its catalogue slot) from the whole row of measured positions (session 18).

The misplaced test of sessions 8-17 looked at three books: the candidate and the two
correctly placed books its slot lies between (``misplaced.p_out_of_place``). A shelf says
more. Books stand about one spacing apart, so a book that really stands where it was
measured leaves a gap of about two spacings between its measured neighbours and only one
between its catalogue neighbours; a book that is really in its slot, and only measured
elsewhere, leaves the opposite. This module weighs that evidence with the shelf's own
spacing:

- the true positions of the shelf's books, in a hypothesised order, are a random walk: one
  start (flat prior) and independent Gaussian gaps of mean ``mu`` (the shelf's inner
  spread over its gaps, :func:`tagorder.order.confidence.spacing_prior`) and variance
  ``v`` (below);
- each measured position is the true one plus an independent Gaussian error of the book's
  along-shelf σ;
- the hypotheses are the places the candidate can stand among the others (each book but
  the candidate in its measured order): an *insertion index* h = 0 … n. Its slot is the
  range of indices between its catalogue neighbours that are correctly placed;
- the prior: in its slot with probability 1 − ``rate`` (spread evenly over the slot's
  indices), misplaced with probability ``rate``, half of it spread evenly over every other
  index of the shelf and half over the other indices within ``reach`` places of the slot
  (a reshelving error lands near the book's place more often than anywhere; where every
  index is within ``reach`` of the slot, as on any shelf of at most ``reach`` books, the
  two halves are the same).

The posterior is exact for this model but for one approximation and one truncation: the
likelihood ratio between two insertion indices is computed on a window of ``window`` books
either side of each index (the random walk's information about a gap decays with
distance), and only indices in the slot or within ``window`` places of where the
candidate was measured are weighed (elsewhere its own measurement is many σ away; leaving
them out favours "in its slot", the safe side).

The gaps' variance is the shelf's own maximum-likelihood one given the books' σ's
(:func:`gap_variance`), between ``mu² / MAX_SHAPE`` and ``mu² / MIN_SHAPE``; a Gaussian gap
may be negative, so the evidence carries the truncated walk's correction
(:func:`chain_loglik`, ``ordered``).

Why a prior rate at all: a flat prior over where the candidate stands answers "does it
stand anywhere but its slot", the wrong question on a shelf where nearly every book is in
place. A first version of this model with that prior (one window over the slot and the
measured place, the lag-variance spacing) flagged 11 books at P ≥ 0.99 on 100 development
shelves with nothing misplaced (matched room, 1-3 cm; the three-book test 8); with the rate
stated the posterior answers the question the clerk asks, and is calibrated where the rate
is true (development shelves with 1-3 of 20 books misplaced: candidates stated 0.87 in
[0.8, 0.95) were misplaced 78 % of the time (9 of them), stated ≥ 0.99 100 % (181)).
``rate`` is an assumption about the library, not fitted to anything.

:func:`tagorder.order.misplaced.misplaced_report` takes the smaller of this posterior and
the three-book test's (its module docstring says why).
"""

from __future__ import annotations

import math

import numpy as np

from tagorder.normal import normal_cdf
from tagorder.order.confidence import MAX_SHAPE, spacing_prior

RATE = 0.1
"""Default prior probability that a book is misplaced: issue 9's scenario (1-3 misplaced
books on a shelf of 20). A library that misshelves fewer should say so (a lower rate gives
a shorter, surer list)."""

REACH = 20
"""Half of a misplaced book's prior mass lies within this many places of its slot."""

WINDOW = 4
"""Books either side of an insertion index whose gaps weigh it."""

SIGMA_FLOOR_M = 1e-4
"""Smallest σ the walk is given (0.1 mm; no method places a tag better): a σ many orders of
magnitude below its neighbours' leaves its covariance not positive definite in floating
point."""

MIN_SHAPE = 4.0
"""Least mu² / v of the walk's Gaussian gap (coefficient of variation 0.5): beyond it more
than 2 % of the gap's mass lies below zero, and the walk no longer keeps the books in
order. The most regular is ``confidence.MAX_SHAPE`` (10 %)."""


def chain_loglik(x_m: np.ndarray, sigma_m: np.ndarray, mu_m: float, var_m2: float, *,
                 ordered: bool = True) -> float:
    """Log-likelihood of measured positions given their true order (module docstring).

    The walk's start has a flat prior and is integrated out, as are its gaps (Gaussian,
    mean ``mu_m``, variance ``var_m2``): the value is the evidence of the linear-Gaussian
    model x = t₀·1 + L·g + e (L the lower-triangular ones), with a constant that grows
    linearly in m, so that differences between windows of one more book are comparable.

    A Gaussian gap can be negative, which no pair of books in a row is: with ``ordered``
    the evidence is multiplied by P(every gap > 0 | x) / P(every gap > 0), the truncated
    walk's correction, the posterior probability taken as the product of each gap's
    marginal Φ(ĝ / s). Without it a book measured 2 cm behind its successor with σ = 3 mm
    costs only a gap 2.8 prior sd's short where the gaps scatter by half their mean.

    Parameters
    ----------
    x_m : ndarray, shape (m,)
        Measured positions, metres, in the hypothesised true order (not necessarily
        ascending).
    sigma_m : ndarray, shape (m,)
        Their error standard deviations, metres, > 0.
    mu_m, var_m2 : float
        Mean (m) and variance (m², > 0) of a true gap.
    ordered : bool
        Apply the positivity correction.

    Returns
    -------
    float
        log p(x | order) up to −(m − 1)·log(2π)/2; 0 for m ≤ 1.
    """
    x = np.asarray(x_m, dtype=np.float64)
    m = len(x)
    if m <= 1:
        return 0.0
    w = 1.0 / np.asarray(sigma_m, dtype=np.float64) ** 2
    design = np.tril(np.ones((m, m)))  # t_i = t0 + g_1 + ... + g_i
    prior_prec = np.full(m, 1.0 / var_m2)
    prior_prec[0] = 0.0  # the start: flat
    prec = design.T @ (w[:, None] * design) + np.diag(prior_prec)
    rhs = design.T @ (w * x) + prior_prec * mu_m
    chol = np.linalg.cholesky(prec)
    theta = np.linalg.solve(chol.T, np.linalg.solve(chol, rhs))
    resid = x - design @ theta
    gaps = theta[1:]
    quad = float(np.sum(w * resid * resid) + np.sum((gaps - mu_m) ** 2) / var_m2)
    ll = (-0.5 * quad - float(np.sum(np.log(np.diag(chol)))) + 0.5 * float(np.sum(np.log(w)))
          - 0.5 * (m - 1) * math.log(var_m2))
    if ordered:
        inv_chol = np.linalg.solve(chol, np.eye(m))
        sd = np.sqrt(np.sum(inv_chol[:, 1:] ** 2, axis=0))  # diag of prec⁻¹, the gaps
        z = np.maximum(gaps / sd, -37.0)
        ll += float(np.sum(np.log(np.asarray(normal_cdf(z), dtype=np.float64))))
        ll -= (m - 1) * math.log(float(normal_cdf(mu_m / math.sqrt(var_m2))))
    return ll


def walk_loglik(x_m: np.ndarray, sigma_m: np.ndarray, mu_m: float,
                var_m2: np.ndarray) -> np.ndarray:
    """:func:`chain_loglik` for many gap variances at once, by a Kalman filter (O(m)).

    Parameters
    ----------
    x_m, sigma_m : ndarray, shape (m,)
        Measured positions in their true order and their σ's, metres. A position whose σ
        is not finite is not observed (the walk steps over it).
    mu_m : float
        Mean gap, metres.
    var_m2 : ndarray, shape (g,)
        Gap variances to evaluate, m².

    Returns
    -------
    ndarray, shape (g,)
        log p(x | order) for each variance: :func:`chain_loglik` with ``ordered=False``,
        the same constant included (zeros where no σ is finite).
    """
    x = np.asarray(x_m, dtype=np.float64)
    s2 = np.asarray(sigma_m, dtype=np.float64) ** 2
    v = np.asarray(var_m2, dtype=np.float64)
    ll = np.zeros(v.shape)
    seen = np.flatnonzero(np.isfinite(s2))
    if len(seen) == 0:
        return ll
    first = int(seen[0])
    mean = np.full(v.shape, x[first])
    p = np.full(v.shape, s2[first])
    for k in range(first + 1, len(x)):
        mean = mean + mu_m
        p = p + v
        if not np.isfinite(s2[k]):
            continue  # a position of unknown σ says nothing: the walk only steps on
        total = p + s2[k]
        resid = x[k] - mean
        ll -= 0.5 * (np.log(total) + resid * resid / total)
        gain = p / total
        mean = mean + gain * resid
        p = (1.0 - gain) * p
    return ll


def gap_variance(x_m: np.ndarray, sigma_m: np.ndarray, mu_m: float, *,
                 min_shape: float = MIN_SHAPE) -> float:
    """The gap variance that best explains a shelf's positions given their σ's.

    Maximum likelihood of the random walk (module docstring) in the positions' ascending
    order, over 15 shapes mu² / v on a log grid from ``min_shape`` (the walk's
    :data:`MIN_SHAPE`; the order confidence's gamma prior takes 1) to ``MAX_SHAPE``,
    without the positivity correction (sorted positions have none to make). It uses the
    books' own σ's, so the
    placement errors are not counted as scatter of the gaps (the lag-variance estimate of
    :func:`tagorder.order.confidence.spacing_prior` must fit them as an intercept, which
    at 20 books leaves it noisy: on 60 development shelves 1-3 cm apart four in five came
    out less regular than mu² / v = 4, where the truth is 12).
    """
    shapes = np.geomspace(min_shape, MAX_SHAPE, 15)
    var = mu_m * mu_m / shapes
    x = np.asarray(x_m, dtype=np.float64)
    order = np.argsort(x, kind="stable")
    ll = walk_loglik(x[order], np.asarray(sigma_m, dtype=np.float64)[order], mu_m, var)
    return float(var[int(np.argmax(ll))])


def check_rate(rate: float) -> float:
    """``rate`` if it is a probability strictly between 0 and 1, else ValueError."""
    if not 0.0 < rate < 1.0:
        raise ValueError(f"misplaced rate must be in (0, 1), got {rate!r}")
    return rate


def shelf_spacing(x_m: np.ndarray, sigma_m: np.ndarray, *,
                  min_shape: float = MIN_SHAPE) -> tuple[float, float] | None:
    """A row's mean gap and gap variance from its ascending positions and their σ's.

    The mean is :func:`tagorder.order.confidence.spacing_prior`'s (the inner ranks'
    spread), the variance :func:`gap_variance`'s with σ's floored at
    :data:`SIGMA_FLOOR_M`. None where ``spacing_prior`` has none (fewer than five tags,
    no inner span).
    """
    x = np.asarray(x_m, dtype=np.float64)
    prior = spacing_prior(x)
    if prior is None:
        return None
    sigma = np.maximum(np.asarray(sigma_m, dtype=np.float64), SIGMA_FLOOR_M)
    return prior[0], gap_variance(x, sigma, prior[0], min_shape=min_shape)


def slot_probability(x_m: np.ndarray, sigma_m: np.ndarray, x_book_m: float,
                     sigma_book_m: float, slot: tuple[int, int],
                     prior: tuple[float, float], *, rate: float = RATE,
                     reach: int = REACH, window: int = WINDOW) -> float:
    """P(the candidate stands in its slot | every measured position) (module docstring).

    Parameters
    ----------
    x_m, sigma_m : ndarray, shape (n,)
        The other books of the shelf in their measured order (x ascending): positions and
        σ's, metres.
    x_book_m, sigma_book_m : float
        The candidate's measured position and σ, metres.
    slot : (int, int)
        First and last insertion index (0 … n, inclusive) of its slot.
    prior : (mu_m, var_m2)
        The shelf's mean gap and gap variance (:func:`gap_variance`), metres and m².
    rate : float
        Prior probability that a book is misplaced, in (0, 1).
    reach : int
        See the module docstring.
    window : int
        Books either side of an index in its likelihood window, ≥ 1.

    Returns
    -------
    float
        In [0, 1].
    """
    check_rate(rate)
    x = np.asarray(x_m, dtype=np.float64)
    s = np.asarray(sigma_m, dtype=np.float64)
    n = len(x)
    lo_s, hi_s = slot
    if not 0 <= lo_s <= hi_s <= n:
        raise ValueError(f"slot {slot} outside the insertion indices 0..{n}")
    mu, var = prior
    var = min(max(var, mu * mu / MAX_SHAPE), mu * mu / MIN_SHAPE)
    if n > 1 and np.any(np.diff(x) < 0):
        raise ValueError("the other books' positions must be in ascending order")
    here = int(np.searchsorted(x, x_book_m))  # where it was measured
    hs = sorted(set(range(lo_s, hi_s + 1))
                | set(range(max(0, here - window), min(n, here + window) + 1)))
    n_slot = hi_s - lo_s + 1
    n_out = n + 1 - n_slot
    n_near = min(n, hi_s + reach) - max(0, lo_s - reach) + 1 - n_slot
    log_post = np.empty(len(hs))
    inside = np.zeros(len(hs), dtype=bool)
    for j, h in enumerate(hs):
        a, b = max(0, h - window), min(n, h + window)
        with_book = chain_loglik(np.concatenate([x[a:h], [x_book_m], x[h:b]]),
                                 np.concatenate([s[a:h], [sigma_book_m], s[h:b]]), mu, var)
        without = chain_loglik(x[a:b], s[a:b], mu, var)
        if lo_s <= h <= hi_s:
            inside[j] = True
            log_prior = math.log1p(-rate) - math.log(n_slot)
        else:
            if n_near == 0:  # reach 0: all of it anywhere
                mass = 1.0 / n_out
            else:
                near = lo_s - reach <= h <= hi_s + reach
                mass = 0.5 / n_out + (0.5 / n_near if near else 0.0)
            log_prior = math.log(rate) + math.log(mass)
        log_post[j] = with_book - without + log_prior
    if not inside.any():  # pragma: no cover - the slot's indices are always weighed
        return 0.0
    w = np.exp(log_post - log_post.max())
    return float(w[inside].sum() / w.sum())
