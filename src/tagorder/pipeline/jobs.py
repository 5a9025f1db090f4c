"""The per-tag work the executors run, and the method's whole-survey phase after it.

A *job* is a picklable callable ``job(tags) -> (outputs, unplaced)`` on a batch of one
survey's tags, built once per worker: :class:`LocateJob` runs a localizer's per-tag phase
(``Localizer._locate_all``'s loop over ``_locate_tag``); the tracker's job
(:class:`tagorder.track.known.TrackJob`) turns each tag's reads into virtual antennas of
its track first. :func:`finish` runs what a method does after its per-tag loop.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

from tagorder.localize import Context, Localizer, get_method
from tagorder.model import TagEstimate, TagReads


def per_tag(loc: Localizer) -> bool:
    """Whether a method places each tag on its own (so tags can be streamed / spread)."""
    return type(loc)._locate_all is Localizer._locate_all


def streamable(loc: Localizer) -> bool:
    """Whether the method places tags through the per-tag hook ``_locate_tag`` (so its
    per-tag phase can be streamed or spread, and :func:`finish` completes it)."""
    return per_tag(loc) or type(loc)._locate_tag is not Localizer._locate_tag


def locate_tags(loc: Localizer, tags: list[TagReads], ctx: Context
                ) -> tuple[list[TagEstimate], dict[str, str]]:
    """The per-tag phase of ``loc`` (``Localizer._locate_all``'s loop over ``_locate_tag``),
    for a part of the survey's tags."""
    for t in tags:
        if t.reads.antenna_xyz_m is None:
            raise ValueError("antenna positions are not resolved")
    return Localizer._locate_all(loc, tags, ctx, None)


class LocateJob:
    """``job(tags)``: the per-tag phase of ``method`` on a batch of tags.

    Parameters
    ----------
    method : str
    options : dict
        The method's options.
    ctx : Context
        The survey's context (search region included).
    """

    def __init__(self, method: str, options: dict[str, Any], ctx: Context) -> None:
        self.method = method
        self.options = dict(options)
        self.ctx = ctx
        self._loc: Localizer | None = None

    @property
    def loc(self) -> Localizer:
        if self._loc is None:
            self._loc = get_method(self.method, **self.options)
        return self._loc

    def __getstate__(self) -> dict[str, Any]:
        return {"method": self.method, "options": self.options, "ctx": self.ctx,
                "_loc": None}

    def __call__(self, tags: list[TagReads]) -> tuple[list[TagEstimate], dict[str, str]]:
        return locate_tags(self.loc, tags, self.ctx)


class _NotSplittable(Exception):
    pass


class _Placed:
    """Stands for a tag already placed by the per-tag phase: has an EPC and a length,
    nothing else (a whole-survey phase that looked at the reads could not be split)."""

    __slots__ = ("epc", "_n")

    def __init__(self, epc: str, n: int) -> None:
        self.epc = epc
        self._n = n

    def __len__(self) -> int:
        return self._n

    def __getattr__(self, name: str) -> Any:
        raise _NotSplittable(name)


def finish(loc: Localizer, estimates: list[TagEstimate], ctx: Context, *,
           mapper: Callable[[Callable, list], Any] | None = None) -> list[TagEstimate]:
    """The whole-survey phase of ``loc`` after its per-tag phase.

    Nothing for per-tag methods. Otherwise the method's own ``_locate_all`` runs on
    stand-ins of the placed tags (in EPC order, as ``Reads.by_tag`` yields them) whose
    per-tag hook returns the estimates already made, so whatever the method does after
    its per-tag loop (``default``: the long placements' σ, the baseline choice, the
    coherent choice with its joint refinement, the σ pooling and the order confidence;
    ``tagorder-grouped``: the joint
    refinement of neighbours) runs unchanged. A method whose ``_locate_all`` reads the
    tags' reads raises ``ValueError``.

    ``mapper`` (a ``map`` over a worker pool) spreads the parts of that phase a method
    allows to be spread (``tagorder-grouped``'s relocations of neighbours: ``joint_map``).
    """
    estimates = sorted(estimates, key=lambda e: e.epc)
    if per_tag(loc):
        return estimates
    pre = {e.epc: e for e in estimates}
    stand_ins = [_Placed(e.epc, max(loc.min_reads, 1)) for e in estimates]
    loc.__dict__["_locate_tag"] = lambda tag, ctx: pre[tag.epc]
    _unset = object()
    saved = loc.__dict__.get("joint_map", _unset)
    if mapper is not None and hasattr(loc, "joint_map"):
        loc.__dict__["joint_map"] = mapper
    try:
        ests, unplaced = type(loc)._locate_all(loc, stand_ins, ctx, None)
    except _NotSplittable as exc:
        raise ValueError(f"method {loc.name!r} looks at every tag's reads after its per-tag "
                         f"phase ({exc}); use tagorder.pipeline.locate_bundle") from None
    finally:
        del loc.__dict__["_locate_tag"]
        if saved is _unset:
            loc.__dict__.pop("joint_map", None)
        else:
            loc.__dict__["joint_map"] = saved
    assert not unplaced
    return ests
