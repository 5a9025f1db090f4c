"""Channel offsets and the π ambiguity: what stands between a reader's phases and STPP's
single-channel phase profile (§2.1 eq. 1: ``θ = (4π·l/λ + μ) mod 2π``).

STPP reads on one channel. A hopping reader adds an unknown offset per channel (the
reader's and the tag's frequency response: μ of eq. 1 depends on the frequency). Where the
reader changes channel between two consecutive reads of a tag, the phase step measures the
difference of the two channels' offsets; the offsets are the *angular synchronisation* of
all such measurements (leading eigenvector of the weighted Hermitian matrix of
``e^{j·step}``, refined by power sweeps). The offsets are mostly the reader's, common to
all tags, so :func:`channel_offsets` pools the steps of every tag of an antenna;
:func:`stitch_channels` does the same from one profile's own reads. The small change of
``4πl/λ`` with frequency (0.4 % across the China band) is ignored.

Some readers report θ or θ + π at random (Impinj); :func:`pi_flip_fraction` detects it.
"""

from __future__ import annotations

import numba as nb
import numpy as np

from tagorder.model import TagReads

TWO_PI = 2.0 * np.pi


def wrap_pi(x: np.ndarray) -> np.ndarray:
    """Wrap to (-π, π]."""
    return np.angle(np.exp(1j * np.asarray(x)))


def median_gap(time_s: np.ndarray) -> float:
    dt = np.diff(time_s)
    pos = dt[dt > 0]
    return float(np.median(pos)) if len(pos) else 1.0


@nb.njit(cache=True)
def _unwrap_run(th: np.ndarray, i0: int, i1: int) -> np.ndarray:
    u = np.empty(i1 - i0)
    u[0] = th[i0]
    for i in range(i0 + 1, i1):
        d = th[i] - th[i - 1]
        d -= TWO_PI * np.floor((d + np.pi) / TWO_PI)
        u[i - i0] = u[i - i0 - 1] + d
    return u


@nb.njit(cache=True)
def _edges_nb(t: np.ndarray, th: np.ndarray, code: np.ndarray, max_gap_s: float,
              edge_reads: int):
    n = t.shape[0]
    starts = np.empty(n + 1, dtype=np.int64)
    ns = 0
    starts[ns] = 0
    ns += 1
    for i in range(1, n):
        if code[i] != code[i - 1] or t[i] - t[i - 1] > max_gap_s:
            starts[ns] = i
            ns += 1
    starts[ns] = n
    ea = np.empty(ns, dtype=np.int64)
    eb = np.empty(ns, dtype=np.int64)
    ed = np.empty(ns)
    ew = np.empty(ns)
    m = 0
    for r in range(ns - 1):
        a0 = starts[r]
        a1 = starts[r + 1]
        b0 = a1
        b1 = starts[r + 2] if r + 2 <= ns else n
        if b0 >= n:
            break
        ca = code[a0]
        cb = code[b0]
        gap = t[b0] - t[a1 - 1]
        if ca == cb or gap > max_gap_s:
            continue
        ia0 = max(a0, a1 - edge_reads)
        ib1 = min(b1, b0 + edge_reads)
        ua = _unwrap_run(th, ia0, a1)
        ub = _unwrap_run(th, b0, ib1)
        shift = TWO_PI * np.round((ub[0] - ua[ua.shape[0] - 1]) / TWO_PI)
        tm = 0.5 * (t[a1 - 1] + t[b0])
        na = ua.shape[0]
        nb_ = ub.shape[0]
        ta = 0.0
        xa = 0.0
        for i in range(na):
            ta += t[ia0 + i] - tm
            xa += ua[i]
        ta /= na
        xa /= na
        tb = 0.0
        xb = 0.0
        for i in range(nb_):
            tb += t[b0 + i] - tm
            xb += ub[i] - shift
        tb /= nb_
        xb /= nb_
        num = 0.0
        den = 0.0
        for i in range(na):
            dtau = t[ia0 + i] - tm - ta
            num += dtau * (ua[i] - xa)
            den += dtau * dtau
        for i in range(nb_):
            dtau = t[b0 + i] - tm - tb
            num += dtau * (ub[i] - shift - xb)
            den += dtau * dtau
        slope = num / den if den > 1e-18 else 0.0
        ea[m] = ca
        eb[m] = cb
        ed[m] = (xb - slope * tb) - (xa - slope * ta)
        ew[m] = na * nb_ / (na + nb_) / (1.0 + gap / max_gap_s)
        m += 1
    return ea[:m], eb[:m], ed[:m], ew[:m]


def channel_edges(time_s: np.ndarray, phase_rad: np.ndarray, code: np.ndarray, *,
                  max_gap_s: float, edge_reads: int = 4
                  ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Offset-difference measurements of one time-ordered profile.

    The reads fall into *dwells* (runs of consecutive reads on one channel). Where dwell A
    (channel ``a``) is followed within ``max_gap_s`` by dwell B (channel ``b``), the last
    ``edge_reads`` reads of A and the first of B are unwrapped and fitted with one common
    slope and two intercepts (closed-form least squares); the intercept difference measures
    ``o_b − o_a``.

    Returns
    -------
    a, b : ndarray of int
        Channel codes of each measurement.
    d : ndarray
        Measured ``o_b − o_a`` (rad, not wrapped).
    w : ndarray
        Weights (more reads and shorter gaps weigh more).
    """
    if len(time_s) < 2:
        e = np.zeros(0, dtype=np.int64)
        return e, e.copy(), np.zeros(0), np.zeros(0)
    return _edges_nb(np.ascontiguousarray(time_s, dtype=np.float64),
                     np.ascontiguousarray(phase_rad, dtype=np.float64),
                     np.ascontiguousarray(code, dtype=np.int64), float(max_gap_s),
                     int(edge_reads))


def synchronise(k: int, a: np.ndarray, b: np.ndarray, d: np.ndarray, w: np.ndarray,
                root: int) -> np.ndarray:
    """Offsets of ``k`` channels from measurements ``d ≈ o_b − o_a`` (relative to
    ``root``); NaN for channels no measurement links to ``root``."""
    off = np.full(k, np.nan)
    off[root] = 0.0
    if len(a) == 0:
        return off
    H = np.zeros((k, k), dtype=np.complex128)
    np.add.at(H, (b, a), w * np.exp(1j * d))
    np.add.at(H, (a, b), w * np.exp(-1j * d))
    linked = _component(k, a, b, root)
    _, vecs = np.linalg.eigh(H)
    z = _unit(vecs[:, -1])
    for _ in range(10):
        z = _unit(H @ z, z)
    off = np.angle(z * np.conj(z[root]))
    off[~linked] = np.nan
    return off


def stitch_channels(time_s: np.ndarray, phase_rad: np.ndarray, channel: np.ndarray,
                    *, max_gap_s: float | None = None, edge_reads: int = 4
                    ) -> tuple[np.ndarray, np.ndarray]:
    """Remove per-channel phase offsets from one profile so that it reads as one channel
    (see the module docstring; ``max_gap_s`` defaults to 4 median read intervals).

    Parameters
    ----------
    time_s, phase_rad : ndarray, shape (n,)
        Time-ordered reads.
    channel : ndarray, shape (n,)
        A channel label per read (e.g. its frequency).

    Returns
    -------
    phase : ndarray, shape (n,)
        Corrected phase in [0, 2π); NaN for reads of channels that could not be linked to
        the busiest channel.
    offsets : ndarray, shape (n_channels,)
        Estimated offset per label (sorted labels; 0 for the busiest), NaN where unlinked.
    """
    t = np.asarray(time_s, dtype=np.float64)
    th = np.asarray(phase_rad, dtype=np.float64)
    labels, code = np.unique(np.asarray(channel), return_inverse=True)
    k = len(labels)
    if k == 1:
        return th.copy(), np.zeros(1)
    gap = 4.0 * median_gap(t) if max_gap_s is None else max_gap_s
    a, b, d, w = channel_edges(t, th, code, max_gap_s=gap, edge_reads=edge_reads)
    busiest = int(np.bincount(code, minlength=k).argmax())
    off = synchronise(k, a, b, d, w, busiest)
    return np.mod(th - off[code], TWO_PI), off


def channel_offsets(tags: list[TagReads], *, half_wave: bool = False, edge_reads: int = 4
                    ) -> dict[int, dict[float, float]]:
    """Per antenna, the offset of every channel (frequency in kHz) relative to the busiest,
    from the channel changes of all tags pooled; antennas read on one channel are left out.
    ``half_wave``: offsets of ``2θ`` (see :func:`tagorder.localize.stpp.phase_profiles`).
    """
    per_ant: dict[int, list[tuple[np.ndarray, np.ndarray, np.ndarray]]] = {}
    for tag in tags:
        r = tag.reads
        if len(r) < 2:
            continue
        for ant in np.unique(r.antenna):
            m = np.flatnonzero(r.antenna == ant)
            m = m[np.argsort(r.time_s[m], kind="stable")]
            per_ant.setdefault(int(ant), []).append(
                (r.time_s[m], np.mod(r.phase_rad[m] * (2.0 if half_wave else 1.0), TWO_PI),
                 np.round(r.frequency_hz[m] / 1e3)))
    out: dict[int, dict[float, float]] = {}
    for ant, profs in per_ant.items():
        labels = np.unique(np.concatenate([f for _, _, f in profs]))
        if len(labels) < 2:
            continue
        counts = np.zeros(len(labels))
        gap = 4.0 * float(np.median([median_gap(t) for t, _, _ in profs]))
        A, B, D, W = [], [], [], []
        for t, th, f in profs:
            code = np.searchsorted(labels, f)
            counts += np.bincount(code, minlength=len(labels))
            a, b, d, w = channel_edges(t, th, code, max_gap_s=gap, edge_reads=edge_reads)
            A.append(a)
            B.append(b)
            D.append(d)
            W.append(w)
        off = synchronise(len(labels), np.concatenate(A), np.concatenate(B),
                          np.concatenate(D), np.concatenate(W), int(np.argmax(counts)))
        out[ant] = {float(lab): float(o) for lab, o in zip(labels, off, strict=True)
                    if np.isfinite(o)}
    return out


def apply_offsets(phase_rad: np.ndarray, channel_khz: np.ndarray,
                  offsets: dict[float, float]) -> np.ndarray:
    """``(θ − o_channel) mod 2π``; NaN for channels without an offset."""
    o = np.array([offsets.get(float(c), np.nan) for c in channel_khz])
    return np.mod(phase_rad - o, TWO_PI)


def _unit(z: np.ndarray, fallback: np.ndarray | None = None) -> np.ndarray:
    mag = np.abs(z)
    ok = mag > 1e-12
    base = np.ones_like(z) if fallback is None else fallback
    return np.where(ok, z / np.where(ok, mag, 1.0), base)


def _component(k: int, a: np.ndarray, b: np.ndarray, root: int) -> np.ndarray:
    """Which of ``k`` nodes are connected to ``root`` by the edges ``a[i] - b[i]``."""
    adj: list[set[int]] = [set() for _ in range(k)]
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


def pi_flip_fraction(tags: list[TagReads], *, max_pairs: int = 4000) -> float:
    """Fraction of consecutive reads (same tag, antenna and channel, under 0.1 s apart) whose
    phases differ by more than π/2: about 0.5 when the reader reports θ or θ + π at random
    (Impinj), near 0 otherwise (the phase moves far less than π/2 between two reads)."""
    hits = 0
    total = 0
    for tag in tags:
        r = tag.reads
        if len(r) < 2:
            continue
        key = r.antenna.astype(np.int64) * 1_000_003 + np.round(r.frequency_hz / 1e3).astype(
            np.int64)
        order = np.lexsort((r.time_s, key))
        k = key[order]
        t = r.time_s[order]
        th = r.phase_rad[order]
        same = (k[1:] == k[:-1]) & (np.diff(t) < 0.1)
        d = np.abs(wrap_pi(np.diff(th)))[same]
        hits += int(np.sum(d > np.pi / 2))
        total += len(d)
        if total >= max_pairs:
            break
    return hits / total if total else 0.0
