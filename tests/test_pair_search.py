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
        for steps in (loc.coarse_step_m, (0.04, 0.06, 0.0)):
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
