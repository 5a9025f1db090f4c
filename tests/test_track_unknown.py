"""Unknown track (Tagoram §5, eq. 12–16) and tagorder's trajectory fit, on seeded scenes."""

import numpy as np
import pytest

from tagorder.sim import run, scene_for
from tagorder.track.known import fixed_antenna_reads
from tagorder.track.unknown import (
    chain,
    gauss_newton_velocity,
    make_rounds,
    radial_speeds,
    track_unknown,
)


def test_gauss_newton_recovers_the_velocity_from_radial_projections():
    """Eq. 14: Ṽ_m = |V| cos(∠V − ∠u_m); eq. 15 fits |V|, ∠V from M ≥ 2 of them."""
    rng = np.random.default_rng(1)
    ang = rng.uniform(0, 2 * np.pi, (5, 4))
    u = np.stack([np.cos(ang), np.sin(ang), np.zeros_like(ang)], axis=2)
    v = np.array([0.12, -0.2, 0.0])
    for cand in range(5):
        vr = u[cand] @ v
        for init in (None, np.array([[0.05, 2.0]])):
            p, rms = gauss_newton_velocity(u[cand:cand + 1], vr, np.ones(4, bool), init,
                                           iterations=20)
            assert p[0, 0] == pytest.approx(np.hypot(*v[:2]), abs=1e-6)
            assert np.angle(np.exp(1j * (p[0, 1] - np.arctan2(v[1], v[0])))) == \
                pytest.approx(0, abs=1e-6)
            assert rms[0] < 1e-6


@pytest.fixture(scope="module")
def scene():
    sim = run(scene_for("tagoram-unknown", seed=4, n_tags=1, n_laps=1.0))
    work, _ = fixed_antenna_reads(sim.bundle)
    return sim, work


def test_radial_speeds_and_the_chain_from_the_true_start(scene):
    sim, work = scene
    tag = next(work.reads.by_tag())
    rs = radial_speeds(tag)
    ants = np.array([work.reads.antenna_xyz_m[np.flatnonzero(work.reads.antenna == p)[0]]
                     for p in rs.ports])
    p0 = sim.truth_xyz(tag.epc, rs.time_s - rs.dt_s / 2)
    p1 = sim.truth_xyz(tag.epc, rs.time_s + rs.dt_s / 2)
    a = ants[rs.antenna]
    true_dd = np.linalg.norm(p1 - a, axis=1) - np.linalg.norm(p0 - a, axis=1)
    err = rs.dd_m - true_dd
    # eq. 12 is unbiased, its noise that of two phases (σ ≈ 0.28 rad here: Δd ≈ 9 mm rms)
    assert abs(np.mean(err)) < 5e-4 and np.sqrt(np.mean(err**2)) < 0.015
    t = tag.reads.time_s
    rounds = make_rounds(rs, t.min(), t.max(), 0.1)
    pos, vel, _ = chain(sim.truth_xyz(tag.epc, [t.min()]), rounds, ants)
    truth = sim.truth_xyz(tag.epc, rounds.edges_s)
    e = np.hypot(*(pos[0] - truth)[:, :2].T)
    assert np.median(e) < 0.06  # eq. 16 started at the true f(t0)
    speed = np.hypot(vel[0, :, 0], vel[0, :, 1])
    assert np.median(speed) == pytest.approx(sim.scene.speed_m_s, rel=0.25)  # Fig. 15


def test_unknown_track_fit_beats_the_papers_chain(scene):
    sim, _ = scene
    errs = {}
    for m in ("paper", "fit"):
        res = track_unknown(sim.bundle, method=m)
        assert len(res.tags) == 1 and not res.unplaced
        t = res.tags[0]
        e = np.hypot(*(t.xyz_m - sim.truth_xyz(t.epc, t.time_s))[:, :2].T)
        errs[m] = np.median(e)
        assert np.all(np.isfinite(t.sigma_m))
    assert errs["fit"] <= 0.08  # issue 12's target (paper: 12.3 cm)
    assert errs["fit"] < errs["paper"]


def test_cli_track_unknown(scene, tmp_path):
    from typer.testing import CliRunner

    from tagorder.cli import app
    from tagorder.io import write_bundle
    from tagorder.track.tracksio import read_tracks

    sim, _ = scene
    b = write_bundle(sim.bundle, tmp_path / "b")
    out = tmp_path / "t.json"
    r = CliRunner().invoke(app, ["track", str(b), "--track", "unknown", "--out", str(out)])
    assert r.exit_code == 0, r.output
    tr = read_tracks(out)
    assert tr.method == "tagorder-fit" and tr.track == {"kind": "unknown"}
    t = tr.tags[0]
    e = np.hypot(*(t.xyz_m - sim.truth_xyz(t.epc, t.time_s))[:, :2].T)
    assert np.median(e) <= 0.08
    r = CliRunner().invoke(app, ["track", str(b), "--track", "unknown", "--unknown-method",
                                 "magic", "--out", str(out)])
    assert r.exit_code == 2 and "magic" in r.output
