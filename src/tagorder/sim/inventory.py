"""Who gets read when: frequency hopping, antenna multiplexing, Gen2 slotted ALOHA.

- The reader hops over the channels with a dwell of ``channel_dwell_s`` each, in a fresh
  pseudo-random permutation every cycle.
- It runs inventory rounds, switching antenna port after every round (round robin), so
  antennas are time-multiplexed.
- A tag takes part in a round when its forward power (direct path plus multipath, at the
  channel in use, evaluated every ``view_dt_s``) reaches ``tag_sensitivity_dbm``: the beam
  and the range decide which tags answer. (The multipath channel is evaluated only for
  tags within ``view_margin_db`` of the threshold, see :func:`view_grid`.)
- Round: frame of ``2**Q`` slots, ``Q = round(log2(n_in_view))``; every tag picks a slot
  uniformly; a slot with exactly one reply is a read (lost with probability
  ``read_miss_prob``, more for coupled tags); empty / single / collided slots take
  ``slot_empty_s`` / ``slot_success_s`` / ``slot_collision_s``. So the reader's total
  rate is about ``0.37 / (0.37 ts + 0.26 tc + 0.37 te)`` ~ 390 reads/s with the defaults,
  shared by all tags in view: more tags, fewer reads each.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from tagorder import C_M_S
from tagorder.sim.propagation import Environment, antenna_pattern, one_way_channel
from tagorder.sim.scene import Scene

MAX_PAIRS = 1 << 20  # (grid time x port x tag) pairs per chunk when finding tags in view



def hop_sequence(n_channels: int, dwell_s: float, duration_s: float,
                 rng: np.random.Generator) -> np.ndarray:
    """Channel index (into the channels in use) of each dwell, shape (n_dwells,)."""
    n_dwell = int(np.ceil(duration_s / dwell_s)) + 2
    cycles = int(np.ceil(n_dwell / n_channels))
    seq = np.concatenate([rng.permutation(n_channels) for _ in range(cycles)])
    return seq[:n_dwell]


def channel_at(time_s: np.ndarray, seq: np.ndarray, dwell_s: float) -> np.ndarray:
    """Index of the channel in use at each time."""
    k = np.clip((np.asarray(time_s) / dwell_s).astype(np.int64), 0, len(seq) - 1)
    return seq[k]


def link_gain_db(scene: Scene) -> float:
    """One-way gain besides the path: antenna + tag gains - losses, dB."""
    return scene.antenna_gain_dbi + scene.tag_gain_dbi - scene.link_loss_db


@dataclass(frozen=True, eq=False)
class ViewGrid:
    """Tags in view per (grid time, port), as CSR: row ``g * n_ports + k`` holds the tags
    in view of port index ``k`` during ``[g * dt, (g + 1) * dt)``."""

    dt_s: float
    n_ports: int
    indptr: np.ndarray
    indices: np.ndarray

    @property
    def n_grid(self) -> int:
        return (len(self.indptr) - 1) // self.n_ports

    def in_view(self, g: int, k: int) -> np.ndarray:
        r = min(g, self.n_grid - 1) * self.n_ports + k
        return self.indices[self.indptr[r]:self.indptr[r + 1]]


def _direct_power_dbm(scene: Scene, env: Environment, A: np.ndarray, bore: np.ndarray,
                      T: np.ndarray, lam4pi: np.ndarray) -> np.ndarray:
    """Forward power of the direct path alone (no coupling loss), dBm, shape (n,)."""
    v = T - A
    L = np.sqrt(np.einsum("ij,ij->i", v, v))
    F = antenna_pattern(v / L[:, None], bore, env.pattern_exponent, env.pattern_floor)
    return scene.tx_power_dbm + link_gain_db(scene) + 20 * np.log10(F * lam4pi / L)


def reach_x_m(scene: Scene, kin, env: Environment, tag_xyz_m: np.ndarray,
              freq_hz: np.ndarray) -> float:
    """How far along x (in the frame where the tags stand still) from an antenna a tag can
    still be in view: the largest ``|dx|`` at which any tag's (y, z) gives a direct-path
    power within ``view_margin_db`` of the sensitivity, plus 0.1 m; ``inf`` when the
    geometry is not a translation along x (turntable)."""
    if kin.kind == "turntable":
        return np.inf
    rng = np.random.default_rng(0)
    probe = tag_xyz_m[rng.choice(len(tag_xyz_m), min(len(tag_xyz_m), 64), replace=False)]
    dx = np.linspace(-15.0, 15.0, 1501)
    lam4pi = C_M_S / float(np.min(freq_hz)) / (4 * np.pi)
    reach = 0.0
    for k in range(len(scene.antenna_ports)):
        A, bore = kin.antenna_world(np.zeros(1), np.array([k]))
        A_tf = kin.antenna_tagframe(np.zeros(1), np.array([k]))[0]
        pts = np.repeat(probe, len(dx), axis=0)
        pts[:, 0] = A_tf[0] + np.tile(dx, len(probe))
        pts_w = pts - A_tf + A[0]  # same offsets from the antenna in the world frame
        p = _direct_power_dbm(scene, env, np.broadcast_to(A[0], pts.shape),
                              np.broadcast_to(bore[0], pts.shape), pts_w,
                              np.full(len(pts), lam4pi))
        ok = p >= scene.tag_sensitivity_dbm - scene.view_margin_db - 1.0
        if ok.any():
            reach = max(reach, float(np.max(np.abs(np.tile(dx, len(probe))[ok]))))
    return reach + 0.1


def view_grid(scene: Scene, kin, env: Environment, tag_xyz_m: np.ndarray,
              coupling: np.ndarray, freq_hz: np.ndarray, seq: np.ndarray, *,
              reach_m: float | None = None) -> ViewGrid:
    """Which tags can answer, per port, every ``view_dt_s`` (see module docstring).

    Tags whose direct-path power is more than ``view_margin_db`` above the sensitivity are
    in view, those more than that below are not; the multipath channel decides for the
    others. Only tags within :func:`reach_x_m` of the antennas along x are considered, so
    the cost grows with the tags near the path, not with all tags.

    Parameters
    ----------
    kin : tagorder.sim.motion.Kinematics
    tag_xyz_m : ndarray, shape (n_tags, 3)
        t = 0 positions (survey frame).
    coupling : ndarray, shape (n_tags,)
    freq_hz : ndarray, shape (n_ch,)
    seq : ndarray
        The hop sequence.
    reach_m : float, optional
        :func:`reach_x_m`, when the caller has it already (the live emulator calls this
        per time slice).
    """
    dt = scene.view_dt_s
    t_grid = np.arange(0.0, kin.duration_s, dt) + 0.5 * dt
    n_g, n_p, n_t = len(t_grid), len(scene.antenna_ports), len(tag_xyz_m)
    loss = scene.shadow_loss_db * coupling
    thresh = scene.tag_sensitivity_dbm
    margin = scene.view_margin_db
    reach = reach_x_m(scene, kin, env, tag_xyz_m, freq_hz) if reach_m is None else reach_m
    by_x = np.argsort(tag_xyz_m[:, 0], kind="stable")
    x_sorted = tag_xyz_m[by_x, 0]
    rows_g: list[np.ndarray] = []
    rows_k: list[np.ndarray] = []
    rows_tag: list[np.ndarray] = []
    a = 0
    while a < n_g:
        m = min(64, n_g - a)
        tg = t_grid[a:a + m]
        if np.isfinite(reach):
            xa = kin.antenna_tagframe(np.repeat(tg, n_p), np.tile(np.arange(n_p), m))[:, 0]
            i0, i1 = np.searchsorted(x_sorted, [xa.min() - reach, xa.max() + reach])
            near = by_x[i0:i1]
        else:
            near = np.arange(n_t)
        n_near = len(near)
        if n_near == 0:
            a += m
            continue
        if m * n_near > MAX_PAIRS and m > 1:  # keep memory bounded
            m = max(1, MAX_PAIRS // n_near)
            tg = tg[:m]
        f = freq_hz[channel_at(tg, seq, scene.channel_dwell_s)]
        lam4pi = C_M_S / f / (4 * np.pi)
        gg = np.repeat(np.arange(m), n_near)
        tt = np.tile(near, m)
        tags_w = kin.tags_world(tg[gg], tag_xyz_m[tt])  # (m * n_near, 3)
        for k in range(n_p):
            A, bore = kin.antenna_world(tg, np.full(m, k))
            p_dir = _direct_power_dbm(scene, env, A[gg], bore[gg], tags_w, lam4pi[gg])
            p_dir -= loss[tt]
            sure = p_dir >= thresh + margin
            cand = np.flatnonzero((p_dir >= thresh - margin) & ~sure)
            ok = np.flatnonzero(sure)
            if len(cand):
                gch, _, _ = one_way_channel(A[gg[cand]], bore[gg[cand]], tags_w[cand],
                                            f[gg[cand]], tg[gg[cand]], env)
                p = (scene.tx_power_dbm + link_gain_db(scene)
                     + 20 * np.log10(np.abs(gch) + 1e-30) - loss[tt[cand]])
                ok = np.concatenate([ok, cand[p >= thresh]])
            rows_g.append(a + gg[ok])
            rows_k.append(np.full(len(ok), k))
            rows_tag.append(tt[ok])
        a += m
    if rows_g:
        g_all = np.concatenate(rows_g)
        k_all = np.concatenate(rows_k)
        tag_all = np.concatenate(rows_tag)
    else:
        g_all = k_all = tag_all = np.zeros(0, dtype=np.int64)
    row = g_all * n_p + k_all
    order = np.lexsort((tag_all, row))
    counts = np.bincount(row, minlength=n_g * n_p)
    indptr = np.concatenate([[0], np.cumsum(counts)])
    return ViewGrid(dt, n_p, indptr, tag_all[order].astype(np.int64))


def run_inventory(scene: Scene, view: ViewGrid, duration_s: float, read_prob: np.ndarray,
                  rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Inventory rounds over the survey (see module docstring).

    Parameters
    ----------
    read_prob : ndarray, shape (n_tags,)
        Probability that a tag's singleton reply is decoded.

    Returns
    -------
    time_s : ndarray, shape (n_reads,)
        End of the slot in which each read was decoded.
    tag : ndarray, shape (n_reads,), int
    port_idx : ndarray, shape (n_reads,), int
        Index into ``scene.antenna_ports``.
    """
    ts, tc, te = scene.slot_success_s, scene.slot_collision_s, scene.slot_empty_s
    overhead = scene.round_overhead_s
    n_p = view.n_ports
    out_t: list[np.ndarray] = []
    out_tag: list[np.ndarray] = []
    out_k: list[np.ndarray] = []
    t = 0.0
    k = 0
    while t < duration_s:
        g = int(t / view.dt_s)
        tags = view.in_view(g, k)
        n = len(tags)
        if n == 0:
            if all(len(view.in_view(g, j)) == 0 for j in range(n_p)):
                t = max(t + overhead + te, (g + 1) * view.dt_s)  # nothing in view: idle
            else:
                t += overhead + te
            k = (k + 1) % n_p
            continue
        q = min(15, max(0, int(round(np.log2(n)))))
        frame = 1 << q
        slots = rng.integers(0, frame, n)
        counts = np.bincount(slots, minlength=frame)
        dur = np.where(counts == 0, te, np.where(counts == 1, ts, tc))
        ends = t + overhead + np.cumsum(dur)
        single = counts[slots] == 1
        decoded = single & (rng.random(n) < read_prob[tags])
        out_t.append(ends[slots[decoded]])
        out_tag.append(tags[decoded])
        out_k.append(np.full(int(decoded.sum()), k))
        t = float(ends[-1])
        k = (k + 1) % n_p
    if not out_t:
        z = np.zeros(0, dtype=np.int64)
        return np.zeros(0), z, z.copy()
    time_s = np.concatenate(out_t)
    keep = time_s < duration_s
    return (time_s[keep], np.concatenate(out_tag)[keep].astype(np.int64),
            np.concatenate(out_k)[keep].astype(np.int64))
