"""The compiled preprocessing steps against the numpy expressions they replaced: the same
values to the bit (the virtual antennas, and so every method's positions, must not move)."""

import numpy as np
import pytest

from tagorder.localize.hologram.pairs import _pair_indices, make_pairs
from tagorder.localize.preprocess import _bin_sums, _path_coordinate, _unique_sorted


def _unique_inverse(x):
    """np.unique(x, return_inverse=True) as the former preprocessing computed it (numpy's
    stable argsort, then the compiled pass): the reference binning below uses it."""
    x = np.ascontiguousarray(x)
    return _unique_sorted(x, np.argsort(x, kind="stable"))


def test_unique_inverse_is_numpys():
    rng = np.random.default_rng(0)
    for x in (rng.choice(920e6 + 0.25e6 * np.arange(16), 500), rng.integers(0, 4, 300),
              rng.integers(-5, 1000, 1).astype(np.int64), np.zeros(0)):
        u, inv = _unique_inverse(x)
        ru, rinv = np.unique(x, return_inverse=True)
        assert np.array_equal(u, ru) and u.dtype == ru.dtype
        assert np.array_equal(inv, rinv)


def test_unique_few_is_numpys_with_few_or_many_values():
    """The table of virtual_array's channels and ports, and its sort fallback past 64."""
    from tagorder.localize.preprocess import _unique_few

    rng = np.random.default_rng(10)
    for x in (rng.choice(920e6 + 0.25e6 * np.arange(16), 500), rng.integers(1, 5, 300),
              rng.uniform(0, 1, 200), np.repeat(np.arange(70.0), 3)[::-1].copy()):
        x = np.ascontiguousarray(x)
        u, inv = _unique_few(x)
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
            for max_gap in (None, 0.25, 0.07):
                a, b = _pair_indices(path, rs, gap, 0.004, -1.0 if max_gap is None else max_gap)
                ra, rb = _pairs_numpy(path, rs, gap, 0.004, max_gap)
                assert np.array_equal(a, ra) and np.array_equal(b, rb)
        # make_pairs (every gap at once, steps sorted once per row) gives the same pairs
        for max_gap in (None, 0.25, 0.07):
            ps = make_pairs(np.zeros(len(path)), path, rs, gap_m=(0.02, 0.04),
                            max_gap_m=max_gap)
            ref = [_pairs_numpy(path, rs, g, 0.004, max_gap) for g in (0.02, 0.04)]
            assert np.array_equal(ps.a, np.concatenate([r[0] for r in ref]))
            assert np.array_equal(ps.b, np.concatenate([r[1] for r in ref]))


def test_sparse_rows_reach_beyond_twice_the_gap():
    """Rows revisited every 6-10 cm (a hopping reader in continuous motion): the reach is
    1.5 times the median step, not 2 gaps, and max_gap_m caps it; make_pairs finds those
    pairs as the numpy reference does (the median decides: without it no pair is made)."""
    rng = np.random.default_rng(9)
    sizes = [30, 25, 40]
    rs = np.concatenate(([0], np.cumsum(sizes))).astype(np.int64)
    path = np.concatenate([np.cumsum(rng.uniform(0.06, 0.10, k)) for k in sizes])
    n = {}
    for max_gap in (0.25, 0.08):
        ps = make_pairs(np.zeros(len(path)), path, rs, gap_m=(0.02, 0.04), max_gap_m=max_gap)
        ref = [_pairs_numpy(path, rs, g, 0.004, max_gap) for g in (0.02, 0.04)]
        assert np.array_equal(ps.a, np.concatenate([r[0] for r in ref]))
        assert np.array_equal(ps.b, np.concatenate([r[1] for r in ref]))
        n[max_gap] = len(ps)
    assert n[0.25] == 2 * (sum(sizes) - len(sizes))  # every next antenna, for both gaps
    assert 0 < n[0.08] < n[0.25]  # capped: the steps over 8 cm make no pair
    assert len(make_pairs(np.zeros(len(path)), path, rs, gap_m=0.02)) == 0  # reach 4 cm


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


def _virtual_array_numpy(tag, bin_m=0.005, location_m=0.05, pi_ambiguity=None):
    """virtual_array's former body (numpy between the compiled steps; reference)."""
    from tagorder.localize.preprocess import (
        VirtualArray,
        detect_pi_ambiguity,
        path_coordinate,
        pi_statistics,
    )

    r = tag.reads
    xyz = r.antenna_xyz_m
    f_hz = np.ascontiguousarray(r.frequency_hz, dtype=np.float64)
    freqs, ch = _unique_inverse(f_hz)
    ports, ant = _unique_inverse(np.ascontiguousarray(r.antenna, dtype=np.int64))
    ports = ports.astype(r.antenna.dtype)
    s = path_coordinate(xyz, r.antenna)
    sbin = np.floor(s / bin_m).astype(np.int64)
    n_ch = len(freqs)
    row = ant * n_ch + ch
    nb_bins = int(sbin.max()) + 1 if len(sbin) else 1
    key = row.astype(np.int64) * nb_bins + sbin
    stats = None
    if pi_ambiguity is None:
        pi_ambiguity = detect_pi_ambiguity(r.phase_rad, row, s)
        stats = pi_statistics(r.phase_rad, row, s)
        stats = None if stats[0] < 0 else tuple(float(v) for v in stats)
    mult = 2 if pi_ambiguity else 1
    ph = mult * r.phase_rad
    uniq, cnt, sums = _bin_sums(key, np.argsort(key, kind="stable"), np.cos(ph), np.sin(ph),
                                np.ascontiguousarray(xyz), s,
                                np.asarray(r.rssi_dbm, dtype=np.float64))
    phasor = (sums[0] + 1j * sums[1]) / cnt
    pos = np.stack([sums[2], sums[3], sums[4]], axis=1) / cnt[:, None]
    path = sums[5] / cnt
    n_rssi = sums[6]
    rssi = np.where(n_rssi > 0, sums[7] / np.maximum(n_rssi, 1), np.nan)
    vrow_full = uniq // nb_bins
    rows_used, vrow = _unique_inverse(vrow_full)
    row_start = np.concatenate(([0], np.cumsum(np.bincount(vrow, minlength=len(rows_used)))))
    loc_bin = np.floor(path / location_m).astype(np.int64)
    vant = (vrow_full // n_ch).astype(np.int64)
    location = _unique_inverse(vant * (int(loc_bin.max()) + 1) + loc_bin)[1]
    return VirtualArray(xyz_m=pos, freq_hz=freqs[vrow_full % n_ch], phasor=phasor, count=cnt,
                        row=vrow, row_start=row_start, row_antenna=ports[rows_used // n_ch],
                        row_freq_hz=freqs[rows_used % n_ch], location=location, path_m=path,
                        mult=mult, rssi_dbm=rssi, pi_stats=stats)


@pytest.mark.parametrize("preset", ["mobitagbot-prevalent", "stpp-home-pi", "tagoram-linear",
                                    "adarf-d2"])
def test_virtual_array_is_the_numpy_binning(preset):
    """The compiled virtual antennas equal the former numpy binning field by field, to the
    bit, π detection included (stop-and-go and continuous motion, one and two antennas,
    flipped phases, RSSI with gaps)."""
    from dataclasses import fields, replace

    from tagorder.localize.preprocess import virtual_array
    from tagorder.model.geometry import resolve_antenna_positions
    from tagorder.sim import simulate

    b = simulate(preset, seed=3)
    reads = resolve_antenna_positions(b.reads, b.poses, b.survey)
    rng = np.random.default_rng(4)
    rssi = np.where(rng.uniform(size=len(reads)) < 0.1, np.nan, reads.rssi_dbm)
    reads = replace(reads, rssi_dbm=rssi)
    n = 0
    for tag in list(reads.by_tag())[:12]:
        for pi in (None, True, False):
            got = virtual_array(tag, pi_ambiguity=pi)
            want = _virtual_array_numpy(tag, pi_ambiguity=pi)
            for f in fields(got):
                g, w = getattr(got, f.name), getattr(want, f.name)
                if isinstance(w, np.ndarray):
                    assert g.dtype == w.dtype and g.shape == w.shape, f.name
                    assert np.array_equal(g, w, equal_nan=True), f.name
                else:
                    assert g == w, f.name
            n += 1
    assert n >= 12


def test_make_pairs_of_several_gaps_are_each_gaps_pairs_in_turn():
    """Pairs of gaps (2, 4 cm) in one call: each gap's numpy pairs in turn, differences as
    np.angle(np.exp(1j·Δθ)) and weights as products, to the bit."""
    from tagorder.localize.hologram.pairs import make_pairs

    rng = np.random.default_rng(5)
    rs = np.array([0, 180, 181, 400, 650])
    path = np.concatenate([np.sort(rng.uniform(0, 1.5, n)) for n in np.diff(rs)])
    theta = rng.uniform(-np.pi, np.pi, rs[-1])
    w = rng.uniform(0, 1, rs[-1])
    ps = make_pairs(theta, path, rs, gap_m=(0.02, 0.04), weight=w, max_gap_m=0.25)
    a = np.concatenate([_pairs_numpy(path, rs, g, 0.004, 0.25)[0] for g in (0.02, 0.04)])
    b = np.concatenate([_pairs_numpy(path, rs, g, 0.004, 0.25)[1] for g in (0.02, 0.04)])
    assert len(a) > 300
    assert np.array_equal(ps.a, a) and np.array_equal(ps.b, b)
    assert np.array_equal(ps.dtheta_rad, np.angle(np.exp(1j * (theta[b] - theta[a]))))
    assert np.array_equal(ps.weight, w[a] * w[b])
    one = make_pairs(theta, path, rs, gap_m=0.04, weight=w, max_gap_m=0.25)
    assert np.array_equal(one.a, ps.a[len(ps) - len(one):])
    with pytest.raises(ValueError, match="gap_m"):
        make_pairs(theta, path, rs, gap_m=(0.02, 0.003))


def _default_problems(n_tags: int, seed: int, **overrides):
    """(virtual antennas, pair problem) of ``default`` for the first ``n_tags`` tags of a
    simulated ``mobitagbot-prevalent`` scene."""
    from tagorder.localize.registry import get_method
    from tagorder.model.geometry import resolve_antenna_positions
    from tagorder.sim import simulate

    b = simulate("mobitagbot-prevalent", seed=seed, **overrides)
    reads = resolve_antenna_positions(b.reads, b.poses, b.survey)
    m = get_method("default")
    for tag in list(reads.by_tag())[:n_tags]:
        va = m.virtual_antennas(tag)
        yield va, m.problem(va, tag, None)


def test_pair_residuals_and_sigma_are_the_numpy_expressions():
    """default's residuals at the peak equal the former numpy expression to the bit, its
    σ_x to the last bits (sums in pair order instead of numpy's pairwise ones)."""
    from tagorder.localize.default import correlation_factor, pair_residuals, pair_sigma_x

    for va, prob in _default_problems(6, seed=1):
        ps = prob.pairs
        xyz = va.xyz_m.mean(axis=0) + np.array([0.0, 0.8, 0.1])
        d = np.linalg.norm(prob.ant_xyz_m - xyz[None, :], axis=1)
        ph = prob.k_rad_m * d
        want = np.angle(np.exp(1j * (ps.dtheta_rad - (ph[ps.b] - ph[ps.a]))))
        r = pair_residuals(prob, xyz)
        assert np.array_equal(r, want)
        v = xyz[None, :] - prob.ant_xyz_m
        ux = v[:, 0] / np.maximum(np.linalg.norm(v, axis=1), 1e-6)
        g = prob.k_rad_m[ps.b] * ux[ps.b] - prob.k_rad_m[ps.a] * ux[ps.a]
        var = max(float((ps.weight * r ** 2).sum() / ps.weight.sum()), 1e-8)
        info = float((ps.weight * g ** 2).sum()) / var
        seq = np.concatenate(([0], np.cumsum(ps.a[1:] != ps.a[:-1] + 1)))
        sigma = np.sqrt(correlation_factor(r, seq) / info)
        assert pair_sigma_x(prob, xyz, r) == pytest.approx(sigma, rel=1e-12)


def test_sandwich_sigma_is_the_numpy_expression():
    """default's block-sandwich σ_x equals H⁻¹ S H⁻¹ written in numpy (x and the depth
    direction; each pair's score w·r·g summed over 10 cm blocks of path, all rows)."""
    from tagorder.localize.default import pair_residuals, sandwich_sigma_x

    for va, prob in _default_problems(5, seed=2, environment="matched"):
        ps = prob.pairs
        xyz = va.xyz_m.mean(axis=0) + np.array([0.01, 1.0, 0.1])
        r = pair_residuals(prob, xyz)
        v = xyz[None, :] - prob.ant_xyz_m
        u = v / np.maximum(np.linalg.norm(v, axis=1), 1e-6)[:, None]
        G = prob.k_rad_m[ps.b, None] * u[ps.b] - prob.k_rad_m[ps.a, None] * u[ps.a]
        e = np.r_[0.0, xyz[1:] - prob.ant_xyz_m[:, 1:].mean(axis=0)]
        e /= np.linalg.norm(e)
        g = np.stack([G[:, 0], G @ e], axis=1)
        H = (g * ps.weight[:, None]).T @ g
        mid = 0.5 * (va.path_m[ps.a] + va.path_m[ps.b])
        blk = np.floor((mid - mid.min()) / 0.1).astype(int)
        S = np.zeros((blk.max() + 1, 2))
        np.add.at(S, blk, g * (ps.weight * r)[:, None])
        Hi = np.linalg.inv(H)
        want = np.sqrt((Hi @ S.T @ S @ Hi)[0, 0])
        assert sandwich_sigma_x(prob, va.path_m, xyz, r) == pytest.approx(want, rel=1e-9)


def test_default_sigma_is_the_larger_of_the_two():
    """``sigma='larger'`` (the default) keeps, per tag, the larger of the per-row σ and the
    sandwich; positions do not depend on the σ (the short pairs' placement: the long
    one's σ is bounded by it, ``tests/test_baseline.py``)."""
    from tagorder.pipeline import locate_bundle
    from tagorder.sim import simulate

    b = simulate("mobitagbot-prevalent", seed=3, environment="matched", n_tags=8)
    res = {k: {e.epc: e for e in locate_bundle(
        b, "default", options={"sigma": k, "baseline": "short", "sigma_pool": False}).tags}
        for k in ("model", "sandwich", "larger")}
    assert res["larger"]
    for epc, e in res["larger"].items():
        want = max(res["model"][epc].info["sigma_x_m"], res["sandwich"][epc].info["sigma_x_m"])
        assert e.info["sigma_x_m"] == want
        assert e.x_m == res["model"][epc].x_m
    assert any(res["sandwich"][k].info["sigma_x_m"] > res["model"][k].info["sigma_x_m"]
               for k in res["larger"])


def test_default_sigma_option_is_checked():
    from tagorder.localize.default import DefaultLocalizer, sandwich_sigma_x

    with pytest.raises(ValueError, match="sigma must be"):
        DefaultLocalizer(sigma="fisher")
    with pytest.raises(ValueError, match="block_m"):
        sandwich_sigma_x(None, np.zeros(1), np.zeros(3), np.zeros(1), block_m=0.0)


@pytest.mark.parametrize("track", ["straight", "turning", "still"])
def test_antenna_positions_are_the_interpolated_poses_plus_rotated_offsets(track):
    """antenna_positions (constant columns kept, one heading's cosine broadcast) equals the
    plain expression: interpolate_poses, then each port's offset rotated, to the bit."""
    from tagorder.model.geometry import antenna_positions, calibrated_poses, interpolate_poses
    from tagorder.model.survey import Antenna, Poses, Survey

    rng = np.random.default_rng(7)
    n_p = 1 if track == "still" else 60
    tp = np.arange(n_p, dtype=np.float64)
    heading = (np.full(n_p, 0.3) if track != "turning" else np.linspace(-3.0, 3.5, n_p))
    poses = Poses(time_s=tp, x_m=0.05 * tp + 0.1, y_m=np.full(n_p, 0.2),
                  z_m=np.full(n_p, -0.4) if track != "turning" else 0.01 * tp,
                  heading_rad=heading)
    offsets = {1: [0.0, 0.0, 0.45], 4: [0.1, -0.05, 1.1], 7: [-0.02, 0.3, 0.0]}
    survey = Survey(antennas={k: Antenna(offset_m=np.array(v), boresight=np.array([0, 1, 0]))
                              for k, v in offsets.items()})
    t = rng.uniform(-1.0, n_p, 5000)
    ant = rng.choice([1, 4, 7], 5000).astype(np.int32)
    pose = interpolate_poses(calibrated_poses(poses, survey), t)
    off = np.array([offsets[int(a)] for a in ant])
    c, s = np.cos(pose[:, 3]), np.sin(pose[:, 3])
    want = np.stack([pose[:, 0] + c * off[:, 0] - s * off[:, 1],
                     pose[:, 1] + s * off[:, 0] + c * off[:, 1],
                     pose[:, 2] + off[:, 2]], axis=1)
    got = antenna_positions(poses, survey, t, ant)
    assert got.shape == (5000, 3) and got.flags.c_contiguous
    assert np.array_equal(got, want)


def test_make_pairs_with_empty_and_single_rows():
    """Rows of none or one antenna make no pairs and shift nothing (each row's sorted
    steps are kept apart)."""
    from tagorder.localize.hologram.pairs import make_pairs

    rng = np.random.default_rng(8)
    rs = np.array([0, 0, 120, 121, 121, 300])
    path = np.concatenate([np.sort(rng.uniform(0, 1.0, n)) for n in np.diff(rs)])
    theta = rng.uniform(-np.pi, np.pi, rs[-1])
    ps = make_pairs(theta, path, rs, gap_m=(0.02, 0.05), max_gap_m=0.25)
    ref = [_pairs_numpy(path, rs, g, 0.004, 0.25) for g in (0.02, 0.05)]
    assert np.array_equal(ps.a, np.concatenate([r[0] for r in ref]))
    assert np.array_equal(ps.b, np.concatenate([r[1] for r in ref]))
