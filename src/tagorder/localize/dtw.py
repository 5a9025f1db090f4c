"""Dynamic time warping kernels for STPP's V-zone detection (STPP §3.1.1–3.1.2).

Two flavours, both *subsequence* alignments (open begin and open end in the measured
profile, the whole reference must be matched):

* plain DTW on samples (§3.1.1): local distance ``D[i, j] = |p_i - q_j|`` and the
  recurrence ``C[i, j] = D[i, j] + min(C[i, j-1], C[i-1, j], C[i-1, j-1])``;
* segmented DTW (§3.1.2): each profile is cut into segments of ``w`` samples (and cut again
  wherever the phase jumps across 0/2π); a segment keeps its range ``[L, U]`` and its time
  interval ``T``; the local distance is the gap between the two ranges (0 when they overlap)
  and the recurrence weighs it by ``min(T_P, T_Q)`` (the paper's; ``weight="reference"``
  and ``distance="bounds"`` give the variant STPP uses by default, see
  :mod:`tagorder.localize.stpp.core`); ``circular`` also compares values moved by ±2π.

:func:`match_many_segmented` and :func:`match_many_plain` run one alignment per trial
reference (STPP's trial offsets) in a single compiled call and return, per reference, the
measured span matched to chosen reference ranges.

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
def _range_distance(pl: float, pu: float, ql: float, qu: float, dist_mode: int) -> float:
    if dist_mode == 0:
        if pl > qu:
            return pl - qu
        if ql > pu:
            return ql - pu
        return 0.0
    return abs(pl - ql) + abs(pu - qu)


@nb.njit(cache=True)
def _segment_distance(pl: np.ndarray, pu: np.ndarray, pt: np.ndarray,
                      ql: np.ndarray, qu: np.ndarray, qt: np.ndarray,
                      weight_mode: int, dist_mode: int, circular: bool) -> np.ndarray:
    """Weighted local distance between segments.

    ``dist_mode`` 0: the gap between the ranges ``[L, U]`` (0 if they overlap, the paper's);
    1: ``|L_P − L_Q| + |U_P − U_Q|``. ``circular``: the smallest distance over shifting the
    query segment by −2π, 0 or +2π (a segment never straddles a jump, so it can be moved
    whole). ``weight_mode`` 0: ``min(T_P, T_Q)`` (the paper's); 1: ``T_P`` (the reference
    segment's interval).
    """
    n = pl.shape[0]
    m = ql.shape[0]
    D = np.empty((n, m))
    for i in range(n):
        for j in range(m):
            d = _range_distance(pl[i], pu[i], ql[j], qu[j], dist_mode)
            if circular:
                d1 = _range_distance(pl[i], pu[i], ql[j] + TWO_PI, qu[j] + TWO_PI, dist_mode)
                d2 = _range_distance(pl[i], pu[i], ql[j] - TWO_PI, qu[j] - TWO_PI, dist_mode)
                if d1 < d:
                    d = d1
                if d2 < d:
                    d = d2
            if weight_mode == 0:
                t = pt[i] if pt[i] < qt[j] else qt[j]
            else:
                t = pt[i]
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


WEIGHTS = {"min": 0, "reference": 1}
DISTANCES = {"gap": 0, "bounds": 1}


def segmented_dtw(reference: Segments, query: Segments, *, weight: str = "min",
                  distance: str = "gap", circular: bool = False) -> Alignment:
    """Subsequence segmented DTW (STPP §3.1.2) of reference segments inside query segments.

    ``D[i, j]`` is the gap between ranges ``[L_i, U_i]`` and ``[L_j, U_j]`` (``L_P − U_Q`` if
    ``L_P > U_Q``, ``L_Q − U_P`` if ``L_Q > U_P``, else 0; the paper's case conditions carry
    garbled indices, we read them as the two non-overlap cases of segment ``i`` of P against
    segment ``j`` of Q) and ``C[i, j] = min(T_i, T_j)·D[i, j] + min(C[i, j-1], C[i-1, j],
    C[i-1, j-1])``.

    ``weight="reference"`` weighs by the reference segment's interval ``T_i`` alone and
    ``distance="bounds"`` uses ``|L_i − L_j| + |U_i − U_j|``; ``circular`` takes the
    smaller of that distance and the one with the query segment moved by ±2π; see
    :class:`tagorder.localize.stpp.STPP` for why these variants exist.
    """
    if len(reference) == 0 or len(query) == 0:
        raise ValueError("reference and query must have at least one segment")
    if weight not in WEIGHTS:
        raise ValueError(f"weight must be one of {sorted(WEIGHTS)}, got {weight!r}")
    if distance not in DISTANCES:
        raise ValueError(f"distance must be one of {sorted(DISTANCES)}, got {distance!r}")
    D = _segment_distance(reference.lo, reference.hi, reference.dur_s,
                          query.lo, query.hi, query.dur_s, WEIGHTS[weight], DISTANCES[distance],
                          bool(circular))
    return _align(D)


# --------------------------------------------------------------------------- batches
@nb.njit(cache=True)
def _spans_on_path(pi: np.ndarray, pj: np.ndarray, ranges: np.ndarray) -> np.ndarray:
    """For each inclusive reference range ``ranges[r]``, the first and last query index the
    path matches to it (-1 where the range is not on the path)."""
    R = ranges.shape[0]
    out = np.full((R, 2), -1, dtype=np.int64)
    for k in range(pi.shape[0]):
        i = pi[k]
        j = pj[k]
        for r in range(R):
            if ranges[r, 0] <= i <= ranges[r, 1]:
                if out[r, 0] < 0 or j < out[r, 0]:
                    out[r, 0] = j
                if j > out[r, 1]:
                    out[r, 1] = j
    return out


@nb.njit(cache=True)
def _many_segmented(rl, ru, rt, rstart, ranges, ql, qu, qt, weight_mode, dist_mode,
                    circular):
    K = rstart.shape[0] - 1
    R = ranges.shape[1]
    cost = np.empty(K)
    spans = np.empty((K, R, 2), dtype=np.int64)
    for k in range(K):
        a = rstart[k]
        b = rstart[k + 1]
        D = _segment_distance(rl[a:b], ru[a:b], rt[a:b], ql, qu, qt, weight_mode, dist_mode,
                              circular)
        C = _accumulate(D)
        last = C[b - a - 1]
        end = 0
        for j in range(1, last.shape[0]):
            if last[j] < last[end]:
                end = j
        cost[k] = last[end]
        pi, pj = _backtrack(C, end)
        spans[k] = _spans_on_path(pi, pj, ranges[k])
    return cost, spans


@nb.njit(cache=True)
def _many_plain(ref, ranges, q, circular):
    K = ref.shape[0]
    R = ranges.shape[1]
    cost = np.empty(K)
    spans = np.empty((K, R, 2), dtype=np.int64)
    for k in range(K):
        C = _accumulate(_point_distance(ref[k], q, circular))
        last = C[ref.shape[1] - 1]
        end = 0
        for j in range(1, last.shape[0]):
            if last[j] < last[end]:
                end = j
        cost[k] = last[end]
        pi, pj = _backtrack(C, end)
        spans[k] = _spans_on_path(pi, pj, ranges[k])
    return cost, spans


@dataclass(frozen=True)
class PackedSegments:
    """Several segmented references in flat arrays (reference ``k`` holds segments
    ``start[k]:start[k+1]``), for :func:`match_many_segmented`."""

    lo: np.ndarray
    hi: np.ndarray
    dur_s: np.ndarray
    start: np.ndarray

    @classmethod
    def pack(cls, segs: list[Segments]) -> PackedSegments:
        start = np.concatenate(([0], np.cumsum([len(s) for s in segs]))).astype(np.int64)
        return cls(lo=np.concatenate([s.lo for s in segs]),
                   hi=np.concatenate([s.hi for s in segs]),
                   dur_s=np.concatenate([s.dur_s for s in segs]), start=start)


def match_many_segmented(refs: PackedSegments, query: Segments, ranges: np.ndarray, *,
                         weight: str = "min", distance: str = "gap",
                         circular: bool = False) -> tuple[np.ndarray, np.ndarray]:
    """:func:`segmented_dtw` of every packed reference inside ``query`` in one compiled
    call.

    Parameters
    ----------
    ranges : ndarray, shape (K, R, 2), int
        Per reference, R inclusive ranges of its segments whose matched query segments are
        wanted.

    Returns
    -------
    cost : ndarray, shape (K,)
        Accumulated cost of each alignment.
    spans : ndarray, shape (K, R, 2)
        First and last query segment matched to each range (-1 if not on the path).
    """
    if len(query) == 0:
        raise ValueError("query must have at least one segment")
    return _many_segmented(refs.lo, refs.hi, refs.dur_s, refs.start,
                           np.ascontiguousarray(ranges, dtype=np.int64),
                           query.lo, query.hi, query.dur_s, WEIGHTS[weight],
                           DISTANCES[distance], bool(circular))


def match_many_plain(refs: np.ndarray, query: np.ndarray, ranges: np.ndarray, *,
                     circular: bool = False) -> tuple[np.ndarray, np.ndarray]:
    """:func:`subsequence_dtw` of every row of ``refs`` (K, N) inside ``query`` in one
    compiled call; ``ranges`` and the returns as in :func:`match_many_segmented`."""
    q = np.ascontiguousarray(query, dtype=np.float64)
    if q.size == 0:
        raise ValueError("query must be non-empty")
    return _many_plain(np.ascontiguousarray(refs, dtype=np.float64),
                       np.ascontiguousarray(ranges, dtype=np.int64), q, bool(circular))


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
