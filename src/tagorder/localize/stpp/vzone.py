"""STPP's reference profile (§2.2, §4.2) and V-zone detection by subsequence DTW (§3.1).

See :mod:`tagorder.localize.stpp.core` for the method and the readings of the paper.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from tagorder.localize.dtw import (
    PackedSegments,
    Segments,
    match_many_plain,
    match_many_segmented,
    segment_profile,
)
from tagorder.localize.stpp.profile import Profile

TWO_PI = 2.0 * np.pi
MAX_REF_HALF = 1500
"""Reference samples on each side of the bottom, at most."""
MAX_CELLS = 8_000_000
"""DTW cells per trial offset, at most: longer measured profiles are decimated for the
match (every k-th read; the fit still uses all of them)."""


@dataclass(frozen=True)
class Reference:
    """A reference phase profile (§2.2) at constant speed, for each trial offset.

    Attributes
    ----------
    time_s : ndarray, shape (n,)
        Sample times, 0 at the perpendicular point.
    phases : ndarray, shape (n_offsets, n)
        ``(4π·sqrt(D² + (v·t)²)/λ + μ_k) mod 2π`` for offsets ``μ_k = 2πk/n_offsets``.
    segments : list of Segments or None
        The segmented form of each row (segmented DTW only).
    core : (int, int)
        Inclusive sample span around the bottom where the phase has risen by at most
        ``fit_rise_rad``: the window mapped onto the measured profile for the fit.
    half_path_m : float
        Half-width of the core along the path (used for the Y comparison window).
    """

    time_s: np.ndarray
    phases: np.ndarray
    segments: list[Segments] | None
    core: tuple[int, int]
    half_path_m: float
    distance_m: float
    speed_m_s: float
    wavelength_m: float
    window: int | None
    phase_scale: float = 1.0
    packed: PackedSegments | None = None
    ranges: np.ndarray | None = None
    """Per offset, the inclusive index ranges (samples, or segments when segmented) of the
    core and of the bottom, shape (n_offsets, 2, 2)."""

    @property
    def durations(self) -> np.ndarray:
        """Total time interval of each offset's segments (segmented references only)."""
        assert self.packed is not None
        d = self.__dict__.get("_durations")
        if d is None:
            d = np.add.reduceat(self.packed.dur_s, self.packed.start[:-1])
            object.__setattr__(self, "_durations", d)
        return d

    @property
    def curvature(self) -> float:
        """Half the second time derivative of the phase at the bottom, ``k·v²/(2D)`` with
        ``k = 4π·phase_scale/λ`` (rad/s²): what a fitted ``a`` should be near."""
        k = 2.0 * TWO_PI * self.phase_scale / self.wavelength_m
        return k * self.speed_m_s ** 2 / (2.0 * self.distance_m)


def build_reference(
    *, distance_m: float, speed_m_s: float, wavelength_m: float, dt_s: float,
    periods: float, n_offsets: int, window: int | None, fit_rise_rad: float,
    phase_scale: float = 1.0,
) -> Reference:
    """The reference profile for one antenna (§2.2, §4.2).

    It spans the part of the pass where the round-trip phase rises by ``periods/2`` turns
    (2π each) on each side of the bottom, so ``periods`` is the total phase travel of the
    reference in turns (4 by default, §4.2: "a 4-period reference phase profile"). The
    unknown offset μ of eq. 1 is not known in advance, so ``n_offsets`` shifted copies are
    built, each matched in turn. ``phase_scale`` 2 builds the profile of ``2θ`` (half-wave
    mode); ``periods`` and ``fit_rise_rad`` keep their meaning in θ. At most
    ``2·MAX_REF_HALF + 1`` samples: a slow pass is sampled more coarsely than ``dt_s``.
    """
    k = 2.0 * TWO_PI * phase_scale / wavelength_m  # phase per metre of range
    # the same stretch of path whatever the phase scale: periods and rise are in turns of θ
    rise_side = np.pi * periods * phase_scale  # periods/2 turns on each side
    fit_rise_rad = fit_rise_rad * phase_scale
    half_x = np.sqrt((distance_m + rise_side / k) ** 2 - distance_m ** 2)
    half_t = half_x / speed_m_s
    dt_s = max(dt_s, half_t / MAX_REF_HALF)
    n_half = max(int(np.ceil(half_t / dt_s)), 2)
    t = np.arange(-n_half, n_half + 1) * dt_s
    rng = np.sqrt(distance_m ** 2 + (speed_m_s * t) ** 2)
    phi = k * rng
    rise = phi - phi[n_half]
    core_idx = np.flatnonzero(rise <= fit_rise_rad)
    core = (int(core_idx[0]), int(core_idx[-1]))
    half_path = float(np.sqrt((distance_m + fit_rise_rad / k) ** 2 - distance_m ** 2))
    mus = TWO_PI * np.arange(n_offsets) / n_offsets
    phases = np.mod(phi[None, :] + mus[:, None], TWO_PI)
    segs = None
    mid = n_half
    if window is not None:
        segs = [segment_profile(t, row, window) for row in phases]
        ranges = np.array([[[_segment_of(sg, core[0]), _segment_of(sg, core[1])],
                            [_segment_of(sg, mid), _segment_of(sg, mid)]] for sg in segs])
        packed = PackedSegments.pack(segs)
    else:
        ranges = np.array([[[core[0], core[1]], [mid, mid]]] * n_offsets)
        packed = None
    return Reference(time_s=t, phases=phases, segments=segs, core=core,
                     half_path_m=half_path, distance_m=float(distance_m),
                     speed_m_s=float(speed_m_s), wavelength_m=float(wavelength_m),
                     window=window, phase_scale=float(phase_scale), packed=packed,
                     ranges=ranges.astype(np.int64))


@dataclass
class VZone:
    """Where the reference's core landed in a measured profile."""

    lo: int
    hi: int
    bottom: int
    cost: float
    offset_index: int


def vzone_candidates(profile: Profile, ref: Reference, *, weight: str = "reference",
                     distance: str = "bounds", circular: bool = True) -> list[VZone]:
    """Match the reference inside the measured profile (subsequence DTW, open begin and
    end) for every trial offset and map the reference's core and bottom onto measured
    samples through each warping path (§3.1.1). Cheapest first.

    ``cost`` is normalised: per reference second (segmented DTW, whose local costs are
    time-weighted) or per reference sample (plain DTW), so it reads as radians.
    """
    assert ref.ranges is not None
    n_ref = len(ref.time_s) if ref.packed is None else int(ref.packed.start[1])
    per_q = 1 if ref.packed is None else max(int(ref.window or 1), 1)
    step = int(np.ceil(n_ref * len(profile) / per_q / MAX_CELLS))
    if step > 1:
        out = vzone_candidates(
            Profile(antenna=profile.antenna, time_s=profile.time_s[::step],
                    phase_rad=profile.phase_rad[::step], path_m=profile.path_m[::step],
                    yz_m=profile.yz_m[::step], freq_hz=profile.freq_hz,
                    n_channels=profile.n_channels),
            ref, weight=weight, distance=distance, circular=circular)
        last = len(profile) - 1
        return [VZone(lo=v.lo * step, hi=min(v.hi * step + step - 1, last),
                      bottom=min(v.bottom * step, last), cost=v.cost,
                      offset_index=v.offset_index) for v in out]
    out: list[VZone] = []
    if ref.packed is not None:
        qsegs = segment_profile(profile.time_s, profile.phase_rad, int(ref.window or 1))
        cost, spans = match_many_segmented(ref.packed, qsegs, ref.ranges, weight=weight,
                                           distance=distance, circular=circular)
        durs = ref.durations
        bounds = qsegs.bounds
        for k in range(len(cost)):
            (q_lo, q_hi), (b_lo, b_hi) = spans[k]
            if q_lo < 0 or b_lo < 0:
                continue
            out.append(VZone(lo=int(bounds[q_lo]), hi=int(bounds[q_hi + 1] - 1),
                             bottom=int((bounds[b_lo] + bounds[b_hi + 1] - 1) // 2),
                             cost=float(cost[k] / max(durs[k], 1e-9)), offset_index=k))
    else:
        cost, spans = match_many_plain(ref.phases, profile.phase_rad, ref.ranges,
                                       circular=circular)
        n_ref = len(ref.time_s)
        for k in range(len(cost)):
            (lo, hi), (b_lo, b_hi) = spans[k]
            if lo < 0 or b_lo < 0:
                continue
            out.append(VZone(lo=int(lo), hi=int(hi), bottom=int((b_lo + b_hi) // 2),
                             cost=float(cost[k] / n_ref), offset_index=k))
    out.sort(key=lambda v: v.cost)
    return out


def detect_vzone(profile: Profile, ref: Reference, *, weight: str = "reference",
                 distance: str = "bounds", circular: bool = True) -> VZone:
    """The cheapest V-zone match (see :func:`vzone_candidates`)."""
    return vzone_candidates(profile, ref, weight=weight, distance=distance,
                            circular=circular)[0]


def _segment_of(segs: Segments, sample: int) -> int:
    return int(np.searchsorted(segs.bounds, sample, side="right") - 1)
