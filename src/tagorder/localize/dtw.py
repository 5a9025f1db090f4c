"""Dynamic time warping kernels for STPP's V-zone detection (STPP §3.1.1–3.1.2).

Two flavours, both *subsequence* alignments (open begin and open end in the measured
profile, the whole reference must be matched):

* plain DTW on samples (§3.1.1): local distance ``D[i, j] = |p_i - q_j|`` and the
  recurrence ``C[i, j] = D[i, j] + min(C[i, j-1], C[i-1, j], C[i-1, j-1])``;
* segmented DTW (§3.1.2): each profile is cut into segments of ``w`` samples (and cut again
  wherever the phase jumps across 0/2π); a segment keeps its range ``[L, U]`` and its time
  interval ``T``; the local distance is the gap between the two ranges (0 when they overlap)
  and the recurrence weighs it by ``min(T_P, T_Q)``.

The cost matrix is accumulated in full and the warping path is found by backtracking from
the cheapest end cell in the reference's last row (the pitfall design.md warns of: a greedy
walk that never accumulates is not DTW).

The compiled kernels (numba, cached) are checked against the plain Python versions
:func:`subsequence_dtw_reference` and :func:`segment_profile_reference` in
``tests/test_dtw.py``.
"""

from __future__ import annotations

from dataclasses import dataclass

import numba as nb
import numpy as np

TWO_PI = 2.0 * np.pi


# --------------------------------------------------------------------------- kernels
@nb.njit(cache=True)
def _accumulate(D: np.ndarray) -> np.ndarray:
    """Subsequence cost matrix: free start anywhere in row 0 (the reference's first
    element), the usual three-way recurrence elsewhere."""
    n, m = D.shape
    C = np.empty((n, m))
    for j in range(m):
        C[0, j] = D[0, j]
    for i in range(1, n):
        C[i, 0] = D[i, 0] + C[i - 1, 0]
        for j in range(1, m):
            a = C[i - 1, j - 1]
            b = C[i - 1, j]
            c = C[i, j - 1]
            best = a
            if b < best:
                best = b
            if c < best:
                best = c
            C[i, j] = D[i, j] + best
    return C


@nb.njit(cache=True)
def _backtrack(C: np.ndarray, end: int) -> tuple[np.ndarray, np.ndarray]:
    """Warping path from ``(n-1, end)`` back to row 0; ties prefer the diagonal."""
    n = C.shape[0]
    pi = np.empty(n + C.shape[1], dtype=np.int64)
    pj = np.empty(n + C.shape[1], dtype=np.int64)
    i = n - 1
    j = end
    k = 0
    pi[k] = i
    pj[k] = j
    k += 1
    while i > 0:
        if j == 0:
            i -= 1
        else:
            a = C[i - 1, j - 1]
            b = C[i - 1, j]
            c = C[i, j - 1]
            if a <= b and a <= c:
                i -= 1
                j -= 1
            elif b <= c:
                i -= 1
            else:
                j -= 1
        pi[k] = i
        pj[k] = j
        k += 1
    return pi[:k][::-1].copy(), pj[:k][::-1].copy()


@nb.njit(cache=True)
def _point_distance(p: np.ndarray, q: np.ndarray, circular: bool) -> np.ndarray:
    n = p.shape[0]
    m = q.shape[0]
    D = np.empty((n, m))
    for i in range(n):
        for j in range(m):
            d = abs(p[i] - q[j])
            if circular and d > np.pi:
                d = TWO_PI - d
            D[i, j] = d
    return D


@nb.njit(cache=True)
def _segment_distance(pl: np.ndarray, pu: np.ndarray, pt: np.ndarray,
                      ql: np.ndarray, qu: np.ndarray, qt: np.ndarray) -> np.ndarray:
    """``min(T_P, T_Q)`` times the gap between the ranges ``[L, U]`` (0 if they overlap)."""
    n = pl.shape[0]
    m = ql.shape[0]
    D = np.empty((n, m))
    for i in range(n):
        for j in range(m):
            if pl[i] > qu[j]:
                d = pl[i] - qu[j]
            elif ql[j] > pu[i]:
                d = ql[j] - pu[i]
            else:
                d = 0.0
            t = pt[i] if pt[i] < qt[j] else qt[j]
            D[i, j] = t * d
    return D


@nb.njit(cache=True)
def _segment_bounds(time_s: np.ndarray, phase: np.ndarray, w: int) -> np.ndarray:
    """Start index of every segment (and the end sentinel): chunks of ``w`` samples, cut
    again between two samples whose phases differ by more than π (a 0/2π jump)."""
    n = phase.shape[0]
    out = np.empty(n + 1, dtype=np.int64)
    k = 0
    if n == 0:
        out[0] = 0
        return out[:1]
    out[k] = 0
    k += 1
    count = 1
    for i in range(1, n):
        if count >= w or abs(phase[i] - phase[i - 1]) > np.pi:
            out[k] = i
            k += 1
            count = 1
        else:
            count += 1
    out[k] = n
    k += 1
    return out[:k]


@nb.njit(cache=True)
def _segment_stats(time_s: np.ndarray, phase: np.ndarray, bounds: np.ndarray,
                   tail_s: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    d = bounds.shape[0] - 1
    lo = np.empty(d)
    hi = np.empty(d)
    dur = np.empty(d)
    n = phase.shape[0]
    for s in range(d):
        a = bounds[s]
        b = bounds[s + 1]
        mn = phase[a]
        mx = phase[a]
        for i in range(a + 1, b):
            if phase[i] < mn:
                mn = phase[i]
            if phase[i] > mx:
                mx = phase[i]
        lo[s] = mn
        hi[s] = mx
        # the segment covers its samples up to the next segment's first sample
        if b < n:
            dur[s] = time_s[b] - time_s[a]
        else:
            dur[s] = time_s[b - 1] - time_s[a] + tail_s
    return lo, hi, dur


# --------------------------------------------------------------------------- public API
@dataclass(frozen=True)
class Segments:
    """A segmented phase profile (STPP §3.1.2).

    Attributes
    ----------
    lo, hi : ndarray, shape (d,)
        ``s^L`` and ``s^U``: the smallest and largest phase within each segment, rad.
    dur_s : ndarray, shape (d,)
        ``s^T``: the time interval each segment covers, from its first sample to the next
        segment's first sample (the last one gets the median sample interval added), s.
    bounds : ndarray, shape (d + 1,)
        Segment ``k`` holds samples ``bounds[k]:bounds[k+1]``.
    """

    lo: np.ndarray
    hi: np.ndarray
    dur_s: np.ndarray
    bounds: np.ndarray

    def __len__(self) -> int:
        return len(self.lo)


def _tail(time_s: np.ndarray) -> float:
    if len(time_s) < 2:
        return 0.0
    return float(np.median(np.diff(time_s)))


def segment_profile(time_s: np.ndarray, phase_rad: np.ndarray, window: int = 5) -> Segments:
    """Cut a wrapped phase profile into segments of ``window`` samples, never across a jump.

    Parameters
    ----------
    time_s : ndarray, shape (n,)
        Sample times, increasing.
    phase_rad : ndarray, shape (n,)
        Wrapped phase in [0, 2π).
    window : int
        ``w``, samples per segment (≥ 1). Jumps (consecutive samples more than π apart)
        always start a new segment, so segments can be shorter.

    Returns
    -------
    Segments
    """
    if window < 1:
        raise ValueError(f"window must be >= 1, got {window}")
    t = np.ascontiguousarray(time_s, dtype=np.float64)
    p = np.ascontiguousarray(phase_rad, dtype=np.float64)
    if t.shape != p.shape or t.ndim != 1:
        raise ValueError(f"time_s {t.shape} and phase_rad {p.shape} must be equal 1-D shapes")
    bounds = _segment_bounds(t, p, int(window))
    lo, hi, dur = _segment_stats(t, p, bounds, _tail(t))
    return Segments(lo=lo, hi=hi, dur_s=dur, bounds=bounds)


@dataclass(frozen=True)
class Alignment:
    """A subsequence alignment of a reference (rows) inside a measured profile (columns).

    Attributes
    ----------
    cost : float
        Accumulated cost at the end cell.
    start, end : int
        First and last measured element (sample or segment) the reference is matched to.
    path_ref, path_query : ndarray, shape (k,)
        The warping path, from ``(0, start)`` to ``(n_ref - 1, end)``.
    """

    cost: float
    start: int
    end: int
    path_ref: np.ndarray
    path_query: np.ndarray

    def query_span(self, ref_lo: int, ref_hi: int) -> tuple[int, int]:
        """The measured elements matched to reference elements ``ref_lo..ref_hi``
        (inclusive), as an inclusive ``(first, last)``."""
        m = (self.path_ref >= ref_lo) & (self.path_ref <= ref_hi)
        if not np.any(m):
            raise ValueError(f"reference span {ref_lo}..{ref_hi} is not on the path")
        q = self.path_query[m]
        return int(q.min()), int(q.max())


def _align(D: np.ndarray) -> Alignment:
    C = _accumulate(D)
    end = int(np.argmin(C[-1]))
    pi, pj = _backtrack(C, end)
    return Alignment(cost=float(C[-1, end]), start=int(pj[0]), end=end,
                     path_ref=pi, path_query=pj)


def subsequence_dtw(reference: np.ndarray, query: np.ndarray, *,
                    circular: bool = False) -> Alignment:
    """Plain subsequence DTW of ``reference`` (length N) inside ``query`` (length M).

    ``D[i, j] = |p_i - q_j|`` (the circular distance ``min(d, 2π - d)`` when ``circular``),
    ``C[i, j] = D[i, j] + min(C[i, j-1], C[i-1, j], C[i-1, j-1])`` with ``C[0, j] = D[0, j]``
    (free start); the path ends at ``argmin_j C[N-1, j]`` (free end) and is backtracked.
    """
    p = np.ascontiguousarray(reference, dtype=np.float64)
    q = np.ascontiguousarray(query, dtype=np.float64)
    if p.size == 0 or q.size == 0:
        raise ValueError("reference and query must be non-empty")
    return _align(_point_distance(p, q, bool(circular)))


def segmented_dtw(reference: Segments, query: Segments) -> Alignment:
    """Subsequence segmented DTW (STPP §3.1.2) of reference segments inside query segments.

    ``D[i, j]`` is the gap between ranges ``[L_i, U_i]`` and ``[L_j, U_j]`` (``L_P − U_Q`` if
    ``L_P > U_Q``, ``L_Q − U_P`` if ``L_Q > U_P``, else 0; the paper's case conditions carry
    garbled indices, we read them as the two non-overlap cases of segment ``i`` of P against
    segment ``j`` of Q) and ``C[i, j] = min(T_i, T_j)·D[i, j] + min(C[i, j-1], C[i-1, j],
    C[i-1, j-1])``.
    """
    if len(reference) == 0 or len(query) == 0:
        raise ValueError("reference and query must have at least one segment")
    D = _segment_distance(reference.lo, reference.hi, reference.dur_s,
                          query.lo, query.hi, query.dur_s)
    return _align(D)


# --------------------------------------------------------------------------- references
def subsequence_dtw_reference(reference, query, *, circular: bool = False):
    """Plain-Python subsequence DTW (the specification the compiled kernel is tested
    against). Returns ``(cost, start, end, path)`` with ``path`` a list of ``(i, j)``."""
    p = [float(v) for v in reference]
    q = [float(v) for v in query]
    n, m = len(p), len(q)

    def dist(a: float, b: float) -> float:
        d = abs(a - b)
        return min(d, 2 * np.pi - d) if circular else d

    inf = float("inf")
    C = [[inf] * m for _ in range(n)]
    for j in range(m):
        C[0][j] = dist(p[0], q[j])
    for i in range(1, n):
        for j in range(m):
            prev = C[i - 1][j]
            if j > 0:
                prev = min(prev, C[i][j - 1], C[i - 1][j - 1])
            C[i][j] = dist(p[i], q[j]) + prev
    end = min(range(m), key=lambda j: C[n - 1][j])
    i, j = n - 1, end
    path = [(i, j)]
    while i > 0:
        if j == 0:
            i -= 1
        else:
            cands = [(C[i - 1][j - 1], 0), (C[i - 1][j], 1), (C[i][j - 1], 2)]
            _, move = min(cands)
            if move == 0:
                i, j = i - 1, j - 1
            elif move == 1:
                i -= 1
            else:
                j -= 1
        path.append((i, j))
    path.reverse()
    return C[n - 1][end], path[0][1], end, path


def segment_profile_reference(time_s, phase_rad, window: int = 5):
    """Plain-Python segmentation (see :func:`segment_profile`). Returns a list of
    ``(start, stop, lo, hi, dur_s)``."""
    t = list(map(float, time_s))
    p = list(map(float, phase_rad))
    n = len(p)
    tail = _tail(np.asarray(t))
    starts = [0]
    count = 1
    for i in range(1, n):
        if count >= window or abs(p[i] - p[i - 1]) > np.pi:
            starts.append(i)
            count = 1
        else:
            count += 1
    out = []
    for k, a in enumerate(starts):
        b = starts[k + 1] if k + 1 < len(starts) else n
        dur = (t[b] - t[a]) if b < n else (t[b - 1] - t[a] + tail)
        out.append((a, b, min(p[a:b]), max(p[a:b]), dur))
    return out
