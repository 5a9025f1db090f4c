"""Tracking on a known track (Tagoram §4): the initial position from a hologram over the
virtual antenna matrix, the trajectory from the track function.

For each tag: t0 = its first read (§3.2: "we always choose the time when the tag is
firstly interrogated as the base time"); every read of antenna A_m at t0 + Δ_mn becomes a
read of the virtual antenna A_mn = g_Δ⁻¹(A_m) (eq. 5–6, :mod:`tagorder.track.tracks`); a
registered localizer (``tagoram-dah`` is eq. 11, ``tagoram-nh``/``-ah`` eq. 9/10,
``default`` tagorder's own) finds f(t0) from those virtual antennas, and eq. 4 gives
f(t) = g_{t−t0}(f(t0)).

The error estimate of f(t0) is the linearised least-squares covariance of the phase model
θ_i = k_i·|X − A_i| + c_row (one unknown offset per antenna and channel, eliminated) at the
peak: cov = s²·(J̃ᵀJ̃)⁻¹ with s² the residuals' variance. It is a noise-only figure;
multipath makes real errors larger (the tracking benchmark measures how often the error
lies within 2σ).
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field, replace
from typing import Any

import numpy as np

from tagorder import C_M_S
from tagorder.errors import TagorderError
from tagorder.localize import Context, get_method
from tagorder.model import Bundle, TagReads
from tagorder.pipeline import Executor, MemorySource, prepare, run_job
from tagorder.track.tracks import Track


@dataclass
class TagTrack:
    """One tag's trajectory.

    Attributes
    ----------
    epc : str
    t0_s : float
        Time of the first read (the trajectory's start), seconds.
    start_m : ndarray, shape (3,)
        f(t0), world frame, metres.
    start_sigma_m : ndarray, shape (3,)
        Estimated 1σ error of ``start_m`` per axis (0 on an axis that was not searched).
    time_s : ndarray, shape (n,)
        Sample times, seconds.
    xyz_m : ndarray, shape (n, 3)
        Positions at ``time_s``, world frame, metres.
    sigma_m : ndarray, shape (n,)
        Estimated 1σ combined (root of the covariance's trace) error at each sample, metres.
    n_reads : int
    info : dict
        Method diagnostics (hologram peak value, ...).
    """

    epc: str
    t0_s: float
    start_m: np.ndarray
    start_sigma_m: np.ndarray
    time_s: np.ndarray
    xyz_m: np.ndarray
    sigma_m: np.ndarray
    n_reads: int
    info: dict = field(default_factory=dict)

    def at(self, time_s: np.ndarray) -> np.ndarray:
        """Positions at ``time_s`` (n,) by linear interpolation between samples, (n, 3)."""
        t = np.asarray(time_s, dtype=np.float64)
        return np.stack([np.interp(t, self.time_s, self.xyz_m[:, j]) for j in range(3)],
                        axis=1)


@dataclass
class Tracks:
    """Every tag's trajectory and what could not be tracked (``tagorder-tracks/1``)."""

    method: str
    track: dict
    tags: list[TagTrack]
    unplaced: dict[str, str]
    notes: list[str] = field(default_factory=list)

    def by_epc(self) -> dict[str, TagTrack]:
        return {t.epc: t for t in self.tags}


def fixed_antenna_reads(bundle: Bundle) -> tuple[Bundle, list[str]]:
    """The bundle with antenna positions resolved (:func:`tagorder.pipeline.prepare`),
    checked to be written in the world frame (:func:`check_world_frame`).

    Raises
    ------
    TagorderError
        The poses move.
    """
    check_world_frame(bundle)
    return prepare(bundle)


def check_world_frame(bundle: Bundle) -> None:
    """Check that ``bundle`` is written in the world frame (fixed antennas, tags moving):
    poses.csv must not move.

    Raises
    ------
    TagorderError
        The poses move (a robot survey, or a conveyor written in the belt's frame, where
        the virtual antennas are already in poses.csv: use ``tagorder locate``).
    """
    p = bundle.poses
    span = max(np.ptp(p.x_m), np.ptp(p.y_m), np.ptp(p.z_m)) if len(p) else 0.0
    turn = np.ptp(p.heading_rad) if len(p) else 0.0
    if span > 1e-6 or turn > 1e-9:
        kind = bundle.survey.extra.get("motion", {}).get("kind", "unknown")
        raise TagorderError(
            f"poses.csv moves ({span:.3f} m, {turn:.3f} rad; survey motion kind {kind!r}): "
            "tracking wants fixed antennas and moving tags in the world frame (poses.csv "
            "one still row). A bundle written in the belt's frame already holds the "
            "virtual antennas: locate it with `tagorder locate`.")


def start_covariance(reads: TagReads, start_m: np.ndarray, free: np.ndarray, *,
                     mult: int = 1) -> np.ndarray:
    """Linearised covariance of an initial position (see the module docstring).

    Parameters
    ----------
    reads : TagReads
        Reads whose ``antenna_xyz_m`` are the virtual antennas.
    start_m : ndarray, shape (3,)
    free : ndarray, shape (3,), bool
        The axes that were estimated.
    mult : int
        2 when phases were doubled for the π ambiguity.

    Returns
    -------
    ndarray, shape (3, 3)
        Zero rows/columns on fixed axes; inf on the diagonal when singular.
    """
    r = reads.reads
    a = r.antenna_xyz_m
    k = mult * 4 * np.pi * r.frequency_hz / C_M_S
    diff = start_m[None, :] - a
    d = np.linalg.norm(diff, axis=1)
    rows = np.unique(r.antenna.astype(np.int64) * 10**12
                     + np.round(r.frequency_hz).astype(np.int64), return_inverse=True)[1]
    n_rows = int(rows.max()) + 1
    res = mult * r.phase_rad - k * d
    z = np.bincount(rows, np.cos(res), n_rows) + 1j * np.bincount(rows, np.sin(res), n_rows)
    e = np.angle(np.exp(1j * (res - np.angle(z)[rows])))
    jac = (k / np.maximum(d, 1e-9))[:, None] * diff
    jac = jac[:, free]
    cnt = np.bincount(rows, minlength=n_rows)
    for j in range(jac.shape[1]):
        jac[:, j] -= (np.bincount(rows, jac[:, j], n_rows) / cnt)[rows]
    dof = len(e) - n_rows - jac.shape[1]
    cov = np.zeros((3, 3))
    if dof <= 0:
        cov[np.ix_(free, free)] = np.diag(np.full(free.sum(), np.inf))
        return cov
    s2 = float(e @ e) / dof
    h = jac.T @ jac
    try:
        c = np.linalg.inv(h) * s2
    except np.linalg.LinAlgError:
        c = np.diag(np.full(free.sum(), np.inf))
    cov[np.ix_(free, free)] = c
    return cov


def sample_times(t0_s: float, t1_s: float, step_s: float) -> np.ndarray:
    """t0, t0 + step, ..., and t1 (the last read), seconds."""
    if step_s <= 0:
        raise TagorderError(f"--step-s must be positive, got {step_s!r}")
    t = np.arange(t0_s, t1_s, step_s)
    return np.append(t, t1_s) if len(t) == 0 or t[-1] < t1_s else t


def track_known(bundle: Bundle, track: Track, *, method: str = "tagoram-dah",
                options: dict[str, Any] | None = None, step_s: float = 0.1,
                progress: Callable[[int], None] | None = None,
                executor: Executor | None = None) -> Tracks:
    """Track every tag of a world-frame bundle along a known track (the pipeline's
    :func:`~tagorder.pipeline.run_job` with :class:`TrackJob`).

    Parameters
    ----------
    bundle : Bundle
        Fixed antennas (poses.csv still), moving tags; ``search_region`` bounds the
        initial positions (where a tag can be when first read).
    track : LinearTrack or CircularTrack
    method : str
        Registered localizer that finds f(t0) from the virtual antennas.
    options : dict, optional
        The localizer's options.
    step_s : float
        Trajectory sampling interval, seconds.
    progress : callable, optional
        Called with the number of tags just tracked.
    executor : Executor, optional
        Where the per-tag work runs (:mod:`tagorder.pipeline.executors`; default here).

    Returns
    -------
    Tracks
    """
    check_world_frame(bundle)
    source = MemorySource(bundle)  # prepares it: antenna positions, stray EPCs dropped
    ignored = source.ignored
    job = TrackJob(method, dict(options or {}), source.context(), track, step_s)
    outputs, _ = run_job(source, job, executor, progress=progress)
    tags = [t for tracked, _ in outputs for t in tracked]
    unplaced = {e: why for _, unpl in outputs for e, why in unpl.items()}
    notes = [f"{e}: not in the catalogue (ignored)" for e in ignored]
    return Tracks(method=job.loc.name, track=track.to_json(), tags=tags, unplaced=unplaced,
                  notes=notes)


class TrackJob:
    """The tracker's per-tag job for :func:`tagorder.pipeline.run_job`: each tag's reads
    as virtual antennas of ``track`` (eq. 5–6), its start located by ``method``, its
    trajectory sampled every ``step_s`` seconds.

    ``job(tags)`` returns (list of :class:`TagTrack`, {EPC: why not tracked}).
    """

    def __init__(self, method: str, options: dict[str, Any], ctx: Context, track: Track,
                 step_s: float) -> None:
        # each tag is located as a survey of its own (:func:`_track_one`): the survey-wide
        # choices (the coherent regime, the π verdict) see one tag, so say so
        self.method, self.options, self.ctx = method, options, replace(ctx, n_tags=1)
        self.track, self.step_s = track, step_s
        self.free = (ctx.region_m[:, 1] - ctx.region_m[:, 0]) > 1e-9
        self.loc = get_method(method, **options)

    def __call__(self, tags: list[TagReads]) -> tuple[list[TagTrack], dict[str, str]]:
        done: list[TagTrack] = []
        unplaced: dict[str, str] = {}
        for tag in tags:
            tr = _track_one(tag, self.track, self.loc, self.ctx, self.free, self.step_s)
            if isinstance(tr, str):
                unplaced[tag.epc] = tr
            else:
                done.append(tr)
        return done, unplaced


def _track_one(tag: TagReads, track: Track, loc, ctx: Context, free: np.ndarray,
               step_s: float) -> TagTrack | str:
    r = tag.reads
    t = r.time_s
    t0 = float(t.min())
    va = track.virtual_antennas(r.antenna_xyz_m, t - t0)
    vtag = TagReads(tag.epc, r.with_positions(va))
    est, unpl = loc.locate([vtag], ctx)
    if not est:
        return unpl.get(tag.epc, "not located")
    e = est[0]
    start = np.array([e.x_m, e.y_m, e.z_m], dtype=np.float64)
    cov = start_covariance(vtag, start, free, mult=int(e.info.get("phase_mult", 1)))
    times = sample_times(t0, float(t.max()), step_s)
    xyz = track.position(start, times - t0)
    sig = np.sqrt(np.clip(np.diag(cov), 0, None))
    total = float(np.sqrt(np.trace(cov)))
    return TagTrack(epc=tag.epc, t0_s=t0, start_m=start, start_sigma_m=sig, time_s=times,
                    xyz_m=xyz, sigma_m=np.full(len(times), total), n_reads=len(r),
                    info={k: v for k, v in e.info.items() if isinstance(v, int | float)})
