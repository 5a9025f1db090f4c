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
