"""Phase profiles (STPP §2.2) and the polynomial fit of the V-zone bottom (§3.1.2).

A *phase profile* is one tag's reported phases over time as seen by one antenna. STPP
reads on one channel (§4.1: "the 6th channel"). A reader that hops between channels splits
the profile; :mod:`tagorder.localize.stpp.channels` removes the channels' offsets so that
what remains is one profile per antenna that DTW can match as if read on one channel.
"""

from __future__ import annotations

from dataclasses import dataclass

import numba as nb
import numpy as np

from tagorder.localize.base import NotLocatable
from tagorder.localize.stpp.channels import apply_offsets, stitch_channels
from tagorder.model import TagReads

TWO_PI = 2.0 * np.pi


@dataclass(frozen=True, eq=False)
class Profile:
    """One tag's phase profile on one antenna.

    Attributes
    ----------
    antenna : int
    time_s : ndarray, shape (n,)
        Read times, increasing.
    phase_rad : ndarray, shape (n,)
        Wrapped phase in [0, 2π) (channel offsets removed when several channels were used).
    path_m : ndarray, shape (n,)
        The antenna's x (along the path) at each read.
    yz_m : ndarray, shape (n, 2)
        The antenna's y and z at each read.
    freq_hz : float
        Median carrier frequency.
    n_channels : int
        Channels stitched into this profile.
    """

    antenna: int
    time_s: np.ndarray
    phase_rad: np.ndarray
    path_m: np.ndarray
    yz_m: np.ndarray
    freq_hz: float
    n_channels: int

    def __len__(self) -> int:
        return len(self.time_s)


def phase_profiles(tag: TagReads, *, half_wave: bool = False,
                   offsets: dict[int, dict[float, float]] | None = None) -> list[Profile]:
    """The tag's phase profile on each antenna that read it (channels stitched).

    Parameters
    ----------
    tag : TagReads
        With ``antenna_xyz_m`` resolved.
    half_wave : bool
        Use ``2θ mod 2π`` (removes a θ/θ+π ambiguity; the V-zone then repeats every λ/4).
    offsets : dict, optional
        Per antenna, channel (frequency in kHz) -> offset, from
        :func:`~tagorder.localize.stpp.channels.channel_offsets` (pooled over all tags);
        reads of channels it lacks are dropped. Without it a hopping profile is stitched
        from its own reads (:func:`~tagorder.localize.stpp.channels.stitch_channels`).
    """
    reads = tag.reads
    xyz = reads.antenna_xyz_m
    if xyz is None:
        raise ValueError("antenna positions are not resolved")
    out: list[Profile] = []
    ant_all = reads.antenna
    single_ant = bool(ant_all.min() == ant_all.max()) if len(ant_all) else True
    for ant in ((ant_all[0],) if single_ant and len(ant_all) else np.unique(ant_all)):
        m = np.arange(len(ant_all)) if single_ant else np.flatnonzero(ant_all == ant)
        t = reads.time_s[m]
        if np.any(t[1:] < t[:-1]):
            m = m[np.argsort(t, kind="stable")]
            t = reads.time_s[m]
        th = np.mod(reads.phase_rad[m], TWO_PI)
        if half_wave:
            th = np.mod(2.0 * th, TWO_PI)
        f = reads.frequency_hz[m]
        fq = np.round(f / 1e3)  # channels by frequency, to the kHz
        n_ch = 1 if fq.min() == fq.max() else len(np.unique(fq))
        if n_ch > 1:
            if offsets is not None and int(ant) in offsets:
                th = apply_offsets(th, fq, offsets[int(ant)])
            else:
                th, _ = stitch_channels(t, th, fq)
            keep = np.isfinite(th)
            m, t, th, f = m[keep], t[keep], th[keep], f[keep]
        if len(m) == 0:
            continue
        out.append(Profile(antenna=int(ant), time_s=t, phase_rad=th,
                           path_m=xyz[m, 0], yz_m=xyz[m, 1:3],
                           freq_hz=float(f[0]) if n_ch == 1 else float(np.median(f)),
                           n_channels=int(n_ch)))
    return out


@dataclass
class Fit:
    """The polynomial fitted around a V-zone bottom."""

    time_s: float
    """Time of the fitted minimum (the perpendicular point)."""
    rms_rad: float
    n: int
    ok: bool
    t_ref: float
    """Centre of the last window fitted."""
    curvature: float = 0.0
    """Half the fitted second derivative at the minimum, rad/s² (``a`` of a quadratic)."""


@nb.njit(cache=True)
def unwrap_nb(th: np.ndarray) -> np.ndarray:
    """``np.unwrap`` for 1-D arrays, compiled."""
    n = th.shape[0]
    u = np.empty(n)
    if n == 0:
        return u
    u[0] = th[0]
    for i in range(1, n):
        d = th[i] - th[i - 1]
        d = d - 2.0 * np.pi * np.floor((d + np.pi) / (2.0 * np.pi))
        u[i] = u[i - 1] + d
    return u


@nb.njit(cache=True)
def polyfit_nb(tau: np.ndarray, u: np.ndarray, deg: int) -> tuple[np.ndarray, float]:
    """Least-squares polynomial (highest power first) and residual RMS; τ is scaled to
    [-1, 1] internally for conditioning. Returns NaNs when singular."""
    n = tau.shape[0]
    m = deg + 1
    scale = 0.0
    for i in range(n):
        if abs(tau[i]) > scale:
            scale = abs(tau[i])
    if scale == 0.0 or n < m:
        return np.full(m, np.nan), np.inf
    A = np.empty((n, m))
    for i in range(n):
        x = tau[i] / scale
        p = 1.0
        for k in range(m - 1, -1, -1):
            A[i, k] = p
            p *= x
    G = A.T @ A
    r = A.T @ u
    if abs(np.linalg.det(G)) < 1e-14:
        return np.full(m, np.nan), np.inf
    c = np.linalg.solve(G, r)
    res = u - A @ c
    rms = np.sqrt(np.sum(res * res) / n)
    for k in range(m):  # undo the scaling: coefficient of τ^p divided by scale^p
        c[k] /= scale ** (m - 1 - k)
    return c, rms


@nb.njit(cache=True)
def quadfit(tau: np.ndarray, u: np.ndarray) -> tuple[float, float, float, float]:
    """Least-squares ``a·τ² + b·τ + c`` through ``(τ, u)``: a, b, c and the residual RMS."""
    c, rms = polyfit_nb(tau, u, 2)
    return c[0], c[1], c[2], rms


@nb.njit(cache=True)
def _poly_minimum_nb(coef: np.ndarray, lo: float, hi: float) -> tuple[bool, float, float]:
    """The local minimum nearest τ = 0 within ``[lo, hi]`` of a quadratic or cubic
    (highest power first): (found, τ, half the second derivative there)."""
    if len(coef) == 3:
        a = coef[0]
        b = coef[1]
        if not (a > 0):
            return False, 0.0, 0.0
        v = -b / (2 * a)
        if lo <= v <= hi:
            return True, v, a
        return False, 0.0, 0.0
    a = coef[0]
    b = coef[1]
    c = coef[2]
    # derivative 3a τ² + 2b τ + c; second derivative 6a τ + 2b
    best = 0.0
    found = False
    A = 3 * a
    B = 2 * b
    if abs(A) < 1e-300:
        if B > 0:
            v = -c / B
            if lo <= v <= hi:
                return True, v, 0.5 * B
        return False, 0.0, 0.0
    disc = B * B - 4 * A * c
    if disc < 0:
        return False, 0.0, 0.0
    sq = np.sqrt(disc)
    for v in ((-B - sq) / (2 * A), (-B + sq) / (2 * A)):
        if lo <= v <= hi and 6 * a * v + 2 * b > 0:
            if not found or abs(v) < abs(best):
                best = v
                found = True
    if not found:
        return False, 0.0, 0.0
    return True, best, 0.5 * (6 * a * best + 2 * b)


@nb.njit(cache=True)
def _fit_nb(t: np.ndarray, th: np.ndarray, lo: int, hi: int, bottom: int, degree: int,
            iterations: int, need: int):
    """Compiled core of :func:`fit_nadir`: (time, rms, n, ok, curvature, t_ref)."""
    t0 = t[bottom]
    half_w = 0.5 * (t[hi] - t[lo])
    if half_w < 1e-6:
        half_w = 1e-6
    centre = t0
    have = False
    b_time = t0
    b_rms = np.inf
    b_n = hi - lo + 1
    b_ok = False
    b_curv = 0.0
    b_ref = t0
    for it in range(iterations + 1):
        if it == 0:
            i0 = lo
            i1 = hi
        else:
            i0 = np.searchsorted(t, centre - half_w)
            i1 = np.searchsorted(t, centre + half_w, side="right") - 1
            if i1 - i0 + 1 < need:
                break
        m = i1 - i0 + 1
        tau = np.empty(m)
        for k in range(m):
            tau[k] = t[i0 + k] - centre
        u = unwrap_nb(th[i0:i1 + 1])
        coef, rms = polyfit_nb(tau, u, degree)
        ok = True
        for k in range(coef.shape[0]):
            if not np.isfinite(coef[k]):
                ok = False
        found = False
        v = 0.0
        curv = 0.0
        if ok:
            found, v, curv = _poly_minimum_nb(coef, tau[0], tau[m - 1])
        if not found:
            if not have:
                b_rms = rms
                b_n = m
                b_ref = centre
                have = True
            break
        b_time = centre + v
        b_rms = rms
        b_n = m
        b_ok = True
        b_curv = curv
        b_ref = centre
        have = True
        centre = centre + v
    return b_time, b_rms, b_n, b_ok, b_curv, b_ref


@nb.njit(cache=True)
def _fit_many_nb(t, th, los, his, bottoms, degree, iterations, need):
    k = los.shape[0]
    out = np.empty((k, 5))  # time, rms, n, ok, curvature
    n = t.shape[0]
    for i in range(k):
        lo = min(max(los[i], 0), n - 1)
        hi = min(max(his[i], 0), n - 1)
        b = min(max(bottoms[i], lo), hi)
        if hi - lo + 1 < need:
            half = need // 2 + 1
            lo = max(0, b - half)
            hi = min(n - 1, b + half)
        if hi - lo + 1 < need:
            out[i, 0] = t[b]
            out[i, 1] = np.inf
            out[i, 2] = -1.0  # not fitted
            out[i, 3] = 0.0
            out[i, 4] = 0.0
            continue
        tm, rms, m, ok, curv, _ = _fit_nb(t, th, lo, hi, b, degree, iterations, need)
        out[i, 0] = tm
        out[i, 1] = rms
        out[i, 2] = m
        out[i, 3] = 1.0 if ok else 0.0
        out[i, 4] = curv
    return out


def fit_many(profile: Profile, lo: np.ndarray, hi: np.ndarray, bottom: np.ndarray, *,
             degree: int = 2, iterations: int = 2, min_samples: int = 5) -> np.ndarray:
    """:func:`fit_nadir` of several windows of one profile in one compiled call.

    Returns
    -------
    ndarray, shape (k, 5)
        Per window: minimum time, residual RMS, reads fitted (-1: too few), ok (0/1) and
        curvature, as the fields of :class:`Fit`.
    """
    if degree not in (2, 3):
        raise ValueError(f"degree must be 2 or 3, got {degree}")
    return _fit_many_nb(np.ascontiguousarray(profile.time_s, dtype=np.float64),
                        np.ascontiguousarray(profile.phase_rad, dtype=np.float64),
                        np.asarray(lo, dtype=np.int64), np.asarray(hi, dtype=np.int64),
                        np.asarray(bottom, dtype=np.int64), int(degree), int(iterations),
                        int(max(min_samples, degree + 3)))


def fit_nadir(profile: Profile, lo: int, hi: int, bottom: int, *, degree: int = 2,
              iterations: int = 2, min_samples: int = 5) -> Fit:
    """Polynomial fit of the unwrapped phase around the V-zone bottom (§3.1.2).

    The samples ``lo..hi`` (the V-zone as DTW mapped it) are unwrapped in time order (the
    paper: noise "may cause the nadir of the V-zone profile to wrap around"), a polynomial
    in time is fitted by least squares and its minimum is taken as the perpendicular point.
    ``degree=2`` is the paper's quadratic. ``degree=3`` adds a cubic term: when the speed
    changes across the window (a hand-pushed cart) the profile in *time* is no longer
    symmetric, and the cubic term absorbs that skew instead of moving the vertex.
    The window is then re-centred on the minimum with the same half-width and the fit
    repeated ``iterations`` times, so that a window DTW placed off-centre does not bias the
    vertex of a curve that is a hyperbola, not a parabola, away from its bottom. A fit whose
    minimum falls outside its window is returned with ``ok=False`` (time = the DTW bottom).
    """
    if degree not in (2, 3):
        raise ValueError(f"degree must be 2 or 3, got {degree}")
    t = np.ascontiguousarray(profile.time_s, dtype=np.float64)
    th = np.ascontiguousarray(profile.phase_rad, dtype=np.float64)
    n = len(t)
    lo = min(max(int(lo), 0), n - 1)
    hi = min(max(int(hi), 0), n - 1)
    bottom = min(max(int(bottom), lo), hi)
    need = max(min_samples, degree + 3)
    if hi - lo + 1 < need:
        half = need // 2 + 1
        lo, hi = max(0, bottom - half), min(n - 1, bottom + half)
    if hi - lo + 1 < need:
        raise NotLocatable(f"V-zone holds {hi - lo + 1} reads (need {need})")
    time_s, rms, m, ok, curv, t_ref = _fit_nb(t, th, lo, hi, bottom, int(degree),
                                              int(iterations), int(need))
    return Fit(time_s=float(time_s), rms_rad=float(rms), n=int(m), ok=bool(ok),
               t_ref=float(t_ref), curvature=float(curv))
