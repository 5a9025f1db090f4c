"""Columnar CSV and Parquet reading with errors that name the file, row and column.

The good path is pyarrow's multithreaded CSV reader (or :mod:`pyarrow.parquet`) and
vectorised checks. Only when pyarrow refuses a file is it re-scanned with Python's
:mod:`csv` module, to find the exact row and column at fault; if that scan finds nothing
wrong (pyarrow is stricter than needed about, e.g., spaces around numbers or newlines
inside quoted fields) the values it parsed are used instead and a note says so.

Row numbers: in a CSV the header is row 1, so the first data row is row 2 (blank lines
are skipped by the reader and counted by the row numbers). Parquet has no header: row
``k`` is its ``k``-th record, 1-based.
"""

from __future__ import annotations

import csv
from pathlib import Path
from typing import Literal

import numpy as np
import pyarrow as pa
import pyarrow.compute as pc
import pyarrow.csv as pacsv
import pyarrow.parquet as pq

from tagorder.errors import BundleError

Kind = Literal["float", "int", "str"]
"""Column kinds. ``int`` columns are parsed as float64 and checked to be integers, so
``1.0`` is accepted for ``1`` and a decimal is reported, not silently truncated."""

NULL_TOKENS = ("", "NA", "N/A", "NaN", "nan", "-nan", "NULL", "null", "None")
"""Cell values read as missing (NaN) in numeric columns. String columns keep them as text."""

_ARROW_TYPES = {"float": pa.float64(), "int": pa.float64(), "str": pa.string()}


class Table:
    """Columns read from one file, with a way to name the file row of an array index.

    Attributes
    ----------
    file : str
        The file's path, as error messages name it.
    columns : dict of str to pyarrow.ChunkedArray
        The known columns present in the file (unknown columns are not read).
    n_rows : int
    notes : list of str
        Recoveries applied while reading.
    """

    def __init__(self, file: str, columns: dict[str, pa.ChunkedArray], n_rows: int,
                 fmt: Literal["csv", "parquet"], notes: list[str] | None = None) -> None:
        self.file = file
        self.columns = columns
        self.n_rows = n_rows
        self.fmt = fmt
        self.notes = notes or []

    def __contains__(self, name: str) -> bool:
        return name in self.columns

    def numpy(self, name: str) -> np.ndarray:
        """A numeric column as float64, missing values as NaN, shape (n_rows,)."""
        col = self.columns[name]
        if col.null_count:
            col = pc.fill_null(col, np.nan)
        return np.asarray(col.to_numpy(), dtype=np.float64)

    def row_of(self, index: int) -> int:
        """The 1-based file row of data record ``index`` (0-based).

        When the file has exactly one line per record (no blank lines, no newlines inside
        quoted fields: checked by counting newlines) that is ``index + 2``; otherwise the
        file is scanned with :mod:`csv` up to the record. Only used on error paths.
        """
        if self.fmt == "parquet":
            return int(index) + 1
        path = Path(self.file)
        data = path.read_bytes()
        n_lines = data.count(b"\n") + (0 if data.endswith(b"\n") else 1)
        if n_lines == self.n_rows + 1:
            return int(index) + 2
        return data_row_line(path, int(index))

    def error(self, message: str, index: int | None, column: str | None) -> BundleError:
        """A :class:`BundleError` for record ``index`` (None: the file as a whole)."""
        row = None if index is None else self.row_of(index)
        return BundleError(message, file=self.file, row=row, column=column)


# ---------------------------------------------------------------------------- helpers
def first(mask: np.ndarray) -> int | None:
    """Index of the first True, or None."""
    hits = np.flatnonzero(mask)
    return int(hits[0]) if len(hits) else None


def data_row_line(path: Path, index: int) -> int:
    """The line number of the ``index``-th (0-based) non-blank data record of a CSV.

    Only used on error paths: scans the file with :mod:`csv` up to that record.
    """
    with open(path, encoding="utf-8-sig", errors="replace", newline="") as f:
        reader = csv.reader(f)
        next(reader, None)
        k = -1
        for row in reader:
            if not row:
                continue
            k += 1
            if k == index:
                return reader.line_num
    return index + 2  # pragma: no cover - index beyond the file


def read_header(path: Path, file: str) -> list[str]:
    """The header row of a CSV, names stripped of surrounding spaces."""
    with open(path, "rb") as f:
        raw = f.readline()
    try:
        line = raw.decode("utf-8-sig")
    except UnicodeDecodeError as e:
        raise BundleError(f"header is not UTF-8 text ({e.reason})", file=file, row=1) from None
    if not line.strip():
        if path.stat().st_size == 0:
            raise BundleError("empty file (expected a header row)", file=file, row=1)
        raise BundleError("row 1 is blank (expected a header row)", file=file, row=1)
    return [name.strip() for name in next(csv.reader([line]))]


def _check_columns(header: list[str], spec: dict[str, Kind], required: tuple[str, ...],
                   file: str, *, row: int | None = 1) -> None:
    seen: set[str] = set()
    for name in header:
        if name in spec and name in seen:
            raise BundleError(f"column '{name}' appears twice in the header", file=file,
                              row=row, column=name)
        seen.add(name)
    for name in required:
        if name not in seen:
            raise BundleError(f"missing required column '{name}' (header: {', '.join(header)})",
                              file=file, row=row, column=name)


# ---------------------------------------------------------------------------- CSV
def read_csv(path: Path, spec: dict[str, Kind], required: tuple[str, ...]) -> Table:
    """Read the known columns of a CSV with pyarrow.

    Parameters
    ----------
    path : Path
    spec : dict
        Known columns and their kinds; others in the file are ignored.
    required : tuple of str
        Columns that must be present.

    Raises
    ------
    BundleError
        Empty file, missing column, header only, wrong number of fields, a value that is
        not a number in a numeric column (naming the row and column).
    """
    file = str(path)
    header = read_header(path, file)
    _check_columns(header, spec, required, file)
    arrow_names = [n if n in spec else f"__ignored_{i}" for i, n in enumerate(header)]
    include = [n for n in header if n in spec]
    try:
        table = pacsv.read_csv(
            path,
            read_options=pacsv.ReadOptions(column_names=arrow_names, skip_rows=1),
            convert_options=pacsv.ConvertOptions(
                column_types={n: _ARROW_TYPES[spec[n]] for n in include},
                include_columns=include,
                null_values=list(NULL_TOKENS),
                strings_can_be_null=False,
                quoted_strings_can_be_null=False,
            ),
        )
    except (pa.ArrowInvalid, pa.ArrowNotImplementedError) as e:
        return _python_read(path, header, spec, include, arrow_error=str(e))
    if table.num_rows == 0:
        raise BundleError("no data rows (header only)", file=file, row=2)
    return Table(file, {n: table.column(n) for n in include}, table.num_rows, "csv")


def _python_read(path: Path, header: list[str], spec: dict[str, Kind], include: list[str],
                 *, arrow_error: str) -> Table:
    """The error path: re-scan with :mod:`csv`, raising at the first bad row and column."""
    file = str(path)
    idx = {n: header.index(n) for n in include}
    values: dict[str, list] = {n: [] for n in include}
    null = set(NULL_TOKENS)
    n_fields = len(header)
    try:
        with open(path, encoding="utf-8-sig", newline="") as f:
            reader = csv.reader(f)
            next(reader, None)
            for row in reader:
                if not row:
                    continue
                line = reader.line_num
                if len(row) != n_fields:
                    if len(row) < n_fields:
                        missing = header[len(row)]
                        raise BundleError(
                            f"row has {len(row)} fields, the header has {n_fields} "
                            f"(truncated line?): no value for '{missing}'",
                            file=file, row=line, column=missing)
                    raise BundleError(
                        f"row has {len(row)} fields, the header has {n_fields}",
                        file=file, row=line, column=None)
                for name in include:
                    cell = row[idx[name]]
                    if spec[name] == "str":
                        values[name].append(cell)
                        continue
                    s = cell.strip()
                    if s in null:
                        values[name].append(np.nan)
                        continue
                    try:
                        if "_" in s:  # Python's float() accepts 1_000; pyarrow does not
                            raise ValueError(s)
                        values[name].append(float(s))
                    except ValueError:
                        raise BundleError(f"not a number: {cell!r}", file=file, row=line,
                                          column=name) from None
    except UnicodeDecodeError as e:
        line = path.read_bytes()[: e.start].count(b"\n") + 1
        raise BundleError(f"not UTF-8 text ({e.reason})", file=file, row=line) from None
    except csv.Error as e:
        raise BundleError(f"CSV syntax error: {e}", file=file, row=reader.line_num) from None
    n = len(values[include[0]]) if include else 0
    if n == 0:
        raise BundleError("no data rows (header only)", file=file, row=2)
    cols = {}
    for name in include:
        if spec[name] == "str":
            cols[name] = pa.chunked_array([pa.array(values[name], type=pa.string())])
        else:
            cols[name] = pa.chunked_array([pa.array(np.asarray(values[name], dtype=np.float64))])
    note = (f"{path.name}: pyarrow could not read it ({arrow_error.strip().splitlines()[0]}); "
            "read with the slower Python csv reader instead")
    return Table(file, cols, n, "csv", notes=[note])


# ---------------------------------------------------------------------------- Parquet
def read_parquet(path: Path, spec: dict[str, Kind], required: tuple[str, ...]) -> Table:
    """Read the known columns of a Parquet file; types are checked and cast like CSV's.

    String columns must hold strings (an EPC stored as a number is an error: its leading
    zeros are gone). Numeric columns must hold numbers (or booleans, not accepted).
    """
    file = str(path)
    try:
        pf = pq.ParquetFile(path)
    except (pa.ArrowInvalid, OSError) as e:
        raise BundleError(f"not a readable Parquet file ({e})", file=file) from None
    schema = pf.schema_arrow
    header = list(schema.names)
    _check_columns(header, spec, required, file, row=None)
    include = [n for n in header if n in spec]
    try:
        table = pf.read(columns=include)
    except (pa.ArrowInvalid, OSError) as e:
        raise BundleError(f"not a readable Parquet file ({e})", file=file) from None
    if table.num_rows == 0:
        raise BundleError("no data rows", file=file, row=1)
    cols: dict[str, pa.ChunkedArray] = {}
    for name in include:
        col = table.column(name)
        t = col.type
        if pa.types.is_dictionary(t):
            col = col.cast(t.value_type)
            t = t.value_type
        if spec[name] == "str":
            if pa.types.is_large_string(t):
                col = col.cast(pa.string())
            elif not pa.types.is_string(t):
                raise BundleError(
                    f"column must hold strings, not {t} (an EPC stored as a number loses "
                    "its leading zeros and letters)", file=file, row=1, column=name)
        else:
            if not (pa.types.is_integer(t) or pa.types.is_floating(t)):
                raise BundleError(f"column must hold numbers, not {t}", file=file, row=1,
                                  column=name)
            col = col.cast(pa.float64())
        cols[name] = col
    return Table(file, cols, table.num_rows, "parquet")


def read_table(path: Path, spec: dict[str, Kind], required: tuple[str, ...]) -> Table:
    """:func:`read_csv` or :func:`read_parquet` by the file's suffix."""
    if path.suffix == ".parquet":
        return read_parquet(path, spec, required)
    return read_csv(path, spec, required)
