"""DTW kernels of STPP (§3.1.1–3.1.2) against plain Python references."""

from __future__ import annotations

import numpy as np
import pytest

from tagorder.localize.dtw import (
    Segments,
    segment_profile,
    segment_profile_reference,
    segmented_dtw,
    subsequence_dtw,
    subsequence_dtw_reference,
)

TWO_PI = 2 * np.pi


@pytest.mark.parametrize("circular", [False, True])
@pytest.mark.parametrize("seed", range(6))
def test_subsequence_dtw_matches_python_reference(seed: int, circular: bool) -> None:
    rng = np.random.default_rng(seed)
    n, m = rng.integers(1, 30), rng.integers(1, 80)
    p = rng.uniform(0, TWO_PI, n)
    q = rng.uniform(0, TWO_PI, m)
    al = subsequence_dtw(p, q, circular=circular)
    cost, start, end, path = subsequence_dtw_reference(p, q, circular=circular)
    assert al.cost == pytest.approx(cost, rel=1e-12, abs=1e-12)
    assert (al.start, al.end) == (start, end)
    assert list(zip(al.path_ref.tolist(), al.path_query.tolist(), strict=True)) == path


def test_subsequence_dtw_accumulates_and_path_is_monotone() -> None:
    rng = np.random.default_rng(7)
    p = rng.uniform(0, TWO_PI, 25)
    q = rng.uniform(0, TWO_PI, 60)
    al = subsequence_dtw(p, q)
    # the path's own cost equals the accumulated end cost (no greedy shortcut)
    d = np.abs(p[al.path_ref] - q[al.path_query])
    assert d.sum() == pytest.approx(al.cost)
    assert al.path_ref[0] == 0 and al.path_ref[-1] == len(p) - 1
    steps_i = np.diff(al.path_ref)
    steps_j = np.diff(al.path_query)
    assert np.all((steps_i >= 0) & (steps_i <= 1) & (steps_j >= 0) & (steps_j <= 1))
    assert np.all(steps_i + steps_j >= 1)


def test_subsequence_dtw_finds_a_warped_copy_inside_noise() -> None:
    rng = np.random.default_rng(3)
    ref = np.mod(np.linspace(0, 3 * TWO_PI, 60), TWO_PI)
    # stretch the middle, compress the ends, embed between random values
    idx = np.clip(np.round(np.cumsum(rng.choice([0.5, 1.0, 1.5], size=70))), 0, 59).astype(int)
    warped = ref[np.unique(idx)]
    noise_a = rng.uniform(0, TWO_PI, 40)
    noise_b = rng.uniform(0, TWO_PI, 35)
    q = np.concatenate((noise_a, warped + rng.normal(0, 0.02, len(warped)), noise_b))
    al = subsequence_dtw(ref, q)
    assert abs(al.start - len(noise_a)) <= 2
    assert abs(al.end - (len(noise_a) + len(warped) - 1)) <= 2


def _segments_from_reference(rows) -> Segments:
    lo = np.array([r[2] for r in rows])
    hi = np.array([r[3] for r in rows])
    dur = np.array([r[4] for r in rows])
    bounds = np.array([r[0] for r in rows] + [rows[-1][1]])
    return Segments(lo=lo, hi=hi, dur_s=dur, bounds=bounds)


@pytest.mark.parametrize("window", [1, 3, 5, 8])
@pytest.mark.parametrize("seed", range(4))
def test_segmentation_matches_python_reference(seed: int, window: int) -> None:
    rng = np.random.default_rng(seed)
    n = int(rng.integers(1, 120))
    t = np.cumsum(rng.uniform(0.005, 0.05, n))
    ph = np.mod(np.cumsum(rng.normal(0, 0.6, n)), TWO_PI)
    seg = segment_profile(t, ph, window)
    ref = _segments_from_reference(segment_profile_reference(t, ph, window))
    np.testing.assert_array_equal(seg.bounds, ref.bounds)
    np.testing.assert_allclose(seg.lo, ref.lo)
    np.testing.assert_allclose(seg.hi, ref.hi)
    np.testing.assert_allclose(seg.dur_s, ref.dur_s)


def test_segmentation_splits_at_jumps_and_respects_width() -> None:
    t = np.arange(40) * 0.01
    ph = np.mod(np.linspace(0, 3 * TWO_PI, 40), TWO_PI)  # three wraps
    jumps = np.flatnonzero(np.abs(np.diff(ph)) > np.pi) + 1
    seg = segment_profile(t, ph, window=5)
    starts = set(seg.bounds[:-1].tolist())
    assert set(jumps.tolist()) <= starts  # a new segment starts at every jump
    for a, b in zip(seg.bounds[:-1], seg.bounds[1:], strict=True):
        assert 1 <= b - a <= 5
        assert np.all(np.abs(np.diff(ph[a:b])) <= np.pi)  # no jump inside a segment
        assert seg.lo[np.searchsorted(seg.bounds, a)] == ph[a:b].min()
    assert seg.bounds[0] == 0 and seg.bounds[-1] == 40
    assert seg.dur_s.sum() == pytest.approx(t[-1] - t[0] + 0.01)


def _gap(pl, pu, ql, qu, distance):
    if distance == "gap":
        if pl > qu:
            return pl - qu
        if ql > pu:
            return ql - pu
        return 0.0
    return abs(pl - ql) + abs(pu - qu)


def _segmented_reference(P: Segments, Q: Segments, weight: str, distance: str,
                         circular: bool = False):
    """Plain-Python segmented subsequence DTW: returns cost, start, end."""
    n, m = len(P), len(Q)
    D = [[0.0] * m for _ in range(n)]
    for i in range(n):
        for j in range(m):
            shifts = (0.0, TWO_PI, -TWO_PI) if circular else (0.0,)
            d = min(_gap(P.lo[i], P.hi[i], Q.lo[j] + s, Q.hi[j] + s, distance) for s in shifts)
            w = min(P.dur_s[i], Q.dur_s[j]) if weight == "min" else P.dur_s[i]
            D[i][j] = w * d
    C = [[0.0] * m for _ in range(n)]
    for j in range(m):
        C[0][j] = D[0][j]
    for i in range(1, n):
        for j in range(m):
            prev = C[i - 1][j]
            if j > 0:
                prev = min(prev, C[i][j - 1], C[i - 1][j - 1])
            C[i][j] = D[i][j] + prev
    end = min(range(m), key=lambda j: C[n - 1][j])
    return C[n - 1][end], end


@pytest.mark.parametrize("circular", [False, True])
@pytest.mark.parametrize("weight,distance", [("min", "gap"), ("reference", "bounds"),
                                             ("reference", "gap"), ("min", "bounds")])
@pytest.mark.parametrize("seed", range(3))
def test_segmented_dtw_matches_python_reference(seed: int, weight: str, distance: str,
                                                circular: bool) -> None:
    rng = np.random.default_rng(100 + seed)

    def prof(n: int) -> Segments:
        t = np.cumsum(rng.uniform(0.01, 0.03, n))
        ph = np.mod(np.cumsum(rng.normal(0, 0.5, n)), TWO_PI)
        return segment_profile(t, ph, int(rng.integers(1, 6)))

    P, Q = prof(int(rng.integers(5, 40))), prof(int(rng.integers(10, 120)))
    al = segmented_dtw(P, Q, weight=weight, distance=distance, circular=circular)
    cost, end = _segmented_reference(P, Q, weight, distance, circular)
    assert al.cost == pytest.approx(cost, rel=1e-12, abs=1e-12)
    assert al.end == end


def test_bad_arguments_are_refused() -> None:
    with pytest.raises(ValueError, match="window"):
        segment_profile(np.arange(3.0), np.zeros(3), 0)
    with pytest.raises(ValueError, match="non-empty"):
        subsequence_dtw(np.array([]), np.array([1.0]))
    s = segment_profile(np.arange(5.0), np.zeros(5), 2)
    with pytest.raises(ValueError, match="weight"):
        segmented_dtw(s, s, weight="max")


def test_batched_matching_agrees_with_single_alignments() -> None:
    from tagorder.localize.dtw import PackedSegments, match_many_plain, match_many_segmented

    rng = np.random.default_rng(11)
    t = np.cumsum(rng.uniform(0.01, 0.03, 90))
    q = np.mod(np.cumsum(rng.normal(0, 0.4, 90)), TWO_PI)
    refs = np.mod(np.cumsum(rng.normal(0, 0.4, (3, 25)), axis=1), TWO_PI)
    ranges = np.array([[[3, 10], [12, 12]]] * 3)
    cost, spans = match_many_plain(refs, q, ranges, circular=True)
    for k in range(3):
        al = subsequence_dtw(refs[k], q, circular=True)
        assert cost[k] == pytest.approx(al.cost)
        assert tuple(spans[k, 0]) == al.query_span(3, 10)
        assert tuple(spans[k, 1]) == al.query_span(12, 12)
    tr = np.arange(25) * 0.02
    segs = [segment_profile(tr, r, 3) for r in refs]
    qs = segment_profile(t, q, 3)
    ranges = np.array([[[1, 3], [4, 4]]] * 3)
    cost, spans = match_many_segmented(PackedSegments.pack(segs), qs, ranges,
                                       weight="reference", distance="bounds", circular=True)
    for k in range(3):
        al = segmented_dtw(segs[k], qs, weight="reference", distance="bounds", circular=True)
        assert cost[k] == pytest.approx(al.cost)
        assert tuple(spans[k, 0]) == al.query_span(1, 3)
