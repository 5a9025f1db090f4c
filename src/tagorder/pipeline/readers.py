"""Two passes over a reads file (:mod:`.files`: Parquet row groups or CSV blocks) that
never hold the whole survey (nor do the tasks of pass 2: :func:`compact_reading`).

1. **Scan** (:func:`scan`): only the ``epc`` column (plus ``time_s``/``antenna`` when the
   search region must be guessed from the antennas' reach): each EPC's last batch, first
   and last group, its read count, and the antennas' extent.
2. **Stream** (:func:`iter_tags`): batch by batch, the reads are checked as
   :func:`tagorder.io.load_bundle` checks them (errors name the file, row and column),
   their antenna positions resolved (once per batch: :func:`batch_positions`), split by
   EPC (numpy, no Python object per read) and buffered per tag; after the batch holding
   a tag's last read, the tag's reads are sorted by time, exact duplicates dropped, and
   the tag is handed on. In a time-ordered survey only the tags in the beam are
   buffered; in an EPC-ordered one, one tag at a time.
3. **Tasks** (:func:`partition_groups`, :func:`read_task`): pass 2 split into runs of
   row groups that worker processes read themselves (Parquet only), each placing the
   tags whose reads start in its groups; their counters and row checks
   (:class:`RowCheck`) join in file order into what pass 2 would have noted.
"""

from __future__ import annotations

import math
import re
from collections.abc import Iterator
from dataclasses import dataclass, field
from typing import Any

import numpy as np
import pyarrow as pa
import pyarrow.compute as pc

from tagorder.errors import BundleError
from tagorder.io import TIME_TOLERANCE_S
from tagorder.io.bundle import _duplicates
from tagorder.model import Catalog, Poses, Reads, Survey, TagReads
from tagorder.model.geometry import antenna_extent, antenna_positions
from tagorder.pipeline.files import NUMERIC, OPTIONAL, BatchFile

_HEX = re.compile(r"[0-9A-F]+")


@dataclass
class Scan:
    """What the first pass learns about a reads file.

    Attributes
    ----------
    file : BatchFile
    epcs : ndarray of str, shape (n_tags,)
        Distinct EPCs (cleaned: stripped, upper-case), sorted.
    last_batch : ndarray of int, shape (n_tags,)
        Index of the batch holding each EPC's last read.
    first_group, last_group : ndarray of int, shape (n_tags,)
        Groups (Parquet row groups, CSV blocks) holding each EPC's first and last read.
    count : ndarray of int, shape (n_tags,)
        Reads per EPC.
    known : ndarray of bool, shape (n_tags,)
        In the catalogue (all True without one).
    antenna_extent_m : ndarray, shape (2, 3), or None
        Min and max antenna position over the known EPCs' reads, when computed.
    n_rows : int
    n_groups : int
        Groups holding rows (the last such group's index + 1).
    group_rows : ndarray of int, shape (n_groups,)
        Rows per group.
    """

    file: BatchFile
    epcs: np.ndarray
    last_batch: np.ndarray
    first_group: np.ndarray
    last_group: np.ndarray
    count: np.ndarray
    known: np.ndarray
    antenna_extent_m: np.ndarray | None
    n_rows: int
    n_groups: int = 0
    group_rows: np.ndarray = field(default_factory=lambda: np.zeros(0, dtype=np.int64))

    @property
    def n_tags(self) -> int:
        return len(self.epcs)

    @property
    def path(self):
        return self.file.path

    @property
    def lookup(self) -> dict[str, int]:
        """Cleaned EPC -> index into :attr:`epcs`."""
        if "_lookup" not in self.__dict__:
            self.__dict__["_lookup"] = {e: int(i) for i, e in enumerate(self.epcs)}
        return self.__dict__["_lookup"]


def _epc_codes(col: pa.Array, bf: BatchFile, row0: int, lookup: dict[str, int] | None,
               new: list[str] | None) -> np.ndarray:
    """Global EPC codes of one batch's ``epc`` column (validating each distinct value once).

    ``lookup`` maps cleaned EPC -> code; unseen values are appended to ``new`` (scan) or
    are an error (stream: the scan saw every value)."""
    if col.null_count:
        col = pc.fill_null(col, "")
    enc = col if pa.types.is_dictionary(col.type) else pc.dictionary_encode(col)
    idx = enc.indices.to_numpy(zero_copy_only=False)
    n_dict = len(enc.dictionary)
    present = np.zeros(n_dict, dtype=bool)  # a row group's dictionary may hold values
    present[idx] = True  # that none of its rows use (a Parquet file's: every EPC)
    used = np.flatnonzero(present)
    raw = enc.dictionary.take(pa.array(used)).to_pylist()
    codes = np.full(n_dict, -1, dtype=np.int64)
    bad: list[int] = []
    for i, v in zip(used.tolist(), raw, strict=True):
        c = v.strip().upper()
        if not _HEX.fullmatch(c):
            bad.append(i)
            continue
        code = lookup.get(c) if lookup is not None else None
        if code is None:
            if new is None:
                raise BundleError(f"EPC {c} changed between passes", file=str(bf.path))
            code = len(new)
            new.append(c)
            if lookup is not None:
                lookup[c] = code
        codes[i] = code
    if bad:  # the first row holding one
        first = np.flatnonzero(np.isin(idx, bad))[0]
        v = enc.dictionary[int(idx[first])].as_py()
        raise BundleError(f"EPC {v!r} is not hexadecimal", file=str(bf.path),
                          row=bf.row(row0 + int(first)), column="epc")
    return codes[idx]


def _needs_extent(survey: Survey) -> bool:
    sr = survey.search_region
    return sr is None or any(a is None for a in (sr.x_m, sr.y_m, sr.z_m))


def scan(bf: BatchFile, survey: Survey, poses: Poses, catalog: Catalog | None) -> Scan:
    """Pass 1 over a reads file (see the module docstring)."""
    need_extent = _needs_extent(survey)
    cols = ["epc", "time_s", "antenna"] if need_extent else ["epc"]
    if not bf.random_access:  # CSV: parse every column now, so a cell pyarrow cannot
        cols = [*cols, *(c for c in bf.columns if c not in cols)]  # read stops pass 1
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
    ports = np.array(sorted(survey.antennas))
    n_rows = n_groups = 0
    group_rows: list[int] = []
    for b, (rg, batch, row0) in enumerate(bf.batches(cols)):
        n_groups = rg + 1
        group_rows.extend([0] * (n_groups - len(group_rows)))
        group_rows[rg] += batch.num_rows
        codes = _epc_codes(batch.column(0), bf, row0, lookup, names)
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
        if need_extent:
            t = batch.column(1).to_numpy(zero_copy_only=False).astype(np.float64)
            ant = batch.column(2).to_numpy(zero_copy_only=False)
            keep = np.array(known_code, dtype=bool)[codes]
            keep &= np.isfinite(t) & np.isin(ant, ports)
            if keep.any():
                b_lo, b_hi = antenna_extent(poses, survey, t[keep], ant[keep].astype(np.int64))
                lo = np.minimum(lo, b_lo)
                hi = np.maximum(hi, b_hi)
        n_rows = row0 + batch.num_rows
    if n_rows == 0:
        raise BundleError("no data rows", file=str(bf.path), row=1 if bf.random_access else 2)
    order = np.argsort(np.array(names))
    epcs = np.array(names)[order]
    known = (np.ones(len(epcs), dtype=bool) if known_set is None
             else np.array([e in known_set for e in epcs]))
    ext = np.stack([lo, hi]) if need_extent and np.all(np.isfinite(lo)) else None
    return Scan(bf, epcs, np.array(last)[order], np.array(g_first)[order],
                np.array(g_last)[order], np.array(count)[order], known, ext, n_rows, n_groups,
                np.array(group_rows, dtype=np.int64))


# ------------------------------------------------------------------------ checks
def _check(name: str, bad: np.ndarray, values: np.ndarray, bf: BatchFile, row0: int,
           message: str) -> None:
    hits = np.flatnonzero(bad)
    if len(hits):
        i = int(hits[0])
        v = values[i].item() if isinstance(values[i], np.generic) else values[i]
        raise BundleError(message.format(v=v), file=str(bf.path), row=bf.row(row0 + i),
                          column=name)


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


def _validate(cols: dict[str, np.ndarray], survey: Survey, poses: Poses, bf: BatchFile,
              row0: int) -> None:
    """The checks :func:`tagorder.io.load_reads` makes, on one batch."""
    t, ant, f, ph = (cols[c] for c in NUMERIC)
    _check("time_s", ~np.isfinite(t), t, bf, row0, "missing or non-finite time: {v!r}")
    ports = np.array(sorted(survey.antennas), dtype=np.float64)
    _check("antenna", ~np.isin(ant, ports), ant, bf, row0,
           "antenna port {v:g} is not in survey.json's antennas")
    _check("frequency_hz", ~(np.isfinite(f) & (f > 0)), f, bf, row0,
           "frequency must be a positive number of hertz, got {v!r}")
    _check("phase_rad", ~(np.isfinite(ph) & (ph >= 0) & (ph < 2 * math.pi)), ph, bf, row0,
           "phase {v!r} is outside [0, 2π)")
    if "rssi_dbm" in cols:
        _check("rssi_dbm", np.isinf(cols["rssi_dbm"]), cols["rssi_dbm"], bf, row0,
               "RSSI must be finite, got {v!r}")
    if "doppler_hz" in cols:
        _check("doppler_hz", np.isinf(cols["doppler_hz"]), cols["doppler_hz"], bf, row0,
               "Doppler must be finite, got {v!r}")
    if "channel" in cols:
        c = cols["channel"]
        ok = np.isnan(c) | (np.isfinite(c) & (np.floor(c) == c))
        _check("channel", ~ok, c, bf, row0, "not an integer: {v!r}")
    if len(poses) > 1:
        lo, hi = poses.time_s[0] - TIME_TOLERANCE_S, poses.time_s[-1] + TIME_TOLERANCE_S
        _check("time_s", (t < lo) | (t > hi), t, bf, row0,
               "read at time {v!r} s is outside the poses' time span")


# ------------------------------------------------------------------------ tags
XYZ = "antenna_xyz_m"
"""The key of a batch's (or a tag's) antenna positions, shape (n, 3), among its columns."""


def batch_positions(cols: dict[str, np.ndarray], survey: Survey, poses: Poses) -> np.ndarray:
    """The antenna position of every row of ``cols``, shape (n, 3).

    :func:`~tagorder.model.geometry.antenna_positions` is elementwise (each row's position
    depends on its time and port only), so resolving a whole batch at once and splitting
    the result with the other columns gives each tag, bit for bit, what resolving its
    sorted, de-duplicated reads would: the same (time, port) pairs go in."""
    return antenna_positions(poses, survey, cols["time_s"], cols["antenna"].astype(np.int32))


@dataclass
class StreamStats:
    """Counters of one streaming pass (for benchmarks and logs). Where workers read their
    own tasks (:func:`read_task`), the peaks are the largest task's: the rows it held
    before sorting them by tag (its own groups' whole batches, other groups' rows of its
    tags) and its tags."""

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


def tag_reads(epc: str, cols: dict[str, np.ndarray], survey: Survey, poses: Poses,
              stats: StreamStats | None = None, *, copy: bool = True) -> TagReads:
    """One tag's reads as :func:`tagorder.io.load_bundle` + ``Reads.by_tag`` give them:
    exact duplicates dropped (counted in ``stats``), sorted by time (stable), antenna
    positions resolved (carried in ``cols[XYZ]`` when :func:`batch_positions` resolved
    them, else computed here). ``copy=False``: a column already in time order is used as
    given (a view into the caller's arrays, which must then not change), not copied."""
    t = cols["time_s"]
    # Usually a tag's times increase strictly: then no two rows share a time, so none is
    # a duplicate (_duplicates compares only rows sharing a time), and the stable sort by
    # time is the identity: the columns are copied, not sorted.
    order = None
    if not bool((t[1:] > t[:-1]).all()):
        nan = np.full(len(t), np.nan)
        opt = {c: cols.get(c, nan) for c in OPTIONAL}
        drop = _duplicates([t, np.zeros(len(t)), cols["antenna"], cols["frequency_hz"],
                            cols["phase_rad"], opt["rssi_dbm"], opt["channel"],
                            opt["doppler_hz"]])
        if drop is not None:
            if stats is not None:
                stats.duplicates_dropped += int(drop.sum())
            cols = {k: v[~drop] for k, v in cols.items()}
        order = np.argsort(cols["time_s"], kind="stable")

    def col(name: str, own: bool = True) -> np.ndarray:
        """The column in time order (an array of its own when ``own`` and ``copy``)."""
        v = cols[name]
        if order is not None:
            return v[order]
        return v.copy() if own and copy else v

    ch = None if "channel" not in cols else col("channel", own=False)
    reads = Reads(
        time_s=col("time_s"), epc_index=np.zeros(len(cols["time_s"]), dtype=np.int32),
        epcs=np.array([epc]), antenna=col("antenna", own=False).astype(np.int32),
        frequency_hz=col("frequency_hz"), phase_rad=col("phase_rad"),
        rssi_dbm=None if "rssi_dbm" not in cols else col("rssi_dbm"),
        channel=None if ch is None else np.where(np.isnan(ch), -1, ch).astype(np.int32),
        doppler_hz=None if "doppler_hz" not in cols else col("doppler_hz"),
        antenna_xyz_m=None if XYZ not in cols else col(XYZ),
    )
    if reads.antenna_xyz_m is None:
        reads = reads.with_positions(
            antenna_positions(poses, survey, reads.time_s, reads.antenna))
    return TagReads(epc=epc, reads=reads)


def checked_batches(sc: Scan, survey: Survey, poses: Poses, groups: range | None = None
                    ) -> Iterator[tuple[int, np.ndarray, dict[str, np.ndarray], int]]:
    """Pass 2's reading: per batch (of ``groups``, default all), its group, the EPC codes,
    the numeric columns checked as the loader checks them, and the batch's row count."""
    bf = sc.file
    numeric = [*NUMERIC, *bf.optional()]
    for g, batch, row0 in bf.batches(["epc", *numeric], groups):
        codes = _epc_codes(batch.column(batch.schema.get_field_index("epc")), bf, row0,
                           sc.lookup, None)
        cols = _batch_columns(batch, numeric)
        _validate(cols, survey, poses, bf, row0)
        yield g, codes, cols, batch.num_rows


def _code_order(codes: np.ndarray) -> np.ndarray:
    """The stable sort of the EPC codes ``codes``. A stable sort's permutation depends only
    on the keys' order, so codes that fit in 16 bits are sorted as uint16 (numpy's radix
    sort: 10-20 times faster than int64's)."""
    small = len(codes) and codes.min() >= 0 and codes.max() < 2**16
    return np.argsort(codes.astype(np.uint16) if small else codes, kind="stable")


def _by_code(codes: np.ndarray, cols: dict[str, np.ndarray]
             ) -> Iterator[tuple[int, dict[str, np.ndarray]]]:
    """The rows of each distinct code (ascending), in their original order: views into
    one copy of ``cols`` sorted by code (a gather per column per batch, not per tag)."""
    order = _code_order(codes)
    sorted_codes = codes[order]
    # np.take along axis 0 gathers the rows of an (n, 3) column ~6x faster than v[order]
    grouped = {k: v[order] if v.ndim == 1 else np.take(v, order, axis=0)
               for k, v in cols.items()}
    cuts = np.flatnonzero(np.diff(sorted_codes)) + 1
    for a, z in zip(np.concatenate(([0], cuts)), np.concatenate((cuts, [len(codes)])),
                    strict=True):
        if z > a:
            yield int(sorted_codes[a]), {k: v[a:z] for k, v in grouped.items()}


@dataclass
class RowCheck:
    """What pass 2 notes about the rows as read, in file order: the lowest frequency and
    whether the times ever step down (duplicates included). Parts of the file checked
    apart (:func:`read_task`) are joined in file order with :meth:`then`."""

    low_f_hz: float = math.inf
    unsorted: bool = False
    first_t_s: float | None = None
    last_t_s: float = -math.inf

    def see(self, time_s: np.ndarray, frequency_hz: np.ndarray) -> None:
        """The next batch's rows."""
        self.low_f_hz = min(self.low_f_hz, float(frequency_hz.min(initial=np.inf)))
        if len(time_s):
            if self.first_t_s is None:
                self.first_t_s = float(time_s[0])
            self.unsorted = (self.unsorted or time_s[0] < self.last_t_s
                             or bool(np.any(time_s[1:] < time_s[:-1])))
            self.last_t_s = float(time_s[-1])

    def then(self, later: RowCheck) -> None:
        """Append the check of the rows right after these."""
        self.low_f_hz = min(self.low_f_hz, later.low_f_hz)
        if later.first_t_s is None:
            return
        if self.first_t_s is None:
            self.first_t_s = later.first_t_s
        self.unsorted = (self.unsorted or later.unsorted
                         or later.first_t_s < self.last_t_s)
        self.last_t_s = later.last_t_s


def pass_notes(sc: Scan, stats: StreamStats, check: RowCheck) -> None:
    """Append the recoveries of a finished pass 2 to ``stats.notes`` (worded as
    :func:`tagorder.io.load_bundle`'s)."""
    name = sc.path.name
    if check.low_f_hz < 1e6:
        stats.notes.append(f"{name}: frequencies below 1 MHz (lowest {check.low_f_hz:g} Hz):"
                           " survey-format.md asks for hertz; are these MHz?")
    if stats.duplicates_dropped:
        among = "" if sc.known.all() else " (of the catalogued tags' reads)"
        stats.notes.append(f"{name}: {stats.duplicates_dropped} exactly duplicated read "
                           f"row(s){among} dropped")
    if check.unsorted:
        stats.notes.append(f"{name}: rows (duplicates included) not in time order; each "
                           "tag's reads sorted by time_s")


def iter_tags(sc: Scan, survey: Survey, poses: Poses, *,
              stats: StreamStats | None = None) -> Iterator[TagReads]:
    """Pass 2: every known EPC's reads (see :func:`tag_reads`), each as soon as the batch
    with its last read has been read. Unknown EPCs (not in the catalogue) are skipped."""
    buffers: dict[int, list[dict[str, np.ndarray]]] = {}
    buffered = 0
    due: dict[int, list[int]] = {}
    for code in np.flatnonzero(sc.known):
        due.setdefault(int(sc.last_batch[code]), []).append(int(code))
    check = RowCheck()
    for b, (_, codes, cols, n_rows) in enumerate(checked_batches(sc, survey, poses)):
        check.see(cols["time_s"], cols["frequency_hz"])
        keep = sc.known[codes]
        if not keep.all():
            codes = codes[keep]
            cols = {k: v[keep] for k, v in cols.items()}
        if len(codes):
            cols[XYZ] = batch_positions(cols, survey, poses)
        for code, part in _by_code(codes, cols):
            if sc.last_batch[code] != b:  # kept past this batch: a copy of its own rows,
                part = {k: v.copy() for k, v in part.items()}  # not a view of the batch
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
        pass_notes(sc, stats, check)


# ------------------------------------------------------------------------ tasks
@dataclass(frozen=True)
class ReadTask:
    """A worker's share of pass 2 (:func:`read_task`).

    Attributes
    ----------
    own : range
        Groups this task accounts for: their rows are counted and checked for time order
        and frequency units here and in no other task (the tasks' ``own`` ranges tile the
        file, so every row is checked, whichever tags it holds).
    read : range
        Groups read: from the first group of ``own`` (or of the tags) to the last group
        holding a read of one of ``codes``.
    codes : ndarray of int
        The known EPCs (indices into ``Scan.epcs``) this task places, ascending.
    """

    own: range
    read: range
    codes: np.ndarray

    def __len__(self) -> int:
        return len(self.codes)


def partition_groups(sc: Scan, tasks: int, *, max_rows: int = 1 << 20,
                     split_last: int = 0) -> list[ReadTask]:
    """Pass 2 as tasks that read their rows themselves (:func:`read_task`).

    Each known EPC is placed by the task owning the group of its first read; a task owns
    consecutive groups, at least one, of about ``min(max_rows, n_rows / tasks)`` rows in
    all (a task also reads the groups its tags' reads run on into, so fewer, longer tasks
    read fewer rows twice); a task that would place no tag joins its neighbour. The last
    ``split_last`` tasks are split in two by EPC (the second half owning no group) so that
    the workers' last tasks end closer together.

    Returns
    -------
    list of ReadTask
        In file order; their ``own`` ranges tile ``range(sc.n_groups)``.
    """
    known = np.flatnonzero(sc.known)
    first = sc.first_group[known]
    target = max(min(max_rows, sc.n_rows / max(tasks, 1)), 1)
    out: list[ReadTask] = []
    start = acc = 0
    for g in range(sc.n_groups):
        acc += int(sc.group_rows[g])
        if acc >= target or g == sc.n_groups - 1:
            own = range(start, g + 1)
            codes = known[(first >= own.start) & (first < own.stop)]
            if out and (not len(codes) or not len(out[-1].codes)):  # no task without tags
                prev = out.pop()  # (it would only check its rows): joined to the last
                own = range(prev.own.start, own.stop)
                codes = np.concatenate([prev.codes, codes])
            out.append(_task(sc, own, codes))
            start, acc = g + 1, 0
    for i in range(len(out) - 1, max(len(out) - split_last, 0) - 1, -1):
        t = out[i]
        if len(t.codes) >= 2:
            half = len(t.codes) // 2
            out[i:i + 1] = [_task(sc, t.own, t.codes[:half]),
                            _task(sc, range(t.own.stop, t.own.stop), t.codes[half:])]
    return out


def compact_reading(parts: list[ReadTask], n_groups: int) -> bool:
    """Whether tasks of :func:`partition_groups` read little beyond their own groups: no
    task more than half of the file's ``n_groups`` groups (or two), and at most six times
    the file in all (decoding a group costs a few per cent of placing its tags). In a
    time-ordered survey a tag's reads span the few groups of the beam's passage; a tag
    read all survey long (a reference tag, two passes along the aisle, shuffled rows)
    makes a task read, and hold, most of the file."""
    reads = [len(p.read) for p in parts]
    return max(reads, default=0) <= max(2, n_groups // 2) and sum(reads) <= 6 * n_groups


def _task(sc: Scan, own: range, codes: np.ndarray) -> ReadTask:
    """The task placing ``codes`` and owning ``own``: it reads from the first of those
    groups and the codes' first groups to the last group of the codes' reads."""
    codes = np.sort(np.asarray(codes, dtype=np.int64))
    starts = [own.start] if len(own) else []
    stops = [own.stop] if len(own) else []
    if len(codes):
        starts.append(int(sc.first_group[codes].min()))
        stops.append(int(sc.last_group[codes].max()) + 1)
    read = range(min(starts), max(stops)) if starts else range(0, 0)
    return ReadTask(own, read, codes)


def read_task(sc: Scan, survey: Survey, poses: Poses, task: ReadTask
              ) -> tuple[list[TagReads], StreamStats, RowCheck]:
    """The tags of ``task`` (:func:`tag_reads` of each, in EPC order), read from its groups,
    with the pass's counters and row check over the groups it owns (join the tasks'
    checks in file order: :meth:`RowCheck.then`; :func:`pass_notes` words them).
    Every group read is checked as the loader checks it, so a task raises the file's
    first bad row in its groups.

    The task's rows are gathered once, sorted by EPC (stable), and each tag's reads are
    views into them (the task owns the arrays), their antenna positions resolved over
    all of them at once: bit for bit what :func:`iter_tags` gives (tested)."""
    want = np.zeros(sc.n_tags, dtype=bool)
    want[task.codes] = True
    stats = StreamStats()
    check = RowCheck()
    kept: list[tuple[np.ndarray, np.ndarray, dict[str, np.ndarray]]] = []
    held = 0  # rows held until the gather
    for g, bc, cols, n_rows in checked_batches(sc, survey, poses, task.read):
        if g in task.own:
            check.see(cols["time_s"], cols["frequency_hz"])
            stats.n_batches += 1
            stats.n_rows += n_rows
        idx = np.flatnonzero(want[bc])
        if not len(idx):
            continue
        codes = bc[idx]
        if 2 * len(idx) < n_rows:  # mostly other tasks' rows: hold only this task's
            cols = {k: v[idx] for k, v in cols.items()}
            idx = np.arange(len(idx))
        kept.append((idx, codes, cols))
        held += len(cols["time_s"])
    tags: list[TagReads] = []
    stats.peak_buffered_reads = held
    if kept:
        # rows of the wanted codes in file order: (batch offset + index) into the read
        # rows; one stable sort by code, one gather per column
        offsets = np.cumsum([0, *(len(c["time_s"]) for _, _, c in kept[:-1])])
        rows = np.concatenate([i + o for (i, _, _), o in zip(kept, offsets, strict=True)])
        codes = np.concatenate([c for _, c, _ in kept])
        perm = _code_order(codes)
        order, sorted_codes = rows[perm], codes[perm]
        cols = {k: (kept[0][2][k] if len(kept) == 1
                    else np.concatenate([c[k] for _, _, c in kept])).take(order)
                for k in kept[0][2]}
        cols[XYZ] = batch_positions(cols, survey, poses)
        cuts = np.flatnonzero(np.diff(sorted_codes)) + 1
        starts = np.concatenate(([0], cuts))
        stops = np.concatenate((cuts, [len(order)]))
        for a, z in zip(starts.tolist(), stops.tolist(), strict=True):
            part = {k: v[a:z] for k, v in cols.items()}
            tags.append(tag_reads(str(sc.epcs[sorted_codes[a]]), part, survey, poses, stats,
                                  copy=False))
    stats.n_tags = stats.peak_buffered_tags = len(tags)
    return tags, stats, check
