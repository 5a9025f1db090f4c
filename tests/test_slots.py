"""The shelf posterior of the misplaced test (tagorder.order.slots, session 18)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from tagorder.model import Catalog, TagEstimate
from tagorder.order import assign_ranks, misplaced_report
from tagorder.order.slots import (
    MIN_SHAPE,
    chain_loglik,
    gap_variance,
    slot_probability,
    walk_loglik,
)


def _evidence_by_covariance(x, s, mu, v):
    """The walk's evidence written the other way: x ~ N(t0 + mu·k, v·min(i, j) + σ²),
    t0 integrated out with a flat prior (the reference for chain_loglik)."""
    m = len(x)
    k = np.arange(m, dtype=float)
    chol = np.linalg.cholesky(v * np.minimum.outer(k, k) + np.diag(s * s))
    a = np.linalg.solve(chol, x - mu * k)
    b = np.linalg.solve(chol, np.ones(m))
    return (-np.sum(np.log(np.diag(chol))) - 0.5 * math.log(b @ b)
            - 0.5 * (a @ a - (a @ b) ** 2 / (b @ b)))


@pytest.mark.parametrize("m", [2, 3, 6, 11])
def test_chain_loglik_is_the_gaussian_walk_evidence(m):
    rng = np.random.default_rng(m)
    x = np.cumsum(rng.uniform(0.01, 0.05, m))
    s = rng.uniform(0.003, 0.03, m)
    got = chain_loglik(x, s, 0.03, 1e-4, ordered=False)
    assert got == pytest.approx(_evidence_by_covariance(x, s, 0.03, 1e-4), abs=1e-9)


def test_kalman_walk_matches_the_direct_evidence_for_every_variance():
    rng = np.random.default_rng(7)
    x = np.cumsum(rng.uniform(0.02, 0.06, 15))
    s = rng.uniform(0.005, 0.03, 15)
    var = np.array([1e-5, 1e-4, 4e-4])
    got = walk_loglik(x, s, 0.04, var)
    want = np.array([chain_loglik(x, s, 0.04, v, ordered=False) for v in var])
    np.testing.assert_allclose(got, want, rtol=0, atol=1e-9)


def test_the_order_correction_penalises_a_book_measured_behind_its_successor():
    x = np.array([0.0, 0.05, 0.17, 0.15, 0.20])  # the third measured 2 cm past the fourth
    s = np.full(5, 0.003)
    plain = chain_loglik(x, s, 0.05, 0.05 ** 2 / MIN_SHAPE, ordered=False)
    ordered = chain_loglik(x, s, 0.05, 0.05 ** 2 / MIN_SHAPE)
    assert ordered < plain - 10  # P(gap > 0 | x) is ~Φ(-5): the order is all but impossible
    fine = np.array([0.0, 0.05, 0.10, 0.15, 0.20])
    assert chain_loglik(fine, s, 0.05, 1e-4) == pytest.approx(
        chain_loglik(fine, s, 0.05, 1e-4, ordered=False), abs=1e-3)


def test_gap_variance_tells_regular_from_irregular_shelves():
    rng = np.random.default_rng(3)
    mu = 0.04
    regular, irregular = [], []
    for _ in range(20):
        sig = np.full(60, 0.004)
        for shape, bucket in ((100.0, regular), (4.0, irregular)):
            gaps = rng.gamma(shape, mu / shape, 59)
            x = np.concatenate([[0.0], np.cumsum(gaps)]) + rng.normal(0, 0.004, 60)
            bucket.append(mu * mu / gap_variance(np.sort(x), sig, mu))
    assert np.median(regular) > 30 and np.median(irregular) < 10


def _row(n, spacing, rng=None, noise=0.0):
    x = np.arange(n) * spacing
    if rng is not None:
        x = x + rng.normal(0, noise, n)
    return x


def test_slot_probability_follows_the_evidence_and_the_rate():
    prior = (0.04, 1e-5)
    others = _row(19, 0.04)  # a book missing between index 9 and 10 (x 0.36 and 0.40)
    sig = np.full(19, 0.01)
    slot = (10, 10)
    # measured in the gap its absence leaves: in its slot
    assert slot_probability(others, sig, 0.38, 0.01, slot, prior) > 0.99
    # measured five places on, squeezed between two books a spacing apart: out
    p_far = slot_probability(others, sig, 0.58, 0.01, slot, prior)
    assert p_far < 0.01
    # the prior rate moves it the right way
    near = [slot_probability(others, sig, 0.44, 0.02, slot, prior, rate=r)
            for r in (0.01, 0.1, 0.5)]
    assert near[0] > near[1] > near[2]
    with pytest.raises(ValueError, match="rate"):
        slot_probability(others, sig, 0.38, 0.01, slot, prior, rate=1.0)
    with pytest.raises(ValueError, match="slot"):
        slot_probability(others, sig, 0.38, 0.01, (12, 30), prior)


def _estimates(xs, sigma):
    return assign_ranks([TagEstimate(e, x, 1.0, 0.4, order_key=x, info={"sigma_x_m": sigma})
                         for e, x in xs.items()])


def _catalog(order):
    n = len(order)
    return Catalog(np.array(order), np.array(["S"] * n), np.arange(n), np.array([""] * n))


def test_a_book_moved_five_places_is_misplaced_one_within_the_noise_is_not():
    names = [f"B{i:02d}" for i in range(20)]
    rng = np.random.default_rng(11)
    # B04 stands between B09 and B10 (moved five places): B03 and B05 are neighbours on
    # the shelf, and B04 takes a spacing of its own beyond B09
    physical = names[:4] + names[5:10] + ["B04"] + names[10:]
    x = _row(20, 0.045, rng, 0.004)
    rep = misplaced_report(_estimates(dict(zip(physical, x, strict=True)), 0.01),
                           _catalog(names))
    assert [m.epc for m in rep.misplaced] == ["B04"]
    assert rep.misplaced[0].probability >= 0.99
    # in its place, but measured just past B05 with σ = 3 cm: out of order, only uncertain
    xs = dict(zip(names, _row(20, 0.045, rng, 0.004), strict=True))
    xs["B04"] = xs["B05"] + 0.005
    rep = misplaced_report(_estimates(xs, 0.03), _catalog(names))
    assert rep.misplaced == []
    assert "P(out of place)" in rep.uncertain_reason[rep.uncertain[0]]


def test_clean_noisy_shelves_give_no_false_alarm():
    """Shelves in catalogue order measured with the stated σ: candidates the LIS finds
    (noise swaps neighbours 1.5 cm apart with σ = 1 cm) must stay uncertain. Under the
    model a false alarm has probability < 1 % per candidate; over 40 shelves with ~5
    candidates each, none is expected at the 0.99 threshold with margin."""
    names = [f"B{i:02d}" for i in range(25)]
    rng = np.random.default_rng(5)
    flagged, candidates = 0, 0
    for _ in range(40):
        x = _row(25, 0.015) + rng.normal(0, 0.01, 25)
        rep = misplaced_report(_estimates(dict(zip(names, x, strict=True)), 0.01),
                               _catalog(names))
        flagged += len(rep.misplaced)
        candidates += len(rep.misplaced) + len(rep.uncertain)
    assert candidates > 50  # the test has candidates to get wrong
    assert flagged == 0


def test_the_rate_is_checked_and_passed_through():
    names = [f"B{i:02d}" for i in range(8)]
    with pytest.raises(ValueError, match="rate"):
        misplaced_report(_estimates(dict(zip(names, _row(8, 0.04), strict=True)), 0.01),
                         _catalog(names), rate=0.0)


def test_the_reported_probability_is_never_above_the_three_book_test():
    """misplaced_report takes the smaller of the shelf posterior and the three-book test
    (the real D3 recordings: neighbours placed 10-20 cm off fool the shelf model)."""
    from tagorder.order.misplaced import p_out_of_place

    names = [f"B{i:02d}" for i in range(20)]
    rng = np.random.default_rng(2)
    checked = 0
    for _ in range(30):
        physical = list(names)
        a, b = sorted(rng.choice(20, 2, replace=False))
        physical.insert(b, physical.pop(a))
        x = _row(20, 0.045, rng, 0.012)
        ests = _estimates(dict(zip(physical, x, strict=True)), 0.012)
        by = {e.epc: e for e in ests}
        for m in misplaced_report(ests, _catalog(names)).misplaced:
            left, right = (by.get(e) if e else None for e in m.belongs_between)
            assert m.probability <= p_out_of_place(by[m.epc], left, right) + 1e-12
            checked += 1
    assert checked >= 10


def test_a_sigma_far_below_its_neighbours_does_not_break_the_posterior():
    """σ = 1e-10 m beside σ = 5 cm left the walk's covariance not positive definite (a
    review's find): the posterior floors σ at 0.1 mm, and the report still comes back."""
    names = [f"B{i:02d}" for i in range(10)]
    x = dict(zip(names, _row(10, 0.05), strict=True))
    x["B02"], x["B03"] = x["B03"] + 0.001, x["B02"]
    ests = [TagEstimate(e, v, 1.0, 0.4, order_key=v,
                        info={"sigma_x_m": 1e-10 if e == "B05" else 0.05})
            for e, v in x.items()]
    rep = misplaced_report(assign_ranks(ests), _catalog(names))
    assert len(rep.misplaced) + len(rep.uncertain) == 1


def test_slot_probability_wants_the_others_in_ascending_order():
    with pytest.raises(ValueError, match="ascending"):
        slot_probability(np.array([0.0, 0.1, 0.05]), np.full(3, 0.01), 0.2, 0.01, (3, 3),
                         (0.05, 1e-4))


def test_gap_variance_reaches_exponential_gaps_when_asked():
    """The order confidence's gamma prior may be as broad as an exponential law (shape 1);
    the walk's grid stops at MIN_SHAPE."""
    rng = np.random.default_rng(8)
    mu, shapes_walk, shapes_conf = 0.04, [], []
    for _ in range(20):
        x = np.concatenate([[0.0], np.cumsum(rng.exponential(mu, 59))])
        x = np.sort(x + rng.normal(0, 0.003, 60))
        sig = np.full(60, 0.003)
        shapes_walk.append(mu * mu / gap_variance(x, sig, mu))
        shapes_conf.append(mu * mu / gap_variance(x, sig, mu, min_shape=1.0))
    assert min(shapes_walk) >= MIN_SHAPE - 1e-9
    assert np.median(shapes_conf) < 2.0
