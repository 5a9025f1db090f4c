"""Tracking on known tracks (Tagoram §4): track functions, initial positions on seeded
scenes, trajectories, the tagorder-tracks/1 format, the CLI and baggage pass order."""

import json

import numpy as np
import pytest
from typer.testing import CliRunner

from tagorder.cli import app
from tagorder.errors import BundleError, TagorderError
from tagorder.sim import run, scene_for
from tagorder.track import CircularTrack, LinearTrack, make_track, track_known
from tagorder.track.order import pass_order
from tagorder.track.tracksio import read_tracks, write_tracks

runner = CliRunner()


def test_virtual_antennas_preserve_every_distance():
    """|f(t0 + Δ) − A| = |f(t0) − A_mn| for both tracks (the identity eq. 6 rests on)."""
    rng = np.random.default_rng(0)
    x0 = rng.normal(size=3)
    ant = rng.normal(size=(50, 3))
    dt = rng.uniform(0, 5, 50)
    for tr in (LinearTrack((-0.2, 0.05, 0.0)), CircularTrack((0.3, 1.0, 0.0), 0.65)):
        moved = tr.position(x0, dt)
        va = tr.virtual_antennas(ant, dt)
        np.testing.assert_allclose(np.linalg.norm(moved - ant, axis=1),
                                   np.linalg.norm(x0 - va, axis=1), rtol=1e-12)
    lin = LinearTrack((-0.2, 0.0, 0.0))
    np.testing.assert_allclose(lin.virtual_antennas(ant, dt),
                               ant - dt[:, None] * np.array([-0.2, 0.0, 0.0]))  # eq. 6
    circ = CircularTrack((0.0, 0.0, 0.0), np.pi / 2)
    np.testing.assert_allclose(circ.position(np.array([1.0, 0, 0]), np.array([1.0])),
                               [[0.0, 1.0, 0.0]], atol=1e-12)  # a quarter turn, CCW


def test_make_track_names_missing_and_bad_parameters():
    with pytest.raises(TagorderError, match="--speed"):
        make_track("linear")
    with pytest.raises(TagorderError, match="--speed"):
        make_track("linear", speed_m_s=-1.0)
    with pytest.raises(TagorderError, match="--centre"):
        make_track("circular", speed_m_s=0.1, radius_m=0.27)
    with pytest.raises(TagorderError, match="--radius"):
        make_track("circular", speed_m_s=0.1, centre_m=(0, 1, 0))
    with pytest.raises(TagorderError, match="--track"):
        make_track("zigzag", speed_m_s=0.1)
    t = make_track("linear", motion={"belt_velocity_m_s": [-0.3, 0.0, 0.0]})
    assert t.velocity_m_s == (-0.3, 0.0, 0.0)
    c = make_track("circular", speed_m_s=0.176, centre_m=(0, 1, 0), radius_m=0.27)
    assert c.angular_velocity_rad_s == pytest.approx(0.176 / 0.27)


def _start_errors(sim, tracks):
    err = []
    for t in tracks.tags:
        err.append((t.start_m - sim.truth_xyz(t.epc, [t.t0_s])[0])[:2])
    return np.array(err)


@pytest.fixture(scope="module")
def linear_sims():
    return [run(scene_for("tagoram-linear", seed=s, known_track=False)) for s in (0, 1, 2)]


def test_known_linear_track_dah_reaches_the_papers_accuracy(linear_sims):
    """Tagoram §7.1.1: median 5 mm along the track, 14 mm combined (18 tags, 3 scenes;
    the benchmark runs many more)."""
    errs = []
    for sim in linear_sims:
        res = track_known(sim.bundle, make_track("linear", speed_m_s=sim.scene.speed_m_s),
                          method="tagoram-dah")
        assert not res.unplaced
        errs.append(_start_errors(sim, res))
    e = np.concatenate(errs)
    assert np.median(np.abs(e[:, 0])) <= 0.004
    assert np.median(np.hypot(e[:, 0], e[:, 1])) <= 0.014


def test_known_trajectory_follows_the_truth_and_nh_is_worse(linear_sims):
    sim = linear_sims[0]
    tr = make_track("linear", speed_m_s=sim.scene.speed_m_s)
    own = track_known(sim.bundle, tr, method="tagorder-grouped", step_s=0.5)
    nh = track_known(sim.bundle, tr, method="tagoram-nh")
    for t in own.tags:
        truth = sim.truth_xyz(t.epc, t.time_s)
        e = np.hypot(*(t.xyz_m - truth)[:, :2].T)
        assert np.all(e < 0.01), t.epc  # the whole trajectory, not only its start
        assert t.time_s[0] == t.t0_s and np.all(np.diff(t.time_s) > 0)
        assert np.all(np.isfinite(t.sigma_m)) and np.all(t.sigma_m > 0)
    e_own = np.median(np.hypot(*_start_errors(sim, own).T))
    e_nh = np.median(np.hypot(*_start_errors(sim, nh).T))
    assert e_nh > 5 * e_own  # NH ignores the diversity term (§7.1.2)


def test_known_circular_track():
    errs = []
    for seed in (0, 1):
        sim = run(scene_for("tagoram-circular", seed=seed, known_track=False))
        sc = sim.scene
        tr = make_track("circular", speed_m_s=sc.speed_m_s, centre_m=sc.track_centre_m,
                        radius_m=sc.track_radius_m)
        errs.append(_start_errors(sim, track_known(sim.bundle, tr)))
    e = np.concatenate(errs)
    assert np.median(np.hypot(e[:, 0], e[:, 1])) <= 0.006  # paper: 7.29 mm


def test_baggage_pass_order_at_a_trackpoint():
    exact = []
    gaps_err = []
    for seed in (0, 1):
        sim = run(scene_for("tagoram-trackpoint", seed=seed))
        res = track_known(sim.bundle, make_track("linear", speed_m_s=0.3),
                          method="tagorder-grouped")
        po = pass_order(res)
        x = sim.bundle.truth.xyz_m[:, 0]
        true = np.array(sim.bundle.truth.epc)[np.argsort(x)]  # smallest x passes first
        assert len(po.epc) == len(true)
        exact.append(np.mean(po.epc == true))
        gaps_err.append(np.abs(po.spacing_m - np.diff(np.sort(x))))
    assert np.mean(exact) >= 0.95
    assert np.median(np.concatenate(gaps_err)) < 0.01
    with pytest.raises(TagorderError, match="linear"):
        pass_order(type(res)(method="m", track={"kind": "circular"}, tags=res.tags,
                             unplaced={}))


def test_tracks_file_round_trip_and_errors_name_the_key(linear_sims, tmp_path):
    sim = linear_sims[1]
    res = track_known(sim.bundle, make_track("linear", speed_m_s=0.176), method="tagorder-grouped")
    p = write_tracks(res, tmp_path / "tracks.json")
    back = read_tracks(p)
    assert [t.epc for t in back.tags] == [t.epc for t in res.tags]
    for a, b in zip(back.tags, res.tags, strict=True):
        np.testing.assert_allclose(a.xyz_m, b.xyz_m, atol=1e-6)
        np.testing.assert_allclose(a.time_s, b.time_s, atol=1e-6)
    doc = json.loads(p.read_text())
    assert doc["format"] == "tagorder-tracks/1" and doc["track"]["kind"] == "linear"
    bad = json.loads(p.read_text())
    bad["tags"][2]["x_m"] = bad["tags"][2]["x_m"][:-1]
    (tmp_path / "bad.json").write_text(json.dumps(bad))
    with pytest.raises(BundleError, match=r"tags\[2\]\.x_m"):
        read_tracks(tmp_path / "bad.json")
    bad = json.loads(p.read_text())
    bad["tags"][0]["time_s"][1] = "soon"
    (tmp_path / "bad2.json").write_text(json.dumps(bad))
    with pytest.raises(BundleError, match=r"tags\[0\]\.time_s"):
        read_tracks(tmp_path / "bad2.json")
    (tmp_path / "bad3.json").write_text(json.dumps({"format": "tagorder-result/1"}))
    with pytest.raises(BundleError, match="format"):
        read_tracks(tmp_path / "bad3.json")


def test_cli_track_and_its_errors(tmp_path):
    b = tmp_path / "tp"
    r = runner.invoke(app, ["simulate", "tagoram-trackpoint", "--seed", "3", "--out", str(b)])
    assert r.exit_code == 0, r.output
    out, png = tmp_path / "tracks.json", tmp_path / "tracks.png"
    r = runner.invoke(app, ["track", str(b), "--track", "linear", "--speed", "0.3",
                            "--method", "tagorder-grouped", "--out", str(out), "--plot", str(png)])
    assert r.exit_code == 0, r.output
    assert "10 tags tracked" in r.output
    assert len(read_tracks(out).tags) == 10 and png.stat().st_size > 5000
    r = runner.invoke(app, ["track", str(b), "--track", "linear", "--out", str(out)])
    assert r.exit_code == 2 and "--speed" in r.output
    belt = tmp_path / "belt"  # written in the belt's frame: poses move
    r = runner.invoke(app, ["simulate", "tagoram-linear", "--seed", "0", "--out", str(belt)])
    r = runner.invoke(app, ["track", str(belt), "--track", "linear", "--speed", "0.176",
                            "--out", str(out)])
    assert r.exit_code == 2 and "poses.csv moves" in r.output


def test_realtime_tracker_read_by_read_converges(linear_sims):
    """§4.3.2: sub-holograms added one read at a time; the running peak is the tag."""
    from tagorder.pipeline import search_region
    from tagorder.track.known import fixed_antenna_reads
    from tagorder.track.realtime import RealtimeTracker

    sim = linear_sims[2]
    work, _ = fixed_antenna_reads(sim.bundle)
    region = search_region(work.survey, work.poses, work.reads.antenna_xyz_m)
    track = make_track("linear", speed_m_s=sim.scene.speed_m_s)
    tag = next(work.reads.by_tag())
    r = tag.reads
    rt = RealtimeTracker(track, region, method="grouped")
    with pytest.raises(ValueError, match="no reads"):
        rt.position(0.0)
    for i in range(len(r)):
        rt.update(r.take(np.arange(i, i + 1)))
    t_end = float(r.time_s[-1])
    err = np.hypot(*(rt.position(t_end) - sim.truth_xyz(tag.epc, [t_end])[0])[:2])
    assert err < 0.01
    assert rt.t0_s == float(r.time_s[0])


@pytest.mark.parametrize("preset", ["tagoram-linear", "tagoram-circular"])
def test_known_track_is_exact_without_noise_and_multipath(preset):
    """No multipath, no thermal noise, no quantisation: f(t0) to a tenth of a millimetre
    (what is left in the seeded scenes is the simulator's multipath and noise)."""
    sim = run(scene_for(preset, seed=5, known_track=False, multipath=False,
                        phase_noise_rad=0.0, phase_bits=0, n_tags=3))
    sc = sim.scene
    tr = (make_track("linear", speed_m_s=sc.speed_m_s) if preset.endswith("linear") else
          make_track("circular", speed_m_s=sc.speed_m_s, centre_m=sc.track_centre_m,
                     radius_m=sc.track_radius_m))
    e = _start_errors(sim, track_known(sim.bundle, tr, method="tagorder-grouped"))
    assert len(e) == 3 and np.max(np.hypot(e[:, 0], e[:, 1])) < 1e-4


def test_bench_targets_compare_values_with_the_issue_thresholds():
    from tagorder.bench.tracking import targets

    def q(v):
        return {"median_mm": v}

    res = {"linear": {"methods": {"DAH": {"combined": q(9.9), "x": q(4.1)},
                                  "own": {"combined": q(10.1), "x": q(1.0)}}},
           "circular": {"methods": {"DAH": {"combined": q(5.0)}, "own": {"combined": q(7)}}},
           "unknown": {"methods": {"paper": q(123.0), "rts": q(90.0), "own": q(79.0)}},
           "trackpoint": {"methods": {"DAH": {"exact_order": 0.97},
                                      "own": {"exact_order": 0.99}}},
           "realtime": {"methods": {"dah": {"per_read_ms": {"median": 2.5}}}}}
    t = targets(res)
    assert t["known_linear_combined_median_le_10_mm"]["ok"] == {"DAH": True, "own": False}
    assert t["known_linear_x_median_le_4_mm"]["ok"] == {"DAH": False, "own": True}
    assert t["known_circular_combined_median_le_6_mm"]["ok"] == {"DAH": True, "own": False}
    assert t["unknown_track_4_antennas_median_le_8_cm"]["ok"] == {
        "paper": False, "rts": False, "own": True}
    assert t["trackpoint_order_exact_ge_98pct"]["ok"] == {"DAH": False, "own": True}
    assert t["realtime_per_read_le_2_ms"]["ok"] == {"dah": False}
    assert t["aisle_ge_500_tags_per_s"]["ok"] is False


def test_aisle_target_is_copied_from_the_speed_benchmark(tmp_path):
    import json

    from tagorder.bench.speed import aisle_500
    from tagorder.bench.tracking import aisle_target

    def aisle(rate, rss, method="default"):
        return {"n_reads": 5_000_000, "stream": {"tags_per_s": rate, "peak_rss_mb": rss,
                                                 "method": method}}

    assert aisle_500(aisle(510.0, 1500.0))["ok"] is True
    assert aisle_500(aisle(510.0, 2100.0))["ok"] is False  # over 2 GB
    assert aisle_500(aisle(499.0, 900.0))["ok"] is False
    assert aisle_500(aisle(900.0, 900.0, "tagorder-grouped"))["ok"] is False
    p = tmp_path / "speed.json"
    p.write_text(json.dumps({"command": "c", "targets": {
        "aisle_ge_500_tags_per_s": aisle_500(aisle(321.5, 1200.0))},
        "reruns": [{"command": "c --only aisle", "parts": ["aisle"],
                    "machine": {"load_average_1min": 2.5}}]}))
    t = aisle_target(p)
    assert (t["value"], t["ok"], t["command"], t["load_average_1min"]) == (
        321.5, False, "c --only aisle", 2.5)
    assert aisle_target(tmp_path / "missing.json")["value"] is None


def test_track_known_prepares_the_bundle_once_and_notes_stray_tags(monkeypatch):
    """One preparation per bundle (the source's), stray EPCs still noted, the same
    tracks as from the bundle prepared beforehand."""
    import dataclasses

    import tagorder.pipeline.sources as sources
    import tagorder.track.known as known
    from tagorder.model import Catalog
    from tagorder.pipeline import prepare

    sim = run(scene_for("tagoram-linear", seed=5, known_track=False, multipath=False,
                        n_tags=3))
    c = sim.bundle.catalog
    keep = c.epc != c.epc[0]  # the first tag is a stray one now
    b = dataclasses.replace(sim.bundle, catalog=Catalog(
        c.epc[keep], c.shelf[keep], c.position[keep], c.label[keep]))
    calls = []

    def counting(bundle):
        calls.append(bundle)
        return prepare(bundle)

    monkeypatch.setattr(sources, "prepare", counting)
    monkeypatch.setattr(known, "prepare", counting)
    tr = make_track("linear", speed_m_s=sim.scene.speed_m_s)
    res = track_known(b, tr, method="tagorder-grouped")
    assert len(calls) == 1
    assert res.notes == [f"{c.epc[0]}: not in the catalogue (ignored)"]
    assert len(res.tags) == 2
    monkeypatch.undo()
    work, _ = known.fixed_antenna_reads(b)  # the former path: prepared, then again
    ref = track_known(work, tr, method="tagorder-grouped")
    for a, r in zip(res.tags, ref.tags, strict=True):
        assert a.epc == r.epc and np.array_equal(a.start_m, r.start_m)
        assert np.array_equal(a.xyz_m, r.xyz_m) and np.array_equal(a.sigma_m, r.sigma_m)
