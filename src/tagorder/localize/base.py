"""The interface every localizer implements.

A localizer takes a survey (reads with antenna positions resolved, poses, metadata) and
returns one :class:`~tagorder.model.TagEstimate` per tag it can place. Per-tag methods
implement :meth:`Localizer._locate_tag`; methods that compare tags with each other (STPP)
override :meth:`Localizer._locate_all`.
"""

from __future__ import annotations

from abc import ABC
from collections.abc import Callable, Iterable, Mapping
from dataclasses import dataclass
from typing import Any, ClassVar

import numpy as np

from tagorder.model import Poses, Survey, TagEstimate, TagReads


class NotLocatable(Exception):
    """Raised by a method for a tag it cannot place (too few reads, ...): the pipeline
    lists the tag under ``unplaced`` with this message instead of guessing."""


@dataclass
class Context:
    """What a localizer may know besides a tag's reads.

    Attributes
    ----------
    survey : Survey
    poses : Poses
        Odometry (not speed-calibrated: positions in the reads already are).
    region_m : ndarray, shape (3, 2)
        Search bounds ``[[x_lo, x_hi], [y_lo, y_hi], [z_lo, z_hi]]`` in metres, from
        ``search_region``, else the ``shelf`` hint, else the antennas' reach.
    n_tags : int or None
        How many tags the survey has to locate, where the source knows it before the
        first (None: unknown). The default method splits a sample of a large
        survey's tags for its baseline choice (:func:`tagorder.localize.baseline.in_sample`).
    x_windows_m : mapping or None
        EPC -> (x_lo, x_hi), metres: a tag's search held to that band of x as well (where
        it meets the region; a method's second pass, :meth:`Localizer.second_context`).
    only_windowed : bool
        Place only the tags of ``x_windows_m`` (the others are left out, not unplaced).
    reuse_survey_candidates : bool
        A second pass whose :meth:`Localizer.combine_passes` keeps the first pass's
        survey-level candidates of the tags without an x band (``default``'s coherent
        placement): those are not made again.
    depth_held : bool
        A second pass whose region holds the depth to the first pass's shared depth
        (``default``'s item 12): :meth:`Localizer.combine_passes` chooses between each
        tag's two depths.
    """

    survey: Survey
    poses: Poses
    region_m: np.ndarray
    n_tags: int | None = None
    x_windows_m: Mapping[str, tuple[float, float]] | None = None
    only_windowed: bool = False
    reuse_survey_candidates: bool = False
    depth_held: bool = False

    @property
    def frequencies_hz(self) -> np.ndarray | None:
        return self.survey.frequencies_hz


class Localizer(ABC):  # noqa: B024  (hooks have default bodies)
    """Base class of every method in the registry.

    Subclasses set ``name`` (the registry key), ``locates`` (False for methods that only
    order and leave ``x_m`` None) and a numpydoc docstring citing the paper's equations.
    Options are keyword-only constructor arguments; unknown ones are refused.
    """

    name: ClassVar[str] = ""
    locates: ClassVar[bool] = True
    min_reads: ClassVar[int] = 8

    def __init__(self, **options: Any) -> None:
        if options:
            raise TypeError(f"{type(self).__name__} got unknown options: {sorted(options)}")

    def second_context(self, estimates: list[TagEstimate], ctx: Context) -> Context | None:
        """The context of a second per-tag pass, from the first pass's estimates, or None
        (the default: one pass). :func:`tagorder.pipeline.locate` runs the per-tag phase
        again with it and hands both passes to :meth:`combine_passes`."""
        return None

    def combine_passes(self, first: list[TagEstimate], second: list[TagEstimate],
                       ctx: Context | None = None) -> list[TagEstimate]:
        """Each tag's estimate from the two passes (default: the first's), in ``first``'s
        order; ``ctx`` is the second pass's context. Must return ``first`` unchanged when
        ``second`` is ``first``."""
        return first

    def locate(
        self,
        tags: Iterable[TagReads],
        ctx: Context,
        *,
        progress: Callable[[int], None] | None = None,
    ) -> tuple[list[TagEstimate], dict[str, str]]:
        """Place every tag.

        Returns
        -------
        estimates : list of TagEstimate
        unplaced : dict
            EPC -> reason, for tags the method could not place.
        """
        tags = list(tags)
        for t in tags:
            if t.reads.antenna_xyz_m is None:
                raise ValueError("antenna positions are not resolved; use tagorder.pipeline")
        return self._locate_all(tags, ctx, progress)

    def _locate_all(
        self,
        tags: list[TagReads],
        ctx: Context,
        progress: Callable[[int], None] | None,
    ) -> tuple[list[TagEstimate], dict[str, str]]:
        out: list[TagEstimate] = []
        unplaced: dict[str, str] = {}
        for t in tags:
            if ctx.only_windowed and t.epc not in (ctx.x_windows_m or {}):
                pass  # a second pass for other tags
            elif len(t) < self.min_reads:
                unplaced[t.epc] = f"only {len(t)} reads (need {self.min_reads})"
            else:
                try:
                    out.append(self._locate_tag(t, ctx))
                except NotLocatable as exc:
                    unplaced[t.epc] = str(exc)
            if progress is not None:
                progress(1)
        return out, unplaced

    def _locate_tag(self, tag: TagReads, ctx: Context) -> TagEstimate:  # pragma: no cover
        raise NotImplementedError(f"{type(self).__name__} must implement _locate_tag")
