"""STPP: relative ordering of RFID tags by spatial-temporal phase profiling.

Shangguan, Yang, Liu, Zhou, Liu, *Relative Localization of RFID Tags using Spatial-Temporal
Phase Profiling*, NSDI 2015 (``shared/papers/003_*.txt``).

As the antenna passes a tag (or the tag passes the antenna) the round-trip phase
``θ = (4π·l/λ + μ) mod 2π`` (eq. 1) falls, reaches its lowest value when the antenna is
perpendicular to the tag, and rises again: the phase profile has a *V-zone* whose bottom
marks the moment of passing. STPP

1. finds the V-zone by matching a reference profile computed from the geometry (reader
   speed, perpendicular distance, §2.2; 4 periods, §4.2) inside the measured profile with
   subsequence DTW, plain (§3.1.1: ``D_ij = |p_i − q_j|``,
   ``C_ij = D_ij + min(C_i,j−1, C_i−1,j, C_i−1,j−1)``) or segmented (§3.1.2); the cost
   matrix is accumulated and the path backtracked (:mod:`tagorder.localize.dtw`);
2. fits a quadratic around the V-zone bottom and takes the time of its minimum (§3.1.2,
   last paragraphs); tags are ordered along X by that time, mapped through the antenna's
   x along the path when the poses move (``TagEstimate.order_key``);
3. orders tags along Y (their distance from the antenna's path) by comparing coarse V-zone
   profiles with ``O(P, Q)`` and ``G(P, Q)`` against one pivot tag, M − 1 comparisons
   (§3.2; :mod:`tagorder.localize.stpp.yorder`).

Readings and departures, each measured on the simulator (``bench/results/stpp.md``):

* **The unknown offset μ.** The reference of §2.2 has no offset, but the measured V-zone
  bottom sits at ``(4πD/λ + μ) mod 2π`` with μ unknown per tag, and with it every 0/2π jump.
  The reference is built for ``n_offsets`` trial values of μ and each is matched.
* **Segment distance and weight (§3.1.2).** With an open begin and end, the paper's
  ``min(T_P, T_Q)·gap(range_P, range_Q)`` lets the whole reference collapse onto one short
  or wide measured segment at almost no cost (the gap is 0 whenever the ranges overlap):
  that variant orders 19–35 % of tags right. The default weighs by the reference segment's
  interval ``T_P`` and measures ``|L_P − L_Q| + |U_P − U_Q|`` (``seg_weight``,
  ``seg_distance`` select the paper's literal form). The garbled case conditions of the
  paper's distance are read as the two non-overlap cases of segment i of P and j of Q.
* **Circular distance.** Phase lives on a circle: a bottom near 0 reads 0.1 and 6.2 in turn.
  ``circular`` (default) also tries the measured value or segment moved by ±2π.
* **Candidates.** The cheapest match is not always the V-zone (multipath, sparse reads).
  The matches of the ``candidates`` cheapest trial offsets are each fitted and scored by
  DTW cost, fit residual and how close the fitted curvature is to the geometry's
  ``k·v²/(2D)``; the best is kept (``candidates=1`` is the paper's choice).
* **Fit window.** The quadratic is fitted over the stretch the reference's core (rise ≤
  ``fit_rise_rad`` above the bottom) maps to, then re-centred on the fitted minimum.
* **Hopping and the π ambiguity** (STPP reads one channel): channel offsets are removed
  first (:mod:`tagorder.localize.stpp.channels`), and ``2θ`` is used when the reader flips
  θ by π at random.

Sparse profiles (issue 9: STPP's home ground, 8–12 cm apart at 1 m, two antennas, 16
hopping channels, 0.37 exact at STPP's cart speed 0.3 m/s with a third of the simulator's
read rate, where every hologram method is exact). There a tag is read ~25 times per antenna
over 1.5 m of path: one read per channel dwell, and phase steps of 1–3 rad between reads on
the sides of the V-zone, so the profile no longer shows its V shape. Measured with the true
channel offsets given, DTW's matches missed the V-zone on a quarter of the profiles, while
the reference laid along the path fitted the reads at the true nadir with a resultant of
0.98–1.00. Three steps use that reference (§2.2) with the poses as the time warping
(:mod:`tagorder.localize.stpp.refine`); ``scan=False, verify=0, refine_channels=0`` turns
them off:

* **verify**: each DTW candidate's score is multiplied by the reference coherence at its
  fitted nadir (``|mean e^{j(θ − k·sqrt(D² + (s − x)²))}|``) to the power ``verify``;
* **scan**: two more candidates: the nadir where that coherence peaks along the path,
  fitted with the same quadratic (§3.1.2), and that peak itself (its residual the reads'
  circular spread about the reference), for profiles too sparse to unwrap (2θ at a fast
  cart); they compete with DTW's on sparse profiles (:meth:`STPP._sparse`) and on dense
  ones only when the reads refute DTW's choice (:meth:`STPP._refuted`: the reference fits
  the reads well at the scan's nadir and at under half that coherence at DTW's), since on
  dense profiles in strong multipath the scan's nadir is biased (``scan_compete``);
* **refine_channels**: the channel offsets are re-estimated on the first pass's V-zones
  (an angular synchronisation of tags and channels against the reference) and STPP runs
  again on the re-stitched profiles;
* antennas that disagree about a tag are settled by the coherence of each antenna's
  estimate with every antenna's reads (:meth:`STPP._agree`).

Where a fit wins, the nadir is the minimum of STPP's quadratic, and X order is by it.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any, ClassVar

import numpy as np

from tagorder import C_M_S
from tagorder.localize.base import Context, Localizer
from tagorder.localize.stpp.channels import channel_offsets, pi_flip_fraction
from tagorder.localize.stpp.profile import Fit, Profile, fit_many, phase_profiles
from tagorder.localize.stpp.refine import (
    core_windows,
    path_coherence,
    reference_coherence,
    reference_scan,
    refine_offsets,
)
from tagorder.localize.stpp.vzone import (
    MAX_CELLS,
    MAX_REF_HALF,
    Reference,
    VZone,
    build_reference,
    detect_vzone,
    vzone_candidates,
)
from tagorder.localize.stpp.yorder import y_order
from tagorder.model import TagEstimate, TagReads

TWO_PI = 2.0 * np.pi
SPARSE_READS = 12
"""Fewer reads than this in the scan's core make a profile sparse (:meth:`STPP._sparse`):
four per parameter of the quadratic. Measured: ~6 reads at STPP's cart speed with a third
of the read rate (home ground), ~24 on the library shelf."""
GOOD_FIT_RAD = 0.6
"""A fit whose residual (rad, times the phase scale) is under this explains the reads: a
nadir fitted worse gets half the confidence (:meth:`STPP._finish`), and a reference-scan
peak fitted worse is no evidence against DTW's choice (:meth:`STPP._refuted`)."""
SCAN_COMPETE = ("sparse-or-refuted", "sparse", "always")
"""When the reference scan's candidates compete with DTW's (``STPP(scan_compete=...)``)."""
__all__ = ["MAX_CELLS", "MAX_REF_HALF", "STPP", "Reference", "VZone", "build_reference",
           "detect_vzone", "vzone_candidates"]


class STPP(Localizer):
    """Spatial-Temporal Phase Profiling (Shangguan et al., NSDI 2015).

    Parameters
    ----------
    window : int or None
        Segment width ``w`` of segmented DTW (§3.1.2, default 5 as in §4.3). ``None``
        runs plain DTW on the samples (§3.1.1). In half-wave mode ``2θ`` moves twice as
        fast as θ, so segments hold ``ceil(w / 2)`` samples to span the same phase.
    periods : float
        Total phase travel of the reference profile in turns (§4.2 default 4).
    n_offsets : int
        Trial values of the unknown phase offset μ (eq. 1) for the reference.
    fit_rise_rad : float
        The quadratic is fitted where the reference has risen at most this much above its
        bottom, mapped onto the measured profile by the DTW path (the core of the V-zone).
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
        than π/2 (:func:`~tagorder.localize.stpp.channels.pi_flip_fraction`).
    seg_weight : {'reference', 'min'}
        Weight of a segment pair's distance: the reference segment's interval, or the
        paper's ``min(T_P, T_Q)`` (see the module docstring).
    seg_distance : {'bounds', 'gap'}
        ``|L_P − L_Q| + |U_P − U_Q|``, or the paper's gap between the two ranges.
    fit_degree : {2, 3}
        2: the paper's quadratic. 3 adds a cubic term that absorbs a speed change across
        the fit window (the profile in time is then skewed, not symmetric).
    circular : bool
        Circular phase distance in DTW (see the module docstring).
    candidates : int
        How many of the cheapest DTW matches (one per trial offset) are fitted and scored;
        1 keeps the cheapest, as the paper does.
    curvature_weight : float
        Exponent of the curvature plausibility ``(a / a_geom)^±w`` in a candidate's score.
    refine_below : float
        Segmented matches scoring below this fraction of their antenna's median score are
        matched again with plain DTW (coarse to fine); 0 turns it off.
    refine_channels : int
        Hopping readers: rounds of channel-offset refinement on the first pass's V-zones
        (:mod:`tagorder.localize.stpp.refine`), each followed by a new pass; 0 keeps the
        offsets from the channel changes alone.
    verify : float
        Exponent of the reference coherence in a candidate's score (0: off).
    scan : bool
        The reference scan's two candidates (module docstring); False: DTW's alone.
    scan_compete : {'sparse-or-refuted', 'sparse', 'always'}
        When the scan's candidates compete with DTW's: on sparse profiles
        (:meth:`_sparse`) and on dense ones whose reads refute DTW's choice
        (:meth:`_refuted`); on sparse profiles only; or always.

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
        refine_below: float = 0.5,
        refine_channels: int = 1,
        verify: float = 2.0,
        scan: bool = True,
        scan_compete: str = "sparse-or-refuted",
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
        if fit_degree not in (2, 3):
            raise ValueError(f"fit_degree must be 2 or 3, got {fit_degree}")
        self.fit_degree = int(fit_degree)
        self.circular = bool(circular)
        if candidates < 1:
            raise ValueError(f"candidates must be >= 1, got {candidates}")
        self.candidates = int(candidates)
        self.curvature_weight = float(curvature_weight)
        self.refine_below = float(refine_below)
        if seg_weight not in ("reference", "min"):
            raise ValueError(f"seg_weight must be 'reference' or 'min', got {seg_weight!r}")
        if seg_distance not in ("bounds", "gap"):
            raise ValueError(f"seg_distance must be 'bounds' or 'gap', got {seg_distance!r}")
        if curvature_weight < 0:
            raise ValueError(f"curvature_weight must be >= 0, got {curvature_weight}")
        self.seg_weight = seg_weight
        self.seg_distance = seg_distance
        if refine_channels < 0:
            raise ValueError(f"refine_channels must be >= 0, got {refine_channels}")
        self.refine_channels = int(refine_channels)
        if verify < 0:
            raise ValueError(f"verify must be >= 0, got {verify}")
        self.verify = float(verify)
        self.scan = bool(scan)
        if scan_compete not in SCAN_COMPETE:
            raise ValueError(f"scan_compete must be one of {SCAN_COMPETE}, got {scan_compete!r}")
        self.scan_compete = scan_compete
        self._scans = {}
        self._moving = True

    # ------------------------------------------------------------------ geometry
    def _references(self, profiles: dict[str, list[Profile]], ctx: Context, *,
                    window: int | None | str = "default") -> dict[int, Reference]:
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
            refs[ant] = self._reference_for(plist, dist, freq, dt, ctx, window)
        return refs

    def _window(self) -> int | None:
        if self.window is None:
            return None
        return -(-self.window // 2) if self._half else self.window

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
                       ctx: Context, window: int | None | str = "default") -> Reference:
        return build_reference(
            distance_m=dist, speed_m_s=self._speed(plist, ctx), wavelength_m=C_M_S / freq,
            dt_s=dt, periods=self.periods, n_offsets=self.n_offsets,
            window=self._window() if window == "default" else window,
            fit_rise_rad=self.fit_rise_rad, phase_scale=2.0 if self._half else 1.0,
        )

    # ------------------------------------------------------------------ per profile
    def _candidates(self, profile: Profile, ref: Reference
                    ) -> tuple[float, VZone, Fit, int] | None:
        """DTW proposes V-zones (one per trial offset, cheapest first); the fit checks the
        ``candidates`` cheapest. Each is scored by its DTW cost, its fit residual and how
        near its fitted curvature is to the geometry's ``k·v²/(2D)`` (k = 4π/λ); the
        best-scoring one is returned as (score, vzone, fit, rank by cost)."""
        cands = vzone_candidates(profile, ref, weight=self.seg_weight,
                                 distance=self.seg_distance, circular=self.circular)
        cands = cands[: self.candidates]
        scale = ref.phase_scale
        n_dtw = len(cands)
        scanned = gated = False
        if self.scan and len(profile) >= 4:
            sc = self._scan_candidate(profile, ref, cands)
            scanned = True
            # the scan's candidates compete on sparse profiles at once; on dense ones only
            # when the reads refute DTW's choice (:meth:`_refuted`, tested after scoring)
            gated = self.scan_compete != "always" and not self._sparse(profile, sc, scale)
            cands.append(sc)
        if not cands:
            return None
        fits = fit_many(profile, np.array([v.lo for v in cands]),
                        np.array([v.hi for v in cands]), np.array([v.bottom for v in cands]),
                        degree=self.fit_degree)
        cost = np.array([v.cost for v in cands])
        if scanned:
            # the scan's own nadir as one more candidate, for profiles too sparse for the
            # quadratic (unwrapping across steps near π): its residual is the circular
            # spread of the reads about the reference, its curvature the reference's
            t_n, r_n, n_core = self._scan_last
            fits = np.vstack([fits, [t_n, np.sqrt(-2.0 * np.log(max(r_n, 1e-6))),
                                     n_core if n_core >= 5 else -1.0, 1.0, ref.curvature]])
            cost = np.append(cost, cost[-1])
            cands.append(cands[-1])
        t_min, rms, n_fit, ok, curv = fits.T
        ratio = np.where(curv > 0, curv / ref.curvature, 0.0)
        with np.errstate(divide="ignore"):
            plaus = np.where(ratio > 0, np.exp(-self.curvature_weight
                                               * np.abs(np.log(np.where(ratio > 0, ratio,
                                                                        1.0)))), 0.0)
        score = np.where(ok > 0, 1.0, 0.2) * np.exp(-rms / (0.5 * scale)) * plaus
        score *= np.exp(-cost / (0.5 * scale))
        if self.verify > 0 or gated:
            half = float(ref.time_s[-1]) * ref.speed_m_s
            coh = reference_coherence(profile, t_min, distance_m=ref.distance_m,
                                      speed_m_s=ref.speed_m_s,
                                      wavelength_m=ref.wavelength_m, phase_scale=scale,
                                      half_m=half, moving=self._moving)
            if self.verify > 0:
                score *= coh ** self.verify
        if gated:
            dtw = np.where(n_fit[:n_dtw] > 0, score[:n_dtw], -1.0)
            if (self.scan_compete == "sparse" or not self._refuted(dtw, coh[:n_dtw], r_n)):
                score[n_dtw:] = -1.0
        score = np.where(n_fit > 0, score, -1.0)
        i = int(np.argmax(score))
        if score[i] < 0:
            return None
        fit = Fit(time_s=float(t_min[i]), rms_rad=float(rms[i]), n=int(n_fit[i]),
                  ok=bool(ok[i] > 0), t_ref=float(t_min[i]), curvature=float(curv[i]))
        return float(score[i]), cands[i], fit, i

    @staticmethod
    def _refuted(score: np.ndarray, coh: np.ndarray, peak: float) -> bool:
        """Whether the reads refute DTW's choice on a dense profile, so that the reference
        scan's candidates compete after all. Both must hold:

        - the reference explains the reads at the scan's nadir: their circular spread
          about it, ``sqrt(−2 ln peak)``, is under ``GOOD_FIT_RAD`` (a good fit; ``peak``
          is the scan's coherence there);
        - DTW's choice, the best-scoring DTW candidate (``score``, negative where its fit
          failed), lies outside the main lobe of that coherence: its own coherence ``coh``
          is under half the peak (full width at half maximum). True also when DTW has no
          candidate at all.

        Inside the main lobe the scan's nadir is no better evidence than DTW's (the peak of
        an ideal path at the assumed distance, which multipath biases by a few cm); where
        the reference fits nowhere well (strong multipath) its peak is no evidence at all
        (library shelf in the prevalent room: peaks of 0.55–0.75, and the scan's nadir up
        to 65 cm off where it won). Measured on the real D1 recordings (stop-and-go, three
        tags 20 cm apart at 0.9 m, ~30 000 reads per profile): where DTW's nadir was
        14–56 cm off, its coherence was 0.02–0.32 of the scan's peak and the peak 0.82–0.99;
        where it was under 6 cm off, 0.76–1.00 of the peak."""
        if peak < np.exp(-0.5 * GOOD_FIT_RAD ** 2):
            return False
        ok = score >= 0
        if not ok.any():
            return True
        return bool(coh[int(np.argmax(np.where(ok, score, -np.inf)))] < 0.5 * peak)

    @staticmethod
    def _sparse(profile: Profile, vz: VZone, scale: float) -> bool:
        """Whether the reference scan's candidates should compete for this profile (the
        profile is too sparse to trust DTW and the quadratic alone around the scan's
        nadir ``vz``):

        - always under the π ambiguity (``scale`` 2: 2θ, its noise doubled): there they
          help dense profiles too (library shelf with π flips: 0.997 exact with them,
          0.957 when only sparse profiles get them);
        - fewer than ``SPARSE_READS`` reads in the core;
        - a quarter of the steps between consecutive reads there above π/2, where
          unwrapping may already be a cycle off (a dense profile in strong multipath has
          one to three such steps at fades: not sparse).

        Otherwise they do not: on dense profiles in strong multipath the reference (an
        ideal path at the assumed distance) is biased and its nadir won wrongly (library
        shelf, prevalent room: 0.78 exact with the scan's candidates, 0.94 without)."""
        if scale > 1:
            return True
        th = profile.phase_rad[vz.lo: vz.hi + 1]
        if len(th) < SPARSE_READS:
            return True
        return bool(np.mean(np.abs(np.angle(np.exp(1j * np.diff(th)))) > np.pi / 2) >= 0.25)

    def _scan_candidate(self, profile: Profile, ref: Reference, cands: list[VZone]) -> VZone:
        """The V-zone where the reference laid along the path fits best
        (:func:`~tagorder.localize.stpp.refine.reference_scan`), as a candidate: its core
        is the reads within the reference core's half-width of that nadir; its cost is the
        cheapest DTW match's (it has none of its own), so the fit and the coherence decide.
        """
        key = (id(profile), ref.distance_m, ref.speed_m_s, ref.phase_scale)
        hit = self._scans.get(key)
        if hit is None or hit[0] is not profile:
            t_n, r_n = reference_scan(profile, distance_m=ref.distance_m,
                                      speed_m_s=ref.speed_m_s,
                                      wavelength_m=ref.wavelength_m,
                                      phase_scale=ref.phase_scale,
                                      half_m=float(ref.time_s[-1]) * ref.speed_m_s,
                                      moving=self._moving)
            self._scans[key] = (profile, t_n, r_n)
        else:
            t_n, r_n = hit[1], hit[2]
        t = profile.time_s
        s = profile.path_m if self._moving else t * ref.speed_m_s
        x = float(np.interp(t_n, t, s)) if self._moving else t_n * ref.speed_m_s
        core = np.flatnonzero(np.abs(s - x) <= ref.half_path_m)
        bottom = int(np.argmin(np.abs(t - t_n)))
        lo, hi = (int(core[0]), int(core[-1])) if len(core) else (bottom, bottom)
        cost = min((v.cost for v in cands), default=0.0)
        self._scan_last = (t_n, r_n, float(len(core)))
        return VZone(lo=lo, hi=hi, bottom=bottom, cost=cost, offset_index=-1)

    def _agree(self, per_ant: list[tuple[Profile, dict[str, Any]]],
               refs: dict[int, Reference], moving: bool
               ) -> list[tuple[Profile, dict[str, Any]]]:
        """Antennas that disagree about a tag's nadir: each antenna's estimate is checked
        against every antenna's reads (:func:`~tagorder.localize.stpp.refine.
        path_coherence`, weighted by reads) and its confidence scaled by its share of the
        best such coherence, to the power ``verify``, so that :func:`_combine` keeps the
        estimate all the reads agree with, not the one antenna's most confident."""
        key = "path_m" if moving else "time_s"
        xs = np.array([r[key] * (1.0 if moving else refs[p.antenna].speed_m_s)
                       for p, r in per_ant])
        if np.ptp(xs) <= 0.02:
            return per_ant
        joint = np.zeros(len(xs))
        total = 0.0
        for p, _ in per_ant:
            ref = refs[p.antenna]
            joint += len(p) * path_coherence(
                p, xs, distance_m=ref.distance_m, speed_m_s=ref.speed_m_s,
                wavelength_m=ref.wavelength_m, phase_scale=ref.phase_scale,
                half_m=float(ref.time_s[-1]) * ref.speed_m_s, moving=moving)
            total += len(p)
        joint /= max(total, 1.0)
        share = joint / max(float(joint.max()), 1e-12)
        out = []
        for (p, r), sh in zip(per_ant, share, strict=True):
            r = dict(r)
            r["conf"] = float(r["conf"] * sh ** self.verify)
            r["joint_coherence"] = float(joint[len(out)])
            out.append((p, r))
        return out

    def _finish(self, profile: Profile, ref: Reference,
                best: tuple[float, VZone, Fit, int], used: str,
                typical: float) -> dict[str, Any]:
        """The estimate of one profile. Confidence: the match's score against the typical
        (median) score of the antenna's profiles, ``s / (s + typical / 2)`` (2/3 for a
        typical tag, → 0 for a doubtful match), less with few reads or a failed fit."""
        score, vz, fit, rank = best
        scale = ref.phase_scale
        good = fit.ok and fit.rms_rad < GOOD_FIT_RAD * scale
        path = float(np.interp(fit.time_s, profile.time_s, profile.path_m))
        conf = score / (score + 0.5 * typical) if score + typical > 0 else 0.0
        conf *= min(1.0, fit.n / 12.0)
        if not good:
            conf *= 0.5
        return {"time_s": fit.time_s, "path_m": path, "conf": float(np.clip(conf, 0, 1)),
                "cost": vz.cost, "n": float(fit.n), "rms": fit.rms_rad,
                "candidate": float(rank), "dtw": used, "score": score}

    def _nadirs(self, profiles: dict[str, list[Profile]], refs: dict[int, Reference],
                ctx: Context) -> dict[str, list[tuple[Profile, dict[str, Any]]]]:
        """The perpendicular point of every profile (see :meth:`_candidates`).

        Coarse to fine: with ``refine_below`` > 0, a profile whose best segmented match
        scores below ``refine_below`` times the median score of its antenna's profiles is
        matched again with plain DTW (``fine``) and the better-scoring match is kept. The
        segments are a speed-up of DTW (§3.1.2); they cost accuracy where reads are sparse
        or multipath strong, which is where the score drops.
        """
        first: dict[str, list[tuple[Profile, Any]]] = {}
        scores: dict[int, list[float]] = {}
        for epc, plist in profiles.items():
            for p in plist:
                best = self._candidates(p, refs[p.antenna])
                first.setdefault(epc, []).append((p, best))
                if best is not None:
                    scores.setdefault(p.antenna, []).append(best[0])
        median = {a: float(np.median(v)) for a, v in scores.items()}
        out: dict[str, list[tuple[Profile, dict[str, Any]]]] = {}
        fine: dict[int, Reference] | None = None
        refine = self.window is not None and self.refine_below > 0
        for epc, pairs in first.items():
            for p, best in pairs:
                ref = refs[p.antenna]
                used = "segmented" if ref.packed is not None else "plain"
                if refine and (best is None or best[0] < self.refine_below
                               * median.get(p.antenna, 0.0)):
                    if fine is None:  # built on first need
                        fine = self._references(profiles, ctx, window=None)
                    alt = self._candidates(p, fine[p.antenna])
                    if alt is not None and (best is None or alt[0] > best[0]):
                        best, used = alt, "plain"
                if best is not None:
                    out.setdefault(epc, []).append(
                        (p, self._finish(p, ref, best, used, median.get(p.antenna, 0.0))))
        return out

    # ------------------------------------------------------------------ all tags
    def _profiles(self, tags: list[TagReads], offsets: dict[int, dict[float, float]] | None
                  ) -> tuple[dict[str, list[Profile]], dict[str, str]]:
        """Each tag's phase profiles (channels stitched with ``offsets``), and why the
        tags without one are unplaced."""
        unplaced: dict[str, str] = {}
        profiles: dict[str, list[Profile]] = {}
        for t in tags:
            if len(t) < self.min_reads:
                unplaced[t.epc] = f"only {len(t)} reads (need {self.min_reads})"
                continue
            plist = [p for p in phase_profiles(t, half_wave=self._half, offsets=offsets)
                     if len(p) >= self.min_reads]
            if not plist:
                unplaced[t.epc] = (f"no antenna saw it {self.min_reads} times on a stitched "
                                   "channel")
                continue
            profiles[t.epc] = plist
        return profiles, unplaced

    def _locate_all(
        self,
        tags: list[TagReads],
        ctx: Context,
        progress: Callable[[int], None] | None,
    ) -> tuple[list[TagEstimate], dict[str, str]]:
        half = self.half_wave
        if half == "auto":
            half = pi_flip_fraction(tags) > 0.25
        self._half = bool(half)
        hopping = any(len(t) > 1 and t.reads.frequency_hz.min() != t.reads.frequency_hz.max()
                      for t in tags)
        offsets = channel_offsets(tags, half_wave=self._half) if hopping else None
        profiles, unplaced = self._profiles(tags, offsets)
        moving = _poses_move(profiles)
        self._moving = moving
        self._scans: dict[tuple, tuple[Profile, float, float]] = {}
        if profiles and not moving and _nothing_moves(ctx) and self.speed_m_s is None:
            why = "nothing moved (survey.json motion: still): STPP orders by relative motion"
            for epc in profiles:
                unplaced[epc] = why
            if progress is not None:
                progress(len(tags))
            return [], unplaced
        refs = self._references(profiles, ctx) if profiles else {}
        nadirs = self._nadirs(profiles, refs, ctx)
        for _ in range(self.refine_channels if offsets else 0):
            wins = core_windows(tags, nadirs, {a: r.half_path_m for a, r in refs.items()},
                                {a: r.speed_m_s for a, r in refs.items()},
                                half_wave=self._half, moving=moving)
            offsets = {a: refine_offsets(wins[a], o, distance_m=refs[a].distance_m,
                                         phase_scale=refs[a].phase_scale)[0]
                       if a in wins and a in refs else o for a, o in offsets.items()}
            profiles, unplaced = self._profiles(tags, offsets)
            refs = self._references(profiles, ctx) if profiles else {}
            nadirs = self._nadirs(profiles, refs, ctx)
        raw: dict[str, dict[str, Any]] = {}
        need = max(5, self.fit_degree + 3)
        for t in tags:
            plist = profiles.get(t.epc)
            if plist is None:
                if progress is not None:
                    progress(1)
                continue
            per_ant = nadirs.get(t.epc, [])
            if self.verify > 0 and len(per_ant) > 1:
                per_ant = self._agree(per_ant, refs, moving)
            if not per_ant:
                unplaced[t.epc] = f"no V-zone found (no DTW match holds {need} reads)"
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


def _nothing_moves(ctx: Context) -> bool:
    """survey.json says the antenna stood still and the tags did not move."""
    motion = ctx.survey.extra.get("motion") if ctx.survey.extra else None
    return isinstance(motion, dict) and (motion.get("profile") == "still"
                                         or motion.get("kind") == "still")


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
