"""One pipeline from a survey to a result, with pluggable sources and executors.

- :mod:`.sources`: where the tags come from — a bundle in memory, a bundle directory
  streamed (``reads.parquet`` by row group, ``reads.csv`` by block), an ItemTest export
  imported.
- :mod:`.executors` / :mod:`.dask`: where the per-tag work runs — this process, N worker
  processes, a Dask cluster.
- :mod:`.jobs`: the per-tag work (a localizer's per-tag phase; the tracker's) and the
  method's whole-survey phase after it.
- :mod:`.run`: :func:`locate` (and :func:`locate_bundle`, :func:`run_job`).
- :mod:`.core`: the search region, the preparation of a bundle, the result assembly.
"""

from tagorder.pipeline.core import DEFAULT_METHOD, assemble_result, prepare, search_region
from tagorder.pipeline.executors import Executor, InProcess, Processes
from tagorder.pipeline.run import locate, locate_bundle, run_job
from tagorder.pipeline.sources import MemorySource, Source, StreamSource, open_source

__all__ = [
    "DEFAULT_METHOD",
    "Executor",
    "InProcess",
    "MemorySource",
    "Processes",
    "Source",
    "StreamSource",
    "assemble_result",
    "locate",
    "locate_bundle",
    "open_source",
    "prepare",
    "run_job",
    "search_region",
]
