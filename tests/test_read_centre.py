"""Session 20: default's read-centre check (module docstring of tagorder.localize.default,
item 13; tagorder.localize.readcentre) and the x bands of a second pass (Context)."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest

from tagorder import sim
from tagorder.localize import get_method
from tagorder.localize.base import Localizer
from tagorder.localize.default import DefaultLocalizer, widen_unbanded
from tagorder.localize.holobase import tag_region
from tagorder.localize.readcentre import (
    AGREE_M,
    BAND_FLOOR_M,
    CENTRE_FLOOR_M,
    CENTRE_MIN_TAGS,
    centre_windows,
    read_centre_x,
)
from tagorder.model import Reads, TagEstimate
from tagorder.pipeline import locate, locate_bundle
from tagorder.pipeline.core import prepare
from tagorder.pipeline.executors import Processes
from tagorder.pipeline.sources import MemorySource
from tagorder.score import score_result

SPARSE = {"speed_m_s": 0.3, "read_miss_prob": 0.7}  # bench stpp's sparse cart


def _reads(x: list[float], rssi: list[float]) -> Reads:
    n = len(x)
    xyz = np.column_stack([x, np.zeros(n), np.zeros(n)]).reshape(n, 3)
    return Reads(time_s=np.arange(n, dtype=float), epc_index=np.zeros(n, dtype=np.int32),
                 epcs=np.array(["E"]), antenna=np.ones(n, dtype=np.int32),
                 frequency_hz=np.full(n, 920.625e6), phase_rad=np.zeros(n),
                 rssi_dbm=np.array(rssi, dtype=float), antenna_xyz_m=xyz)


def _est(epc: str, x: float, centre: float | None, **cands: float) -> TagEstimate:
    info: dict = {"read_centre_x_m": centre}
    for key, cx in cands.items():
        info[key] = {"x_m": cx}
    return TagEstimate(epc=epc, x_m=x, y_m=1.0, z_m=0.4, order_key=x, confidence=0.0,
                       info=info)


def _line(n: int = 12, slope: float = 0.5, jitter_m: float = 0.02) -> list[TagEstimate]:
    rng = np.random.default_rng(3)
    xs = np.linspace(0.2, 1.8, n)
    return [_est(f"T{i:02d}", float(x), float(0.4 + slope * x + rng.normal(0, jitter_m)))
            for i, x in enumerate(xs)]


def test_read_centre_is_the_power_weighted_mean_antenna_x():
    r = _reads([0.0, 1.0, 2.0], [-60.0, -50.0, -60.0])
    assert read_centre_x(r, min_reads=3) == pytest.approx(1.0)
    r = _reads([0.0, 1.0], [-50.0, -60.0])  # 10 dB: a tenth of the power
    assert read_centre_x(r, min_reads=2) == pytest.approx(1.0 / 11.0)
    assert read_centre_x(r) is None  # fewer than CENTRE_MIN_READS reads
    # reads without an RSSI are left out, not the tag
    x = [0.0] * 8 + [5.0]
    rssi = [-60.0] * 8 + [float("nan")]
    assert read_centre_x(_reads(x, rssi)) == pytest.approx(0.0)
    assert read_centre_x(_reads(x[:4] + [9.0] * 5, [-60.0] * 4 + [float("nan")] * 5)) is None
    assert read_centre_x(_reads([], [])) is None


def test_a_placement_out_of_line_gets_the_band_its_centre_allows():
    ests = _line()
    assert centre_windows(ests) == {}  # all in line
    far = ests[3]
    far.x_m = far.x_m + 1.2  # a wrong lobe 1.2 m away: its centre says where it is
    bands = centre_windows(ests)
    assert set(bands) == {far.epc}
    lo, hi = bands[far.epc]
    true_x = float(np.linspace(0.2, 1.8, 12)[3])
    assert lo < true_x < hi
    assert hi - lo == pytest.approx(2 * BAND_FLOOR_M / 0.5, rel=0.05)  # floor / slope
    assert not lo < far.x_m < hi


def test_any_candidate_out_of_line_flags_the_tag():
    ests = _line()
    x = ests[5].x_m
    ests[5] = _est(ests[5].epc, x, ests[5].info["read_centre_x_m"], long=x + 0.01, rows=x + 1.2)
    assert set(centre_windows(ests, lambda e: [e.x_m] + [
        e.info[k]["x_m"] for k in ("long", "rows") if k in e.info])) == {ests[5].epc}
    assert centre_windows(ests) == {}  # its own placement alone is in line


def test_candidates_that_agree_out_of_line_are_left():
    # every candidate 1.2 m out and within AGREE_M of each other: the centre is the outlier
    ests = _line()
    x = ests[5].x_m + 1.2
    c5 = ests[5].info["read_centre_x_m"]
    cands = lambda e: [e.x_m] + [e.info[k]["x_m"] for k in ("long", "rows") if k in e.info]  # noqa: E731
    ests[5] = _est(ests[5].epc, x, c5, long=x + 0.5 * AGREE_M, rows=x - 0.4 * AGREE_M)
    assert centre_windows(ests, cands) == {}
    ests[5] = _est(ests[5].epc, x, c5, long=x + 0.5 * AGREE_M, rows=x - 0.6 * AGREE_M)
    assert set(centre_windows(ests, cands)) == {ests[5].epc}  # they disagree: a lobe
    ests[5] = _est(ests[5].epc, x, c5)
    assert set(centre_windows(ests, cands)) == {ests[5].epc}  # one candidate: no agreement


def test_the_floor_and_the_guards():
    # slope 0.5: a placement moved by d is 0.5 d out of line in centre terms
    for frac, flagged in ((0.9, False), (1.1, True)):
        ests = _line(jitter_m=0.001)
        ests[2].x_m += frac * CENTRE_FLOOR_M / 0.5
        assert (ests[2].epc in centre_windows(ests)) is flagged
    # a band is clipped to the region's x bounds, and dropped where it misses them
    ests = _line()
    ests[3].x_m += 1.2
    lo, hi = centre_windows(ests)[ests[3].epc]
    assert centre_windows(ests, within_m=(lo + 0.1, 9.0))[ests[3].epc] == (lo + 0.1, hi)
    assert centre_windows(ests, within_m=(hi + 0.1, 9.0)) == {}
    # too few tags, no slope, no centres: nothing
    few = _line(CENTRE_MIN_TAGS - 1)
    few[0].x_m += 2.0
    assert centre_windows(few) == {}
    flat = _line(slope=0.05)
    flat[0].x_m += 2.0
    assert centre_windows(flat) == {}
    none = [_est(e.epc, e.x_m, None) for e in _line()]
    none[0].x_m += 2.0
    assert centre_windows(none) == {}


def test_a_band_narrows_the_region_and_a_windowed_pass_places_only_its_tags():
    bundle = sim.simulate("stpp-home", seed=1, n_tags=6, **SPARSE)
    work, _ = prepare(bundle)
    src = MemorySource(work)
    ctx = src.context()
    tags = list(src.tags())
    t = tags[0]
    reg = tag_region(t, ctx)
    band = (float(reg[0, 0]) + 0.1, float(reg[0, 0]) + 0.4)
    ctx2 = replace(ctx, x_windows_m={t.epc: band}, only_windowed=True)
    assert tag_region(t, ctx2)[0].tolist() == pytest.approx(list(band))
    np.testing.assert_array_equal(tag_region(tags[1], ctx2), tag_region(tags[1], ctx))
    # a band that misses the region leaves it
    assert tag_region(t, replace(ctx, x_windows_m={t.epc: (50.0, 51.0)}))[0].tolist() == \
        pytest.approx(reg[0].tolist())
    ests, unplaced = Localizer._locate_all(get_method("default"), tags, ctx2, None)
    assert [e.epc for e in ests] == [t.epc] and unplaced == {}
    assert band[0] <= ests[0].x_m <= band[1]


def test_off_and_validated(pi_sparse):
    bundle = pi_sparse[0]
    res = locate_bundle(bundle, "default", options={"centre_check": False})
    assert all("read_centre_x_m" not in t.info for t in res.tags)
    on = locate_bundle(bundle, "default")
    # every tag, also those that took their doubled-phase alternative (survey_pi)
    assert all(t.info["read_centre_x_m"] is not None for t in on.tags)
    assert any(t.info.get("phase_mult") == 2 for t in on.tags)
    for bad in ("yes", 1, None):
        with pytest.raises(ValueError, match="centre_check"):
            DefaultLocalizer(centre_check=bad)


@pytest.fixture(scope="module")
def pi_sparse():
    """STPP's home ground with 30 % of reads flipped by π and a sparse cart: surveys
    whose tags land on far lobes of their images (bench stpp's hardest setting)."""
    return [sim.simulate("stpp-home-pi", seed=s, **SPARSE) for s in range(12)]


def test_sparse_pi_surveys_gain_and_the_replaced_tags_lie_in_their_bands(pi_sparse):
    gains, replaced = [], 0
    for b in pi_sparse:
        off = score_result(locate_bundle(b, "default", options={"centre_check": False})
                           .to_json(), b.truth)
        res = locate_bundle(b, "default")
        on = score_result(res.to_json(), b.truth)
        gains.append(on.exact - off.exact)
        for t in res.tags:
            rc = t.info.get("read_centre")
            if rc is not None:
                replaced += 1
                lo, hi = rc["window_m"]
                assert lo - 1e-9 <= t.x_m <= hi + 1e-9
    # measured over 100 seeds: +0.165 ± 0.020 (bench/results/README.md, session 20)
    assert replaced > 0 and np.mean(gains) >= 0.05


def test_every_path_gives_the_same_second_pass(pi_sparse):
    b = pi_sparse[0]
    res = locate_bundle(b, "default")
    assert any("read_centre" in t.info for t in res.tags)
    work, _ = prepare(b)
    src = MemorySource(work)
    ests, _ = get_method("default").locate(src.tags(), src.context())
    by = {e.epc: e for e in ests}
    for t in res.tags:
        assert by[t.epc].x_m == t.x_m and by[t.epc].confidence == t.confidence
    pooled = locate(b, "default", executor=Processes(2))
    assert [(t.epc, t.x_m, t.confidence) for t in pooled.tags] == \
        [(t.epc, t.x_m, t.confidence) for t in res.tags]
    # with item 12 on as well: every tag placed again, the banded ones in their bands
    both = locate_bundle(b, "default", options={"shared_depth_m": 0.03})
    for t in both.tags:
        if "read_centre" in t.info:
            lo, hi = t.info["read_centre"]["window_m"]
            assert lo - 1e-9 <= t.x_m <= hi + 1e-9
        else:
            assert t.info["depth"] in ("shared", "own")


def test_a_tag_not_placed_in_its_band_keeps_its_first_marked_and_widened():
    loc = DefaultLocalizer()
    first = [_est(f"T{i}", 0.1 * i, 0.1 * i) for i in range(6)]
    for e in first:
        e.info["sigma_x_m"] = 0.02
    second = [_est("T1", 0.15, 0.1), _est("T2", 0.9, 0.2)]  # T2 outside its band
    bands = {"T1": (0.05, 0.25), "T2": (0.3, 0.5), "T3": (0.5, 0.7)}  # T3 not placed
    ctx = replace(MemorySource(sim.simulate("stpp-home", seed=1, n_tags=6)).context(),
                  x_windows_m=bands, only_windowed=True)
    out = loc.combine_passes(first, second, ctx)
    assert out[1] is second[0] and out[1].info["read_centre"]["placed"] is True
    assert out[1].info["read_centre"]["first_x_m"] == pytest.approx(0.1)
    for i in (2, 3):
        assert out[i] is first[i] and out[i].info["read_centre"]["placed"] is False
    assert all("read_centre" not in out[i].info for i in (0, 4, 5))
    widen_unbanded(out)
    widen_unbanded(out)  # once only
    assert out[2].info["sigma_x_m"] == pytest.approx(np.hypot(0.02, 0.4 - 0.2))
    assert out[3].info["sigma_x_m"] == pytest.approx(np.hypot(0.02, 0.6 - 0.3))
    assert out[0].info["sigma_x_m"] == 0.02 and "sigma_x_m" not in out[1].info


def test_a_windowed_pass_counts_its_tags_and_streams_alike(pi_sparse, tmp_path):
    from tagorder.io import write_bundle
    from tagorder.pipeline.sources import open_source

    b = pi_sparse[0]
    ticks: list[int] = []
    one = locate(b, "default", options={"shared_depth_m": 0}, progress=ticks.append)
    banded = sum(1 for t in one.tags if "read_centre" in t.info)
    assert banded > 0 and sum(ticks) == len(one.tags) + banded
    # with item 12's shared depth every tag is placed again, the banded ones in their bands
    ticks = []
    res = locate(b, "default", progress=ticks.append)
    assert sum(ticks) == 2 * len(res.tags) and any("read_centre" in t.info for t in res.tags)
    write_bundle(b, tmp_path / "b")
    streamed = locate(open_source(tmp_path / "b", stream=True), "default",
                      executor=Processes(2))
    assert [(t.epc, t.x_m, t.confidence) for t in streamed.tags] == \
        [(t.epc, t.x_m, t.confidence) for t in res.tags]
