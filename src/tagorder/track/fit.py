"""tagorder's own unknown-track tracker: the whole trajectory fitted to the phases.

Tagoram §5 chains per-round velocities and selects the start by a DAH whose candidate
trajectories are themselves built from the phases, so a wrong start's chain absorbs the
data about as well as the true one (measured in ``bench/results/tracking.md``). Here the
trajectory is the unknown instead:

* the reads are cut into *segments*: one antenna, one channel, no gap longer than
  ``max_gap_s`` (so the radial motion between two reads stays below λ/4); within a segment
  the phase is unwrapped, and the segment carries one unknown offset c_s (tag, antenna,
  channel and the 2π of the unwrap);
* the trajectory is piecewise linear through knots p_j every ``knot_s`` (2-D, z known);
* least squares over (p_j, c_s) of the phase residuals θ̃_i − k_i·|p(t_i) − A_m| − c_s
  (σ = ``phase_sigma_rad``) plus a smoothness prior on the knots' second differences
  (white acceleration of ``accel_m_s2`` rms, as a constant-velocity Kalman model has),
  solved by scipy's trust-region least squares with the Jacobian's sparsity;
* started from a trajectory (the paper's chain, smoothed): the offsets c_s are fitted
  first, given the start trajectory, in closed form (each segment's mean residual).

With several fixed antennas around the track, the range changes seen from different
directions fix the absolute position: a shifted trajectory predicts different range
changes (the directions to the antennas change), which the chain's DAH cannot tell apart.
"""

from __future__ import annotations

import numpy as np
from scipy.optimize import least_squares
from scipy.sparse import lil_matrix

from tagorder import C_M_S
from tagorder.model import TagReads


def segments(tag: TagReads, *, max_gap_s: float = 0.1) -> tuple[np.ndarray, np.ndarray]:
    """Segment id of every read (reads in the given order) and the unwrapped phase.

    Returns
    -------
    seg : ndarray, shape (n,), int
    phase_rad : ndarray, shape (n,)
        Unwrapped within each segment.
    """
    r = tag.reads
    order = np.lexsort((r.time_s, r.frequency_hz, r.antenna))
    t = r.time_s[order]
    new = np.ones(len(order), dtype=bool)
    new[1:] = ((r.antenna[order][1:] != r.antenna[order][:-1])
               | (r.frequency_hz[order][1:] != r.frequency_hz[order][:-1])
               | (np.diff(t) > max_gap_s))
    sid = np.cumsum(new) - 1
    ph = r.phase_rad[order].astype(np.float64)
    d = np.diff(ph)
    d = np.angle(np.exp(1j * d))
    d[new[1:]] = 0.0
    un = ph[0] + np.concatenate(([0.0], np.cumsum(d)))
    # restart each segment at its own first phase
    first = np.flatnonzero(new)
    base = (un - ph)[first][sid]
    un = un - base
    seg = np.empty(len(order), dtype=np.int64)
    phase = np.empty(len(order))
    seg[order] = sid
    phase[order] = un
    return seg, phase


def fit_trajectory(tag: TagReads, antennas_m: np.ndarray, ant_idx: np.ndarray,
                   init_time_s: np.ndarray, init_xy_m: np.ndarray, z_m: float, *,
                   knot_s: float = 0.2, accel_m_s2: float = 0.5,
                   phase_sigma_rad: float = 0.3, max_gap_s: float = 0.1,
                   min_segment: int = 3) -> tuple[np.ndarray, np.ndarray, dict]:
    """Fit the trajectory of one tag (see the module docstring).

    Parameters
    ----------
    tag : TagReads
        Reads (time-sorted).
    antennas_m : ndarray, shape (M, 3)
    ant_idx : ndarray, shape (n,)
        Each read's antenna (row of ``antennas_m``).
    init_time_s, init_xy_m : ndarray, shapes (T,), (T, 2)
        The starting trajectory.
    z_m : float
        The tag's (known) height.

    Returns
    -------
    knot_time_s : ndarray, shape (J,)
    knot_xy_m : ndarray, shape (J, 2)
    info : dict
        ``residual_rad`` (rms phase residual), ``segments``, ``sigma_m`` (J,) 1σ combined
        from the Gauss–Newton covariance at the solution.
    """
    r = tag.reads
    t = r.time_s
    seg, ph = segments(tag, max_gap_s=max_gap_s)
    cnt = np.bincount(seg)
    keep = cnt[seg] >= min_segment
    t, ph, seg, ai = t[keep], ph[keep], seg[keep], ant_idx[keep]
    k = 4 * np.pi * r.frequency_hz[keep] / C_M_S
    seg = np.unique(seg, return_inverse=True)[1]
    n_seg = int(seg.max()) + 1
    t0, t1 = float(t.min()), float(t.max())
    n_knots = max(2, int(np.ceil((t1 - t0) / knot_s)) + 1)
    kt = np.linspace(t0, t1, n_knots)
    dtk = kt[1] - kt[0]
    j = np.clip(np.searchsorted(kt, t, "right") - 1, 0, n_knots - 2)
    w = (t - kt[j]) / dtk
    a = antennas_m[ai]
    p0 = np.stack([np.interp(kt, init_time_s, init_xy_m[:, q]) for q in range(2)], axis=1)

    def pos(pk):
        return pk[j] * (1 - w)[:, None] + pk[j + 1] * w[:, None]

    def dist(pk):
        p = pos(pk)
        dx = p[:, 0] - a[:, 0]
        dy = p[:, 1] - a[:, 1]
        dz = z_m - a[:, 2]
        return np.sqrt(dx * dx + dy * dy + dz * dz), dx, dy

    d0, _, _ = dist(p0)
    c0 = np.bincount(seg, ph - k * d0, n_seg) / np.bincount(seg, minlength=n_seg)
    x0 = np.concatenate([p0.ravel(), c0])
    n_p = 2 * n_knots
    lam = 1.0 / (accel_m_s2 * dtk**1.5)  # second difference / (a·dt²) per √dt of white accel.

    def fun(x):
        pk = x[:n_p].reshape(n_knots, 2)
        c = x[n_p:]
        d, _, _ = dist(pk)
        res = (ph - k * d - c[seg]) / phase_sigma_rad
        sd = (pk[2:] - 2 * pk[1:-1] + pk[:-2]).ravel() * lam
        return np.concatenate([res, sd])

    def jac(x):
        pk = x[:n_p].reshape(n_knots, 2)
        d, dx, dy = dist(pk)
        n = len(t)
        m = n + 2 * (n_knots - 2)
        jm = lil_matrix((m, n_p + n_seg))
        g = -k / np.maximum(d, 1e-9) / phase_sigma_rad
        rows = np.arange(n)
        jm[rows, 2 * j] = g * dx * (1 - w)
        jm[rows, 2 * j + 1] = g * dy * (1 - w)
        jm[rows, 2 * (j + 1)] = g * dx * w
        jm[rows, 2 * (j + 1) + 1] = g * dy * w
        jm[rows, n_p + seg] = -1.0 / phase_sigma_rad
        for q in range(2):
            rr = n + np.arange(n_knots - 2) * 2 + q
            base = np.arange(n_knots - 2)
            jm[rr, 2 * base + q] = lam
            jm[rr, 2 * (base + 1) + q] = -2 * lam
            jm[rr, 2 * (base + 2) + q] = lam
        return jm.tocsr()

    sol = least_squares(fun, x0, jac=jac, method="trf", x_scale="jac", max_nfev=50,
                        loss="soft_l1", f_scale=2.0)
    pk = sol.x[:n_p].reshape(n_knots, 2)
    res = sol.fun[:len(t)] * phase_sigma_rad
    info = {"residual_rad": float(np.sqrt(np.mean(res**2))), "segments": n_seg,
            "nfev": int(sol.nfev), "sigma_m": _knot_sigma(sol, n_p, n_knots, len(t))}
    return kt, pk, info


def _knot_sigma(sol, n_p: int, n_knots: int, n_res: int) -> np.ndarray:
    """1σ combined knot error from (JᵀJ)⁻¹ scaled by the residual variance (marginal over
    the segment offsets)."""
    jm = sol.jac
    try:
        h = (jm.T @ jm).toarray()
        cov = np.linalg.pinv(h)
    except (np.linalg.LinAlgError, MemoryError):
        return np.full(n_knots, np.nan)
    s2 = float(np.sum(sol.fun**2)) / max(len(sol.fun) - len(sol.x), 1)
    var = np.diag(cov)[:n_p].reshape(n_knots, 2).sum(axis=1) * s2
    return np.sqrt(np.clip(var, 0, None))
