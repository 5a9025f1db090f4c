"""``default``'s item 14 (session 23): where item 10's test finds a survey's neighbours'
residuals correlated, the confidence counts the neighbours' errors as correlated too."""

from __future__ import annotations

import math

import numpy as np
import pytest

from tagorder import sim
from tagorder.localize.default import COHERENT_RHO, GAP_RHO_MAX, MIN_SHIFT_TAGS, gap_rho
from tagorder.localize.grouped import order_confidence
from tagorder.model import TagEstimate
from tagorder.pipeline import locate_bundle


def _row(n: int = 8, gap_m: float = 0.02, sigma_m: float = 0.015,
         test: tuple[float, int] | None = None, rows: bool = True) -> list[TagEstimate]:
    out = []
    for i in range(n):
        info: dict = {"sigma_x_m": sigma_m}
        if rows:
            info["rows"] = {"x_m": i * gap_m}
        if test is not None:
            info["neighbour_test"] = test
        out.append(TagEstimate(epc=f"E{i}", x_m=i * gap_m, y_m=1.0, z_m=0.5,
                               order_key=i * gap_m, info=info))
    return out


def test_a_correlated_gap_is_surer_and_zero_correlation_is_the_independent_law():
    """Two tags 2 cm apart with σ 1.5 cm each: the gap's sd is √(2·(1 − ρ))·σ, so the
    confidence grows with ρ; ρ = 0 gives exactly the independent errors' confidence."""
    conf = []
    for rho in (0.0, 0.5, 0.8):
        ests = _row()
        order_confidence(ests, error_dof=4, rho=rho)
        conf.append([e.confidence for e in ests])
    base = _row()
    order_confidence(base, error_dof=4)
    assert conf[0] == [e.confidence for e in base]
    inner = [c[3] for c in conf]
    assert inner[0] < inner[1] < inner[2] < 1.0
    # the flat-prior Gaussian law, worked by hand for one gap of unequal σ's (1 and 2 cm)
    ests = _row(n=2)
    ests[1].info["sigma_x_m"] = 0.02
    order_confidence(ests, rho=0.5)
    sd = math.sqrt(0.015 ** 2 + 0.02 ** 2 - 2 * 0.5 * 0.015 * 0.02)
    assert ests[0].confidence == pytest.approx(0.5 * (1 + math.erf(0.02 / sd / math.sqrt(2))))


def test_the_judging_model_s_gaps_take_the_same_correlation():
    """With ``judge_by`` the gaps' probabilities are the judge's positions and σ's, under
    the same ρ: against a judge that puts tag 3 4 cm on, the order's confidence drops
    for its neighbours, and more surely so with ρ."""
    def run(rho):
        ests = _row()
        judge = {e.epc: TagEstimate(epc=e.epc, x_m=e.x_m + (0.04 if e.epc == "E3" else 0),
                                    y_m=1.0, z_m=0.5,
                                    order_key=e.order_key + (0.04 if e.epc == "E3" else 0),
                                    info={"sigma_x_m": 0.015}) for e in ests}
        order_confidence(ests, rho=rho, judge_by=judge)
        return [e.confidence for e in ests]
    independent, correlated = run(0.0), run(0.6)
    assert independent[4] < 0.5 and correlated[4] < independent[4]  # E3 past E4 by 2 cm
    assert correlated[0] > independent[0]  # far from E3: surer with ρ, as without a judge


@pytest.mark.parametrize("bad", [math.inf, math.nan])
def test_a_tag_without_a_sigma_stays_at_even_odds_whatever_the_correlation(bad):
    ests = _row(n=3)
    ests[1].info["sigma_x_m"] = bad
    order_confidence(ests, rho=0.8)
    assert ests[0].confidence == pytest.approx(0.5) and ests[2].confidence == pytest.approx(0.5)


@pytest.mark.parametrize("rho", [-0.1, 1.0, math.nan])
def test_the_correlation_must_lie_in_zero_to_one(rho):
    with pytest.raises(ValueError, match="rho"):
        order_confidence(_row(), rho=rho)


def test_gap_rho_follows_item_10s_test_and_is_capped():
    n = 8
    assert gap_rho(_row(n, test=(0.9, n - 1))) == GAP_RHO_MAX
    assert gap_rho(_row(n, test=(0.78, n - 1))) == pytest.approx(0.78)
    assert gap_rho(_row(n, test=(COHERENT_RHO, n - 1))) == pytest.approx(COHERENT_RHO)
    assert gap_rho(_row(n, test=(COHERENT_RHO - 0.01, n - 1))) == 0.0  # below the test
    assert gap_rho(_row(n, test=(0.9, MIN_SHIFT_TAGS - 2))) == 0.0  # too few pairs
    assert gap_rho(_row(20, test=(0.9, 8))) == 0.0  # under half of 19 gaps
    assert gap_rho(_row(n)) == 0.0  # no test: no coherent placements compared
    assert gap_rho(_row(n, test=(math.nan, n - 1))) == 0.0
    assert gap_rho(_row(n, test=(0.9, n - 1)), min_rho=1.0) == 0.0  # item 10 off


def test_default_counts_correlated_neighbours_only_where_the_test_passes():
    """A cluttered 1-3 cm shelf (adjacent residuals correlate ~0.85) takes the
    correlation: the same placements, σ's and misplaced list, every confidence at least
    as high and some higher; a matched-room shelf (~0.1) is left as it was."""
    b = sim.simulate("mobitagbot-prevalent", seed=101, environment="cluttered",
                     spacing_min_m=0.01, spacing_max_m=0.03)
    on, off = (locate_bundle(b, "default", options={"neighbour_gaps": v}) for v in (True, False))
    ta, tb = ({t.epc: t for t in r.tags} for r in (on, off))
    assert set(ta) == set(tb) and on.misplaced == off.misplaced
    rho = {t.info.get("gap_rho") for t in on.tags}
    assert len(rho) == 1 and COHERENT_RHO <= rho.pop() <= GAP_RHO_MAX
    assert all(ta[e].x_m == tb[e].x_m and ta[e].info["sigma_x_m"] == tb[e].info["sigma_x_m"]
               for e in ta)
    # every gap here is in the order both depth models give, so ρ can only raise them
    # (a gap the judge reverses would fall below 0.5 further)
    diff = np.array([ta[e].confidence - tb[e].confidence for e in ta])
    assert np.all(diff >= -1e-12) and np.any(diff > 1e-3)
    m = sim.simulate("mobitagbot-prevalent", seed=101, environment="matched",
                     spacing_min_m=0.01, spacing_max_m=0.03)
    on, off = (locate_bundle(m, "default", options={"neighbour_gaps": v}) for v in (True, False))
    assert all("gap_rho" not in t.info for t in on.tags)
    assert [t.confidence for t in on.tags] == [t.confidence for t in off.tags]


@pytest.mark.parametrize("bad", [1, "yes", None])
def test_neighbour_gaps_takes_a_bool_only(bad):
    from tagorder.localize import get_method

    with pytest.raises(ValueError, match="neighbour_gaps"):
        get_method("default", neighbour_gaps=bad)
