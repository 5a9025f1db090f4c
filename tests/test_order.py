"""Ranks and the catalogue diff."""

import numpy as np

from tagorder.model import Catalog, TagEstimate
from tagorder.order import assign_ranks, find_misplaced, misplaced_report


def est(epc, x, conf=1.0):
    return TagEstimate(epc, x, 1.0, 0.4, order_key=x, confidence=conf)


def test_ranks_unique_and_along_x():
    ranked = assign_ranks([est("B", 0.2), est("A", 0.1), est("C", 0.2)])
    assert [t.epc for t in ranked] == ["A", "B", "C"]
    assert [t.rank for t in ranked] == [0, 1, 2]


def test_smallest_set_of_moves():
    expected = list("ABCDEFGHIJ")
    measured = list("ABCEFGDIHJ")  # D moved 3 places right; H and I swapped

    assert sorted(find_misplaced(measured, expected)) in (["D", "I"], ["D", "H"])
    assert find_misplaced(expected, expected) == []
    assert find_misplaced(list("BCDEA"), list("ABCDE")) == ["A"]
    # unknown EPCs in the measurement are ignored
    assert find_misplaced(["Z", *expected], expected) == []


def catalog(order):
    n = len(order)
    return Catalog(np.array(order), np.array(["A"] * n), np.arange(n),
                   np.array([f"book {e}" for e in order]))


def test_report_where_found_and_where_it_belongs():
    expected = list("ABCDEFGH")
    xs = {e: 0.03 * i for i, e in enumerate("ABDEFCGH")}  # C moved 3 places right
    ranked = assign_ranks([est(e, x) for e, x in xs.items()])
    rep = misplaced_report(ranked, catalog(expected))
    assert [m.epc for m in rep.misplaced] == ["C"]
    m = rep.misplaced[0]
    assert m.found_between == ("F", "G")
    assert m.belongs_between == ("B", "D")
    assert m.expected_position == 2
    assert m.label == "book C"


def test_close_neighbour_swap_is_uncertain_not_misplaced():
    expected = list("ABCDE")
    xs = {"A": 0.0, "B": 0.030, "C": 0.025, "D": 0.06, "E": 0.09}  # B, C 5 mm apart, swapped
    rep = misplaced_report(assign_ranks([est(e, x) for e, x in xs.items()]),
                           catalog(expected))
    assert rep.misplaced == []
    assert len(rep.uncertain) == 1
    # the same swap with books 4 cm apart is a real misplacement
    xs = {"A": 0.0, "B": 0.08, "C": 0.04, "D": 0.12, "E": 0.16}
    rep = misplaced_report(assign_ranks([est(e, x) for e, x in xs.items()]),
                           catalog(expected))
    assert len(rep.misplaced) == 1


def test_missing_catalogue_items_are_listed():
    rep = misplaced_report(assign_ranks([est("A", 0.0), est("C", 0.1)]), catalog(list("ABC")))
    assert rep.missing == ["B"]
    assert rep.misplaced == []


def est_s(epc, x, sigma):
    return TagEstimate(epc, x, 1.0, 0.4, order_key=x, info={"sigma_x_m": sigma})


def test_misplaced_only_when_sure_with_sigmas():
    expected = list("ABCDE")
    # C measured 2 cm beyond D: with σ = 3 mm it is surely out of place ...
    xs = {"A": 0.0, "B": 0.05, "C": 0.17, "D": 0.15, "E": 0.20}
    rep = misplaced_report(assign_ranks([est_s(e, x, 0.003) for e, x in xs.items()]),
                           catalog(expected))
    assert [m.epc for m in rep.misplaced] == ["C"] or [m.epc for m in rep.misplaced] == ["D"]
    assert rep.misplaced[0].probability >= 0.99
    # ... with σ = 2 cm the same measurement is only uncertain, with the reason
    rep = misplaced_report(assign_ranks([est_s(e, x, 0.02) for e, x in xs.items()]),
                           catalog(expected))
    assert rep.misplaced == []
    assert len(rep.uncertain) == 1
    reason = rep.uncertain_reason[rep.uncertain[0]]
    assert "P(out of place)" in reason and "< 0.99" in reason


def test_p_out_of_place_is_the_gaussian_formula():
    from scipy.stats import norm

    from tagorder.order.misplaced import p_out_of_place

    t, l, r = est_s("T", 0.10, 0.01), est_s("L", 0.0, 0.01), est_s("R", 0.08, 0.01)
    s = np.hypot(0.01, 0.01)
    want = 1 - norm.cdf(0.10 / s) * norm.cdf(-0.02 / s)
    assert abs(p_out_of_place(t, l, r) - want) < 1e-12
    assert p_out_of_place(est("T", 0.1), l, r) is None  # no σ: the old rule applies
    import pytest

    with pytest.raises(ValueError, match="sure"):
        misplaced_report([], catalog(list("AB")), sure=1.5)


def _lis_quadratic(seq, weight):
    """The O(n²) dynamic programme that _weighted_lis replaced (reference)."""
    n = len(seq)
    best = [0.0] * n
    prev = [-1] * n
    for i in range(n):
        best[i] = weight[i]
        for j in range(i):
            if seq[j] < seq[i] and best[j] + weight[i] > best[i]:
                best[i] = best[j] + weight[i]
                prev[i] = j
    if n == 0:
        return []
    i = int(np.argmax(best))
    out = []
    while i >= 0:
        out.append(i)
        i = prev[i]
    return out[::-1]


def test_weighted_lis_equals_the_quadratic_programme_ties_included():
    from tagorder.order.misplaced import _weighted_lis

    rng = np.random.default_rng(5)
    for trial in range(300):
        n = int(rng.integers(0, 60))
        seq = (rng.permutation(n * 2)[:n] if trial % 5 else rng.integers(0, 8, n)).tolist()
        if trial % 3 == 0:  # nearly sorted, as a shelf is
            seq = sorted(seq)
            for _ in range(int(rng.integers(0, 5))):
                if n > 1:
                    a, b = rng.integers(0, n, 2)
                    seq[a], seq[b] = seq[b], seq[a]
        weight = (rng.integers(1, 3, n).astype(float) if trial % 2
                  else 1.0 + 1e-3 * rng.uniform(0, 1, n))
        got = _weighted_lis(seq, weight)
        assert got == _lis_quadratic(seq, weight)
        assert all(seq[a] < seq[b] for a, b in zip(got, got[1:], strict=False))
