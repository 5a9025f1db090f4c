"""Reads files in batches, for the streaming sources: Parquet by row group, CSV by block.

Both give record batches of the reads' columns and name the file row of a record the way
:func:`tagorder.io.load_bundle` names it (Parquet: the 1-based record; CSV: the line,
the header being line 1). A CSV that pyarrow's streaming reader refuses is re-read by
the loader's own reader (:func:`tagorder.io._csv.read_csv`), which names the row and
column at fault.
"""

from __future__ import annotations

from collections.abc import Iterator
from pathlib import Path

import pyarrow as pa
import pyarrow.csv as pacsv
import pyarrow.parquet as pq

from tagorder.errors import BundleError
from tagorder.io._csv import NULL_TOKENS, _check_columns, data_row_line, read_csv, read_header
from tagorder.io.bundle import READ_COLUMNS, READS_SPEC

NUMERIC = ("time_s", "antenna", "frequency_hz", "phase_rad")
OPTIONAL = ("rssi_dbm", "channel", "doppler_hz")


class BatchFile:
    """A reads file read in batches (base of :class:`ParquetReads` and :class:`CsvReads`).

    Attributes
    ----------
    path : Path
    columns : list of str
        The known reads columns present in the file.
    batch_rows : int
        Rows per batch (Parquet; CSV batches are blocks of ``block_bytes``).
    """

    path: Path
    columns: list[str]
    batch_rows: int
    random_access = False
    """Whether :meth:`batches` can start at a later group cheaply (Parquet row groups)."""

    def batches(self, columns: list[str], groups: range | None = None
                ) -> Iterator[tuple[int, pa.RecordBatch, int]]:
        """(group, batch, index of the batch's first record) over ``groups`` (default
        all); a batch never spans two groups."""
        raise NotImplementedError

    def row(self, index: int) -> int:
        """The file row of record ``index`` (0-based), as the loader's errors name it."""
        raise NotImplementedError

    def optional(self) -> list[str]:
        return [c for c in OPTIONAL if c in self.columns]


class ParquetReads(BatchFile):
    """``reads.parquet``: groups are row groups, read ``batch_rows`` at a time."""

    random_access = True

    def __init__(self, path: str | Path, batch_rows: int = 262_144) -> None:
        self.path = Path(path)
        self.batch_rows = batch_rows
        try:
            names = pq.ParquetFile(self.path, read_dictionary=["epc"]).schema_arrow.names
        except (pa.ArrowInvalid, OSError) as e:
            raise BundleError(f"not a readable Parquet file ({e})",
                              file=str(self.path)) from None
        missing = [c for c in ("epc", *NUMERIC) if c not in names]
        if missing:
            raise BundleError(f"missing required column(s): {', '.join(missing)}",
                              file=str(self.path), row=1, column=missing[0])
        self.columns = [c for c in names if c in READS_SPEC]

    def batches(self, columns: list[str], groups: range | None = None
                ) -> Iterator[tuple[int, pa.RecordBatch, int]]:
        # a ParquetFile of its own per pass: one shared by threads (a Dask cluster of
        # threads reads several partitions of this file at once) fails in pyarrow's read
        # cache ("ReadRangeCache did not find matching cache entry")
        pf = pq.ParquetFile(self.path, read_dictionary=["epc"])
        groups = groups if groups is not None else range(pf.num_row_groups)
        row0 = sum(pf.metadata.row_group(g).num_rows for g in range(groups.start))
        for rg in groups:
            for batch in pf.iter_batches(batch_size=self.batch_rows, row_groups=[rg],
                                         columns=columns):
                yield rg, batch, row0
                row0 += batch.num_rows

    def row(self, index: int) -> int:
        return int(index) + 1


class CsvReads(BatchFile):
    """``reads.csv`` read by pyarrow's streaming reader in blocks of ``block_bytes``; each
    block is a group (no random access: a later group is reached by reading the ones
    before it)."""

    def __init__(self, path: str | Path, block_bytes: int = 16 << 20) -> None:
        self.path = Path(path)
        self.block_bytes = block_bytes
        self.batch_rows = 0
        file = str(self.path)
        header = read_header(self.path, file)
        _check_columns(header, READS_SPEC, READ_COLUMNS, file)
        self._header = header
        self.columns = [n for n in header if n in READS_SPEC]

    def batches(self, columns: list[str], groups: range | None = None
                ) -> Iterator[tuple[int, pa.RecordBatch, int]]:
        arrow_names = [n if n in READS_SPEC else f"__ignored_{i}"
                       for i, n in enumerate(self._header)]
        types = {"float": pa.float64(), "int": pa.float64(), "str": pa.string()}
        try:
            reader = pacsv.open_csv(
                self.path,
                read_options=pacsv.ReadOptions(column_names=arrow_names, skip_rows=1,
                                               block_size=self.block_bytes),
                convert_options=pacsv.ConvertOptions(
                    column_types={n: types[READS_SPEC[n]] for n in columns},
                    include_columns=list(columns), null_values=list(NULL_TOKENS),
                    strings_can_be_null=False, quoted_strings_can_be_null=False))
            row0 = 0
            g = 0
            while True:
                try:
                    batch = reader.read_next_batch()
                except StopIteration:
                    break
                if batch.num_rows == 0:
                    continue
                if groups is None or g in groups:
                    yield g, batch, row0
                elif g >= groups.stop:
                    break
                row0 += batch.num_rows
                g += 1
        except (pa.ArrowInvalid, pa.ArrowNotImplementedError) as e:
            self._refused(str(e))

    def _refused(self, arrow_error: str) -> None:
        """The loader's reader names the row and column pyarrow refused; when it finds
        nothing wrong (pyarrow is stricter than needed) the file cannot be streamed."""
        read_csv(self.path, READS_SPEC, READ_COLUMNS)
        raise CsvNotStreamable(f"{self.path}: pyarrow's streaming reader refused the file "
                               f"({arrow_error.splitlines()[0]}) but the loader reads it")

    def row(self, index: int) -> int:
        return data_row_line(self.path, int(index))


class CsvNotStreamable(BundleError):
    """A CSV the loader reads but pyarrow's streaming reader does not (then it is loaded
    whole: :func:`tagorder.pipeline.sources.open_source`)."""


def reads_file(root: Path, *, batch_rows: int = 262_144) -> BatchFile:
    """The bundle's reads file, for streaming (the loader's choice and checks)."""
    from tagorder.io.bundle import _reads_path

    p = _reads_path(root)
    return ParquetReads(p, batch_rows) if p.suffix == ".parquet" else CsvReads(p)
