"""AdaRF's L1 and L2 differential holograms (Wang et al., "AdaRF: Adaptive RFID-based
Indoor Localization Using Deep Learning Enhanced Holography", Proc. ACM IMWUT 3(3), 2019;
the definitions of its public code, ``codes/hologram.py``), on the shared engine.

Both compare, per channel, the phase *difference* between two reader locations a gap
apart with the difference the candidate position predicts (:mod:`.hologram.pairs`):

* L1: likelihood ∝ exp(Σ_f Σ_g cos(Δθ_meas − Δθ_model)) — image Σ cos / Σ 1.
* L2: likelihood ∝ exp(−Σ_f Σ_g |Δθ_meas − Δθ_model|) — image exp(−Σ|·| / Σ 1).

Readings chosen where the definition leaves room:

1. The gap is a path distance, ``gap_m`` = 0.02 m: AdaRF's default gap of one aperture
   point on its 2 cm grid. Each virtual antenna is paired with the first one of its row
   (antenna port × channel) at least that far along the path (within 2·gap), so stop-and-go
   and continuous surveys, one antenna or several, all work.
2. The phase at a location is the circular mean of its reads (AdaRF averages the raw
   values arithmetically, which breaks at the 0/2π wrap).
3. AdaRF keeps only aperture points where every channel was read; here a pair needs only
   its own two reads, so a missed channel costs only its pairs.
4. L2's |·| is taken of the wrapped difference (AdaRF unwraps the profile first; for gaps
   shorter than λ/4 of path both agree).
5. Every pair weighs 1, as in AdaRF; the image is normalised so a perfect fit is 1.
"""

from __future__ import annotations

from dataclasses import replace
from typing import Any, ClassVar

import numpy as np

from tagorder.localize.base import Context
from tagorder.localize.holobase import HologramLocalizer
from tagorder.localize.hologram import Combine, Problem
from tagorder.localize.hologram.pairs import ABSOLUTE, COSINE, make_pairs
from tagorder.localize.preprocess import VirtualArray
from tagorder.model import TagReads


def pair_problem(va: VirtualArray, *, gap_m: float, mode: int,
                 weight: np.ndarray | None = None) -> Problem:
    """A PAIRS problem over ``va``'s virtual antennas, each paired ``gap_m`` ahead."""
    base = va.problem(Combine.GROUPED)
    ps = make_pairs(base.theta_rad, va.path_m, va.row_start, gap_m=gap_m, mode=mode,
                    weight=weight)
    return replace(base, combine=Combine.PAIRS, pairs=ps)


class AdaRFL1(HologramLocalizer):
    """``adarf-l1``: AdaRF's L1 hologram (von Mises likelihood of adjacent-location phase
    differences per channel).

    Parameters
    ----------
    gap_m : float
        Path distance between the two locations of a pair, metres (AdaRF: one 2 cm
        aperture step).
    """

    name = "adarf-l1"
    mode: ClassVar[int] = COSINE

    def __init__(self, *, gap_m: float = 0.02, **options: Any) -> None:
        super().__init__(**options)
        if not gap_m > 0:
            raise ValueError(f"gap_m must be positive, got {gap_m!r}")
        self.gap_m = gap_m

    def problem(self, va: VirtualArray, tag: TagReads, ctx: Context) -> Problem:
        prob = pair_problem(va, gap_m=self.gap_m, mode=self.mode)
        if len(prob.pairs) == 0:
            from tagorder.localize.base import NotLocatable

            raise NotLocatable(f"no two reads of one channel {self.gap_m:g} m apart")
        return prob


class AdaRFL2(AdaRFL1):
    """``adarf-l2``: AdaRF's L2 hologram (Laplace likelihood of the same differences)."""

    name = "adarf-l2"
    mode: ClassVar[int] = ABSOLUTE
