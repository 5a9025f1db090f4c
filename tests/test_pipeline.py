"""One pipeline, any bundle, any executor: the same survey as Parquet, as CSV and as an
ItemTest export gives the in-memory result on the streaming, worker-process and Dask
paths, and bad input is named (file, row, column) on every path as the loader names it."""

import os
from pathlib import Path

import numpy as np
import pytest

from tagorder.errors import BundleError
from tagorder.io import import_itemtest, load_bundle, write_bundle
from tagorder.pipeline import InProcess, Processes, locate, locate_bundle, open_source
from tagorder.pipeline.files import CsvReads
from tagorder.pipeline.readers import scan
from tagorder.pipeline.sources import MemorySource, StreamSource, load_meta
from tagorder.sim import simulate


@pytest.fixture(scope="module")
def survey(tmp_path_factory):
    """One simulated shelf (a catalogue, a stray tag) written as Parquet and as CSV."""
    b = simulate("mobitagbot-low", seed=6, n_tags=6, n_stray_tags=1)
    d = tmp_path_factory.mktemp("p")
    return {"bundle": b,
            "parquet": write_bundle(b, d / "pq", reads_format="parquet"),
            "csv": write_bundle(b, d / "csv")}


def _same(a, b):
    assert a.to_json() == b.to_json()
    assert a.ignored == b.ignored and a.notes == b.notes


def _executor(name):
    if name == "dask":
        pytest.importorskip("dask.distributed")
        from tagorder.pipeline.dask import DaskCluster

        return DaskCluster(workers=2, processes=False, batch_tags=2)
    return InProcess() if name == "stream" else Processes(2, batch_tags=2)


@pytest.mark.parametrize("form", ["parquet", "csv"])
@pytest.mark.parametrize("executor", ["stream", "processes", "dask"])
def test_every_form_on_every_executor_equals_in_memory(survey, form, executor):
    ref = locate_bundle(load_bundle(survey[form]))
    src = open_source(survey[form])
    assert isinstance(src, StreamSource)
    got = locate(src, executor=_executor(executor))
    _same(got, ref)
    assert len(got.tags) >= 5 and len(got.ignored) == 1


def test_csv_streams_block_by_block(survey, tmp_path):
    """A small block size: the CSV is read in many blocks, the tags are handed on as their
    last block is read, and the result is the loader's."""
    meta = load_meta(survey["csv"])
    sc = scan(CsvReads(survey["csv"] / "reads.csv", block_bytes=4096), meta.survey,
              meta.poses, meta.catalog)
    assert sc.last_batch.max() > 10
    src = StreamSource(survey["csv"])
    src.scan = sc
    got = locate(src)
    _same(got, locate_bundle(load_bundle(survey["csv"])))
    assert src.stats.n_batches == sc.last_batch.max() + 1
    assert src.stats.peak_buffered_tags < sc.n_tags  # tags left the buffer early


def _export_itemtest(bundle, path: Path) -> Path:
    """The bundle's reads as an Impinj ItemTest export (MHz, local time stamps)."""
    r = bundle.reads
    lines = ["// Triggers=Disabled, ReaderMode=AutoSetDenseReader",
             "Timestamp,EPC,TID,Antenna,RSSI,Frequency,Hostname,PhaseAngle,DopplerFrequency"]
    base = np.datetime64("2026-03-14T10:00:00.000000")
    for i in range(len(r)):
        ts = base + np.timedelta64(int(round(r.time_s[i] * 1e6)), "us")
        lines.append(f"{ts}-05:00,{r.epcs[r.epc_index[i]]},,{r.antenna[i]},"
                     f"{r.rssi_dbm[i]:.2f},{r.frequency_hz[i] / 1e6:.6f},R,"
                     f"{r.phase_rad[i]:.9f},0")
    path.write_text("\n".join(lines) + "\n")
    return path


@pytest.mark.parametrize("executor", ["processes", "dask"])
def test_itemtest_export_on_the_worker_paths(survey, tmp_path, executor):
    b = survey["bundle"]
    csv = _export_itemtest(b, tmp_path / "export.csv")
    ref = locate_bundle(import_itemtest(csv, survey=b.survey, poses=b.poses))
    src = open_source(csv, survey=b.survey, poses=b.poses)
    assert isinstance(src, MemorySource)
    got = locate(src, executor=_executor(executor))
    _same(got, ref)
    assert len(got.tags) == 7  # no catalogue in an export: the stray tag is located too


def _bad_csv(survey, tmp_path, edit) -> Path:
    root = tmp_path / "bad"
    write_bundle(load_bundle(survey["csv"]), root)
    lines = (root / "reads.csv").read_text().splitlines()
    (root / "reads.csv").write_text("\n".join(edit(lines)) + "\n")
    return root


def _truncated(lines):
    return lines[:-1] + [lines[-1][: len(lines[-1]) // 3]]  # cut mid-row, as a crash does


def _nan_phase(lines):
    header = lines[0].split(",")
    k = header.index("phase_rad")
    cells = lines[400].split(",")
    cells[k] = "NaN"
    return lines[:400] + [",".join(cells)] + lines[401:]


@pytest.mark.parametrize("edit", [_truncated, _nan_phase])
@pytest.mark.parametrize("executor", ["stream", "processes", "dask"])
def test_bad_csv_is_named_on_every_path(survey, tmp_path, edit, executor):
    root = _bad_csv(survey, tmp_path, edit)
    with pytest.raises(BundleError) as ref:
        load_bundle(root)
    with pytest.raises(BundleError) as got:
        locate(open_source(root), executor=_executor(executor))
    want = (ref.value.file, ref.value.row, ref.value.column)
    assert (got.value.file, got.value.row, got.value.column) == want
    assert want[1] is not None and want[2] is not None


@pytest.mark.parametrize("executor", ["stream", "processes", "dask"])
def test_nan_phase_in_parquet_is_named_on_every_path(survey, tmp_path, executor):
    import pyarrow.parquet as pq

    t = pq.read_table(survey["parquet"] / "reads.parquet")
    ph = t.column("phase_rad").to_numpy().copy()
    ph[321] = np.nan
    root = tmp_path / "nan"
    write_bundle(load_bundle(survey["parquet"]), root, reads_format="parquet")
    pq.write_table(t.set_column(t.schema.get_field_index("phase_rad"), "phase_rad", [ph]),
                   root / "reads.parquet", row_group_size=500)
    with pytest.raises(BundleError) as ref:
        load_bundle(root)
    with pytest.raises(BundleError) as got:
        locate(open_source(root), executor=_executor(executor))
    assert (got.value.row, got.value.column) == (ref.value.row, ref.value.column) == (
        322, "phase_rad")


def test_whole_survey_methods_run_in_process_only(survey):
    ref = locate_bundle(load_bundle(survey["parquet"]), "stpp")
    _same(locate(open_source(survey["parquet"]), "stpp"), ref)
    with pytest.raises(ValueError, match="compares tags"):
        locate(open_source(survey["parquet"]), "stpp", executor=Processes(2))


def test_parquet_reads_may_be_read_by_threads_at_once(tmp_path):
    """A Dask cluster of threads reads several partitions of one reads.parquet at once
    through one ParquetReads: every pass gets all its rows (a shared ParquetFile failed
    in pyarrow's read cache, 'ReadRangeCache did not find matching cache entry')."""
    import threading

    from tagorder.bench.aisle import write_aisle_bundle
    from tagorder.pipeline.files import ParquetReads

    root = write_aisle_bundle(tmp_path / "a", 200, reads_per_tag=500, row_group_rows=5000)
    reads = ParquetReads(root / "reads.parquet", batch_rows=1000)
    cols = ["epc", "time_s", "antenna", "frequency_hz", "phase_rad"]
    n_groups = 100_000 // 5000
    want = {k: sum(b.num_rows for _, b, _ in reads.batches(cols, range(k, n_groups, 4)))
            for k in range(4)}
    got: dict[int, list[int]] = {k: [] for k in range(4)}
    errors: list[str] = []

    def work(k: int) -> None:
        try:
            for _ in range(5):
                got[k].append(sum(b.num_rows for _, b, _ in
                                  reads.batches(cols, range(k, n_groups, 4))))
        except Exception as exc:  # recorded: the assertion below names it
            errors.append(repr(exc))

    threads = [threading.Thread(target=work, args=(k,)) for k in range(4)]
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    assert errors == []
    assert got == {k: [want[k]] * 5 for k in range(4)}


@pytest.mark.skipif(bool(os.environ.get("TAGORDER_SPAWN")), reason="spawned workers asked for")
def test_workers_fork_from_a_server_that_warmed_up():
    """A worker of Processes was forked from the fork server, whose preloaded warm-up ran
    (a silent failure would only cost start-up time, so it is checked here)."""
    import multiprocessing as mp

    from tagorder.pipeline.executors import worker_warmed
    from tagorder.pipeline.warm import warm_up

    if "forkserver" not in mp.get_all_start_methods():
        pytest.skip("no fork server on this platform")
    assert warm_up()
    with Processes(1) as ex:
        ex.start(len)
        assert ex._pool is not None
        assert ex._pool.submit(worker_warmed).result(timeout=300) is True
