"""Streaming per tag from Parquet row groups gives locate_bundle's result, with memory
bounded by the tags in flight, not by the survey."""

import tracemalloc

import numpy as np
import pyarrow.parquet as pq
import pytest

from tagorder.bench.aisle import write_aisle_bundle
from tagorder.errors import BundleError
from tagorder.io import load_bundle, write_bundle
from tagorder.pipeline import locate_bundle, open_source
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


def _set_phases(src, dst, rows, value, row_group_size):
    """``src``'s reads with the phase of ``rows`` set to ``value``, written to ``dst``."""
    t = pq.read_table(src)
    ph = t.column("phase_rad").to_numpy().copy()
    ph[rows] = value
    pq.write_table(t.set_column(t.schema.get_field_index("phase_rad"), "phase_rad", [ph]),
                   dst, row_group_size=row_group_size)


def test_bad_rows_are_named_like_the_loader_names_them(tmp_path, sim_bundle):
    root = tmp_path / "bad"
    write_bundle(load_bundle(sim_bundle), root, reads_format="parquet")
    _set_phases(sim_bundle / "reads.parquet", root / "reads.parquet", [2345], 7.0, 1000)
    with pytest.raises(BundleError) as ref:
        load_bundle(root)
    with pytest.raises(BundleError) as got:
        locate_stream(root, batch_rows=700)
    assert (got.value.row, got.value.column) == (ref.value.row, ref.value.column) == (
        2346, "phase_rad")


def test_bad_rows_are_named_alike_when_workers_read_their_groups(tmp_path):
    """Workers reading their own row groups: the first task to fail (the first in file
    order) names the row the loader names, also when the bad row is in a group a task
    only reads into (its tags' last reads) and in the group owning it."""
    root = _aisle_recoveries(tmp_path / "a")
    _set_phases(root / "reads.parquet", root / "reads.parquet", [1700, 2900], np.nan, 800)
    assert open_source(root).remote(32, min_tasks=4) is not None
    with pytest.raises(BundleError) as ref:
        load_bundle(root)
    with pytest.raises(BundleError) as far:
        locate_stream(root, workers=2)
    assert (far.value.row, far.value.column) == (ref.value.row, ref.value.column) == (
        1701, "phase_rad")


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


def _copy_meta(src, root):
    """A new bundle directory ``root`` with every file of ``src`` but its reads."""
    root.mkdir()
    for f in src.iterdir():
        if f.name != "reads.parquet":
            (root / f.name).write_bytes(f.read_bytes())


def _recoveries_bundle(root, sim_bundle, row_group_size=1500):
    """sim_bundle with every 97th row duplicated and rows 10 and 11 swapped."""
    import pyarrow as pa

    _copy_meta(sim_bundle, root)
    t = pq.read_table(sim_bundle / "reads.parquet")
    n = t.num_rows
    rows = np.concatenate([np.arange(n), np.arange(0, n, 97)])  # duplicates
    rows[[10, 11]] = rows[[11, 10]]  # two rows out of time order
    pq.write_table(t.take(pa.array(rows)), root / "reads.parquet",
                   row_group_size=row_group_size)
    return root


def _aisle_recoveries(root, row_group_size=800):
    """A 480-tag time-ordered aisle (7 680 rows; a tag's reads span ~3 of its 10 row
    groups) with every 97th row duplicated, rows 10 and 11 swapped and every 50th row's
    EPC a stray's (not in the catalogue)."""
    import pyarrow as pa

    src = write_aisle_bundle(root.with_name(root.name + "-src"), 480, reads_per_tag=16)
    _copy_meta(src, root)
    t = pq.read_table(src / "reads.parquet")
    n = t.num_rows
    epc = np.array(t.column("epc").to_pylist())
    epc[::50] = "E2FFFFFFFFFFFFFFFFFFFFFF"
    t = t.set_column(t.schema.get_field_index("epc"), "epc", [epc])
    rows = np.sort(np.concatenate([np.arange(n), np.arange(0, n, 97)]))  # duplicates
    rows[[10, 11]] = rows[[11, 10]]  # two rows out of time order
    pq.write_table(t.take(pa.array(rows)), root / "reads.parquet",
                   row_group_size=row_group_size)
    return root


def test_stream_reports_the_loaders_recoveries(tmp_path, sim_bundle):
    """Duplicated and out-of-order rows: the stream recovers as the loader does and says
    so (what it counted: the catalogued tags' duplicates), and the result is the
    loader's."""
    from tagorder.stream import StreamStats

    root = _recoveries_bundle(tmp_path / "b", sim_bundle)
    t = pq.read_table(sim_bundle / "reads.parquet")
    n = t.num_rows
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


def _messy_bundle(root, poses, *, calibrated):
    """Four tags read by two antennas with body offsets (x, y and z, so the heading
    rotates them), written by write_bundle as Parquet: three with rows out of time
    order, exact duplicates, tied times that are not duplicates and missing RSSI; the
    fourth's rows in strictly increasing time (interleaved with the others')."""
    from tagorder.model import Antenna, Bundle, Reads, SpeedCalibration, Survey

    rng = np.random.default_rng(11)
    n, m = 300, 60
    rssi = np.round(rng.uniform(-70.0, -40.0, n + m), 1)
    rssi[rng.choice(n, 20, replace=False)] = np.nan
    cols = {"time_s": np.round(rng.uniform(0.0, 6.0, n), 1),  # rounded: times shared
            "epc": np.array(["E2A1", "E2B2", "E2C3"])[rng.integers(0, 3, n)],
            "antenna": rng.integers(1, 3, n + m),
            "frequency_hz": 920.625e6 + 0.25e6 * rng.integers(0, 16, n + m),
            "phase_rad": rng.uniform(0.0, 2 * np.pi, n + m), "rssi_dbm": rssi,
            "channel": rng.integers(1, 17, n + m)}
    rows = np.concatenate([np.arange(n), rng.choice(n, 25, replace=False)])  # duplicates
    cols = {k: v[rows] if len(v) == n else np.concatenate([v[:n][rows], v[n:]])
            for k, v in cols.items()}
    cols["time_s"] = np.concatenate([cols["time_s"], np.sort(rng.uniform(0.0, 6.0, m))])
    cols["epc"] = np.concatenate([cols["epc"], np.full(m, "E2D4")])
    # the fourth tag's rows, in order, at random places among the others'
    at = np.sort(rng.integers(0, len(rows), m))
    order = np.argsort(np.concatenate([np.arange(len(rows)), at - 0.5]), kind="stable")
    reads = Reads.from_columns(**{k: v[order] for k, v in cols.items()}, sort=False)
    survey = Survey(
        antennas={1: Antenna(np.array([0.05, -0.02, 0.4]), np.array([0.0, 1.0, 0.0])),
                  2: Antenna(np.array([-0.03, 0.07, 1.2]), np.array([0.0, 1.0, 0.0]))},
        speed_calibration=SpeedCalibration(0.1, 10.0, 1.03) if calibrated else None)
    return write_bundle(Bundle(survey=survey, reads=reads, poses=poses), root,
                        reads_format="parquet")


@pytest.mark.parametrize("still", [False, True])
def test_positions_resolved_per_batch_equal_per_tag(tmp_path, still):
    """Each streamed tag's antenna positions (resolved once per batch, then split by EPC,
    merged across batches, sorted by time and de-duplicated with the other columns) are
    bit for bit antenna_positions of the tag's own reads; and the whole tag is what
    tag_reads makes of the tag's rows without them (the per-tag path)."""
    from tagorder.model import Poses
    from tagorder.model.geometry import antenna_positions
    from tagorder.pipeline import readers
    from tagorder.pipeline.files import reads_file

    pt = np.linspace(-0.5, 6.5, 15)
    poses = (Poses.still(0.2, -0.1, 0.05, 0.7) if still else
             Poses(pt, 0.1 * pt, 0.02 * pt**2, np.zeros_like(pt), 0.4 * np.sin(pt)))
    root = _messy_bundle(tmp_path / "m", poses, calibrated=not still)
    meta = load_meta(root)
    sc = readers.scan(reads_file(root, batch_rows=40), meta.survey, meta.poses, None)
    st = StreamStats()
    tags = list(readers.iter_tags(sc, meta.survey, meta.poses, stats=st))
    assert st.n_batches > 5 and len(tags) == 4 and st.duplicates_dropped == 25
    assert any("not in time order" in x for x in st.notes)
    # the tags' rows as read, without positions: the per-tag path of tag_reads
    rows: dict[int, list] = {}
    for _, codes, cols, _ in readers.checked_batches(sc, meta.survey, meta.poses):
        for code, part in readers._by_code(codes, cols):
            rows.setdefault(code, []).append(part)
    (whole,) = readers.partition_groups(sc, 1)  # one task: every tag, every group
    remote = readers.read_task(sc, meta.survey, meta.poses, whole)[0]
    fields = ("time_s", "epc_index", "epcs", "antenna", "frequency_hz", "phase_rad",
              "rssi_dbm", "channel", "doppler_hz", "antenna_xyz_m")
    for tag, far in zip(tags, remote, strict=True):
        r = tag.reads
        steps = np.diff(r.time_s)
        assert np.all(steps > 0) if tag.epc == "E2D4" else np.any(steps == 0)
        want = antenna_positions(meta.poses, meta.survey, r.time_s, r.antenna)
        assert r.antenna_xyz_m.dtype == want.dtype and r.antenna_xyz_m.shape == want.shape
        assert r.antenna_xyz_m.tobytes() == want.tobytes()
        parts = rows[int(np.flatnonzero(sc.epcs == tag.epc)[0])]
        merged = {k: np.concatenate([p[k] for p in parts]) for k in parts[0]}
        assert readers.XYZ not in merged
        ref = readers.tag_reads(tag.epc, merged, meta.survey, meta.poses).reads
        for other in (ref, far.reads):
            for f in fields:
                a, b = getattr(r, f), getattr(other, f)
                assert a.dtype == b.dtype and a.shape == b.shape, f
                assert a.tobytes() == b.tobytes(), f


# ------------------------------------------------------------------------ remote reading
def test_workers_reading_their_own_groups_equal_the_stream(tmp_path):
    """Pass 2 split into tasks of row groups (what Processes and Dask workers read):
    every known tag is read by exactly one task, bit for bit as the stream reads it, and
    the tasks' counters and notes, joined in order, are the stream's (duplicates,
    out-of-order rows at a group boundary, strays skipped)."""
    from tagorder.pipeline import readers
    from tagorder.pipeline.sources import StreamSource

    root = _aisle_recoveries(tmp_path / "b")
    ref = StreamSource(root)
    ref_tags = list(ref.tags())
    src = StreamSource(root)
    sc = src.scan
    assert sc.n_groups == len(sc.group_rows) >= 10 and sc.group_rows.sum() == sc.n_rows
    remote = src.remote(12, min_tasks=4, split_last=2)
    parts = remote.parts
    # the own ranges tile the file; each known EPC is placed once, by the task owning
    # its first group, which reads every group holding its reads
    assert [g for p in parts for g in p.own] == list(range(sc.n_groups))
    codes = np.concatenate([p.codes for p in parts])
    assert sorted(codes) == list(np.flatnonzero(sc.known))
    for p in parts:
        assert all(p.read.start <= sc.first_group[c] and sc.last_group[c] < p.read.stop
                   for c in p.codes)
    assert len(parts[-1].own) == 0 and len(parts[-1]) > 0  # split: ends together
    got = []
    for p in parts:
        tags, stats, check = readers.read_task(sc, src.survey, src.poses, p)
        assert [t.epc for t in tags] == sorted(str(sc.epcs[c]) for c in p.codes)
        got.extend(tags)
        remote.done(stats, check)
    remote.close()
    got.sort(key=lambda t: t.epc)
    assert [t.epc for t in got] == sorted(t.epc for t in ref_tags)
    by_epc = {t.epc: t for t in ref_tags}
    for t in got:
        a, b = t.reads, by_epc[t.epc].reads
        for f in ("time_s", "antenna", "frequency_hz", "phase_rad", "rssi_dbm", "channel",
                  "antenna_xyz_m"):
            x, y = getattr(a, f), getattr(b, f)
            assert (x is None) == (y is None), f
            assert x is None or (x.dtype == y.dtype and x.tobytes() == y.tobytes()), f
    for k in ("n_rows", "n_batches", "n_tags", "duplicates_dropped"):
        assert getattr(src.stats, k) == getattr(ref.stats, k), k
    assert src.stats.duplicates_dropped > 0
    assert src.notes == ref.notes and any("not in time order" in x for x in src.notes)


def test_row_checks_join_in_file_order():
    from tagorder.pipeline.readers import RowCheck

    def check(t, f=(9e8,)):
        c = RowCheck()
        c.see(np.array(t, dtype=float), np.array(f))
        return c

    a = check([1.0, 2.0, 3.0])
    a.then(RowCheck())  # a part owning no group changes nothing
    a.then(check([3.0, 4.0], [5e5]))
    assert not a.unsorted and a.low_f_hz == 5e5 and (a.first_t_s, a.last_t_s) == (1.0, 4.0)
    a.then(check([3.5]))  # steps down across the boundary
    assert a.unsorted
    b = RowCheck()
    b.then(check([2.0, 1.0]))
    assert b.unsorted and b.first_t_s == 2.0


def test_two_workers_reading_their_own_groups_equal_locate_bundle(tmp_path):
    root = _aisle_recoveries(tmp_path / "b")
    assert open_source(root).remote(32, min_tasks=4) is not None
    st, ref_st = StreamStats(), StreamStats()
    got = locate_stream(root, workers=2, stats=st)
    ref = locate_stream(root, stats=ref_st)
    _same(got, locate_bundle(load_bundle(root)))
    _same(got, ref)
    for k in ("n_rows", "n_batches", "n_tags", "duplicates_dropped"):
        assert getattr(st, k) == getattr(ref_st, k), k


def test_antenna_extent_is_the_extent_of_every_placed_read():
    """The scan's extent (placing only each port's extreme poses when the heading is one
    value) is bit for bit the extent of every read placed: random tracks with constant
    and varying columns, one pose or several, one to three ports with offsets, a speed
    calibration, reads outside the poses' span."""
    from tagorder.model import Antenna, Poses, SpeedCalibration, Survey
    from tagorder.model.geometry import antenna_extent, antenna_positions, extent

    rng = np.random.default_rng(1)
    shortcut = 0
    for _ in range(300):
        n_poses = int(rng.integers(1, 8))
        pt = np.sort(rng.uniform(0.0, 10.0, n_poses))
        cols = [rng.normal(size=n_poses) if rng.random() < 0.6
                else np.full(n_poses, rng.normal()) for _ in range(3)]
        one_heading = rng.random() < 0.7
        shortcut += one_heading
        h = np.full(n_poses, rng.normal()) if one_heading else rng.normal(size=n_poses)
        poses = Poses(pt, *cols, h)
        ports = rng.choice(8, int(rng.integers(1, 4)), replace=False) + 1
        survey = Survey(
            antennas={int(p): Antenna(0.1 * rng.normal(size=3), np.array([0.0, 1.0, 0.0]))
                      for p in ports},
            speed_calibration=SpeedCalibration(0.1, 10.0, 1.03) if rng.random() < 0.3
            else None)
        n = int(rng.integers(1, 500))
        t = rng.uniform(-1.0, 11.0, n)
        ant = rng.choice(ports, n)
        got = antenna_extent(poses, survey, t, ant)
        want = extent(antenna_positions(poses, survey, t, ant))
        assert got[0].tobytes() == want[0].tobytes() and got[1].tobytes() == want[1].tobytes()
    assert shortcut > 150


def test_tags_read_all_survey_long_are_streamed_from_here(tmp_path):
    """A reference tag read the whole survey long, or rows shuffled, would make a task read
    (and hold) the whole file: then the workers are sent the tags, and the result is the
    same as in process."""
    import pyarrow as pa

    root = write_aisle_bundle(tmp_path / "a", 480, reads_per_tag=16, row_group_rows=800)
    assert open_source(root).remote(32, min_tasks=4) is not None
    t = pq.read_table(root / "reads.parquet")
    n = t.num_rows
    epc = np.array(t.column("epc").to_pylist())
    epc[::25] = epc[0]  # the first tag read all survey long
    ref_tag = t.set_column(t.schema.get_field_index("epc"), "epc", [epc])
    rng = np.random.default_rng(4)
    for name, table in (("reference", ref_tag),
                        ("shuffled", t.take(pa.array(rng.permutation(n))))):
        b = tmp_path / name
        _copy_meta(root, b)
        pq.write_table(table, b / "reads.parquet", row_group_size=800)
        assert open_source(b).remote(32, min_tasks=4) is None, name
        _same(locate_stream(b, "grssi", workers=2), locate_bundle(load_bundle(b), "grssi"))


def test_a_non_hex_epc_is_named_like_the_loader_names_it(tmp_path, sim_bundle):
    """Two EPCs that are not hexadecimal, the later row's value first in the row group's
    dictionary: both passes name the first row holding one, as the loader does."""
    import pyarrow as pa

    t = pq.read_table(sim_bundle / "reads.parquet")
    epc = np.array(t.column("epc").to_pylist(), dtype=object)
    epc[[3100, 2200]] = ["E2-BAD-1", "E2-BAD-0"]
    dict_first = pa.array(["E2-BAD-1", *sorted(set(epc) - {"E2-BAD-1"})]).dictionary_encode()
    col = pa.DictionaryArray.from_arrays(
        pa.array([dict_first.dictionary.to_pylist().index(e) for e in epc], pa.int32()),
        dict_first.dictionary)
    root = tmp_path / "bad"
    _copy_meta(sim_bundle, root)
    pq.write_table(t.set_column(t.schema.get_field_index("epc"), "epc", col),
                   root / "reads.parquet", row_group_size=4000)
    with pytest.raises(BundleError) as ref:
        load_bundle(root)
    with pytest.raises(BundleError) as got:
        locate_stream(root)
    assert (got.value.row, got.value.column) == (ref.value.row, ref.value.column) == (
        2201, "epc")
    assert "E2-BAD-0" in str(got.value)


def test_the_stream_module_imports_nothing_heavy_until_used():
    """``python -m tagorder.stream`` starts the workers' fork server before the pipeline,
    numpy and pyarrow load: importing the module loads none of them; its names still
    resolve (lazily), and its default method is the pipeline's (one constant)."""
    import subprocess
    import sys

    code = ("import sys, tagorder.stream as s; "
            "print(sorted(m for m in ('numpy', 'pyarrow', 'numba', 'tagorder.pipeline') "
            "if m in sys.modules))")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                         check=True).stdout.strip()
    assert out == "[]"
    import tagorder.stream as s
    from tagorder.pipeline import DEFAULT_METHOD
    from tagorder.pipeline.readers import StreamStats as RS

    assert s.DEFAULT_METHOD == DEFAULT_METHOD and s.StreamStats is RS
    with pytest.raises(AttributeError):
        s.no_such_name  # noqa: B018


def test_stream_and_memory_sources_count_the_same_tags(sim_bundle):
    """Both sources tell the method how many tags it will locate (the catalogued ones:
    the two stray EPCs are not among them), which the default method's baseline sampling
    depends on."""
    from tagorder.pipeline.sources import MemorySource, StreamSource

    assert StreamSource(sim_bundle).context().n_tags == 8
    assert MemorySource(load_bundle(sim_bundle)).context().n_tags == 8
