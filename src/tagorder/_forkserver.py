"""The worker processes' multiprocessing context, in a module that imports nothing heavy.

:func:`worker_context` starts the fork server (where the platform has one) with
:mod:`tagorder.pipeline._warm_preload` preloaded, so the server loads numba's kernels
(:mod:`tagorder.pipeline.warm`) while its caller goes on. A whole-process run
(``python -m tagorder.stream``, ``tagorder locate --stream --workers N``) calls it before
importing the pipeline, numpy or pyarrow, so the server starts ~0.5 s sooner and is ready
about when the first pass over the reads file ends. Later calls return the same context
(the server runs once per process).
"""

from __future__ import annotations

import os
from typing import Any

PRELOAD = "tagorder.pipeline._warm_preload"


def worker_context() -> Any:
    """The fork server's context (started now, with :data:`PRELOAD`), else spawn's.
    ``TAGORDER_SPAWN=1`` in the environment forces spawned workers (to compare, or where a
    fork server misbehaves)."""
    import multiprocessing as mp

    if "forkserver" not in mp.get_all_start_methods() or os.environ.get("TAGORDER_SPAWN"):
        return mp.get_context("spawn")
    from multiprocessing import forkserver

    ctx = mp.get_context("forkserver")
    ctx.set_forkserver_preload([PRELOAD])
    forkserver.ensure_running()
    return ctx
