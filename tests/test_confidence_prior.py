"""Session 17: the confidence's spacing prior (tagorder.order.confidence) and default's σ
pooling (pool_sigma)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from tagorder.localize.default import POOL_MIN_TAGS, DefaultLocalizer, pool_sigma
from tagorder.localize.grouped import order_confidence
from tagorder.model import TagEstimate
from tagorder.normal import normal_cdf
from tagorder.order.confidence import MIN_TAGS, order_probability, spacing_prior


def _est(epc: str, x: float, sigma: float) -> TagEstimate:
    return TagEstimate(epc=epc, x_m=x, y_m=0.5, z_m=0.0, order_key=x, confidence=0.0,
                       info={"sigma_x_m": sigma})


# ---------------------------------------------------------------- order_probability

def test_flat_prior_is_phi():
    g = np.array([0.0, 0.01, 0.03, 0.1])
    s = np.array([0.02, 0.02, 0.05, 0.01])
    np.testing.assert_allclose(order_probability(g, s, None),
                               [normal_cdf(v) for v in g / s], rtol=1e-12)


def test_regular_spacing_is_the_two_point_posterior():
    # with the true gap ±mu only, P = N(g-mu)/(N(g-mu)+N(g+mu)) = logistic(2 g mu / s^2);
    # a variance of 0 is the shape MAX_SHAPE (CV 10 %), close to that
    mu, s = 0.08, 0.05
    g = np.linspace(0.0, 0.2, 9)
    want = 1.0 / (1.0 + np.exp(-2.0 * g * mu / s ** 2))
    got = order_probability(g, np.full_like(g, s), (mu, 0.0))
    np.testing.assert_allclose(got, want, atol=0.01)


def test_bounds_and_monotone_and_no_overflow():
    prior = (0.03, 0.01 ** 2)
    g = np.linspace(0.0, 0.5, 51)
    for s in (1e-6, 0.01, 0.05, 10.0):
        p = order_probability(g, np.full_like(g, s), prior)
        assert np.all(np.isfinite(p))
        assert np.all((p >= 0.5 - 1e-12) & (p <= 1.0))
        assert np.all(np.diff(p) >= -1e-12)
        assert p[0] == pytest.approx(0.5)
    assert order_probability(np.array([0.05]), np.array([1e-6]), prior)[0] == 1.0
    assert order_probability(np.array([0.05]), np.array([100.0]), prior)[0] < 0.501


def test_spacing_prior_estimates():
    rng = np.random.default_rng(3)
    assert spacing_prior(np.arange(MIN_TAGS - 1) * 0.05) is None
    assert spacing_prior(np.array([0.0, 0.1, np.nan, 0.3, 0.4, 0.5])) is None
    assert spacing_prior(np.zeros(8)) is None
    # evenly spaced, white errors of 3 mm: the errors are not taken for spacing (the gaps'
    # own variance, 2 * 0.003^2 = 1.8e-5, would be; the estimate's mean is ~6e-7)
    vs = [spacing_prior(np.sort(np.arange(20) * 0.04 + rng.normal(0, 0.003, 20)))[1]
          for _ in range(200)]
    assert np.mean(vs) < 0.2 * 2 * 0.003 ** 2
    # gamma gaps (mean 3 cm, sd 1.5 cm), small errors: the variance unbiased on average
    # for short and long surveys alike (a plain slope over the lags: 0.5 of it at 12 tags)
    for n in (12, 40):
        vs = []
        for _ in range(1000):
            x = np.concatenate([[0.0], np.cumsum(rng.gamma(4.0, 0.0075, n - 1))])
            vs.append(spacing_prior(np.sort(x + rng.normal(0, 0.002, n)))[1])
        assert 0.8 < np.mean(vs) / 0.015 ** 2 < 1.25, n


def test_spacing_prior_mean_ignores_strays():
    x = np.arange(20) * 0.02
    mu, _ = spacing_prior(np.concatenate([[-0.6], x, [x[-1] + 0.7]]))
    assert mu == pytest.approx(0.02, rel=1e-9)
    assert spacing_prior(x)[0] == pytest.approx(0.02, rel=1e-9)


def test_order_confidence_small_survey_is_flat():
    x = [0.0, 0.03, 0.05, 0.09]
    a = [_est(str(i), v, 0.02) for i, v in enumerate(x)]
    b = [_est(str(i), v, 0.02) for i, v in enumerate(x)]
    order_confidence(a)
    order_confidence(b, spacing_prior=True)
    assert [e.confidence for e in a] == [e.confidence for e in b]
    p = normal_cdf(np.diff(x) / math.hypot(0.02, 0.02))
    assert b[1].confidence == pytest.approx(p[0] * p[1])


def test_order_probability_against_a_fine_integral():
    # a gamma prior of shape 4 (mean 3 cm), gaps' sd 0.5-3 cm: the 256-point grid agrees
    # with a 200 000-point integral to 0.005
    mu, shape = 0.03, 4.0
    t = np.linspace(1e-7, 0.2, 200_000)
    q = t ** (shape - 1) * np.exp(-shape * t / mu)
    for s in (0.005, 0.01, 0.03):
        g = np.array([0.0, 0.005, 0.02, 0.05])
        a = (np.exp(-0.5 * ((g[:, None] - t) / s) ** 2) * q).sum(1)
        b = (np.exp(-0.5 * ((g[:, None] + t) / s) ** 2) * q).sum(1)
        got = order_probability(g, np.full(4, s), (mu, mu * mu / shape))
        np.testing.assert_allclose(got, a / (a + b), atol=0.005)


def _reliability_gap(spacing: bool, rng: np.random.Generator) -> tuple[float, float]:
    """Largest |observed - stated| over the bins, and the observed - stated of [0.5, 0.8),
    on synthetic shelves: gamma gaps (mean 5 cm, CV 0.2), Gaussian errors of known σ."""
    stated, right = [], []
    for _ in range(300):
        n = 12
        x_true = np.concatenate([[0.0], np.cumsum(rng.gamma(25.0, 0.002, n - 1))])
        sig = rng.uniform(0.01, 0.05, n)
        x = x_true + rng.normal(0, sig)
        ests = [_est(f"{i:02d}", float(v), float(s))
                for i, (v, s) in enumerate(zip(x, sig, strict=True))]
        order_confidence(ests, spacing_prior=spacing)
        measured = [e.epc for e in sorted(ests, key=lambda e: e.order_key)]
        for e in ests:
            stated.append(e.confidence)
            right.append(measured.index(e.epc) == int(e.epc))
    c, ok = np.array(stated), np.array(right, dtype=float)
    worst, mid = 0.0, math.nan
    for lo, hi in ((0.0, 0.5), (0.5, 0.8), (0.8, 0.95), (0.95, 0.99), (0.99, 1.01)):
        m = (c >= lo) & (c < hi)
        if m.sum() >= 50:
            d = ok[m].mean() - c[m].mean()
            worst = max(worst, abs(d))
            if lo == 0.5:
                mid = d
    return worst, mid


def test_spacing_prior_calibrates_where_the_flat_prior_is_underconfident():
    # the maths on synthetic shelves where its model holds: regularly spaced items read with
    # errors comparable to the spacing (as on the real recordings)
    flat_worst, flat_mid = _reliability_gap(False, np.random.default_rng(11))
    prior_worst, _ = _reliability_gap(True, np.random.default_rng(11))
    assert flat_mid > 0.05  # the flat prior says too little (0.066-0.078 on three seeds)
    assert prior_worst < 0.06  # 0.023-0.042
    assert prior_worst < 0.75 * flat_worst


def test_order_confidence_flat_by_default():
    x = [0.0, 0.03, 0.05, 0.09, 0.12, 0.15]
    a = [_est(str(i), v, 0.02) for i, v in enumerate(x)]
    order_confidence(a)
    p = normal_cdf(np.diff(x) / math.hypot(0.02, 0.02))
    assert a[0].confidence == pytest.approx(p[0])
    assert a[2].confidence == pytest.approx(p[1] * p[2])


def test_order_confidence_prior_with_infinite_sigma():
    a = [_est(str(i), 0.04 * i, 0.02) for i in range(6)]
    a[3].info["sigma_x_m"] = math.inf
    order_confidence(a, spacing_prior=True)
    assert a[3].confidence == pytest.approx(0.25)  # both its gaps unknown: 0.5 each
    assert all(0.0 <= e.confidence <= 1.0 for e in a)


# ---------------------------------------------------------------- pool_sigma

def test_pool_sigma_raises_the_low_side_only():
    sig = [0.01, 0.02, 0.04, 0.04, 0.09, 0.16]
    a = [_est(str(i), 0.03 * i, s) for i, s in enumerate(sig)]
    pool_sigma(a)
    med = float(np.median(sig))
    for e, s in zip(a, sig, strict=True):
        assert e.info["sigma_tag_x_m"] == s
        assert e.info["sigma_x_m"] == pytest.approx(max(s, math.sqrt(s * med)))
    assert a[0].info["sigma_x_m"] == pytest.approx(math.sqrt(0.01 * 0.04))
    assert a[5].info["sigma_x_m"] == 0.16
    before = [e.info["sigma_x_m"] for e in a]
    pool_sigma(a)  # idempotent
    assert [e.info["sigma_x_m"] for e in a] == before


def test_pool_sigma_small_or_unknown():
    few = POOL_MIN_TAGS - 1
    a = [_est(str(i), 0.03 * i, 0.01 * (i + 1)) for i in range(few)]
    pool_sigma(a)
    assert [e.info["sigma_x_m"] for e in a] == [0.01 * (i + 1) for i in range(few)]
    assert all("sigma_tag_x_m" not in e.info for e in a)
    b = [_est(str(i), 0.03 * i, s) for i, s in
         enumerate([0.01, 0.02, 0.03, 0.04, 0.05, math.inf, math.nan])]
    pool_sigma(b)
    assert b[0].info["sigma_x_m"] == pytest.approx(math.sqrt(0.01 * 0.03))
    assert math.isinf(b[5].info["sigma_x_m"])
    assert math.isnan(b[6].info["sigma_x_m"])


def test_options_validated():
    for flag in ("sigma_pool", "spacing_prior"):
        with pytest.raises(ValueError, match=flag):
            DefaultLocalizer(**{flag: "yes"})
        assert getattr(DefaultLocalizer(**{flag: False}), flag) is False
    assert DefaultLocalizer().sigma_pool and DefaultLocalizer().spacing_prior


def test_default_end_to_end_options():
    from tagorder import sim
    from tagorder.pipeline import locate_bundle

    b = sim.simulate("mobitagbot-prevalent", seed=5, environment="matched",
                     spacing_min_m=0.01, spacing_max_m=0.03)
    new = locate_bundle(b, "default")
    old = locate_bundle(b, "default", options={"sigma_pool": False, "spacing_prior": False})
    by = {t.epc: t for t in old.tags}
    assert [t.epc for t in new.tags] == [t.epc for t in old.tags]  # no placement moves
    for t in new.tags:
        o = by[t.epc]
        assert t.x_m == o.x_m
        assert t.info["sigma_tag_x_m"] == o.info["sigma_x_m"]
        assert t.info["sigma_x_m"] >= o.info["sigma_x_m"]
    assert any(t.info["sigma_x_m"] > by[t.epc].info["sigma_x_m"] for t in new.tags)
    assert any(t.confidence != by[t.epc].confidence for t in new.tags)
