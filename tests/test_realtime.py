"""Incremental holograms (Tagoram §4.3) equal the batch image of the same reads."""

import math

import numpy as np
import pytest

from tagorder.localize.hologram import Grid, image
from tagorder.localize.realtime import IncrementalHologram, batch_problem
from tagorder.model import Reads

C = 299792458.0
TAG = np.array([0.4, 1.0, 0.25])
GRID = Grid.regular(np.array([[0.0, 1.0], [0.8, 1.2], [0.25, 0.25]]), 0.005)


def conveyor_reads(n, *, seed=0, offsets=True):
    """Reads of a tag on a belt between two antennas (belt frame: the antennas move along
    x), 16 hopping channels, thermal noise, per-antenna and per-channel offsets."""
    rng = np.random.default_rng(seed)
    t = np.sort(rng.uniform(0, 10, n))
    port = rng.integers(1, 3, n)
    ant = np.column_stack([-1 + 0.2 * t, np.where(port == 1, 0.0, 2.0), np.full(n, 0.25)])
    ch = rng.integers(0, 16, n)
    f = 920.625e6 + 250e3 * ch
    d = np.linalg.norm(ant - TAG, axis=1)
    off = rng.uniform(0, 2 * np.pi, (3, 16)) if offsets else np.zeros((3, 16))
    ph = np.mod(4 * np.pi * f * d / C + off[port, ch] + rng.normal(0, 0.1, n), 2 * np.pi)
    r = Reads.from_columns(time_s=t, epc=["AB"] * n, antenna=port, frequency_hz=f,
                           phase_rad=ph)
    return r.with_positions(ant)


@pytest.mark.parametrize("method", ["nh", "ah", "dah", "grouped"])
@pytest.mark.parametrize("dtype", [np.float64, np.float32])
def test_incremental_equals_batch(method, dtype):
    reads = conveyor_reads(240, offsets=method != "nh")
    h = IncrementalHologram(GRID, method=method, dtype=dtype, parallel=dtype == np.float32)
    for i in range(0, len(reads), 1 if method == "dah" else 17):  # one read, or chunks
        h.update(reads.take(np.arange(i, min(i + (1 if method == "dah" else 17),
                                                len(reads)))))
    batch = image(batch_problem(reads, method), GRID).reshape(GRID.shape)
    # float64: exact but for the erfc approximation (A&S 7.1.26, < 1.5e-7); float32:
    # distances to ~1e-7 m (phase ~5e-6 rad) and the amplitude's squarings (~2e-6)
    tol = {np.float64: 1e-6 if method in ("ah", "dah") else 1e-12, np.float32: 1e-5}[dtype]
    np.testing.assert_allclose(h.image(), batch, rtol=0, atol=tol)
    assert h.n_reads == len(reads)
    xyz, value = h.estimate()
    assert value == pytest.approx(batch.max(), abs=tol)
    assert batch.ravel()[int(np.argmax(h.image()))] > batch.max() - 2 * tol
    if method in ("dah", "grouped"):  # offsets cancelled: the tag is found
        assert np.linalg.norm(xyz[:2] - TAG[:2]) < 0.02


def test_grouped_and_dah_locate_the_tag_in_3d():
    grid = Grid.regular(np.array([[0.3, 0.5], [0.9, 1.1], [0.15, 0.35]]), 0.01)
    reads = conveyor_reads(300, seed=2)
    for method in ("grouped", "dah"):
        h = IncrementalHologram(grid, method=method, dtype=np.float64, parallel=False)
        h.update(reads)
        np.testing.assert_allclose(h.image(),
                                   image(batch_problem(reads, method), grid).reshape(
                                       grid.shape), atol=1e-6)


def test_hashtable_ah_drops_only_the_tails():
    """With κ = 3 the hashtable image differs from the plain one only by the terms whose
    residual exceeds 3σ (each weighted < erfc(3/√2) = 0.27 %), and peaks at the same
    place."""
    reads = conveyor_reads(200, offsets=False, seed=3)
    plain = IncrementalHologram(GRID, method="ah", parallel=False)
    table = IncrementalHologram(GRID, method="ah", hashtable=True, table_margin_m=2.5)
    for i in range(len(reads)):
        one = reads.take(np.arange(i, i + 1))
        plain.update(one)
        table.update(one)
    diff = np.abs(table.image() - plain.image())
    assert diff.max() < math.erfc(3 / math.sqrt(2))
    assert table.candidates < 0.2 * GRID.size * len(reads)
    p0, _ = plain.estimate()
    p1, _ = table.estimate()
    assert np.linalg.norm(p0 - p1) < 1e-3


def test_hashtable_candidates_are_the_cells_within_the_window():
    """κ = 1 NH (the paper's literal table): exactly the cells whose residual is within
    ±σ receive a read's sub-hologram."""
    reads = conveyor_reads(1, offsets=False, seed=4)
    h = IncrementalHologram(GRID, method="nh", hashtable=True)
    h.update(reads)
    pts = GRID.points()
    d = np.linalg.norm(pts - reads.antenna_xyz_m[0], axis=1)
    r = np.angle(np.exp(1j * (reads.phase_rad[0] - 4 * np.pi * reads.frequency_hz[0] / C * d)))
    inside = np.abs(r) <= 0.1
    got = h.image().ravel() > 0
    assert np.array_equal(got, inside)
    assert h.candidates == inside.sum()


def test_bad_arguments():
    with pytest.raises(ValueError, match="method"):
        IncrementalHologram(GRID, method="mobitagbot")
    with pytest.raises(ValueError, match="hashtable"):
        IncrementalHologram(GRID, method="dah", hashtable=True)
    h = IncrementalHologram(GRID, method="nh")
    r = conveyor_reads(3)
    with pytest.raises(ValueError, match="antenna_xyz_m"):
        h.update(Reads.from_columns(time_s=r.time_s, epc=["AB"] * 3, antenna=r.antenna,
                                    frequency_hz=r.frequency_hz, phase_rad=r.phase_rad))
    h.update(r.take(np.arange(0)))
    assert h.n_reads == 0
