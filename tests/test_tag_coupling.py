"""Coupling between neighbouring tags (tagorder.sim.room.tag_coupling, the ``coupled`` room)."""

from __future__ import annotations

import numpy as np
import pytest

from tagorder import sim
from tagorder.bench.realism import pooled_stats

D3_LIKE = dict(n_tags=8, frequencies_hz=sim.presets.ADARF_CHANNELS_HZ[:1], stop_dwell_s=0.2)
"""A D3-like row: 8 tags, one channel (AdaRF's D3 train), short dwells."""


class _Still:
    """Kinematics whose tags never move."""

    def tags_world(self, t, xyz):
        return np.asarray(xyz, dtype=np.float64)


class _Flat:
    """A reader antenna with the same gain every way."""

    pattern_exponent = 0.0
    pattern_floor = 1.0


class _Beam:
    """A reader antenna with a real beam (cos² and a floor)."""

    pattern_exponent = 2.0
    pattern_floor = 0.05


def _row(environment: str, spacing_m: float, seed: int, **kw):
    margin = (1.0 - 7 * spacing_m) / 2  # the recordings' 1 m rail, the row centred
    return sim.simulate("adarf-d2", seed=seed, environment=environment,
                        spacing_min_m=spacing_m, spacing_max_m=spacing_m,
                        path_margin_m=margin, **D3_LIKE, **kw)


def test_coupled_room_is_the_matched_room_plus_the_coupling():
    """With its coupling off the ``coupled`` room draws exactly the matched room's reads
    (the coupling has a random stream of its own); with it on, only the phases and RSSI
    move."""
    a = _row("matched", 0.05, 3)
    b = _row("coupled", 0.05, 3, tag_coupling_rho_m=(0.0, 0.0))
    np.testing.assert_array_equal(a.reads.phase_rad, b.reads.phase_rad)
    c = _row("coupled", 0.05, 3)
    assert len(c.reads) == len(a.reads)
    np.testing.assert_array_equal(a.reads.time_s, c.reads.time_s)
    dphi = np.angle(np.exp(1j * (c.reads.phase_rad - a.reads.phase_rad)))
    assert 0.05 < np.sqrt(np.mean(dphi ** 2)) < 1.5


def test_coupling_grows_as_the_tags_close_up():
    """What the real D3 rows show: the residual at the true position grows as the tags
    close up, where the matched room's does not change with the spacing."""
    def residual(env, spacing):
        return pooled_stats([_row(env, spacing, s) for s in range(3)]).residual_rad

    added = {sp: residual("coupled", sp) ** 2 - residual("matched", sp) ** 2
             for sp in (0.04, 0.10)}
    assert added[0.04] > 0.1
    assert added[0.04] > 2 * added[0.10]


def test_coupling_is_reciprocal_bounded_and_local():
    """Two tags couple alike both ways (a reader midway sees the same coupled field at
    either), never more strongly than ``tag_coupling_max`` times the direct field, and
    not at all beyond ``tag_coupling_range_m`` or for a lone tag."""
    from tagorder.sim.room import tag_coupling

    lam = 3e8 / 9.2e8

    def field(xyz, reads_of, ant_x=0.5, env=None, **kw):
        scene = sim.scene_for("adarf-d2", 0, environment="coupled", **kw)
        xyz = np.asarray(xyz, dtype=np.float64)
        tag = np.asarray(reads_of)
        n = len(tag)
        ant = np.column_stack([np.broadcast_to(ant_x, n), np.zeros(n), np.full(n, 0.8)])
        bore = np.tile([0.0, 1.0, 0.0], (n, 1))
        dist = np.linalg.norm(xyz[tag] - ant, axis=1)
        direct = lam / (4 * np.pi) / dist  # the direct path's amplitude (flat pattern)
        g = tag_coupling(scene, ant, bore, xyz[tag], np.full(n, 9.2e8), np.zeros(n), tag,
                         _Still(), xyz, env or _Flat(), direct, np.random.default_rng(1))
        return direct, g

    pair = [[0.48, 0.6, 0.8], [0.52, 0.6, 0.8]]
    direct, g = field(pair, [0, 1])
    assert abs(g[0]) > 0 and g[0] == pytest.approx(g[1])
    # one neighbour 4 cm away with a coupling length of at most 3 cm
    assert np.all(np.abs(g) / direct <= 0.03 / 0.04 * 1.01)
    _, g_far = field(pair, [0, 1], tag_coupling_range_m=0.03)
    assert np.all(g_far == 0)
    _, g_one = field(pair[:1], [0])
    assert np.all(g_one == 0)
    # the cap holds for the sum over every neighbour: 8 tags 2 cm apart, read from along
    # the rail with a real beam
    row = [[0.43 + 0.02 * i, 0.6, 0.8] for i in range(8)]
    reads_of = np.repeat(np.arange(8), 21)
    ant_x = np.tile(np.linspace(0.0, 1.0, 21), 8)
    direct, g_sum = field(row, reads_of, ant_x=ant_x, env=_Beam(), tag_coupling_max=0.3)
    assert np.max(np.abs(g_sum) / direct) == pytest.approx(0.3)
    _, g_free = field(row, reads_of, ant_x=ant_x, env=_Beam(), tag_coupling_max=10.0)
    assert np.max(np.abs(g_free) / direct) > 0.3  # so the cap above did bite


@pytest.mark.parametrize("bad", [dict(tag_coupling_rho_m=(0.03, 0.01)),
                                 dict(tag_coupling_rho_m=(-0.01, 0.01)),
                                 dict(tag_coupling_range_m=float("nan")),
                                 dict(tag_coupling_max=-1.0)])
def test_bad_coupling_parameters_are_refused(bad):
    with pytest.raises(ValueError, match=next(iter(bad))):
        sim.scene_for("adarf-d2", 0, environment="coupled", **bad)


def test_coupling_follows_the_tags_not_the_layout_order():
    """A layout whose rows are not in x order (a shelf with misplaced books) couples each
    tag to its own neighbours: the coupled field of each read is the same whatever order
    the layout lists the tags in."""
    from tagorder.sim.room import tag_coupling

    scene = sim.scene_for("adarf-d2", 0, environment="coupled")
    xyz = np.array([[0.40 + 0.03 * i, 0.6, 0.8] for i in range(6)])
    perm = np.array([3, 0, 5, 1, 4, 2])  # layout row r holds tag perm[r]
    tag = np.repeat(np.arange(6), 11)
    n = len(tag)
    ant = np.column_stack([np.tile(np.linspace(0.0, 1.0, 11), 6), np.zeros(n),
                           np.full(n, 0.8)])
    bore = np.tile([0.0, 1.0, 0.0], (n, 1))
    f, t, direct = np.full(n, 9.2e8), np.zeros(n), np.full(n, 10.0 + 0j)

    def run(layout_xyz, read_rows, strength_order):
        # the same coupling strengths per physical tag whatever its layout row
        rng = np.random.default_rng(5)
        m = rng.uniform(0.01, 0.03, 6)
        a = rng.uniform(0, 2 * np.pi, 6)

        class Fixed:
            def uniform(self, lo, hi, size):
                return (m if lo > 0 else a)[strength_order]

        return tag_coupling(scene, ant, bore, layout_xyz[read_rows], f, t, read_rows,
                            _Still(), layout_xyz, _Beam(), direct, Fixed())

    sorted_field = run(xyz, tag, np.arange(6))
    inv = np.argsort(perm)  # tag -> layout row
    shuffled = run(xyz[perm], inv[tag], perm)
    np.testing.assert_allclose(shuffled, sorted_field, rtol=1e-12, atol=1e-18)
