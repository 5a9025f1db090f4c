"""Tracking on an unknown track (Tagoram §5, eq. 12–16).

1. **Radial speeds** (eq. 12–13): for two adjacent reads of one antenna,
   Δd = wrap(θ_{m,n+1} − θ_{m,n})·λ/(4π) (eq. 12's three cases are the wrap to (−π, π]),
   Ṽ_{m,n} = Δd / (t_{m,n+1} − t_{m,n}) along A_m → f(t). *Reading*: the paper uses one
   channel; with frequency hopping two adjacent reads on different channels carry the
   difference of two unknown channel offsets, so only pairs on the same channel (and
   less than ``max_gap_s`` apart, so |Δd| < λ/4 stays unambiguous) are used.
2. **Velocity per round** (eq. 14–15): a round is ``round_s`` of antenna schedule; each
   antenna's radial speed in the round (its pairs' Σ Δd / Σ Δt) is the projection of the
   round's velocity V_n on the unit vector u_m from A_m to the tag:
   Ṽ_m = |V_n| cos(∠V_n − ∠u_m) (in 3-D: V_n·u_m with V_n horizontal). |V_n| and ∠V_n are
   fitted by Gauss–Newton on Σ_m (V_n·u_m − Ṽ_m)², started from the previous round's
   velocity (the first round: the linear least-squares solution). A round with fewer than
   two antennas keeps the previous velocity.
3. **Chain** (eq. 16): f(t_n) = f(t_{n−1}) + (t_n − t_{n−1})·V_n. The directions u_m
   depend on f, so every candidate initial position gives its own chain.
4. **Selection** (§5.2): each candidate X's chain places every read's tag at f_X(t_i);
   the DAH of eq. 11 at X with virtual antennas A_m − (f_X(t_i) − X), i.e. with the
   distances |f_X(t_i) − A_m|, rows (antenna, channel) referenced to their first read,
   scores it; the best candidate wins. Candidates: a coarse grid over the search region,
   then finer grids around the best.
5. **Windows**: the paper produces a position "every 200 reads". Each window of
   ``window_reads`` reads selects its own start; windows after the first search only
   near where the previous window's chain ended (``window_search_m``), so the DAH
   re-anchors the chain every window instead of letting it drift.

:func:`smooth` (§5.1 only mentions a Kalman filter) runs a constant-velocity Kalman
filter and Rauch–Tung–Striebel smoother over the window starts (position measurements,
σ from the DAH peak) and the chain's round velocities (velocity measurements, σ from
the Gauss–Newton residuals).
:mod:`tagorder.track.fit` (tagorder's own) then fits the whole trajectory to the phases,
started from the smoothed chain; :func:`track_unknown` offers all three.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from scipy.special import erfc

from tagorder import C_M_S
from tagorder.errors import TagorderError
from tagorder.model import TagReads


# ------------------------------------------------------------------ eq. 12-13
@dataclass(frozen=True)
class RadialSpeeds:
    """Radial speed samples of one tag (eq. 12–13), one per adjacent same-channel pair.

    Attributes
    ----------
    time_s : ndarray, shape (P,)
        The pair's mid time.
    dt_s : ndarray, shape (P,)
        t_{n+1} − t_n.
    dd_m : ndarray, shape (P,)
        Δd, radial displacement away from the antenna, metres.
    antenna : ndarray, shape (P,), int
        Index into ``ports``.
    ports : ndarray, shape (M,)
    """

    time_s: np.ndarray
    dt_s: np.ndarray
    dd_m: np.ndarray
    antenna: np.ndarray
    ports: np.ndarray


def radial_speeds(tag: TagReads, *, max_gap_s: float = 0.1, mult: int = 1) -> RadialSpeeds:
    """Eq. 12–13 for one tag's reads (time-sorted; see the module docstring).

    ``mult`` = 2 uses doubled phases (θ/θ+π ambiguity): Δd = wrap(2Δθ)·λ/(8π)."""
    r = tag.reads
    ports, ant = np.unique(r.antenna, return_inverse=True)
    order = np.lexsort((r.time_s, r.frequency_hz, ant))
    t = r.time_s[order]
    a = ant[order]
    f = r.frequency_hz[order]
    ph = mult * r.phase_rad[order]
    same = (a[1:] == a[:-1]) & (f[1:] == f[:-1])
    dt = t[1:] - t[:-1]
    ok = same & (dt > 0) & (dt <= max_gap_s)
    dth = np.angle(np.exp(1j * (ph[1:] - ph[:-1])))
    lam = C_M_S / f[1:]
    dd = dth * lam / (4 * np.pi * mult)
    mid = 0.5 * (t[1:] + t[:-1])
    s = np.argsort(mid[ok], kind="stable")
    return RadialSpeeds(time_s=mid[ok][s], dt_s=dt[ok][s], dd_m=dd[ok][s],
                        antenna=a[1:][ok][s], ports=ports)


# ------------------------------------------------------------------ eq. 14-16
@dataclass(frozen=True)
class Rounds:
    """Per-round radial speeds: ``speed`` (N, M) m/s (NaN where antenna m had no pair),
    round edges ``edges_s`` (N + 1,)."""

    edges_s: np.ndarray
    speed: np.ndarray


def make_rounds(rs: RadialSpeeds, t0_s: float, t1_s: float, round_s: float) -> Rounds:
    """Bin the radial speed samples into rounds of ``round_s`` from ``t0_s`` to ``t1_s``."""
    n = max(1, int(math.ceil((t1_s - t0_s) / round_s)))
    edges = t0_s + round_s * np.arange(n + 1)
    edges[-1] = max(edges[-1], t1_s)
    m = len(rs.ports)
    k = np.clip(np.searchsorted(edges, rs.time_s, "right") - 1, 0, n - 1)
    key = k * m + rs.antenna
    sdd = np.bincount(key, rs.dd_m, n * m).reshape(n, m)
    sdt = np.bincount(key, rs.dt_s, n * m).reshape(n, m)
    with np.errstate(invalid="ignore", divide="ignore"):
        speed = np.where(sdt > 0, sdd / sdt, np.nan)
    return Rounds(edges_s=edges, speed=speed)


def gauss_newton_velocity(u: np.ndarray, v_radial: np.ndarray, valid: np.ndarray,
                          init: np.ndarray | None, *, iterations: int = 5
                          ) -> tuple[np.ndarray, np.ndarray]:
    """Eq. 15 for K candidates at once: fit |V| and ∠V to Ṽ_m = V·u_m.

    Parameters
    ----------
    u : ndarray, shape (K, M, 3)
        Unit vectors from each antenna to each candidate's current position.
    v_radial : ndarray, shape (M,)
        The round's radial speeds (NaN = none).
    valid : ndarray, shape (M,), bool
    init : ndarray, shape (K, 2) or None
        (|V|, ∠V) to start from; None = the linear least-squares solution.

    Returns
    -------
    params : ndarray, shape (K, 2)
        (|V| m/s, ∠V rad) per candidate.
    rms : ndarray, shape (K,)
        Root-mean-square residual of the fit, m/s.
    """
    uu = u[:, valid, :2]
    vr = np.nan_to_num(v_radial[valid])
    k = u.shape[0]
    if init is None:
        a11 = np.einsum("km,km->k", uu[..., 0], uu[..., 0])
        a12 = np.einsum("km,km->k", uu[..., 0], uu[..., 1])
        a22 = np.einsum("km,km->k", uu[..., 1], uu[..., 1])
        b1 = uu[..., 0] @ vr
        b2 = uu[..., 1] @ vr
        det = a11 * a22 - a12 * a12
        det = np.where(np.abs(det) < 1e-12, np.inf, det)
        vx = (a22 * b1 - a12 * b2) / det
        vy = (a11 * b2 - a12 * b1) / det
        p = np.stack([np.hypot(vx, vy), np.arctan2(vy, vx)], axis=1)
    else:
        p = np.array(init, dtype=np.float64, copy=True).reshape(k, 2)
    alpha = np.arctan2(uu[..., 1], uu[..., 0])  # (K, M') direction of each u (horizontal)
    hor = np.hypot(uu[..., 0], uu[..., 1])  # |u| in the plane (< 1 for height offsets)
    for _ in range(iterations):
        s = p[:, 0:1]
        phi = p[:, 1:2]
        c = np.cos(phi - alpha)
        pred = s * hor * c
        r = vr[None, :] - pred
        j1 = hor * c
        j2 = -s * hor * np.sin(phi - alpha)
        a11 = (j1 * j1).sum(1) + 1e-12
        a12 = (j1 * j2).sum(1)
        a22 = (j2 * j2).sum(1) + 1e-12
        b1 = (j1 * r).sum(1)
        b2 = (j2 * r).sum(1)
        det = a11 * a22 - a12 * a12
        det = np.where(np.abs(det) < 1e-18, np.inf, det)
        p[:, 0] += (a22 * b1 - a12 * b2) / det
        p[:, 1] += (a11 * b2 - a12 * b1) / det
    neg = p[:, 0] < 0  # the same velocity with the direction turned by π
    p[neg, 0] *= -1
    p[neg, 1] += np.pi
    p[:, 1] = np.angle(np.exp(1j * p[:, 1]))
    pred = p[:, 0:1] * hor * np.cos(p[:, 1:2] - alpha)
    rms = np.sqrt(np.mean((vr[None, :] - pred) ** 2, axis=1)) if vr.size else np.zeros(k)
    return p, rms


def chain(starts_m: np.ndarray, rounds: Rounds, antennas_m: np.ndarray, *,
          init_velocity: np.ndarray | None = None, min_antennas: int = 2
          ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Eq. 14–16 for K candidate initial positions.

    Parameters
    ----------
    starts_m : ndarray, shape (K, 3)
        f(t0) candidates.
    rounds : Rounds
    antennas_m : ndarray, shape (M, 3)
        The fixed antennas (rounds.speed's columns).
    init_velocity : ndarray, shape (K, 2), optional
        (|V|, ∠V) before the first round.

    Returns
    -------
    positions : ndarray, shape (K, N + 1, 3)
        f at the round edges.
    velocity : ndarray, shape (K, N, 3)
        V_n, m/s (horizontal).
    rms : ndarray, shape (K, N)
        Gauss–Newton residual rms per round (NaN where the round was skipped).
    """
    k = len(starts_m)
    n = rounds.speed.shape[0]
    pos = np.empty((k, n + 1, 3))
    vel = np.zeros((k, n, 3))
    rms = np.full((k, n), np.nan)
    pos[:, 0] = starts_m
    p = None if init_velocity is None else np.array(init_velocity, dtype=np.float64)
    for i in range(n):
        valid = np.isfinite(rounds.speed[i])
        cur = pos[:, i]
        if valid.sum() >= min_antennas:
            d = cur[:, None, :] - antennas_m[None, :, :]
            u = d / np.maximum(np.linalg.norm(d, axis=2, keepdims=True), 1e-9)
            p, rms[:, i] = gauss_newton_velocity(u, rounds.speed[i], valid, p)
        if p is not None:
            vel[:, i, 0] = p[:, 0] * np.cos(p[:, 1])
            vel[:, i, 1] = p[:, 0] * np.sin(p[:, 1])
        dt = rounds.edges_s[i + 1] - rounds.edges_s[i]
        pos[:, i + 1] = cur + dt * vel[:, i]
    return pos, vel, rms


def positions_at(positions: np.ndarray, edges_s: np.ndarray, time_s: np.ndarray
                 ) -> np.ndarray:
    """Chains (K, N + 1, 3) at times (n,) by linear interpolation: (K, n, 3)."""
    t = np.clip(time_s, edges_s[0], edges_s[-1])
    j = np.clip(np.searchsorted(edges_s, t, "right") - 1, 0, len(edges_s) - 2)
    w = ((t - edges_s[j]) / np.maximum(edges_s[j + 1] - edges_s[j], 1e-12))[None, :, None]
    return positions[:, j] * (1 - w) + positions[:, j + 1] * w


def dah_scores(traj_m: np.ndarray, reads: TagReads, ant_idx: np.ndarray,
               antennas_m: np.ndarray, *, sigma_rad: float = 0.1) -> np.ndarray:
    """Eq. 11 for K candidate trajectories: each row (antenna, channel) referenced to its
    first read, ‖S‖ = 2F(|θ_dif|; 0, √2σ) = erfc(|θ_dif| / (2σ)); normalised to [0, 1].

    Parameters
    ----------
    traj_m : ndarray, shape (K, n, 3)
        Each candidate's tag position at every read.
    reads : TagReads
        n reads (any order).
    ant_idx : ndarray, shape (n,)
        Index of each read's antenna into ``antennas_m``.
    """
    r = reads.reads
    d = np.linalg.norm(traj_m - antennas_m[ant_idx][None, :, :], axis=2)  # (K, n)
    k = 4 * np.pi * r.frequency_hz / C_M_S
    res = r.phase_rad[None, :] - k[None, :] * d
    rows = ant_idx.astype(np.int64) * 10**12 + np.round(r.frequency_hz).astype(np.int64)
    order = np.lexsort((r.time_s, rows))
    first = np.empty(len(rows), dtype=np.int64)
    rs = rows[order]
    head = np.concatenate(([True], rs[1:] != rs[:-1]))
    idx_first = order[np.maximum.accumulate(np.where(head, np.arange(len(rs)), 0))]
    first[order] = idx_first
    dif = np.angle(np.exp(1j * (res - res[:, first])))
    amp = erfc(np.abs(dif) / (2 * sigma_rad))
    return np.abs((amp * np.exp(1j * dif)).sum(axis=1)) / max(len(rows), 1)


# ------------------------------------------------------------------ one tag
@dataclass
class UnknownTrack:
    """One tag's trajectory on an unknown track.

    Attributes
    ----------
    time_s : ndarray, shape (N + 1,)
        Round edges.
    xyz_m : ndarray, shape (N + 1, 3)
        The selected chains, window after window (eq. 16).
    velocity_m_s : ndarray, shape (N, 3)
    gn_rms_m_s : ndarray, shape (N,)
        Gauss–Newton residual per round.
    window_start_idx : ndarray, shape (W,), int
        Round edge index where each window starts.
    window_score : ndarray, shape (W,)
        DAH value of each window's selected candidate.
    window_sigma_m : ndarray, shape (W,)
        Spread of the candidates within 95 % of the best score around the winner
        (a resolution figure for the window's start), metres.
    """

    time_s: np.ndarray
    xyz_m: np.ndarray
    velocity_m_s: np.ndarray
    gn_rms_m_s: np.ndarray
    window_start_idx: np.ndarray
    window_score: np.ndarray
    window_sigma_m: np.ndarray


def _grid(lo: np.ndarray, hi: np.ndarray, step: float, z: float) -> np.ndarray:
    xs = np.arange(lo[0], hi[0] + step / 2, step)
    ys = np.arange(lo[1], hi[1] + step / 2, step)
    gx, gy = np.meshgrid(xs, ys, indexing="ij")
    return np.stack([gx.ravel(), gy.ravel(), np.full(gx.size, z)], axis=1)


def track_unknown_tag(tag: TagReads, antennas_m: dict[int, np.ndarray], region_m: np.ndarray,
                      *, round_s: float = 0.1, window_reads: int = 200,
                      max_gap_s: float = 0.1, coarse_step_m: float = 0.03,
                      fine_steps_m: tuple[float, ...] = (0.02, 0.005),
                      window_search_m: float = 0.1, sigma_rad: float = 0.1
                      ) -> UnknownTrack:
    """§5 for one tag (see the module docstring).

    Parameters
    ----------
    tag : TagReads
    antennas_m : dict
        Port -> fixed antenna position (3,), world frame.
    region_m : ndarray, shape (3, 2)
        Where the tag can be at its first read (z: the tag's height, taken as known at
        the region's middle: the paper's 2-D plane).
    round_s : float
        Length of one round of antenna schedule, seconds.
    window_reads : int
        Reads per window (the paper's 200).
    """
    if round_s <= 0 or window_reads < 10:
        raise TagorderError(f"need round_s > 0 and window_reads >= 10, got {round_s!r}, "
                            f"{window_reads!r}")
    r = tag.reads.sorted_by_time()
    tag = TagReads(tag.epc, r)
    rs = radial_speeds(tag, max_gap_s=max_gap_s)
    ports = rs.ports
    missing = [int(p) for p in np.unique(r.antenna) if int(p) not in antennas_m]
    if missing:
        raise TagorderError(f"antenna ports {missing} have no position in survey.json")
    amat = np.array([antennas_m[int(p)] for p in ports], dtype=np.float64)
    ant_idx = np.searchsorted(ports, r.antenna)
    t = r.time_s
    t0, t1 = float(t[0]), float(t[-1])
    rounds = make_rounds(rs, t0, t1, round_s)
    z = float(np.mean(region_m[2]))
    n_w = max(1, int(round(len(t) / window_reads)))
    bounds = np.linspace(0, len(t), n_w + 1).astype(int)
    edges = rounds.edges_s
    n_r = len(edges) - 1
    xyz = np.empty((n_r + 1, 3))
    vel = np.zeros((n_r, 3))
    rms = np.full(n_r, np.nan)
    w_start, w_score, w_sig = [], [], []
    prev_end: np.ndarray | None = None
    prev_v: np.ndarray | None = None
    for w in range(n_w):
        a, b = bounds[w], bounds[w + 1]
        ts = t[a] if w > 0 else t0
        te = t[b - 1] if w < n_w - 1 else t1
        e0 = int(np.clip(np.searchsorted(edges, ts, "right") - 1, 0, n_r - 1))
        e1 = int(np.clip(np.searchsorted(edges, te, "left"), e0 + 1, n_r))
        sub = Rounds(edges_s=edges[e0:e1 + 1], speed=rounds.speed[e0:e1])
        sel = np.flatnonzero((t >= edges[e0]) & (t <= edges[e1]))
        wreads = TagReads(tag.epc, r.take(sel))
        if prev_end is None:
            lo, hi = region_m[:2, 0], region_m[:2, 1]
            cand = _grid(lo, hi, coarse_step_m, z)
        else:
            cand = _grid(prev_end[:2] - window_search_m, prev_end[:2] + window_search_m,
                         fine_steps_m[0], z)
        init = None if prev_v is None else np.broadcast_to(prev_v, (len(cand), 2))
        best, score, sig = None, -1.0, np.inf
        steps = (coarse_step_m, *fine_steps_m) if prev_end is None else fine_steps_m
        for si, step in enumerate(steps):
            if si > 0:
                cand = _grid(best[:2] - 2 * steps[si - 1], best[:2] + 2 * steps[si - 1],
                             step, z)
                init = None if prev_v is None else np.broadcast_to(prev_v, (len(cand), 2))
            pos, _, _ = chain(cand, sub, amat, init_velocity=init)
            traj = positions_at(pos, sub.edges_s, wreads.reads.time_s)
            sc = dah_scores(traj, wreads, ant_idx[sel], amat, sigma_rad=sigma_rad)
            j = int(np.argmax(sc))
            best, score = cand[j], float(sc[j])
            near = sc >= 0.95 * score
            sig = float(np.sqrt(np.mean(np.sum((cand[near, :2] - best[:2]) ** 2, axis=1))))
            sig = max(sig, step / math.sqrt(12))
        pos, v, rr = chain(best[None, :], sub, amat,
                           init_velocity=None if prev_v is None else prev_v[None, :])
        xyz[e0:e1 + 1] = pos[0]
        vel[e0:e1] = v[0]
        rms[e0:e1] = rr[0]
        w_start.append(e0)
        w_score.append(score)
        w_sig.append(sig)
        prev_end = pos[0, -1]
        last = v[0, -1]
        prev_v = np.array([np.hypot(last[0], last[1]), math.atan2(last[1], last[0])])
    return UnknownTrack(time_s=edges, xyz_m=xyz, velocity_m_s=vel, gn_rms_m_s=rms,
                        window_start_idx=np.array(w_start), window_score=np.array(w_score),
                        window_sigma_m=np.array(w_sig))


# ------------------------------------------------------------------ Kalman / RTS
def smooth(ut: UnknownTrack, *, accel_m_s2: float = 0.3, vel_floor_m_s: float = 0.01,
           ) -> tuple[np.ndarray, np.ndarray]:
    """tagorder's own: a constant-velocity Kalman filter and RTS smoother over the chain.

    State (x, y, vx, vy) at the round edges; process noise: white acceleration of
    ``accel_m_s2`` rms. Measurements: each round's velocity V_n (σ = the Gauss–Newton
    residual rms, at least ``vel_floor_m_s``) and each window's selected start (σ = its
    ``window_sigma_m``). Where the paper's chain resets its position at each window
    (jumps) and integrates each round's velocity error, the smoother weighs all windows'
    anchors and all rounds' velocities together.

    Returns
    -------
    xyz_m : ndarray, shape (N + 1, 3)
        Smoothed positions at the round edges (z as in the chain).
    sigma_m : ndarray, shape (N + 1,)
        Combined 1σ position error from the smoother's covariance.
    """
    t = ut.time_s
    n = len(t)
    x = np.zeros((n, 4))
    p = np.zeros((n, 4, 4))
    xp = np.zeros((n, 4))
    pp = np.zeros((n, 4, 4))
    anchors = dict(zip(ut.window_start_idx.tolist(), range(len(ut.window_start_idx)),
                       strict=True))
    h_pos = np.array([[1, 0, 0, 0], [0, 1, 0, 0]], dtype=float)
    h_vel = np.array([[0, 0, 1, 0], [0, 0, 0, 1]], dtype=float)
    s0 = ut.xyz_m[0, :2]
    v0 = ut.velocity_m_s[0, :2] if len(ut.velocity_m_s) else np.zeros(2)
    xc = np.concatenate([s0, v0])
    pc = np.diag([1.0, 1.0, 1.0, 1.0])
    fs: list[np.ndarray] = []
    for i in range(n):
        if i > 0:
            dt = t[i] - t[i - 1]
            f = np.eye(4)
            f[0, 2] = f[1, 3] = dt
            fs.append(f)
            q1 = accel_m_s2**2 * np.array([[dt**3 / 3, dt**2 / 2], [dt**2 / 2, dt]])
            q = np.zeros((4, 4))
            q[np.ix_([0, 2], [0, 2])] = q1
            q[np.ix_([1, 3], [1, 3])] = q1
            xc = f @ xc
            pc = f @ pc @ f.T + q
        xp[i], pp[i] = xc, pc
        # measurements at this edge: the window anchor, and the velocity of the round
        # that starts here (it describes the motion right after this edge)
        meas = []
        if i in anchors:
            sg = max(float(ut.window_sigma_m[anchors[i]]), 1e-3)
            meas.append((h_pos, ut.xyz_m[i, :2], sg))
        if i < n - 1 and np.isfinite(ut.gn_rms_m_s[i]):
            sg = max(float(ut.gn_rms_m_s[i]), vel_floor_m_s)
            meas.append((h_vel, ut.velocity_m_s[i, :2], sg))
        for h, zv, sg in meas:
            s = h @ pc @ h.T + np.eye(2) * sg**2
            kg = pc @ h.T @ np.linalg.inv(s)
            xc = xc + kg @ (zv - h @ xc)
            pc = (np.eye(4) - kg @ h) @ pc
        x[i], p[i] = xc, pc
    xs = x.copy()
    ps = p.copy()
    for i in range(n - 2, -1, -1):
        f = fs[i]
        c = p[i] @ f.T @ np.linalg.inv(pp[i + 1])
        xs[i] = x[i] + c @ (xs[i + 1] - xp[i + 1])
        ps[i] = p[i] + c @ (ps[i + 1] - pp[i + 1]) @ c.T
    out = np.column_stack([xs[:, 0], xs[:, 1], ut.xyz_m[:, 2]])
    return out, np.sqrt(np.clip(ps[:, 0, 0] + ps[:, 1, 1], 0, None))


# ------------------------------------------------------------------ every tag
UNKNOWN_METHODS = {"paper": "tagoram-unknown", "rts": "tagorder-rts", "fit": "tagorder-fit"}


def track_unknown(bundle, *, method: str = "fit", options: dict | None = None,
                  progress=None):
    """§5 for every tag of a world-frame bundle (fixed antennas, tags moving).

    Parameters
    ----------
    bundle : Bundle
        poses.csv still (checked); ``search_region`` bounds where tags are when first
        read (its z is the tags' height).
    method : {'fit', 'rts', 'paper'}
        'paper': Tagoram's chain, selected window by window (``tagoram-unknown``);
        'rts': the chain through tagorder's Kalman/RTS smoother (``tagorder-rts``);
        'fit': tagorder's trajectory fit to the phases (:mod:`tagorder.track.fit`),
        started from the smoothed chain (``tagorder-fit``).
    options : dict, optional
        Keyword options of :func:`track_unknown_tag`.

    Returns
    -------
    Tracks
    """
    from tagorder.pipeline import search_region
    from tagorder.track.fit import fit_trajectory
    from tagorder.track.known import TagTrack, Tracks, fixed_antenna_reads

    if method not in UNKNOWN_METHODS:
        raise TagorderError(f"unknown-track method must be one of {sorted(UNKNOWN_METHODS)}, "
                            f"got {method!r}")
    work, ignored = fixed_antenna_reads(bundle)
    reads = work.reads
    region = search_region(work.survey, work.poses, reads.antenna_xyz_m)
    ants: dict[int, np.ndarray] = {}
    for port in np.unique(reads.antenna):
        i = int(np.flatnonzero(reads.antenna == port)[0])
        ants[int(port)] = reads.antenna_xyz_m[i].copy()
    ports = np.array(sorted(ants))
    amat = np.array([ants[int(p)] for p in ports])
    tags, unplaced = [], {}
    for tag in reads.by_tag():
        n_ant = len(np.unique(tag.reads.antenna))
        if len(tag) < 50 or n_ant < 2:
            unplaced[tag.epc] = (f"{len(tag)} reads from {n_ant} antennas (an unknown "
                                 "track needs >= 50 reads from >= 2 antennas)")
        else:
            ut = track_unknown_tag(tag, ants, region, **(options or {}))
            times = ut.time_s
            if method == "paper":
                xyz = ut.xyz_m
                w = np.searchsorted(ut.window_start_idx, np.arange(len(xyz)), "right") - 1
                sig = ut.window_sigma_m[np.clip(w, 0, None)]
            else:
                xyz, sig = smooth(ut)
                if method == "fit":
                    r = tag.reads.sorted_by_time()
                    times, pk, info = fit_trajectory(
                        TagReads(tag.epc, r), amat, np.searchsorted(ports, r.antenna),
                        ut.time_s, xyz[:, :2], float(np.mean(region[2])))
                    xyz = np.column_stack([pk, np.full(len(pk), np.mean(region[2]))])
                    sig = info["sigma_m"]
            s0 = np.array([sig[0], sig[0], 0.0]) / math.sqrt(2)
            tags.append(TagTrack(
                epc=tag.epc, t0_s=float(times[0]), start_m=xyz[0], start_sigma_m=s0,
                time_s=times, xyz_m=xyz, sigma_m=sig, n_reads=len(tag),
                info={"windows": len(ut.window_start_idx),
                      "dah_min": float(ut.window_score.min()),
                      "speed_median_m_s": float(np.median(np.hypot(
                          ut.velocity_m_s[:, 0], ut.velocity_m_s[:, 1])))}))
        if progress is not None:
            progress(1)
    return Tracks(method=UNKNOWN_METHODS[method], track={"kind": "unknown"}, tags=tags,
                  unplaced=unplaced,
                  notes=[f"{e}: not in the catalogue (ignored)" for e in ignored])
