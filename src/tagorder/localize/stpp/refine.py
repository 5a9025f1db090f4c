"""Channel offsets refined on STPP's reference profile (for hopping readers, sparse reads).

STPP reads one channel (§4.1); a hopping reader adds an unknown offset per channel, which
:func:`~tagorder.localize.stpp.channels.channel_offsets` estimates from the phase steps
where a tag's consecutive reads change channel. That needs several reads of a tag per
channel dwell, to tell the offset step from the phase the tag's motion adds between two
reads. With a fast cart (STPP's 0.3 m/s) or a low read rate a tag is read about once per
dwell: each step then also holds up to ~1 rad of motion, the offsets come out wrong by
0.5–1 rad, and the stitched profile is too noisy for the nadir to be found to a few cm
(measured: 37 % exact order at 8–12 cm spacing where every hologram method is exact).

Once a first pass has found each tag's V-zone, the motion between reads is known: it is
STPP's reference profile (§2.2), ``φ(s) = k·sqrt(D² + (s − x_g)²)`` with ``k = 4π/λ``, D
the reference's perpendicular distance and ``x_g`` the tag's first-pass nadir on the
antenna's path. Within the V-zone core of every tag g of one antenna the reads then give

``θ_i − φ(s_i) = μ_g + o_ch(i) + ε_i   (mod 2π)``

(eq. 1's offset μ per tag, the channel's offset o per channel), an angular
synchronisation over tags and channels solved by alternating circular means (no
unwrapping, no need for consecutive reads). The channel offsets are common to all tags
(the reader's frequency response), so every tag's V-zone measures them, however few reads
it has per dwell. Tags whose reads do not fit the reference (a wrong first-pass V-zone)
have a short resultant and are weighed by its square. STPP then runs again on the profiles
stitched with the refined offsets.
"""

from __future__ import annotations

import numba as nb
import numpy as np

from tagorder import C_M_S

TWO_PI = 2.0 * np.pi


def refine_offsets(
    windows: list[tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]],
    offsets: dict[float, float],
    *,
    distance_m: float,
    phase_scale: float = 1.0,
    iterations: int = 20,
    min_reads: int = 4,
) -> tuple[dict[float, float], dict[str, float]]:
    """Refine one antenna's channel offsets against the reference profile (module doc).

    Parameters
    ----------
    windows : list of (s, theta, channel, freq)
        Per tag, the reads of its V-zone core: ``s`` (shape (n,), m) the antenna's path
        coordinate relative to the tag's nadir, ``theta`` (rad) the phase as read (``2θ``
        in half-wave mode), ``channel`` its label (frequency in kHz), ``freq`` (Hz).
    offsets : dict
        Current offset per channel label (rad); reads of other labels are not used.
    distance_m : float
        D of the reference profile.
    phase_scale : float
        2 in half-wave mode (``k = 8π/λ``).
    iterations : int
        Alternations of the tag and channel circular means.
    min_reads : int
        Tags with fewer reads in their core are left out.

    Returns
    -------
    offsets : dict
        Refined offsets relative to the busiest channel (labels no window reads keep
        their value relative to it).
    info : dict
        ``tags``, ``reads``, ``coherence_before`` and ``coherence_after`` (weighted mean
        resultant of the tags' residuals with the old and the new offsets).
    """
    labels = sorted(offsets)
    col = {lab: i for i, lab in enumerate(labels)}
    rs, cs, gs = [], [], []
    g = 0
    for s, th, ch, f in windows:
        known = np.array([c in col for c in ch.tolist()], dtype=bool)
        if known.sum() < min_reads:
            continue
        k = 2.0 * TWO_PI * phase_scale * f[known] / C_M_S
        rs.append(th[known] - k * np.sqrt(distance_m ** 2 + s[known] ** 2))
        cs.append(np.array([col[c] for c in ch[known].tolist()], dtype=np.int64))
        gs.append(np.full(int(known.sum()), g, dtype=np.int64))
        g += 1
    info = {"tags": float(g), "reads": 0.0, "coherence_before": float("nan"),
            "coherence_after": float("nan")}
    if g < 2:
        return dict(offsets), info
    z = np.exp(1j * np.concatenate(rs))
    cidx = np.concatenate(cs)
    gidx = np.concatenate(gs)
    info["reads"] = float(len(z))
    n_ch = len(labels)
    o = np.exp(1j * np.array([offsets[lab] for lab in labels]))

    def tag_means(o: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        m = np.bincount(gidx, (z * np.conj(o[cidx])).real, g) + 1j * np.bincount(
            gidx, (z * np.conj(o[cidx])).imag, g)
        cnt = np.bincount(gidx, minlength=g)
        res = np.abs(m) / cnt
        return m / np.maximum(np.abs(m), 1e-12), res

    mu, coh = tag_means(o)
    info["coherence_before"] = float(np.sum(coh ** 3) / np.sum(coh ** 2))
    for _ in range(iterations):
        w = (coh ** 2)[gidx]
        q = w * z * np.conj(mu[gidx])
        oc = np.bincount(cidx, q.real, n_ch) + 1j * np.bincount(cidx, q.imag, n_ch)
        seen = np.abs(oc) > 1e-12
        o = np.where(seen, oc / np.where(seen, np.abs(oc), 1.0), o)
        mu, coh = tag_means(o)
    info["coherence_after"] = float(np.sum(coh ** 3) / np.sum(coh ** 2))
    root = int(np.argmax(np.bincount(cidx, minlength=n_ch)))
    rel = np.angle(o * np.conj(o[root]))
    return {lab: float(rel[i]) for i, lab in enumerate(labels)}, info


def core_windows(
    tags: list,
    nadirs: dict[str, list[tuple[object, dict[str, float]]]],
    half_m: dict[int, float],
    speed_m_s: dict[int, float],
    *,
    half_wave: bool,
    moving: bool,
) -> dict[int, list[tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]]]:
    """Per antenna, the :func:`refine_offsets` windows of every tag with a V-zone: the
    reads (as read, all channels) within ``half_m[antenna]`` of the nadir along the path
    (``time · speed`` when the antenna does not move), in time order."""
    out: dict[int, list[tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]]] = {}
    by_epc = {t.epc: t for t in tags}
    for epc, pairs in nadirs.items():
        tag = by_epc.get(epc)
        if tag is None:
            continue
        r = tag.reads
        xyz = r.antenna_xyz_m
        for prof, est in pairs:
            ant = int(prof.antenna)
            m = np.flatnonzero(r.antenna == ant)
            m = m[np.argsort(r.time_s[m], kind="stable")]
            if moving:
                s = xyz[m, 0] - est["path_m"]
            else:
                s = (r.time_s[m] - est["time_s"]) * speed_m_s[ant]
            k = np.abs(s) <= half_m[ant]
            if k.sum() < 3:
                continue
            m, s = m[k], s[k]
            th = np.mod(r.phase_rad[m] * (2.0 if half_wave else 1.0), TWO_PI)
            f = r.frequency_hz[m]
            out.setdefault(ant, []).append((s, th, np.round(f / 1e3), f))
    return out


def reference_coherence(
    profile: object, t_nadir_s: np.ndarray, *, distance_m: float, speed_m_s: float,
    wavelength_m: float, phase_scale: float, half_m: float, moving: bool,
) -> np.ndarray:
    """How well the reference profile laid at each candidate nadir explains the reads.

    For a nadir at time ``t`` (path ``x = s(t)``) the reference (§2.2) predicts
    ``φ_i = k·sqrt(D² + (s_i − x)²)`` for every read within ``half_m`` of ``x`` along the
    path (``s = t·v`` when the antenna does not move); the measured profile differs from
    it by the tag's offset μ alone (eq. 1). Returns the resultant length
    ``|mean e^{j(θ_i − φ_i)}|`` per candidate, in [0, 1] (0 with fewer than 4 reads):
    near 1 when the candidate is the tag's V-zone, low for a stretch of profile that DTW
    matched to the reference but that does not have the reference's shape around it.
    """
    t = np.asarray(profile.time_s, dtype=np.float64)
    s_all = np.asarray(profile.path_m, dtype=np.float64) if moving else t * speed_m_s
    tn = np.atleast_1d(np.asarray(t_nadir_s, dtype=np.float64))
    x = np.interp(tn, t, s_all) if moving else tn * speed_m_s
    return path_coherence(profile, x, distance_m=distance_m, speed_m_s=speed_m_s,
                          wavelength_m=wavelength_m, phase_scale=phase_scale, half_m=half_m,
                          moving=moving)


def path_coherence(
    profile: object, x_m: np.ndarray, *, distance_m: float, speed_m_s: float,
    wavelength_m: float, phase_scale: float, half_m: float, moving: bool,
) -> np.ndarray:
    """:func:`reference_coherence` for nadirs given as path coordinates ``x_m`` (m; for an
    antenna that does not move, ``time · speed``)."""
    t = np.asarray(profile.time_s, dtype=np.float64)
    th = np.asarray(profile.phase_rad, dtype=np.float64)
    s_all = np.asarray(profile.path_m, dtype=np.float64) if moving else t * speed_m_s
    k = 2.0 * TWO_PI * phase_scale / wavelength_m
    x = np.atleast_1d(np.asarray(x_m, dtype=np.float64))
    order = np.argsort(s_all, kind="stable")
    return _coherence_nb(np.ascontiguousarray(s_all[order]), np.ascontiguousarray(th[order]),
                         np.ascontiguousarray(x), float(k), float(distance_m), float(half_m))


@nb.njit(cache=True)
def _coherence_nb(s: np.ndarray, th: np.ndarray, x: np.ndarray, k: float, d: float,
                  half: float) -> np.ndarray:
    """Resultant of ``e^{j(θ − k·sqrt(d² + (s − x)²))}`` over ``|s − x| ≤ half`` for each
    x; ``s`` sorted ascending."""
    out = np.zeros(x.shape[0])
    d2 = d * d
    for j in range(x.shape[0]):
        i0 = np.searchsorted(s, x[j] - half)
        i1 = np.searchsorted(s, x[j] + half, side="right")
        if i1 - i0 < 4:
            continue
        re = 0.0
        im = 0.0
        for i in range(i0, i1):
            u = s[i] - x[j]
            a = th[i] - k * np.sqrt(d2 + u * u)
            re += np.cos(a)
            im += np.sin(a)
        out[j] = np.sqrt(re * re + im * im) / (i1 - i0)
    return out


def reference_scan(
    profile: object, *, distance_m: float, speed_m_s: float, wavelength_m: float,
    phase_scale: float, half_m: float, moving: bool, step_m: float = 0.01,
) -> tuple[float, float]:
    """The nadir where the reference profile laid along the path fits the reads best.

    :func:`reference_coherence` on a ``step_m`` grid over the path the profile covers (on
    at most ~256 of its reads; the coherence's main lobe is ~``λD/(2·half_m)`` wide,
    about 9 cm at 1 m), refined around its best node by golden-section search to 1 mm
    on every read. Returns the nadir's
    time (s) and the coherence there. The reference is laid on the path as the poses
    measured it, so no time warping is needed; DTW's warping (§3.1) is what absorbs an
    unknown speed, and it needs a profile dense enough to show its V shape.
    """
    t = np.asarray(profile.time_s, dtype=np.float64)
    s = np.asarray(profile.path_m, dtype=np.float64) if moving else t * speed_m_s
    order = np.argsort(s, kind="stable")
    s_sorted, t_sorted = s[order], t[order]
    lo, hi = float(s.min()), float(s.max())
    if hi - lo < step_m:
        return float(np.median(t)), 0.0
    grid = np.arange(lo, hi + step_m / 2, step_m)

    def to_time(x: np.ndarray) -> np.ndarray:
        return np.interp(x, s_sorted, t_sorted) if moving else x / speed_m_s

    k = 2.0 * TWO_PI * phase_scale / wavelength_m
    th_sorted = np.asarray(profile.phase_rad, dtype=np.float64)[order]
    every = max(1, len(s) // 128)  # the coarse grid on at most ~128 reads

    def coh(x: np.ndarray, step: int = 1) -> np.ndarray:
        return _coherence_nb(np.ascontiguousarray(s_sorted[::step]),
                             np.ascontiguousarray(th_sorted[::step]),
                             np.ascontiguousarray(x, dtype=np.float64), float(k),
                             float(distance_m), float(half_m))

    c = coh(grid, every)
    j = int(np.argmax(c))
    a, b = grid[max(j - 1, 0)], grid[min(j + 1, len(grid) - 1)]
    g = 0.5 * (np.sqrt(5.0) - 1.0)
    x1, x2 = b - g * (b - a), a + g * (b - a)
    f1, f2 = coh(np.array([x1, x2]))
    while b - a > 1e-3:
        if f1 >= f2:
            b, x2, f2 = x2, x1, f1
            x1 = b - g * (b - a)
            f1 = float(coh(np.array([x1]))[0])
        else:
            a, x1, f1 = x1, x2, f2
            x2 = a + g * (b - a)
            f2 = float(coh(np.array([x2]))[0])
    x = 0.5 * (a + b)
    best = float(coh(np.array([x]))[0])
    node = float(coh(grid[j:j + 1])[0])
    if best < node:
        x, best = float(grid[j]), node
    return float(to_time(np.array([x]))[0]), best
