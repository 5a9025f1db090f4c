"""``default``'s neighbour-correlated regime (session 16): where adjacent tags' residuals
about their coherent placements correlate (``COHERENT_RHO``), the survey takes the coherent
placements refined jointly with their neighbours."""

from __future__ import annotations

import numpy as np
import pytest

import tagorder.localize.default as D
from tagorder import sim
from tagorder.localize import get_method
from tagorder.localize.default import COHERENT_RHO, MIN_SHIFT_TAGS, choose_coherent
from tagorder.localize.neighbours import ResidualTable, residual_correlation
from tagorder.model import TagEstimate
from tagorder.pipeline import locate_bundle
from tagorder.score import score_result

CLUTTERED = {"environment": "cluttered", "spacing_min_m": 0.005, "spacing_max_m": 0.015}
CLUTTERED_13 = {"environment": "cluttered", "spacing_min_m": 0.01, "spacing_max_m": 0.03}


def _table(res_rad: np.ndarray, rows: np.ndarray, keys: np.ndarray | None = None,
           mult: int = 1) -> ResidualTable:
    keys = np.arange(len(res_rad), dtype=np.int64) if keys is None else keys
    return ResidualTable(keys, 3.0 * np.exp(1j * res_rad), mult, rows.astype(np.int64))


def test_residual_correlation_is_that_of_the_residuals_about_each_row() -> None:
    rng = np.random.default_rng(0)
    rows = np.repeat([7, 9, 11], 20)
    r = 0.3 * rng.standard_normal(60)
    offsets = np.repeat([0.5, -1.0, 2.0], 20)  # a row's offset is not an error
    a = _table(r, rows)
    assert residual_correlation(a, _table(r + offsets, rows)) == pytest.approx(1.0)
    assert residual_correlation(a, _table(-r + offsets, rows)) == pytest.approx(-1.0, abs=0.02)
    other = residual_correlation(a, _table(0.3 * rng.standard_normal(60), rows))
    assert other is not None and abs(other) < 0.35
    half = residual_correlation(a, _table(r + 0.3 * rng.standard_normal(60), rows))
    assert half is not None and 0.5 < half < 0.9
    # only the cells both tags were read in count, matched by key: b's cells in another
    # order, a third of a's missing from b and cells of b's own that a lacks
    perm = rng.permutation(60)[:40]
    own = np.arange(1000, 1015)
    b = ResidualTable(np.concatenate([perm, own]).astype(np.int64),
                      np.concatenate([3.0 * np.exp(1j * (r + offsets))[perm],
                                      np.exp(1j * rng.standard_normal(15))]),
                      1, np.concatenate([rows[perm], np.full(15, 7)]).astype(np.int64))
    assert residual_correlation(a, b) == pytest.approx(1.0)
    assert residual_correlation(a, b, min_cells=41) is None  # 40 cells in common
    extra = ResidualTable(np.arange(100, 160, dtype=np.int64), a.total, 1, a.row)
    assert residual_correlation(a, extra) is None  # no cell in common


def test_residual_correlation_leaves_out_thin_rows_and_says_when_it_cannot_tell() -> None:
    rng = np.random.default_rng(1)
    r = 0.3 * rng.standard_normal(40)
    # 20 rows of two cells: one degree of freedom each, left out (noise, not information)
    thin = np.repeat(np.arange(20), 2)
    assert residual_correlation(_table(r, thin), _table(rng.standard_normal(40), thin)) is None
    assert residual_correlation(_table(r, thin), _table(r, thin), min_row_cells=2) \
        == pytest.approx(1.0)
    rows = np.repeat([1, 2], 20)
    assert residual_correlation(_table(r, rows), _table(r, rows, mult=2)) is None
    assert residual_correlation(_table(r[:10], rows[:10]), _table(r[:10], rows[:10])) is None
    assert residual_correlation(_table(np.zeros(40), rows), _table(r, rows)) is None


def _survey(rho_same: bool, fit: float = 0.9, n: int = 6, levels: bool = False,
            tables: int | None = None, level_m: float = 0.4, spacing_m: float = 0.05,
            depth_scatter_m: float = 0.0) -> tuple[list[TagEstimate], list]:
    """``n`` tags ``spacing_m`` apart on their pairs' placements (σ 1 cm), each with a
    coherent placement 1 cm further on (σ 0.3 cm, fit ``fit``; depths alternating by
    ± ``depth_scatter_m``) and residual tables that are the same for every tag
    (``rho_same``) or independent; with ``levels`` the tags alternate between two
    heights ``level_m`` apart, each height's tables its own (the same at one height
    where ``rho_same``); only the first ``tables`` tags have work."""
    rng = np.random.default_rng(2)
    rows = np.repeat([1, 2], 30)
    common = [0.3 * rng.standard_normal(60) for _ in range(2)]
    out = []
    for i in range(n):
        x = spacing_m * i
        z = 0.5 + level_m * (i % 2) if levels else 0.5
        y = 1.0 + depth_scatter_m * (-1) ** i
        r = common[i % 2 if levels else 0] if rho_same else 0.3 * rng.standard_normal(60)
        joint = D.JointTag(None, None, 1, None, None, None)  # type: ignore[arg-type]
        work = (joint, _table(r, rows)) if tables is None or i < tables else None
        info = {"x_m": x, "y_m": 1.0, "z_m": z, "sigma_x_m": 0.01, "peak": 0.9,
                "baseline": "short", "pairs": 100, "sigma_white_x_m": 0.002,
                "rows": {"x_m": x + 0.01, "y_m": y, "z_m": z, "peak": fit, "fit": fit,
                         "sharpness": 0.5, "residual_rad": 0.3, "sigma_x_m": 0.003,
                         "sigma_own_x_m": 0.01, "_joint": work}}
        out.append(TagEstimate(f"T{i}", x, 1.0, z, x, confidence=0.9, info=info))
    return out, []


def test_correlated_neighbours_take_their_coherent_placements_jointly(monkeypatch) -> None:
    calls = []

    def fake_joint(ests, work, radius_m, mapper=None):
        assert all(isinstance(w, D.JointTag) for w in work.values())
        calls.append(([e.epc for e in ests], sorted(work), radius_m))
        for e in ests:
            e.info["x_independent_m"] = e.x_m
            e.x_m = e.order_key = e.x_m + 0.001

    monkeypatch.setattr(D, "joint_refine", fake_joint)
    ests, _ = _survey(rho_same=True)
    choose_coherent(ests)
    assert all(e.info["baseline"] == "rows" and e.info["coherent_by"] == "neighbours"
               for e in ests)
    assert ests[0].info["neighbour_test"] == (pytest.approx(1.0), 5)
    assert all("_joint" not in e.info["rows"] for e in ests)
    # the coherent placement, refined jointly; its own σ (not the pairs' 1 cm)
    assert [e.x_m for e in ests] == pytest.approx([0.05 * i + 0.011 for i in range(6)])
    assert [e.info["x_m"] for e in ests] == [e.x_m for e in ests]
    assert [e.info["x_independent_m"] for e in ests] == \
        pytest.approx([0.05 * i + 0.01 for i in range(6)])
    assert all(e.info["sigma_x_m"] == pytest.approx(0.003) for e in ests)
    assert ests[3].info["pairs_placement"]["x_m"] == pytest.approx(0.15)
    assert calls == [([f"T{i}" for i in range(6)], [f"T{i}" for i in range(6)],
                      D.JOINT_RADIUS_M)]
    before = [(e.x_m, e.info["sigma_x_m"]) for e in ests]
    choose_coherent(ests)  # idempotent: no second refinement
    assert [(e.x_m, e.info["sigma_x_m"]) for e in ests] == before and len(calls) == 1


def test_independent_neighbours_or_the_line_off_keep_their_pairs(monkeypatch) -> None:
    monkeypatch.setattr(D, "joint_refine", lambda *a, **k: pytest.fail("no joint refinement"))
    ests, _ = _survey(rho_same=False)
    choose_coherent(ests)
    assert all(e.info["baseline"] == "short" for e in ests)
    assert ests[0].info["neighbour_test"][0] < 0.5
    assert all("_joint" not in e.info["rows"] for e in ests)
    ests, _ = _survey(rho_same=True)
    choose_coherent(ests, min_rho=1.0)
    assert all(e.info["baseline"] == "short" for e in ests)
    # too few tags: nothing decided, the work still taken out
    ests, _ = _survey(rho_same=True)
    choose_coherent(ests[:MIN_SHIFT_TAGS - 1])
    assert all(e.info["baseline"] == "short" and "_joint" not in e.info["rows"]
               for e in ests[:MIN_SHIFT_TAGS - 1])


def test_a_white_fit_takes_precedence_over_the_neighbours(monkeypatch) -> None:
    """Both lines reached: the fit's rule (item 9: σ in quadrature with the disagreement
    less the common shift, no joint refinement)."""
    monkeypatch.setattr(D, "joint_refine", lambda *a, **k: pytest.fail("no joint refinement"))
    ests, _ = _survey(rho_same=True, fit=0.99)
    choose_coherent(ests)
    assert all(e.info["coherent_by"] == "fit" for e in ests)
    assert all(e.info["sigma_x_m"] == pytest.approx(0.01) for e in ests)


def test_a_tag_far_from_its_pairs_placement_is_not_sure(monkeypatch) -> None:
    """More than GROSS_SIGMAS of the pairs' σ apart (the common shift taken out): the
    disagreement enters the σ in quadrature; within it, the own σ."""
    monkeypatch.setattr(D, "joint_refine", lambda *a, **k: None)
    ests, _ = _survey(rho_same=True)
    ests[2].info["rows"]["x_m"] += 0.05  # 5 cm on, where its neighbours are 1 cm on
    ests[3].info["rows"]["x_m"] += 0.015  # within 2 σ of the pairs (1 cm)
    choose_coherent(ests)
    assert D.GROSS_SIGMAS == 2.0
    assert ests[2].info["sigma_x_m"] == pytest.approx(np.hypot(0.003, 0.05))
    assert ests[3].info["sigma_x_m"] == pytest.approx(0.003)
    assert ests[0].info["sigma_x_m"] == pytest.approx(0.003)


def test_the_fit_line_at_1_never_switches(monkeypatch) -> None:
    """``coherent_peak=1`` turns item 9 off even where the fits reach 1 (clipped peaks of
    clean phases); item 10 still decides on its own line."""
    monkeypatch.setattr(D, "joint_refine", lambda *a, **k: None)
    ests, _ = _survey(rho_same=False, fit=1.0)
    choose_coherent(ests, min_fit=1.0)
    assert all(e.info["baseline"] == "short" for e in ests)
    ests, _ = _survey(rho_same=True, fit=1.0)
    choose_coherent(ests, min_fit=1.0)
    assert all(e.info["coherent_by"] == "neighbours" for e in ests)
    ests, _ = _survey(rho_same=True, fit=1.0)
    choose_coherent(ests, min_fit=1.0, min_rho=1.0)
    assert all(e.info["baseline"] == "short" for e in ests)


def test_enough_adjacent_pairs_must_tell(monkeypatch) -> None:
    monkeypatch.setattr(D, "joint_refine", lambda *a, **k: None)
    # 4 adjacent pairs with a correlation among 11: too few to speak for the survey
    ests, _ = _survey(rho_same=True, n=12, tables=5)
    choose_coherent(ests)
    assert ests[0].info["neighbour_test"] == (pytest.approx(1.0), 4)
    assert all(e.info["baseline"] == "short" for e in ests)
    joined = []
    monkeypatch.setattr(D, "joint_refine",
                        lambda ests, work, *a, **k: joined.append(sorted(work)))
    ests, _ = _survey(rho_same=True, n=12, tables=7)  # 6 of 11: enough
    choose_coherent(ests)
    assert all(e.info["coherent_by"] == "neighbours" for e in ests)
    assert joined == [[f"T{i}" for i in range(7)]]  # only the tags with work


def test_adjacent_means_consecutive_along_x(monkeypatch) -> None:
    """Consecutive in the coherent placements' x, whatever their depths, heights and
    gap; two shelf levels alternating along x, each level's tags alike, therefore pair
    tags of different levels (independent): the survey keeps its pairs, the safe side."""
    monkeypatch.setattr(D, "joint_refine", lambda *a, **k: None)
    ests, _ = _survey(rho_same=True, n=12, levels=True, spacing_m=0.03)
    choose_coherent(ests)
    assert ests[0].info["neighbour_test"][1] == 11
    assert ests[0].info["neighbour_test"][0] < 0.5
    assert all(e.info["baseline"] == "short" for e in ests)
    for kw in ({"depth_scatter_m": 0.15}, {"spacing_m": 0.1}):
        ests, _ = _survey(rho_same=True, **kw)
        choose_coherent(ests)
        assert ests[0].info["neighbour_test"] == (pytest.approx(1.0), 5), kw
        assert all(e.info["coherent_by"] == "neighbours" for e in ests), kw


def test_joint_refine_of_fewer_than_two_tags_does_nothing() -> None:
    from tagorder.localize.grouped import joint_refine

    ests, _ = _survey(rho_same=True, n=1)
    joint_refine(ests, {}, 0.08)  # no work is looked up
    joint_refine([], {}, 0.08)
    assert ests[0].x_m == 0.0 and "x_independent_m" not in ests[0].info


def test_coherent_rho_option_is_checked() -> None:
    assert get_method("default").coherent_rho == COHERENT_RHO
    assert get_method("default", coherent_rho=1).coherent_rho == 1.0
    for bad in ("0.7", True, 1.5, -0.1, float("nan")):
        with pytest.raises(ValueError, match="coherent_rho"):
            get_method("default", coherent_rho=bad)


def _exact_and_found(seeds: range, opts: dict, **overrides) -> tuple[float, int, int, int]:
    hit = n = found = false = missed = 0
    for seed in seeds:
        b = sim.simulate("mobitagbot-prevalent", seed=seed, **overrides)
        js = locate_bundle(b, "default", options=opts).to_json()
        sc = score_result(js, b.truth)
        hit += sc.exact * sc.n_tags
        n += sc.n_tags
        flagged, truth = set(js.get("misplaced", [])), set(b.truth.misplaced)
        found += len(flagged & truth)
        false += len(flagged - truth)
        missed += len(truth - flagged)
    return hit / n, found, false, missed


def test_the_cluttered_room_orders_better_jointly() -> None:
    """The cluttered room at 0.5-1.5 cm, 6 scenes (seeds 300-305, neither the bench's nor
    the dev sweep's): every survey switches, and the regime orders at least 0.03 more of
    the tags exactly than the pairs alone (dev seeds 100-119: 0.835 -> 0.898)."""
    on, *_ = _exact_and_found(range(300, 306), {}, **CLUTTERED)
    off, *_ = _exact_and_found(range(300, 306), {"coherent_rho": 1.0}, **CLUTTERED)
    assert on - off >= 0.03, (on, off)
    res = locate_bundle(sim.simulate("mobitagbot-prevalent", seed=300, **CLUTTERED), "default")
    assert all(t.info["coherent_by"] == "neighbours" for t in res.tags)
    assert res.tags[0].info["neighbour_test"][0] >= COHERENT_RHO
    # the joint refinement moved the tags from their own coherent placements
    moved = [abs(t.x_m - t.info["x_independent_m"]) for t in res.tags]
    assert max(moved) > 1e-4 and all(m < 0.02 for m in moved), moved


def test_the_cluttered_room_finds_its_misplaced_books_without_false_alarms() -> None:
    """Two misplaced books a shelf, 1-3 cm, 6 scenes: the regime finds at least as many
    as the pairs, misses at most one, and flags nothing that is in place."""
    ov = dict(CLUTTERED_13, n_misplaced=2)
    _, found, false, missed = _exact_and_found(range(300, 306), {}, **ov)
    _, found_off, _, _ = _exact_and_found(range(300, 306), {"coherent_rho": 1.0}, **ov)
    assert found >= found_off and missed <= 1 and false == 0, (found, false, missed, found_off)


def test_the_matched_room_does_not_switch() -> None:
    """In the matched room (the real recordings' statistics) adjacent tags' residuals
    correlate far below the line, at 1-3 cm and with near-field coupling at 0.5-1.5 cm."""
    for seed, lo, hi in ((300, 0.01, 0.03), (301, 0.005, 0.015)):
        b = sim.simulate("mobitagbot-prevalent", seed=seed, environment="matched",
                         spacing_min_m=lo, spacing_max_m=hi)
        res = locate_bundle(b, "default")
        assert res.tags[0].info["neighbour_test"][0] < COHERENT_RHO - 0.1
        assert not any(t.info["baseline"] == "rows" for t in res.tags)


def test_streamed_survey_takes_the_same_joint_placements(tmp_path) -> None:
    from streamcheck import streamed_and_in_memory

    b = sim.simulate("mobitagbot-prevalent", seed=302, **CLUTTERED)
    got, _ = streamed_and_in_memory(b, tmp_path, batch_tags=4)
    assert all(t.info["coherent_by"] == "neighbours" for t in got.tags)
