"""``tagorder-grouped``: tagorder's first default method (until the real recordings showed
that any model with one offset per row over the whole aperture is biased by the smooth,
tag-specific phase error of real rooms; :mod:`tagorder.localize.default` replaced it). Kept
as an ablation in the benchmarks, and for its joint refinement of neighbours.

Built on the shared hologram engine:

1. **Offsets cancelled per row.** Each (antenna, channel) row has its own unknown offset
   (tag diversity, reader and tag frequency response); the image is the sum over rows of
   each row's coherent magnitude (the maximum-likelihood combination for unknown
   per-row offsets), so no single reference read is trusted (DAH's weakness).
2. **Noise model per virtual antenna.** Repeated reads in a bin give a resultant length R
   and a count n; the weight R·√n rewards consistent, well-read bins and discounts bins
   where the phase wandered (dynamic multipath, MobiTagbot §7's per-location variance).
3. **π ambiguity** detected per tag and handled with doubled phases.
4. **Robust reweighting (IRLS).** After a first estimate, each virtual antenna's residual
   from the fitted model (after its row's offset) is computed; bins and whole reader
   locations whose residuals are outliers (multipath-prevalent locations, as MobiTagbot's
   suppression intends, but judged against the fitted geometry instead of an entropy) are
   down-weighted with a Cauchy weight, and the peak is searched again.
5. **Continuous refinement** of the peak (Nelder–Mead on the same objective) below the grid
   step, in 2D or 3D as the search region allows.
6. **Joint refinement of neighbours** (:mod:`tagorder.localize.neighbours`): tags a few
   centimetres apart share multipath and geometry errors; their phase differences measure
   relative positions better than either tag's own phases measure its absolute one.
7. **Confidence as a probability of the right place.** Each tag's along-shelf standard
   deviation σ_x comes from the Fisher information of its phases (∂φ/∂x = k·(x − x_a)/d),
   with the noise variance taken from the fitted residuals and the number of independent
   looks counted as reader locations (multipath is correlated within one), and the
   confidence is the probability that the tag is on the right side of both its measured
   neighbours, Φ(gap / √(σ_i² + σ_j²)) for each.
"""

from __future__ import annotations

from collections.abc import Callable, Iterable
from typing import Any

import numpy as np

from tagorder.localize.base import Context
from tagorder.localize.holobase import HologramLocalizer
from tagorder.localize.hologram import Combine, Grid, Problem, find_peak
from tagorder.localize.hologram.point import grouped_value, refine_grouped
from tagorder.localize.neighbours import (
    JointTag,
    RelocateTask,
    joint_positions,
    joint_tag,
    relocate,
)
from tagorder.localize.preprocess import VirtualArray
from tagorder.model import TagEstimate, TagReads
from tagorder.order import confidence
from tagorder.order.slots import shelf_spacing


def row_residuals(prob: Problem, xyz_m: np.ndarray) -> np.ndarray:
    """Residual phase of every virtual antenna at ``xyz_m`` after its row's best offset,
    wrapped to (−π, π], shape (K,)."""
    d = np.linalg.norm(prob.ant_xyz_m - xyz_m[None, :], axis=1)
    z = np.exp(1j * (prob.theta_rad - prob.k_rad_m * d))
    sums = np.add.reduceat(prob.weight * z, prob.row_start[:-1])
    rows = np.repeat(np.arange(prob.n_rows), np.diff(prob.row_start))
    ref = sums[rows]
    return np.angle(z * np.conj(ref / np.maximum(np.abs(ref), 1e-300)))


def along_shelf_sigma(va: VirtualArray, prob: Problem, xyz_m: np.ndarray,
                      residual_rad: np.ndarray) -> float:
    """Standard deviation of x from the Fisher information of the phases, metres.

    I = Σ_i w_i (∂φ_i/∂x)² / σ²  with ∂φ_i/∂x = k_i (x − x_i)/d_i, σ² the weighted
    residual variance, and the weights normalised to the number of reader locations (the
    independent looks: multipath is correlated within a location)."""
    v = xyz_m[None, :] - prob.ant_xyz_m
    d = np.maximum(np.linalg.norm(v, axis=1), 1e-6)
    g = prob.k_rad_m * v[:, 0] / d
    w = prob.weight / max(prob.weight.sum(), 1e-300) * (int(va.location.max()) + 1)
    var = max(float(np.average(residual_rad ** 2, weights=prob.weight)), 1e-6)
    info = float((w * g ** 2).sum()) / var
    return float(1.0 / np.sqrt(info)) if info > 0 else float("inf")


def order_confidence(ests: list[TagEstimate], *, spacing_prior: bool = False,
                     error_dof: int | None = None,
                     judge_by: dict[str, TagEstimate] | None = None,
                     rho: float = 0.0) -> None:
    """Set each estimate's confidence to the probability that it lies on the right side of
    both its neighbours along x (errors of sd the tags' ``sigma_x_m``: Gaussian, or with
    ``error_dof`` = ν Student's t of ν degrees of freedom, :mod:`tagorder.order.confidence`,
    "Heavy tails").

    ``spacing_prior``: the true gaps' prior is the survey's own spacing
    (:mod:`tagorder.order.confidence`) instead of flat, Φ(gap/σ): its mean gap from
    :func:`~tagorder.order.confidence.spacing_prior`, its variance the maximum-likelihood
    one given the tags' σ's (:func:`~tagorder.order.slots.gap_variance`, shapes 1-100;
    a tag whose σ is not finite and positive is a position the walk does not observe),
    or the lag-variance slope where fewer than
    :data:`~tagorder.order.confidence.MIN_TAGS` tags have one.

    ``judge_by``: the same tags' estimates under a second model of the survey (by EPC;
    ``default``'s own-depth placements where it takes the shared depth, its item 12).
    The order is ``ests``', but each gap's probability is that model's: that the pair
    stands in that order given its positions and σ's (below 0.5 where they say the
    opposite order), under the prior above. Where it lacks a tag it is not used.

    ``rho``: the correlation, in [0, 1), of two neighbours' along-shelf errors (0: the
    errors are independent). A gap's sd is then √(σ₁² + σ₂² − 2ρσ₁σ₂): an error common to
    both moves them together and not past each other (``default``'s item 14)."""
    error_dof = confidence.check_dof(error_dof)
    if not 0.0 <= rho < 1.0:
        raise ValueError(f"rho must be in [0, 1), got {rho!r}")
    ranked = sorted(ests, key=lambda e: e.order_key)
    if not ranked:
        return
    x = np.array([e.order_key for e in ranked], dtype=np.float64)
    s = np.array([e.info.get("sigma_x_m", np.inf) for e in ranked], dtype=np.float64)
    if not spacing_prior:
        prior = None
    elif np.count_nonzero(known := np.isfinite(s) & (s > 0)) >= confidence.MIN_TAGS:
        # the gaps' variance given the tags' σ's (maximum likelihood of the shelf as a
        # random walk, session 18) rather than the lag-variance slope's; a tag whose σ
        # is unknown is a step of the walk that is not observed (session 19)
        prior = shelf_spacing(x, np.where(known, s, np.inf), min_shape=1.0)
    else:
        prior = confidence.spacing_prior(x)
    span = float(x[-1] - x[0])
    if judge_by is not None and all(e.epc in judge_by for e in ranked):
        x_j = np.array([judge_by[e.epc].order_key for e in ranked], dtype=np.float64)
        s_j = np.array([judge_by[e.epc].info.get("sigma_x_m", np.inf) for e in ranked],
                       dtype=np.float64)
    else:
        x_j, s_j = x, s
    # one factor per gap between ranked neighbours, shared by the two tags beside it
    p_gap = _order_under(x_j, s_j, prior, error_dof, span, rho)
    p = np.ones(len(ranked))
    p[1:] *= p_gap
    p[:-1] *= p_gap
    for e, v in zip(ranked, np.clip(p, 0.0, 1.0), strict=True):
        e.confidence = float(v)


def _order_under(x_m: np.ndarray, sigma_m: np.ndarray, prior: tuple[float, float] | None,
                 error_dof: int | None, span_m: float, rho: float = 0.0) -> np.ndarray:
    """P(each adjacent pair of a ranked survey stands in that order) given positions
    ``x_m`` and σ's ``sigma_m`` (m, shape (n,), in the ranked order; a pair the
    positions put the other way round gets below 0.5, one without a finite σ 0.5), the
    pair's errors correlated ``rho``, shape (n − 1,)."""
    gap = np.diff(x_m)
    a, b = sigma_m[:-1], sigma_m[1:]
    if rho > 0.0:
        with np.errstate(invalid="ignore"):  # an infinite σ stays infinite (0.5 below)
            sd = np.sqrt(np.maximum(a * a + b * b - 2.0 * rho * a * b, 0.0))
        sd = np.where(np.isinf(a) | np.isinf(b), np.inf, sd)
    else:
        sd = np.hypot(a, b)
    ok = np.isfinite(sd) & (sd > 0) & np.isfinite(gap)
    p = np.full(len(gap), 0.5)
    if ok.any():
        q = confidence.order_probability(np.abs(gap[ok]), sd[ok], prior, error_dof,
                                         span_m=span_m)
        p[ok] = np.where(gap[ok] >= 0, q, 1.0 - q)
    return p


def cauchy(r: np.ndarray, scale: float) -> np.ndarray:
    return 1.0 / (1.0 + (r / scale) ** 2)


def joint_refine(ests: list[TagEstimate], work: dict[str, JointTag], radius_m: float,
                 mapper: Callable[[Callable, list], Iterable] | None = None) -> None:
    """Neighbours (within ``radius_m`` along x, 0.1 m in depth and in height) relocate each other
    (:func:`~tagorder.localize.neighbours.relocate`, one task per tag, mapped by
    ``mapper``, the builtin ``map`` where None), and the relative positions are combined
    by least squares: each estimate's x (and order key) becomes the joint one, its own
    kept as ``info["x_independent_m"]``. ``work``: each tag's
    :class:`~tagorder.localize.neighbours.JointTag` by EPC. Fewer than two tags: nothing
    to do."""
    if len(ests) < 2:
        return
    xyz = np.array([[e.x_m, e.y_m, e.z_m] for e in ests])
    order = np.argsort(xyz[:, 0], kind="stable")
    xs = xyz[order, 0]
    tasks: list[RelocateTask] = []
    r = radius_m * (1 + 1e-9) + 1e-12  # a window, filtered exactly below
    for j, b in enumerate(ests):
        lo, hi = np.searchsorted(xs, [xyz[j, 0] - r, xyz[j, 0] + r])
        near = np.sort(order[lo:hi])
        near = near[(np.abs(xyz[near, 0] - xyz[j, 0]) < radius_m)
                    & (np.abs(xyz[near, 1] - xyz[j, 1]) < 0.1)
                    & (np.abs(xyz[near, 2] - xyz[j, 2]) < 0.1) & (near != j)]
        if len(near):
            tasks.append((j, work[b.epc], xyz[j],
                          [(int(i), work[ests[i].epc].table, float(xyz[i, 0]))
                           for i in near]))
    pairs = [p for out in (mapper or map)(relocate, tasks) for p in out]
    if not pairs:
        return
    x = joint_positions(xyz[:, 0], pairs)
    for e, xi in zip(ests, x, strict=True):
        e.info["x_independent_m"] = e.x_m
        e.x_m = float(xi)
        e.order_key = float(xi)


class GroupedLocalizer(HologramLocalizer):
    """``tagorder-grouped``: tagorder's first method (grouped multi-frequency hologram with a
    noise model, π handling, robust reweighting of bins and locations, and continuous refinement).

    Parameters
    ----------
    irls_iterations : int
        Robust reweighting rounds after the first estimate.
    robust_scale : float
        Cauchy scale in units of the residuals' robust standard deviation.
    refine : bool
        Continuous (Nelder–Mead) refinement below the grid step.
    joint : bool
        Refine neighbouring tags jointly from their phase differences
        (:mod:`tagorder.localize.neighbours`).
    joint_radius_m : float
        Tags closer than this along x (and within 0.1 m in y and z) are neighbours.
    cell_m : float
        Position cell for matching two tags' reads, metres.
    """

    name = "tagorder-grouped"

    def __init__(self, *, irls_iterations: int = 0, robust_scale: float = 2.0,
                 refine: bool = True, joint: bool = True, joint_radius_m: float = 0.08,
                 cell_m: float = 0.01, **options: Any) -> None:
        super().__init__(**options)
        self.irls_iterations = irls_iterations
        self.robust_scale = robust_scale
        self.refine = refine
        self.joint = joint
        self.joint_radius_m = joint_radius_m
        self.cell_m = cell_m

    joint_map: Callable[[Callable, list], Iterable] | None = None
    """How the joint refinement's relocations are mapped (None: the builtin ``map``, in
    this process); set on an instance (the streaming path sets its worker pool's ``map``,
    the Dask path a map over the cluster)."""

    def _locate_all(self, tags, ctx, progress):  # type: ignore[override]
        ests, unplaced = super()._locate_all(tags, ctx, progress)
        work = {e.epc: e.info.pop("_work") for e in ests}
        if self.joint and len(ests) > 1:
            self._joint(ests, work)
        order_confidence(ests)
        return ests, unplaced

    def _joint(self, ests: list[TagEstimate], work: dict[str, JointTag]) -> None:
        """:func:`joint_refine` within ``joint_radius_m``, mapped by ``joint_map``."""
        joint_refine(ests, work, self.joint_radius_m, self.joint_map)

    def base_weights(self, va: VirtualArray) -> np.ndarray:
        return np.abs(va.phasor) * np.sqrt(va.count)

    def problem(self, va: VirtualArray, tag: TagReads, ctx: Context) -> Problem:
        return va.problem(Combine.GROUPED, self.base_weights(va))

    def _robust_weights(self, va: VirtualArray, prob: Problem, w0: np.ndarray,
                        xyz: np.ndarray) -> np.ndarray:
        r = row_residuals(prob, xyz)
        a = np.abs(r)
        s = max(1.4826 * float(np.median(a)), 0.05 * va.mult)
        w = w0 * cauchy(r, self.robust_scale * s)
        # whole reader locations: their mean |residual| against the others
        n_loc = int(va.location.max()) + 1
        cnt = np.bincount(va.location, minlength=n_loc)
        loc_mean = np.bincount(va.location, a, n_loc) / np.maximum(cnt, 1)
        ok = cnt > 0
        med = float(np.median(loc_mean[ok]))
        mad = max(1.4826 * float(np.median(np.abs(loc_mean[ok] - med))), 0.02 * va.mult)
        excess = np.maximum(loc_mean - med, 0.0) / mad
        w *= cauchy(excess, self.robust_scale)[va.location]
        return w

    def _refine(self, prob: Problem, x0: np.ndarray, region: np.ndarray) -> np.ndarray:
        """Nelder–Mead on the grouped image from the grid peak (compiled; the same
        algorithm and result as scipy's:
        tests/test_hologram_engine.py::test_compiled_nelder_mead_equals_scipy)."""
        return refine_grouped(prob, x0, region)[0]

    def _locate_tag(self, tag: TagReads, ctx: Context) -> TagEstimate:
        va, prob, region = self._prepare(tag, ctx)
        w0 = prob.weight
        pk = self._search(prob, region)
        xyz = pk.xyz_m
        sharp = pk.sharpness
        for _ in range(self.irls_iterations):
            w = self._robust_weights(va, prob, w0, xyz)
            prob = prob.with_weight(w)
            hw = np.where(region[:, 1] > region[:, 0], 0.03, 0.0)
            g = Grid.around(xyz, hw, self.fine_step_m * 2, region)
            xyz = find_peak(prob, g)[0].xyz_m
        if self.refine:
            xyz = self._refine(prob, xyz, region)
        value = grouped_value(prob, xyz)
        r = row_residuals(prob, xyz)
        spread = float(np.sqrt(np.average(r ** 2, weights=prob.weight))) / va.mult
        sigma_x = along_shelf_sigma(va, prob, xyz, r)
        conf = float(np.clip(value, 0, 1) * (0.5 + 0.5 * sharp))
        x, y, z = (float(v) for v in xyz)
        return TagEstimate(tag.epc, x, y, z, order_key=x, confidence=conf,
                           info={"peak": value, "sharpness": sharp, "residual_rad": spread,
                                 "virtual_antennas": len(va), "phase_mult": va.mult,
                                 "sigma_x_m": sigma_x,
                                 "_work": (joint_tag(va, prob, region, xyz, self.cell_m)
                                           if self.joint else None)})
