"""Streaming localisation of large surveys (a front to :mod:`tagorder.pipeline`).

:func:`locate_stream` is :func:`tagorder.pipeline.locate` on a
:class:`~tagorder.pipeline.sources.StreamSource` (a bundle's ``reads.parquet`` by row
group or ``reads.csv`` by block; two passes, :mod:`tagorder.pipeline.readers`) or, for a
recording such as an ItemTest export, the imported bundle; the per-tag work runs in this
process or in ``workers`` single-threaded processes
(:class:`~tagorder.pipeline.executors.Processes`). The result equals
:func:`tagorder.pipeline.locate_bundle`'s on the same survey (tested).

``python -m tagorder.stream BUNDLE [--method M] [--workers N] [--out result.json]
[--stats stats.json]`` is the benchmark's whole-process run.
"""

from __future__ import annotations

import importlib
import os
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import TYPE_CHECKING, Any

from tagorder import DEFAULT_METHOD

if TYPE_CHECKING:
    from tagorder.model import Catalog, Poses, Result, Survey, TagReads
    from tagorder.pipeline.jobs import finish, locate_tags, per_tag, streamable
    from tagorder.pipeline.readers import Scan, StreamStats, tag_reads
    from tagorder.pipeline.sources import Survey3, load_meta

__all__ = ["Scan", "StreamStats", "Survey3", "finish", "iter_tags", "load_meta",
           "locate_stream", "locate_tags", "per_tag", "scan", "streamable",
           "tag_reads"]

# The pipeline is imported on first use (PEP 562), so that ``python -m tagorder.stream``
# starts the workers' fork server before importing numpy, pyarrow or the pipeline.
_LAZY = {"Scan": "tagorder.pipeline.readers", "StreamStats": "tagorder.pipeline.readers",
         "tag_reads": "tagorder.pipeline.readers", "Survey3": "tagorder.pipeline.sources",
         "load_meta": "tagorder.pipeline.sources", "finish": "tagorder.pipeline.jobs",
         "locate_tags": "tagorder.pipeline.jobs", "per_tag": "tagorder.pipeline.jobs",
         "streamable": "tagorder.pipeline.jobs"}



def __getattr__(name: str) -> Any:
    if name in _LAZY:
        return getattr(importlib.import_module(_LAZY[name]), name)
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")


def scan(path: str | Path, survey: Survey, poses: Poses, catalog: Catalog | None, *,
         batch_rows: int = 262_144) -> Scan:
    """Pass 1 over a reads file, or a bundle directory's
    (:func:`tagorder.pipeline.readers.scan`)."""
    from tagorder.pipeline import readers
    from tagorder.pipeline.files import CsvReads, ParquetReads, reads_file

    p = Path(path)
    bf = (reads_file(p, batch_rows=batch_rows) if p.is_dir()
          else ParquetReads(p, batch_rows) if p.suffix == ".parquet" else CsvReads(p))
    return readers.scan(bf, survey, poses, catalog)


def iter_tags(path: str | Path, survey: Survey, poses: Poses, sc: Scan, *,
              stats: StreamStats | None = None) -> Iterator[TagReads]:
    """Pass 2 (:func:`tagorder.pipeline.readers.iter_tags`; ``path`` is ``sc``'s file)."""
    from tagorder.pipeline import readers

    return readers.iter_tags(sc, survey, poses, stats=stats)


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
    """Locate and order every tag of a bundle, streaming per tag (module docstring).

    Parameters
    ----------
    bundle_path : str or Path
        A bundle directory (``reads.parquet`` or ``reads.csv``), or a recording
        :func:`tagorder.io.import_any` imports (an ItemTest CSV export: loaded whole).
    method : str
        A method whose tags can be placed one by one (every hologram method, ``default``
        included; not STPP, which compares the tags' phase profiles with each other).
    options : dict, optional
        The method's options.
    workers : int
        1: locate in this process; N > 1: in N single-threaded worker processes.
    batch_tags : int
        Tags per task, when this process reads the tags and sends them to the workers (a
        CSV, a Parquet file of few row groups; otherwise the workers read their own
        groups: :class:`~tagorder.pipeline.executors.Processes`).
    batch_rows : int
        Rows read per Parquet batch.
    progress : callable, optional
        Called with the number of tags just finished.
    stats : StreamStats, optional
        Filled with the pass's counters and the loader's recoveries (``notes``).

    Returns
    -------
    Result
        Equal to ``locate_bundle(load_bundle(bundle_path), method, options=options)``.
    """
    from tagorder.localize import get_method
    from tagorder.pipeline import InProcess, Processes, locate, open_source
    from tagorder.pipeline.jobs import streamable

    # the worker processes first: their fork server loads the kernels while this process
    # loads the method (numba's import) and scans the file (for a method that cannot be
    # streamed it started for nothing, and ends with this process). Loading the method
    # on a thread during the scan gained nothing: three busy threads on two cores.
    executor = InProcess() if workers == 1 else Processes(workers, batch_tags)
    if not streamable(get_method(method, **(options or {}))):
        raise ValueError(f"method {method!r} compares tags with each other; it cannot be "
                         "streamed per tag (use tagorder.pipeline.locate_bundle)")
    src = open_source(bundle_path, batch_rows=batch_rows)
    res = locate(src, method, options=options, executor=executor, progress=progress)
    if stats is not None:
        stats.__dict__.update({k: v for k, v in src.stats.__dict__.items()
                               if k not in ("notes", "extra")})
        stats.notes.extend(src.notes)
    return res


def main(argv: list[str] | None = None) -> int:  # pragma: no cover - exercised by the bench
    """``python -m tagorder.stream BUNDLE [--method M] [--workers N] [--out result.json]``."""
    import argparse
    import json
    import time

    ap = argparse.ArgumentParser(prog="python -m tagorder.stream")
    ap.add_argument("bundle")
    ap.add_argument("--method", default=DEFAULT_METHOD)
    ap.add_argument("--workers", type=int, default=os.cpu_count() or 1)
    ap.add_argument("--out")
    ap.add_argument("--stats")
    a = ap.parse_args(argv)
    if a.workers > 1:  # first: the server loads the kernels while the pipeline imports
        from tagorder._forkserver import worker_context

        worker_context()
    from tagorder.io.resultio import write_result
    from tagorder.pipeline.readers import StreamStats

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
