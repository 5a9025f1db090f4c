"""Every hologram method on simulated scenes: it runs, ranks uniquely, and places tags
where the physics says; the papers' specific mechanisms behave as designed."""

import numpy as np
import pytest

from tagorder import sim
from tagorder.localize import available_methods
from tagorder.localize.mobitagbot import entropy_weights, exclusion_weights, location_entropy
from tagorder.localize.preprocess import virtual_array
from tagorder.model import Reads
from tagorder.pipeline import locate_bundle, prepare
from tagorder.score import score_result

HOLOGRAM = ["default", "mobitagbot-mf", "mobitagbot", "tagoram-nh", "tagoram-ah",
            "tagoram-dah"]


@pytest.fixture(scope="module")
def low_scene():
    return sim.simulate("mobitagbot-low", seed=11, n_tags=8, spacing_min_m=0.03,
                        spacing_max_m=0.05)


@pytest.mark.parametrize("method", HOLOGRAM)
def test_method_runs_and_ranks(low_scene, method):
    res = locate_bundle(low_scene, method)
    assert res.method == method
    assert sorted(t.rank for t in res.tags) == list(range(len(res.tags)))
    assert len(res.tags) + len(res.unplaced) == low_scene.reads.n_tags
    region = low_scene.survey.search_region
    for t in res.tags:
        assert region.x_m[0] - 1e-9 <= t.x_m <= region.x_m[1] + 1e-9
        assert 0.0 <= t.confidence <= 1.0


def test_registry_lists_paper_methods():
    names = available_methods()
    for m in HOLOGRAM:
        assert m in names


def test_offset_aware_methods_locate_in_low_multipath(low_scene):
    """Methods that cancel per-row offsets place every tag within 2 cm along the shelf in
    a low-multipath scene; NH (no offset handling, as the paper's naive hologram) does not
    do as well."""
    errs = {}
    for m in ("default", "mobitagbot-mf", "tagoram-dah"):
        s = score_result(locate_bundle(low_scene, m).to_json(), low_scene.truth)
        assert s.within1 == 1.0, m
        assert s.x_err_p90_m < 0.02, (m, s.x_err_p90_m)
        errs[m] = s.x_err_median_m
    nh = score_result(locate_bundle(low_scene, "tagoram-nh").to_json(), low_scene.truth)
    assert nh.x_err_median_m > min(errs.values())


def test_too_few_reads_is_unplaced_not_guessed(low_scene):
    r = low_scene.reads
    first = r.epcs[0]
    keep = (r.epc_index != 0) | (np.cumsum(r.epc_index == 0) <= 3)
    b = sim.simulate("mobitagbot-low", seed=11, n_tags=8, spacing_min_m=0.03,
                     spacing_max_m=0.05)
    b.reads = r.take(keep)
    res = locate_bundle(b, "default")
    assert first in res.unplaced
    assert "reads" in res.notes[first]
    assert first not in {t.epc for t in res.tags}


def test_stray_tags_unknown_to_catalogue_are_ignored():
    b = sim.simulate("library-demo", seed=4, n_stray_tags=3)
    assert b.reads.n_tags == 23
    res = locate_bundle(b, "default")
    assert len(res.ignored) == 3
    assert len(res.tags) == 20
    js = res.to_json()
    assert len(js["ignored"]) == 3


def test_entropy_high_for_clean_low_for_irregular_locations():
    """Eq. 5: a location whose channel phases lie on a straight line (no multipath) has
    entropy near 1; one with irregular phases has less; eq. 6 gives it less weight."""
    rng = np.random.default_rng(0)
    freqs = 920.625e6 + 250e3 * np.arange(16)
    n_loc = 12
    rows = []
    for loc in range(n_loc):
        for i, f in enumerate(freqs):
            base = 4 * np.pi * f * 1.0 / 299792458.0 + 0.3 * i  # constant channel offsets
            bad = loc == 5
            ph = base + (rng.normal(0, 1.0) if bad else rng.normal(0, 0.02))
            for _ in range(3):
                rows.append((loc * 0.05 + 0.01, f, ph % (2 * np.pi)))
    arr = np.array(rows)
    n = len(arr)
    reads = Reads.from_columns(time_s=np.arange(n) * 1e-3, epc=np.array(["AB"] * n),
                               antenna=np.ones(n), frequency_hz=arr[:, 1],
                               phase_rad=arr[:, 2])
    xyz = np.column_stack([arr[:, 0], np.zeros(n), np.zeros(n)])
    tag = next(reads.with_positions(xyz).by_tag())
    va = virtual_array(tag, bin_m=0.05, location_m=0.05, pi_ambiguity=False)
    e = location_entropy(va)
    assert e.shape == (n_loc,)
    assert np.nanargmin(e) == 5
    assert np.all(np.delete(e, 5) > 0.99)
    w = entropy_weights(e)
    assert np.argmin(w) == 5 and np.all(w > 0)
    assert exclusion_weights(e)[5] == 0.0
    assert exclusion_weights(e).sum() == n_loc - 1


def test_dah_robust_reference_survives_a_bad_first_read():
    """Tagoram DAH with the paper's first-read reference is spoiled by one bad read per
    row; the robust reference is not (issue: 'a single bad reference read must not spoil
    the image')."""
    b = sim.simulate("mobitagbot-low", seed=3, n_tags=6, spacing_min_m=0.04,
                     spacing_max_m=0.06)
    work, _ = prepare(b)
    r = work.reads
    # corrupt the earliest read of every (tag, antenna, frequency) by +2 rad
    key = (r.epc_index.astype(np.int64) * 10 + r.antenna) * 100 + np.unique(
        r.frequency_hz, return_inverse=True)[1]
    _, first = np.unique(key, return_index=True)
    phase = r.phase_rad.copy()
    phase[first] = (phase[first] + 2.0) % (2 * np.pi)
    from dataclasses import replace

    b.reads = replace(r, phase_rad=phase)
    first_s = score_result(locate_bundle(b, "tagoram-dah", options={
        "reference": "first", "bin_m": 1e-4}).to_json(), b.truth)
    robust_s = score_result(locate_bundle(b, "tagoram-dah", options={
        "bin_m": 1e-4}).to_json(), b.truth)
    assert robust_s.x_err_median_m < 0.01
    assert first_s.x_err_median_m > 2 * robust_s.x_err_median_m


@pytest.mark.parametrize("motion", ["stop-and-go", "continuous"])
def test_pi_ambiguity_detected_and_survived(motion):
    """Detected on every tag (continuous motion leaves few reads per bin: the detector
    compares consecutive reads of a row instead), never on clean data, and π handling is
    never worse than none: on flipped reads it orders better than ignoring the flips, on
    clean reads it changes nothing."""
    b = sim.simulate("mobitagbot-prevalent", seed=5, pi_ambiguity=True, motion=motion)
    for method in ("default", "tagorder-grouped", "mobitagbot-mf"):
        res = locate_bundle(b, method)
        assert all(t.info["phase_mult"] == 2 for t in res.tags)
        s = score_result(res.to_json(), b.truth)
        off = score_result(locate_bundle(b, method, options={"pi_ambiguity": False}
                                         ).to_json(), b.truth)
        assert s.within1 >= 0.9 and s.within1 >= off.within1
        assert s.x_err_median_m < 0.03 and s.x_err_median_m < off.x_err_median_m
    clean_b = sim.simulate("mobitagbot-prevalent", seed=5, motion=motion)
    clean = locate_bundle(clean_b, "default")
    assert all(t.info["phase_mult"] == 1 for t in clean.tags)
    forced = locate_bundle(clean_b, "default", options={"pi_ambiguity": False})
    assert clean.to_json() == forced.to_json()
