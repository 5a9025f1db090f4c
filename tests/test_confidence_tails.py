"""Session 19: the confidence's heavy-tailed error law (tagorder.order.confidence,
"Heavy tails") and the t CDF it needs without scipy."""

from __future__ import annotations

import math

import numpy as np
import pytest
from scipy.stats import t as student_t

from tagorder.localize.default import DefaultLocalizer
from tagorder.localize.grouped import order_confidence
from tagorder.model import TagEstimate
from tagorder.normal import normal_cdf, student_cdf
from tagorder.order.confidence import ERROR_DOF, check_dof, order_probability


def _est(epc: str, x: float, sigma: float) -> TagEstimate:
    return TagEstimate(epc=epc, x_m=x, y_m=0.5, z_m=0.0, order_key=x, confidence=0.0,
                       info={"sigma_x_m": sigma})


def test_student_cdf_is_scipys():
    z = np.linspace(-40.0, 40.0, 801)
    for dof in (1, 2, 3, 4, 5, 8, 13, 30):
        np.testing.assert_allclose(student_cdf(z, dof), student_t.cdf(z, dof), atol=1e-13)
    assert student_cdf(0.0, 4).shape == ()
    assert float(student_cdf(0.0, 7)) == 0.5
    for bad in (0, -3, 2.5, True, "4"):
        with pytest.raises(ValueError, match="dof"):
            student_cdf(1.0, bad)


def test_check_dof():
    assert check_dof(None) is None
    assert check_dof(np.int64(4)) == 4
    for bad in (2, 1, 0, 4.0, True, "4", 201, 10 ** 8):
        with pytest.raises(ValueError, match="error_dof"):
            check_dof(bad)
    with pytest.raises(ValueError, match="error_dof"):
        DefaultLocalizer(error_dof=2)
    assert DefaultLocalizer().error_dof == ERROR_DOF == 4
    assert DefaultLocalizer(error_dof=None).error_dof is None


def test_flat_prior_is_the_unit_variance_t_cdf():
    g = np.array([0.0, 0.01, 0.03, 0.1, 0.3])
    s = np.array([0.02, 0.02, 0.05, 0.01, 0.02])
    for dof in (3, 4, 9):
        scale = s * math.sqrt((dof - 2) / dof)
        np.testing.assert_allclose(order_probability(g, s, None, dof),
                                   student_t.cdf(g / scale, dof), rtol=1e-12)
    # the same sd, heavier tails: surer for a gap of about one sd, less sure far out
    one, far = np.array([0.02]), np.array([0.1])
    sd = np.array([0.02])
    assert order_probability(one, sd, None, 4)[0] > normal_cdf(1.0)
    assert 1.0 - order_probability(far, sd, None, 4)[0] > 100 * (1.0 - normal_cdf(5.0))


def test_t_kernel_against_a_fine_integral_and_bounds():
    mu, shape, dof = 0.03, 4.0, 4
    t = np.linspace(1e-7, 0.3, 200_000)
    q = t ** (shape - 1) * np.exp(-shape * t / mu)
    for s in (0.005, 0.01, 0.03):
        c = s * math.sqrt((dof - 2) / dof)
        g = np.array([0.0, 0.005, 0.02, 0.05])
        a = (student_t.pdf((g[:, None] - t) / c, dof) * q).sum(1)
        b = (student_t.pdf((g[:, None] + t) / c, dof) * q).sum(1)
        got = order_probability(g, np.full(4, s), (mu, mu * mu / shape), dof)
        np.testing.assert_allclose(got, a / (a + b), atol=0.005)
    g = np.linspace(0.0, 0.5, 51)
    for s in (1e-6, 0.01, 0.05, 10.0):
        p = order_probability(g, np.full_like(g, s), (mu, 1e-4), dof, span_m=1.0)
        assert np.all(np.isfinite(p)) and np.all((p >= 0.5 - 1e-12) & (p <= 1.0))
        assert p[0] == pytest.approx(0.5)
    assert order_probability(np.array([0.05]), np.array([1e-6]), (mu, 1e-4), dof)[0] \
        == pytest.approx(1.0, abs=1e-9)
    assert order_probability(np.array([0.05]), np.array([100.0]), (mu, 1e-4), dof)[0] < 0.501
    # many degrees of freedom: the Gaussian answer
    g = np.array([0.01, 0.03, 0.06])
    np.testing.assert_allclose(order_probability(g, np.full(3, 0.02), (mu, 1e-4), 200),
                               order_probability(g, np.full(3, 0.02), (mu, 1e-4)),
                               atol=2e-3)


def _mixture_reference(g: float, s: float, mu: float, shape: float, span: float,
                       dof: int, eps: float) -> float:
    """P(true order | gap g) by scipy's quad: t errors of sd s, the true gap's prior
    (1 - eps) gamma(mean mu, shape) + eps uniform on [0, span]."""
    from scipy.integrate import quad

    c = s * math.sqrt((dof - 2) / dof)
    top = 8.0 * mu

    def gamma(t: float) -> float:
        return t ** (shape - 1) * math.exp(-shape * t / mu)

    z = quad(gamma, 0, top, points=[mu], limit=200)[0]

    def side(sign: float) -> float:
        def f(t: float) -> float:
            return student_t.pdf((g - sign * t) / c, dof) / c

        near = quad(lambda t: f(t) * gamma(t) / z, 0, top, points=[mu], limit=200)[0]
        return (1 - eps) * near + eps * quad(f, 0, span, points=[g], limit=200)[0] / span

    return side(1.0) / (side(1.0) + side(-1.0))


def test_the_mixture_against_quadrature():
    # the 1 % uniform share on [0, L] with L != 1, integrated by scipy: a wrong weight or a
    # density that does not integrate to one shows
    from tagorder.order import confidence
    rng = np.random.default_rng(2)
    for _ in range(12):
        mu, shape = rng.uniform(0.01, 0.08), rng.uniform(4.0, 60.0)
        s, span, g = rng.uniform(0.005, 0.06), rng.uniform(0.3, 3.0), rng.uniform(0.0, 0.3)
        want = _mixture_reference(g, s, mu, shape, span, 4, confidence.OTHER_GAP)
        got = order_probability(np.array([g]), np.array([s]), (mu, mu * mu / shape), 4,
                                span_m=span)[0]
        assert got == pytest.approx(want, abs=3e-3), (mu, shape, s, span, g)
    # a span shorter than a gap measured is taken as that gap
    one = order_probability(np.array([1.0]), np.array([0.05]), (0.03, 1e-4), 4, span_m=0.3)
    assert one[0] > 0.99
    # edge cases behave as the Gaussian branch does
    assert order_probability(np.array([]), np.array([]), (0.03, 1e-4), 4).shape == (0,)
    assert order_probability(np.array([0.05]), np.array([np.inf]), (0.03, 1e-4), 4)[0] == 0.5


def test_order_confidence_passes_the_span_and_default_its_law():
    from tagorder import sim
    from tagorder.pipeline import locate_bundle

    x = np.array([0.0, 0.03, 0.05, 0.09, 0.12, 0.15, 0.55, 0.58])
    sig = np.full(len(x), 0.02)
    ests = [_est(str(i), float(v), 0.02) for i, v in enumerate(x)]
    order_confidence(ests, spacing_prior=True, error_dof=4)
    from tagorder.order.slots import shelf_spacing
    prior = shelf_spacing(x, sig, min_shape=1.0)
    p = order_probability(np.diff(x), np.full(len(x) - 1, math.hypot(0.02, 0.02)), prior, 4,
                          span_m=float(x[-1] - x[0]))
    assert ests[6].confidence == pytest.approx(p[5] * p[6], rel=1e-12)
    assert ests[0].confidence == pytest.approx(p[0], rel=1e-12)
    # default: its confidences are order_confidence's with its error law and its
    # neighbour correlation (one pass: with item 12's shared depth the own-depth model
    # judges the order, test_shared_depth.py)
    bundle = sim.simulate("mobitagbot-prevalent", seed=4, n_tags=12)
    conf = {}
    for dof in (ERROR_DOF, None):
        got = locate_bundle(bundle, "default",
                            options={"error_dof": dof, "shared_depth_m": 0}).tags
        again = [TagEstimate(epc=e.epc, x_m=e.x_m, y_m=e.y_m, z_m=e.z_m,
                             order_key=e.order_key, confidence=0.0, info=dict(e.info))
                 for e in got]
        # item 14: the survey's neighbour correlation where it passes the test (this
        # prevalent-room shelf's does)
        rho = got[0].info.get("gap_rho", 0.0)
        assert rho > 0
        order_confidence(again, spacing_prior=True, error_dof=dof, rho=rho)
        assert [e.confidence for e in got] == pytest.approx([e.confidence for e in again],
                                                            rel=1e-12)
        conf[dof] = [e.confidence for e in got]
    assert conf[ERROR_DOF] != pytest.approx(conf[None], abs=1e-3)


def test_a_gap_far_beyond_the_spacing_is_a_real_gap():
    # 3 cm spacing, gap sd 5 cm, a 1 m survey: under the spacing's gamma law alone a t
    # law's polynomial tails make a 50 cm gap ambiguous; the uniform share says it is real
    mu, sd = 0.03, np.full(3, 0.05)
    g = np.array([0.1, 0.5, 0.9])
    p = order_probability(g, sd, (mu, 1e-4), 4, span_m=1.0)
    assert p[1] > 0.95 and p[2] > p[1]
    gauss = order_probability(g, sd, (mu, 1e-4))
    assert np.all(gauss[1:] > 0.999)
    # the uniform share is what does it
    from tagorder.order import confidence
    old = confidence.OTHER_GAP
    try:
        confidence.OTHER_GAP = 0.0
        assert order_probability(g, sd, (mu, 1e-4), 4, span_m=1.0)[1] < 0.7
    finally:
        confidence.OTHER_GAP = old


def _reliability(dof: int | None, rng: np.random.Generator) -> dict[str, float]:
    """observed - stated per bin (bins with at least 80 tags) on synthetic shelves of 12
    regularly spaced items (gamma gaps, mean 5 cm, CV 0.2) read with errors t(3) of sd σ:
    peaked with long tails, as measured on the real recordings."""
    stated, right = [], []
    for _ in range(400):
        n = 12
        x_true = np.concatenate([[0.0], np.cumsum(rng.gamma(25.0, 0.002, n - 1))])
        sig = rng.uniform(0.015, 0.05, n)
        x = x_true + sig * rng.standard_t(3, n) / math.sqrt(3.0)
        ests = [_est(f"{i:02d}", float(v), float(s))
                for i, (v, s) in enumerate(zip(x, sig, strict=True))]
        order_confidence(ests, spacing_prior=True, error_dof=dof)
        measured = [e.epc for e in sorted(ests, key=lambda e: e.order_key)]
        for e in ests:
            stated.append(e.confidence)
            right.append(measured.index(e.epc) == int(e.epc))
    c, ok = np.array(stated), np.array(right, dtype=float)
    out = {}
    for lo, hi in ((0.0, 0.5), (0.5, 0.8), (0.8, 0.95), (0.95, 0.99), (0.99, 1.01)):
        m = (c >= lo) & (c < hi)
        if m.sum() >= 80:
            out[f"{lo:g}"] = float(ok[m].mean() - c[m].mean())
    return out


def test_heavy_tails_calibrate_where_the_gaussian_law_is_underconfident():
    gauss = _reliability(None, np.random.default_rng(5))
    heavy = _reliability(ERROR_DOF, np.random.default_rng(5))
    assert gauss["0.5"] > 0.08  # the Gaussian law says too little in the middle
    assert max(abs(v) for v in heavy.values()) < 0.06
    assert abs(heavy["0.5"]) < 0.5 * gauss["0.5"]


def test_a_tag_without_a_sigma_is_a_step_the_walk_does_not_observe():
    from tagorder.order.slots import walk_loglik

    rng = np.random.default_rng(8)
    x = np.cumsum(rng.gamma(12.0, 0.0025, 12))
    s = rng.uniform(0.005, 0.02, 12)
    var = np.array([1e-6, 1e-5, 1e-4])
    for k in (0, 5, 11):
        s_inf, s_huge = s.copy(), s.copy()
        s_inf[k], s_huge[k] = np.inf, 1e3
        # an observation of σ = 1 km adds about -½ log(σ²) and no information; an
        # unobserved one adds nothing
        np.testing.assert_allclose(walk_loglik(x, s_inf, 0.03, var),
                                   walk_loglik(x, s_huge, 0.03, var) + 0.5 * math.log(1e6),
                                   atol=1e-4)
    assert np.all(walk_loglik(x, np.full(12, np.inf), 0.03, var) == 0.0)
    # the order confidence keeps the maximum-likelihood prior with one σ unknown: the
    # other tags' confidences barely move when that σ goes from huge to unknown
    a = [_est(f"{i:02d}", float(v), float(w)) for i, (v, w) in enumerate(zip(x, s, strict=True))]
    b = [_est(f"{i:02d}", float(v), float(w)) for i, (v, w) in enumerate(zip(x, s, strict=True))]
    a[5].info["sigma_x_m"] = math.inf
    b[5].info["sigma_x_m"] = 1e3
    order_confidence(a, spacing_prior=True, error_dof=4)
    order_confidence(b, spacing_prior=True, error_dof=4)
    far = [i for i in range(12) if abs(i - 5) > 1]
    assert [a[i].confidence for i in far] == pytest.approx([b[i].confidence for i in far],
                                                           abs=1e-9)
