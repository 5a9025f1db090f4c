"""One pipeline: source → per-tag job on an executor → the method's whole-survey phase →
ranks and the catalogue diff.

:func:`locate` is the only way from a survey to a :class:`~tagorder.model.Result`: the CLI
(``tagorder locate``, with ``--stream``, ``--workers``, ``--scheduler``), the service,
the benchmarks and the wrappers :func:`locate_bundle`, :func:`tagorder.stream.locate_stream`
and :func:`tagorder.distributed.locate_distributed` all call it, with a source
(:mod:`.sources`) and an executor (:mod:`.executors`, :mod:`.dask`). :func:`run_job` is
the part the tracker shares (:func:`tagorder.track.known.track_known`).
"""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path
from typing import Any

from tagorder.localize import get_method
from tagorder.model import Bundle, Result, TagEstimate
from tagorder.order.slots import RATE, check_rate
from tagorder.pipeline.core import DEFAULT_METHOD, assemble_result
from tagorder.pipeline.executors import Executor, InProcess, Job
from tagorder.pipeline.jobs import LocateJob, finish, streamable
from tagorder.pipeline.sources import MemorySource, Source, open_source


def run_job(source: Source, job: Job, executor: Executor | None = None, *,
            progress: Callable[[int], None] | None = None,
            after: Callable[[Executor, list[Any]], Any] | None = None) -> tuple[list[Any], Any]:
    """Run ``job`` on every tag of ``source`` with ``executor`` (default
    :class:`InProcess`).

    Returns
    -------
    outputs : list
        The job's output per batch, in the source's order.
    after_value
        ``after(executor, outputs)``, called while the executor's workers are still up (the
        whole-survey phase maps over them), or None.
    """
    ex = executor if executor is not None else InProcess()
    outputs: list[Any] = []
    with ex:
        ex.start(job)
        for n, out in ex.map(job, source):
            outputs.append(out)
            if progress is not None:
                progress(n)
        extra = after(ex, outputs) if after is not None else None
    return outputs, extra


def locate(
    source: Source | Bundle | str | Path,
    method: str = DEFAULT_METHOD,
    *,
    options: dict[str, Any] | None = None,
    executor: Executor | None = None,
    progress: Callable[[int], None] | None = None,
    misplaced_rate: float = RATE,
) -> Result:
    """Locate and order every tag of a survey with ``method`` and diff the catalogue.

    Parameters
    ----------
    source : Source, Bundle, str or Path
        A source (:mod:`.sources`), a bundle in memory, or a path for
        :func:`~.sources.open_source` (a bundle directory streams; an ItemTest export is
        imported).
    method : str
        Registry name. A method that compares tags with each other (``stpp``) runs only
        in this process (``executor`` None or :class:`InProcess`), on all tags at once.
    options : dict, optional
        The method's options.
    executor : Executor, optional
        Where the per-tag work runs (default: this process).
    progress : callable, optional
        Called with the number of tags just finished (a method's second per-tag pass,
        :meth:`~tagorder.localize.base.Localizer.second_context`, counts the tags it
        places again).
    misplaced_rate : float
        Prior probability that a book is misplaced, in (0, 1), for the catalogue diff
        (:mod:`tagorder.order.slots`; default 0.1).

    Returns
    -------
    Result
        The same whatever the source and executor (``truth`` is never passed on).
    """
    check_rate(misplaced_rate)
    src = (source if isinstance(source, Source)
           else MemorySource(source) if isinstance(source, Bundle) else open_source(source))
    opts = dict(options or {})
    loc = get_method(method, **opts)
    ctx = src.context()
    if not streamable(loc):
        if executor is not None and not isinstance(executor, InProcess):
            raise ValueError(f"method {method!r} compares tags with each other; it cannot "
                             "be split into per-tag tasks (run it in this process)")
        estimates, unplaced = loc.locate(src.tags(), ctx, progress=progress)
        return assemble_result(loc.name, estimates, unplaced, src.ignored, src.catalog,
                               misplaced_rate=misplaced_rate)
    job = LocateJob(method, opts, ctx)

    def second(ex: Executor, outs: list[Any]) -> list[TagEstimate]:
        # the whole-survey phase, after the method's second per-tag pass where it asks
        # for one (Localizer.second_context), on the same workers
        first = [e for ests, _ in outs for e in ests]
        ctx2 = loc.second_context(first, ctx)
        if ctx2 is not None:
            job2 = LocateJob(method, opts, ctx2)
            again = []
            with src.again():
                if ctx2.only_windowed:  # a few tags: placed here, the workers kept
                    for t in src.tags():
                        if t.epc in (ctx2.x_windows_m or {}):
                            again.extend(job2([t])[0])
                            if progress is not None:
                                progress(1)
                else:
                    ex.swap(job2)
                    for n, (ests, _) in ex.map(job2, src):
                        again.extend(ests)
                        if progress is not None:
                            progress(n)
            first = loc.combine_passes(first, again, ctx2)
        return finish(loc, first, ctx, mapper=ex.mapper)

    outputs, estimates = run_job(src, job, executor, progress=progress, after=second)
    unplaced: dict[str, str] = {}
    for _, unpl in outputs:
        unplaced.update(unpl)
    return assemble_result(loc.name, estimates, unplaced, src.ignored, src.catalog,
                           misplaced_rate=misplaced_rate)


def locate_bundle(
    bundle: Bundle,
    method: str = DEFAULT_METHOD,
    *,
    options: dict[str, Any] | None = None,
    progress: Callable[[int], None] | None = None,
    misplaced_rate: float = RATE,
) -> Result:
    """:func:`locate` on a bundle in memory, in this process."""
    return locate(MemorySource(bundle), method, options=options, progress=progress,
                  misplaced_rate=misplaced_rate)


__all__ = ["locate", "locate_bundle", "run_job"]
