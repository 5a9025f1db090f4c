"""The compiled kernels agree with the plain numpy reference, and peaks are found."""

import numpy as np
import pytest

from tagorder.localize.hologram import Combine, Grid, Problem, image, image_reference, search


def random_problem(rng, combine, k_virt=60, rows=4, robust=True):
    ant = np.column_stack([rng.uniform(-0.5, 1.5, k_virt), rng.normal(0, 0.01, k_virt),
                           rng.uniform(0.2, 0.7, k_virt)])
    f = rng.choice(920.625e6 + 250e3 * np.arange(16), k_virt)
    row = np.sort(rng.integers(0, rows, k_virt))
    row_start = np.concatenate(([0], np.cumsum(np.bincount(row, minlength=rows))))
    theta = rng.uniform(-np.pi, np.pi, k_virt)
    w = rng.uniform(0.2, 1.5, k_virt)
    pairs = None
    if combine is Combine.PAIRS:
        from tagorder.localize.hologram.pairs import ABSOLUTE, COSINE, make_pairs

        pairs = make_pairs(theta, np.arange(k_virt) * 0.01, row_start, gap_m=0.02,
                           weight=w, mode=ABSOLUTE if robust else COSINE)
    return Problem(ant, 4 * np.pi * f / 299792458.0, theta, w, row_start.astype(np.int64),
                   combine, 0.1, robust, pairs)


@pytest.mark.parametrize("combine", list(Combine))
@pytest.mark.parametrize("robust", [True, False])
def test_kernel_matches_numpy_reference(combine, robust):
    rng = np.random.default_rng(3)
    for _ in range(5):
        prob = random_problem(rng, combine, robust=robust)
        grid = Grid.regular(np.array([[0.0, 1.0], [0.8, 1.2], [0.3, 0.5]]), 0.05)
        np.testing.assert_allclose(image(prob, grid), image_reference(prob, grid),
                                   rtol=1e-9, atol=1e-9)


def test_pairs_problems_are_checked_and_pair_within_rows():
    from tagorder.localize.hologram.pairs import make_pairs

    rng = np.random.default_rng(1)
    with pytest.raises(ValueError, match="PAIRS"):
        random_problem(rng, Combine.GROUPED).__class__(
            np.zeros((2, 3)), np.ones(2), np.zeros(2), np.ones(2), np.array([0, 2]),
            Combine.PAIRS)
    path = np.array([0.0, 0.01, 0.02, 0.05, 0.0, 0.03])
    ps = make_pairs(np.zeros(6), path, np.array([0, 4, 6]), gap_m=0.02, tolerance_m=0.0)
    # row 0: 0→2 (0.02), 1→3 (0.04), 2→3 (0.03); 3 has none; row 1: 4→5 (0.03)
    assert list(zip(ps.a, ps.b, strict=True)) == [(0, 2), (1, 3), (2, 3), (4, 5)]
    ps = make_pairs(np.zeros(6), path, np.array([0, 4, 6]), gap_m=0.01, tolerance_m=0.0)
    assert (2, 3) not in list(zip(ps.a, ps.b, strict=True))  # 0.03 > 2 × gap: a hole


def test_grid_shapes_and_refinement():
    g = Grid.regular(np.array([[0.0, 1.0], [0.5, 0.7], [0.4, 0.4]]), 0.1)
    assert g.shape == (11, 3, 1)
    assert g.points().shape == (33, 3)
    fine = Grid.around(np.array([0.5, 0.6, 0.4]), np.array([0.02, 0.02, 0.0]), 0.005)
    assert fine.shape == (9, 9, 1)
    np.testing.assert_allclose(fine.points().mean(axis=0), [0.5, 0.6, 0.4])
    with pytest.raises(ValueError):
        Grid.regular(np.array([[1.0, 0.0], [0, 1], [0, 1]]), 0.1)


def test_peak_found_with_subgrid_precision_and_offsets_per_row():
    """A noiseless synthetic tag with random per-row offsets: the grouped image peaks at
    the tag within a millimetre, far below the 2 cm coarse step."""
    rng = np.random.default_rng(0)
    tag = np.array([0.537, 1.013, 0.45])
    x = np.linspace(-0.2, 1.3, 120)
    freqs = 920.625e6 + 250e3 * np.arange(8)
    ants, ks, th, rows = [], [], [], []
    for r, f in enumerate(freqs):
        a = np.column_stack([x, np.zeros_like(x), np.full_like(x, 0.3)])
        k = 4 * np.pi * f / 299792458.0
        d = np.linalg.norm(a - tag, axis=1)
        ants.append(a)
        ks.append(np.full(len(x), k))
        th.append(np.angle(np.exp(1j * (k * d + rng.uniform(0, 2 * np.pi)))))
        rows.append(np.full(len(x), r))
    row_start = np.arange(0, len(freqs) * len(x) + 1, len(x))
    prob = Problem(np.vstack(ants), np.concatenate(ks), np.concatenate(th),
                   np.ones(len(freqs) * len(x)), row_start, Combine.GROUPED)
    pk = search(prob, np.array([[0.0, 1.2], [0.8, 1.2], [0.45, 0.45]]))
    assert abs(pk.xyz_m[0] - tag[0]) < 1e-3
    assert abs(pk.xyz_m[1] - tag[1]) < 5e-3
    assert pk.value > 0.99
    # coherent combination across rows is spoiled by the offsets (why rows exist)
    coh = Problem(prob.ant_xyz_m, prob.k_rad_m, prob.theta_rad, prob.weight, row_start,
                  Combine.COHERENT)
    assert search(coh, np.array([[0.0, 1.2], [0.8, 1.2], [0.45, 0.45]])).value < 0.9


def test_point_objective_matches_kernel():
    from tagorder.localize.hologram.point import grouped_value

    rng = np.random.default_rng(5)
    prob = random_problem(rng, Combine.GROUPED)
    pts = rng.uniform([0, 0.8, 0.3], [1, 1.2, 0.5], (20, 3))
    np.testing.assert_allclose([grouped_value(prob, p) for p in pts], image(prob, pts),
                               rtol=1e-9)


def _two_height_problem(rng, tag, *, noise_rad=0.1, reads=400):
    """A tag read from two antenna heights along a straight path in continuous motion
    (every read at its own position), per-row offsets and thermal noise."""
    freqs = 920.625e6 + 250e3 * np.arange(16)
    t = np.sort(rng.uniform(0, 1, reads))
    x = tag[0] - 0.6 + 1.2 * t
    port = rng.integers(0, 2, reads)
    ch = (t * 60).astype(int) % 16
    ant = np.column_stack([x, np.zeros(reads), np.where(port == 0, 0.45, 1.10)])
    k = 4 * np.pi * freqs[ch] / 299792458.0
    row = port * 16 + ch
    off = rng.uniform(0, 2 * np.pi, 32)
    d = np.linalg.norm(ant - tag, axis=1)
    th = np.angle(np.exp(1j * (k * d + off[row] + rng.normal(0, noise_rad, reads))))
    o = np.argsort(row, kind="stable")
    row_start = np.concatenate(([0], np.cumsum(np.bincount(row, minlength=32))))
    return Problem(ant[o], k[o], th[o], np.ones(reads), row_start.astype(np.int64),
                   Combine.GROUPED)


def test_search_finds_the_full_grid_peak_on_the_height_ridge():
    """Seen from a straight path, a tag's image has a flat ridge along a circle in (y, z);
    the coarse-to-fine search must end on the full 5 mm grid's peak (within 1 cm, or at
    least as high) with a tenth of its work or less."""
    from tagorder.localize.hologram.peak import _subgrid

    rng = np.random.default_rng(11)
    region = np.array([[0.2, 0.8], [0.85, 1.15], [0.1, 0.8]])
    for _ in range(8):
        tag = np.array([rng.uniform(0.4, 0.6), rng.uniform(0.95, 1.05), rng.uniform(0.2, 0.7)])
        prob = _two_height_problem(rng, tag)
        full = Grid.regular(region, 0.005)
        img = image(prob, full, precision="float32").reshape(full.shape)
        idx = full.unravel(int(np.argmax(img)))
        ref = _subgrid(img, full, idx)
        pk = search(prob, region)
        assert np.linalg.norm(pk.xyz_m - ref) <= 0.01 or pk.value >= float(img[idx]) - 1e-4
        assert abs(pk.xyz_m[0] - tag[0]) < 0.01
        assert pk.evaluations * 10 <= full.size * prob.n_virtual


@pytest.mark.parametrize("maxiter", [600, 10])  # converged, and stopped by maxiter
@pytest.mark.parametrize("region", [
    np.array([[0.2, 0.8], [0.85, 1.15], [0.1, 0.8]]),   # 3D
    np.array([[0.2, 0.8], [0.85, 1.15], [0.45, 0.45]]),  # height known
])
def test_compiled_nelder_mead_equals_scipy(region, maxiter):
    from scipy.optimize import minimize

    from tagorder.localize.hologram.point import grouped_value, refine_grouped

    rng = np.random.default_rng(4)
    free = region[:, 1] > region[:, 0]
    for _ in range(6):
        tag = np.array([rng.uniform(0.4, 0.6), rng.uniform(0.95, 1.05), 0.45])
        prob = _two_height_problem(rng, tag, reads=200)
        x0 = tag + rng.normal(0, 0.004, 3)
        x0[~free] = region[~free, 0]

        def f(v, x0=x0, prob=prob):
            p = x0.copy()
            p[free] = v
            return -grouped_value(prob, np.clip(p, region[:, 0], region[:, 1]))

        v0 = x0[free]
        simplex = np.vstack([v0] + [v0 + 0.003 * e for e in np.eye(len(v0))])
        ref = minimize(f, v0, method="Nelder-Mead",
                       options={"xatol": 5e-5, "fatol": 1e-9, "maxiter": maxiter,
                                "initial_simplex": simplex})
        xyz, value, it = refine_grouped(prob, x0, region, maxiter=maxiter)
        np.testing.assert_allclose(xyz[free], np.clip(ref.x, region[free, 0],
                                                      region[free, 1]), atol=1e-9)
        assert value == pytest.approx(-ref.fun, abs=1e-12)
        assert it == ref.nit


def test_pair_kernel_split_over_threads_equals_one_call(monkeypatch):
    """A grid split into tile ranges on two threads gives the single call's sums exactly,
    in both precisions, and both match the numpy reference."""
    import numba

    from tagorder.localize.hologram import pairs

    if numba.config.NUMBA_NUM_THREADS < 2:
        pytest.skip("one numba thread: the split path is never taken")
    rng = np.random.default_rng(11)
    prob = random_problem(rng, Combine.PAIRS, k_virt=90, robust=False)
    pts = Grid.regular(np.array([[0.0, 1.0], [0.8, 1.2], [0.3, 0.5]]), 0.02).points()
    args = (pts, prob.pairs, prob.ant_xyz_m, prob.k_rad_m)
    for dtype in (np.float64, np.float32):
        one = pairs.pair_kernel(*args, dtype=dtype)
        monkeypatch.setattr(pairs, "PARALLEL_TILES", 4)
        old = numba.get_num_threads()
        numba.set_num_threads(min(2, numba.config.NUMBA_NUM_THREADS))
        try:
            split = pairs.pair_kernel(*args, dtype=dtype)
        finally:
            numba.set_num_threads(old)
            monkeypatch.setattr(pairs, "PARALLEL_TILES", 64)  # the next ``one`` unsplit
        np.testing.assert_array_equal(split, one)
        ref = pairs.pair_reference(*args[:1], prob.ant_xyz_m, prob.k_rad_m, prob.pairs)
        np.testing.assert_allclose(one, ref, rtol=1e-4 if dtype is np.float32 else 1e-9,
                                   atol=1e-3 if dtype is np.float32 else 1e-9)


def _grid_numpy(center, hw, step, region):
    """Grid.around as it was written with numpy arrays (meshgrid points)."""
    c = np.asarray(center, dtype=np.float64)
    hw = np.broadcast_to(np.asarray(hw, dtype=np.float64), (3,))
    reg = np.stack([c - hw, c + hw], axis=1)
    reg[:, 0] = np.maximum(reg[:, 0], region[:, 0])
    reg[:, 1] = np.minimum(reg[:, 1], region[:, 1])
    reg[:, 1] = np.maximum(reg[:, 1], reg[:, 0])
    steps = np.where(hw > 0, np.broadcast_to(np.asarray(step, dtype=float), (3,)), 1.0)
    axes = []
    for (lo, hi), st in zip(reg, steps, strict=True):
        n = int(np.floor((hi - lo) / st + 1e-9)) + 1
        axes.append(0.5 * (lo + hi) + (np.arange(n) - (n - 1) / 2.0) * st)
    mesh = np.meshgrid(*axes, indexing="ij")
    return np.stack([m.ravel() for m in mesh], axis=1)


def test_refinement_grids_are_bit_identical_to_the_numpy_construction():
    """Grid.around on Python floats (the search builds ten grids per tag) gives exactly
    the points of the numpy construction it replaced, clipped regions and collapsed axes
    included."""
    rng = np.random.default_rng(5)
    region = np.array([[-0.6, 1.9], [0.8, 1.2], [0.1, 1.45]])
    for _ in range(300):
        c = rng.uniform(region[:, 0] - 0.05, region[:, 1] + 0.05)
        hw = rng.choice([0.0, 0.002, 0.0067, 0.02, 0.2], 3)
        step = rng.choice([0.002, 0.0022, 0.0067, 0.02], 3)
        got = Grid.around(c, hw, step, region).points()
        np.testing.assert_array_equal(got, _grid_numpy(c, hw, step, region))
