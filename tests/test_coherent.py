"""``default``'s coherent regime (session 15): a survey whose per-row coherent image fits to
near-white residuals takes every tag's coherent placement (``COHERENT_PEAK``)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from tagorder import sim
from tagorder.localize import get_method
from tagorder.localize.default import (
    COHERENT_MAX_TAGS,
    COHERENT_PEAK,
    MIN_SHIFT_TAGS,
    choose_coherent,
)
from tagorder.model import TagEstimate
from tagorder.pipeline import locate_bundle
from tagorder.score import score_result

SPARSE_CART = {"speed_m_s": 0.3, "read_miss_prob": 0.7}


def _survey(fits: list[float], *, searched: bool = True) -> list[TagEstimate]:
    """Tags 10 cm apart on their pairs' placement (σ 1 cm), each with a coherent
    placement 2 cm further on (σ 0.5 cm) whose fit is ``fits[i]``; the last tag 1 cm
    further still."""
    out = []
    for i, fit in enumerate(fits):
        x = 0.1 * i
        dx = 0.02 + (0.01 if i == len(fits) - 1 else 0.0)
        info = {"x_m": x, "y_m": 1.0, "z_m": 0.5, "sigma_x_m": 0.01, "peak": 0.9,
                "baseline": "short", "pairs": 100, "sigma_white_x_m": 0.002}
        if searched:
            info["rows"] = {"x_m": x + dx, "y_m": 1.0, "z_m": 0.5, "peak": fit, "fit": fit,
                            "sharpness": 0.5, "residual_rad": 0.1, "sigma_x_m": 0.005,
                            "sigma_own_x_m": 0.02 if i == 0 else 0.01}
        out.append(TagEstimate(f"T{i}", x, 1.0, 0.5, x, confidence=0.9, info=info))
    return out


def test_a_white_survey_takes_the_coherent_placements() -> None:
    ests = _survey([0.99] * 6)
    choose_coherent(ests)
    assert all(e.info["baseline"] == "rows" for e in ests)
    assert [e.x_m for e in ests] == pytest.approx([0.1 * i + 0.02 for i in range(5)] + [0.53])
    # σ: the larger own σ in quadrature with the disagreement less the common 2 cm shift
    assert ests[0].info["sigma_x_m"] == pytest.approx(0.02)  # its own, the larger
    assert ests[1].info["sigma_x_m"] == pytest.approx(0.01)  # the pairs', the larger
    assert ests[-1].info["sigma_x_m"] == pytest.approx(math.hypot(0.01, 0.01))
    assert ests[-1].info["pairs_placement"]["x_m"] == pytest.approx(0.5)
    assert ests[-1].info["pairs_placement"]["pairs"] == 100
    assert "pairs" not in ests[-1].info and "sigma_white_x_m" not in ests[-1].info
    assert ests[0].info["coherent_test"] == (pytest.approx(0.99), 6)
    before = [(e.x_m, e.info["sigma_x_m"]) for e in ests]
    choose_coherent(ests)  # idempotent
    assert [(e.x_m, e.info["sigma_x_m"]) for e in ests] == before


def test_a_survey_below_the_line_or_too_small_keeps_its_pairs() -> None:
    low = _survey([0.99, 0.99, 0.9, 0.9, 0.9, 0.99])  # median 0.945
    choose_coherent(low)
    assert all(e.info["baseline"] == "short" and e.x_m == pytest.approx(0.1 * i)
               for i, e in enumerate(low))
    assert low[0].info["coherent_test"][0] == pytest.approx(0.945)
    few = _survey([0.99] * (MIN_SHIFT_TAGS - 1))
    choose_coherent(few)
    assert all(e.info["baseline"] == "short" and "coherent_test" not in e.info for e in few)
    # only tags with a coherent placement count
    part = _survey([0.99] * 4, searched=True) + _survey([0.5] * 3, searched=False)
    choose_coherent(part)
    assert all("coherent_test" not in e.info for e in part)


def test_take_long_leaves_a_coherent_placement_alone() -> None:
    from tagorder.localize.default import take_long

    ests = _survey([0.99] * 5)
    for e in ests:
        e.info["long"] = {"x_m": e.x_m + 0.05, "y_m": 1.0, "z_m": 0.5, "peak": 0.9}
    choose_coherent(ests)
    x = [e.x_m for e in ests]
    for e in ests:
        take_long(e)
    assert [e.x_m for e in ests] == x and all(e.info["baseline"] == "rows" for e in ests)


def test_coherent_peak_option_is_checked() -> None:
    assert get_method("default").coherent_peak == COHERENT_PEAK
    assert get_method("default", coherent_peak=1).coherent_peak == 1.0
    assert get_method("default", coherent_peak=np.float32(0.9)).coherent_peak == \
        pytest.approx(0.9)
    for bad in ("0.9", True, np.bool_(True), 1.5, -0.1, float("nan")):
        with pytest.raises(ValueError, match="coherent_peak"):
            get_method("default", coherent_peak=bad)


def _exact(preset: str, seeds: range, opts: dict, **overrides) -> float:
    hit = n = 0
    for seed in seeds:
        b = sim.simulate(preset, seed=seed, **overrides)
        sc = score_result(locate_bundle(b, "default", options=opts).to_json(), b.truth)
        hit += sc.exact * sc.n_tags
        n += sc.n_tags
    return hit / n


def test_sparse_cart_orders_better_coherently() -> None:
    """STPP's home ground at a third of the read rate, 6 scenes (seeds 300-305, neither
    the bench's nor the dev sweep's): the coherent regime orders at least 0.15 more of the
    tags exactly than the pairs alone (dev seeds 100-119: 0.745 -> 0.993), and every
    survey takes it. Item 13's read-centre check is off in both (it also mends many of
    the pairs' far lobes there: item 9's effect is measured alone)."""
    on = _exact("stpp-home", range(300, 306), {"centre_check": False}, **SPARSE_CART)
    off = _exact("stpp-home", range(300, 306), {"coherent_peak": 1.0, "centre_check": False},
                 **SPARSE_CART)
    assert on >= 0.9 and on - off >= 0.15, (on, off)
    res = locate_bundle(sim.simulate("stpp-home", seed=300, **SPARSE_CART), "default")
    assert all(t.info["baseline"] == "rows" for t in res.tags)
    assert res.tags[0].info["coherent_test"][0] >= COHERENT_PEAK
    forced = locate_bundle(sim.simulate("stpp-home", seed=300, **SPARSE_CART), "default",
                           options={"baseline": "short"})
    assert all(t.info["baseline"] == "short" and "rows" not in t.info for t in forced.tags)


def test_the_matched_room_keeps_its_pairs_and_its_placements() -> None:
    """In the matched room (the real recordings' statistics) the coherent image fits far
    from white: no survey switches, and every placement is the pairs' own."""
    for seed in (300, 301):
        b = sim.simulate("mobitagbot-prevalent", seed=seed, environment="matched",
                         spacing_min_m=0.01, spacing_max_m=0.03)
        on = locate_bundle(b, "default")
        off = locate_bundle(b, "default", options={"coherent_peak": 1.0})
        assert on.tags[0].info["coherent_test"][0] < COHERENT_PEAK
        assert [t.x_m for t in on.tags] == [t.x_m for t in off.tags]
        assert not any(t.info["baseline"] == "rows" for t in on.tags)


def test_a_large_survey_is_not_searched_coherently() -> None:
    """Beyond COHERENT_MAX_TAGS tags (the aisle's speed), or where the survey's size is
    unknown, no tag gets a coherent candidate."""
    from tagorder.localize import Context
    from tagorder.pipeline import prepare, search_region

    b = sim.simulate("stpp-home", seed=300, **SPARSE_CART)
    work, _ = prepare(b)
    xyz = work.reads.antenna_xyz_m
    region = search_region(work.survey, work.poses, xyz)
    tags = list(work.reads.by_tag())
    m = get_method("default")
    big = Context(work.survey, work.poses, region, n_tags=COHERENT_MAX_TAGS + 1)
    est, _ = m.locate(tags, big)
    assert not any("rows" in e.info or e.info["baseline"] == "rows" for e in est)
    est, _ = m.locate(tags, Context(work.survey, work.poses, region))
    assert not any("rows" in e.info for e in est)
    small = Context(work.survey, work.poses, region, n_tags=len(tags))
    est, _ = m.locate(tags, small)
    assert all(e.info["baseline"] == "rows" for e in est)


def test_streamed_survey_takes_the_same_coherent_verdict(tmp_path) -> None:
    from streamcheck import streamed_and_in_memory

    b = sim.simulate("stpp-home", seed=301, **SPARSE_CART)
    got, _ = streamed_and_in_memory(b, tmp_path, batch_tags=4)
    assert np.all([t.info["baseline"] == "rows" for t in got.tags])


def test_a_tracker_locates_each_tag_as_a_survey_of_one() -> None:
    """The known-track tracker places tag by tag: its context says one tag, so no tag pays
    for a coherent search the survey phase could never take (it needs 5 tags)."""
    from tagorder.pipeline.sources import MemorySource
    from tagorder.track import make_track
    from tagorder.track.known import TrackJob

    b = sim.simulate("tagoram-linear", seed=0)
    src = MemorySource(b)
    assert src.context().n_tags >= MIN_SHIFT_TAGS
    job = TrackJob("default", {}, src.context(), make_track("linear", speed_m_s=0.3), 0.1)
    assert job.ctx.n_tags == 1
