"""The catalogue diff: which books a clerk must move.

The smallest set of items whose moving restores the catalogue order is the complement of
a longest increasing subsequence (LIS) of catalogue positions read along the measured
order. Ties between equally long subsequences are broken towards keeping the books the
method is most confident of.

An item is reported **misplaced only when the method is sure**. Where every estimate
carries an along-shelf standard deviation (``info["sigma_x_m"]``, calibrated; the default
method's is), two probabilities that a candidate is really out of its catalogue slot are
computed, and the smaller is its P(out):

- the three-book test (sessions 8-17): the candidate against the correctly placed books
  L and R its catalogue slot lies between,

      P₃(out) = 1 − Φ((x̂ − x̂_L) / s_L) · Φ((x̂_R − x̂) / s_R),   s_• = √(σ² + σ_•²)

  (Gaussian errors, independent between tags, a flat prior on where the candidate
  stands);
- where the shelf has at least five placed books, every one with a position and a σ, the
  shelf posterior of :func:`tagorder.order.slots.slot_probability` (session 18): the
  shelf's measured positions as a random walk with the shelf's own spacing, the
  candidate inserted at each place it could stand, and a stated prior rate of misplaced
  books (``rate``, default :data:`tagorder.order.slots.RATE`). It answers the clerk's
  question (is *this* book out of place, on a shelf where nearly every book is in place)
  and weighs what the three books cannot see: a book that really stands where it was
  measured leaves two spacings between its measured neighbours and one between its
  catalogue neighbours.

Why both: on 300 simulated shelves of the matched room (development seeds 100-199, then
0-99 and 200-299) the shelf posterior alone cut the false alarms on clean 1-3 cm shelves
from 17 to 6 (recall at 3-6 cm 89.7 → 87.7 %), but on the real D3 recordings, whose
placements are off by 7-20 cm at σ's of 5-8 cm run after run, it trusted those
neighbours' positions and raised the false alarms on clean shelves from 3 to 5 in 96 runs;
asking both to be sure gave 2 there, 4 on the simulated clean shelves and 86.5 % recall
(``bench/results/README.md``, session 18).

It is ``misplaced`` when P(out) ≥ ``sure`` (0.99), otherwise ``uncertain`` with the reason
(its P(out)). For methods without a σ, an item displaced by a single position whose
measured position is within ``swap_tolerance_m`` of its slot is indistinguishable from a
measurement swap of two close neighbours: it is ``uncertain``, not misplaced.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, field

import numpy as np

from tagorder.model import Catalog, Misplacement, TagEstimate
from tagorder.normal import normal_cdf
from tagorder.order.slots import RATE, SIGMA_FLOOR_M, check_rate, shelf_spacing, slot_probability


def _weighted_lis(seq: Sequence[int], weight: Sequence[float]) -> list[int]:
    """Indices of a maximum-weight strictly increasing subsequence of ``seq``.

    The dynamic programme best[i] = w_i + max{best[j] : j < i, seq[j] < seq[i]} with the
    prefix maximum kept in a Fenwick tree over the ranks of ``seq``: O(n log n) (a 2 500-book
    shelf level took ~6 s by the O(n²) double loop this replaces). Ties go to the earliest
    j, and the subsequence ends at the first index of the largest total, as the double
    loop's did (``tests/test_order.py`` compares the two).
    """
    n = len(seq)
    if n == 0:
        return []
    values = np.asarray(seq)
    rank = (np.unique(values, return_inverse=True)[1] + 1).tolist()  # 1-based
    m = max(rank)
    tree_best = [-math.inf] * (m + 1)  # prefix maxima of (best, -index)
    tree_idx = [n] * (m + 1)
    best = [0.0] * n
    prev = [-1] * n
    w = [float(v) for v in weight]
    for i in range(n):
        q_best, q_idx = -math.inf, n
        k = rank[i] - 1  # values strictly below seq[i]
        while k > 0:
            b, j = tree_best[k], tree_idx[k]
            if b > q_best or (b == q_best and j < q_idx):
                q_best, q_idx = b, j
            k -= k & -k
        best[i] = w[i]
        if q_idx < n and q_best + w[i] > w[i]:
            best[i] = q_best + w[i]
            prev[i] = q_idx
        k = rank[i]
        while k <= m:
            b, j = tree_best[k], tree_idx[k]
            if best[i] > b or (best[i] == b and i < j):
                tree_best[k], tree_idx[k] = best[i], i
            k += k & -k
    i = int(np.argmax(best))
    out = []
    while i >= 0:
        out.append(i)
        i = prev[i]
    return out[::-1]


def find_misplaced(measured: Sequence[str], expected: Sequence[str],
                   confidence: Sequence[float] | None = None) -> list[str]:
    """EPCs to move so that ``measured`` (left to right) follows ``expected``.

    EPCs of ``measured`` that are not in ``expected`` are ignored.
    """
    pos = {e: i for i, e in enumerate(expected)}
    seq = [e for e in measured if e in pos]
    conf = [1.0] * len(seq) if confidence is None else [
        c for e, c in zip(measured, confidence, strict=True) if e in pos]
    keep = set(_weighted_lis([pos[e] for e in seq], [1.0 + 1e-3 * c for c in conf]))
    return [e for i, e in enumerate(seq) if i not in keep]


@dataclass
class MisplacedReport:
    misplaced: list[Misplacement] = field(default_factory=list)
    uncertain: list[str] = field(default_factory=list)
    uncertain_reason: dict[str, str] = field(default_factory=dict)
    missing: list[str] = field(default_factory=list)
    """Catalogue items the survey did not place."""


def _sigma(t: TagEstimate) -> float | None:
    s = t.info.get("sigma_x_m") if t.info else None
    return float(s) if s is not None and np.isfinite(s) and s > 0 else None


def p_out_of_place(t: TagEstimate, left: TagEstimate | None, right: TagEstimate | None
                   ) -> float | None:
    """P(out of the slot between ``left`` and ``right``) from the three estimates' x and
    σ (module docstring); None when a σ is missing."""
    st = _sigma(t)
    if st is None or t.x_m is None:
        return None
    p_in = 1.0
    for nb, sign in ((left, 1.0), (right, -1.0)):
        if nb is None:
            continue
        sn = _sigma(nb)
        if sn is None or nb.x_m is None:
            return None
        p_in *= normal_cdf(sign * (t.x_m - nb.x_m) / float(np.hypot(st, sn)))
    return 1.0 - p_in


@dataclass
class _Row:
    """A shelf's placed books as arrays, for :func:`slot_probability`."""

    x_m: np.ndarray
    sigma_m: np.ndarray
    index: dict[str, int]
    prior: tuple[float, float]

    @classmethod
    def of(cls, placed: list[TagEstimate]) -> _Row | None:
        """None (the three-book test alone) where a book lacks a position or σ, the ranks
        do not follow x (a method ranking by something else: the walk's windows are in
        x), or the shelf has no spacing (fewer than five books, or no inner span).
        σ's below :data:`~tagorder.order.slots.SIGMA_FLOOR_M` are raised to it."""
        xs = [t.x_m for t in placed]
        sig = [_sigma(t) for t in placed]
        if any(x is None for x in xs) or any(q is None for q in sig):
            return None
        x = np.asarray(xs, dtype=np.float64)
        if len(x) > 1 and np.any(np.diff(x) < 0):
            return None
        s = np.maximum(np.asarray(sig, dtype=np.float64), SIGMA_FLOOR_M)
        prior = shelf_spacing(x, s)
        if prior is None:
            return None
        return cls(x, s, {t.epc: i for i, t in enumerate(placed)}, prior)

    def p_out(self, t: TagEstimate, left: TagEstimate | None, right: TagEstimate | None,
              rate: float) -> float | None:
        """P(out of its slot) by the shelf posterior; None if its algebra fails (a
        covariance not positive definite in floating point)."""
        i = self.index[t.epc]

        def among_others(j: int) -> int:  # index j of placed, with t taken out
            return j - 1 if j > i else j

        lo = among_others(self.index[left.epc]) + 1 if left is not None else 0
        hi = among_others(self.index[right.epc]) if right is not None else len(self.x_m) - 1
        try:
            p_in = slot_probability(np.delete(self.x_m, i), np.delete(self.sigma_m, i),
                                    float(self.x_m[i]), float(self.sigma_m[i]), (lo, hi),
                                    self.prior, rate=rate)
        except np.linalg.LinAlgError:
            return None
        return 1.0 - p_in


def misplaced_report(estimates: list[TagEstimate], catalog: Catalog, *,
                     swap_tolerance_m: float = 0.015, sure: float = 0.99,
                     rate: float = RATE) -> MisplacedReport:
    """Misplaced books with where they are and where they belong, per catalogue shelf.

    Parameters
    ----------
    estimates : list of TagEstimate
        Ranked (``assign_ranks``).
    catalog : Catalog
    swap_tolerance_m : float
        See the module docstring (methods without σ).
    sure : float
        Smallest P(out of place) reported as misplaced (methods with σ).
    rate : float
        Prior probability that a book is misplaced (:mod:`tagorder.order.slots`).
    """
    if not 0.5 < sure < 1.0:
        raise ValueError(f"sure must be in (0.5, 1), got {sure!r}")
    check_rate(rate)
    report = MisplacedReport()
    labels = catalog.label_of()
    by_epc = {e.epc: e for e in estimates}
    for shelf in catalog.shelves():
        expected = catalog.expected_order(shelf)
        exp_pos = {e: i for i, e in enumerate(expected)}
        placed = sorted((by_epc[e] for e in expected if e in by_epc), key=lambda t: t.rank)
        report.missing += [e for e in expected if e not in by_epc]
        measured = [t.epc for t in placed]
        moved = set(find_misplaced(measured, expected, [t.confidence for t in placed]))
        kept = [t for t in placed if t.epc not in moved]
        kept_pos = [exp_pos[t.epc] for t in kept]
        row = _Row.of(placed) if moved else None
        for idx, t in enumerate(placed):
            if t.epc not in moved:
                continue
            p = exp_pos[t.epc]
            slot = int(np.searchsorted(kept_pos, p))
            left = kept[slot - 1] if slot > 0 else None
            right = kept[slot] if slot < len(kept) else None
            # how many correctly placed books stand between it and its slot
            here = sum(1 for k in kept if k.rank < t.rank)
            displacement = abs(here - slot)
            xs = [k.x_m if k.x_m is not None else k.order_key for k in (left, right) if k]
            x_here = t.x_m if t.x_m is not None else t.order_key
            gap = min((abs(x_here - x) for x in xs), default=np.inf)
            p_out = p_out_of_place(t, left, right)
            p_row = row.p_out(t, left, right, rate) if row is not None else None
            if p_out is not None and p_row is not None:
                p_out = min(p_out, p_row)
            if p_out is not None and p_out < sure:
                report.uncertain.append(t.epc)
                report.uncertain_reason[t.epc] = (
                    f"out of order, but P(out of place) = {p_out:.3f} < {sure:g}")
                continue
            if p_out is None and displacement <= 1 and gap <= swap_tolerance_m:
                report.uncertain.append(t.epc)
                report.uncertain_reason[t.epc] = (
                    f"one place off and {100 * gap:.1f} cm from its slot (within the "
                    f"{100 * swap_tolerance_m:g} cm swap tolerance)")
                continue
            report.misplaced.append(Misplacement(
                epc=t.epc,
                label=labels.get(t.epc, ""),
                found_rank=int(t.rank or 0),
                found_x_m=t.x_m,
                found_between=(placed[idx - 1].epc if idx > 0 else None,
                               placed[idx + 1].epc if idx + 1 < len(placed) else None),
                expected_position=p,
                belongs_between=(left.epc if left else None, right.epc if right else None),
                probability=p_out,
            ))
    return report
