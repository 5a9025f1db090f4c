"""The compiled preprocessing steps against the numpy expressions they replaced: the same
values to the bit (the virtual antennas, and so every method's positions, must not move)."""

import numpy as np
import pytest

from tagorder.localize.hologram.pairs import _pair_indices
from tagorder.localize.preprocess import _bin_sums, _path_coordinate, _unique_inverse


def test_unique_inverse_is_numpys():
    rng = np.random.default_rng(0)
    for x in (rng.choice(920e6 + 0.25e6 * np.arange(16), 500), rng.integers(0, 4, 300),
              rng.integers(-5, 1000, 1).astype(np.int64), np.zeros(0)):
        u, inv = _unique_inverse(x)
        ru, rinv = np.unique(x, return_inverse=True)
        assert np.array_equal(u, ru) and u.dtype == ru.dtype
        assert np.array_equal(inv, rinv)


def test_path_coordinate_is_numpys_running_norm():
    rng = np.random.default_rng(1)
    xyz = np.cumsum(rng.normal(0, 0.01, (400, 3)), axis=0)
    ant = rng.integers(1, 4, 400)
    ref = np.zeros(400)
    for a in np.unique(ant):
        m = np.flatnonzero(ant == a)
        step = np.linalg.norm(np.diff(xyz[m], axis=0), axis=1)
        ref[m] = np.concatenate(([0.0], np.cumsum(step)))
    assert np.array_equal(_path_coordinate(xyz, ant.astype(np.int64)), ref)


def test_bin_sums_are_bincounts_in_read_order():
    rng = np.random.default_rng(2)
    n = 700
    key = rng.integers(0, 90, n).astype(np.int64)
    cols = [rng.normal(size=n) for _ in range(3)]
    xyz = rng.normal(size=(n, 3))
    rssi = np.where(rng.uniform(size=n) < 0.2, np.nan, rng.normal(-60, 5, n))
    uniq, cnt, sums = _bin_sums(key, np.argsort(key, kind="stable"), cols[0], cols[1], xyz,
                                cols[2], rssi)
    ru, inv, rc = np.unique(key, return_inverse=True, return_counts=True)
    m = len(ru)
    assert np.array_equal(uniq, ru) and np.array_equal(cnt, rc)
    ok = np.isfinite(rssi)
    ref = [np.bincount(inv, cols[0], m), np.bincount(inv, cols[1], m),
           *(np.bincount(inv, xyz[:, j], m) for j in range(3)), np.bincount(inv, cols[2], m),
           np.bincount(inv, ok, m), np.bincount(inv, np.where(ok, rssi, 0.0), m)]
    for got, want in zip(sums, ref, strict=True):
        assert np.array_equal(got, want)


def _pairs_numpy(path, rs, gap, tol, max_gap):
    """make_pairs' former numpy body (reference)."""
    n_rows = len(rs) - 1
    row = np.repeat(np.arange(n_rows), np.diff(rs))
    reach = np.full(n_rows, 2.0 * gap)
    if max_gap is not None and len(path) > 1:
        step = np.diff(path)
        ok = (row[1:] == row[:-1]) & (step > 0.5 * gap)
        if ok.any():
            r_ok, s_ok = row[1:][ok], step[ok]
            order = np.lexsort((s_ok, r_ok))
            r_ok, s_ok = r_ok[order], s_ok[order]
            first = np.searchsorted(r_ok, np.arange(n_rows), side="left")
            cnt = np.bincount(r_ok, minlength=n_rows)
            have = cnt > 0
            lo_i = first[have] + (cnt[have] - 1) // 2
            hi_i = first[have] + cnt[have] // 2
            reach[have] = np.maximum(reach[have], 1.5 * 0.5 * (s_ok[lo_i] + s_ok[hi_i]))
        reach = np.minimum(reach, max_gap)
    span = float(path.max() - path.min()) + 4.0 * gap + 1.0
    key = row * span + (path - path.min())
    j = np.searchsorted(key, key + gap - tol, side="left")
    i = np.arange(len(path))
    ok = j < len(path)
    i, j = i[ok], j[ok]
    keep = (row[j] == row[i]) & (path[j] - path[i] <= reach[row[i]])
    return i[keep], j[keep]


def test_pair_indices_are_the_numpy_pairs():
    rng = np.random.default_rng(3)
    for trial in range(60):
        sizes = rng.integers(1, 60, int(rng.integers(1, 8)))
        rs = np.concatenate(([0], np.cumsum(sizes))).astype(np.int64)
        stop_and_go = trial % 2 == 0
        path = np.concatenate([
            (np.sort(rng.choice(np.arange(80), k, replace=False)) * 0.02 if stop_and_go
             else np.sort(rng.uniform(0, 1.5, k))) for k in sizes])
        for gap in (0.02, 0.04):
            for max_gap in (None, 0.25):
                a, b = _pair_indices(path, rs, gap, 0.004, -1.0 if max_gap is None else max_gap)
                ra, rb = _pairs_numpy(path, rs, gap, 0.004, max_gap)
                assert np.array_equal(a, ra) and np.array_equal(b, rb)


def test_correlation_factor_is_the_numpy_estimator():
    from tagorder.localize.default import correlation_factor

    def numpy_tau(r, seq, max_lag=60):
        var = float((r ** 2).mean())
        tau = 1.0
        for lag in range(1, min(max_lag, len(r) - 1) + 1):
            ok = seq[lag:] == seq[:-lag]
            if ok.sum() < 3:
                break
            rho = float((r[lag:][ok] * r[:-lag][ok]).mean()) / var
            if rho <= 0.05:
                break
            tau += 2.0 * rho
        return tau

    rng = np.random.default_rng(4)
    for smooth in (0, 3, 30):
        x = rng.normal(size=600)
        r = np.convolve(x, np.ones(smooth) / smooth, "same") if smooth else x
        seq = np.repeat(np.arange(6), 100)
        assert correlation_factor(r, seq) == pytest.approx(numpy_tau(r, seq), rel=1e-12)
    assert correlation_factor(np.zeros(10), np.zeros(10, dtype=int)) == 1.0
    assert correlation_factor(np.ones(3), np.zeros(3, dtype=int)) == 1.0


def test_pi_statistics_are_numpys():
    from tagorder.localize.preprocess import _pi_pair_stats

    def numpy_stats(r, ph, s, max_step=0.03, reach=0.05, min_pairs=8):
        step = np.abs(s[1:] - s[:-1])
        same = r[1:] == r[:-1]
        ok = same & (step < max_step)
        if ok.sum() < min_pairs:
            near = np.flatnonzero(same & (step < reach))
            if len(near) < min_pairs:
                return None
            ok = np.zeros(len(step), dtype=bool)
            ok[near[np.argsort(step[near], kind="stable")[:min_pairs]]] = True
        d = (ph[1:] - ph[:-1])[ok]
        return (abs(np.exp(1j * d).mean()), abs(np.exp(2j * d).mean()),
                float(np.mean(np.abs(np.angle(np.exp(1j * d))) > np.pi / 2)))

    rng = np.random.default_rng(6)
    for trial in range(100):
        n = int(rng.integers(2, 200))
        r = np.sort(rng.integers(0, 6, n))
        s = np.concatenate([np.sort(rng.uniform(0, 0.2 + trial * 0.02, (r == k).sum()))
                            for k in range(6)])
        ph = rng.uniform(0, 0.3, n) + np.pi * (rng.uniform(size=n) < 0.3 * (trial % 2))
        got = _pi_pair_stats(r.astype(np.int64), ph, s, 0.03, 0.05, 8)
        want = numpy_stats(r, ph, s)
        if want is None:
            assert got[0] < 0
        else:
            assert np.allclose(got, want, rtol=1e-12, atol=1e-14)


def test_antenna_positions_see_a_survey_changed_in_place():
    """The track cache of antenna_positions keys the (mutable) survey by value."""
    from dataclasses import replace

    from tagorder.model.geometry import antenna_positions
    from tagorder.model.survey import SpeedCalibration
    from tagorder.sim import simulate

    b = simulate("mobitagbot-prevalent", seed=0)
    t, ant = b.reads.time_s[:50], b.reads.antenna[:50]
    before = antenna_positions(b.poses, b.survey, t, ant)
    b.survey.speed_calibration = SpeedCalibration(0.1, 10.0, 1.1)
    scaled = antenna_positions(b.poses, b.survey, t, ant)
    assert not np.array_equal(before, scaled)
    b.survey.speed_calibration = None
    port = int(ant[0])
    a = b.survey.antennas[port]
    b.survey.antennas[port] = replace(a, offset_m=np.asarray(a.offset_m) + [0.0, 0.0, 0.1])
    moved = antenna_positions(b.poses, b.survey, t, ant)
    sel = ant == port
    assert np.allclose(moved[sel, 2] - before[sel, 2], 0.1)
    b.survey.antennas.clear()
    with pytest.raises(ValueError, match="no antennas"):
        antenna_positions(b.poses, b.survey, t, ant)
