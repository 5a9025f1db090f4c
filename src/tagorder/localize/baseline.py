"""The default method's baseline choice: short pairs where the error is smooth, long pairs
where it is white, chosen by a split-half estimate of the two placements' risk.

A pair image of phase differences between virtual antennas a *gap* apart trades two
errors (``bench/results/README.md``, "The adaptive baseline (session 9)"):

- a phase error that is a smooth function of the reader position (the real recordings:
  0.7–0.9 rad rms, changing 0.13 rad per 2 cm) largely cancels in short-gap differences
  and biases long ones, which span it;
- white noise (a fast-moving reader's few reads per bin) does not shrink with the gap,
  while a pair's sensitivity to x grows with it, so long gaps average it down and short
  ones amplify it.

Which one a survey has is measured, not modelled (session 11; sessions 9–10 predicted it
from a variogram of each tag's residuals, whose per-lag correlations were too noisy to
trust and which read the short placement's own error as the long pairs'). Every tag has
its short placement S and long placement L; a sample of tags is also placed twice more,
once from each half of its rows (:func:`split_rows`: alternate channels of every
antenna), each half as the whole tag is (short pairs searched over the region, long pairs
about that half's short peak), giving S_A, S_B, L_A, L_B. The two halves see the same
reader positions, so a smooth error (a function of the position: the tag's own pattern,
reflectors in the shelf, the robot's wobble) is the same in both, while white noise (and
a wrong choice of peak) is not. Write S = s + b_S + ε_S, L = s + b_L + ε_L (s the true x,
b the smooth error's bias, ε the white error; each half's ε twice the full set's
variance, the full placement about the mean of the halves). Per tag:

- n_S = (S_A − S_B)² / 4 has expectation var ε_S, and c = (S_A − S_B)(L_A − L_B) / 4
  expectation cov(ε_S, ε_L);
- d = L − S − δ is the two placements' disagreement, δ the survey's median of L − S (a
  shift of the whole survey moves no tag against its neighbours; δ = 0 with fewer than
  :data:`~tagorder.localize.default.MIN_SHIFT_TAGS` tags), with E[d²] = (b_L − b_S)² +
  var ε_L + var ε_S − 2 cov(ε_S, ε_L).

So E[d² − 2 n_S + 2 c] = (b_L − b_S)² + var ε_L − var ε_S. With the short pairs'
tag-specific bias negligible (b_S = 0: what they are for) that is the long placement's
excess risk over the short one's, E[(b_L² + var ε_L) − var ε_S]. :func:`split_risk`
averages it over the split tags, and the survey takes the long pairs where the average is
negative (and at least MIN_SHIFT_TAGS tags were split). Nothing in it is fitted. Where
b_S ≠ 0 the estimate exceeds the true excess risk by 2 b_S (b_S − b_L): it leans towards
the long pairs where both biases share a sign and the long one is larger, towards the short
pairs where the short one is larger or the signs differ (e.g. a tag whose short placement
took a wrong peak in both halves: ``bench/results/README.md``, "Session 11"). On the real
development sets the rule kept the short pairs in all 226 runs (dev script, session 11;
since session 14's white-σ floor below, 18 of 250 D1 training runs take the long ones).
An antenna with an odd number of channels gives halves of unequal size (2 : 1 with 3
channels), which makes n_S slightly too large (by 1/8 at 2 : 1).

n_S is one sample of var ε_S, and it misses the white error the halves share: with few
short pairs (a cart at 1 m and a third of the read rate: ~10 a tag, all within one
channel dwell) both halves' short peaks fall on the same wrong lobe 10-50 cm off, n_S is
near 0 and the test kept short pairs whose tags were 10-30 cm out where the long ones were
within 2 cm. So n_S is taken as max(n_S, σ_w²) (session 14), σ_w the short placement's
white σ (its pairs' information with the residuals taken as white,
``sigma_white_x_m``): a second estimate of the same variance, from the data's information
rather than from two draws, which a smooth error does not inflate (it is the correlation
factor that counts a smooth error). On STPP's home ground at a third of the read rate
(20 dev scenes, the long window widened as
:data:`~tagorder.localize.default.WINDOW_SIGMAS` says) the survey took the long pairs in 17
of 20 (n_S alone: 14; neither change: 10) and ordered 74.5 % exactly (66.5 %; 52.5 %); on
the real development sets the choice is unchanged in every D2 and D3 run and switches 18 of
250 D1 training runs to the long pairs, all ordered exactly either way
(``bench/results/README.md``, "Session 14").

The estimate needs tens of tags, not thousands: on a survey of more than
:data:`SAMPLE_TAGS` tags only a sample of about that many are split (:func:`in_sample`, by
a hash of the EPC, so a streamed survey splits the same tags). A tag one of whose antennas
has a single row (one channel) is not split; a survey with no split tag keeps the short
pairs.
"""

from __future__ import annotations

import zlib
from dataclasses import replace

import numpy as np

from tagorder.localize.preprocess import VirtualArray

__all__ = ["SAMPLE_TAGS", "in_sample", "split_risk", "split_rows", "sub_array"]

SAMPLE_TAGS = 256
"""About how many tags of a large survey are split for the baseline's risk estimate (all of
a survey of up to this many)."""


def split_rows(va: VirtualArray) -> tuple[np.ndarray, np.ndarray] | None:
    """The two halves of ``va``'s rows: each antenna's rows sorted by frequency, alternate
    ones to each half (row indices, int64). None where an antenna has a single row, or
    where a half would be empty."""
    ant = np.asarray(va.row_antenna)
    freq = np.asarray(va.row_freq_hz, dtype=np.float64)
    a_rows: list[np.ndarray] = []
    b_rows: list[np.ndarray] = []
    for a in np.unique(ant):
        rows = np.flatnonzero(ant == a)
        if len(rows) < 2:
            return None
        rows = rows[np.argsort(freq[rows], kind="stable")]
        a_rows.append(rows[0::2])
        b_rows.append(rows[1::2])
    if not a_rows:
        return None
    return (np.sort(np.concatenate(a_rows)).astype(np.int64),
            np.sort(np.concatenate(b_rows)).astype(np.int64))


def sub_array(va: VirtualArray, rows: np.ndarray) -> VirtualArray:
    """The virtual antennas of ``va``'s rows ``rows`` (row indices), renumbered
    0..len(rows)-1 in ascending order."""
    rows = np.unique(np.asarray(rows, dtype=np.int64))
    counts = np.diff(np.asarray(va.row_start, dtype=np.int64))
    keep = np.zeros(len(va), dtype=bool)
    for r in rows:
        keep[va.row_start[r]:va.row_start[r + 1]] = True
    new_id = np.full(len(counts), -1, dtype=np.int64)
    new_id[rows] = np.arange(len(rows))

    def pick(a: np.ndarray | None) -> np.ndarray | None:
        return None if a is None else np.ascontiguousarray(np.asarray(a)[keep])

    return replace(va, xyz_m=pick(va.xyz_m), freq_hz=pick(va.freq_hz), phasor=pick(va.phasor),
                   count=pick(va.count),
                   row=new_id[np.asarray(va.row, dtype=np.int64)[keep]].astype(
                       np.asarray(va.row).dtype),
                   row_start=np.r_[0, np.cumsum(counts[rows])].astype(
                       np.asarray(va.row_start).dtype),
                   row_antenna=np.asarray(va.row_antenna)[rows],
                   row_freq_hz=np.asarray(va.row_freq_hz)[rows],
                   location=pick(va.location), path_m=pick(va.path_m),
                   rssi_dbm=pick(va.rssi_dbm))


def split_risk(x_short_m: np.ndarray, x_long_m: np.ndarray, halves_m: np.ndarray, *,
               shift_m: float, sigma_short_m: np.ndarray | None = None) -> tuple[float, int]:
    """The long placement's estimated excess risk over the short one's (module docstring).

    Parameters
    ----------
    x_short_m, x_long_m : ndarray, shape (n,)
        The split tags' short and long placements along x, metres.
    halves_m : ndarray, shape (n, 4)
        Their placements from each half of their rows: S_A, S_B, L_A, L_B, metres.
    shift_m : float
        The survey's common shift of the long placements (δ), metres.
    sigma_short_m : ndarray, shape (n,), optional
        The short placements' white σ (their pairs' information alone), metres: n_S is
        taken as max(n_S, σ²) (module docstring). None: n_S alone, as before session 14.

    Returns
    -------
    (risk_m2, n)
        mean(d² − 2 n_S + 2 c) over the n tags whose values are all finite, m² (NaN where
        n = 0); the survey takes the long pairs where it is negative. A non-finite
        ``sigma_short_m`` leaves that tag's n_S as it is.
    """
    xs = np.asarray(x_short_m, dtype=np.float64)
    xl = np.asarray(x_long_m, dtype=np.float64)
    h = np.asarray(halves_m, dtype=np.float64).reshape(len(xs), 4)
    ok = np.isfinite(xs) & np.isfinite(xl) & np.isfinite(h).all(axis=1)
    n = int(ok.sum())
    if n == 0:
        return float("nan"), 0
    d = xl[ok] - xs[ok] - shift_m
    ds = h[ok, 0] - h[ok, 1]
    dl = h[ok, 2] - h[ok, 3]
    n_s = 0.25 * ds * ds
    if sigma_short_m is not None:
        sig = np.asarray(sigma_short_m, dtype=np.float64).reshape(len(xs))[ok]
        n_s = np.where(np.isfinite(sig), np.maximum(n_s, sig * sig), n_s)
    return float(np.mean(d * d - 2.0 * n_s + 0.5 * ds * dl)), n


def in_sample(epc: str, n_tags: int | None, *, sample: int = SAMPLE_TAGS) -> bool:
    """Whether tag ``epc`` of a survey of ``n_tags`` tags is split for the baseline's risk
    estimate: every tag where ``n_tags`` is at most ``sample`` or unknown (None), else
    those whose EPC's CRC-32 falls in the first sample/n_tags of its range (about
    ``sample`` tags, the same ones however the survey is split or streamed)."""
    if n_tags is None or n_tags <= sample:
        return True
    return zlib.crc32(epc.upper().encode()) < sample / n_tags * 2.0 ** 32
