"""Run benchmark scenes on a process pool (spawned workers, one numba thread each)."""

from __future__ import annotations

import multiprocessing as mp
import sys
from collections.abc import Callable, Sequence
from concurrent.futures import ProcessPoolExecutor
from typing import Any


def _init_worker() -> None:
    try:
        import numba

        numba.set_num_threads(1)
    except Exception:  # pragma: no cover
        pass


def run_scenes(fn: Callable[[Any, int], dict[str, Any]], jobs: Sequence[tuple[Any, int]], *,
               workers: int, progress_every: int = 0) -> list[dict[str, Any]]:
    """``fn(setting, seed)`` for every job, in job order; in-process when ``workers`` ≤ 1.

    Parameters
    ----------
    fn : callable
        A module-level function (it is pickled to the workers).
    jobs : sequence of (setting, seed)
    workers : int
    progress_every : int
        Print a progress line to stderr every so many finished scenes (0: never).
    """
    if workers <= 1:
        return [fn(s, seed) for s, seed in jobs]
    out = []
    with ProcessPoolExecutor(workers, mp_context=mp.get_context("spawn"),
                             initializer=_init_worker) as ex:
        futs = [ex.submit(fn, s, seed) for s, seed in jobs]
        for i, f in enumerate(futs):
            out.append(f.result())
            if progress_every and (i + 1) % progress_every == 0:
                print(f"  {i + 1}/{len(futs)} scenes", file=sys.stderr, flush=True)
    return out
