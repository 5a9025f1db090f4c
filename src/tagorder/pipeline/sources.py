"""Where a survey's tags come from: a bundle in memory, or a reads file streamed.

Every source gives the same things: the survey, poses and catalogue, the localizers'
:class:`~tagorder.localize.Context` (with the search region :func:`.core.search_region`
gives), the EPCs it ignores (not in the catalogue), the loader's recoveries as notes, and
the catalogued tags one by one (:meth:`Source.tags`, each tag's reads sorted by time,
duplicates dropped, antenna positions resolved) in the order their reads end.

- :class:`MemorySource`: a loaded (or imported) :class:`~tagorder.model.Bundle`.
- :class:`StreamSource`: a bundle directory's ``reads.parquet`` (by row group) or
  ``reads.csv`` (by block), two passes (:mod:`.readers`), never the whole survey in
  memory. A Parquet source also tells a remote worker how to read a few tags itself
  (:meth:`StreamSource.remote`).

:func:`open_source` picks one for a path: a bundle directory streams (or loads, with
``stream=False``); an ItemTest CSV or sllurp JSON-lines recording is imported
(:func:`tagorder.io.import_any`) into memory.
"""

from __future__ import annotations

import copy
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from dataclasses import dataclass, field
from functools import partial
from pathlib import Path

import numpy as np

from tagorder.io import import_any, load_bundle, load_metadata
from tagorder.localize import Context
from tagorder.model import Bundle, Catalog, Poses, Survey, TagReads
from tagorder.pipeline.core import prepare, search_region
from tagorder.pipeline.files import CsvNotStreamable, reads_file
from tagorder.pipeline.readers import (
    ReadTask,
    RowCheck,
    Scan,
    StreamStats,
    compact_reading,
    iter_tags,
    partition_groups,
    pass_notes,
    read_task,
    scan,
)


class Source:
    """A survey's tags and everything the pipeline needs besides them (module docstring).

    Attributes
    ----------
    survey : Survey
    poses : Poses
    catalog : Catalog or None
    ignored : list of str
        EPCs read but not in the catalogue (their reads are skipped).
    stats : StreamStats
        Counters of the reading (streaming sources fill them).
    """

    survey: Survey
    poses: Poses
    catalog: Catalog | None
    ignored: list[str]
    stats: StreamStats

    def context(self) -> Context:
        """The localizers' context."""
        raise NotImplementedError

    def tags(self) -> Iterator[TagReads]:
        """The catalogued tags' reads, one tag at a time."""
        raise NotImplementedError

    @property
    def notes(self) -> list[str]:
        """The loader's recoveries (complete once :meth:`tags` is exhausted)."""
        raise NotImplementedError

    @contextmanager
    def again(self) -> Iterator[None]:
        """A further reading of the tags (a method's second per-tag pass): the counters
        and notes are those of the first reading."""
        saved = copy.deepcopy(self.stats)
        try:
            yield
        finally:
            self.stats = saved

    def remote(self, tasks: int, *, min_tasks: int = 1, split_last: int = 0
               ) -> Remote | None:
        """Pass 2 as about ``tasks`` tasks that workers read themselves (:class:`Remote`;
        :func:`.readers.partition_groups` with ``split_last``), or None when the tags
        must be sent to them: no random access, fewer than ``min_tasks`` tasks, or tags
        whose reads span much of the file (:func:`.readers.compact_reading`: a
        reference tag read all survey long, two passes along the aisle, rows shuffled),
        where tasks would read far more than the file and hold much of it."""
        return None


class MemorySource(Source):
    """A bundle in memory (:func:`.core.prepare`: antenna positions resolved, EPCs not in
    the catalogue dropped)."""

    def __init__(self, bundle: Bundle) -> None:
        self.bundle, self.ignored = prepare(bundle)
        self.survey, self.poses = self.bundle.survey, self.bundle.poses
        self.catalog = self.bundle.catalog
        self.stats = StreamStats()

    def context(self) -> Context:
        b = self.bundle
        return Context(b.survey, b.poses,
                       search_region(b.survey, b.poses, b.reads.antenna_xyz_m),
                       n_tags=int(np.unique(b.reads.epc_index).size))

    def tags(self) -> Iterator[TagReads]:
        return self.bundle.reads.by_tag()

    @property
    def notes(self) -> list[str]:
        return list(self.bundle.notes)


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
    survey, poses, catalog, _ = load_metadata(root, notes, truth=False)
    return Survey3(survey, poses, catalog, notes)


class StreamSource(Source):
    """A bundle directory's reads file streamed (:mod:`.readers`); the first pass
    (:func:`.readers.scan`) runs here, so a bad EPC or an unreadable file is an error
    before any tag is located.

    Parameters
    ----------
    root : str or Path
        Bundle directory (``reads.parquet`` or ``reads.csv``).
    batch_rows : int
        Rows per Parquet batch.
    """

    def __init__(self, root: str | Path, *, batch_rows: int = 262_144) -> None:
        self.root = Path(root)
        meta = load_meta(self.root)
        self.meta = meta
        self.survey, self.poses, self.catalog = meta.survey, meta.poses, meta.catalog
        self.scan: Scan = scan(reads_file(self.root, batch_rows=batch_rows), meta.survey,
                               meta.poses, meta.catalog)
        self.ignored = [str(e) for e in self.scan.epcs[~self.scan.known]]
        self.stats = StreamStats()

    def context(self) -> Context:
        return Context(self.survey, self.poses,
                       search_region(self.survey, self.poses, self.scan.antenna_extent_m),
                       n_tags=int(self.scan.known.sum()))

    def tags(self) -> Iterator[TagReads]:
        return iter_tags(self.scan, self.survey, self.poses, stats=self.stats)

    @property
    def notes(self) -> list[str]:
        return [*self.meta.notes, *self.stats.notes]

    def remote(self, tasks: int, *, min_tasks: int = 1, split_last: int = 0
               ) -> Remote | None:
        sc = self.scan
        if not sc.file.random_access or sc.n_groups < min_tasks:
            return None
        parts = partition_groups(sc, tasks, split_last=split_last)
        if len(parts) < min_tasks or not compact_reading(parts, sc.n_groups):
            return None
        return Remote(self, parts)


@dataclass
class Remote:
    """Pass 2 of a :class:`StreamSource` in tasks that workers read themselves.

    :attr:`reader` (picklable) reads one of :attr:`parts` (:func:`.readers.read_task`):
    ``reader(part) -> (tags, stats, check)``. Hand each part's ``stats`` and ``check`` to
    :meth:`done` in the parts' order, then call :meth:`close`: the source's ``stats`` and
    ``notes`` are then those of :meth:`StreamSource.tags` (tested), the peaks being per
    task.
    """

    source: StreamSource
    parts: list[ReadTask]

    def __post_init__(self) -> None:
        self._check = RowCheck()

    @property
    def reader(self) -> Callable[[ReadTask], tuple[list[TagReads], StreamStats, RowCheck]]:
        s = self.source
        return partial(read_task, s.scan, s.survey, s.poses)

    def done(self, stats: StreamStats, check: RowCheck) -> None:
        """Account for the next part (in order)."""
        st = self.source.stats
        for k in ("n_rows", "n_batches", "n_tags", "duplicates_dropped"):
            setattr(st, k, getattr(st, k) + getattr(stats, k))
        st.peak_buffered_reads = max(st.peak_buffered_reads, stats.peak_buffered_reads)
        st.peak_buffered_tags = max(st.peak_buffered_tags, stats.peak_buffered_tags)
        self._check.then(check)

    def close(self) -> None:
        """After the last part: the pass's notes."""
        pass_notes(self.source.scan, self.source.stats, self._check)


def open_source(path: str | Path, *, stream: bool = True, batch_rows: int = 262_144,
                kind: str = "auto", survey: Survey | None = None,
                poses: Poses | None = None) -> Source:
    """The source for ``path`` (module docstring).

    Parameters
    ----------
    path : str or Path
        A bundle directory, or a recording :func:`tagorder.io.import_any` imports (an
        Impinj ItemTest CSV export, sllurp JSON lines).
    stream : bool
        Stream a bundle's reads file (True) or load the bundle whole.
    batch_rows : int
        Rows per Parquet batch when streaming.
    kind : str
        For a recording: ``auto``, ``itemtest`` or ``sllurp`` (:func:`import_any`).
    survey, poses : optional
        For a recording: the antenna geometry and the odometry on the reads' clock
        (:func:`tagorder.io.import_itemtest`; default: every port at the origin, still).
    """
    p = Path(path)
    if not p.is_dir():
        return MemorySource(import_any(p, kind=kind,  # type: ignore[arg-type]
                                       survey=survey, poses=poses))
    if not stream:
        return MemorySource(load_bundle(p))
    try:
        return StreamSource(p, batch_rows=batch_rows)
    except CsvNotStreamable as exc:  # the loader reads what pyarrow's stream refused
        src = MemorySource(load_bundle(p))
        src.bundle.notes.append(str(exc) + "; loaded whole")
        return src
