"""The papers' metrics on hand-made results."""

import numpy as np
import pytest

from tagorder.model import Truth
from tagorder.score import score_result


def truth():
    return Truth(np.array(["A", "B", "C", "D"]),
                 np.array([[0.0, 1, 0.4], [0.02, 1, 0.4], [0.04, 1, 0.4], [0.06, 1, 0.4]]),
                 np.arange(4), ["C"])


def tag(epc, rank, x):
    return {"epc": epc, "rank": rank, "x_m": x, "y_m": 1.0, "z_m": 0.4, "confidence": 1}


def test_perfect_result():
    res = {"tags": [tag(e, i, 0.02 * i) for i, e in enumerate("ABCD")], "misplaced": ["C"]}
    s = score_result(res, truth())
    assert s.exact == 1.0 and s.within1 == 1.0
    assert s.x_err_median_m == pytest.approx(0.0, abs=1e-12)
    assert s.misplaced_precision == 1.0 and s.misplaced_recall == 1.0


def test_swap_and_missing_tag():
    # B and C swapped; D not placed: exact counts A only, ±1 counts A, B, C; D is wrong
    res = {"tags": [tag("A", 0, 0.0), tag("C", 1, 0.03), tag("B", 2, 0.031)],
           "misplaced": ["B", "C"]}
    s = score_result(res, truth())
    assert s.exact == pytest.approx(1 / 4)
    assert s.within1 == pytest.approx(3 / 4)
    assert s.n_placed == 3
    assert s.misplaced_precision == pytest.approx(0.5)
    assert s.misplaced_recall == 1.0
    np.testing.assert_allclose(sorted(s.x_errors_m), [0.0, 0.01, 0.011], atol=1e-12)


def test_order_only_methods_have_no_errors():
    res = {"tags": [{"epc": e, "rank": i, "x_m": None, "y_m": None, "z_m": None}
                    for i, e in enumerate("ABCD")]}
    s = score_result(res, truth())
    assert s.exact == 1.0
    assert s.x_err_median_m is None
    assert s.misplaced_precision is None


def test_reliability_table_and_tag_correctness():
    import numpy as np

    from tagorder.model import Truth
    from tagorder.score import reliability, tag_correct

    truth = Truth(np.array(["A", "B", "C"]), np.zeros((3, 3)), np.arange(3), [])
    res = {"tags": [{"epc": "A", "rank": 0, "confidence": 0.99},
                    {"epc": "C", "rank": 1, "confidence": 0.6},
                    {"epc": "B", "rank": 2, "confidence": 0.3},
                    {"epc": "Z", "rank": 3, "confidence": 1.0}]}  # a stray: not scored
    got = tag_correct(res, truth)
    assert got == {"A": (0.99, True), "C": (0.6, False), "B": (0.3, False)}
    rows = reliability([*got.values(), (1.0, True), (0.97, True)])
    assert [r["bin"] for r in rows] == ["[0, 0.5)", "[0.5, 0.8)", "[0.95, 0.99)", "[0.99, 1]"]
    last = rows[-1]
    assert last["n"] == 2 and last["observed"] == 1.0 and abs(last["stated"] - 0.995) < 1e-12


def test_pooled_reliability_tables_equal_the_table_of_the_pooled_tags():
    from tagorder.score import pool_reliability, reliability

    rng = np.random.default_rng(3)
    groups = [[(float(c), bool(rng.random() < c)) for c in rng.uniform(0, 1, n)]
              for n in (40, 7, 120)]
    pooled = pool_reliability([reliability(g) for g in groups])
    direct = reliability([p for g in groups for p in g])
    assert [r["bin"] for r in pooled] == [r["bin"] for r in direct]
    for a, b in zip(pooled, direct, strict=True):
        assert a["n"] == b["n"]
        assert a["stated"] == pytest.approx(b["stated"])
        assert a["observed"] == pytest.approx(b["observed"])


def test_reliability_intervals_count_a_repeated_tag_once():
    """The same 240 outcomes as 240 independent tags or as 8 tags seen 30 times each (a
    tag right in every run or wrong in every run): the table's counts and rates are the
    same, but the clustered one has an ICC of 1, eight effective trials and a much wider
    interval."""
    from tagorder.score import reliability, wilson_interval

    rng = np.random.default_rng(7)
    per_tag = np.array([True, True, False, True, True, True, False, True])
    conf = rng.uniform(0.6, 0.8, 240)
    pairs = [(float(c), bool(ok)) for c, ok in zip(conf, np.repeat(per_tag, 30), strict=True)]
    alone = reliability(pairs, clusters=list(range(240)))[0]
    grouped = reliability(pairs, clusters=[f"t{i}" for i in np.repeat(np.arange(8), 30)])[0]
    plain = reliability(pairs)[0]
    assert alone["n"] == grouped["n"] == plain["n"] == 240
    assert alone["observed"] == grouped["observed"] == plain["observed"] == 0.75
    assert "observed_90" not in plain
    assert alone["clusters"] == 240 and grouped["clusters"] == 8
    assert alone["icc"] == 0.0 and alone["n_eff"] == pytest.approx(240)
    assert grouped["icc"] > 0.9 and grouped["n_eff"] == pytest.approx(8, rel=0.1)
    width = [r["observed_90"][1] - r["observed_90"][0] for r in (alone, grouped)]
    # binomial on 240: 2·1.645·√(0.75·0.25/240) ≈ 0.09; on about 8 trials ≈ 0.45
    assert 0.07 < width[0] < 0.11 and width[1] > 4 * width[0]
    lo, hi = wilson_interval(0.75, grouped["n_eff"])
    assert grouped["observed_90"] == [lo, hi]
    assert grouped["excess_90"] == pytest.approx([lo - grouped["stated"], hi - grouped["stated"]])
    with pytest.raises(ValueError, match="cluster labels"):
        reliability(pairs, clusters=[0, 1])


def test_wilson_interval_is_not_empty_when_every_trial_succeeds():
    """Six tags all right at a stated 0.88 is what calibration gives 46 % of the time: the
    interval must say so (a percentile bootstrap would give [1, 1])."""
    from tagorder.score import cluster_icc, wilson_interval

    lo, hi = wilson_interval(1.0, 6)
    assert hi == 1.0 and 0.6 < lo < 0.75 and lo < 0.88
    lo, hi = wilson_interval(0.5, 100)
    assert lo == pytest.approx(1 - hi) and 0.41 < lo < 0.42  # ≈ 0.5 ± 1.645·0.05
    assert wilson_interval(0.5, 0) == (0.0, 1.0)
    # ICC: none between singletons, not estimable for one cluster, never below 0
    r = np.array([0.3, -0.7, 0.3, 0.3])
    assert cluster_icc(r, np.arange(4)) == 0.0
    assert np.isnan(cluster_icc(r, np.zeros(4, dtype=int)))
    assert cluster_icc(np.array([1.0, -1.0, 1.0, -1.0]), np.array([0, 0, 1, 1])) == 0.0
    # unequal clusters, by hand: (1, 3) and (4, 6, 5): MSB 10.8, MSW 4/3, n0 = 2.4,
    # ICC = (10.8 − 4/3) / (10.8 + 1.4·4/3)
    icc = cluster_icc(np.array([1.0, 3.0, 4.0, 6.0, 5.0]), np.array([0, 0, 1, 1, 1]))
    assert icc == pytest.approx((10.8 - 4 / 3) / (10.8 + 1.4 * 4 / 3))


def test_reliability_effective_trials_weigh_unequal_clusters():
    """Kish's design effect: nine tag-runs of one physical tag and one of another, the two
    perfectly correlated within, are 10 / 8.2 effective trials (Σ nᵢ² / n = 8.2), fewer
    than two; a table of one physical tag counts it once."""
    from tagorder.score import reliability

    pairs = [(0.7, False)] * 9 + [(0.7, True)]
    row = reliability(pairs, clusters=["a"] * 9 + ["b"])[0]
    assert row["icc"] == 1.0 and row["clusters"] == 2
    assert row["n_eff"] == pytest.approx(10 / 8.2)
    one = reliability([(0.9, True)] * 24, clusters=["a"] * 24)[0]
    assert one["icc"] == 1.0 and one["n_eff"] == pytest.approx(1.0)
    assert one["observed_90"][0] < 0.3  # one trial, all right: hardly any evidence
