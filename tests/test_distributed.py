"""The per-tag work on a Dask LocalCluster gives locate_bundle's result."""

import pyarrow.parquet as pq
import pytest

from tagorder.bench.aisle import write_aisle_bundle
from tagorder.distributed import locate_distributed, partition_groups
from tagorder.io import load_bundle, write_bundle
from tagorder.pipeline import locate_bundle
from tagorder.sim import simulate
from tagorder.stream import load_meta, scan

pytest.importorskip("dask.distributed")


@pytest.fixture(scope="module")
def bundle(tmp_path_factory):
    b = simulate("mobitagbot-low", seed=5, n_tags=10, n_stray_tags=1)
    root = write_bundle(b, tmp_path_factory.mktemp("d") / "b", reads_format="parquet")
    pq.write_table(pq.read_table(root / "reads.parquet"), root / "reads.parquet",
                   row_group_size=2000)
    return root


def test_local_cluster_equals_locate_bundle(bundle):
    ref = locate_bundle(load_bundle(bundle))
    got = locate_distributed(bundle, workers=2, processes=False, tasks_per_worker=2)
    assert got.to_json() == ref.to_json()
    assert got.ignored == ref.ignored and len(got.ignored) == 1
    assert got.notes == ref.notes


def test_partition_covers_each_known_tag_once(tmp_path):
    root = write_aisle_bundle(tmp_path / "a", 400, reads_per_tag=20, row_group_rows=300)
    meta = load_meta(root)
    sc = scan(root / "reads.parquet", meta.survey, meta.poses, meta.catalog)
    n_groups = pq.ParquetFile(root / "reads.parquet").num_row_groups
    parts = partition_groups(sc, 7)
    codes = sorted(int(c) for p in parts for c in p.codes)
    assert codes == list(range(400)) and 5 <= len(parts) <= 7
    assert [g for p in parts for g in p.own] == list(range(n_groups)) == list(
        range(sc.n_groups))
    # tasks follow the file: each reads from its first group to its tags' last one
    for p in parts:
        assert p.read == range(p.own.start, max(p.own.stop,
                                                int(sc.last_group[p.codes].max()) + 1))


def test_arguments_are_checked(bundle):
    with pytest.raises(ValueError, match="not both"):
        locate_distributed(bundle, scheduler="tcp://127.0.0.1:1", workers=2)
    with pytest.raises(ValueError, match="compares tags"):
        locate_distributed(bundle, "stpp", workers=1)


def test_csv_bundle_is_streamed_to_the_workers(bundle, tmp_path):
    csv = write_bundle(load_bundle(bundle), tmp_path / "csv")
    got = locate_distributed(csv, workers=1, processes=False, batch_tags=3)
    assert got.to_json() == locate_bundle(load_bundle(bundle)).to_json()


@pytest.mark.slow
def test_process_workers_equal_locate_bundle(bundle):
    got = locate_distributed(bundle, "tagorder-grouped", workers=2, processes=True,
                             batch_tags=4)
    assert got.to_json() == locate_bundle(load_bundle(bundle), "tagorder-grouped").to_json()
    assert any("x_independent_m" in t.info for t in got.tags)  # joint refinement ran


def test_cluster_map_keeps_order_and_takes_no_items():
    from dask.distributed import Client, LocalCluster

    from tagorder.distributed import cluster_map

    with LocalCluster(n_workers=1, threads_per_worker=1, processes=False,
                      dashboard_address=None) as cluster, Client(cluster) as client:
        m = cluster_map(client, chunk=2)
        assert m(abs, []) == []
        assert m(abs, [-1, -2, 3, -4, 5]) == [1, 2, 3, 4, 5]


def test_a_read_centre_pass_on_the_cluster_equals_locate_bundle(tmp_path):
    # default's item 13 places a few tags of this sparse, pi-flipped survey again
    b = simulate("stpp-home-pi", seed=0, speed_m_s=0.3, read_miss_prob=0.7)
    root = write_bundle(b, tmp_path / "b", reads_format="parquet")
    ref = locate_bundle(load_bundle(root))
    assert any("read_centre" in t.info for t in ref.tags)
    got = locate_distributed(root, workers=2, processes=False, tasks_per_worker=2)
    assert got.to_json() == ref.to_json()
