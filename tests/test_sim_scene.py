"""The simulator's API, presets, layout and bundle contents."""

from __future__ import annotations

import re
import time

import numpy as np
import pytest

from tagorder.sim import (
    CHANNEL_PLANS,
    ENVIRONMENTS,
    PRESETS,
    Scene,
    preset_builder,
    run,
    scene_for,
    simulate,
)
from tagorder.sim.layout import misplace

TWO_PI = 2 * np.pi
HEX24 = re.compile(r"[0-9A-F]{24}")

# every preset, with the aisle cut down so the test stays fast
PRESET_CASES = [(name, {"n_tags": 200} if name == "aisle" else {}) for name in PRESETS]


def test_presets_are_the_documented_set() -> None:
    assert set(PRESETS) == {
        "mobitagbot-low", "mobitagbot-prevalent", "library-demo", "stpp-library",
        "stpp-conveyor", "stpp-home", "stpp-home-pi", "tagoram-linear", "tagoram-circular",
        "tagoram-trackpoint", "tagoram-unknown", "aisle", "adarf-d2"}
    for name, desc in PRESETS.items():
        assert desc, name
        doc = preset_builder(name).__doc__
        # a paper's setup cites its section; a real recording's geometry names its importer
        assert "§" in doc or "tagorder.io." in doc, (
            f"{name}'s docstring must cite the paper section (or recording) it mirrors")


def test_unknown_override_is_a_type_error_naming_it() -> None:
    with pytest.raises(TypeError) as exc:
        scene_for("mobitagbot-low", 0, n_tagz=5)
    msg = str(exc.value)
    assert "n_tagz" in msg and "n_tags" in msg and "pi_ambiguity" in msg


def test_unknown_preset_and_bad_values_are_named() -> None:
    with pytest.raises(ValueError, match="no-such-preset"):
        scene_for("no-such-preset", 0)
    with pytest.raises(ValueError, match="channel_plan"):
        scene_for("mobitagbot-low", 0, channel_plan="mars")
    with pytest.raises(ValueError, match="spacing_min_m"):
        scene_for("mobitagbot-low", 0, spacing_min_m=0.1, spacing_max_m=0.05)
    with pytest.raises(ValueError, match="n_channels"):
        scene_for("mobitagbot-low", 0, n_channels=17)


def test_scene_is_fully_resolved_and_environment_override_brings_its_values() -> None:
    low = scene_for("mobitagbot-low", 0)
    assert isinstance(low, Scene)
    assert low.speed_drift is not None and -0.05 <= low.speed_drift <= 0.05
    assert low.back_reflection == ENVIRONMENTS["low"]["back_reflection"]
    prev = scene_for("mobitagbot-low", 0, environment="prevalent")
    assert prev.back_reflection == ENVIRONMENTS["prevalent"]["back_reflection"]
    assert prev.dynamic_multipath is True
    kept = scene_for("mobitagbot-low", 0, environment="prevalent", back_reflection=0.3)
    assert kept.back_reflection == 0.3
    assert scene_for("mobitagbot-low", 0) == scene_for("mobitagbot-low", 0)


def test_channel_plans_and_subsets() -> None:
    china = np.array(CHANNEL_PLANS["china"])
    assert len(china) == 16 and china[0] == 920.625e6 and china[-1] == 924.375e6
    fcc = np.array(CHANNEL_PLANS["fcc"])
    assert len(fcc) == 50 and fcc[0] == 902.75e6 and fcc[-1] == 927.25e6
    assert CHANNEL_PLANS["etsi"] == (865.7e6, 866.3e6, 866.9e6, 867.5e6)
    freq, index = scene_for("mobitagbot-low", 0, n_channels=4).channels()
    assert len(freq) == 4 and set(freq) <= set(china)
    assert np.all(china[index - 1] == freq)
    b = simulate("mobitagbot-low", seed=0, channel_plan="etsi", n_tags=5)
    assert set(np.unique(b.reads.frequency_hz)) <= set(CHANNEL_PLANS["etsi"])
    assert len(np.unique(b.reads.frequency_hz)) == 4
    b = simulate("stpp-library", seed=0)
    assert np.all(b.reads.frequency_hz == 922.375e6)


@pytest.mark.parametrize(("name", "kw"), PRESET_CASES)
def test_every_preset_gives_a_valid_bundle(name: str, kw: dict) -> None:
    b = simulate(name, seed=3, **kw)
    r, s, truth = b.reads, b.survey, b.truth
    assert len(r) > 100
    assert all(HEX24.fullmatch(str(e)) for e in r.epcs)
    assert np.all((r.phase_rad >= 0) & (r.phase_rad < TWO_PI))
    assert np.all(np.diff(r.time_s) >= 0)
    assert set(np.unique(r.antenna)) <= set(s.antennas)
    assert np.all(np.isin(np.unique(r.frequency_hz), s.frequencies_hz))
    assert r.time_s[-1] <= b.poses.time_s[-1] + 1e-3 or len(b.poses) == 1
    assert np.all(np.diff(b.poses.time_s) > 0)
    for a in s.antennas.values():
        assert a.offset_m.shape == (3,) and abs(np.linalg.norm(a.boresight) - 1) < 1e-9
    # truth: ranks a permutation ordered by x, every tag read, inside the search region
    assert sorted(truth.rank) == list(range(len(truth.epc)))
    assert np.all(np.diff(truth.xyz_m[np.argsort(truth.rank), 0]) > 0)
    assert set(truth.epc) <= set(r.epcs)
    reg = s.search_region
    # world-frame moving tags: truth is where they are at t = 0, the region where they
    # can be when first read (tests/test_track.py tracks them from it)
    moving = s.extra.get("motion", {}).get("kind") == "tags-moving"
    for axis, (lo, hi) in enumerate((reg.x_m, reg.y_m, reg.z_m)):
        if moving and axis == 0:
            continue
        assert np.all(truth.xyz_m[:, axis] >= lo - 1e-9), (name, axis)
        assert np.all(truth.xyz_m[:, axis] <= hi + 1e-9), (name, axis)
    assert "motion" in s.extra
    if name in ("tagoram-circular", "tagoram-unknown"):
        assert b.catalog is None
    else:
        assert set(b.catalog.epc) == set(truth.epc)
    assert b.notes and any("reads per tag" in n for n in b.notes)


def test_epcs_exercise_string_handling() -> None:
    epcs = simulate("mobitagbot-low", seed=5).truth.epc
    assert len(set(epcs)) == len(epcs)
    assert any(e.startswith("0") for e in epcs)
    assert any(e.isdigit() for e in epcs)
    assert any(e.startswith("E280") for e in epcs)


def test_misplaced_books_are_moved_2_to_10_places() -> None:
    for seed in range(4):
        b = simulate("library-demo", seed=seed)
        cat, truth = b.catalog, b.truth
        assert len(truth.misplaced) == 3
        assert list(cat.position) == list(range(len(cat)))
        assert all(lbl for lbl in cat.label)
        expected = list(cat.epc)
        found = [str(e) for e in truth.epc[np.argsort(truth.rank)]]
        moved = set(truth.misplaced)
        # the books that were not moved keep the catalogue order
        assert [e for e in found if e not in moved] == [e for e in expected if e not in moved]
        for e in moved:
            keep_found = [x for x in found if x not in moved or x == e]
            keep_cat = [x for x in expected if x not in moved or x == e]
            d = abs(keep_found.index(e) - keep_cat.index(e))
            assert 2 <= d <= 10, (seed, e, d)


def test_misplace_helper_edge_cases() -> None:
    rng = np.random.default_rng(0)
    phys, moved = misplace(10, 0, 2, 10, rng)
    assert list(phys) == list(range(10)) and len(moved) == 0
    phys, moved = misplace(12, 2, 2, 10, rng)
    assert sorted(phys) == list(range(12)) and len(moved) == 2


def test_deterministic_per_seed_and_seeds_differ() -> None:
    a = simulate("mobitagbot-prevalent", seed=11)
    b = simulate("mobitagbot-prevalent", seed=11)
    c = simulate("mobitagbot-prevalent", seed=12)
    for col in ("time_s", "phase_rad", "rssi_dbm", "frequency_hz", "antenna"):
        assert np.array_equal(getattr(a.reads, col), getattr(b.reads, col))
    assert np.array_equal(a.reads.epc, b.reads.epc)
    assert np.array_equal(a.truth.xyz_m, b.truth.xyz_m)
    assert not np.array_equal(a.truth.xyz_m, c.truth.xyz_m)
    assert len(a.reads) != len(c.reads) or not np.array_equal(a.reads.phase_rad,
                                                                 c.reads.phase_rad)


def test_moving_tag_bundles_are_in_the_belt_frame() -> None:
    b = simulate("stpp-conveyor", seed=1)
    motion = b.survey.extra["motion"]
    assert motion["kind"] == "conveyor" and motion["belt_velocity_m_s"] == [-0.3, 0.0, 0.0]
    # the fixed antenna moves along +x at the belt speed in the belt's frame
    v = np.diff(b.poses.x_m) / np.diff(b.poses.time_s)
    assert np.allclose(v, 0.3)
    still = simulate("tagoram-linear", seed=1, known_track=False)
    assert len(still.poses) == 1 and still.survey.extra["motion"]["kind"] == "tags-moving"
    assert still.survey.speed_calibration is None
    turn = simulate("tagoram-circular", seed=1)
    assert turn.survey.extra["motion"]["kind"] == "turntable"
    assert np.all(np.diff(turn.poses.heading_rad) < 0)  # antennas circle clockwise


def test_stray_tags_are_read_but_not_in_truth_or_catalogue() -> None:
    b = simulate("mobitagbot-low", seed=2, n_stray_tags=3)
    strays = set(b.reads.epcs) - set(b.truth.epc)
    assert len(strays) >= 1
    assert not strays & set(b.catalog.epc)


def test_twenty_tag_survey_is_fast() -> None:
    t0 = time.perf_counter()
    sim = run(scene_for("library-demo", 7))
    elapsed = time.perf_counter() - t0
    assert len(sim.bundle.reads) > 5000
    assert elapsed < 5.0, f"20-tag survey took {elapsed:.2f} s"


def test_write_and_load_round_trip(tmp_path) -> None:
    io = pytest.importorskip("tagorder.io")
    b = simulate("library-demo", seed=4)
    io.write_bundle(b, tmp_path / "bundle")
    back = io.load_bundle(tmp_path / "bundle")
    assert len(back.reads) == len(b.reads)
    assert np.allclose(back.reads.phase_rad, b.reads.phase_rad)
    assert back.truth.misplaced == b.truth.misplaced
    assert back.survey.speed_calibration == b.survey.speed_calibration


def test_scene_fields_of_the_wrong_type_are_named():
    """A bool, int or float field given a value of another type (e.g. from ``--set`` JSON)
    is a TypeError naming the field, not a numpy error in the run."""
    from tagorder.sim import simulate

    for field, value in [("pi_ambiguity", 1.0), ("n_misplaced", 2.0), ("n_tags", True),
                         ("phase_noise_rad", "0.3"), ("shadowing", "yes")]:
        with pytest.raises(TypeError, match=f"Scene.{field}="):
            simulate("mobitagbot-prevalent", seed=0, **{field: value})
    # ints are floats, numpy scalars are their types, None where allowed
    b = simulate("mobitagbot-prevalent", seed=0, n_tags=4, shelf_distance_m=1,
                 phase_noise_rad=np.float64(0.1), pi_ambiguity=np.bool_(False),
                 n_channels=None)
    assert len(b.truth.epc) == 4
