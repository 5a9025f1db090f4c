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
    return Problem(ant, 4 * np.pi * f / 299792458.0, rng.uniform(-np.pi, np.pi, k_virt),
                   rng.uniform(0.2, 1.5, k_virt), row_start.astype(np.int64), combine,
                   0.1, robust)


@pytest.mark.parametrize("combine", list(Combine))
@pytest.mark.parametrize("robust", [True, False])
def test_kernel_matches_numpy_reference(combine, robust):
    rng = np.random.default_rng(3)
    for _ in range(5):
        prob = random_problem(rng, combine, robust=robust)
        grid = Grid.regular(np.array([[0.0, 1.0], [0.8, 1.2], [0.3, 0.5]]), 0.05)
        np.testing.assert_allclose(image(prob, grid), image_reference(prob, grid),
                                   rtol=1e-9, atol=1e-9)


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
