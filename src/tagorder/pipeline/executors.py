"""Executors: where a job (:mod:`.jobs`) runs on a source's tags.

An executor is a context manager; inside it, :meth:`Executor.map` runs ``job`` on batches
of the source's tags and yields each batch's output in the source's order, and
:attr:`Executor.mapper` is a ``map`` over the same workers for the method's whole-survey
phase (:func:`.jobs.finish`). The tags in flight are bounded, so a streaming source stays
streaming.

- :class:`InProcess`: this process, one batch after the other.
- :class:`Processes`: N worker processes, each single-threaded (two cores run two tags at
  once instead of waking a thread pool per kernel call), forked from a fork server whose
  kernels are already loaded (:mod:`.warm`; spawned where there is no fork server).
- :class:`tagorder.pipeline.dask.DaskCluster`: a Dask cluster (running, or a local one).
"""

from __future__ import annotations

from collections import deque
from collections.abc import Callable, Iterable, Iterator
from typing import TYPE_CHECKING, Any

from tagorder._forkserver import worker_context
from tagorder.model import TagReads
from tagorder.pipeline.sources import Remote, Source

if TYPE_CHECKING:  # the process pool's modules load only when one starts
    from concurrent.futures import ProcessPoolExecutor

Job = Callable[[list[TagReads]], Any]


def single_thread() -> None:
    """In a worker process: the kernels run on the calling thread only."""
    import numba

    from tagorder.localize.hologram import fast

    numba.set_num_threads(1)
    fast.SERIAL_EVALUATIONS = 1 << 62


def batched(tags: Iterable[TagReads], n: int) -> Iterator[list[TagReads]]:
    """Lists of ``n`` consecutive tags (the last may be shorter)."""
    batch: list[TagReads] = []
    for t in tags:
        batch.append(t)
        if len(batch) >= n:
            yield batch
            batch = []
    if batch:
        yield batch


def in_order(tasks: Iterable[tuple[Any, int]], in_flight: int
             ) -> Iterator[tuple[int, Any]]:
    """(n, result) of each submitted ``(future, n)`` of ``tasks``, in their order, with at
    most ``in_flight`` futures beyond the one awaited (``tasks`` is consumed lazily, so a
    streaming source stays streaming)."""
    pending: deque[tuple[Any, int]] = deque()
    for task in tasks:
        pending.append(task)
        while len(pending) > in_flight:
            fut, n = pending.popleft()
            yield n, fut.result()
    while pending:
        fut, n = pending.popleft()
        yield n, fut.result()


def remote_map(remote: Remote, submit: Callable[[Any], Any], in_flight: int
               ) -> Iterator[tuple[int, Any]]:
    """(number of tags, job output) per part of ``remote``, in order, where
    ``submit(part)`` returns a future of ``(output, stats, check)`` (a worker's
    :func:`read_and_run`); at most ``in_flight`` parts beyond the one awaited
    (:func:`in_order`). The parts' counters and row checks go to ``remote`` in order."""
    for n, (out, stats, check) in in_order(((submit(p), len(p)) for p in remote.parts),
                                            in_flight):
        remote.done(stats, check)
        yield n, out
    remote.close()


def read_and_run(job: Job, reader: Callable[[Any], tuple[list[TagReads], Any, Any]],
                 part: Any) -> tuple[Any, Any, Any]:
    """In a worker: read a remote part's tags (``reader(part)``) and run ``job`` on them;
    (output, stats, check)."""
    tags, stats, check = reader(part)
    return job(tags), stats, check


class Executor:
    """Base class (module docstring). ``batch_tags``: tags per task."""

    batch_tags: int = 16
    mapper: Callable[[Callable, list], Any] | None = None

    def __enter__(self) -> Executor:
        return self

    def __exit__(self, *exc: object) -> None:
        return None

    def start(self, job: Job) -> None:
        """Hand ``job`` to the workers (once, before :meth:`map`)."""

    def swap(self, job: Job) -> None:
        """Hand the started workers another job (a method's second per-tag pass)."""
        self.start(job)

    def map(self, job: Job, source: Source) -> Iterator[tuple[int, Any]]:
        """(number of tags, job output) per batch of ``source``'s tags, in order."""
        raise NotImplementedError


class InProcess(Executor):
    """Run the job here, one tag at a time (progress after each tag)."""

    def __init__(self, batch_tags: int = 1) -> None:
        self.batch_tags = batch_tags

    def map(self, job: Job, source: Source) -> Iterator[tuple[int, Any]]:
        for batch in batched(source.tags(), self.batch_tags):
            yield len(batch), job(batch)


# worker-process state (workers of one thread each)
_W: dict[str, Any] = {}


def _worker_init(job: Job) -> None:
    single_thread()
    _W["job"] = job


def _worker_run(tags: list[TagReads]) -> Any:
    return _W["job"](tags)


def _worker_read_and_run(reader: Callable[[Any], Any], part: Any) -> Any:
    return read_and_run(_W["job"], reader, part)


def worker_warmed() -> bool | None:
    """In a worker: whether its fork server's warm-up ran (None: no warm-up was loaded,
    as in a spawned worker)."""
    import sys

    mod = sys.modules.get("tagorder.pipeline._warm_preload")
    return None if mod is None else bool(mod.WARMED)


class Processes(Executor):
    """``workers`` processes (:func:`worker_context`, started when this is made, so make it
    before the slow reading starts).

    A source whose workers can read their own tags (a Parquet bundle of at least
    ``2 · workers`` row groups: :meth:`Source.remote`) is read by the workers, in about
    ``16 · workers`` tasks of whole row groups (the last ``workers`` split in two, to end
    together): each task is sent its groups and the scan's EPC table (~130 B per EPC), not
    reads, and this process only scans. Any other source (a CSV; a Parquet file of few row
    groups, or whose tags' reads span much of it: :meth:`Source.remote`) is read here and
    sent in tasks of ``batch_tags`` tags. At most ``2 · workers`` tasks are in flight.

    Raises
    ------
    ValueError
        ``workers`` < 1.
    """

    def __init__(self, workers: int, batch_tags: int = 16) -> None:
        if workers < 1:
            raise ValueError(f"workers must be >= 1, got {workers}")
        self.workers = workers
        self.batch_tags = batch_tags
        self._pool: ProcessPoolExecutor | None = None
        self._context = worker_context()

    def start(self, job: Job) -> None:
        from concurrent.futures import ProcessPoolExecutor

        self._pool = ProcessPoolExecutor(self.workers, mp_context=self._context,
                                         initializer=_worker_init, initargs=(job,))
        pool = self._pool
        self.mapper = lambda fn, items: pool.map(fn, items, chunksize=16)

    def __exit__(self, *exc: object) -> None:
        if self._pool is not None:
            self._pool.shutdown(cancel_futures=True)
            self._pool = None

    def swap(self, job: Job) -> None:
        # the job is each worker's initializer argument: a new pool
        self.__exit__()
        self.start(job)

    def map(self, job: Job, source: Source) -> Iterator[tuple[int, Any]]:
        pool = self._pool
        assert pool is not None, "start(job) first"
        remote = source.remote(16 * self.workers, min_tasks=2 * self.workers,
                               split_last=self.workers)
        if remote is not None:
            reader = remote.reader
            yield from remote_map(remote,
                                  lambda part: pool.submit(_worker_read_and_run, reader, part),
                                  2 * self.workers)
            return
        yield from in_order(((pool.submit(_worker_run, b), len(b))  # the reads in flight
                             for b in batched(source.tags(), self.batch_tags)), 2 * self.workers)
