"""The Dask executor: the per-tag work of a survey on a Dask distributed cluster.

For a source whose workers can read their tags themselves (a Parquet bundle:
:meth:`~tagorder.pipeline.sources.Source.remote`) pass 2 is split into about
``tasks_per_worker · workers`` tasks of consecutive row groups, each placing the tags
whose reads start in its groups and reading its rows from the file
(:func:`tagorder.pipeline.readers.read_task`): the workers must see the bundle at the same
path (a shared filesystem, or the same machine). For any other source (a CSV bundle, an
imported ItemTest export) the client streams the tags and sends each task its tags' reads
(``batch_tags`` tags per task). Either way at most ``4 · workers`` tasks are in flight
and the client gathers the outputs in order; the method's whole-survey phase maps its
spreadable part over the cluster again (:func:`cluster_map`).
"""

from __future__ import annotations

import logging
import os
from collections.abc import Callable, Iterator
from typing import Any

from tagorder.pipeline.executors import (
    Executor,
    Job,
    batched,
    in_order,
    read_and_run,
    remote_map,
    single_thread,
)
from tagorder.pipeline.sources import Source


def _one_thread(client_pid: int) -> None:
    """In a worker process, the kernels run on this task's thread only (a worker runs as
    many tasks at once as it has threads; numba's thread count is per calling thread)."""
    if os.getpid() != client_pid:
        single_thread()


def _apply(fn: Callable[[Any], Any], items: list[Any], client_pid: int) -> list[Any]:
    _one_thread(client_pid)
    return [fn(x) for x in items]


def cluster_map(client: Any, chunk: int = 64) -> Callable[[Callable, list], list]:
    """A ``map`` over the cluster in tasks of ``chunk`` items (the whole-survey phase's
    spreadable part, :func:`tagorder.pipeline.jobs.finish`), results in order."""

    def mapper(fn: Callable[[Any], Any], items: list[Any]) -> list[Any]:
        items = list(items)
        if not items:
            return []
        parts = client.scatter([items[i:i + chunk] for i in range(0, len(items), chunk)])
        futures = client.map(_apply, [fn] * len(parts), parts,  # data sent once, not in
                             [os.getpid()] * len(parts), pure=False)  # the task graph
        return [r for part in client.gather(futures) for r in part]

    return mapper


def _read_and_run(job: Job, reader: Callable[[Any], Any], part: Any, client_pid: int) -> Any:
    _one_thread(client_pid)
    return read_and_run(job, reader, part)


def _run(job: Job, tags: list, client_pid: int) -> Any:
    _one_thread(client_pid)
    return job(tags)


class DaskCluster(Executor):
    """Run the job on a Dask cluster.

    Parameters
    ----------
    scheduler : str, optional
        Address of a running scheduler (``tcp://HOST:PORT``).
    workers : int, optional
        Without ``scheduler``: start a LocalCluster of this many workers (one thread
        each) for the run; default 1.
    batch_tags : int
        Tags per task, when the client sends the tags.
    tasks_per_worker : int
        Tasks per worker, when the workers read their tags.
    processes : bool
        LocalCluster workers as processes (real parallelism) or threads of this process
        (starts in well under a second; the kernels release the GIL, the Python around
        them does not).

    Raises
    ------
    ValueError
        Both ``scheduler`` and ``workers``, or ``workers`` < 1.
    """

    def __init__(self, scheduler: str | None = None, workers: int | None = None, *,
                 batch_tags: int = 64, tasks_per_worker: int = 8,
                 processes: bool = True) -> None:
        if scheduler is not None and workers is not None:
            raise ValueError("give scheduler (a running cluster) or workers (a local one), "
                             "not both")
        if workers is not None and workers < 1:
            raise ValueError(f"workers must be >= 1, got {workers}")
        self.scheduler = scheduler
        self.workers = workers
        self.batch_tags = batch_tags
        self.tasks_per_worker = tasks_per_worker
        self.processes = processes
        self._client: Any = None
        self._cluster: Any = None
        self._job: Any = None

    def start(self, job: Job) -> None:
        from dask.distributed import Client, LocalCluster

        if self.scheduler is None:
            self._cluster = LocalCluster(n_workers=self.workers or 1, threads_per_worker=1,
                                         processes=self.processes, dashboard_address=None,
                                         silence_logs=logging.ERROR)
            self._client = Client(self._cluster)
        else:
            self._client = Client(self.scheduler)
        self._job = self._client.scatter(job, broadcast=True, hash=False)
        self.mapper = cluster_map(self._client)

    def swap(self, job: Job) -> None:
        assert self._client is not None, "start(job) first"
        self._job = self._client.scatter(job, broadcast=True, hash=False)

    def __exit__(self, *exc: object) -> None:
        if self._client is not None:
            self._client.close()
        if self._cluster is not None:
            self._cluster.close()
        self._client = self._cluster = None

    def map(self, job: Job, source: Source) -> Iterator[tuple[int, Any]]:
        client = self._client
        assert client is not None, "start(job) first"
        pid = os.getpid()
        n_workers = max(len(client.scheduler_info().get("workers", {})), 1)
        remote = source.remote(self.tasks_per_worker * n_workers, split_last=n_workers)
        if remote is not None:
            reader_f = client.scatter(remote.reader, broadcast=True, hash=False)
            job_f = self._job
            yield from remote_map(
                remote, lambda part: client.submit(_read_and_run, job_f, reader_f, part, pid,
                                                   pure=False), 4 * n_workers)
            return
        yield from in_order(((client.submit(_run, self._job, b, pid, pure=False), len(b))
                             for b in batched(source.tags(), self.batch_tags)), 4 * n_workers)
