"""Streaming localisation of large surveys: each tag's reads, read from Parquet row groups,
located as soon as the last of them has been read, then forgotten.

:func:`locate_bundle` holds the whole survey in memory; for a building-floor survey
(10⁴ tags, 10⁷ reads) this module never does. Two passes over ``reads.parquet``:

1. **Scan** (:func:`scan`): only the ``epc`` column (dictionary-encoded by pyarrow), plus
   ``time_s``/``antenna`` when the search region must be guessed from the antennas' reach:
   each EPC's last row group, its read count, and the antennas' extent.
2. **Stream** (:func:`iter_tags`): row group by row group, the reads are checked as
   :func:`tagorder.io.load_bundle` checks them, split by EPC (numpy, no Python object per
   read) and buffered per tag; after the row group holding a tag's last read, the tag's
   reads are sorted by time, exact duplicates dropped, antenna positions resolved, and the
   tag is handed on. In a time-ordered survey only the tags in the beam are buffered; in
   an EPC-ordered one, one tag at a time.

:func:`locate_stream` runs a per-tag method on the stream, in this process or in
``workers`` processes (each single-threaded, so two cores run two tags at once instead of
waking a thread pool per kernel call), and returns the same :class:`~tagorder.model.Result`
as :func:`tagorder.pipeline.locate_bundle` on the same bundle (tested).

A ``reads.csv`` bundle cannot be read by row group; it is loaded whole and then streamed.
"""

from __future__ import annotations

import math
import os
import re
from collections import deque
from collections.abc import Callable, Iterator
from concurrent.futures import Future, ProcessPoolExecutor
from dataclasses import dataclass, field
from multiprocessing import get_context
from pathlib import Path
from typing import Any

import numpy as np
import pyarrow as pa
import pyarrow.compute as pc
import pyarrow.parquet as pq

from tagorder.errors import BundleError
from tagorder.io import TIME_TOLERANCE_S, load_bundle, load_metadata
from tagorder.io.bundle import _duplicates
from tagorder.localize import Context, Localizer, get_method
from tagorder.model import Catalog, Poses, Reads, Result, Survey, TagEstimate, TagReads
from tagorder.model.geometry import antenna_positions
from tagorder.pipeline import DEFAULT_METHOD, assemble_result, search_region

_HEX = re.compile(r"[0-9A-F]+")
NUMERIC = ("time_s", "antenna", "frequency_hz", "phase_rad")
OPTIONAL = ("rssi_dbm", "channel", "doppler_hz")


# ------------------------------------------------------------------------ pass 1: scan
@dataclass
class Scan:
    """What the first pass learns about ``reads.parquet``.

    Attributes
    ----------
    path : Path
    epcs : ndarray of str, shape (n_tags,)
        Distinct EPCs (cleaned: stripped, upper-case), sorted.
    last_batch : ndarray of int, shape (n_tags,)
        Index of the batch holding each EPC's last read.
    first_group, last_group : ndarray of int, shape (n_tags,)
        Parquet row groups holding each EPC's first and last read.
    count : ndarray of int, shape (n_tags,)
        Reads per EPC.
    known : ndarray of bool, shape (n_tags,)
        In the catalogue (all True without one).
    antenna_extent_m : ndarray, shape (2, 3), or None
        Min and max antenna position over the known EPCs' reads, when computed.
    n_rows : int
    batch_rows : int
        Rows per batch (the file's row groups are read in batches of this size).
    """

    path: Path
    epcs: np.ndarray
    last_batch: np.ndarray
    first_group: np.ndarray
    last_group: np.ndarray
    count: np.ndarray
    known: np.ndarray
    antenna_extent_m: np.ndarray | None
    n_rows: int
    batch_rows: int

    @property
    def n_tags(self) -> int:
        return len(self.epcs)


def _epc_codes(col: pa.Array, table_file: str, row0: int, lookup: dict[str, int] | None,
               new: list[str] | None) -> np.ndarray:
    """Global EPC codes of one batch's ``epc`` column (validating each distinct value once).

    ``lookup`` maps cleaned EPC -> code; unseen values are appended to ``new`` (scan) or
    are an error (stream: the scan saw every value)."""
    if col.null_count:
        col = pc.fill_null(col, "")
    enc = col if pa.types.is_dictionary(col.type) else pc.dictionary_encode(col)
    idx = enc.indices.to_numpy(zero_copy_only=False)
    raw = enc.dictionary.to_pylist()
    codes = np.full(len(raw), -1, dtype=np.int64)
    present = np.bincount(idx, minlength=len(raw)) > 0  # a row group's dictionary may
    for i, v in enumerate(raw):  # hold values that none of its rows use
        if not present[i]:
            continue
        c = v.strip().upper()
        if not _HEX.fullmatch(c):
            row = row0 + int(np.flatnonzero(idx == i)[0]) + 1
            raise BundleError(f"EPC {v!r} is not hexadecimal", file=table_file, row=row,
                              column="epc")
        code = lookup.get(c) if lookup is not None else None
        if code is None:
            if new is None:
                raise BundleError(f"EPC {c} changed between passes", file=table_file)
            code = len(new)
            new.append(c)
            if lookup is not None:
                lookup[c] = code
        codes[i] = code
    return codes[idx]


def _parquet(path: Path) -> pq.ParquetFile:
    try:
        return pq.ParquetFile(path, read_dictionary=["epc"])
    except (pa.ArrowInvalid, OSError) as e:
        raise BundleError(f"not a readable Parquet file ({e})", file=str(path)) from None


def _batches(pf: pq.ParquetFile, columns: list[str], batch_rows: int,
             groups: range | None = None) -> Iterator[tuple[int, pa.RecordBatch]]:
    """(row group, batch) pairs, batches never spanning two row groups."""
    for rg in groups if groups is not None else range(pf.num_row_groups):
        for batch in pf.iter_batches(batch_size=batch_rows, row_groups=[rg], columns=columns):
            yield rg, batch


def _needs_extent(survey: Survey) -> bool:
    sr = survey.search_region
    return sr is None or any(a is None for a in (sr.x_m, sr.y_m, sr.z_m))


def scan(path: str | Path, survey: Survey, poses: Poses, catalog: Catalog | None, *,
         batch_rows: int = 262_144) -> Scan:
    """Pass 1 over ``reads.parquet`` (see the module docstring)."""
    p = Path(path)
    pf = _parquet(p)
    missing = [c for c in ("epc", *NUMERIC) if c not in pf.schema_arrow.names]
    if missing:
        raise BundleError(f"missing required column(s): {', '.join(missing)}", file=str(p),
                          row=1, column=missing[0])
    extent = _needs_extent(survey)
    cols = ["epc", "time_s", "antenna"] if extent else ["epc"]
    lookup: dict[str, int] = {}
    names: list[str] = []
    last: list[int] = []
    g_first: list[int] = []
    g_last: list[int] = []
    count: list[int] = []
    lo = np.full(3, np.inf)
    hi = np.full(3, -np.inf)
    known_set = None if catalog is None else {str(e) for e in catalog.epc}
    known_code: list[bool] = []  # per code so far: in the catalogue
    row0 = 0
    b = -1
    for b, (rg, batch) in enumerate(_batches(pf, cols, batch_rows)):
        codes = _epc_codes(batch.column(0), str(p), row0, lookup, names)
        n_codes = len(names)
        grow = n_codes - len(last)
        last.extend([-1] * grow)
        g_first.extend([rg] * grow)
        g_last.extend([-1] * grow)
        count.extend([0] * grow)
        known_code.extend(known_set is None or c in known_set for c in names[n_codes - grow:])
        cnt = np.bincount(codes, minlength=n_codes)
        for c in np.flatnonzero(cnt):
            last[c] = b
            g_last[c] = rg
            count[c] += int(cnt[c])
        if extent:
            t = batch.column(1).to_numpy(zero_copy_only=False).astype(np.float64)
            ant = batch.column(2).to_numpy(zero_copy_only=False)
            keep = np.array(known_code, dtype=bool)[codes]
            ports = np.array(sorted(survey.antennas))
            keep &= np.isfinite(t) & np.isin(ant, ports)
            if keep.any():
                xyz = antenna_positions(poses, survey, t[keep], ant[keep].astype(np.int64))
                lo = np.minimum(lo, xyz.min(axis=0))
                hi = np.maximum(hi, xyz.max(axis=0))
        row0 += batch.num_rows
    if row0 == 0:
        raise BundleError("no data rows", file=str(p), row=1)
    order = np.argsort(np.array(names))
    epcs = np.array(names)[order]
    known = (np.ones(len(epcs), dtype=bool) if known_set is None
             else np.array([e in known_set for e in epcs]))
    ext = np.stack([lo, hi]) if extent and np.all(np.isfinite(lo)) else None
    sc = Scan(p, epcs, np.array(last)[order], np.array(g_first)[order], np.array(g_last)[order],
              np.array(count)[order], known, ext, row0, batch_rows)
    sc._lookup = {e: int(i) for i, e in enumerate(epcs)}  # type: ignore[attr-defined]
    return sc


# ------------------------------------------------------------------------ pass 2: stream
def _check(name: str, bad: np.ndarray, values: np.ndarray, file: str, row0: int,
           message: str) -> None:
    hits = np.flatnonzero(bad)
    if len(hits):
        i = int(hits[0])
        v = values[i].item() if isinstance(values[i], np.generic) else values[i]
        raise BundleError(message.format(v=v), file=file, row=row0 + i + 1, column=name)


def _batch_columns(batch: pa.RecordBatch, names: list[str]) -> dict[str, np.ndarray]:
    out = {}
    for n in names:
        col = batch.column(batch.schema.get_field_index(n))
        if not (pa.types.is_integer(col.type) or pa.types.is_floating(col.type)):
            raise BundleError(f"column must hold numbers, not {col.type}", column=n)
        if col.null_count:
            col = pc.fill_null(col.cast(pa.float64()), np.nan)
        out[n] = np.asarray(col.to_numpy(zero_copy_only=False), dtype=np.float64)
    return out


def _validate(cols: dict[str, np.ndarray], survey: Survey, poses: Poses, file: str,
              row0: int) -> None:
    """The checks :func:`tagorder.io.load_reads` makes, on one batch."""
    t, ant, f, ph = (cols[c] for c in NUMERIC)
    _check("time_s", ~np.isfinite(t), t, file, row0, "missing or non-finite time: {v!r}")
    ports = np.array(sorted(survey.antennas), dtype=np.float64)
    _check("antenna", ~np.isin(ant, ports), ant, file, row0,
           "antenna port {v:g} is not in survey.json's antennas")
    _check("frequency_hz", ~(np.isfinite(f) & (f > 0)), f, file, row0,
           "frequency must be a positive number of hertz, got {v!r}")
    _check("phase_rad", ~(np.isfinite(ph) & (ph >= 0) & (ph < 2 * math.pi)), ph, file, row0,
           "phase {v!r} is outside [0, 2π)")
    if "rssi_dbm" in cols:
        _check("rssi_dbm", np.isinf(cols["rssi_dbm"]), cols["rssi_dbm"], file, row0,
               "RSSI must be finite, got {v!r}")
    if "doppler_hz" in cols:
        _check("doppler_hz", np.isinf(cols["doppler_hz"]), cols["doppler_hz"], file, row0,
               "Doppler must be finite, got {v!r}")
    if "channel" in cols:
        c = cols["channel"]
        ok = np.isnan(c) | (np.isfinite(c) & (np.floor(c) == c))
        _check("channel", ~ok, c, file, row0, "not an integer: {v!r}")
    if len(poses) > 1:
        lo, hi = poses.time_s[0] - TIME_TOLERANCE_S, poses.time_s[-1] + TIME_TOLERANCE_S
        _check("time_s", (t < lo) | (t > hi), t, file, row0,
               "read at time {v!r} s is outside the poses' time span")


def tag_reads(epc: str, cols: dict[str, np.ndarray], survey: Survey, poses: Poses,
              stats: StreamStats | None = None) -> TagReads:
    """One tag's reads as :func:`tagorder.io.load_bundle` + ``Reads.by_tag`` give them:
    exact duplicates dropped (counted in ``stats``), sorted by time (stable), antenna
    positions resolved."""
    t = cols["time_s"]
    nan = np.full(len(t), np.nan)
    opt = {c: cols.get(c, nan) for c in OPTIONAL}
    drop = _duplicates([t, np.zeros(len(t)), cols["antenna"], cols["frequency_hz"],
                        cols["phase_rad"], opt["rssi_dbm"], opt["channel"], opt["doppler_hz"]])
    if drop is not None:
        if stats is not None:
            stats.duplicates_dropped += int(drop.sum())
        cols = {k: v[~drop] for k, v in cols.items()}
        t = cols["time_s"]
        opt = {c: (v[~drop] if c in cols else np.full(len(t), np.nan)) for c, v in opt.items()}
    order = np.argsort(t, kind="stable")
    ant = cols["antenna"][order].astype(np.int32)
    ch = opt["channel"][order]
    reads = Reads(
        time_s=t[order], epc_index=np.zeros(len(t), dtype=np.int32), epcs=np.array([epc]),
        antenna=ant, frequency_hz=cols["frequency_hz"][order],
        phase_rad=cols["phase_rad"][order],
        rssi_dbm=None if "rssi_dbm" not in cols else opt["rssi_dbm"][order],
        channel=None if "channel" not in cols else np.where(np.isnan(ch), -1, ch).astype(
            np.int32),
        doppler_hz=None if "doppler_hz" not in cols else opt["doppler_hz"][order],
    )
    xyz = antenna_positions(poses, survey, reads.time_s, reads.antenna)
    return TagReads(epc=epc, reads=reads.with_positions(xyz))


@dataclass
class StreamStats:
    """Counters of one streaming pass (for benchmarks and logs)."""

    n_rows: int = 0
    n_batches: int = 0
    n_tags: int = 0
    peak_buffered_reads: int = 0
    peak_buffered_tags: int = 0
    duplicates_dropped: int = 0
    notes: list[str] = field(default_factory=list)
    """The recoveries applied, worded as :func:`tagorder.io.load_bundle`'s ``Bundle.notes``
    but judged on what the stream reads: duplicates are counted among the tags it locates
    (not the EPCs outside the catalogue, which it skips), and time order on the rows as
    read, duplicates included."""
    extra: dict[str, Any] = field(default_factory=dict)


def _checked_batches(path: Path, survey: Survey, poses: Poses, sc: Scan,
                     groups: range | None = None
                     ) -> Iterator[tuple[np.ndarray, dict[str, np.ndarray], int]]:
    """Pass 2's reading: per batch (of ``groups``, default all), the EPC codes, the numeric
    columns checked as the loader checks them, and the batch's row count."""
    pf = _parquet(path)
    present = set(pf.schema_arrow.names)
    numeric = [*NUMERIC, *(c for c in OPTIONAL if c in present)]
    row0 = 0 if groups is None else sum(pf.metadata.row_group(g).num_rows
                                        for g in range(groups.start))
    lookup = sc._lookup  # type: ignore[attr-defined]
    for _, batch in _batches(pf, ["epc", *numeric], sc.batch_rows, groups):
        codes = _epc_codes(batch.column(0), str(path), row0, lookup, None)
        cols = _batch_columns(batch, numeric)
        _validate(cols, survey, poses, str(path), row0)
        yield codes, cols, batch.num_rows
        row0 += batch.num_rows


def _by_code(codes: np.ndarray, cols: dict[str, np.ndarray]
             ) -> Iterator[tuple[int, dict[str, np.ndarray]]]:
    """The rows of each distinct code (ascending), in their original order."""
    order = np.argsort(codes, kind="stable")
    sorted_codes = codes[order]
    cuts = np.flatnonzero(np.diff(sorted_codes)) + 1
    for a, z in zip(np.concatenate(([0], cuts)), np.concatenate((cuts, [len(codes)])),
                    strict=True):
        if z > a:
            sel = order[a:z]
            yield int(sorted_codes[a]), {k: v[sel] for k, v in cols.items()}


def iter_tags(path: str | Path, survey: Survey, poses: Poses, sc: Scan, *,
              stats: StreamStats | None = None) -> Iterator[TagReads]:
    """Pass 2: every known EPC's reads (see :func:`tag_reads`), each as soon as the batch
    with its last read has been read. Unknown EPCs (not in the catalogue) are skipped."""
    buffers: dict[int, list[dict[str, np.ndarray]]] = {}
    buffered = 0
    due: dict[int, list[int]] = {}
    for code in np.flatnonzero(sc.known):
        due.setdefault(int(sc.last_batch[code]), []).append(int(code))
    name = Path(path).name
    low_f = np.inf
    last_t, unsorted = -np.inf, False
    for b, (codes, cols, n_rows) in enumerate(_checked_batches(Path(path), survey, poses, sc)):
        low_f = min(low_f, float(cols["frequency_hz"].min(initial=np.inf)))
        t = cols["time_s"]
        if len(t):
            unsorted = unsorted or t[0] < last_t or bool(np.any(t[1:] < t[:-1]))
            last_t = float(t[-1])
        keep = sc.known[codes]
        if not keep.all():
            codes = codes[keep]
            cols = {k: v[keep] for k, v in cols.items()}
        for code, part in _by_code(codes, cols):
            buffers.setdefault(code, []).append(part)
            buffered += len(part["time_s"])
        if stats is not None:
            stats.n_batches += 1
            stats.n_rows += n_rows
            stats.peak_buffered_reads = max(stats.peak_buffered_reads, buffered)
            stats.peak_buffered_tags = max(stats.peak_buffered_tags, len(buffers))
        for code in due.pop(b, []):
            chunks = buffers.pop(code, [])
            if not chunks:
                continue
            merged = ({k: np.concatenate([c[k] for c in chunks]) for k in chunks[0]}
                      if len(chunks) > 1 else chunks[0])
            buffered -= len(merged["time_s"])
            if stats is not None:
                stats.n_tags += 1
            yield tag_reads(str(sc.epcs[code]), merged, survey, poses, stats)
    if stats is not None:
        if low_f < 1e6:
            stats.notes.append(f"{name}: frequencies below 1 MHz (lowest {low_f:g} Hz): "
                               "survey-format.md asks for hertz; are these MHz?")
        if stats.duplicates_dropped:
            among = "" if sc.known.all() else " (of the catalogued tags' reads)"
            stats.notes.append(f"{name}: {stats.duplicates_dropped} exactly duplicated read "
                               f"row(s){among} dropped")
        if unsorted:
            stats.notes.append(f"{name}: rows (duplicates included) not in time order; each "
                               "tag's reads sorted by time_s")


def read_tags(path: str | Path, survey: Survey, poses: Poses, sc: Scan,
              codes: np.ndarray) -> list[TagReads]:
    """The reads of the EPCs ``codes`` (indices into ``sc.epcs``), reading only the row
    groups that hold them (for a distributed task). In EPC order."""
    codes = np.sort(np.asarray(codes, dtype=np.int64))
    want = np.zeros(sc.n_tags, dtype=bool)
    want[codes] = True
    groups = range(int(sc.first_group[codes].min()), int(sc.last_group[codes].max()) + 1)
    parts: list[tuple[np.ndarray, dict[str, np.ndarray]]] = []
    for bc, cols, _ in _checked_batches(Path(path), survey, poses, sc, groups):
        keep = want[bc]
        parts.append((bc[keep], {k: v[keep] for k, v in cols.items()}))
    allc = np.concatenate([c for c, _ in parts])
    cols = {k: np.concatenate([d[k] for _, d in parts]) for k in parts[0][1]}
    return [tag_reads(str(sc.epcs[code]), part, survey, poses)
            for code, part in _by_code(allc, cols)]


# ------------------------------------------------------------------------ locating
def per_tag(loc: Localizer) -> bool:
    """Whether a method places each tag on its own (so tags can be streamed / spread)."""
    return type(loc)._locate_all is Localizer._locate_all


def locate_tags(loc: Localizer, tags: list[TagReads], ctx: Context
                ) -> tuple[list[TagEstimate], dict[str, str]]:
    """The per-tag phase of ``loc`` (``Localizer._locate_all``'s loop over ``_locate_tag``),
    for a part of the survey's tags."""
    for t in tags:
        if t.reads.antenna_xyz_m is None:
            raise ValueError("antenna positions are not resolved")
    return Localizer._locate_all(loc, tags, ctx, None)


def streamable(loc: Localizer) -> bool:
    """Whether the method places tags through the per-tag hook ``_locate_tag`` (so its
    per-tag phase can be streamed or spread, and :func:`finish` completes it)."""
    return per_tag(loc) or type(loc)._locate_tag is not Localizer._locate_tag


class _NotSplittable(Exception):
    pass


class _Placed:
    """Stands for a tag already placed by the per-tag phase: has an EPC and a length,
    nothing else (a whole-survey phase that looked at the reads could not be split)."""

    __slots__ = ("epc", "_n")

    def __init__(self, epc: str, n: int) -> None:
        self.epc = epc
        self._n = n

    def __len__(self) -> int:
        return self._n

    def __getattr__(self, name: str) -> Any:
        raise _NotSplittable(name)


def finish(loc: Localizer, estimates: list[TagEstimate], ctx: Context, *,
           mapper: Callable[[Callable, list], Any] | None = None) -> list[TagEstimate]:
    """The whole-survey phase of ``loc`` after its per-tag phase.

    Nothing for per-tag methods. Otherwise the method's own ``_locate_all`` runs on
    stand-ins of the placed tags (in EPC order, as ``Reads.by_tag`` yields them) whose
    per-tag hook returns the estimates already made, so whatever the method does after
    its per-tag loop (``default``: the joint refinement of neighbours and the order
    confidence) runs unchanged. A method whose ``_locate_all`` reads the tags' reads
    raises ``ValueError``.

    ``mapper`` (a ``map`` over a worker pool) spreads the parts of that phase a method
    allows to be spread (``default``'s relocations of neighbours: ``joint_map``).
    """
    estimates = sorted(estimates, key=lambda e: e.epc)
    if per_tag(loc):
        return estimates
    pre = {e.epc: e for e in estimates}
    stand_ins = [_Placed(e.epc, max(loc.min_reads, 1)) for e in estimates]
    loc.__dict__["_locate_tag"] = lambda tag, ctx: pre[tag.epc]
    _unset = object()
    saved = loc.__dict__.get("joint_map", _unset)
    if mapper is not None and hasattr(loc, "joint_map"):
        loc.__dict__["joint_map"] = mapper
    try:
        ests, unplaced = type(loc)._locate_all(loc, stand_ins, ctx, None)
    except _NotSplittable as exc:
        raise ValueError(f"method {loc.name!r} looks at every tag's reads after its per-tag "
                         f"phase ({exc}); use tagorder.pipeline.locate_bundle") from None
    finally:
        del loc.__dict__["_locate_tag"]
        if saved is _unset:
            loc.__dict__.pop("joint_map", None)
        else:
            loc.__dict__["joint_map"] = saved
    assert not unplaced
    return ests


def _reads_file(root: Path) -> Path | None:
    pqf = root / "reads.parquet"
    if pqf.is_file() and not (root / "reads.csv").is_file():
        return pqf
    return None


@dataclass
class Survey3:
    """survey.json, poses.csv and catalog.csv of a bundle (everything but the reads), and
    the loader's recoveries on them."""

    survey: Survey
    poses: Poses
    catalog: Catalog | None
    notes: list[str] = field(default_factory=list)


def load_meta(root: str | Path) -> Survey3:
    """:func:`tagorder.io.load_metadata` of a bundle (the same checks as the loader)."""
    notes: list[str] = []
    survey, poses, catalog, _ = load_metadata(root, notes)
    return Survey3(survey, poses, catalog, notes)


def stream_context(meta: Survey3, sc: Scan) -> Context:
    """The localizers' Context, with the search region :func:`locate_bundle` would use."""
    return Context(meta.survey, meta.poses,
                   search_region(meta.survey, meta.poses, sc.antenna_extent_m))


# worker-process state (spawned workers, one thread each)
_W: dict[str, Any] = {}


def _worker_init(method: str, options: dict[str, Any], ctx: Context) -> None:
    import numba

    from tagorder.localize.hologram import fast

    numba.set_num_threads(1)
    fast.SERIAL_EVALUATIONS = 1 << 62
    _W["loc"] = get_method(method, **options)
    _W["ctx"] = ctx


def _worker_locate(tags: list[TagReads]) -> tuple[list[TagEstimate], dict[str, str]]:
    return locate_tags(_W["loc"], tags, _W["ctx"])


def locate_stream(
    bundle_path: str | Path,
    method: str = DEFAULT_METHOD,
    *,
    options: dict[str, Any] | None = None,
    workers: int = 1,
    batch_tags: int = 16,
    batch_rows: int = 262_144,
    progress: Callable[[int], None] | None = None,
    stats: StreamStats | None = None,
) -> Result:
    """Locate and order every tag of a bundle, streaming per tag (see the module docstring).

    Parameters
    ----------
    bundle_path : str or Path
        A bundle directory (``reads.parquet`` streams; ``reads.csv`` is loaded whole).
    method : str
        A method whose tags can be placed one by one (every hologram method, ``default``
        included: its joint refinement of neighbours runs on the gathered estimates; not
        STPP, which compares the tags' phase profiles with each other).
    options : dict, optional
        The method's options.
    workers : int
        1: locate in this process; N > 1: in N single-threaded worker processes.
    batch_tags : int
        Tags per task sent to a worker.
    batch_rows : int
        Rows read per Parquet batch.
    progress : callable, optional
        Called with the number of tags just finished.
    stats : StreamStats, optional
        Filled with the pass's counters.

    Returns
    -------
    Result
        Equal to ``locate_bundle(load_bundle(bundle_path), method, options=options)``.
    """
    options = dict(options or {})
    loc = get_method(method, **options)
    if not streamable(loc):
        raise ValueError(f"method {method!r} compares tags with each other; it cannot be "
                         "streamed per tag (use tagorder.pipeline.locate_bundle)")
    if workers < 1:
        raise ValueError(f"workers must be >= 1, got {workers}")
    root = Path(bundle_path)
    rf = _reads_file(root)
    stats = stats if stats is not None else StreamStats()
    if rf is None:  # CSV: no row groups; load whole, then stream
        from tagorder.pipeline import prepare

        work, ignored = prepare(load_bundle(root))
        stats.notes.extend(work.notes)
        ctx = Context(work.survey, work.poses,
                      search_region(work.survey, work.poses, work.reads.antenna_xyz_m))
        tags: Iterator[TagReads] = work.reads.by_tag()
        catalog = work.catalog
    else:
        meta = load_meta(root)
        sc = scan(rf, meta.survey, meta.poses, meta.catalog, batch_rows=batch_rows)
        ignored = [str(e) for e in sc.epcs[~sc.known]]
        ctx = stream_context(meta, sc)
        stats.notes.extend(meta.notes)
        tags = iter_tags(rf, meta.survey, meta.poses, sc, stats=stats)
        catalog = meta.catalog
    estimates: list[TagEstimate] = []
    unplaced: dict[str, str] = {}

    def take(res: tuple[list[TagEstimate], dict[str, str]], n: int) -> None:
        estimates.extend(res[0])
        unplaced.update(res[1])
        if progress is not None:
            progress(n)

    if workers == 1:
        for t in tags:
            take(locate_tags(loc, [t], ctx), 1)
        estimates = finish(loc, estimates, ctx)
    else:
        pending: deque[tuple[Future, int]] = deque()
        with ProcessPoolExecutor(workers, mp_context=get_context("spawn"),
                                 initializer=_worker_init,
                                 initargs=(method, options, ctx)) as pool:
            batch: list[TagReads] = []
            for t in tags:
                batch.append(t)
                if len(batch) >= batch_tags:
                    pending.append((pool.submit(_worker_locate, batch), len(batch)))
                    batch = []
                    while len(pending) > 2 * workers:  # bound the reads in flight
                        fut, n = pending.popleft()
                        take(fut.result(), n)
            if batch:
                pending.append((pool.submit(_worker_locate, batch), len(batch)))
            while pending:
                fut, n = pending.popleft()
                take(fut.result(), n)
            estimates = finish(loc, estimates, ctx,
                               mapper=lambda fn, items: pool.map(fn, items, chunksize=16))
    return assemble_result(loc.name, estimates, unplaced, ignored, catalog)


def main(argv: list[str] | None = None) -> int:  # pragma: no cover - exercised by the bench
    """``python -m tagorder.stream BUNDLE [--method M] [--workers N] [--out result.json]``."""
    import argparse
    import json
    import time

    from tagorder.io.resultio import write_result

    ap = argparse.ArgumentParser(prog="python -m tagorder.stream")
    ap.add_argument("bundle")
    ap.add_argument("--method", default=DEFAULT_METHOD)
    ap.add_argument("--workers", type=int, default=os.cpu_count() or 1)
    ap.add_argument("--out")
    ap.add_argument("--stats")
    a = ap.parse_args(argv)
    st = StreamStats()
    t0 = time.perf_counter()
    res = locate_stream(a.bundle, a.method, workers=a.workers, stats=st)
    st.extra["seconds"] = time.perf_counter() - t0
    if a.out:
        write_result(res, a.out)
    if a.stats:
        Path(a.stats).write_text(json.dumps({**st.__dict__, "n_placed": len(res.tags)}))
    return 0


if __name__ == "__main__":  # pragma: no cover
    raise SystemExit(main())
