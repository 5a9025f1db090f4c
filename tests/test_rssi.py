"""G-RSSI and OTrack baselines (STPP §2.1, §4.4)."""

from __future__ import annotations

import numpy as np
import pytest

from tagorder.localize import Context, get_method
from tagorder.localize.rssi import GRSSI, OTrack
from tagorder.pipeline import locate_bundle, prepare, search_region
from tagorder.sim import simulate


@pytest.fixture(scope="module")
def belt():
    return simulate("stpp-conveyor", seed=3, n_tags=8)


@pytest.mark.parametrize("method", ["grssi", "otrack"])
def test_baselines_run_and_return_ranks(belt, method: str) -> None:
    res = locate_bundle(belt, method)
    assert res.method == method
    assert sorted(t.rank for t in res.tags) == list(range(len(res.tags)))
    assert len(res.tags) + len(res.unplaced) == belt.reads.n_tags
    for t in res.tags:
        assert t.x_m is None and 0.0 <= t.confidence <= 1.0
        assert t.info["order_axis"] == "path_m"
    # the order is far better than chance on a clean belt 10 cm apart
    xs = {str(e): p[0] for e, p in zip(belt.truth.epc, belt.truth.xyz_m, strict=True)}
    keys = [xs[t.epc] for t in sorted(res.tags, key=lambda t: t.rank)]
    assert np.corrcoef(keys, np.arange(len(keys)))[0, 1] > 0.8


def test_no_rssi_is_unplaced_for_grssi_and_rate_only_for_otrack(belt) -> None:
    work, _ = prepare(belt)
    reads = work.reads
    from dataclasses import replace

    blind = replace(reads, rssi_dbm=np.full(len(reads), np.nan))
    ctx = Context(work.survey, work.poses, search_region(work.survey, work.poses,
                                                         reads.antenna_xyz_m))
    est, unplaced = GRSSI().locate(blind.by_tag(), ctx)
    assert est == [] and len(unplaced) == reads.n_tags
    est, unplaced = OTrack().locate(blind.by_tag(), ctx)
    assert len(est) == reads.n_tags and not unplaced


def test_few_reads_and_options(belt) -> None:
    work, _ = prepare(belt)
    ctx = Context(work.survey, work.poses, search_region(work.survey, work.poses,
                                                         work.reads.antenna_xyz_m))
    tag = next(iter(work.reads.by_tag()))
    from tagorder.model import TagReads

    two = TagReads(tag.epc, tag.reads.take(np.arange(2)))
    for m in (GRSSI(), OTrack()):
        est, unplaced = m.locate([two], ctx)
        assert est == [] and tag.epc in unplaced
    with pytest.raises(ValueError, match="smooth_s"):
        GRSSI(smooth_s=0)
    with pytest.raises(ValueError, match="bin_s"):
        OTrack(bin_s=-1)
    with pytest.raises(TypeError):
        get_method("otrack", nope=1)
