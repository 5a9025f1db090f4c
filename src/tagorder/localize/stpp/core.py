"""STPP: relative ordering of RFID tags by spatial-temporal phase profiling.

Shangguan, Yang, Liu, Zhou, Liu, *Relative Localization of RFID Tags using Spatial-Temporal
Phase Profiling*, NSDI 2015 (``shared/papers/003_*.txt``).

As the antenna passes a tag (or the tag passes the antenna) the round-trip phase
``θ = (4π·l/λ + μ) mod 2π`` (eq. 1) falls, reaches its lowest value when the antenna is
perpendicular to the tag, and rises again: the phase profile has a *V-zone* whose bottom
marks the moment of passing. STPP

1. finds the V-zone by matching a reference profile computed from the geometry against the
   measured profile with (segmented) DTW (§3.1.1, §3.1.2; kernels in
   :mod:`tagorder.localize.dtw`),
2. fits a quadratic around the V-zone bottom and takes the time of its minimum (§3.1.2,
   last paragraphs); tags are ordered along X by that time, mapped through the antenna's
   position along the path when the poses move (``TagEstimate.order_key``),
3. orders tags along Y (their distance from the antenna's path) by comparing coarse V-zone
   profiles with the metrics ``O(P, Q)`` and ``G(P, Q)`` against one pivot tag (§3.2).

Phase profiles and the fit live in :mod:`tagorder.localize.stpp.profile`, the Y ordering in
:mod:`tagorder.localize.stpp.yorder`.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from typing import Any, ClassVar

import numpy as np

from tagorder import C_M_S
from tagorder.localize.base import Context, Localizer, NotLocatable
from tagorder.localize.dtw import (
    PackedSegments,
    Segments,
    match_many_plain,
    match_many_segmented,
    segment_profile,
)
from tagorder.localize.stpp.profile import Profile, fit_nadir, phase_profiles, pi_flip_fraction
from tagorder.localize.stpp.yorder import y_order
from tagorder.model import TagEstimate, TagReads

TWO_PI = 2.0 * np.pi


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
    matched and the cheapest is kept. ``phase_scale`` 2 builds the profile of ``2θ``
    (half-wave mode); ``periods`` and ``fit_rise_rad`` keep their meaning in θ.
    """
    k = 2.0 * TWO_PI * phase_scale / wavelength_m  # phase per metre of range
    # the same stretch of path whatever the phase scale: periods and rise are in turns of θ
    rise_side = np.pi * periods * phase_scale  # periods/2 turns on each side
    fit_rise_rad = fit_rise_rad * phase_scale
    half_x = np.sqrt((distance_m + rise_side / k) ** 2 - distance_m ** 2)
    half_t = half_x / speed_m_s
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
    out: list[VZone] = []
    if ref.packed is not None:
        qsegs = segment_profile(profile.time_s, profile.phase_rad, int(ref.window or 1))
        cost, spans = match_many_segmented(ref.packed, qsegs, ref.ranges, weight=weight,
                                           distance=distance, circular=circular)
        durs = np.add.reduceat(ref.packed.dur_s, ref.packed.start[:-1])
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


class STPP(Localizer):
    """Spatial-Temporal Phase Profiling (Shangguan et al., NSDI 2015).

    Parameters
    ----------
    window : int or None
        Segment width ``w`` of segmented DTW (§3.1.2, default 5 as in §4.3). ``None``
        runs plain DTW on the samples (§3.1.1).
    periods : float
        Total phase travel of the reference profile in turns (§4.2 default 4).
    n_offsets : int
        Trial values of the unknown phase offset μ (eq. 1) for the reference.
    fit_rise_rad : float
        The quadratic is fitted where the reference has risen at most this much above its
        bottom, mapped onto the measured profile by the DTW path.
    distance_m : float, optional
        Perpendicular distance from the antenna's path to the tags; by default from the
        search region (its centre) and the antenna positions.
    speed_m_s : float, optional
        Speed of the reference profile; by default the mean speed of the antenna along its
        path (0.3 m/s, the paper's, when nothing moves).
    y_segments : int
        ``k``, segments of the coarse V-zone profile compared by O and G (§3.2.1).
    half_wave : bool or 'auto'
        Work with ``2θ mod 2π``, which a reader that reports θ or θ + π at random (Impinj's
        π ambiguity) leaves intact; the reference then uses ``8π·l/λ``. ``'auto'`` turns it on
        when more than a quarter of consecutive reads of a tag on one channel differ by more
        than π/2 (:func:`~tagorder.localize.stpp.profile.pi_flip_fraction`).

    Notes
    -----
    Each estimate's ``info`` holds ``nadir_time_s``, ``y_rank`` (0 = nearest the antenna's
    path), ``y_key`` (signed gap G to the pivot, eq. of §3.2.2), ``dtw_cost`` and the
    antennas used. ``x_m`` is left None: STPP orders, it does not locate.
    """

    name: ClassVar[str] = "stpp"
    locates: ClassVar[bool] = False
    min_reads: ClassVar[int] = 8

    def __init__(
        self,
        *,
        window: int | None = 5,
        periods: float = 4.0,
        n_offsets: int = 8,
        fit_rise_rad: float = np.pi,
        distance_m: float | None = None,
        speed_m_s: float | None = None,
        y_segments: int = 8,
        half_wave: bool | str = "auto",
        seg_weight: str = "reference",
        seg_distance: str = "bounds",
        fit_degree: int = 2,
        circular: bool = True,
        candidates: int = 8,
        curvature_weight: float = 2.0,
        **options: Any,
    ) -> None:
        super().__init__(**options)
        if window is not None and int(window) < 1:
            raise ValueError(f"window must be >= 1 or None, got {window}")
        if periods <= 0:
            raise ValueError(f"periods must be > 0, got {periods}")
        if n_offsets < 1:
            raise ValueError(f"n_offsets must be >= 1, got {n_offsets}")
        if fit_rise_rad <= 0:
            raise ValueError(f"fit_rise_rad must be > 0, got {fit_rise_rad}")
        if y_segments < 2:
            raise ValueError(f"y_segments must be >= 2, got {y_segments}")
        self.window = None if window is None else int(window)
        self.periods = float(periods)
        self.n_offsets = int(n_offsets)
        self.fit_rise_rad = float(fit_rise_rad)
        self.distance_m = distance_m
        self.speed_m_s = speed_m_s
        self.y_segments = int(y_segments)
        if half_wave not in (True, False, "auto"):
            raise ValueError(f"half_wave must be True, False or 'auto', got {half_wave!r}")
        self.half_wave = half_wave
        if fit_degree not in (2, 3, 4):
            raise ValueError(f"fit_degree must be 2, 3 or 4, got {fit_degree}")
        self.fit_degree = int(fit_degree)
        self.circular = bool(circular)
        if candidates < 1:
            raise ValueError(f"candidates must be >= 1, got {candidates}")
        self.candidates = int(candidates)
        self.curvature_weight = float(curvature_weight)
        self.seg_weight = seg_weight
        self.seg_distance = seg_distance

    # ------------------------------------------------------------------ geometry
    def _references(self, profiles: dict[str, list[Profile]], ctx: Context
                    ) -> dict[int, Reference]:
        by_ant: dict[int, list[Profile]] = {}
        for plist in profiles.values():
            for p in plist:
                by_ant.setdefault(p.antenna, []).append(p)
        refs: dict[int, Reference] = {}
        region = np.asarray(ctx.region_m, dtype=np.float64)
        yc = float(region[1].mean())
        zc = float(region[2].mean())
        for ant, plist in by_ant.items():
            diffs = [np.diff(p.time_s) for p in plist if len(p) > 2]
            dt = float(np.median(np.concatenate(diffs))) if diffs else 0.05
            dt = max(dt, 1e-3)
            freq = float(np.median([p.freq_hz for p in plist]))
            ya = float(np.median(np.concatenate([p.yz_m[:, 0] for p in plist])))
            za = float(np.median(np.concatenate([p.yz_m[:, 1] for p in plist])))
            dist = self.distance_m
            if dist is None:
                dist = float(np.hypot(yc - ya, zc - za))
                dist = max(dist, 0.05)
            refs[ant] = self._reference_for(plist, dist, freq, dt, ctx)
        return refs

    def _speed(self, plist: list[Profile], ctx: Context) -> float:
        if self.speed_m_s is not None:
            return float(self.speed_m_s)
        num = 0.0
        den = 0.0
        for p in plist:
            if len(p) > 1:
                num += abs(float(p.path_m[-1] - p.path_m[0]))
                den += float(p.time_s[-1] - p.time_s[0])
        if den > 0 and num / den > 1e-3:
            return num / den
        motion = ctx.survey.extra.get("motion") if ctx.survey.extra else None
        if isinstance(motion, dict):
            for key in ("speed_m_s", "belt_speed_m_s", "belt_velocity_m_s"):
                v = motion.get(key)
                if isinstance(v, list | tuple) and v and all(
                        isinstance(c, int | float) for c in v):
                    v = float(np.linalg.norm(np.asarray(v, dtype=float)))
                if isinstance(v, int | float) and abs(v) > 1e-3:
                    return abs(float(v))
        return 0.3

    def _reference_for(self, plist: list[Profile], dist: float, freq: float, dt: float,
                       ctx: Context) -> Reference:
        return build_reference(
            distance_m=dist, speed_m_s=self._speed(plist, ctx), wavelength_m=C_M_S / freq,
            dt_s=dt, periods=self.periods, n_offsets=self.n_offsets, window=self.window,
            fit_rise_rad=self.fit_rise_rad, phase_scale=2.0 if self._half else 1.0,
        )

    # ------------------------------------------------------------------ per profile
    def _nadir(self, profile: Profile, ref: Reference) -> dict[str, float]:
        """DTW proposes V-zones (one per trial offset, cheapest first); the fit checks them.

        The first candidate whose fitted minimum lies inside its window, with a residual
        under 0.6 rad and a curvature within a factor 3 of the geometry's (``k·v²/(2D)``,
        k = 4π/λ), is kept; if none passes, the best-scoring one. The paper keeps the
        cheapest match only: checking ``candidates`` of them guards against a match that
        lands on a slope of the profile (measured: see bench/results/stpp.md).
        """
        cands = vzone_candidates(profile, ref, weight=self.seg_weight,
                                 distance=self.seg_distance, circular=self.circular)
        scale = ref.phase_scale
        tried: list[tuple[float, VZone, Any]] = []
        last_err = "no candidate"
        for vz in cands[: self.candidates]:
            try:
                fit = fit_nadir(profile, vz.lo, vz.hi, vz.bottom, degree=self.fit_degree)
            except NotLocatable as exc:
                last_err = str(exc)
                continue
            ratio = fit.curvature / ref.curvature if fit.curvature > 0 else 0.0
            plaus = float(np.exp(-self.curvature_weight * abs(np.log(ratio)))) if ratio > 0 \
                else 0.0
            score = (1.0 if fit.ok else 0.2) * float(np.exp(-fit.rms_rad / (0.5 * scale)))
            score *= plaus * float(np.exp(-vz.cost / (0.5 * scale)))
            tried.append((score, vz, fit))
        if not tried:
            raise NotLocatable(last_err)
        score, vz, fit = max(tried, key=lambda t: t[0])
        good = fit.ok and fit.rms_rad < 0.6 * scale
        path = float(np.interp(fit.time_s, profile.time_s, profile.path_m))
        conf = score * min(1.0, fit.n / 12.0)
        if not good:
            conf *= 0.5
        return {"time_s": fit.time_s, "path_m": path, "conf": float(np.clip(conf, 0, 1)),
                "cost": vz.cost, "n": float(fit.n), "rms": fit.rms_rad,
                "candidate": float(cands.index(vz))}

    # ------------------------------------------------------------------ all tags
    def _locate_all(
        self,
        tags: list[TagReads],
        ctx: Context,
        progress: Callable[[int], None] | None,
    ) -> tuple[list[TagEstimate], dict[str, str]]:
        unplaced: dict[str, str] = {}
        profiles: dict[str, list[Profile]] = {}
        half = self.half_wave
        if half == "auto":
            half = pi_flip_fraction(tags) > 0.25
        self._half = bool(half)
        for t in tags:
            if len(t) < self.min_reads:
                unplaced[t.epc] = f"only {len(t)} reads (need {self.min_reads})"
                continue
            plist = [p for p in phase_profiles(t, half_wave=self._half)
                     if len(p) >= self.min_reads]
            if not plist:
                unplaced[t.epc] = (f"no antenna saw it {self.min_reads} times on a stitched "
                                   "channel")
                continue
            profiles[t.epc] = plist
        refs = self._references(profiles, ctx) if profiles else {}
        moving = _poses_move(profiles)
        raw: dict[str, dict[str, Any]] = {}
        for t in tags:
            plist = profiles.get(t.epc)
            if plist is None:
                if progress is not None:
                    progress(1)
                continue
            per_ant = []
            for p in plist:
                try:
                    per_ant.append((p, self._nadir(p, refs[p.antenna])))
                except (NotLocatable, ValueError) as exc:
                    last = str(exc)
                    continue
            if not per_ant:
                unplaced[t.epc] = f"no V-zone found ({last})"
            else:
                raw[t.epc] = _combine(per_ant, moving)
                if not moving:
                    raw[t.epc]["key"] *= _time_sign(ctx)
            if progress is not None:
                progress(1)
        if not raw:
            return [], unplaced
        y = y_order(
            {e: profiles[e] for e in raw},
            {e: r["per_antenna"] for e, r in raw.items()},
            refs, segments=self.y_segments, moving=moving,
        )
        out: list[TagEstimate] = []
        for epc, r in raw.items():
            info = {"nadir_time_s": r["time_s"], "dtw_cost": r["cost"],
                    "antennas": r["antennas"], "n_fit": r["n"],
                    "order_axis": "path_m" if moving else "time_s"}
            if epc in y:
                info["y_rank"], info["y_key"] = y[epc]
            out.append(TagEstimate(epc=epc, x_m=None, y_m=None, z_m=None,
                                   order_key=r["key"], confidence=r["conf"], info=info))
        return out, unplaced


def _time_sign(ctx: Context) -> float:
    """+1 when a later passing means a larger x, which holds for tags carried along −x past
    a still antenna; −1 when survey.json's ``motion`` says they move along +x."""
    motion = ctx.survey.extra.get("motion") if ctx.survey.extra else None
    if isinstance(motion, dict):
        v = motion.get("belt_velocity_m_s")
        if isinstance(v, list | tuple) and v and isinstance(v[0], int | float) and v[0] > 0:
            return -1.0
    return 1.0


def _poses_move(profiles: dict[str, list[Profile]]) -> bool:
    spans = [float(np.ptp(p.path_m)) for plist in profiles.values() for p in plist
             if len(p) > 1]
    return bool(spans) and float(np.median(spans)) > 0.01


def _combine(per_ant: list[tuple[Profile, dict[str, float]]], moving: bool) -> dict[str, Any]:
    """One estimate from the antennas that saw the tag: the confidence-weighted mean of the
    estimates that agree (within 5 cm of path, or 0.2 s) with the most confident one."""
    key_name = "path_m" if moving else "time_s"
    tol = 0.05 if moving else 0.2
    best = max(per_ant, key=lambda pa: pa[1]["conf"] * pa[1]["n"])[1]
    keep = [r for _, r in per_ant if abs(r[key_name] - best[key_name]) <= tol]
    w = [max(r["conf"], 1e-6) * r["n"] for r in keep]
    wsum = sum(w)
    key = sum(wi * r[key_name] for wi, r in zip(w, keep, strict=True)) / wsum
    t = sum(wi * r["time_s"] for wi, r in zip(w, keep, strict=True)) / wsum
    return {
        "key": key, "time_s": t,
        "conf": min(max(float(best["conf"]), 0.0), 1.0),
        "cost": float(best["cost"]), "n": int(sum(r["n"] for r in keep)),
        "antennas": sorted({int(p.antenna) for p, r in per_ant if r in keep}),
        "per_antenna": {int(p.antenna): r for p, r in per_ant},
    }
