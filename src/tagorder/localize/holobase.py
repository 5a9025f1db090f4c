"""The common frame of every hologram method: virtual antennas → problem → peak."""

from __future__ import annotations

from abc import abstractmethod
from typing import Any, ClassVar

import numpy as np

from tagorder.localize.base import Context, Localizer, NotLocatable
from tagorder.localize.hologram import Combine, Problem, search
from tagorder.localize.hologram.pairs import COSINE
from tagorder.localize.hologram.pairsearch import pair_search
from tagorder.localize.hologram.peak import Peak
from tagorder.localize.preprocess import VirtualArray, virtual_array
from tagorder.model import TagEstimate, TagReads


def tag_region(tag: TagReads, ctx: Context, *, reach_m: float = 0.6) -> np.ndarray:
    """The survey's search region, cut along x to where this tag's antennas were (a tag is
    only read within the beam, so it lies within ``reach_m`` of the antennas' x span), and
    to the tag's band in ``ctx.x_windows_m`` where it has one that meets the rest."""
    reg = np.array(ctx.region_m, dtype=np.float64)
    xyz = tag.reads.antenna_xyz_m
    assert xyz is not None
    lo = max(reg[0, 0], float(xyz[:, 0].min()) - reach_m)
    hi = min(reg[0, 1], float(xyz[:, 0].max()) + reach_m)
    if hi >= lo:
        reg[0] = (lo, hi)
    band = (ctx.x_windows_m or {}).get(tag.epc)
    if band is not None:
        lo, hi = max(reg[0, 0], band[0]), min(reg[0, 1], band[1])
        if hi > lo:
            reg[0] = (lo, hi)
    return reg


class HologramLocalizer(Localizer):
    """Base of the hologram methods.

    Parameters
    ----------
    bin_m : float
        Virtual antenna bin along the path, metres.
    coarse_step_m : float or (float, float, float)
        Coarse grid step per axis, metres; 0 collapses an axis (height by default: the
        phase along the path hardly depends on it) until the sweep of
        :func:`~tagorder.localize.hologram.search`.
    fine_step_m : float
        Final refinement step, metres.
    pi_ambiguity : bool or None
        Work with 2θ to survive the θ/θ+π ambiguity; None detects it (default).
    location_m : float
        Path length of one reader location (all channels; MobiTagbot's A_k), metres.
    """

    combine_name: ClassVar[str] = ""
    lean_search: bool = False
    """COSINE pair problems: :func:`~.hologram.pairsearch.pair_search`'s lean schedule."""
    lean_options: ClassVar[dict[str, Any]] = {}
    """Further :func:`~.hologram.pairsearch.pair_search` options of the lean schedule."""

    def __init__(self, *, bin_m: float = 0.005,
                 coarse_step_m: float | tuple[float, float, float] = (0.02, 0.03, 0.0),
                 fine_step_m: float = 0.002, pi_ambiguity: bool | None = None,
                 location_m: float = 0.05, **options: Any) -> None:
        super().__init__(**options)
        if bin_m <= 0 or fine_step_m <= 0 or np.any(np.asarray(coarse_step_m) < 0):
            raise ValueError("bin_m and fine_step_m must be positive, coarse_step_m >= 0")
        self.bin_m = bin_m
        self.coarse_step_m = coarse_step_m
        self.fine_step_m = fine_step_m
        if pi_ambiguity is not None and not isinstance(pi_ambiguity, bool | np.bool_):
            raise ValueError(f"pi_ambiguity must be true, false or null (detect), "
                             f"got {pi_ambiguity!r}")
        self.pi_ambiguity = None if pi_ambiguity is None else bool(pi_ambiguity)
        self.location_m = location_m

    def virtual_antennas(self, tag: TagReads) -> VirtualArray:
        return virtual_array(tag, bin_m=self.bin_m, location_m=self.location_m,
                             pi_ambiguity=self.pi_ambiguity)

    @abstractmethod
    def problem(self, va: VirtualArray, tag: TagReads, ctx: Context) -> Problem:
        """The hologram problem of this method for one tag."""

    def _prepare(self, tag: TagReads, ctx: Context) -> tuple[VirtualArray, Problem, np.ndarray]:
        """The steps every hologram method shares before its own: the virtual antennas
        (at least 3, else :class:`NotLocatable`), the problem and the tag's search region
        (shape (3, 2), m)."""
        va = self.virtual_antennas(tag)
        if len(va) < 3:
            raise NotLocatable(f"only {len(va)} virtual antennas")
        return va, self.problem(va, tag, ctx), tag_region(tag, ctx)

    def _search(self, prob: Problem, region: np.ndarray) -> Peak:
        """The coarse-to-fine peak search at this method's steps. COSINE pair problems run
        compiled whole (:mod:`.hologram.pairsearch`): the shared schedule's peaks, or with
        :attr:`lean_search` the lean schedule's."""
        ps = prob.pairs
        if prob.combine is Combine.PAIRS and ps is not None and ps.mode == COSINE \
                and ps.weight.sum() > 0:
            return pair_search(prob.ant_xyz_m, prob.k_rad_m, ps, region,
                               coarse_step_m=self.coarse_step_m,
                               fine_step_m=self.fine_step_m, lean=self.lean_search,
                               **(self.lean_options if self.lean_search else {}))
        return search(prob, region, coarse_step_m=self.coarse_step_m,
                      fine_step_m=self.fine_step_m)

    def _locate_tag(self, tag: TagReads, ctx: Context) -> TagEstimate:
        va, prob, region = self._prepare(tag, ctx)
        pk = self._search(prob, region)
        x, y, z = (float(v) for v in pk.xyz_m)
        conf = float(np.clip(pk.value, 0, 1) * (0.5 + 0.5 * pk.sharpness))
        return TagEstimate(tag.epc, x, y, z, order_key=x, confidence=conf,
                           info={"peak": pk.value, "sharpness": pk.sharpness,
                                 "virtual_antennas": len(va), "phase_mult": va.mult})
