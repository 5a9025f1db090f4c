"""The default method's baseline choice (``tagorder.localize.baseline``): the split-half
risk estimate, and what the survey-level choice does in rooms of both kinds."""

from __future__ import annotations

import numpy as np
import pytest

from tagorder.localize.baseline import split_risk, split_rows, sub_array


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


def test_white_noise_surveys_take_the_long_pairs_and_order_better():
    """A noisier copy of MobiTagbot's prevalent room (0.5 rad per read, 1-3 cm): every
    survey takes the long pairs, which order better than the short ones (the bench's
    20 scenes: 0.995 against 0.808 exact; 4 here)."""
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
        risk, n = res.tags[0].info["baseline_test"]
        assert risk < 0 and n == len(res.tags)
        for t in res.tags:  # the short placement is kept, the long σ never below it,
            # nor below the placements' disagreement less the survey's common shift
            assert t.info["sigma_x_m"] >= t.info["short"]["sigma_x_m"]
            assert t.info["sigma_x_m"] >= abs(t.x_m - t.info["short"]["x_m"]
                                              - t.info["shift_x_m"])
    assert np.mean(ex["adaptive"]) >= np.mean(ex["short"]) + 0.08, ex


def test_stop_and_go_tag_pattern_room_keeps_the_short_pairs():
    """The room matched to the real recordings at their geometry (stop-and-go, 8
    channels): the survey keeps the short pairs, so its result is ``baseline='short'``'s.
    One pass (``shared_depth_m=0``): item 12's shared depth is a median over the short,
    long and coherent depths, so with the long pairs never made it can differ."""
    one = {"shared_depth_m": 0}
    adaptive = _errors("adarf-d2", range(4), one, environment="matched")
    short = _errors("adarf-d2", range(4), dict(one, baseline="short"), environment="matched")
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
    from streamcheck import streamed_and_in_memory
    from tagorder.sim import simulate

    b = simulate("mobitagbot-prevalent", seed=1, n_tags=10, phase_noise_rad=0.5,
                 phase_noise_max_rad=1.5, spacing_min_m=0.01, spacing_max_m=0.03)
    got, ref = streamed_and_in_memory(b, tmp_path, batch_tags=3)
    assert all(t.info["baseline"] == "long" for t in got.tags)
    assert [t.info["sigma_x_m"] for t in got.tags] == [t.info["sigma_x_m"] for t in ref.tags]


def test_forced_long_baseline_and_take_long_once():
    """``baseline='long'`` gives every tag its long placement, the short one kept in
    ``info["short"]``; taking it again changes nothing."""
    from tagorder.localize.default import take_long
    from tagorder.pipeline import locate_bundle
    from tagorder.sim import simulate

    b = simulate("adarf-d2", seed=2, environment="matched")
    # one pass: item 12's shared depth depends on which placements the tags have
    one = {"shared_depth_m": 0}
    short = {t.epc: t for t in locate_bundle(b, "default",
                                             options=dict(one, baseline="short")).tags}
    long = locate_bundle(b, "default", options=dict(one, baseline="long")).tags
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


def test_a_large_survey_splits_a_sample_of_its_tags(tmp_path):
    """Every tag of a survey of up to SAMPLE_TAGS (or of unknown size) is split for the
    risk estimate; of a larger one, a hash-chosen ~SAMPLE_TAGS, the same whatever the
    EPC's case, and the same tags when the survey is streamed to two workers."""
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
    # are split, the estimate counts only them, and streaming samples the same tags
    b = simulate("mobitagbot-prevalent", seed=1, n_tags=10)
    chosen = {e for e in map(str, b.reads.epcs) if in_sample(e, 10, sample=4)}
    assert 0 < len(chosen) < 10
    root = write_bundle(b, tmp_path / "b", reads_format="parquet")
    opts = {"sample_tags": 4}
    res = locate_bundle(load_bundle(root), "default", options=opts)
    assert {t.epc for t in res.tags if "split_x_m" in t.info} == chosen
    assert all(t.info["baseline_test"][1] == len(chosen) for t in res.tags)
    got = locate_stream(root, "default", options=opts, workers=2, batch_tags=3)
    assert got.to_json() == res.to_json()
    assert [t.info.get("split_x_m") for t in got.tags] == \
        [t.info.get("split_x_m") for t in res.tags]
    with pytest.raises(ValueError, match="sample_tags"):
        locate_bundle(b, "default", options={"sample_tags": 0})


def test_split_rows_alternate_each_antennas_channels_and_sub_array_keeps_them():
    """The halves take alternate channels of every antenna; a half's virtual antennas are
    exactly those rows' (renumbered), and its problem's phases are the full one's
    restricted to them."""
    from tagorder.localize.registry import get_method

    m = get_method("default")
    for va, short, _ in _problems(3, seed=3, environment="matched"):
        halves = split_rows(va)
        assert halves is not None
        a, b = halves
        assert len(a) + len(b) == len(va.row_start) - 1 and not set(a) & set(b)
        for ant in np.unique(va.row_antenna):
            rows = np.flatnonzero(np.asarray(va.row_antenna) == ant)
            by_f = rows[np.argsort(np.asarray(va.row_freq_hz)[rows])]
            assert set(by_f[0::2]) <= set(a) and set(by_f[1::2]) <= set(b)
        for rows in (a, b):
            half = sub_array(va, rows)
            take = np.concatenate([np.arange(va.row_start[r], va.row_start[r + 1])
                                   for r in rows])
            assert np.array_equal(half.phasor, va.phasor[take])
            assert np.array_equal(half.path_m, va.path_m[take])
            assert np.array_equal(half.row_freq_hz, np.asarray(va.row_freq_hz)[rows])
            assert np.array_equal(np.diff(half.row_start),
                                  np.diff(va.row_start)[rows])
            assert np.array_equal(half.row, np.repeat(np.arange(len(rows)),
                                                      np.diff(half.row_start)))
            prob = m.problem(half, None, None)
            assert np.array_equal(prob.theta_rad, short.theta_rad[take])
    # one channel per antenna: nothing to split
    va = next(v for v, _, _ in _problems(1, seed=3))
    one = sub_array(va, np.array([0]))
    assert split_rows(one) is None


def test_split_risk_estimates_the_excess_risk_without_bias():
    """Simulated placements with known errors: the short one white (σ_S), the long one a
    tag-specific bias (b) plus white noise correlated with the short one's; each half twice
    the full set's variance, the full placement their mean. The estimate is the true
    E[L²] − E[S²], whatever its sign, and ignores tags with a missing value."""
    rng = np.random.default_rng(7)
    n = 200_000
    for sigma_s, sigma_l, bias, rho in [(0.01, 0.004, 0.0, 0.3), (0.004, 0.002, 0.01, 0.5),
                                         (0.006, 0.003, 0.004, 0.0)]:
        cov = 2 * np.array([[sigma_s ** 2, rho * sigma_s * sigma_l],
                            [rho * sigma_s * sigma_l, sigma_l ** 2]])
        ha = rng.multivariate_normal([0, 0], cov, n)  # half A: (S, L) white errors
        hb = rng.multivariate_normal([0, 0], cov, n)
        b = rng.normal(0.0, bias, n) if bias else np.zeros(n)  # the long pairs' bias
        shift = 0.003  # a common shift of every long placement: taken out
        xs = (ha[:, 0] + hb[:, 0]) / 2
        xl = (ha[:, 1] + hb[:, 1]) / 2 + b + shift
        halves = np.stack([ha[:, 0], hb[:, 0], ha[:, 1] + b + shift, hb[:, 1] + b + shift], 1)
        risk, m = split_risk(xs, xl, halves, shift_m=shift)
        true = bias ** 2 + sigma_l ** 2 - sigma_s ** 2
        assert m == n
        assert risk == pytest.approx(true, abs=0.03 * max(sigma_s, bias) ** 2), (risk, true)
    xs = np.array([0.1, 0.2, np.nan])
    risk, m = split_risk(xs, xs, np.array([[0.1, 0.1, 0.1, 0.1], [0.2, 0.2, 0.2, np.nan],
                                           [0.3, 0.3, 0.3, 0.3]]), shift_m=0.0)
    assert (risk, m) == (0.0, 1)
    risk, m = split_risk(np.array([]), np.array([]), np.zeros((0, 4)), shift_m=0.0)
    assert m == 0 and np.isnan(risk)


def test_split_halves_measure_the_white_error_of_both_placements():
    """Where the error is white (no multipath, 0.3 rad per read, MobiTagbot's continuous
    reader), (S_A − S_B)²/4 and (L_A − L_B)²/4 estimate the variance of each placement
    about the survey's common shift: observed/estimated 1.38 and 1.27 over these 6 scenes
    (the rest is error both halves share: the robot's wobble and the like). The bounds
    fail for a half-difference scaled by 1/2 or 1/8 instead of 1/4 (ratios ~0.7, ~2.7)."""
    runs = _errors("mobitagbot-prevalent", range(6), None, multipath=False,
                   phase_noise_rad=0.3, phase_noise_max_rad=0.3, shadowing=False,
                   environment="low", spacing_min_m=0.05, spacing_max_m=0.08)
    for col, key in ((0, "short"), (2, "long")):
        e2, est = [], []
        for _, res, tx in runs:
            place = [t.info if t.info["baseline"] == key else t.info[key] for t in res.tags]
            err = np.array([p["x_m"] - tx[t.epc.upper()] for p, t in zip(place, res.tags,
                                                                         strict=True)])
            e2 += list((err - np.median(err)) ** 2)
            h = np.array([t.info["split_x_m"] for t in res.tags])
            est += list((h[:, col] - h[:, col + 1]) ** 2 / 4)
        ratio = float(np.mean(e2) / np.mean(est))
        assert 0.9 < ratio < 1.8, (key, ratio)


def test_choose_baseline_follows_the_sign_of_the_estimate():
    """Negative estimated excess risk: every tag with a long placement takes it; positive,
    fewer than MIN_SHIFT_TAGS split tags, or none: every tag keeps its short one."""
    from tagorder.localize.default import MIN_SHIFT_TAGS, choose_baseline, long_sigma

    def survey(noise_m: float, bias_m: float, split: int = 12):
        rng = np.random.default_rng(3)
        ests = []
        for i in range(12):
            h = rng.normal(0, noise_m, 2)  # the short halves: noisy
            b = rng.normal(0, bias_m)  # the long pairs: a bias both halves share
            e = _est(f"T{i}", 0.05 * i + h.mean(), 0.05 * i + b, 0.004, 0.005)
            if i < split:
                e.info["split_x_m"] = [0.05 * i + h[0], 0.05 * i + h[1], 0.05 * i + b,
                                       0.05 * i + b]
            ests.append(e)
        long_sigma(ests)
        choose_baseline(ests)
        return ests

    noisy = survey(0.01, 0.001)
    assert all(e.info["baseline"] == "long" for e in noisy)
    assert noisy[0].info["baseline_test"][0] < 0 and noisy[0].info["baseline_test"][1] == 12
    biased = survey(0.001, 0.01)
    assert all(e.info["baseline"] == "short" for e in biased)
    assert biased[0].info["baseline_test"][0] > 0
    # the same noisy survey with only MIN_SHIFT_TAGS split tags switches, with one fewer
    # it does not: a tag or two's estimate, however negative, must not switch a survey
    enough = survey(0.01, 0.001, split=MIN_SHIFT_TAGS)
    assert enough[0].info["baseline_test"][1] == MIN_SHIFT_TAGS
    assert all(e.info["baseline"] == "long" for e in enough)
    few = survey(0.01, 0.001, split=MIN_SHIFT_TAGS - 1)
    assert few[0].info["baseline_test"][1] == MIN_SHIFT_TAGS - 1
    assert few[0].info["baseline_test"][0] < 0
    assert all(e.info["baseline"] == "short" for e in few)
    bare = [_est(f"U{i}", 0.05 * i, 0.05 * i + 0.01, 0.004, 0.005) for i in range(6)]
    choose_baseline(bare)
    assert all(e.info["baseline"] == "short" for e in bare)
    assert bare[0].info["baseline_test"][1] == 0


def test_a_split_tag_is_never_surer_than_its_halves_agree():
    """A shelf 0.4 m from the reader in the matched room (lobes the halves disagree on):
    every split tag's σ is at least half its halves' disagreement for the placement it
    took, and the floor binds on some tags (it halved the false alarms on 10 clean shelves
    there, 35 -> 18, and left the misplaced books found at 3-6 cm as they were; dev
    script, session 11)."""
    from tagorder.pipeline import locate_bundle
    from tagorder.sim import simulate

    b = simulate("mobitagbot-prevalent", seed=0, environment="matched", shelf_distance_m=0.4)
    res = locate_bundle(b, "default")
    bound = 0
    for t in res.tags:
        s_a, s_b, l_a, l_b = t.info["split_x_m"]
        half = abs(s_a - s_b) / 2 if t.info["baseline"] == "short" else abs(l_a - l_b) / 2
        assert t.info["sigma_x_m"] >= half - 1e-12
        short = t.info.get("short", t.info)
        bound += short["sigma_x_m"] == abs(s_a - s_b) / 2
    assert bound >= 2


def test_split_risk_takes_the_larger_of_the_halves_and_the_white_sigma():
    """Halves that agree (n_S = 0: a wrong lobe both halves share) leave the short
    placement's white σ to stand for its variance: the estimate is mean(d² − 2σ² + 2c);
    a σ below the halves' spread changes nothing, and a non-finite σ leaves n_S alone."""
    xs = np.array([0.10, 0.20, 0.30])
    xl = xs + np.array([0.03, -0.02, 0.01])
    agree = np.stack([xs, xs, xl, xl], axis=1)
    d2 = float(np.mean((xl - xs) ** 2))
    risk, n = split_risk(xs, xl, agree, shift_m=0.0)
    assert n == 3 and risk == pytest.approx(d2)
    sig = np.full(3, 0.05)
    risk, _ = split_risk(xs, xl, agree, shift_m=0.0, sigma_short_m=sig)
    assert risk == pytest.approx(d2 - 2 * 0.05 ** 2) and risk < 0
    spread = np.stack([xs - 0.04, xs + 0.04, xl, xl], axis=1)  # n_S = 0.04²
    base, _ = split_risk(xs, xl, spread, shift_m=0.0)
    assert base == pytest.approx(d2 - 2 * 0.04 ** 2)
    small, _ = split_risk(xs, xl, spread, shift_m=0.0, sigma_short_m=np.full(3, 0.01))
    assert small == pytest.approx(base)
    odd, _ = split_risk(xs, xl, agree, shift_m=0.0,
                        sigma_short_m=np.array([np.inf, np.nan, 0.05]))
    assert odd == pytest.approx(d2 - 2 * 0.05 ** 2 / 3)
