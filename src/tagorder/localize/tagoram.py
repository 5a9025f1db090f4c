"""Tagoram (Yang et al., MobiCom 2014): naive, augmented and differential augmented
holograms (§4.2, eq. 7–11).

Virtual antennas (eq. 5–6) are the bins of :mod:`tagorder.localize.preprocess`: the
survey's poses already place every read's antenna relative to the tags (for a conveyor
the bundle is written in the belt frame, which is eq. 6's A_{m,n} = A_m − V·Δ_{m,n}).

Reading of the paper in this setting: Tagoram's "diversity term" c belongs to one physical
antenna on one frequency (the paper uses one channel). With channel hopping the reader's
and tag's response differ per channel, so a *row* of eq. 11 is one (antenna, channel) pair.
NH and AH ignore c as the paper's NH/AH do, which is why they fail when offsets exist.
"""

from __future__ import annotations

from typing import Any, Literal

from tagorder.localize.base import Context
from tagorder.localize.holobase import HologramLocalizer
from tagorder.localize.hologram import Combine, Problem
from tagorder.localize.preprocess import VirtualArray
from tagorder.model import TagReads


class TagoramNH(HologramLocalizer):
    """``tagoram-nh``: Naive Hologram, eq. 9: x = |Σ_m Σ_n e^{J(h(X,A_mn) − θ_mn)}| with
    h(X, A) = 4π|XA|/λ mod 2π (eq. 7); unit amplitudes, no diversity term."""

    name = "tagoram-nh"

    def problem(self, va: VirtualArray, tag: TagReads, ctx: Context) -> Problem:
        return va.problem(Combine.COHERENT)


class TagoramAH(HologramLocalizer):
    """``tagoram-ah``: Augmented Hologram, eq. 10: each phasor weighted by the virtual
    amplitude ‖S‖ = 2·F(|h − θ|; 0, σ), F the Gaussian upper tail, σ = 0.1 rad (§2).

    |h − θ| is taken after wrapping to [−π, π] (the text leaves it raw; a raw difference
    of two values mod 2π would make the weight depend on where 0 falls)."""

    name = "tagoram-ah"

    def __init__(self, *, sigma_rad: float = 0.1, **options: Any) -> None:
        super().__init__(**options)
        self.sigma_rad = sigma_rad

    def problem(self, va: VirtualArray, tag: TagReads, ctx: Context) -> Problem:
        return va.problem(Combine.AUGMENTED, sigma_rad=self.sigma_rad)


class TagoramDAH(HologramLocalizer):
    """``tagoram-dah``: Differential Augmented Hologram, eq. 11:
    θ_dif = (h(X, A_mn) − θ_mn) − (h(X, A_m1) − θ_m1), S = e^{Jθ_dif},
    ‖S‖ = 2·F(|θ_dif|; 0, √2·σ), x = |Σ_m Σ_n ‖S‖·S|.

    ``reference='first'`` is the paper's: each row (one antenna on one channel) is
    referenced to its first virtual antenna, so one bad first read spoils the row.
    ``reference='robust'`` (default) references each row to the circular mean of its
    residuals at X, angle(Σ_n e^{J(h_mn − θ_mn)}): the diversity term still cancels and no
    single read dominates.
    """

    name = "tagoram-dah"

    def __init__(self, *, sigma_rad: float = 0.1,
                 reference: Literal["robust", "first"] = "robust", **options: Any) -> None:
        super().__init__(**options)
        if reference not in ("robust", "first"):
            raise ValueError(f"reference must be 'robust' or 'first', got {reference!r}")
        self.sigma_rad = sigma_rad
        self.reference = reference

    def problem(self, va: VirtualArray, tag: TagReads, ctx: Context) -> Problem:
        # σ·√2 for the difference of two noisy phases (eq. 11); with the robust
        # reference the reference's own noise is averaged down, but the paper's √2 is kept.
        return va.problem(Combine.DIFFERENTIAL, sigma_rad=self.sigma_rad * 2 ** 0.5,
                          robust_reference=self.reference == "robust")
