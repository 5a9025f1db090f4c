"""STPP (NSDI 2015): phase profiles, V-zone detection, nadir fit, X and Y ordering."""

from __future__ import annotations

import numpy as np
import pytest

from tagorder import C_M_S
from tagorder.localize import Context, get_method
from tagorder.localize.stpp import (
    STPP,
    build_reference,
    detect_vzone,
    fit_nadir,
    phase_profiles,
    stitch_channels,
)
from tagorder.localize.stpp.channels import pi_flip_fraction
from tagorder.localize.stpp.profile import Profile
from tagorder.localize.stpp.yorder import compare
from tagorder.model import Antenna, Poses, Reads, Survey
from tagorder.model.geometry import resolve_antenna_positions

TWO_PI = 2 * np.pi
F0 = 922.625e6


def synthetic_pass(seed: int, *, xs: np.ndarray, dist_m: np.ndarray | float = 1.0,
                   speed: float = 0.3, rate_hz: float = 400.0, noise: float = 0.1,
                   speed_variation: float = 0.0, freqs: tuple[float, ...] = (F0,),
                   dwell_s: float = 0.2, pi_flips: bool = False, beam_m: float = 1.2,
                   ) -> tuple[Reads, Context]:
    """An antenna moving along +x past tags at ``xs`` (perpendicular distances ``dist_m``),
    slotted reads shared among the tags in view, per-tag and per-channel offsets."""
    rng = np.random.default_rng(seed)
    n = len(xs)
    dist = np.broadcast_to(np.asarray(dist_m, dtype=float), (n,))
    x0, x1 = xs.min() - 1.5, xs.max() + 1.5
    tt = np.linspace(0.0, 1.6 * (x1 - x0) / speed, 6000)
    sp = speed * (1 + speed_variation * np.sin(TWO_PI * tt / 3.1 + rng.uniform(0, TWO_PI)))
    xx = x0 + np.concatenate(([0.0], np.cumsum(np.diff(tt) * sp[1:])))
    stop = int(np.searchsorted(xx, x1))
    tt, xx = tt[:stop], xx[:stop]
    times = np.sort(rng.uniform(0, tt[-1], int(rate_hz * tt[-1])))
    ax = np.interp(times, tt, xx)
    tag_off = rng.uniform(0, TWO_PI, n)
    ch_off = rng.uniform(0, TWO_PI, len(freqs))
    hop = np.concatenate([rng.permutation(len(freqs))
                          for _ in range(int(times[-1] / (dwell_s * len(freqs))) + 2)])
    rows_t, rows_i, rows_f, rows_p = [], [], [], []
    for k, t in enumerate(times):
        vis = np.flatnonzero(np.abs(ax[k] - xs) < beam_m)
        if len(vis) == 0:
            continue
        i = int(rng.choice(vis))
        ch = int(hop[int(t // dwell_s)])
        d = np.hypot(dist[i], ax[k] - xs[i])
        ph = 4 * np.pi * d * freqs[ch] / C_M_S + tag_off[i] + ch_off[ch] + rng.normal(0, noise)
        if pi_flips and rng.random() < 0.5:
            ph += np.pi
        rows_t.append(t)
        rows_i.append(i)
        rows_f.append(freqs[ch])
        rows_p.append(ph % TWO_PI)
    epc = np.array([f"E2{i:04X}" for i in rows_i])
    reads = Reads.from_columns(time_s=np.array(rows_t), epc=epc,
                               antenna=np.ones(len(rows_t), dtype=int),
                               frequency_hz=np.array(rows_f), phase_rad=np.array(rows_p))
    zeros = np.zeros_like(tt)
    poses = Poses(time_s=tt, x_m=xx, y_m=zeros, z_m=zeros, heading_rad=zeros)
    survey = Survey(antennas={1: Antenna(offset_m=np.zeros(3), boresight=np.array([0, 1.0, 0]))})
    reads = resolve_antenna_positions(reads, poses, survey)
    region = np.array([[x0, x1], [dist.min() - 0.05, dist.max() + 0.05], [0.0, 0.0]])
    return reads, Context(survey=survey, poses=poses, region_m=region)


def epc_of(i: int) -> str:
    return f"E2{i:04X}"


def exact_accuracy(estimates, xs: np.ndarray) -> float:
    order = [e.epc for e in sorted(estimates, key=lambda e: (e.order_key, e.epc))]
    truth = [epc_of(i) for i in np.argsort(xs)]
    hits = sum(a == b for a, b in zip(order, truth, strict=False))
    return hits / len(xs)


# --------------------------------------------------------------------------- V-zone
def _single_profile(seed: int, x_tag: float, **kw) -> tuple[Profile, Context]:
    reads, ctx = synthetic_pass(seed, xs=np.array([x_tag]), **kw)
    (tag,) = list(reads.by_tag())
    (prof,) = phase_profiles(tag)
    return prof, ctx


@pytest.mark.parametrize("window,variation,degree,tol_m", [
    (None, 0.0, 2, 0.005), (1, 0.0, 2, 0.005), (3, 0.0, 2, 0.005), (5, 0.0, 2, 0.005),
    (5, 0.25, 3, 0.02),
])
def test_vzone_found_and_nadir_located(window: int | None, variation: float, degree: int,
                                       tol_m: float) -> None:
    """A synthetic pass with a known perpendicular point: DTW brackets it and the fitted
    minimum lands on it (a varying speed needs the cubic term)."""
    for seed in range(3):
        x_tag = 0.37 + 0.1 * seed
        prof, _ = _single_profile(seed, x_tag, speed_variation=variation, rate_hz=60)
        dt = float(np.median(np.diff(prof.time_s)))
        ref = build_reference(distance_m=1.0, speed_m_s=0.3, wavelength_m=C_M_S / F0, dt_s=dt,
                              periods=4, n_offsets=8, window=window, fit_rise_rad=np.pi)
        vz = detect_vzone(prof, ref, weight="reference", distance="bounds")
        # the matched window brackets the tag
        assert prof.path_m[vz.lo] < x_tag < prof.path_m[vz.hi]
        fit = fit_nadir(prof, vz.lo, vz.hi, vz.bottom, degree=degree)
        assert fit.ok
        x_hat = float(np.interp(fit.time_s, prof.time_s, prof.path_m))
        assert abs(x_hat - x_tag) < tol_m


def test_reference_profile_geometry() -> None:
    lam = C_M_S / F0
    ref = build_reference(distance_m=0.3, speed_m_s=0.3, wavelength_m=lam, dt_s=0.01,
                          periods=4, n_offsets=4, window=5, fit_rise_rad=np.pi)
    mid = (len(ref.time_s) - 1) // 2
    assert ref.time_s[mid] == 0.0
    # offset 0 row: θ = 4π·l/λ mod 2π, symmetric around the perpendicular point
    np.testing.assert_allclose(ref.phases[0], ref.phases[0][::-1], atol=1e-9)
    # 4 periods in total: the phase rises by 2 turns on each side
    x_end = 0.3 * ref.time_s[-1]
    rise = 4 * np.pi * (np.hypot(0.3, x_end) - 0.3) / lam
    assert rise == pytest.approx(4 * np.pi, abs=0.2)
    lo, hi = ref.core
    assert lo < mid < hi
    assert ref.half_path_m == pytest.approx(np.sqrt((0.3 + lam / 4) ** 2 - 0.09))
    assert len(ref.segments) == 4


# --------------------------------------------------------------------------- X order
@pytest.mark.parametrize("kw", [dict(), dict(speed_variation=0.3), dict(pi_flips=True),
                                dict(window=None)])
def test_stpp_orders_a_synthetic_shelf(kw: dict) -> None:
    opts = {"window": kw.pop("window")} if "window" in kw else {}
    accs = []
    for seed in range(3):
        rng = np.random.default_rng(50 + seed)
        xs = np.cumsum(rng.uniform(0.03, 0.08, 12))
        reads, ctx = synthetic_pass(seed, xs=xs, **kw)
        est, unplaced = STPP(**opts).locate(reads.by_tag(), ctx)
        assert not unplaced
        assert all(0.0 <= e.confidence <= 1.0 for e in est)
        assert all(e.x_m is None for e in est)
        accs.append(exact_accuracy(est, xs))
    assert np.mean(accs) >= 0.95


def test_hopping_channels_are_stitched() -> None:
    freqs = tuple(F0 + 250e3 * np.arange(-6, 10))
    rng = np.random.default_rng(9)
    xs = np.cumsum(rng.uniform(0.05, 0.1, 10))
    reads, ctx = synthetic_pass(4, xs=xs, freqs=freqs)
    est, unplaced = STPP().locate(reads.by_tag(), ctx)
    assert not unplaced
    assert exact_accuracy(est, xs) >= 0.9


def test_stitch_recovers_channel_offsets() -> None:
    rng = np.random.default_rng(1)
    n = 600
    t = np.sort(rng.uniform(0, 6, n))
    ch = (t // 0.2).astype(int) % 7
    true_off = rng.uniform(0, TWO_PI, 7)
    smooth = 3.0 * np.sin(t)  # a slowly varying phase
    th = np.mod(smooth + true_off[ch] + rng.normal(0, 0.05, n), TWO_PI)
    out, off = stitch_channels(t, th, ch)
    busiest = int(np.bincount(ch).argmax())
    err = np.angle(np.exp(1j * (off - (true_off - true_off[busiest]))))
    assert np.max(np.abs(err)) < 0.15
    res = np.angle(np.exp(1j * (out - smooth - true_off[busiest])))
    assert np.median(np.abs(res)) < 0.15


def test_pi_flip_detection() -> None:
    xs = np.array([0.1, 0.2, 0.3])
    flat, _ = synthetic_pass(0, xs=xs)
    flipped, _ = synthetic_pass(0, xs=xs, pi_flips=True)
    assert pi_flip_fraction(list(flat.by_tag())) < 0.1
    assert pi_flip_fraction(list(flipped.by_tag())) > 0.35


def test_moving_tags_past_a_still_antenna_order_by_time() -> None:
    """Tag-moving case with one still pose: the order falls back to the nadir time."""
    rng = np.random.default_rng(5)
    xs = np.cumsum(rng.uniform(0.08, 0.12, 8))
    reads, ctx = synthetic_pass(2, xs=xs)
    still = reads.with_positions(np.zeros((len(reads), 3)))
    ctx = Context(survey=ctx.survey, poses=Poses.still(), region_m=ctx.region_m)
    est, unplaced = STPP(speed_m_s=0.3).locate(still.by_tag(), ctx)
    assert not unplaced
    assert {e.info["order_axis"] for e in est} == {"time_s"}
    assert exact_accuracy(est, xs) >= 0.85


# --------------------------------------------------------------------------- Y order
def test_compare_metrics() -> None:
    sp = np.array([1.0, 2.0, 3.0, np.nan])
    sq = np.array([2.0, 3.0, 1.0, 4.0])
    o, g, n = compare(sp, sq)
    assert n == 3
    assert o == pytest.approx(2 * 4 / 3)  # two of three shared segments rise less in P
    assert g == pytest.approx((1 + 1 + 2) * 4 / 3)


def test_y_order_follows_distance_from_the_path() -> None:
    hits = []
    for seed in range(3):
        rng = np.random.default_rng(seed)
        dist = np.array([0.3, 0.4, 0.5, 0.6, 0.7])
        rng.shuffle(dist)
        xs = np.arange(5) * 0.25
        reads, ctx = synthetic_pass(seed, xs=xs, dist_m=dist, rate_hz=300)
        est, _ = STPP().locate(reads.by_tag(), ctx)
        by = {e.epc: e.info["y_rank"] for e in est}
        truth = np.argsort(np.argsort(dist))
        hits += [by[epc_of(i)] == truth[i] for i in range(5)]
    assert np.mean(hits) >= 0.8


# --------------------------------------------------------------------------- robustness
def test_a_tag_with_two_reads_is_unplaced_not_a_crash() -> None:
    xs = np.array([0.1, 0.2, 0.3, 0.4])
    reads, ctx = synthetic_pass(0, xs=xs)
    keep = reads.epc != epc_of(2)
    keep[np.flatnonzero(reads.epc == epc_of(2))[:2]] = True
    est, unplaced = STPP().locate(reads.take(keep).by_tag(), ctx)
    assert set(unplaced) == {epc_of(2)}
    assert "2 reads" in unplaced[epc_of(2)]
    assert len(est) == 3


def test_only_bad_tags() -> None:
    xs = np.array([0.1])
    reads, ctx = synthetic_pass(0, xs=xs)
    est, unplaced = STPP().locate(reads.take(np.arange(3)).by_tag(), ctx)
    assert est == [] and len(unplaced) == 1


def test_registry_and_options() -> None:
    m = get_method("stpp", window=3)
    assert isinstance(m, STPP) and m.window == 3 and m.locates is False
    with pytest.raises(TypeError, match="unknown options"):
        get_method("stpp", windoww=3)
    with pytest.raises(ValueError, match="window"):
        STPP(window=0)
    with pytest.raises(ValueError, match="half_wave"):
        STPP(half_wave="maybe")


# --------------------------------------------------------------------------- simulator
def test_stpp_orders_simulated_conveyor_scenes() -> None:
    """The tag-moving case (belt at 0.3 m/s past a fixed antenna, written in the belt's
    frame), 10 tags 10 cm apart, 6 seeds: measured 100 % exact; threshold with margin."""
    from tagorder.pipeline import locate_bundle
    from tagorder.sim import simulate

    hits = total = 0
    for seed in range(6):
        b = simulate("stpp-conveyor", seed=seed, n_tags=10)
        res = locate_bundle(b, "stpp")
        assert not res.unplaced
        xs = {str(e): p[0] for e, p in zip(b.truth.epc, b.truth.xyz_m, strict=True)}
        truth = sorted(xs, key=xs.get)
        order = [t.epc for t in sorted(res.tags, key=lambda t: t.rank)]
        hits += sum(a == c for a, c in zip(order, truth, strict=True))
        total += len(truth)
        assert all(isinstance(t.info["y_rank"], int) for t in res.tags)
    assert hits / total >= 0.9


def test_stpp_library_scene_with_misplaced_books() -> None:
    from tagorder.order import find_misplaced
    from tagorder.pipeline import locate_bundle
    from tagorder.sim import simulate

    b = simulate("stpp-library", seed=2, n_misplaced=2)
    res = locate_bundle(b, "stpp")
    order = [t.epc for t in sorted(res.tags, key=lambda t: t.rank)]
    found = find_misplaced(order, b.catalog.expected_order())
    assert set(found) == set(b.truth.misplaced)


def test_long_profiles_are_decimated_for_the_match(monkeypatch) -> None:
    from tagorder.localize.stpp import core

    monkeypatch.setattr(core, "MAX_CELLS", 3000)
    rng = np.random.default_rng(8)
    xs = np.cumsum(rng.uniform(0.05, 0.1, 8))
    reads, ctx = synthetic_pass(1, xs=xs)
    for window in (5, None):
        est, unplaced = STPP(window=window).locate(reads.by_tag(), ctx)
        assert not unplaced
        assert exact_accuracy(est, xs) >= 0.85


def test_a_slow_pass_keeps_the_reference_short() -> None:
    ref = build_reference(distance_m=1.0, speed_m_s=0.001, wavelength_m=C_M_S / F0,
                          dt_s=0.01, periods=4, n_offsets=2, window=5, fit_rise_rad=np.pi)
    assert len(ref.time_s) <= 2 * core_max() + 1


def core_max() -> int:
    from tagorder.localize.stpp import core

    return core.MAX_REF_HALF


def test_scan_candidates_only_for_sparse_profiles():
    """The reference scan's candidates compete only where DTW and the quadratic cannot be
    trusted alone: few reads in the core, many ambiguous steps, or 2θ (π ambiguity). A
    dense profile with a couple of fade jumps is not sparse (in the prevalent room the
    scan's biased nadir won there: 0.78 exact on the library shelf instead of 0.94)."""
    from tagorder.localize.stpp.core import SPARSE_READS, STPP
    from tagorder.localize.stpp.vzone import VZone

    def profile(phase):
        n = len(phase)
        t = np.arange(n, dtype=float)
        return Profile(antenna=1, time_s=t, phase_rad=np.mod(phase, 2 * np.pi),
                       path_m=0.01 * t, yz_m=np.zeros((n, 2)), freq_hz=920e6,
                       n_channels=1)

    smooth = 0.02 * (np.arange(30) - 15.0) ** 2
    whole = VZone(lo=0, hi=29, bottom=15, cost=0.0, offset_index=0)
    faded = smooth.copy()
    faded[[8, 20]] += 2.5  # two fades: four steps above π/2 of 29
    assert not STPP._sparse(profile(smooth), whole, 1.0)
    assert not STPP._sparse(profile(faded), whole, 1.0)
    assert STPP._sparse(profile(smooth), whole, 2.0)  # 2θ
    few = VZone(lo=0, hi=SPARSE_READS - 2, bottom=5, cost=0.0, offset_index=0)
    assert STPP._sparse(profile(smooth), few, 1.0)
    jumpy = smooth + np.where(np.arange(30) % 2 == 1, 2.0, 0.0)  # every step ambiguous
    assert STPP._sparse(profile(jumpy), whole, 1.0)


def _dense_pass(noise_rad: float, seed: int = 0) -> tuple[Profile, float]:
    """One dense single-channel profile: the antenna moves 1 m at 0.1 m/s past a tag at
    x = 0.3 m, 0.9 m from its path (2000 reads, Gaussian phase noise)."""
    rng = np.random.default_rng(seed)
    lam = C_M_S / F0
    t = np.linspace(0.0, 10.0, 2000)
    s = 0.1 * t
    phase = 4 * np.pi / lam * np.hypot(0.9, s - 0.3) + 1.3 + rng.normal(0, noise_rad, len(t))
    return Profile(antenna=1, time_s=t, phase_rad=np.mod(phase, 2 * np.pi), path_m=s,
                   yz_m=np.zeros((len(t), 2)), freq_hz=F0, n_channels=1), 0.3


@pytest.mark.parametrize("noise_rad", [0.1, 0.9])
def test_scan_competes_on_dense_profiles_when_the_reads_refute_dtw(monkeypatch, noise_rad):
    """A dense profile (not sparse) where DTW's only candidate is a stretch 50 cm from the
    V-zone (as on the real D1 recordings, stop-and-go with ~30 000 reads per profile). With
    clean reads the reference fits them at the true nadir (peak ~1) and hardly at DTW's,
    so the scan's candidates compete and win; the gate of session 4 (``'sparse'``) kept
    DTW's. With reads the reference fits nowhere well (0.9 rad noise: peak ~0.67, as in
    the prevalent room) the peak is no evidence, and DTW's candidate stays."""
    from tagorder.localize.stpp import core
    from tagorder.localize.stpp.vzone import VZone

    profile, x_true = _dense_pass(noise_rad)
    ref = build_reference(distance_m=0.9, speed_m_s=0.1, wavelength_m=C_M_S / F0,
                          dt_s=0.005, periods=4, n_offsets=8, window=5,
                          fit_rise_rad=np.pi)
    s = profile.path_m
    wrong = VZone(lo=int(np.searchsorted(s, 0.7)), hi=int(np.searchsorted(s, 0.9)),
                  bottom=int(np.searchsorted(s, 0.8)), cost=0.5, offset_index=0)
    monkeypatch.setattr(core, "vzone_candidates", lambda *a, **k: [wrong])
    x = {}
    for mode in core.SCAN_COMPETE:
        loc = core.STPP(scan_compete=mode)
        assert not loc._sparse(profile, loc._scan_candidate(profile, ref, [wrong]), 1.0)
        best = loc._candidates(profile, ref)
        assert best is not None
        x[mode] = float(np.interp(best[2].time_s, profile.time_s, s))
    assert abs(x["sparse"] - x_true) > 0.3  # the old gate: DTW's wrong stretch
    if noise_rad < 0.5:
        assert abs(x["sparse-or-refuted"] - x_true) < 0.02
        assert abs(x["always"] - x_true) < 0.02
    else:
        assert x["sparse-or-refuted"] == x["sparse"]


def test_refuted_needs_a_good_peak_and_dtw_outside_its_main_lobe():
    from tagorder.localize.stpp.core import GOOD_FIT_RAD, STPP

    good = np.exp(-0.5 * GOOD_FIT_RAD ** 2) + 0.01
    score = np.array([0.5, 0.9, -1.0])  # the second is DTW's choice; the third failed
    assert STPP._refuted(score, np.array([0.9, 0.3, 0.95]), 0.95)
    assert not STPP._refuted(score, np.array([0.1, 0.6, 0.1]), 0.95)  # inside the lobe
    assert not STPP._refuted(score, np.array([0.9, 0.1, 0.95]), good - 0.02)  # poor peak
    assert STPP._refuted(np.array([-1.0]), np.array([0.0]), good)  # DTW has nothing
    with pytest.raises(ValueError):
        STPP(scan_compete="never")
