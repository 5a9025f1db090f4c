"""Read and write survey bundles (``tagorder-survey/1``, see survey-format.md).

A bundle is a directory: ``survey.json``, ``reads.csv`` or ``reads.parquet``,
``poses.csv``, and optionally ``catalog.csv`` and ``truth.json``.

Reading is columnar: pyarrow's CSV reader (EPCs forced to strings, so ``000123`` keeps its
zeros) or :mod:`pyarrow.parquet`, then vectorised checks; no Python loop runs per row on
the good path. Unknown columns are ignored and unknown ``survey.json`` keys are kept in
``Survey.extra``.

Errors
------
Every bad input raises :class:`tagorder.errors.BundleError` naming the file, the 1-based
row (in a CSV the header is row 1, so the first data row is row 2; in Parquet row ``k``
is the ``k``-th record; in JSON the line) and the column (or JSON key) at fault:
missing file; empty file or header only; truncated line / wrong number of fields; missing
column; non-numeric value; EPC not hexadecimal (or stored as a number in Parquet);
missing, infinite or out-of-range phase (it must lie in [0, 2π): exactly 2π is an error);
missing time; non-positive frequency; antenna port not in ``survey.json``; a read more
than :data:`TIME_TOLERANCE_S` outside the poses' time span (unless ``poses.csv`` has a
single row, which means nothing moves); wrong or missing ``format``; malformed JSON;
antenna without ``offset_m``; poses with a missing value or non-increasing time; catalogue
with a duplicate EPC or a duplicate (shelf, position); malformed ``truth.json``.

Recoveries
----------
These are applied silently to the data but never silently to the user: each is recorded
in ``Bundle.notes``.

- Reads not in time order are sorted by ``time_s`` (stable: equal times keep file order).
- Exactly duplicated reads (every known column equal, missing values equal to missing)
  are dropped, keeping the first; the count is noted.
- Exactly duplicated consecutive pose rows are dropped; the count is noted.
- EPCs in lower case are upper-cased; spaces around an EPC are trimmed (noted).
- An antenna without ``boresight`` gets ``[0, 1, 0]``; a non-unit boresight is
  normalised (noted).
- A CSV that pyarrow refuses but Python's :mod:`csv` reads cleanly (spaces around
  numbers, newlines inside quoted fields) is read with the slower reader (noted).
"""

from __future__ import annotations

import json
import math
import os
import re
from pathlib import Path
from typing import Literal

import numpy as np
import pyarrow as pa
import pyarrow.compute as pc
import pyarrow.csv as pacsv
import pyarrow.parquet as pq

from tagorder.errors import BundleError
from tagorder.io._csv import Kind, Table, first, read_csv, read_table
from tagorder.io._meta import load_survey, load_truth, survey_to_json, truth_to_json
from tagorder.model.geometry import resolve_antenna_positions
from tagorder.model.reads import OPTIONAL_READ_COLUMNS, READ_COLUMNS, Reads
from tagorder.model.survey import Bundle, Catalog, Poses, Survey, Truth

SURVEY_FILE = "survey.json"
READS_CSV = "reads.csv"
READS_PARQUET = "reads.parquet"
POSES_FILE = "poses.csv"
CATALOG_FILE = "catalog.csv"
TRUTH_FILE = "truth.json"

TIME_TOLERANCE_S = 1.0
"""How far (seconds) a read may lie before the first or after the last pose. Beyond it
the read's antenna position would be extrapolated from nothing, so it is an error."""

TWO_PI = 2.0 * math.pi
READS_SPEC: dict[str, Kind] = {"time_s": "float", "epc": "str", "antenna": "int",
                               "frequency_hz": "float", "phase_rad": "float",
                               "rssi_dbm": "float", "channel": "int", "doppler_hz": "float"}
POSE_COLUMNS = ("time_s", "x_m", "y_m", "z_m", "heading_rad")
CATALOG_SPEC: dict[str, Kind] = {"epc": "str", "shelf": "str", "position": "int",
                                 "label": "str"}
_HEX = re.compile(r"[0-9A-F]+")

__all__ = ["TIME_TOLERANCE_S", "check_writable", "load_bundle", "load_catalog", "load_poses",
           "load_reads", "load_survey", "load_truth", "write_bundle"]


# ---------------------------------------------------------------------------- checks
def _fail(table: Table, bad: np.ndarray, column: str, message: str,
          values: np.ndarray | None = None) -> None:
    """Raise for the first True of ``bad``; ``{v}`` in ``message`` is that row's value."""
    i = first(bad)
    if i is not None:
        v = "" if values is None else values[i]
        if isinstance(v, np.generic):
            v = v.item()
        raise table.error(message.format(v=v), i, column)


def _integers(table: Table, name: str, *, optional: bool) -> np.ndarray:
    """An ``int`` column as float64 checked to hold integers (NaN allowed if optional)."""
    a = table.numpy(name)
    nan = np.isnan(a)
    if not optional:
        _fail(table, nan, name, "missing value (expected an integer)")
    ok = nan | (np.isfinite(a) & (np.floor(a) == a) & (np.abs(a) < 2**31))
    _fail(table, ~ok, name, "not an integer: {v!r}", a)
    return a


def encode_epcs(table: Table, name: str = "epc") -> tuple[np.ndarray, np.ndarray, list[str]]:
    """Check and dictionary-encode an EPC column.

    Validation runs on the distinct values only (a few thousand, not a million rows).

    Returns
    -------
    epcs : ndarray, shape (n_tags,), str
        Distinct upper-case EPCs, sorted.
    epc_index : ndarray, shape (n_rows,), int32
        Index into ``epcs`` per row.
    notes : list of str
    """
    col = table.columns[name]
    if col.null_count:
        col = pc.fill_null(col, "")
    arr = col.combine_chunks() if col.num_chunks != 1 else col.chunk(0)
    enc = pc.dictionary_encode(arr)
    indices = enc.indices.to_numpy(zero_copy_only=False)
    raw = enc.dictionary.to_pylist()
    clean = [v.strip().upper() for v in raw]
    for code, v in enumerate(clean):
        if not _HEX.fullmatch(v):
            i = first(indices == code)
            raise table.error(f"EPC {raw[code]!r} is not hexadecimal", i, name)
    notes = []
    if any(v != v.strip() for v in raw):
        notes.append(f"{Path(table.file).name}: spaces around EPCs trimmed")
    epcs, inverse = np.unique(np.array(clean, dtype=str), return_inverse=True)
    return epcs, inverse.astype(np.int32)[indices], notes


def _duplicates(cols: list[np.ndarray]) -> np.ndarray | None:
    """Rows equal in every column to an earlier row (NaN equals NaN); ``cols[0]`` is time.

    Only rows sharing a time with another row are compared, so this costs one sort of
    the times when, as usual, times are distinct.
    """
    t = cols[0]
    order = np.argsort(t, kind="stable")
    same = t[order][1:] == t[order][:-1]
    if not same.any():
        return None
    mask = np.zeros(len(t), dtype=bool)
    mask[1:] |= same
    mask[:-1] |= same
    cand = order[mask]
    keys = [cand] + [c[cand] for c in reversed(cols)]
    cand = cand[np.lexsort(keys)]
    eq = np.ones(len(cand) - 1, dtype=bool)
    for c in cols:
        a, b = c[cand][1:], c[cand][:-1]
        eq &= (a == b) | (np.isnan(a) & np.isnan(b))
    if not eq.any():
        return None
    drop = np.zeros(len(t), dtype=bool)
    drop[cand[1:][eq]] = True
    return drop


# ---------------------------------------------------------------------------- loaders
def load_poses(path: str | Path, notes: list[str] | None = None) -> Poses:
    """Read and check ``poses.csv`` (``time_s, x_m, y_m, z_m, heading_rad``).

    Raises
    ------
    BundleError
        A missing value or non-increasing ``time_s`` (naming row and column). Identical
        consecutive rows are dropped instead (noted).
    """
    p = Path(path)
    if not p.is_file():
        raise BundleError("missing required file", file=str(p))
    table = read_csv(p, dict.fromkeys(POSE_COLUMNS, "float"), POSE_COLUMNS)
    notes = [] if notes is None else notes
    notes.extend(table.notes)
    cols = [table.numpy(c) for c in POSE_COLUMNS]
    for name, a in zip(POSE_COLUMNS, cols, strict=True):
        _fail(table, ~np.isfinite(a), name, "missing or non-finite value: {v!r}", a)
    t = cols[0]
    if len(t) > 1:
        stack = np.stack(cols, axis=1)
        same = np.all(stack[1:] == stack[:-1], axis=1)
        step_bad = (t[1:] <= t[:-1]) & ~same
        i = first(step_bad)
        if i is not None:
            raise table.error(f"time_s {float(t[i + 1])!r} does not increase (previous row "
                              f"{float(t[i])!r}); poses must be sorted by time", i + 1, "time_s")
        if same.any():
            keep = np.concatenate(([True], ~same))
            cols = [c[keep] for c in cols]
            notes.append(f"{p.name}: {int(same.sum())} duplicate pose row(s) dropped")
    return Poses(*cols)


def _reads_path(root: Path) -> Path:
    csv_p, pq_p = root / READS_CSV, root / READS_PARQUET
    if csv_p.is_file() and pq_p.is_file():
        raise BundleError("both reads.csv and reads.parquet are present; keep one",
                          file=str(pq_p))
    if pq_p.is_file():
        return pq_p
    if csv_p.is_file():
        return csv_p
    raise BundleError("missing required file (reads.csv or reads.parquet)", file=str(csv_p))


def load_reads(path: str | Path, survey: Survey, poses: Poses | None = None,
               notes: list[str] | None = None) -> Reads:
    """Read and check ``reads.csv`` / ``reads.parquet``.

    Parameters
    ----------
    path : str or Path
        The reads file (``.parquet`` suffix: Parquet, else CSV).
    survey : Survey
        Its ``antennas`` are the ports a read may name.
    poses : Poses, optional
        With more than one pose, every read must lie within the poses' time span
        ± :data:`TIME_TOLERANCE_S`.
    notes : list of str, optional
        Recoveries applied are appended here.

    Returns
    -------
    Reads
        Sorted by time, duplicates dropped, ``antenna_xyz_m`` not resolved.
    """
    p = Path(path)
    if not p.is_file():
        raise BundleError("missing required file", file=str(p))
    notes = [] if notes is None else notes
    table = read_table(p, READS_SPEC, READ_COLUMNS)
    notes.extend(table.notes)

    t = table.numpy("time_s")
    _fail(table, ~np.isfinite(t), "time_s", "missing or non-finite time: {v!r}", t)
    epcs, epc_index, epc_notes = encode_epcs(table, "epc")
    notes.extend(epc_notes)
    ant = _integers(table, "antenna", optional=False)
    ports = np.array(sorted(survey.antennas), dtype=np.float64)
    _fail(table, ~np.isin(ant, ports), "antenna",
          "antenna port {v:g} is not in survey.json's antennas "
          f"({', '.join(str(int(q)) for q in ports)})", ant)
    f = table.numpy("frequency_hz")
    _fail(table, ~(np.isfinite(f) & (f > 0)), "frequency_hz",
          "frequency must be a positive number of hertz, got {v!r}", f)
    if np.min(f) < 1e6:
        notes.append(f"{p.name}: frequencies below 1 MHz (lowest {np.min(f):g} Hz): "
                     "survey-format.md asks for hertz; are these MHz?")
    ph = table.numpy("phase_rad")
    _fail(table, ~(np.isfinite(ph) & (ph >= 0) & (ph < TWO_PI)), "phase_rad",
          "phase {v!r} is outside [0, 2π)", ph)
    rssi = doppler = channel = None
    if "rssi_dbm" in table:
        rssi = table.numpy("rssi_dbm")
        _fail(table, np.isinf(rssi), "rssi_dbm", "RSSI must be finite, got {v!r}", rssi)
    if "doppler_hz" in table:
        doppler = table.numpy("doppler_hz")
        _fail(table, np.isinf(doppler), "doppler_hz", "Doppler must be finite, got {v!r}",
              doppler)
    if "channel" in table:
        channel = _integers(table, "channel", optional=True)
    if poses is not None and len(poses) > 1:
        lo, hi = poses.time_s[0] - TIME_TOLERANCE_S, poses.time_s[-1] + TIME_TOLERANCE_S
        _fail(table, (t < lo) | (t > hi), "time_s",
              "read at time {v!r} s is outside the poses' time span "
              f"[{poses.time_s[0]:g}, {poses.time_s[-1]:g}] s (± {TIME_TOLERANCE_S:g} s)", t)

    nan = np.full(len(t), np.nan)
    drop = _duplicates([t, epc_index.astype(np.float64), ant, f, ph,
                        nan if rssi is None else rssi, nan if channel is None else channel,
                        nan if doppler is None else doppler])
    if drop is not None:
        keep = ~drop
        notes.append(f"{p.name}: {int(drop.sum())} exactly duplicated read row(s) dropped")
        t, epc_index, ant, f, ph = t[keep], epc_index[keep], ant[keep], f[keep], ph[keep]
        rssi = None if rssi is None else rssi[keep]
        channel = None if channel is None else channel[keep]
        doppler = None if doppler is None else doppler[keep]
    if len(t) > 1 and not np.all(t[1:] >= t[:-1]):
        notes.append(f"{p.name}: rows not in time order; sorted by time_s")
    if channel is not None:
        channel = np.where(np.isnan(channel), -1, channel).astype(np.int32)
    reads = Reads(time_s=t, epc_index=epc_index, epcs=epcs, antenna=ant.astype(np.int32),
                  frequency_hz=f, phase_rad=ph, rssi_dbm=rssi, channel=channel,
                  doppler_hz=doppler)
    return reads.sorted_by_time()


def load_catalog(path: str | Path, notes: list[str] | None = None) -> Catalog:
    """Read and check ``catalog.csv`` (``epc, shelf, position, label``; label optional).

    Raises
    ------
    BundleError
        A bad EPC, a position that is not a non-negative integer, an EPC listed twice, or
        two items at the same (shelf, position), naming the later row.
    """
    p = Path(path)
    if not p.is_file():
        raise BundleError("file not found", file=str(p))
    table = read_csv(p, CATALOG_SPEC, ("epc", "shelf", "position"))
    epcs, code, epc_notes = encode_epcs(table, "epc")
    if notes is not None:
        notes.extend(table.notes + epc_notes)
    pos = _integers(table, "position", optional=False)
    _fail(table, pos < 0, "position", "position must be >= 0, got {v:g}", pos)
    order = np.argsort(code, kind="stable")
    dup = code[order][1:] == code[order][:-1]
    if dup.any():
        i = int(order[1:][dup].min())
        j = int(np.flatnonzero(code == code[i])[0])
        raise table.error(f"EPC {epcs[code[i]]} is listed twice (also row {table.row_of(j)})",
                          i, "epc")
    shelf = np.array(table.columns["shelf"].to_pylist(), dtype=str)
    shelf = np.char.strip(shelf)
    _, shelf_code = np.unique(shelf, return_inverse=True)
    order = np.lexsort((np.arange(len(pos)), pos, shelf_code))
    dup = (shelf_code[order][1:] == shelf_code[order][:-1]) & (pos[order][1:] == pos[order][:-1])
    if dup.any():
        i = int(order[1:][dup].min())
        j = int(np.flatnonzero((shelf_code == shelf_code[i]) & (pos == pos[i]))[0])
        raise table.error(f"shelf {str(shelf[i])!r} position {int(pos[i])} is taken twice "
                          f"(also row {table.row_of(j)})", i, "position")
    label = (np.array(table.columns["label"].to_pylist(), dtype=str) if "label" in table
             else np.full(len(pos), "", dtype=str))
    return Catalog(epc=epcs[code], shelf=shelf, position=pos.astype(np.int64), label=label)


def load_bundle(path: str | Path, *, resolve: bool = True) -> Bundle:
    """Read a survey bundle directory.

    Parameters
    ----------
    path : str or Path
        The bundle directory.
    resolve : bool
        Fill ``reads.antenna_xyz_m`` (shape (n, 3), metres, survey frame) from the poses,
        the speed calibration and the antenna offsets.

    Returns
    -------
    Bundle
        With ``notes`` listing every recovery applied (see the module docstring).

    Raises
    ------
    BundleError
        Naming the file, row and column at fault.
    """
    root = Path(path)
    notes: list[str] = []
    survey, poses, catalog, truth = load_metadata(root, notes)
    reads = load_reads(_reads_path(root), survey, poses, notes)
    if resolve:
        reads = resolve_antenna_positions(reads, poses, survey)
    return Bundle(survey=survey, reads=reads, poses=poses, catalog=catalog, truth=truth,
                  path=root, notes=notes)


def load_metadata(path: str | Path, notes: list[str] | None = None, *, truth: bool = True
                  ) -> tuple[Survey, Poses, Catalog | None, Truth | None]:
    """Everything of a bundle but its reads: survey, poses, catalogue and truth (the last
    two None when absent; truth also with ``truth=False``, which leaves truth.json unread:
    locating never uses it, and a 10 000-tag truth took 0.3 s to parse), checked as
    :func:`load_bundle` checks them; recoveries are appended to ``notes``. For readers of
    ``reads`` that do not load them whole (:mod:`tagorder.stream`)."""
    root = Path(path)
    if not root.exists():
        raise BundleError("bundle directory not found", file=str(root))
    if not root.is_dir():
        raise BundleError("a bundle is a directory (holding survey.json, reads.csv, ...)",
                          file=str(root))
    notes = [] if notes is None else notes
    survey_p = root / SURVEY_FILE
    if not survey_p.is_file():
        raise BundleError("missing required file", file=str(survey_p))
    survey = load_survey(survey_p, notes)
    poses = load_poses(root / POSES_FILE, notes)
    catalog = (load_catalog(root / CATALOG_FILE, notes) if (root / CATALOG_FILE).is_file()
               else None)
    tr = (load_truth(root / TRUTH_FILE) if truth and (root / TRUTH_FILE).is_file()
          else None)
    return survey, poses, catalog, tr


# ---------------------------------------------------------------------------- writing
def _replace_atomically(path: Path, write) -> None:
    tmp = path.with_name(f".{path.name}.tmp")
    try:
        write(tmp)
        os.replace(tmp, path)
    finally:
        if tmp.exists():
            tmp.unlink()


def _write_text(path: Path, text: str) -> None:
    _replace_atomically(path, lambda tmp: tmp.write_text(text, encoding="utf-8"))


def _write_csv(path: Path, table: pa.Table, *, quote: bool = True) -> None:
    """A CSV with a plain header row. ``quote=False`` writes strings unquoted (only for
    tables whose strings cannot hold a comma, quote or newline: EPCs are hex)."""
    opts = pacsv.WriteOptions(include_header=False,
                              quoting_style="needed" if quote else "none")

    def write(tmp: Path) -> None:
        with open(tmp, "wb") as f:
            f.write((",".join(table.column_names) + "\n").encode())
            pacsv.write_csv(table, f, opts)

    _replace_atomically(path, write)


def check_writable(bundle: Bundle) -> None:
    """Refuse to write a bundle that :func:`load_bundle` would refuse.

    Raises
    ------
    ValueError
        No reads; a non-finite time; a phase outside [0, 2π) (note that
        ``np.mod(-1e-17, 2π)`` is exactly 2π: map it to 0); a non-positive frequency; an
        antenna port missing from the survey; poses not strictly increasing in time or not
        finite; a read outside the poses' time span ± :data:`TIME_TOLERANCE_S`.
    """
    r, po = bundle.reads, bundle.poses
    if len(r) == 0:
        raise ValueError("a bundle needs at least one read")
    if len(po) == 0:
        raise ValueError("a bundle needs at least one pose")

    def check(bad: np.ndarray, what: str, values: np.ndarray) -> None:
        i = first(bad)
        if i is not None:
            raise ValueError(f"cannot write: read {i} has {what} {values[i]!r}")

    bad_epcs = [str(e) for e in r.epcs if not _HEX.fullmatch(str(e))]
    if bad_epcs:
        raise ValueError(f"cannot write: EPC {bad_epcs[0]!r} is not upper-case hexadecimal")
    check(~np.isfinite(r.time_s), "time_s", r.time_s)
    ph = r.phase_rad
    check(~((ph >= 0) & (ph < TWO_PI)), "phase_rad outside [0, 2π):", ph)
    check(~(r.frequency_hz > 0), "non-positive frequency_hz", r.frequency_hz)
    check(~np.isin(r.antenna, np.array(sorted(bundle.survey.antennas))),
          "an antenna port not in the survey:", r.antenna)
    pose_cols = [np.asarray(getattr(po, c), dtype=np.float64) for c in POSE_COLUMNS]
    if not all(np.isfinite(c).all() for c in pose_cols):
        raise ValueError("cannot write: poses hold NaN or infinite values")
    if len(po) > 1:
        if not np.all(np.diff(pose_cols[0]) > 0):
            raise ValueError("cannot write: pose times must increase strictly")
        lo, hi = po.time_s[0] - TIME_TOLERANCE_S, po.time_s[-1] + TIME_TOLERANCE_S
        check((r.time_s < lo) | (r.time_s > hi), "a time outside the poses' span:", r.time_s)


def reads_table(reads: Reads) -> pa.Table:
    """The reads as a pyarrow table with the survey-format.md columns.

    Optional columns are included when any row has a value; missing values (NaN RSSI or
    Doppler, channel -1) become empty cells.
    """
    cols: dict[str, pa.Array] = {
        "time_s": pa.array(reads.time_s, type=pa.float64()),
        "epc": pa.DictionaryArray.from_arrays(
            pa.array(reads.epc_index, type=pa.int32()),
            pa.array(reads.epcs.tolist(), type=pa.string())).cast(pa.string()),
        "antenna": pa.array(reads.antenna, type=pa.int32()),
        "frequency_hz": pa.array(reads.frequency_hz, type=pa.float64()),
        "phase_rad": pa.array(reads.phase_rad, type=pa.float64()),
    }
    for name in OPTIONAL_READ_COLUMNS:
        a = np.asarray(getattr(reads, name))
        missing = (a == -1) if name == "channel" else np.isnan(a)
        if not missing.all():
            typ = pa.int32() if name == "channel" else pa.float64()
            cols[name] = pa.array(a, type=typ, mask=missing)
    return pa.table(cols)


def write_bundle(bundle: Bundle, path: str | Path, *,
                 reads_format: Literal["csv", "parquet"] = "csv") -> Path:
    """Write a bundle directory exactly as survey-format.md describes.

    Parameters
    ----------
    bundle : Bundle
    path : str or Path
        The directory (created if needed). Files of a previous bundle there that this
        one lacks (the other reads format, ``catalog.csv``, ``truth.json``) are removed,
        so the directory holds exactly this bundle.
    reads_format : {"csv", "parquet"}

    Returns
    -------
    Path
        The bundle directory.

    Notes
    -----
    Floats are written with the shortest representation that reads back to the same
    double, so a written bundle loads to identical arrays. Each file is written to a
    temporary name and renamed into place.
    """
    if reads_format not in ("csv", "parquet"):
        raise ValueError(f"reads_format must be 'csv' or 'parquet', got {reads_format!r}")
    check_writable(bundle)
    root = Path(path)
    root.mkdir(parents=True, exist_ok=True)
    _write_text(root / SURVEY_FILE, json.dumps(survey_to_json(bundle.survey), indent=2) + "\n")

    table = reads_table(bundle.reads)
    if reads_format == "csv":
        _write_csv(root / READS_CSV, table, quote=False)
        stale = root / READS_PARQUET
    else:
        _replace_atomically(root / READS_PARQUET, lambda tmp: pq.write_table(table, tmp))
        stale = root / READS_CSV
    if stale.exists():
        stale.unlink()

    po = bundle.poses
    _write_csv(root / POSES_FILE, pa.table({c: pa.array(np.asarray(getattr(po, c), float))
                                            for c in POSE_COLUMNS}), quote=False)
    cat = bundle.catalog
    if cat is not None:
        _write_csv(root / CATALOG_FILE, pa.table({
            "epc": pa.array([str(e) for e in cat.epc], type=pa.string()),
            "shelf": pa.array([str(s) for s in cat.shelf], type=pa.string()),
            "position": pa.array(np.asarray(cat.position, dtype=np.int64)),
            "label": pa.array([str(s) for s in cat.label], type=pa.string()),
        }))
    elif (root / CATALOG_FILE).exists():
        (root / CATALOG_FILE).unlink()
    if bundle.truth is not None:
        _write_text(root / TRUTH_FILE, json.dumps(truth_to_json(bundle.truth), indent=1) + "\n")
    elif (root / TRUTH_FILE).exists():
        (root / TRUTH_FILE).unlink()
    return root
