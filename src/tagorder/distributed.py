"""Beyond one machine: the per-tag work of a survey on a Dask distributed cluster (a front
to :mod:`tagorder.pipeline` with its :class:`~tagorder.pipeline.dask.DaskCluster`
executor).

A Parquet bundle is scanned once on the client (the ``epc`` column, and the times and ports
when the search region must be guessed) and partitioned into tasks of consecutive row
groups that read their tags' rows themselves (the workers must see the bundle at
the same path: a shared filesystem, or the same machine). A CSV bundle or an imported
recording (an ItemTest export) is streamed by the client, which sends each task its tags'
reads. The client gathers the estimates, runs the method's whole-survey phase
(:func:`tagorder.pipeline.jobs.finish`, its spreadable part mapped over the cluster again)
and ranks and diffs them against the catalogue, so the result equals
:func:`tagorder.pipeline.locate_bundle`'s (tested on a LocalCluster).
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

from tagorder.model import Result
from tagorder.pipeline import DEFAULT_METHOD, locate, open_source
from tagorder.pipeline.dask import DaskCluster, cluster_map
from tagorder.pipeline.readers import partition_groups

__all__ = ["DaskCluster", "cluster_map", "locate_distributed", "partition_groups"]


def locate_distributed(
    bundle_path: str | Path,
    method: str = DEFAULT_METHOD,
    *,
    scheduler: str | None = None,
    workers: int | None = None,
    options: dict[str, Any] | None = None,
    batch_tags: int = 64,
    tasks_per_worker: int = 8,
    processes: bool = True,
) -> Result:
    """Locate and order every tag of a survey on a Dask cluster.

    Parameters
    ----------
    bundle_path : str or Path
        A bundle directory (``reads.parquet``: read by the workers, who must see it at
        this path; ``reads.csv``: streamed by the client), or a recording
        :func:`tagorder.io.import_any` imports (an ItemTest CSV export).
    method : str
        A method whose tags can be placed one by one (see
        :func:`tagorder.pipeline.jobs.finish`).
    scheduler : str, optional
        Address of a running scheduler (``tcp://HOST:PORT``).
    workers : int, optional
        Without ``scheduler``: start a LocalCluster of this many workers (one thread
        each) for the call; default 1.
    options : dict, optional
        The method's options.
    batch_tags : int
        Tags per task, when the client streams the tags.
    tasks_per_worker : int
        Tasks per worker, when the workers read their tags (row groups per task follow).
    processes : bool
        LocalCluster workers as processes or threads of this process.

    Returns
    -------
    Result
        Equal to ``locate_bundle(load_bundle(bundle_path), method, options=options)``.
    """
    executor = DaskCluster(scheduler, workers, batch_tags=batch_tags,
                           tasks_per_worker=tasks_per_worker, processes=processes)
    return locate(open_source(bundle_path), method, options=options, executor=executor)
