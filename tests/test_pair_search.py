"""The compiled pair search (:mod:`tagorder.localize.hologram.pairsearch`) against the
Python schedule it replaces (:func:`tagorder.localize.hologram.search`)."""

import numpy as np
import pytest

from tagorder.localize.base import NotLocatable
from tagorder.localize.hologram import Combine, Problem, search
from tagorder.localize.hologram.pairs import ABSOLUTE, make_pairs
from tagorder.localize.hologram.pairsearch import pair_search
from tagorder.localize.registry import get_method
from tagorder.pipeline.sources import MemorySource
from tagorder.sim import simulate


def _problems(preset: str, seed: int, **overrides):
    b = simulate(preset, seed=seed, **overrides)
    src = MemorySource(b)
    ctx = src.context()
    loc = get_method("default")
    for tag in src.tags():
        try:
            yield loc, loc._prepare(tag, ctx)
        except NotLocatable:
            continue


@pytest.mark.parametrize(("preset", "overrides"), [
    ("mobitagbot-prevalent", {"spacing_min_m": 0.01, "spacing_max_m": 0.03}),
    ("stpp-home", {}),  # two antenna heights, free height: the sweep runs
])
def test_compiled_search_finds_the_python_schedules_peaks(preset, overrides):
    n = 0
    for loc, (_va, prob, region) in _problems(preset, 3, **overrides):
        for steps in ((0.02, 0.03, 0.0), loc.coarse_step_m):  # adarf-l1's, default's
            ref = search(prob, region, coarse_step_m=steps, fine_step_m=loc.fine_step_m)
            got = pair_search(prob.ant_xyz_m, prob.k_rad_m, prob.pairs, region,
                              coarse_step_m=steps, fine_step_m=loc.fine_step_m)
            # the grids are shifted to a centre computed another way: ~1e-15 in values
            assert np.allclose(got.xyz_m, ref.xyz_m, rtol=0, atol=1e-9)
            assert got.value == pytest.approx(ref.value, abs=1e-12)
            assert got.sharpness == pytest.approx(ref.sharpness, abs=1e-12)
            assert got.evaluations == ref.evaluations
        n += 1
    assert n >= 15


def test_pair_search_refuses_what_it_cannot_search():
    rng = np.random.default_rng(0)
    k = 10
    theta = rng.uniform(-np.pi, np.pi, k)
    ant = np.c_[np.arange(k) * 0.01, np.zeros(k), np.zeros(k)]
    kk = np.full(k, 4 * np.pi / 0.33)
    region = np.array([[-0.2, 0.3], [0.5, 1.0], [0.0, 0.0]])
    ps = make_pairs(theta, ant[:, 0], np.array([0, k]), gap_m=0.02, mode=ABSOLUTE)
    with pytest.raises(ValueError, match="COSINE"):
        pair_search(ant, kk, ps, region)
    cos = make_pairs(theta, ant[:, 0], np.array([0, k]), gap_m=0.02)
    with pytest.raises(ValueError, match="refine_ratio"):
        pair_search(ant, kk, cos, region, refine_ratio=1.0)
    zero = make_pairs(theta, ant[:, 0], np.array([0, k]), gap_m=0.02, weight=np.zeros(k))
    with pytest.raises(ValueError, match="positive total weight"):
        pair_search(ant, kk, zero, region)
    # a one-row problem is searched like the Python schedule's
    prob = Problem(ant, kk, theta, np.ones(k), np.array([0, k]), Combine.PAIRS, pairs=cos)
    ref = search(prob, region)
    got = pair_search(ant, kk, cos, region)
    assert np.allclose(got.xyz_m, ref.xyz_m, atol=1e-9)


@pytest.mark.parametrize(("preset", "overrides"), [
    ("mobitagbot-prevalent", {"spacing_min_m": 0.01, "spacing_max_m": 0.03}),
    ("stpp-home", {}),
])
def test_lean_schedule_climbs_the_same_peak_with_a_fraction_of_the_work(preset, overrides):
    n = 0
    work = []
    deficit = []
    for loc, (_va, prob, region) in _problems(preset, 4, **overrides):
        assert loc.lean_search and loc.coarse_step_m == (0.09, 0.18, 0.0)
        ref = pair_search(prob.ant_xyz_m, prob.k_rad_m, prob.pairs, region,
                          coarse_step_m=(0.02, 0.03, 0.0), fine_step_m=loc.fine_step_m)
        got = loc._search(prob, region)
        assert abs(got.xyz_m[0] - ref.xyz_m[0]) < 0.003
        deficit.append(ref.value - got.value)
        work.append(got.evaluations / ref.evaluations)
        n += 1
    assert n >= 15
    assert np.median(work) < 0.4
    # the height ridge is flat: the lean schedule may end a little below the fine grid's
    # value there (seen: median 3e-6, at most 9e-5 with the 11-point cross; a 7-point
    # cross, which cannot step along the ridge's diagonal, stopped up to 2.7e-4 below)
    assert np.median(deficit) < 1e-5 and max(deficit) < 1e-4


def test_lean_schedule_finds_the_global_maximum_of_a_two_lobed_image():
    """Two rows on one straight path that see a tag at different places (as a strong
    reflection would), paired 10 cm apart: the image's x profile has two local maxima
    (0.29 and 0.89 m). The lean schedule returns the dense grid's global maximum."""
    from tagorder.localize.hologram.pairs import PairSet, normalise, pair_kernel

    rng = np.random.default_rng(1)
    path = np.arange(0.0, 1.2, 0.01)
    n = len(path)
    ant = np.tile(np.c_[path, np.zeros(n), np.zeros(n)], (2, 1))
    kk = np.full(2 * n, 4 * np.pi / 0.326)
    sets = []
    for r, (x, wt) in enumerate(((0.3, 1.0), (0.9, 1.3))):
        a = ant[r * n:(r + 1) * n]
        th = kk[:n] * np.linalg.norm(a - [x, 0.5, 0.0], axis=1) + rng.normal(0, 0.05, n)
        p = make_pairs(np.angle(np.exp(1j * th)), path, np.array([0, n]), gap_m=0.1,
                       weight=np.full(n, wt))
        sets.append(PairSet(p.a + r * n, p.b + r * n, p.dtheta_rad, p.weight))
    ps = PairSet(*(np.concatenate([getattr(q, f) for q in sets])
                   for f in ("a", "b", "dtheta_rad", "weight")))
    region = np.array([[-0.3, 1.5], [0.2, 1.0], [0.0, 0.0]])
    xs, ys = np.arange(-0.3, 1.5, 0.002), np.arange(0.2, 1.0, 0.005)
    grid = np.stack(np.meshgrid(xs, ys, [0.0], indexing="ij"), -1).reshape(-1, 3)
    img = normalise(pair_kernel(grid, ps, ant, kk), ps)
    best = grid[np.argmax(img)]
    prof = img.reshape(len(xs), len(ys)).max(axis=1)
    inner = (prof[1:-1] >= prof[:-2]) & (prof[1:-1] > prof[2:])
    assert inner.sum() == 2  # two lobes
    assert abs(best[0] - 0.9) < 0.02  # the stronger row's tag
    pk = pair_search(ant, kk, ps, region, coarse_step_m=(0.04, 0.06, 0.0), lean=True)
    assert abs(pk.xyz_m[0] - best[0]) < 0.004
    assert pk.value >= img.max() - 1e-3


def test_coarse_stages_in_float32_choose_the_same_peaks():
    """The default method's float32 coarse grid and sweep (they only choose where to
    refine) lead to the peaks the float64 ones lead to, and a bad precision is refused."""
    n = 0
    for loc, (_va, prob, region) in _problems("stpp-home", 5):
        kw = dict(coarse_step_m=loc.coarse_step_m, fine_step_m=loc.fine_step_m, lean=True,
                  sweep_step_m=0.1)
        hi = pair_search(prob.ant_xyz_m, prob.k_rad_m, prob.pairs, region, **kw)
        lo = pair_search(prob.ant_xyz_m, prob.k_rad_m, prob.pairs, region,
                         coarse_precision="float32", **kw)
        assert abs(lo.xyz_m[0] - hi.xyz_m[0]) < 1e-3
        assert lo.value == pytest.approx(hi.value, abs=1e-4)
        n += 1
    assert n >= 15
    with pytest.raises(ValueError, match="coarse_precision"):
        pair_search(prob.ant_xyz_m, prob.k_rad_m, prob.pairs, region,
                    coarse_precision="float16")
