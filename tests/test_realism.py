"""Realism statistics (tagorder.bench.realism) and the matched room (tagorder.sim.room)."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest
from typer.testing import CliRunner

from tagorder import sim
from tagorder.bench.realism import curve_stats, pooled_stats, residual_curves
from tagorder.cli import app

SMALL = dict(n_tags=4, frequencies_hz=sim.presets.ADARF_CHANNELS_HZ[::2])
"""A small adarf-d2 scene: 4 tags (0.68 m of rail, 35 stops), 4 channels."""


@pytest.fixture(scope="module")
def free_sims():
    """No multipath at all: the residual at the true position is noise only."""
    return [sim.run(sim.scene_for("adarf-d2", s, environment="free", **SMALL))
            for s in range(2)]


def _with_phase(simulation, extra_rad: np.ndarray):
    """The bundle of ``simulation`` with ``extra_rad`` (per read) added to its phases."""
    b = simulation.bundle
    ph = np.mod(b.reads.phase_rad + extra_rad, 2 * np.pi)
    return replace(b, reads=replace(b.reads, phase_rad=ph))


def test_free_space_residual_is_noise_level(free_sims):
    st = pooled_stats([s.bundle for s in free_sims])
    # phase noise 0.015 rad (RSSI above the reference: no extra noise), 12-bit steps
    assert 0.008 < st.spread_rad < 0.03
    # location means of ~5+ reads: the residual is at most the noise, far below multipath
    assert st.residual_rad < 0.03
    assert st.step_rad < 0.03
    assert st.tags == 8


def test_injected_smooth_error_is_measured(free_sims):
    """A known error added to the reads is measured back: its rms, its step per 2 cm, and
    the correlations (same curve in reader position for all tags -> adjacent 1; a curve of
    the position relative to the tag -> shifted 1)."""
    s = free_sims[0]
    x = s.antenna_survey_m[:, 0]
    amp, period = 0.8, 0.5
    absolute = amp * np.sin(2 * np.pi * x / period)
    st = curve_stats(residual_curves(_with_phase(s, absolute)))
    # rms of a sine over ~1.4 periods (offset removed) ~ amp / sqrt(2)
    assert np.median(st["residual"]) == pytest.approx(amp / np.sqrt(2), rel=0.15)
    step = amp * 2 * np.pi * 0.02 / period / np.sqrt(2)
    assert np.median(st["step"]) == pytest.approx(step, rel=0.15)
    assert np.mean(st["corr_adjacent"]) > 0.95
    # relative to each tag: tag i's curve equals tag i+1's shifted by the spacing
    tag_x = s.layout.xyz_m[s.tag_index, 0]
    relative = amp * np.sin(2 * np.pi * (x - tag_x) / period)
    st2 = curve_stats(residual_curves(_with_phase(s, relative)))
    assert np.mean(st2["corr_shifted"]) > 0.95
    # two sines a phase 2 pi s / P apart correlate cos(2 pi s / P) (s = 8 cm)
    assert np.mean(st2["corr_adjacent"]) == pytest.approx(np.cos(2 * np.pi * 0.08 / period),
                                                           abs=0.1)


def test_matched_room_is_in_the_measured_band():
    """The matched room gives what the real recordings show (issue 9): a residual of
    0.6-1.0 rad rms at the true position that changes only ~0.1-0.25 rad per 2 cm, a tiny
    within-location spread, weakly correlated neighbours."""
    st = pooled_stats([sim.simulate("adarf-d2", seed=s) for s in range(3)])
    assert st.spread_rad < 0.03
    assert 0.6 < st.residual_rad < 1.0
    assert 0.10 < st.step_rad < 0.25
    assert st.step_rad < 0.35 * st.residual_rad  # smooth, not noise
    assert -0.2 < st.corr_adjacent < 0.6


def test_matched_room_error_grows_toward_grazing_angles():
    """As on the real recordings (D2: residual 0.34-0.48 rad at broadside to 1.07-1.16 at
    |u| 0.6-0.75, its change per 2 cm 0.075-0.087 to 0.27-0.29), the matched room's error
    is small and slow at broadside and grows toward the edges of the aperture."""
    st = pooled_stats([sim.simulate("adarf-d2", seed=s) for s in range(3)])
    assert st.residual_by_u[-1] > 2.0 * st.residual_by_u[0]
    assert st.step_by_u[-1] > 2.5 * st.step_by_u[0]
    assert st.step_by_u[0] < 0.1


def test_profile_over_the_angle_is_measured(free_sims):
    """An injected error whose amplitude grows with |u| is measured back as a growing
    profile; one of even amplitude as a flat one."""
    s = free_sims[0]
    x = s.antenna_survey_m[:, 0]
    v = s.antenna_survey_m - s.layout.xyz_m[s.tag_index]
    u = np.abs(v[:, 0]) / np.hypot(v[:, 0], v[:, 1])
    wave = np.sin(2 * np.pi * x / 0.3)
    grown = pooled_stats([_with_phase(s, (0.1 + 0.8 * u) * wave)])
    flat = pooled_stats([_with_phase(s, 0.4 * wave)])

    def ends(profile):
        v = [p for p in profile if np.isfinite(p)]
        assert len(v) >= 3  # the small scene's rail reaches |u| ~ 0.5
        return v[0], v[-1]

    lo, hi = ends(grown.residual_by_u)
    assert hi > 2.0 * lo
    lo, hi = ends(grown.step_by_u)
    assert hi > 2.0 * lo
    lo, hi = ends(flat.residual_by_u)
    assert 0.7 < hi / lo < 1.4


def test_tag_pattern_axis_and_growth():
    """``tag_pattern_growth`` scales the amplitude by 1 + g u²; on the ``'tangent'`` axis
    the pattern changes at the same pace per metre of reader travel at every angle, on
    the ``'sine'`` axis it slows toward the edges."""
    from tagorder.sim.room import tag_phase_pattern

    n = 4000
    tag = np.arange(n)

    def rms_at(scene, xs, rng_seed=0):
        v = np.column_stack([np.full(n, xs), np.full(n, -0.65), np.zeros(n)])
        return tag_phase_pattern(scene, v, tag, n, np.random.default_rng(rng_seed))

    grow = sim.scene_for("adarf-d2", 0, tag_pattern_phase_rad=0.3, tag_pattern_growth=12.0,
                         tag_pattern_axis="tangent")
    x_u = 0.65 * 0.6 / np.sqrt(1 - 0.36)  # reader offset where |u| = 0.6
    ratio = np.sqrt(np.mean(rms_at(grow, x_u) ** 2)) / np.sqrt(np.mean(rms_at(grow, 0.0) ** 2))
    assert ratio == pytest.approx(1 + 12 * 0.36, rel=0.1)
    for axis, slower in (("tangent", False), ("sine", True)):
        sc = sim.scene_for("adarf-d2", 0, tag_pattern_phase_rad=0.3, tag_pattern_growth=0.0,
                           tag_pattern_axis=axis)
        step_mid = np.sqrt(np.mean((rms_at(sc, 0.02) - rms_at(sc, 0.0)) ** 2))
        step_edge = np.sqrt(np.mean((rms_at(sc, x_u + 0.02) - rms_at(sc, x_u)) ** 2))
        if slower:
            assert step_edge < 0.7 * step_mid
        else:
            assert step_edge == pytest.approx(step_mid, rel=0.15)
    with pytest.raises(ValueError, match="tag_pattern_axis"):
        sim.scene_for("adarf-d2", 0, tag_pattern_axis="cosine")


def test_tag_pattern_alone_is_smooth_and_tag_specific():
    """No multipath, only each tag's own angle-dependent phase response: a smooth error
    of about its rms at the true position."""
    st = pooled_stats([sim.simulate("adarf-d2", seed=s, environment="free",
                                    tag_pattern_phase_rad=0.5, **SMALL) for s in range(2)])
    assert 0.2 < st.residual_rad < 0.6
    assert 0.05 < st.step_rad / st.residual_rad < 0.35


def test_matched_terms_are_off_elsewhere():
    """Only the matched room has shelf reflectors and tag patterns: the other rooms are
    unchanged."""
    for env in ("free", "low", "prevalent", "cluttered"):
        sc = sim.scene_for("mobitagbot-low", 0, environment=env)
        assert sc.shelf_reflectors_per_m == 0 and sc.tag_pattern_phase_rad == 0
    sc = sim.scene_for("adarf-d2", 0)
    assert sc.environment == "matched"
    assert sc.shelf_reflectors_per_m > 0 and sc.tag_pattern_phase_rad > 0


def test_no_truth_is_refused(free_sims):
    b = replace(free_sims[0].bundle, truth=None)
    with pytest.raises(ValueError, match="truth"):
        residual_curves(b)


def test_cli_writes_side_by_side(tmp_path, free_sims):
    from tagorder.io import write_bundle

    for i, s in enumerate(free_sims):
        write_bundle(s.bundle, tmp_path / "data" / "fake" / f"run{i}")
    r = CliRunner().invoke(app, ["bench", "realism", "--data", str(tmp_path / "data"),
                                 "--set", "fake", "--sim-seeds", "1", "--environment",
                                 "free", "--out", str(tmp_path / "out")])
    assert r.exit_code == 0, r.output
    md = (tmp_path / "out" / "realism.md").read_text()
    assert "real fake" in md and "sim free" in md and "residual rms" in md
    assert "sim free as fake" in md  # the simulated scenes laid out as the real runs
    assert "viewing angle" in md
    r = CliRunner().invoke(app, ["bench", "realism", "--data", str(tmp_path / "data"),
                                 "--set", "nope", "--out", str(tmp_path / "out")])
    assert r.exit_code == 2 and "nope" in r.output


def test_accuracy_simulates_sets_at_the_real_distances(tmp_path, free_sims):
    """The accuracy comparison simulates whole sets, one seed at each distance of the real
    set, and reports the spread of the sets' accuracies beside the pooled figure."""
    import json

    from tagorder.bench.realism import accuracy, markdown, real_geometries
    from tagorder.io import write_bundle

    data = tmp_path / "data"
    for i, s in enumerate(free_sims):
        write_bundle(s.bundle, data / "fake" / f"run{i}")
    dists = sorted({round(float(np.median(s.bundle.truth.xyz_m[:, 1])), 2)
                    for s in free_sims})
    real_json = tmp_path / "real.json"
    real_json.write_text(json.dumps({"runs": {"fake": 2}, "sets": {"fake": {
        "default": {"exact": 0.5, "within1": 0.75}}}}))
    acc = accuracy(data, "fake", 2, "free", methods=["default"], workers=1,
                   real_json=real_json)
    r = acc["methods"]["default"]
    assert acc["distances_m"] == dists and acc["sim_sets"] == 2
    assert len(r["sim_set_exact"]) == 2
    assert all(0.0 <= v <= 1.0 for v in r["sim_set_exact"])
    assert min(r["sim_set_exact"]) <= r["sim_exact"] <= max(r["sim_set_exact"])
    assert r["sim_sets_at_or_below_real"] == np.mean(np.array(r["sim_set_exact"]) <= 0.5)
    md = markdown({"command": "x", "seconds": 1.0, "sim_seeds": 1, "stats": {},
                   "accuracy": acc})
    with pytest.raises(ValueError, match="at least one simulated set"):
        accuracy(data, "fake", 0, "free", methods=["default"], real_json=real_json)
    assert "sim sets 10/50/90 %" in md and "sets ≤ real" in md
    (data / "empty").mkdir()
    with pytest.raises(ValueError, match="no bundles"):
        real_geometries(data, "empty")


def test_accuracy_sets_pool_each_seed_over_its_distances(tmp_path, monkeypatch, free_sims):
    """Each simulated set is one seed at every real distance: the per-set accuracy sums
    that seed's scenes (a stub scorer whose counts depend on the seed and the distance
    tells a wrong grouping apart)."""
    import json

    import tagorder.bench._pool as pool
    from tagorder.bench.realism import accuracy
    from tagorder.io import write_bundle

    data = tmp_path / "data"
    for i, s in enumerate(free_sims):
        write_bundle(s.bundle, data / "fake" / f"run{i}")
    dists = sorted({round(float(np.median(s.bundle.truth.xyz_m[:, 1])), 2)
                    for s in free_sims})
    assert len(dists) == 2

    def stub(fn, jobs, *, workers, progress_every=0):
        out = []
        for (_, methods, ov), seed in jobs:
            k = dists.index(ov["shelf_distance_m"])
            out.append({m: (seed + 2 * k, 0, 10) for m in methods})  # exact count
        return out

    monkeypatch.setattr(pool, "run_scenes", stub)
    real_json = tmp_path / "real.json"
    real_json.write_text(json.dumps({"runs": {"fake": 2}, "sets": {"fake": {
        "default": {"exact": 0.25, "within1": 0.5}}}}))
    r = accuracy(data, "fake", 3, "free", methods=["default"], workers=1,
                 real_json=real_json)["methods"]["default"]
    # set s: (s + 0) + (s + 2) exact of 20 tags
    assert r["sim_set_exact"] == [(2 * s + 2) / 20 for s in range(3)]
    assert r["sim_exact"] == pytest.approx(sum(2 * s + 2 for s in range(3)) / 60)
    assert r["sim_sets_at_or_below_real"] == pytest.approx(2 / 3)


def test_a_rerun_keeps_the_rooms_fits_and_notes(tmp_path):
    """A rerun without ``--fit`` keeps an earlier realism.json's fits and notes (named
    with the run they came from) instead of dropping them; a fitting run, or no earlier
    file, carries nothing."""
    import json

    from tagorder.bench.realism import keep_history, markdown

    prev = tmp_path / "realism.json"
    rep = {"command": "new", "stats": {}}
    keep_history(rep, prev)
    assert "history_from" not in rep
    prev.write_text(json.dumps({"command": "old --fit", "fits": [{"set": "D2-train"}],
                                "notes": ["how the room was fitted"]}))
    keep_history(rep, prev)
    assert rep["fits"] == [{"set": "D2-train"}] and rep["notes"] == ["how the room was fitted"]
    assert rep["history_from"] == "old --fit"
    fitted = {"command": "new --fit", "fits": [{"set": "x"}]}
    keep_history(fitted, prev)
    assert fitted["fits"] == [{"set": "x"}] and "history_from" not in fitted
    md = markdown({"command": "new", "stats": {}, "seconds": 1.0, "sim_seeds": 1,
                   "notes": ["n"], "history_from": "old"})
    assert "kept from an earlier run: `old`" in md


def test_run_geometry_lays_a_simulated_run_out_as_the_real_one():
    """A run's geometry (tags, spacing, distance, channels, aperture) read back from a
    bundle reproduces the scene that made it, and a 6-tag row on a 1 m rail keeps the
    1 m aperture (the preset's margin is for 8 tags: a 0.84 m one)."""
    from tagorder.bench.realism import run_geometry

    chans = sim.presets.ADARF_CHANNELS_HZ[:2]
    b = sim.simulate("adarf-d2", seed=3, environment="free", n_tags=6,
                     spacing_min_m=0.06, spacing_max_m=0.06, shelf_distance_m=0.57,
                     frequencies_hz=chans, path_margin_m=0.35, stop_dwell_s=0.1)
    g = run_geometry(b)
    assert g["n_tags"] == 6 and g["spacing_min_m"] == g["spacing_max_m"] == 0.06
    assert g["shelf_distance_m"] == 0.57 and g["frequencies_hz"] == tuple(chans)
    assert g["path_margin_m"] == pytest.approx(0.35, abs=0.011)
    again = run_geometry(sim.simulate("adarf-d2", seed=4, environment="free", **g,
                                      stop_dwell_s=0.1))
    assert again == g
    # the preset's own margin on 6 tags: a shorter rail than the recordings'
    short = run_geometry(sim.simulate("adarf-d2", seed=3, environment="free", n_tags=6,
                                      stop_dwell_s=0.1))
    assert short["path_margin_m"] < 0.25


def test_real_geometries_are_distinct_sorted_and_capped(tmp_path, monkeypatch):
    """Distinct run geometries, sorted by spacing then distance, at most the cap (evenly
    spaced, the first and last kept); ``mirrored`` cycles its seeds through them."""
    import tagorder.bench.realism as realism

    runs = [(sp, d) for sp in (0.04, 0.08) for d in (0.5, 0.6, 0.7)] + [(0.04, 0.5)]
    fake = [sim.simulate("adarf-d2", seed=i, environment="free", n_tags=3,
                         spacing_min_m=sp, spacing_max_m=sp, shelf_distance_m=d,
                         frequencies_hz=sim.presets.ADARF_CHANNELS_HZ[:1],
                         path_margin_m=0.2, stop_dwell_s=0.1)
            for i, (sp, d) in enumerate(runs)]
    monkeypatch.setattr(realism, "load_set", lambda data, name: fake)
    g = realism.real_geometries(tmp_path, "x")
    assert [(v["spacing_min_m"], v["shelf_distance_m"]) for v in g] == sorted(set(runs))
    # capped: shared out among the spacings, each keeping its nearest and farthest
    g4 = realism.real_geometries(tmp_path, "x", max_geometries=4)
    assert [(v["spacing_min_m"], v["shelf_distance_m"]) for v in g4] == [
        (0.04, 0.5), (0.04, 0.7), (0.08, 0.5), (0.08, 0.7)]
    g3 = realism.real_geometries(tmp_path, "x", max_geometries=3)
    assert [(v["spacing_min_m"], v["shelf_distance_m"]) for v in g3] == [
        (0.04, 0.5), (0.08, 0.5)]
    bs = realism.mirrored(tmp_path, "x", 7, "free")
    assert [realism.run_geometry(b) for b in bs] == [g[s % len(g)] for s in range(7)]
    # fewer seeds than geometries: spread through them, not the first few
    bs = realism.mirrored(tmp_path, "x", 3, "free")
    assert [realism.run_geometry(b) for b in bs] == [g[0], g[2], g[4]]


def test_run_geometry_needs_a_moving_reader():
    """A recording whose antennas never move along x (a reader beside a belt) has no rail
    to lay a simulated row along: refused, not laid out on a made-up 10 cm one."""
    from tagorder.bench.realism import run_geometry
    from tagorder.model import Poses

    b = sim.simulate("adarf-d2", seed=0, environment="free", n_tags=3, stop_dwell_s=0.1)
    xyz = b.reads.antenna_xyz_m
    still = replace(b.reads, antenna_xyz_m=None if xyz is None else
                    np.column_stack([np.zeros(len(xyz)), xyz[:, 1:]]))
    with pytest.raises(ValueError, match="never move"):
        run_geometry(replace(b, reads=still, poses=Poses.still()))


def test_by_spacing_tables_real_and_simulated_exact_per_spacing(tmp_path):
    """A real set with two spacings gets the exact order per spacing, real and simulated
    (per room, laid out as its runs); a set with one spacing gets none."""
    from tagorder.bench.realism import by_spacing, markdown
    from tagorder.io import write_bundle

    data = tmp_path / "data"
    for i, sp in enumerate((0.05, 0.05, 0.10)):
        b = sim.simulate("adarf-d2", seed=i, environment="free", n_tags=4,
                         spacing_min_m=sp, spacing_max_m=sp, stop_dwell_s=0.1,
                         frequencies_hz=sim.presets.ADARF_CHANNELS_HZ[:2])
        write_bundle(b, data / "two" / f"run{i}")
        if sp == 0.05:
            write_bundle(b, data / "one" / f"run{i}")
    bs = by_spacing(data, "two", 1, ["free"], methods=["default"], workers=1)
    assert bs["spacings_m"] == [0.05, 0.10] and bs["real_runs"] == 3
    for v in bs["real"]["default"] + bs["sim"]["free"]["default"]:
        assert 0.0 <= v <= 1.0
    assert by_spacing(data, "one", 1, ["free"], methods=["default"], workers=1) is None
    md = markdown({"command": "x", "seconds": 1.0, "sim_seeds": 1, "stats": {},
                   "by_spacing": [bs]})
    assert "Exact order per tag spacing" in md and "| default | sim free |" in md
    assert "5 cm" in md and "10 cm" in md


def test_by_spacing_groups_the_runs_by_their_spacing(tmp_path, monkeypatch):
    """Real and simulated rows are pooled per spacing, each under its own spacing: stub
    scorers whose counts depend on the spacing tell a wrong grouping apart."""
    import tagorder.bench._pool as pool
    from tagorder.bench.realism import by_spacing
    from tagorder.io import write_bundle

    data = tmp_path / "data"
    for i, sp in enumerate((0.05, 0.10, 0.05)):
        b = sim.simulate("adarf-d2", seed=i, environment="free", n_tags=4,
                         spacing_min_m=sp, spacing_max_m=sp, stop_dwell_s=0.1,
                         shelf_distance_m=0.5 + 0.1 * i,
                         frequencies_hz=sim.presets.ADARF_CHANNELS_HZ[:1])
        write_bundle(b, data / "two" / f"run{i}")

    def stub(fn, jobs, *, workers, progress_every=0):
        out = []
        for job, seed in jobs:
            if isinstance(job[0], str) and job[0] != "adarf-d2":  # a real run
                from tagorder.bench.realism import run_geometry
                from tagorder.io import load_bundle

                sp = run_geometry(load_bundle(job[0]))["spacing_min_m"]
                out.append({"spacing_m": sp, "default": (10 * sp, 10)})
            else:  # a simulated one (exact, within ±1, tags): exact by spacing and seed
                sp = job[2]["spacing_min_m"]
                out.append({"default": (round(50 * sp) + seed, 9, 10)})
        return out

    monkeypatch.setattr(pool, "run_scenes", stub)
    bs = by_spacing(data, "two", 2, ["free"], methods=["default"], workers=1)
    assert bs["spacings_m"] == [0.05, 0.10]
    assert bs["real"]["default"] == pytest.approx([0.05, 0.10])
    # spacing 0.05: two geometries x seeds 0, 1 -> (2 + 0) + (2 + 1) + (2 + 0) + (2 + 1)
    # exact of 40; spacing 0.10: one geometry -> (5 + 0) + (5 + 1) of 20
    assert bs["sim"]["free"]["default"] == pytest.approx([10 / 40, 11 / 20])


def test_by_spacing_pools_the_accuracy_comparisons_scenes(tmp_path, monkeypatch):
    """Given the accuracy comparison's results for the set, ``by_spacing`` pools their
    counts per geometry and simulates nothing again."""
    import tagorder.bench._pool as pool
    from tagorder.bench.realism import by_spacing, real_geometries
    from tagorder.io import write_bundle

    data = tmp_path / "data"
    for i, sp in enumerate((0.05, 0.10)):
        b = sim.simulate("adarf-d2", seed=i, environment="free", n_tags=4,
                         spacing_min_m=sp, spacing_max_m=sp, stop_dwell_s=0.1,
                         frequencies_hz=sim.presets.ADARF_CHANNELS_HZ[:1])
        write_bundle(b, data / "two" / f"run{i}")

    def stub(fn, jobs, *, workers, progress_every=0):
        out = []
        for job, _ in jobs:
            assert job[0] != "adarf-d2", "simulated again"
            out.append({"spacing_m": 0.05 if "run0" in job[0] else 0.10,
                        "default": (1, 4)})
        return out

    monkeypatch.setattr(pool, "run_scenes", stub)
    assert len(real_geometries(data, "two")) == 2
    acc = {"real_set": "two", "sim_sets": 3, "environment": "free",
           "methods": {"default": {"sim_geometry_counts": [[6, 12], [3, 12]]}}}
    bs = by_spacing(data, "two", 3, ["free"], methods=["default"], workers=1,
                    accuracies=[acc])
    assert bs["sim"]["free"]["default"] == pytest.approx([0.5, 0.25])
    assert bs["real"]["default"] == pytest.approx([0.25, 0.25])
