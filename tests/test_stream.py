"""Streaming per tag from Parquet row groups gives locate_bundle's result, with memory
bounded by the tags in flight, not by the survey."""

import tracemalloc

import numpy as np
import pyarrow.parquet as pq
import pytest

from tagorder.bench.aisle import write_aisle_bundle
from tagorder.errors import BundleError
from tagorder.io import load_bundle, write_bundle
from tagorder.pipeline import locate_bundle
from tagorder.sim import simulate
from tagorder.stream import StreamStats, iter_tags, load_meta, locate_stream, scan


@pytest.fixture(scope="module")
def sim_bundle(tmp_path_factory):
    """A simulated shelf with a catalogue and two stray tags, written as Parquet in small
    row groups (so reads of one tag span several)."""
    b = simulate("mobitagbot-low", seed=3, n_tags=8, n_stray_tags=2)
    root = write_bundle(b, tmp_path_factory.mktemp("sim") / "b", reads_format="parquet")
    t = pq.read_table(root / "reads.parquet")
    pq.write_table(t, root / "reads.parquet", row_group_size=1500)
    return root


@pytest.fixture(scope="module")
def aisle_bundle(tmp_path_factory):
    return write_aisle_bundle(tmp_path_factory.mktemp("aisle") / "a", 24, reads_per_tag=150,
                              row_group_rows=700)


def _same(a, b):
    assert a.to_json() == b.to_json()
    assert a.ignored == b.ignored and a.notes == b.notes


@pytest.mark.parametrize("method", ["default", "tagoram-dah"])
def test_stream_equals_locate_bundle(sim_bundle, method):
    ref = locate_bundle(load_bundle(sim_bundle), method)
    st = StreamStats()
    got = locate_stream(sim_bundle, method, batch_rows=1000, stats=st)
    _same(got, ref)
    assert len(got.ignored) == 2  # the stray EPCs, as locate_bundle lists them
    assert st.n_batches > 5 and st.n_tags == 8


def test_stream_in_two_worker_processes(aisle_bundle):
    # tagorder-grouped: the method whose whole-survey phase (joint refinement) is spread
    ref = locate_bundle(load_bundle(aisle_bundle), "tagorder-grouped")
    got = locate_stream(aisle_bundle, "tagorder-grouped", workers=2, batch_tags=5,
                        batch_rows=500)
    _same(got, ref)
    assert len(got.tags) == 24
    # the joint refinement ran (its relocations mapped over the workers)
    assert sum("x_independent_m" in t.info for t in got.tags) == 24


def test_epc_ordered_file_buffers_one_tag_at_a_time(tmp_path):
    root = write_aisle_bundle(tmp_path / "e", 12, reads_per_tag=100, order="epc",
                              row_group_rows=100)
    st = StreamStats()
    got = locate_stream(root, "tagoram-dah", batch_rows=100, stats=st)
    _same(got, locate_bundle(load_bundle(root), "tagoram-dah"))
    assert st.peak_buffered_tags <= 2
    assert st.peak_buffered_reads <= 200


def test_reading_memory_is_bounded_by_the_beam_not_the_survey(tmp_path):
    """The peak memory of streaming the reads of a time-ordered aisle hardly grows with
    its length (only the tags in the beam are buffered), while loading it whole grows
    with it (tracemalloc: numpy reports its buffers)."""
    peaks = {}
    for n in (400, 1600):
        root = write_aisle_bundle(tmp_path / f"a{n}", n, reads_per_tag=50,
                                  row_group_rows=2000)
        meta = load_meta(root)
        sc = scan(root / "reads.parquet", meta.survey, meta.poses, meta.catalog,
                  batch_rows=2000)
        tracemalloc.start()
        n_tags = sum(1 for _ in iter_tags(root / "reads.parquet", meta.survey, meta.poses, sc))
        stream_peak = tracemalloc.get_traced_memory()[1]
        tracemalloc.stop()
        tracemalloc.start()
        load_bundle(root)
        load_peak = tracemalloc.get_traced_memory()[1]
        tracemalloc.stop()
        assert n_tags == n
        peaks[n] = (stream_peak, load_peak)
    assert peaks[1600][1] > 3 * peaks[400][1]  # loading: linear in the survey
    assert peaks[1600][0] < 1.5 * peaks[400][0]  # streaming: bounded
    assert peaks[1600][0] < peaks[1600][1] / 3


def test_csv_bundle_is_loaded_then_streamed(tmp_path):
    b = simulate("mobitagbot-low", seed=4, n_tags=5)
    root = write_bundle(b, tmp_path / "c")
    _same(locate_stream(root, "tagoram-dah"), locate_bundle(load_bundle(root), "tagoram-dah"))


def test_bad_rows_are_named_like_the_loader_names_them(tmp_path, sim_bundle):
    t = pq.read_table(sim_bundle / "reads.parquet")
    ph = t.column("phase_rad").to_numpy().copy()
    ph[2345] = 7.0
    root = tmp_path / "bad"
    write_bundle(load_bundle(sim_bundle), root, reads_format="parquet")
    pq.write_table(t.set_column(t.schema.get_field_index("phase_rad"), "phase_rad",
                                [ph]), root / "reads.parquet", row_group_size=1000)
    with pytest.raises(BundleError) as ref:
        load_bundle(root)
    with pytest.raises(BundleError) as got:
        locate_stream(root, batch_rows=700)
    assert (got.value.row, got.value.column) == (ref.value.row, ref.value.column) == (
        2346, "phase_rad")


def test_methods_that_compare_tags_are_refused(sim_bundle):
    with pytest.raises(ValueError, match="compares tags"):
        locate_stream(sim_bundle, "stpp")
    with pytest.raises(ValueError, match="workers"):
        locate_stream(sim_bundle, workers=0)


def test_scan_counts_every_read(aisle_bundle):
    meta = load_meta(aisle_bundle)
    sc = scan(aisle_bundle / "reads.parquet", meta.survey, meta.poses, meta.catalog,
              batch_rows=333)
    assert sc.n_rows == 24 * 150 and np.all(sc.count == 150) and sc.known.all()
    assert np.all(sc.first_group <= sc.last_group)


def test_stream_reports_the_loaders_recoveries(tmp_path, sim_bundle):
    """Duplicated and out-of-order rows: the stream recovers as the loader does and says
    so (what it counted: the catalogued tags' duplicates), and the result is the
    loader's."""
    import pyarrow as pa

    from tagorder.stream import StreamStats

    root = tmp_path / "b"
    root.mkdir()
    for f in sim_bundle.iterdir():
        if f.name != "reads.parquet":
            (root / f.name).write_bytes(f.read_bytes())
    t = pq.read_table(sim_bundle / "reads.parquet")
    n = t.num_rows
    rows = np.concatenate([np.arange(n), np.arange(0, n, 97)])  # duplicates
    rows[[10, 11]] = rows[[11, 10]]  # two rows out of time order
    pq.write_table(t.take(pa.array(rows)), root / "reads.parquet", row_group_size=1500)
    ref_bundle = load_bundle(root)
    st = StreamStats()
    got = locate_stream(root, batch_rows=1000, stats=st)
    _same(got, locate_bundle(ref_bundle))
    # the stream skips EPCs not in the catalogue, so it counts the catalogued tags' ones
    known = set(ref_bundle.catalog.epc)
    epc = np.array(t.column("epc").to_pylist())
    want = sum(str(e).upper() in known for e in epc[np.arange(0, n, 97)])
    assert 0 < want < len(range(0, n, 97)) and st.duplicates_dropped == want
    assert (f"reads.parquet: {want} exactly duplicated read row(s) (of the catalogued "
            "tags' reads) dropped") in st.notes
    assert any("not in time order" in x for x in st.notes)
    assert any("not in time order" in x for x in ref_bundle.notes)
