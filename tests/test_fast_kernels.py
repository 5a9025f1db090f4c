"""The fast kernels (hologram/fast.py) equal the plain numpy reference, and float32 keeps
peak positions within 0.1 mm of float64."""

import numpy as np
import pytest

from tagorder.localize.hologram import Combine, Grid, Problem, fast, image, image_reference
from tagorder.localize.hologram.peak import _subgrid

C = 299792458.0
CHINA = 920.625e6 + 250e3 * np.arange(16)


def stop_and_go_problem(rng, combine=Combine.GROUPED, *, n_stops=20, freqs=CHINA,
                        ports=((0.0, 0.3),), missing=0.0, tag=None, noise=0.0, mult=1):
    """Virtual antennas as the preprocess makes them for a stop-and-go survey: every
    channel read at the same stop positions, one row per (port, channel)."""
    tag = np.array([0.6, 1.0, 0.45]) if tag is None else tag
    xs = np.sort(rng.uniform(0.0, 1.2, n_stops))
    ant, ks, th, w, rows = [], [], [], [], []
    r = 0
    for _, z in ports:
        stops = np.column_stack([xs, rng.normal(0, 0.002, n_stops), np.full(n_stops, z)])
        for f in freqs:
            keep = rng.uniform(size=n_stops) >= missing
            if not keep.any():
                continue
            a = stops[keep]
            k = mult * 4 * np.pi * f / C
            d = np.linalg.norm(a - tag, axis=1)
            ant.append(a)
            ks.append(np.full(len(a), k))
            th.append(np.angle(np.exp(1j * (k * d + rng.uniform(0, 2 * np.pi)
                                            + rng.normal(0, noise, len(a))))))
            w.append(rng.uniform(0.2, 1.5, len(a)))
            rows.append(np.full(len(a), r))
            r += 1
    rows = np.concatenate(rows)
    row_start = np.concatenate(([0], np.cumsum(np.bincount(rows))))
    return Problem(np.vstack(ant), np.concatenate(ks), np.concatenate(th), np.concatenate(w),
                   row_start.astype(np.int64), combine)


def continuous_problem(rng, combine=Combine.GROUPED, k_virt=300, rows=32):
    ant = np.column_stack([rng.uniform(-0.2, 1.4, k_virt), rng.normal(0, 0.01, k_virt),
                           rng.choice([0.3, 0.6], k_virt)])
    row = np.sort(rng.integers(0, rows, k_virt))
    f = CHINA[row % 16]
    row_start = np.concatenate(([0], np.cumsum(np.bincount(row, minlength=rows))))
    return Problem(ant, 4 * np.pi * f / C, rng.uniform(-np.pi, np.pi, k_virt),
                   rng.uniform(0.2, 1.5, k_virt), row_start.astype(np.int64), combine)


GRID = Grid.regular(np.array([[0.0, 1.2], [0.8, 1.2], [0.3, 0.6]]), 0.04)


@pytest.mark.parametrize("combine", [Combine.GROUPED, Combine.COHERENT])
@pytest.mark.parametrize("path", ["dense", "direct"])
@pytest.mark.parametrize("case", ["one-port", "two-ports", "missing", "uneven", "fcc"])
def test_fast_float64_equals_reference(combine, path, case):
    rng = np.random.default_rng(hash(case) % 2**32)
    kw = {"one-port": {}, "two-ports": {"ports": ((0.0, 0.3), (0.0, 0.6))},
          "missing": {"missing": 0.4, "ports": ((0.0, 0.3), (0.0, 0.6))},
          "uneven": {"freqs": np.array([865.7e6, 866.3e6, 866.9e6, 867.9e6, 869.0e6])},
          "fcc": {"freqs": 902.75e6 + 0.5e6 * np.arange(50), "n_stops": 8}}[case]
    prob = stop_and_go_problem(rng, combine, **kw)
    pts = GRID.points()
    ref = image_reference(prob, pts) * prob.norm()
    out = fast.fast_image(prob, pts, dtype=np.float64, path=path)
    np.testing.assert_allclose(out, ref, rtol=1e-11, atol=1e-11 * prob.norm())
    lay = fast.problem_layout(prob)
    assert lay is not None
    assert lay.even == (case != "uneven")
    assert lay.weight.shape[0] == (8 if case == "fcc" else 20) * (1 if case in (
        "one-port", "uneven", "fcc") else 2)


def test_dense_path_chosen_for_stop_and_go_and_direct_for_continuous():
    rng = np.random.default_rng(1)
    assert fast.choose(stop_and_go_problem(rng)) == "dense"
    assert fast.choose(continuous_problem(rng)) == "direct"


@pytest.mark.parametrize("combine", [Combine.GROUPED, Combine.COHERENT])
def test_direct_path_on_continuous_problems(combine):
    rng = np.random.default_rng(2)
    for _ in range(3):
        prob = continuous_problem(rng, combine)
        pts = GRID.points()
        ref = image_reference(prob, pts)
        np.testing.assert_allclose(image(prob, pts), ref, rtol=1e-11, atol=1e-12)
        np.testing.assert_allclose(image(prob, pts, precision="float32"), ref,
                                   rtol=0, atol=2e-5)


def test_doubled_phase_and_duplicate_positions():
    """π-ambiguity mode (2k) and two virtual antennas at one position in one row (the
    robot stopped twice at the same place): the layout sums their complex weights."""
    rng = np.random.default_rng(3)
    prob = stop_and_go_problem(rng, mult=2)
    dup = Problem(np.vstack([prob.ant_xyz_m, prob.ant_xyz_m[:1]]),
                  np.append(prob.k_rad_m, prob.k_rad_m[0]),
                  np.append(prob.theta_rad, 0.3), np.append(prob.weight, 0.7),
                  np.append(prob.row_start[:-1], prob.row_start[-1] + 1), Combine.GROUPED)
    # keep row order: the extra antenna joins the last row, whose k differs -> not dense
    pts = GRID.points()
    for p in (prob, dup):
        np.testing.assert_allclose(image(p, pts), image_reference(p, pts), rtol=1e-11,
                                   atol=1e-12)
    assert fast.problem_layout(dup) is None  # a row with two channels cannot be laid out
    same = Problem(np.vstack([prob.ant_xyz_m, prob.ant_xyz_m[-1:]]),
                   np.append(prob.k_rad_m, prob.k_rad_m[-1]),
                   np.append(prob.theta_rad, 0.3), np.append(prob.weight, 0.7),
                   np.append(prob.row_start[:-1], prob.row_start[-1] + 1), Combine.GROUPED)
    lay = fast.problem_layout(same)
    assert lay is not None and lay.weight.shape == (20, 16)
    np.testing.assert_allclose(fast.fast_image(same, pts, dtype=np.float64, path="dense"),
                               image_reference(same, pts) * same.norm(), rtol=1e-11)


def test_rows_sharing_a_channel_in_one_block_are_refused():
    """Two rows of one channel at the same positions (two antenna ports at one place):
    the dense matrix could not keep their magnitudes apart, so no layout."""
    rng = np.random.default_rng(4)
    p = stop_and_go_problem(rng, freqs=CHINA[:2])
    two = Problem(np.vstack([p.ant_xyz_m, p.ant_xyz_m]), np.tile(p.k_rad_m, 2),
                  np.concatenate([p.theta_rad, p.theta_rad + 1.0]), np.tile(p.weight, 2),
                  np.concatenate([p.row_start, p.row_start[1:] + p.row_start[-1]]),
                  Combine.GROUPED)
    assert fast.layout(two.ant_xyz_m, two.k_rad_m, two.theta_rad, two.weight,
                       two.row_start, coherent=False) is None
    pts = GRID.points()
    np.testing.assert_allclose(image(two, pts), image_reference(two, pts), rtol=1e-11)


def test_far_along_the_path_float32_keeps_precision():
    """Coordinates are centred before the float32 conversion: a tag 500 m along the aisle
    is imaged as well as one at the origin."""
    rng = np.random.default_rng(5)
    prob = stop_and_go_problem(rng)
    shift = np.array([500.0, 0.0, 0.0])
    far = Problem(prob.ant_xyz_m + shift, prob.k_rad_m, prob.theta_rad, prob.weight,
                  prob.row_start, prob.combine)
    pts = GRID.points()
    near32 = image(prob, pts, precision="float32")
    far32 = image(far, pts + shift, precision="float32")
    np.testing.assert_allclose(far32, near32, atol=2e-5)
    np.testing.assert_allclose(far32, image_reference(prob, pts), atol=2e-5)


def _peak(img, grid):
    img = img.reshape(grid.shape)
    return _subgrid(img, grid, grid.unravel(int(np.argmax(img))))


def test_float32_peak_within_0p1_mm_of_float64_over_many_problems():
    """300 random noisy tags (stop-and-go and continuous, one or two ports, random per-row
    offsets): the interpolated peak of the float32 image on the 2 mm refinement grid lies
    within 0.1 mm of the float64 one, except where the float64 image itself cannot tell
    the two grid maxima apart (a ridge flat to < 1e-6 of the peak: there the float64 peak
    is not defined to 0.1 mm either). 99 % are within 0.05 mm."""
    rng = np.random.default_rng(6)
    diffs = []
    for i in range(300):
        tag = np.array([rng.uniform(0.3, 0.9), rng.uniform(0.85, 1.15), 0.45])
        if i % 2:
            prob = stop_and_go_problem(rng, tag=tag, noise=0.1,
                                       ports=((0.0, 0.3), (0.0, 0.6))[: 1 + i % 3 // 2])
        else:
            prob = stop_and_go_problem(rng, tag=tag, noise=0.1, missing=0.9,
                                       n_stops=120)  # sparse: the direct path
        grid = Grid.around(tag + rng.normal(0, 0.003, 3), np.array([0.024, 0.024, 0.0]),
                           0.002)
        i64 = image(prob, grid)
        i32 = image(prob, grid, precision="float32")
        d = float(np.abs(_peak(i64, grid) - _peak(i32, grid)).max())
        diffs.append(d)
        if d > 1e-4:
            assert i64.max() - i64[int(np.argmax(i32))] < 1e-6
    assert np.quantile(diffs, 0.99) < 5e-5
    assert np.max(diffs) < 5e-4


def test_bad_arguments():
    rng = np.random.default_rng(7)
    prob = stop_and_go_problem(rng)
    with pytest.raises(ValueError, match="precision"):
        image(prob, GRID, precision="float16")
    with pytest.raises(ValueError, match="path"):
        fast.fast_image(prob, GRID.points(), path="sparse")
    aug = Problem(prob.ant_xyz_m, prob.k_rad_m, prob.theta_rad, prob.weight, prob.row_start,
                  Combine.AUGMENTED)
    with pytest.raises(ValueError, match="grouped/coherent"):
        fast.fast_image(aug, GRID.points())
    assert fast.fast_image(prob, np.empty((0, 3))).shape == (0,)


def test_serial_and_parallel_drivers_agree():
    rng = np.random.default_rng(8)
    prob = stop_and_go_problem(rng)
    pts = Grid.regular(np.array([[0.0, 1.2], [0.8, 1.2], [0.45, 0.45]]), 0.01).points()
    old = fast.SERIAL_EVALUATIONS
    # the same tile code in both drivers; LLVM may vectorise the two call sites differently
    # (seen: float32 images 2e-7 apart after a recompile), so agreement to each precision's
    # rounding, which a race between tiles (wrong or missing tiles) could not give
    for dtype, rtol in ((np.float64, 1e-12), (np.float32, 1e-5)):
        try:
            fast.SERIAL_EVALUATIONS = 0
            par = fast.fast_image(prob, pts, dtype=dtype)
            fast.SERIAL_EVALUATIONS = 10**15
            ser = fast.fast_image(prob, pts, dtype=dtype)
        finally:
            fast.SERIAL_EVALUATIONS = old
        np.testing.assert_allclose(par, ser, rtol=rtol, atol=0)


def test_cached_path_decision_does_not_stop_a_layout_being_built():
    """choose() remembers 'direct is cheaper' for a tag's arrays without building the
    layout; an explicit layout request on the same arrays still builds it, and a problem
    that only changes the weights reuses the decision."""
    from dataclasses import replace

    rng = np.random.default_rng(8)
    p = continuous_problem(rng)
    assert fast.choose(p) == "direct"
    assert fast.choose(replace(p, weight=p.weight * 2)) == "direct"
    lay = fast.problem_layout(p)
    assert lay is not None and lay.n_virtual == p.n_virtual
    assert fast.choose(p) == "direct"
    pts = Grid.regular(np.array([[0.2, 0.8], [0.9, 1.1], [0.3, 0.3]]), 0.05).points()
    np.testing.assert_allclose(fast.fast_image(p, pts, dtype=np.float64, path="dense"),
                               fast.fast_image(p, pts, dtype=np.float64, path="direct"),
                               rtol=1e-9, atol=1e-9)
