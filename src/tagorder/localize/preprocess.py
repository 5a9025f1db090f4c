"""Preprocessing shared by the hologram methods.

* virtual antennas: a tag's reads binned per (antenna port, channel, position bin along
  the antenna's path); stop-and-go stops fall into single bins, continuous motion into
  bins of ``bin_m``;
* circular means of repeated reads in a bin (mean of e^{jθ}, never the arithmetic mean);
* the π ambiguity (Impinj readers may report θ or θ+π): detected from the bins'
  resultants of e^{jθ} vs e^{j2θ}, and handled by working with 2θ (and 2·k);
* per-(antenna, channel) offsets: every virtual antenna carries its row, so kernels can
  cancel each row's unknown offset before channels are combined.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numba as nb
import numpy as np

from tagorder import C_M_S
from tagorder.localize.hologram.engine import Combine, Problem
from tagorder.model import TagReads


@dataclass(frozen=True, eq=False)
class VirtualArray:
    """A tag's virtual antennas, sorted by row (antenna, channel) then path position.

    Attributes
    ----------
    xyz_m : ndarray, shape (K, 3)
        Mean antenna position of the reads in each bin.
    freq_hz : ndarray, shape (K,)
    phasor : ndarray, shape (K,), complex
        Mean of e^{j·mult·θ} over the bin's reads (|phasor| ≤ 1 is the resultant length).
    count : ndarray, shape (K,), int
        Reads in the bin.
    row : ndarray, shape (K,), int
        Row id: one per (antenna port, channel).
    row_start : ndarray, shape (R + 1,)
    row_antenna : ndarray, shape (R,)
    row_freq_hz : ndarray, shape (R,)
    location : ndarray, shape (K,), int
        Reader location id (per antenna, a path bin of ``location_m`` spanning every
        channel), for MobiTagbot's per-location entropy.
    path_m : ndarray, shape (K,)
        Mean path coordinate (distance travelled by that antenna) of the bin.
    mult : int
        1, or 2 when the π ambiguity is handled by doubling phases.
    rssi_dbm : ndarray, shape (K,)
        Mean reported RSSI of the bin's reads, NaN where none was reported.
    pi_stats : (float, float, float) or None
        The π detector's statistics of the tag's reads (R(e^{jΔ}), R(e^{j2Δ}), share of
        |Δ| > π/2 over close consecutive reads of a row: :func:`detect_pi_ambiguity`),
        where it was asked to detect and had enough pairs; else None.
    """

    xyz_m: np.ndarray
    freq_hz: np.ndarray
    phasor: np.ndarray
    count: np.ndarray
    row: np.ndarray
    row_start: np.ndarray
    row_antenna: np.ndarray
    row_freq_hz: np.ndarray
    location: np.ndarray
    path_m: np.ndarray
    mult: int
    rssi_dbm: np.ndarray | None = None
    pi_stats: tuple[float, float, float] | None = None

    def __len__(self) -> int:
        return len(self.freq_hz)

    def problem(self, combine: Combine, weight: np.ndarray | None = None, *,
                sigma_rad: float = 0.1, robust_reference: bool = True) -> Problem:
        """The engine problem for these virtual antennas."""
        w = np.ones(len(self)) if weight is None else np.asarray(weight, dtype=np.float64)
        return Problem(
            ant_xyz_m=np.ascontiguousarray(self.xyz_m),
            k_rad_m=np.ascontiguousarray(self.mult * 4.0 * np.pi * self.freq_hz / C_M_S),
            theta_rad=np.ascontiguousarray(np.angle(self.phasor)),
            weight=np.ascontiguousarray(w),
            row_start=np.ascontiguousarray(self.row_start, dtype=np.int64),
            combine=combine,
            sigma_rad=sigma_rad * self.mult,
            robust_reference=robust_reference,
        )


def path_coordinate(xyz_m: np.ndarray, antenna: np.ndarray) -> np.ndarray:
    """Distance travelled by each read's antenna since its first read (time-ordered)."""
    ant = np.ascontiguousarray(antenna, dtype=np.int64)
    return _path_coordinate(np.ascontiguousarray(xyz_m, dtype=np.float64), ant)


@nb.njit(cache=True, nogil=True)
def _path_coordinate(xyz, ant):  # pragma: no cover - compiled
    """Per antenna, the running sum of the distances between its consecutive reads (the
    same sums, in the same order, as numpy's norm of the differences and cumsum)."""
    n = len(ant)
    s = np.zeros(n)
    done = np.zeros(n, dtype=np.bool_)
    for i0 in range(n):
        if done[i0]:
            continue
        a = ant[i0]
        last = i0
        total = 0.0
        done[i0] = True
        for i in range(i0 + 1, n):
            if ant[i] == a:
                dx = xyz[i, 0] - xyz[last, 0]
                dy = xyz[i, 1] - xyz[last, 1]
                dz = xyz[i, 2] - xyz[last, 2]
                total += math.sqrt(dx * dx + dy * dy + dz * dz)
                s[i] = total
                done[i] = True
                last = i
    return s


@nb.njit(cache=True, nogil=True)
def _unique_sorted(x, order):  # pragma: no cover - compiled
    """``np.unique(x, return_inverse=True)`` given ``order``, the stable argsort of ``x``:
    sorted distinct values and each element's index among them."""
    n = len(x)
    inv = np.empty(n, dtype=np.int64)
    m = -1
    for r in range(n):
        if r == 0 or x[order[r]] != x[order[r - 1]]:
            m += 1
        inv[order[r]] = m
    uniq = np.empty(m + 1, dtype=x.dtype)
    for i in range(n):
        uniq[inv[i]] = x[i]
    return uniq, inv


@nb.njit(cache=True, nogil=True)
def _bin_sums(key, order, cos, sin, xyz, s, rssi):  # pragma: no cover - compiled
    """The bins of ``key`` (``order``: its stable argsort; sorted distinct keys, read
    counts) and per bin the sums of
    cos, sin, x, y, z, path, RSSI count and RSSI (finite ones), shape (8, M): what
    ``np.unique`` and ``np.bincount`` gave, summed in the reads' order as bincount does."""
    n = len(key)
    inv = np.empty(n, dtype=np.int64)
    m = 0
    for r in range(n):
        if r > 0 and key[order[r]] != key[order[r - 1]]:
            m += 1
        inv[order[r]] = m
    m = m + 1 if n else 0
    uniq = np.empty(m, dtype=key.dtype)
    cnt = np.zeros(m, dtype=np.int64)
    sums = np.zeros((8, m))
    for i in range(n):
        b = inv[i]
        uniq[b] = key[i]
        cnt[b] += 1
        sums[0, b] += cos[i]
        sums[1, b] += sin[i]
        sums[2, b] += xyz[i, 0]
        sums[3, b] += xyz[i, 1]
        sums[4, b] += xyz[i, 2]
        sums[5, b] += s[i]
        if np.isfinite(rssi[i]):
            sums[6, b] += 1.0
            sums[7, b] += rssi[i]
    return uniq, cnt, sums


PI_MAX_STEP_M = 0.03
PI_REACH_M = 0.05
PI_MIN_PAIRS = 8
""":func:`detect_pi_ambiguity`'s defaults (:func:`virtual_array` detects with them)."""


def detect_pi_ambiguity(phase_rad: np.ndarray, row: np.ndarray, path_m: np.ndarray, *,
                        max_step_m: float = PI_MAX_STEP_M, reach_m: float = PI_REACH_M,
                        min_pairs: int = PI_MIN_PAIRS, max_wide: float = 0.2) -> bool:
    """True when consecutive reads of one row (antenna, channel) that are close along the
    path disagree by π far more often than noise and motion explain.

    For those pairs' phase differences Δ, π flips drive the resultant of e^{jΔ} towards 0
    and leave that of e^{j2Δ} near 1, and put |Δ| beyond π/2 for a share ``2p(1 − p)`` of
    the pairs (0.42 when a reader flips 30 % of reads): declared when
    R(e^{jΔ}) < 0.7·R(e^{j2Δ}) or more than ``max_wide`` of the pairs have |Δ| > π/2 (the
    share has the power with few pairs: measured per tag with 8–30 pairs, 96 % of tags
    with 30–50 % flips found and 1 of 65 without flips declared, against 74 % for the
    resultant test alone).
    The pairs are those under ``max_step_m`` apart, or, where fewer than ``min_pairs``
    are, the ``min_pairs`` closest under ``reach_m``: the motion between two reads adds at
    most ``4π/λ·Δs·sin(35°)`` to Δ inside the beam (0.7 rad at 3 cm, 1.1 rad at 5 cm), which
    lowers R(e^{j2Δ}) faster than R(e^{jΔ}), so the test stays on the safe side (a fast
    cart or a low read rate leaves few pairs under 1 cm, the threshold this used to have).
    """
    got = pi_statistics(phase_rad, row, path_m, max_step_m=max_step_m, reach_m=reach_m,
                        min_pairs=min_pairs)
    return _pi_declared(got, max_wide)


def pi_statistics(phase_rad: np.ndarray, row: np.ndarray, path_m: np.ndarray, *,
                  max_step_m: float = PI_MAX_STEP_M, reach_m: float = PI_REACH_M,
                  min_pairs: int = PI_MIN_PAIRS) -> tuple[float, float, float]:
    """:func:`detect_pi_ambiguity`'s statistics: R(e^{jΔ}), R(e^{j2Δ}) and the share of
    |Δ| > π/2 over its pairs of reads, or (-1, -1, -1) where there are too few."""
    order = np.lexsort((path_m, row))
    return _pi_pair_stats(np.ascontiguousarray(row[order], dtype=np.int64),
                          np.ascontiguousarray(phase_rad[order], dtype=np.float64),
                          np.ascontiguousarray(path_m[order], dtype=np.float64),
                          float(max_step_m), float(reach_m), int(min_pairs))


PI_MIN_TAGS = 5
"""Fewest tags with π statistics of their own for a survey's verdict on the others
(:func:`tagorder.localize.default.survey_pi`)."""


def pi_declared(stats: tuple[float, float, float], max_wide: float = 0.2) -> bool:
    """:func:`detect_pi_ambiguity`'s decision from :func:`_pi_pair_stats`' statistics
    (R(e^{jΔ}), R(e^{j2Δ}), share of |Δ| > π/2); False for the (-1, -1, -1) of too few
    pairs."""
    return _pi_declared(stats, max_wide)


def _pi_declared(stats: tuple[float, float, float], max_wide: float = 0.2) -> bool:
    """:func:`detect_pi_ambiguity`'s decision from :func:`_pi_pair_stats`' statistics."""
    r1, r2, wide = stats
    if r1 < 0:
        return False
    return bool(r1 < 0.7 * r2 or wide > max_wide)


@nb.njit(cache=True, nogil=True)
def _pi_pair_stats(r, ph, s, max_step, reach, min_pairs):  # pragma: no cover - compiled
    """:func:`detect_pi_ambiguity`'s statistics of the reads sorted by (row, path):
    (R(e^{jΔ}), R(e^{j2Δ}), share of |Δ| > π/2) over its pairs, or (-1, -1, -1) when
    there are too few. The same pairs as the numpy expression it replaced; its sums run in
    order (the last bits of R may differ from numpy's pairwise mean)."""
    n = len(r)
    m = max(n - 1, 0)
    step = np.empty(m)
    same = np.empty(m, dtype=np.bool_)
    ok = np.zeros(m, dtype=np.bool_)
    n_ok = 0
    for i in range(m):
        step[i] = abs(s[i + 1] - s[i])
        same[i] = r[i + 1] == r[i]
        if same[i] and step[i] < max_step:
            ok[i] = True
            n_ok += 1
    if n_ok < min_pairs:
        near = np.array([i for i in range(m) if same[i] and step[i] < reach], dtype=np.int64)
        if len(near) < min_pairs:
            return -1.0, -1.0, -1.0
        ok[:] = False
        pick = near[np.argsort(step[near], kind="mergesort")[:min_pairs]]
        for i in pick:
            ok[i] = True
        n_ok = min_pairs
    c1 = s1 = c2 = s2 = 0.0
    wide = 0
    half_pi = 0.5 * math.pi
    for i in range(m):
        if ok[i]:
            d = ph[i + 1] - ph[i]
            c, sn = math.cos(d), math.sin(d)
            c1 += c
            s1 += sn
            c2 += math.cos(2.0 * d)
            s2 += math.sin(2.0 * d)
            if abs(math.atan2(sn, c)) > half_pi:
                wide += 1
    return (math.hypot(c1, s1) / n_ok, math.hypot(c2, s2) / n_ok, wide / n_ok)


@nb.njit(cache=True, nogil=True)
def _va_keys(f_hz, antenna, xyz, phase, bin_m, detect, max_step, reach,
             min_pairs):  # pragma: no cover - compiled
    """:func:`virtual_array`'s first half: the distinct frequencies and ports, the path
    coordinate, each read's bin key (row · bins + path bin) and its stable order, and
    (``detect``) :func:`_pi_pair_stats` of the reads in (row, path) order, as
    :func:`detect_pi_ambiguity` takes them (its lexsort is a stable sort by path, then a
    stable sort by row). The same operations as the numpy steps they replaced."""
    freqs, ch = _unique_few(f_hz)
    ports, ant = _unique_few(antenna)
    s = _path_coordinate(xyz, antenna)
    n_ch = len(freqs)
    sbin = np.floor(s / bin_m).astype(np.int64)
    nb_bins = sbin.max() + 1
    row = ant * n_ch + ch
    key = row * nb_bins + sbin
    # s runs up along each antenna's reads in their order, so within a row the bins (and
    # s) never step down: the stable order by key, and by (row, s), is the stable
    # counting sort by row
    order = _stable_by(row, len(ports) * n_ch)
    stats = (-1.0, -1.0, -1.0)
    if detect:
        stats = _pi_pair_stats(row[order], phase[order], s[order], max_step, reach,
                               min_pairs)
    return freqs, ports, n_ch, nb_bins, s, key, order, stats


@nb.njit(cache=True, nogil=True)
def _unique_few(x, limit=64):  # pragma: no cover - compiled
    """``np.unique(x, return_inverse=True)`` for an array of few distinct values (channels,
    ports): a table of the values seen, sorted, then a binary search per element; with more
    than ``limit`` values, a stable argsort (:func:`_unique_sorted`). (500 reads: one numpy
    sort of them costs ~40 µs here.)"""
    vals = np.empty(limit, dtype=x.dtype)
    m = 0
    last = 0
    for i in range(len(x)):
        v = x[i]
        if m and vals[last] == v:
            continue
        found = False
        for j in range(m):
            if vals[j] == v:
                found = True
                last = j
                break
        if not found:
            if m == limit:
                return _unique_sorted(x, np.argsort(x, kind="mergesort"))
            vals[m] = v
            last = m
            m += 1
    uniq = np.sort(vals[:m])
    return uniq, np.searchsorted(uniq, x).astype(np.int64)


@nb.njit(cache=True, nogil=True)
def _stable_by(code, n_codes):  # pragma: no cover - compiled
    """The stable argsort of non-negative integer ``code`` < ``n_codes`` (a counting sort)."""
    start = np.zeros(n_codes + 1, dtype=np.int64)
    for i in range(len(code)):
        start[code[i] + 1] += 1
    for c in range(n_codes):
        start[c + 1] += start[c]
    out = np.empty(len(code), dtype=np.int64)
    for i in range(len(code)):
        out[start[code[i]]] = i
        start[code[i]] += 1
    return out


@nb.njit(cache=True, nogil=True)
def _va_bins(key, order, cos, sin, xyz, s, rssi, freqs, nb_bins, n_ch,
             location_m):  # pragma: no cover - compiled
    """:func:`virtual_array`'s second half: the bins' sums (:func:`_bin_sums`) turned into
    the virtual antennas. The arithmetic is numpy's: the phasor divided as numpy divides a
    complex by a real count (Smith's formula with a zero imaginary part: times 1/n), the
    positions, path and RSSI by true division; rows and locations numbered as
    ``np.unique`` numbers them."""
    uniq, cnt, sums = _bin_sums(key, order, cos, sin, xyz, s, rssi)
    m = len(uniq)
    phasor = np.empty(m, dtype=np.complex128)
    pos = np.empty((m, 3))
    path = np.empty(m)
    mean_rssi = np.empty(m)
    vrow_full = np.empty(m, dtype=np.int64)
    for b in range(m):
        c = float(cnt[b])
        rat = 0.0 / c
        scl = 1.0 / (c + 0.0 * rat)
        phasor[b] = complex((sums[0, b] + sums[1, b] * rat) * scl,
                            (sums[1, b] - sums[0, b] * rat) * scl)
        pos[b, 0] = sums[2, b] / c
        pos[b, 1] = sums[3, b] / c
        pos[b, 2] = sums[4, b] / c
        path[b] = sums[5, b] / c
        mean_rssi[b] = sums[7, b] / max(sums[6, b], 1.0) if sums[6, b] > 0 else np.nan
        vrow_full[b] = uniq[b] // nb_bins
    rows_used, vrow = _unique_sorted(vrow_full, np.arange(m))  # vrow_full is sorted
    row_start = np.zeros(len(rows_used) + 1, dtype=np.int64)
    for b in range(m):
        row_start[vrow[b] + 1] += 1
    for r in range(len(rows_used)):
        row_start[r + 1] += row_start[r]
    loc_bin = np.floor(path / location_m).astype(np.int64)
    loc_key = (vrow_full // n_ch) * (loc_bin.max() + 1) + loc_bin
    n_keys = loc_key.max() + 1
    if 0 <= loc_key.min() and n_keys <= 16 * m + 1024:  # ranks through a table
        seen = np.zeros(n_keys, dtype=np.int64)
        for b in range(m):
            seen[loc_key[b]] = 1
        rank = np.cumsum(seen) - 1
        location = np.empty(m, dtype=np.int64)
        for b in range(m):
            location[b] = rank[loc_key[b]]
    else:
        location = _unique_sorted(loc_key, np.argsort(loc_key, kind="mergesort"))[1]
    return (phasor, cnt, pos, path, mean_rssi, vrow, row_start, rows_used, location,
            freqs[vrow_full % n_ch], freqs[rows_used % n_ch])


def virtual_array(
    tag: TagReads,
    *,
    bin_m: float = 0.005,
    location_m: float = 0.05,
    pi_ambiguity: bool | None = None,
) -> VirtualArray:
    """Bin a tag's reads into virtual antennas.

    Parameters
    ----------
    tag : TagReads
        With ``antenna_xyz_m`` resolved.
    bin_m : float
        Path length of one virtual antenna bin, metres.
    location_m : float
        Path length of one reader location (all channels), metres.
    pi_ambiguity : bool or None
        Double phases to remove θ/θ+π ambiguity; None detects it from the data.
    """
    r = tag.reads
    assert r.antenna_xyz_m is not None
    xyz = np.ascontiguousarray(r.antenna_xyz_m, dtype=np.float64)
    f_hz = np.ascontiguousarray(r.frequency_hz, dtype=np.float64)
    if not len(f_hz):
        raise ValueError(f"tag {tag.epc}: no reads")
    if not np.isfinite(f_hz).all():  # the loaders refuse these; a channel per NaN otherwise
        raise ValueError(f"tag {tag.epc}: a read's frequency is not finite")
    if not np.isfinite(xyz).all():  # the bins' order assumes a finite path
        raise ValueError(f"tag {tag.epc}: a read's antenna position is not finite")
    phase = np.ascontiguousarray(r.phase_rad, dtype=np.float64)
    freqs, ports, n_ch, nb_bins, s, key, order, stats = _va_keys(
        f_hz, np.ascontiguousarray(r.antenna, dtype=np.int64), xyz, phase, float(bin_m),
        pi_ambiguity is None, PI_MAX_STEP_M, PI_REACH_M, PI_MIN_PAIRS)
    if pi_ambiguity is None:
        pi_ambiguity = _pi_declared(stats)
    mult = 2 if pi_ambiguity else 1
    ph = mult * phase
    (phasor, cnt, pos, path, rssi, vrow, row_start, rows_used, location, freq_hz,
     row_freq_hz) = _va_bins(key, order, np.cos(ph), np.sin(ph), xyz, s,
                             np.ascontiguousarray(r.rssi_dbm, dtype=np.float64), freqs,
                             nb_bins, n_ch, float(location_m))
    return VirtualArray(
        xyz_m=pos,
        freq_hz=freq_hz,
        phasor=phasor,
        count=cnt,
        row=vrow,
        row_start=row_start,
        row_antenna=ports.astype(r.antenna.dtype)[rows_used // n_ch],
        row_freq_hz=row_freq_hz,
        location=location,
        path_m=path,
        mult=mult,
        rssi_dbm=rssi,
        pi_stats=None if stats[0] < 0 else tuple(float(v) for v in stats),
    )
