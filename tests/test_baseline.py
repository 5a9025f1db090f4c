"""The default method's baseline choice (``tagorder.localize.baseline``): the predicted
error variance, the sign test, and what the survey-level choice does in rooms of both
kinds."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.stats import binom

from tagorder.localize.baseline import (
    LAG_BIN_M,
    U_EDGES,
    predicted_var_x,
    prefer_long,
    sign_test_p,
    va_covariance,
)


def test_sign_test_p_is_the_binomial_tail():
    for k, m in [(0, 5), (3, 8), (7, 8), (8, 8), (15, 20), (20, 20), (1, 1)]:
        assert sign_test_p(k, m) == pytest.approx(binom.sf(k - 1, m, 0.5), rel=1e-12)
    assert sign_test_p(0, 0) == 1.0
    # a 10 000-tag survey (the streaming aisle) must not overflow
    assert sign_test_p(5100, 10_000) == pytest.approx(binom.sf(5099, 10_000, 0.5), rel=1e-9)
    assert 0.0 <= sign_test_p(9000, 10_000) < 1e-300


def test_prefer_long_counts_only_tags_with_both_values():
    vs = np.array([1.0, 1.0, 1.0, 1.0, 1.0, 1.0, np.nan, 1.0, 1.0])
    vl = np.array([0.5, 0.5, 0.5, 0.5, 0.5, 0.5, 0.1, np.nan, -1.0])
    use, k, m, p = prefer_long(vs, vl)
    assert (k, m) == (6, 6) and p == pytest.approx(1 / 64) and use
    use, k, m, p = prefer_long(vs[:4], vl[:4])  # 4 of 4: p = 1/16 > 0.05
    assert (k, m) == (4, 4) and not use
    assert prefer_long(np.array([]), np.array([]))[0] is False
    # ties count against the long pairs; inf and non-positive values are left out
    use, k, m, _ = prefer_long(np.ones(8), np.r_[np.ones(4), np.full(4, 0.5)])
    assert (k, m) == (4, 8) and not use
    use, k, m, _ = prefer_long(np.r_[np.ones(6), np.inf, 0.0], np.r_[np.full(6, 0.5), 0.1, 0.1])
    assert (k, m) == (6, 6) and use


def _problems(n_tags: int, seed: int, **overrides):
    """(virtual antennas, short pair problem, long pair problem) of ``default`` for the
    first ``n_tags`` tags of a simulated ``mobitagbot-prevalent`` scene."""
    from tagorder.localize.registry import get_method
    from tagorder.model.geometry import resolve_antenna_positions
    from tagorder.sim import simulate

    b = simulate("mobitagbot-prevalent", seed=seed, **overrides)
    reads = resolve_antenna_positions(b.reads, b.poses, b.survey)
    m = get_method("default")
    for tag in list(reads.by_tag())[:n_tags]:
        va = m.virtual_antennas(tag)
        prob = m.problem(va, tag, None)
        yield va, prob, m._long_problem(va, prob)


def test_predicted_var_is_the_numpy_quadratic_form():
    """cᵀ Σ c in numpy: c the linearised influence of each virtual antenna's phase on x (x
    and depth fitted, H⁻¹ of the pairs), Σ_ij = s_i s_j ρ(lag, same row?) within one
    antenna, 0 across antennas, s_i² on the diagonal."""
    for va, short, long in _problems(3, seed=4, environment="matched"):
        xyz = va.xyz_m.mean(axis=0) + np.array([0.01, 1.0, 0.05])
        scale, corr = va_covariance(short, va, xyz)
        rows = np.repeat(np.arange(short.n_rows), np.diff(short.row_start))
        ant = np.asarray(va.row_antenna)[rows]
        lag = np.minimum((np.abs(va.path_m[:, None] - va.path_m[None, :]) / LAG_BIN_M
                          ).astype(int), corr.shape[1] - 1)
        rho = np.where(rows[:, None] == rows[None, :], corr[0][lag], corr[1][lag])
        cov = np.where(ant[:, None] == ant[None, :], rho, 0.0) * np.outer(scale, scale)
        np.fill_diagonal(cov, scale ** 2)
        got = predicted_var_x([short, long], va, xyz, (scale, corr))
        for prob, value in zip((short, long), got, strict=True):
            ps = prob.pairs
            v = xyz[None, :] - prob.ant_xyz_m
            u = v / np.maximum(np.linalg.norm(v, axis=1), 1e-6)[:, None]
            G = prob.k_rad_m[ps.b, None] * u[ps.b] - prob.k_rad_m[ps.a, None] * u[ps.a]
            e = np.r_[0.0, xyz[1:] - prob.ant_xyz_m[:, 1:].mean(axis=0)]
            e /= np.linalg.norm(e)
            g = np.stack([G[:, 0], G @ e], axis=1)
            Hi = np.linalg.inv((g * ps.weight[:, None]).T @ g)
            a = ps.weight * (g @ Hi[:, 0])
            c = np.bincount(ps.b, a, len(va)) - np.bincount(ps.a, a, len(va))
            for r in range(short.n_rows):  # every pair lies in one row: offsets cancel
                assert abs(c[short.row_start[r]:short.row_start[r + 1]].sum()) < 1e-9
            assert value == pytest.approx(float(c @ cov @ c), rel=1e-9)


def test_residual_scale_follows_the_bands_of_u():
    """Each virtual antenna's scale is its |u| band's rms residual."""
    from tagorder.localize.baseline import _va_residuals

    for va, short, _ in _problems(2, seed=5, environment="matched"):
        xyz = va.xyz_m.mean(axis=0) + np.array([0.0, 1.0, 0.05])
        scale, _ = va_covariance(short, va, xyz)
        e = _va_residuals(short.ant_xyz_m, short.k_rad_m, short.theta_rad,
                          short.row_start.astype(np.int64), xyz)
        v = xyz[None, :] - short.ant_xyz_m
        band = np.digitize(np.abs(v[:, 0]) / np.linalg.norm(v, axis=1), U_EDGES) - 1
        for b in np.unique(band):
            m = band == b
            if m.sum() >= 8:
                assert np.allclose(scale[m], np.sqrt(np.mean(e[m] ** 2)))


def _errors(preset: str, seeds, options, **overrides):
    from tagorder.pipeline import locate_bundle
    from tagorder.sim import simulate

    out = []
    for s in seeds:
        b = simulate(preset, seed=s, **overrides)
        tx = {str(e).upper(): p[0] for e, p in zip(b.truth.epc, b.truth.xyz_m, strict=True)}
        res = locate_bundle(b, "default", options=options)
        out.append((b, res, tx))
    return out


def test_predicted_var_is_the_spread_in_white_noise():
    """Where the error is white (no multipath, 0.3 rad per read, MobiTagbot's continuous
    reader), the predicted variance of both placements is the observed one (measured
    ratios 0.87 and 0.69 over 10 scenes since session 10's variogram fix, 1.00 and 0.87
    before; checked within a factor of 2 on 6)."""
    runs = _errors("mobitagbot-prevalent", range(6), None, multipath=False,
                   phase_noise_rad=0.3, phase_noise_max_rad=0.3, shadowing=False,
                   environment="low", spacing_min_m=0.05, spacing_max_m=0.08)
    for key in ("short", "long"):
        e2, pv = [], []
        for _, res, tx in runs:
            for t in res.tags:
                place = t.info if t.info["baseline"] == key else t.info[key]
                e2.append((place["x_m"] - tx[t.epc.upper()]) ** 2)
                pv.append(t.info[f"var_{key}_m2"])
        ratio = float(np.mean(e2) / np.mean(pv))
        assert 0.5 < ratio < 2.0, (key, ratio)


def test_white_noise_surveys_take_the_long_pairs_and_order_better():
    """A noisier copy of MobiTagbot's prevalent room (0.5 rad per read, 1-3 cm): every
    survey takes the long pairs, which order better than the short ones (20 scenes:
    1.00 against 0.81 exact)."""
    kw = dict(phase_noise_rad=0.5, phase_noise_max_rad=1.5, spacing_min_m=0.01,
              spacing_max_m=0.03)
    from tagorder.score import score_result

    adaptive = _errors("mobitagbot-prevalent", range(4), None, **kw)
    short = _errors("mobitagbot-prevalent", range(4), {"baseline": "short"}, **kw)
    ex = {"adaptive": [], "short": []}
    for name, runs in (("adaptive", adaptive), ("short", short)):
        for b, res, _ in runs:
            ex[name].append(score_result(res.to_json(), b.truth).exact)
    for _, res, _ in adaptive:
        assert all(t.info["baseline"] == "long" for t in res.tags)
        k, m, p = res.tags[0].info["baseline_test"]
        assert p < 0.05 and k > m / 2
        for t in res.tags:  # the short placement is kept, the long σ never below it,
            # nor below the placements' disagreement less the survey's common shift
            assert t.info["sigma_x_m"] >= t.info["short"]["sigma_x_m"]
            assert t.info["sigma_x_m"] >= abs(t.x_m - t.info["short"]["x_m"]
                                              - t.info["shift_x_m"])
    assert np.mean(ex["adaptive"]) >= np.mean(ex["short"]) + 0.08, ex


def test_stop_and_go_tag_pattern_room_keeps_the_short_pairs():
    """The room matched to the real recordings at their geometry (stop-and-go, 8
    channels): the survey keeps the short pairs, so its result is ``baseline='short'``'s."""
    adaptive = _errors("adarf-d2", range(4), None, environment="matched")
    short = _errors("adarf-d2", range(4), {"baseline": "short"}, environment="matched")
    for (_, ra, _), (_, rs, _) in zip(adaptive, short, strict=True):
        assert all(t.info["baseline"] == "short" for t in ra.tags)
        assert [(t.epc, t.x_m, t.confidence) for t in ra.tags] == \
            [(t.epc, t.x_m, t.confidence) for t in rs.tags]


def test_baseline_options_are_checked():
    from tagorder.localize.default import DefaultLocalizer

    with pytest.raises(ValueError, match="baseline must be"):
        DefaultLocalizer(baseline="medium")
    for bad in ([], [0.02, 0.003], [0.02, float("nan")], [float("inf")]):
        with pytest.raises(ValueError, match="long_gaps_m"):
            DefaultLocalizer(long_gaps_m=bad)
    short = DefaultLocalizer(baseline="short")
    assert short.baseline == "short"


def test_streamed_survey_takes_the_same_baseline(tmp_path):
    """The choice is made in the whole-survey phase from each tag's diagnostics, so two
    stream workers give the in-memory result, long pairs and all."""
    from tagorder.io import load_bundle, write_bundle
    from tagorder.pipeline import locate_bundle
    from tagorder.sim import simulate
    from tagorder.stream import locate_stream

    b = simulate("mobitagbot-prevalent", seed=1, n_tags=10, phase_noise_rad=0.5,
                 phase_noise_max_rad=1.5, spacing_min_m=0.01, spacing_max_m=0.03)
    root = write_bundle(b, tmp_path / "b", reads_format="parquet")
    ref = locate_bundle(load_bundle(root), "default")
    got = locate_stream(root, "default", workers=2, batch_tags=3)
    assert got.to_json() == ref.to_json()
    assert all(t.info["baseline"] == "long" for t in got.tags)
    assert [t.info["sigma_x_m"] for t in got.tags] == [t.info["sigma_x_m"] for t in ref.tags]


def test_forced_long_baseline_and_take_long_once():
    """``baseline='long'`` gives every tag its long placement, the short one kept in
    ``info["short"]``; taking it again changes nothing."""
    from tagorder.localize.default import take_long
    from tagorder.pipeline import locate_bundle
    from tagorder.sim import simulate

    b = simulate("adarf-d2", seed=2, environment="matched")
    short = {t.epc: t for t in locate_bundle(b, "default", options={"baseline": "short"}).tags}
    long = locate_bundle(b, "default", options={"baseline": "long"}).tags
    assert long and all(t.info["baseline"] == "long" for t in long)
    for t in long:
        assert t.info["short"]["x_m"] == short[t.epc].x_m
        assert t.x_m == t.info["long"]["x_m"] and t.order_key == t.x_m
        before = (t.x_m, t.info["sigma_x_m"], dict(t.info["short"]))
        take_long(t)
        assert (t.x_m, t.info["sigma_x_m"], t.info["short"]) == before
    assert any(t.x_m != short[t.epc].x_m for t in long)


def _est(epc: str, x_short: float, x_long: float, sigma_short: float, sigma_own: float):
    from tagorder.model.result import TagEstimate

    info = {"x_m": x_short, "y_m": 1.0, "z_m": 0.3, "peak": 0.9, "sigma_x_m": sigma_short,
            "baseline": "short",
            "long": {"x_m": x_long, "y_m": 1.0, "z_m": 0.3, "peak": 0.8,
                     "sigma_x_m": sigma_own, "sigma_own_x_m": sigma_own}}
    return TagEstimate(epc, x_short, 1.0, 0.3, order_key=x_short, confidence=0.9, info=info)


def test_long_sigma_counts_the_disagreement_but_not_the_surveys_common_shift():
    """The long placement's σ: its own σ (never below the short one's) in quadrature with
    its disagreement with the short placement, less the survey's median shift, which moves
    no tag against its neighbours."""
    from tagorder.localize.default import long_sigma, take_long

    shift = -0.015  # every long placement 1.5 cm left of the short one ...
    ests = [_est(f"T{i}", 0.1 * i, 0.1 * i + shift, 0.004, 0.005) for i in range(6)]
    ests.append(_est("odd", 0.7, 0.7 + shift + 0.012, 0.004, 0.005))  # ... but one 1.2 cm more
    long_sigma(ests)
    for e in ests[:6]:
        assert e.info["long"]["sigma_x_m"] == pytest.approx(0.005)
        assert e.info["long"]["shift_x_m"] == pytest.approx(shift)
    assert ests[6].info["long"]["sigma_x_m"] == pytest.approx(np.hypot(0.005, 0.012))
    # taken, the placement carries that σ; the short one is kept
    for e in ests:
        take_long(e)
    assert ests[6].info["sigma_x_m"] == pytest.approx(np.hypot(0.005, 0.012))
    assert ests[6].info["short"]["x_m"] == 0.7 and ests[6].x_m == pytest.approx(0.697)
    assert ests[0].info["sigma_x_m"] == pytest.approx(0.005)
    # run again after the placements moved: the taken ones follow (σ and shift)
    for e in ests[:4]:
        e.info["long"]["x_m"] += 0.01
    long_sigma(ests)
    assert ests[0].info["shift_x_m"] == ests[0].info["long"]["shift_x_m"]
    assert ests[0].info["shift_x_m"] == pytest.approx(shift + 0.01)
    assert ests[5].info["sigma_x_m"] == pytest.approx(np.hypot(0.005, 0.01))
    # fewer than MIN_SHIFT_TAGS tags: no shift taken out (the median would be the tag's own
    # disagreement), so a lone tag keeps its whole disagreement
    from tagorder.localize.default import MIN_SHIFT_TAGS

    few = [_est(f"F{i}", 0.1 * i, 0.1 * i + shift, 0.004, 0.005)
           for i in range(MIN_SHIFT_TAGS - 1)]
    long_sigma(few)
    assert all(e.info["long"]["sigma_x_m"] == pytest.approx(np.hypot(0.005, shift))
               and e.info["long"]["shift_x_m"] == 0.0 for e in few)
    # tags without a long placement, or with one not made by the method: untouched
    import copy

    lone = [_est("x", 0.1, 0.1, 0.004, 0.005), _est("y", 0.2, 0.25, 0.004, 0.005)]
    del lone[0].info["long"]
    del lone[1].info["long"]["sigma_own_x_m"]
    before = copy.deepcopy([e.info for e in lone])
    long_sigma(lone)
    assert [e.info for e in lone] == before


def test_variogram_of_white_residuals_shows_no_correlation():
    """Residuals that are white phase noise (0.5 rad) at the true position: the error
    model's correlation is ~0 at every lag. (Wrapping the difference of the *scaled*
    residuals at ±π, as session 9 did, gave +0.08 here.)"""
    from dataclasses import replace

    rng = np.random.default_rng(0)
    got = []
    for va, short, _ in _problems(6, seed=6, environment="matched"):
        xyz = va.xyz_m.mean(axis=0) + np.array([0.0, 1.0, 0.05])
        d = np.linalg.norm(short.ant_xyz_m - xyz[None, :], axis=1)
        theta = np.angle(np.exp(1j * (short.k_rad_m * d + rng.normal(0, 0.5, len(d))
                                      + rng.uniform(0, 2 * np.pi))))
        scale, corr = va_covariance(replace(short, theta_rad=theta), va, xyz)
        assert np.all((scale > 0.3) & (scale < 0.7))
        got.append(corr[:, 1:].mean(axis=1))
    # one tag's bins are noisy (a row's virtual antennas are ~15 cm apart): the mean of 6
    # tags, one row and two rows (measured -0.006 here; the wrap of scaled values: +0.067)
    assert abs(float(np.mean(got))) < 0.03, got


def test_a_large_survey_samples_its_predictions(tmp_path):
    """Every tag of a survey of up to SAMPLE_TAGS (or of unknown size) computes the
    baseline predictions; of a larger one, a hash-chosen ~SAMPLE_TAGS, the same whatever
    the EPC's case, and the same tags when the survey is streamed to two workers."""
    from tagorder.io import load_bundle, write_bundle
    from tagorder.localize.baseline import SAMPLE_TAGS, in_sample
    from tagorder.pipeline import locate_bundle
    from tagorder.sim import simulate
    from tagorder.stream import locate_stream

    rng = np.random.default_rng(1)
    epcs = [f"{int(v):024X}" for v in rng.integers(0, 2**63, 10_000)]
    assert all(in_sample(e, None) and in_sample(e, SAMPLE_TAGS) for e in epcs[:300])
    picked = [e for e in epcs if in_sample(e, len(epcs))]
    assert 0.8 * SAMPLE_TAGS < len(picked) < 1.2 * SAMPLE_TAGS
    assert picked == [e for e in epcs if in_sample(e.lower(), len(epcs))]
    # a 10-tag survey sampled down to ~4 (the method's sample_tags option): only those
    # carry predictions, the test counts only them, and streaming samples the same tags
    b = simulate("mobitagbot-prevalent", seed=1, n_tags=10)
    chosen = {e for e in map(str, b.reads.epcs) if in_sample(e, 10, sample=4)}
    assert 0 < len(chosen) < 10
    root = write_bundle(b, tmp_path / "b", reads_format="parquet")
    opts = {"sample_tags": 4}
    res = locate_bundle(load_bundle(root), "default", options=opts)
    assert {t.epc for t in res.tags if "var_long_m2" in t.info} == chosen
    assert all(t.info["baseline_test"][1] <= len(chosen) for t in res.tags)
    got = locate_stream(root, "default", options=opts, workers=2, batch_tags=3)
    assert got.to_json() == res.to_json()
    assert [t.info.get("var_long_m2") for t in got.tags] == \
        [t.info.get("var_long_m2") for t in res.tags]
    with pytest.raises(ValueError, match="sample_tags"):
        locate_bundle(b, "default", options={"sample_tags": 0})
