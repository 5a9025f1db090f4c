"""Phase profiles (STPP §2.2) and the quadratic fit of the V-zone bottom (§3.1.2).

A *phase profile* is one tag's reported phases over time as seen by one antenna. STPP
reads on one channel (§4.1: "the 6th channel"). A reader that hops between channels splits
the profile: each channel has its own unknown offset (eq. 1's μ depends on the frequency),
so the channels are *stitched* here: the offset of every channel relative to the busiest
one is estimated from the phase steps where the reader changes channel between two
consecutive reads of the tag, and removed. What remains is one profile per antenna that
DTW can match as if it had been read on one channel.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from tagorder.localize.base import NotLocatable
from tagorder.model import TagReads

TWO_PI = 2.0 * np.pi


def wrap_pi(x: np.ndarray) -> np.ndarray:
    """Wrap to (-π, π]."""
    return np.angle(np.exp(1j * np.asarray(x)))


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


def stitch_channels(time_s: np.ndarray, phase_rad: np.ndarray, channel: np.ndarray,
                    *, max_gap_s: float | None = None) -> tuple[np.ndarray, np.ndarray]:
    """Remove per-channel phase offsets so that a hopping profile reads as one channel.

    Every pair of consecutive reads ``i, i+1`` on different channels ``a, b`` (no more than
    ``max_gap_s`` apart, default 4 median read intervals) measures
    ``o_b − o_a ≈ wrap(θ_{i+1} − θ_i − r_i·Δt)``, where ``r_i`` is the phase rate from the
    previous read on channel ``a``. The offsets are the angular synchronisation of these
    measurements (leading eigenvector of the weighted Hermitian matrix, refined by a few
    averaging sweeps). The small change of ``4πd/λ`` with frequency (0.4 % across the
    China band) is ignored.

    Parameters
    ----------
    time_s, phase_rad : ndarray, shape (n,)
    channel : ndarray, shape (n,), int
        A channel label per read (e.g. the index of its frequency).

    Returns
    -------
    phase : ndarray, shape (n,)
        Corrected phase in [0, 2π); NaN for reads of channels that could not be linked to
        the busiest channel (no channel change next to them).
    offsets : ndarray, shape (n_channels,)
        Estimated offset per label (0 for the busiest), NaN where unlinked.
    """
    t = np.asarray(time_s, dtype=np.float64)
    th = np.asarray(phase_rad, dtype=np.float64)
    labels, code = np.unique(np.asarray(channel), return_inverse=True)
    k = len(labels)
    if k == 1:
        return th.copy(), np.zeros(1)
    n = len(t)
    dt = np.diff(t)
    if max_gap_s is None:
        pos = dt[dt > 0]
        max_gap_s = 4.0 * float(np.median(pos)) if len(pos) else 1.0
    # phase rate at each read from the previous read on the same channel
    order = np.lexsort((t, code))
    rate = np.zeros(n)
    same = code[order][1:] == code[order][:-1]
    dto = np.diff(t[order])
    ok = same & (dto > 0) & (dto <= 3 * max_gap_s)
    r = np.zeros(n - 1)
    r[ok] = wrap_pi(np.diff(th[order]))[ok] / dto[ok]
    rate[order[1:]] = r
    change = (code[1:] != code[:-1]) & (dt <= max_gap_s)
    i = np.flatnonzero(change)
    if len(i) == 0:
        busiest = np.bincount(code).argmax()
        out = np.where(code == busiest, th, np.nan)
        off = np.full(k, np.nan)
        off[busiest] = 0.0
        return out, off
    a = code[i]
    b = code[i + 1]
    d = wrap_pi(th[i + 1] - th[i] - rate[i] * dt[i])
    w = 1.0 / (1.0 + dt[i] / max_gap_s)
    # angular synchronisation: H[b, a] = sum w e^{j d}, d ≈ o_b - o_a
    H = np.zeros((k, k), dtype=np.complex128)
    np.add.at(H, (b, a), w * np.exp(1j * d))
    np.add.at(H, (a, b), w * np.exp(-1j * d))
    linked = _component(k, a, b, np.bincount(code, minlength=k).argmax())
    _, vecs = np.linalg.eigh(H)
    z = vecs[:, -1]
    z = np.where(np.abs(z) > 1e-12, z / np.where(np.abs(z) > 1e-12, np.abs(z), 1.0), 1.0)
    for _ in range(10):
        z_new = H @ z
        mag = np.abs(z_new)
        z = np.where(mag > 1e-12, z_new / np.where(mag > 1e-12, mag, 1.0), z)
    busiest = int(np.bincount(code, minlength=k).argmax())
    off = np.angle(z * np.conj(z[busiest]))
    off[~linked] = np.nan
    out = np.mod(th - off[code], TWO_PI)
    return out, off


def _component(k: int, a: np.ndarray, b: np.ndarray, root: int) -> np.ndarray:
    """Which of ``k`` nodes are connected to ``root`` by the edges ``a[i] - b[i]``."""
    adj = [set() for _ in range(k)]
    for x, y in zip(a.tolist(), b.tolist(), strict=True):
        adj[x].add(y)
        adj[y].add(x)
    seen = np.zeros(k, dtype=bool)
    stack = [int(root)]
    seen[root] = True
    while stack:
        u = stack.pop()
        for v in adj[u]:
            if not seen[v]:
                seen[v] = True
                stack.append(v)
    return seen


def phase_profiles(tag: TagReads, *, half_wave: bool = False) -> list[Profile]:
    """The tag's phase profile on each antenna that read it (channels stitched).

    Parameters
    ----------
    tag : TagReads
        With ``antenna_xyz_m`` resolved.
    half_wave : bool
        Use ``2θ mod 2π`` (removes a θ/θ+π ambiguity; the V-zone then repeats every λ/4).
    """
    reads = tag.reads
    xyz = reads.antenna_xyz_m
    if xyz is None:
        raise ValueError("antenna positions are not resolved")
    out: list[Profile] = []
    for ant in np.unique(reads.antenna):
        m = np.flatnonzero(reads.antenna == ant)
        t = reads.time_s[m]
        if np.any(np.diff(t) < 0):
            m = m[np.argsort(t, kind="stable")]
            t = reads.time_s[m]
        th = np.mod(reads.phase_rad[m], TWO_PI)
        if half_wave:
            th = np.mod(2.0 * th, TWO_PI)
        f = reads.frequency_hz[m]
        fq = np.round(f / 1e3)  # channels by frequency, to the kHz
        n_ch = len(np.unique(fq))
        if n_ch > 1:
            th, _ = stitch_channels(t, th, fq)
            keep = np.isfinite(th)
            m, t, th, f = m[keep], t[keep], th[keep], f[keep]
        if len(m) == 0:
            continue
        out.append(Profile(antenna=int(ant), time_s=t, phase_rad=th,
                           path_m=xyz[m, 0], yz_m=xyz[m, 1:3],
                           freq_hz=float(np.median(f)), n_channels=int(n_ch)))
    return out


@dataclass
class Fit:
    """The quadratic fitted around a V-zone bottom."""

    time_s: float
    """Time of the fitted minimum (the perpendicular point)."""
    rms_rad: float
    n: int
    ok: bool
    coef: tuple[float, float, float]
    """``a, b, c`` of ``a·τ² + b·τ + c`` with ``τ = t − t_ref``."""
    t_ref: float


def _quad(tau: np.ndarray, u: np.ndarray) -> tuple[float, float, float, float]:
    A = np.stack((tau * tau, tau, np.ones_like(tau)), axis=1)
    coef, *_ = np.linalg.lstsq(A, u, rcond=None)
    res = u - A @ coef
    return float(coef[0]), float(coef[1]), float(coef[2]), float(np.sqrt(np.mean(res * res)))


def fit_nadir(profile: Profile, lo: int, hi: int, bottom: int, *, iterations: int = 2,
              min_samples: int = 5) -> Fit:
    """Quadratic fit of the unwrapped phase around the V-zone bottom (§3.1.2).

    The samples ``lo..hi`` (the V-zone as DTW mapped it) are unwrapped in time order (the
    paper: noise "may cause the nadir of the V-zone profile to wrap around"), a quadratic in
    time is fitted by least squares and its minimum is taken as the perpendicular point.
    The window is then re-centred on that minimum with the same half-width and the fit
    repeated ``iterations`` times, so that a window DTW placed off-centre does not bias the
    vertex of a curve that is a hyperbola, not a parabola, away from its bottom.
    """
    t = profile.time_s
    th = profile.phase_rad
    n = len(t)
    lo = int(np.clip(lo, 0, n - 1))
    hi = int(np.clip(hi, 0, n - 1))
    bottom = int(np.clip(bottom, lo, hi))
    if hi - lo + 1 < min_samples:
        half = min_samples // 2 + 1
        lo, hi = max(0, bottom - half), min(n - 1, bottom + half)
    if hi - lo + 1 < min_samples:
        raise NotLocatable(f"V-zone holds {hi - lo + 1} reads (need {min_samples})")
    t0 = float(t[bottom])
    half_w = max(0.5 * float(t[hi] - t[lo]), 1e-6)
    idx = np.arange(lo, hi + 1)
    best: Fit | None = None
    centre = t0
    for it in range(iterations + 1):
        if it > 0:
            idx = np.flatnonzero(np.abs(t - centre) <= half_w)
            if len(idx) < min_samples:
                break
        tau = t[idx] - centre
        u = np.unwrap(th[idx])
        a, b, c, rms = _quad(tau, u)
        if a <= 0:
            if best is None:
                best = Fit(time_s=t0, rms_rad=rms, n=len(idx), ok=False,
                           coef=(a, b, c), t_ref=centre)
            break
        v = -b / (2 * a)
        if abs(v) > half_w:  # the minimum left the window: keep the last good one
            if best is None:
                best = Fit(time_s=float(np.clip(centre + v, t[idx[0]], t[idx[-1]])),
                           rms_rad=rms, n=len(idx), ok=False, coef=(a, b, c), t_ref=centre)
            break
        best = Fit(time_s=centre + v, rms_rad=rms, n=len(idx), ok=True, coef=(a, b, c),
                   t_ref=centre)
        centre = centre + v
    assert best is not None
    return best
