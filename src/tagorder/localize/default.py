"""tagorder's own default method: a weighted differential hologram with calibrated errors.

Designed from what the real recordings show (issue 9; ``bench/results/real.md``): in a real
room a tag's phase carries, besides one offset per (antenna, channel) row, an error of
0.7–0.9 rad rms that is a *smooth, tag-specific function of the reader position* (it changes
~0.13 rad between locations 2 cm apart). A model with one offset per row over the whole
aperture (DAH, MobiTagbot, ``tagorder-grouped``) fits that error's low-frequency part as a
position shift; a model of phase *differences between nearby locations* cancels it to first
order. So:

1. **Differential likelihood** (:mod:`.hologram.pairs`): per row, each virtual antenna is
   paired with the ones ``gaps_m`` further along the path; the image is the von Mises
   log-likelihood Σ w cos(Δθ_meas − k·Δd) (AdaRF's L1 is the unweighted one-gap case).
   Two gaps, 2 and 4 cm: on the real development sets the pair of gaps ordered as well as
   or better than either alone (``bench/results/real.md``).
2. **Weights from the signal**: a pair's weight is the product of its two virtual
   antennas' weights, by default the bin's resultant length (repeated reads that disagree
   mark a location where the phase wandered). ``weighting='rssi'`` also multiplies by the
   received amplitude 10^(RSSI/20); it was measured *worse* on the real recordings
   (D2 test 0.69 vs 0.93 exact on 12 runs), so it is an option, not the default.
3. **π ambiguity** detected per tag and handled with doubled phases (shared preprocessing).
4. **Along-shelf σ from the data.** At the peak, σ_x² = τ · σ_r² / Σ w g²: σ_r² is the
   weighted variance of the pair residuals, g = ∂(k·Δd)/∂x, and τ = 1 + 2 Σ_ℓ ρ_ℓ is the
   residuals' integrated autocorrelation along the path (:func:`correlation_factor`,
   Geyer's initial positive sequence, per gap set); ``sigma_scale`` multiplies the result
   (1 by default: no constant fitted to data). The 2 and 4 cm sets share antennas and
   their overlap is not discounted, so σ may be small by up to √2; on the real recordings
   the confidence it gives is calibrated to within 0.15 (``bench/results/real.md``).
5. **Peak search**: the shared coarse-to-fine search compiled whole, on a coarser grid
   and with local-maximum lobes and compass refinement, since pair images are smooth
   (:mod:`.hologram.pairsearch`; 1/8 of the evaluations of the shared schedule; on the
   development sets positions within 3.4 mm of it, every real set's orders unchanged, 2 of
   300 aisle tags swapped), its height sweep every 10 cm and its coarse stages in float32
   (:attr:`DefaultLocalizer.lean_options`).
6. **Confidence** = the probability that the tag is on the right side of both its measured
   neighbours under those σ's, and the catalogue diff calls an item misplaced only when the
   probability that it is out of its slot is ≥ 0.99 (:mod:`tagorder.order.misplaced`).

Dropped from ``tagorder-grouped`` because the real recordings showed no gain: the
per-row coherent model, IRLS, and the joint refinement of neighbours (their residual
curves correlate only 0.15–0.4).
"""

from __future__ import annotations

import math
from dataclasses import replace
from typing import Any, ClassVar, Literal

import numba as nb
import numpy as np

from tagorder.localize.base import Context, NotLocatable
from tagorder.localize.grouped import order_confidence
from tagorder.localize.holobase import HologramLocalizer
from tagorder.localize.hologram import Combine, Problem
from tagorder.localize.hologram.pairs import make_pairs
from tagorder.localize.preprocess import VirtualArray
from tagorder.model import TagEstimate, TagReads

__all__ = ["DefaultLocalizer", "order_confidence", "pair_residuals", "pair_sigma_x"]

COARSE_STEP_M = (0.09, 0.18, 0.0)
"""The default method's coarse grid (x, y, z), metres: 4.5 and 6 times the shared search's.
Its pair images are smooth (no fringes at the wavelength): the lean schedule from (6, 9) cm
moved positions by at most 3.4 mm on the development sets, left every real set's orders
unchanged and swapped 2 of 300 aisle tags (``bench/results/README.md``, "The compiled
search"); (9, 18) cm then moved them by at most 0.9 mm more, with every real set's orders
unchanged ("The compiled preparation (session 6)")."""


def pair_residuals(prob: Problem, xyz_m: np.ndarray) -> np.ndarray:
    """wrap(Δθ_meas − k·(d_b − d_a)) of every pair at ``xyz_m``, shape (P,) (the same
    values as ``np.angle(np.exp(1j·r))`` of numpy's norms: a compiled pass, then numpy's
    arctan2 of the cosines and sines)."""
    ps = prob.pairs
    assert ps is not None
    c, s = _residual_cos_sin(prob.ant_xyz_m, prob.k_rad_m, ps.a, ps.b, ps.dtheta_rad,
                             np.ascontiguousarray(xyz_m, dtype=np.float64))
    return np.arctan2(s, c)


@nb.njit(cache=True, nogil=True)
def _residual_cos_sin(ant, k, a, b, dtheta, xyz):  # pragma: no cover - compiled
    """cos and sin of r = Δθ − (k_b d_b − k_a d_a), d as numpy's norm sums (x² + y²) + z²."""
    n_ant = ant.shape[0]
    ph = np.empty(n_ant)
    for i in range(n_ant):
        dx = ant[i, 0] - xyz[0]
        dy = ant[i, 1] - xyz[1]
        dz = ant[i, 2] - xyz[2]
        ph[i] = k[i] * math.sqrt(dx * dx + dy * dy + dz * dz)
    n = len(a)
    c = np.empty(n)
    s = np.empty(n)
    for p in range(n):
        r = dtheta[p] - (ph[b[p]] - ph[a[p]])
        c[p] = math.cos(r)
        s[p] = math.sin(r)
    return c, s


def correlation_factor(residual_rad: np.ndarray, seq: np.ndarray, *,
                       max_lag: int = 60) -> float:
    """Variance inflation τ = 1 + 2 Σ_ℓ ρ_ℓ of residuals correlated along the path.

    ρ_ℓ is the autocorrelation at lag ℓ of the residuals within each sequence (``seq``
    labels rows of consecutive virtual antennas or pairs, in path order), pooled over
    sequences; the sum runs over the initial positive run of lags (ρ_ℓ > 0.05), as in
    Geyer's initial-sequence estimator of an integrated autocorrelation time. White
    residuals give τ ≈ 1; a smooth error spanning the aperture gives τ of the order of
    the samples per row, so the σ it implies counts one look, not hundreds.
    """
    r = np.ascontiguousarray(residual_rad, dtype=np.float64)
    return float(_correlation_factor(r, np.ascontiguousarray(seq, dtype=np.int64),
                                     int(max_lag)))


@nb.njit(cache=True, nogil=True)
def _correlation_factor(r, seq, max_lag):  # pragma: no cover - compiled
    """:func:`correlation_factor`'s loop over lags, compiled (sums in sequence order: the
    last bits of τ may differ from numpy's pairwise means)."""
    n = len(r)
    if n < 4:
        return 1.0
    var = 0.0
    for i in range(n):
        var += r[i] * r[i]
    var /= n
    if var <= 0:
        return 1.0
    tau = 1.0
    for lag in range(1, min(max_lag, n - 1) + 1):
        total = 0.0
        cnt = 0
        for i in range(n - lag):
            if seq[i + lag] == seq[i]:
                total += r[i + lag] * r[i]
                cnt += 1
        if cnt < 3:
            break
        rho = total / cnt / var
        if rho <= 0.05:
            break
        tau += 2.0 * rho
    return tau


def grouped_sigma_x(prob: Problem, xyz_m: np.ndarray, residual_rad: np.ndarray) -> float:
    """Standard deviation of x of the absolute (one offset per row) model at ``xyz_m``,
    metres: σ_r² / Σ w (g − ḡ_row)², g = k·∂d/∂x (each row's offset absorbs its mean
    slope), times the residuals' correlation factor along each row (:func:`correlation_factor`)."""
    v = np.asarray(xyz_m)[None, :] - prob.ant_xyz_m
    d = np.maximum(np.linalg.norm(v, axis=1), 1e-6)
    g = prob.k_rad_m * v[:, 0] / d
    w = prob.weight
    rows = np.repeat(np.arange(prob.n_rows), np.diff(prob.row_start))
    wsum_row = np.bincount(rows, w, prob.n_rows)
    gbar = np.bincount(rows, w * g, prob.n_rows) / np.maximum(wsum_row, 1e-300)
    gc = g - gbar[rows]
    wsum = float(w.sum())
    if wsum <= 0:
        return float("inf")
    var = max(float((w * residual_rad ** 2).sum() / wsum), 1e-8)
    info = float((w * gc ** 2).sum()) / var
    if not info > 0:
        return float("inf")
    return float(np.sqrt(correlation_factor(residual_rad, rows) / info))


def pair_sigma_x(prob: Problem, xyz_m: np.ndarray, residual_rad: np.ndarray) -> float:
    """Standard deviation of x at the peak, metres (module docstring, item 4).

    Returns inf when the pairs carry no information on x.
    """
    ps = prob.pairs
    assert ps is not None
    return float(_pair_sigma(prob.ant_xyz_m, prob.k_rad_m, ps.a, ps.b, ps.weight,
                             np.ascontiguousarray(xyz_m, dtype=np.float64),
                             np.ascontiguousarray(residual_rad, dtype=np.float64), 60))


@nb.njit(cache=True, nogil=True)
def _pair_sigma(ant, k, a, b, w, xyz, r, max_lag):  # pragma: no cover - compiled
    """:func:`pair_sigma_x` compiled: g = k_b ∂d_b/∂x − k_a ∂d_a/∂x, σ_r² and Σ w g² summed
    in pair order (the last bits differ from numpy's pairwise sums), the pairs' sequences
    (a new one wherever ``a`` does not step by one: pairs run in (gap, row, path) order)
    for :func:`correlation_factor`."""
    n_ant = ant.shape[0]
    ux = np.empty(n_ant)
    for i in range(n_ant):
        vx = xyz[0] - ant[i, 0]
        vy = xyz[1] - ant[i, 1]
        vz = xyz[2] - ant[i, 2]
        ux[i] = vx / max(math.sqrt(vx * vx + vy * vy + vz * vz), 1e-6)
    n = len(a)
    wsum = 0.0
    wr2 = 0.0
    wg2 = 0.0
    seq = np.empty(n, dtype=np.int64)
    for p in range(n):
        g = k[b[p]] * ux[b[p]] - k[a[p]] * ux[a[p]]
        wsum += w[p]
        wr2 += w[p] * r[p] * r[p]
        wg2 += w[p] * g * g
        seq[p] = 0 if p == 0 else seq[p - 1] + (a[p] != a[p - 1] + 1)
    if not wsum > 0:
        return np.inf
    var = max(wr2 / wsum, 1e-8)
    info = wg2 / var
    if not info > 0:
        return np.inf
    return math.sqrt(_correlation_factor(r, seq, max_lag) / info)


class DefaultLocalizer(HologramLocalizer):
    """``default``: tagorder's method (module docstring).

    Parameters
    ----------
    gaps_m : sequence of float
        Path distances of the pairs, metres.
    weighting : {'rssi', 'resultant', 'none'}
        Virtual-antenna weights (a pair's is the product of its two).
    sigma_scale : float
        Factor on the computed along-shelf σ.
    search : {'lean', 'grid'}
        The peak search: ``'lean'`` (default) is :mod:`~.hologram.pairsearch`'s schedule for
        smooth pair images (lobes are local maxima, compass refinement) from a coarse grid
        of ``coarse_step_m`` = (9, 18, 0) cm; ``'grid'`` is the shared
        :func:`~.hologram.search` (pass ``coarse_step_m=(0.02, 0.03, 0.0)`` for its usual
        grid). Both compiled; ``bench/results/README.md`` compares them.
    max_gap_m : float
        Longest pair: a virtual antenna is paired with the next one of its row at least a
        gap ahead if that one is within 1.5 times the row's revisit distance (in continuous
        motion a hopping reader comes back to a channel only every several centimetres) or
        twice the gap, whichever is longer, and within ``max_gap_m``
        (:func:`~tagorder.localize.hologram.pairs.make_pairs`).
    """

    name = "default"
    lean_options: ClassVar[dict[str, Any]] = {"sweep_step_m": 0.1,
                                              "coarse_precision": "float32",
                                              "stencil": "cross", "cross_below_m": 1.0}
    """The lean schedule's height sweep every 10 cm (5 before), its coarse stages in
    float32, and compass steps on the 11-point cross (the axes and the height-depth
    diagonals) instead of the 27-point cube (``bench/results/README.md``, "The compiled
    preparation (session 6)": on every development set the same exact and ±1 orders)."""

    def __init__(self, *, gaps_m: tuple[float, ...] | list[float] = (0.02, 0.04),
                 weighting: Literal["rssi", "resultant", "none"] = "resultant",
                 sigma_scale: float = 1.0, max_gap_m: float = 0.25,
                 search: Literal["lean", "grid"] = "lean", **options: Any) -> None:
        options.setdefault("coarse_step_m", COARSE_STEP_M)
        super().__init__(**options)
        if search not in ("lean", "grid"):
            raise ValueError(f"search must be 'lean' or 'grid', got {search!r}")
        self.lean_search = search == "lean"
        gaps = tuple(float(g) for g in np.atleast_1d(gaps_m))
        if not gaps or min(gaps) <= 0:
            raise ValueError(f"gaps_m must be positive path distances, got {gaps_m!r}")
        if weighting not in ("rssi", "resultant", "none"):
            raise ValueError(f"weighting must be 'rssi', 'resultant' or 'none', "
                             f"got {weighting!r}")
        if not sigma_scale > 0:
            raise ValueError(f"sigma_scale must be positive, got {sigma_scale!r}")
        self.gaps_m = gaps
        self.weighting = weighting
        self.sigma_scale = float(sigma_scale)
        if not max_gap_m >= 2 * max(gaps):
            raise ValueError(f"max_gap_m must be at least twice the largest gap, "
                             f"got {max_gap_m!r}")
        self.max_gap_m = float(max_gap_m)

    def weights(self, va: VirtualArray) -> np.ndarray:
        """Per virtual antenna weight, shape (K,)."""
        w = np.abs(va.phasor)
        if self.weighting == "none":
            return np.ones(len(va))
        if self.weighting == "rssi" and va.rssi_dbm is not None:
            r = va.rssi_dbm
            fin = np.isfinite(r)
            if fin.any():
                r = np.where(fin, r, r[fin].min())
                w = w * 10.0 ** ((r - r[fin].max()) / 20.0)
        return w

    def problem(self, va: VirtualArray, tag: TagReads, ctx: Context) -> Problem:
        base = va.problem(Combine.GROUPED)
        ps = make_pairs(base.theta_rad, va.path_m, va.row_start, gap_m=self.gaps_m,
                        weight=self.weights(va), max_gap_m=self.max_gap_m)
        if len(ps) == 0 or not ps.weight.sum() > 0:
            raise NotLocatable("no two reads of one channel a pair's gap apart "
                               f"({', '.join(f'{g:g}' for g in self.gaps_m)} m)")
        return replace(base, combine=Combine.PAIRS, pairs=ps)

    def _locate_all(self, tags, ctx, progress):  # type: ignore[override]
        ests, unplaced = super()._locate_all(tags, ctx, progress)
        order_confidence(ests)
        return ests, unplaced

    def _locate_tag(self, tag: TagReads, ctx: Context) -> TagEstimate:
        va, prob, region = self._prepare(tag, ctx)
        pk = self._search(prob, region)
        xyz = pk.xyz_m
        r = pair_residuals(prob, xyz)
        sigma_x = self.sigma_scale * pair_sigma_x(prob, xyz, r)
        x, y, z = (float(v) for v in xyz)
        return TagEstimate(tag.epc, x, y, z, order_key=x, confidence=float(pk.value),
                           info={"peak": pk.value, "sharpness": pk.sharpness,
                                 "residual_rad": float(np.sqrt(np.mean(r ** 2))) / va.mult,
                                 "virtual_antennas": len(va), "pairs": len(prob.pairs),
                                 "phase_mult": va.mult, "sigma_x_m": sigma_x})
