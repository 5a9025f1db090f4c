"""Beyond one machine: the per-tag work of a survey on a Dask distributed cluster.

:func:`locate_distributed` scans ``reads.parquet`` once on the client (the ``epc`` column
only: :func:`tagorder.stream.scan`), partitions the EPCs into tasks of ``batch_tags``
tags each, in the order their reads start (so a task reads only the few row groups that
hold its tags; for an EPC-sorted file, one or two), and maps the tasks over the cluster.
Each task reads its tags' rows from the Parquet file itself, builds each tag's reads as
:func:`tagorder.io.load_bundle` would, and runs the method's per-tag phase. The client
gathers the estimates, runs the method's whole-survey phase (``default``'s joint
refinement of neighbours, :func:`tagorder.stream.finish`, its relocations of neighbours
mapped over the cluster again) and ranks and diffs them
against the catalogue (:func:`tagorder.pipeline.assemble_result`), so the result equals
:func:`tagorder.pipeline.locate_bundle`'s (tested on a LocalCluster).

The workers must see the bundle at the same path (a shared filesystem, or the same
machine); results are one estimate per tag (for `default`, with the tag's virtual antennas,
which the joint refinement of neighbours needs).
"""

from __future__ import annotations

import logging
import os
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np

from tagorder.localize import Context, get_method
from tagorder.model import Result, TagEstimate
from tagorder.pipeline import DEFAULT_METHOD, assemble_result
from tagorder.stream import (
    Scan,
    finish,
    load_meta,
    locate_tags,
    read_tags,
    scan,
    stream_context,
    streamable,
)


def partition(sc: Scan, batch_tags: int) -> list[np.ndarray]:
    """The known EPCs (codes into ``sc.epcs``) in tasks of ``batch_tags``, ordered by the
    row group of their first read, so each task spans few row groups."""
    codes = np.flatnonzero(sc.known)
    order = codes[np.lexsort((sc.last_group[codes], sc.first_group[codes]))]
    return [order[i:i + batch_tags] for i in range(0, len(order), batch_tags)]


def _one_thread(client_pid: int) -> None:
    """In a worker process, the kernels run on this task's thread only (a worker runs as
    many tasks at once as it has threads; numba's thread count is per calling thread)."""
    if os.getpid() != client_pid:
        import numba

        from tagorder.localize.hologram import fast

        numba.set_num_threads(1)
        fast.SERIAL_EVALUATIONS = 1 << 62


def _apply(fn: Callable[[Any], Any], items: list[Any], client_pid: int) -> list[Any]:
    _one_thread(client_pid)
    return [fn(x) for x in items]


def cluster_map(client: Any, chunk: int = 64) -> Callable[[Callable, list], list]:
    """A ``map`` over the cluster in tasks of ``chunk`` items (the whole-survey phase's
    spreadable part, :func:`tagorder.stream.finish`), results in order."""

    def mapper(fn: Callable[[Any], Any], items: list[Any]) -> list[Any]:
        items = list(items)
        if not items:
            return []
        parts = client.scatter([items[i:i + chunk] for i in range(0, len(items), chunk)])
        futures = client.map(_apply, [fn] * len(parts), parts,  # data sent once, not in
                             [os.getpid()] * len(parts), pure=False)  # the task graph
        return [r for part in client.gather(futures) for r in part]

    return mapper


def _task(path: str, method: str, options: dict[str, Any], ctx: Context, sc: Scan,
          codes: np.ndarray, client_pid: int) -> tuple[list[TagEstimate], dict[str, str]]:
    _one_thread(client_pid)
    loc = get_method(method, **options)
    tags = read_tags(path, ctx.survey, ctx.poses, sc, codes)
    return locate_tags(loc, tags, ctx)


def locate_distributed(
    bundle_path: str | Path,
    method: str = DEFAULT_METHOD,
    *,
    scheduler: str | None = None,
    workers: int | None = None,
    options: dict[str, Any] | None = None,
    batch_tags: int = 64,
    processes: bool = True,
) -> Result:
    """Locate and order every tag of a Parquet bundle on a Dask cluster.

    Parameters
    ----------
    bundle_path : str or Path
        A bundle directory with ``reads.parquet``, visible to every worker at this path.
    method : str
        A method whose tags can be placed one by one (see :func:`tagorder.stream.finish`).
    scheduler : str, optional
        Address of a running scheduler (``tcp://HOST:PORT``).
    workers : int, optional
        Without ``scheduler``: start a LocalCluster of this many workers (one thread
        each) for the call; default 1.
    options : dict, optional
        The method's options.
    batch_tags : int
        Tags per task.
    processes : bool
        LocalCluster workers as processes (real parallelism) or threads of this process
        (starts in well under a second; the kernels release the GIL, the Python around
        them does not).

    Returns
    -------
    Result
        Equal to ``locate_bundle(load_bundle(bundle_path), method, options=options)``.
    """
    from dask.distributed import Client, LocalCluster

    options = dict(options or {})
    loc = get_method(method, **options)
    if not streamable(loc):
        raise ValueError(f"method {method!r} compares tags with each other; it cannot be "
                         "split into per-tag tasks (use tagorder.pipeline.locate_bundle)")
    if scheduler is not None and workers is not None:
        raise ValueError("give scheduler (a running cluster) or workers (a local one), "
                         "not both")
    if workers is not None and workers < 1:
        raise ValueError(f"workers must be >= 1, got {workers}")
    root = Path(bundle_path)
    rf = root / "reads.parquet"
    if not rf.is_file() or (root / "reads.csv").is_file():
        raise ValueError(f"{root}: locate_distributed reads reads.parquet (write the bundle "
                         "with reads_format='parquet')")
    meta = load_meta(root)
    sc = scan(rf, meta.survey, meta.poses, meta.catalog)
    ctx = stream_context(meta, sc)
    ignored = [str(e) for e in sc.epcs[~sc.known]]
    parts = partition(sc, batch_tags)
    cluster = None
    if scheduler is None:
        cluster = LocalCluster(n_workers=workers or 1, threads_per_worker=1,
                               processes=processes, dashboard_address=None,
                               silence_logs=logging.ERROR)
        client = Client(cluster)
    else:
        client = Client(scheduler)
    try:
        ctx_f, sc_f = client.scatter([ctx, sc], broadcast=True)
        futures = client.map(_task, [str(rf)] * len(parts), [method] * len(parts),
                             [options] * len(parts), [ctx_f] * len(parts),
                             [sc_f] * len(parts), parts, [os.getpid()] * len(parts),
                             pure=False)
        estimates: list[TagEstimate] = []
        unplaced: dict[str, str] = {}
        for ests, unpl in client.gather(futures):
            estimates.extend(ests)
            unplaced.update(unpl)
        estimates = finish(loc, estimates, ctx, mapper=cluster_map(client))
    finally:
        client.close()
        if cluster is not None:
            cluster.close()
    return assemble_result(loc.name, estimates, unplaced, ignored, meta.catalog)
