"""``tagorder bench shifts``: the part of a tag's phase error that looks like a shift."""

from __future__ import annotations

import json
from dataclasses import replace

import numpy as np
import pytest
from typer.testing import CliRunner

from tagorder import sim
from tagorder.bench.shifts import (
    SET_DISTANCES_M,
    apparent_shifts,
    cross_set_correlation,
    independent_shift_exact,
    relative,
    summarise,
    tag_persistence,
)
from tagorder.cli import app
from tagorder.io import write_bundle

SMALL = dict(n_tags=4, frequencies_hz=sim.presets.ADARF_CHANNELS_HZ[::2])


@pytest.fixture(scope="module")
def free_bundle():
    """The D2 geometry with no multipath and no tag pattern: the phase is the geometry."""
    return sim.run(sim.scene_for("adarf-d2", 0, environment="free", **SMALL)).bundle


def _in_true_order(bundle, values):
    order = np.argsort(bundle.truth.rank)
    return np.asarray(values)[order]


@pytest.mark.parametrize("depth", ["free", "known"])
def test_a_tag_moved_in_the_truth_shows_the_move_back(free_bundle, depth):
    """Truth that puts one tag 3 cm further on than its reads say: its apparent shift is
    the -3 cm that takes it back to where the phases place it; the other tags' are ~0."""
    base = apparent_shifts(free_bundle, depth=depth)
    assert np.all(np.abs(base) < 0.003), base
    xyz = np.asarray(free_bundle.truth.xyz_m, dtype=float).copy()
    order = np.argsort(free_bundle.truth.rank)
    moved = order[1]  # the second tag in true order
    xyz[moved, 0] += 0.03
    b = replace(free_bundle, truth=replace(free_bundle.truth, xyz_m=xyz))
    got = apparent_shifts(b, depth=depth)
    assert got[1] == pytest.approx(-0.03, abs=0.003)
    others = np.delete(got, 1)
    assert np.all(np.abs(others) < 0.003), got


def test_a_depth_error_in_the_truth_moves_only_the_known_depth_fit(free_bundle):
    """Truth 5 cm too deep for every tag: fitting the depth absorbs it (shifts ~0); held
    at the wrong depth, a tag off the aperture's centre takes part of it as a shift."""
    xyz = np.asarray(free_bundle.truth.xyz_m, dtype=float).copy()
    xyz[:, 1] += 0.05
    b = replace(free_bundle, truth=replace(free_bundle.truth, xyz_m=xyz))
    assert np.all(np.abs(apparent_shifts(b, depth="free")) < 0.003)
    assert np.max(np.abs(apparent_shifts(b, depth="known"))) > 0.005


def test_bad_depth_mode_is_refused(free_bundle):
    with pytest.raises(ValueError, match="depth must be"):
        apparent_shifts(free_bundle, depth="fixed")


def test_independent_shift_rows():
    assert independent_shift_exact(np.zeros(5), 0.01, 0.03) == 1.0
    shifts = np.random.default_rng(1).normal(0, 0.03, 400)
    close = independent_shift_exact(shifts, 0.01, 0.03, draws=2000)
    wide = independent_shift_exact(shifts, 0.08, 0.08, draws=2000)
    assert 0.1 < close < wide < 1.0
    assert independent_shift_exact(np.full(3, 5.0), 0.01, 0.03) == 1.0  # a common shift
    assert independent_shift_exact(np.array([np.nan, 10.0, -10.0]), 0.01, 0.03) < 0.6
    with pytest.raises(ValueError, match="no finite"):
        independent_shift_exact(np.array([np.nan]), 0.01, 0.03)
    with pytest.raises(ValueError, match="lo <= hi"):
        independent_shift_exact(np.zeros(3), 0.03, 0.01)


def test_relative_and_summary_statistics():
    assert relative(np.array([1.0, 2.0, np.nan, 4.0])).tolist()[:2] == [-1.0, 0.0]
    runs = [{"shift_free_m": [0.01, -0.01, 0.0], "shift_known_m": [0.0, 0.0, 0.0],
             "error_m": [0.02, -0.02, 0.0], "exact_shifted_free": 1.0,
             "exact_shifted_known": 1.0, "exact_method": 0.5}]
    s = summarise(runs)
    assert s["free"]["rms_cm"] == pytest.approx(100 * np.sqrt(2e-4 / 3), abs=0.01)
    assert s["free"]["corr_with_error"] == pytest.approx(1.0)
    assert s["exact_method"] == 0.5 and s["error_rms_cm"] > s["free"]["rms_cm"]


def _run(tags, free, known=None):
    return {"tags": tags, "shift_free_m": free,
            "shift_known_m": free if known is None else known}


def test_tag_persistence_separates_a_tag_s_own_shift_from_run_noise():
    """Four tags, each with a shift of its own (sd 3 cm) plus run-to-run noise (sd 1 cm)
    over 300 runs: the intra-tag correlation is near 0.9; with the tags' labels shuffled
    from run to run (no shift stays with a tag) near 0; a NaN shift is left out; one run
    (no tag seen twice) says nothing."""
    rng = np.random.default_rng(3)
    own = rng.normal(0, 0.03, 4)
    tags = ["A", "B", "C", "D"]
    runs = [_run(tags, (own + rng.normal(0, 0.01, 4)).tolist()) for _ in range(300)]
    p = tag_persistence(runs)
    assert 0.8 < p["free"]["icc"] <= 1.0 and p["free"]["tags"] == 4
    shuffled = [_run(list(rng.permutation(tags)), r["shift_free_m"]) for r in runs]
    assert tag_persistence(shuffled)["free"]["icc"] < 0.1
    runs[0]["shift_known_m"] = [float("nan"), 0.0, 0.0, 0.0]
    assert tag_persistence(runs)["known"]["values"] == 4 * 300 - 1
    one = tag_persistence(runs[1:2])
    assert one["free"]["icc"] is None and one["free"]["values"] == 4


def test_cross_set_correlation_pairs_tags_by_epc_across_sets():
    """Two sets holding the same five tags in other orders, and a third sharing four (too
    few): one pair, correlated by tag (not by position in the row), per depth with the
    tags it is over."""
    tags = ["T1", "T2", "T3", "T4", "T5"]
    own = [0.02, 0.0, -0.02, 0.01, -0.005]
    a = [_run(tags, own), _run(tags, [v + 0.001 for v in own])]
    order = [2, 0, 4, 1, 3]
    b = [_run([tags[i] for i in order], [own[i] + 0.002 for i in order])]
    c = [_run(["T1", "T2", "T3", "T4", "T9"], [0.0, 0.01, 0.02, 0.0, 0.0])]
    rows = cross_set_correlation({"A": a, "B": b, "C": c})
    assert [r["sets"] for r in rows] == [["A", "B"]]
    assert rows[0]["free"]["tags"] == 5 and rows[0]["free"]["corr"] > 0.99
    b[0]["shift_known_m"] = [float("nan")] + b[0]["shift_known_m"][1:]
    rows = cross_set_correlation({"A": a, "B": b})
    assert rows[0]["known"]["tags"] == 4 and rows[0]["free"]["tags"] == 5
    flipped = [_run([tags[i] for i in order], [-own[i] for i in order])]
    assert cross_set_correlation({"A": a, "B": flipped})[0]["free"]["corr"] < -0.99


def test_bench_shifts_help_names_the_simulated_sets_distances():
    r = CliRunner().invoke(app, ["bench", "shifts", "--help"], terminal_width=200)
    assert r.exit_code == 0
    text = " ".join(r.output.split())
    assert all(f"{d:g}" in text for d in SET_DISTANCES_M) and "--set-seeds" in text


def test_bench_shifts_command(tmp_path, free_bundle):
    """The command on a converted-set folder (two simulated runs standing in for a real
    set), with one scene per simulated room and setting: both files, every group."""
    data = tmp_path / "data"
    for i in range(2):
        write_bundle(free_bundle, data / "SET-A" / f"run{i}")
    out = tmp_path / "res"
    r = CliRunner().invoke(app, ["bench", "shifts", "--data", str(data), "--sim-seeds", "1",
                                 "--robot-seeds", "1", "--set-seeds", "1", "--out", str(out),
                                 "--workers", "1"])
    assert r.exit_code == 0, r.output
    rep = json.loads((out / "shifts.json").read_text())
    assert set(rep["real"]) == {"SET-A"} and rep["real"]["SET-A"]["runs"] == 2
    assert rep["real"]["SET-A"]["free"]["rms_cm"] < 0.3
    assert rep["real"]["SET-A"]["exact_method"] == 1.0
    assert set(rep["rooms"]) == {"matched", "prevalent", "cluttered"}
    assert "matched 1-3 cm" in rep["robot"]
    md = (out / "shifts.md").read_text()
    assert "tagorder bench shifts --data DATA" in md and "| SET-A | 2 | free |" in md
    # one set of the same tags twice: the set and each simulated room get a persistence row
    assert set(rep["persistence"]) == {"SET-A", "sim matched", "sim prevalent", "sim cluttered"}
    # the seed's row, its tags keyed by seed: each tag once a distance
    sm = rep["persistence"]["sim matched"]["free"]
    assert sm["tags"] == 8 and sm["values"] == 8 * len(SET_DISTANCES_M)
    assert "## Is the shift the tag's own?" in md and "| sim matched |" in md


def test_bench_shifts_command_refuses_a_missing_set(tmp_path):
    (tmp_path / "data").mkdir()
    r = CliRunner().invoke(app, ["bench", "shifts", "--data", str(tmp_path / "data"),
                                 "--set", "NOPE", "--out", str(tmp_path / "res")])
    assert r.exit_code != 0 and "NOPE" in r.output
