"""Issue targets on seeded simulator scenes. The fast subset runs in ``make test``; the
full sweeps (20 scenes per setting, the issue's targets) are ``@pytest.mark.slow``
(``make test-slow``)."""

import numpy as np
import pytest

from tagorder.bench.accuracy import Setting, aggregate, run_scene

PREV, LOW = "mobitagbot-prevalent", "mobitagbot-low"


def _agg(preset, overrides, methods, seeds):
    st = Setting("t", "t", preset, overrides, methods)
    return aggregate([run_scene(st, s) for s in range(seeds)], methods)


# Issue 3's targets on the repository's first simulator rooms ("low", "prevalent") are
# held by ``tagorder-grouped``, the default of that time. The present default (a
# differential hologram, designed from the real recordings: issue 9) gives up precision
# in those rooms, whose multipath errors are smaller than real rooms' (see
# bench/results/real.md and realism.md); its floor there is checked here with margin.
def test_fast_prevalent_close_spacing():
    r = _agg(PREV, {"spacing_min_m": 0.01, "spacing_max_m": 0.03},
             ["default", "tagorder-grouped", "mobitagbot", "tagoram-dah"], 3)
    g = r["tagorder-grouped"]
    assert g["exact"] >= 0.9 and g["within1"] >= 0.98 and g["x_err_median_cm"] <= 1.5
    assert r["default"]["within1"] >= 0.95
    assert r["default"]["x_err_median_cm"] <= 2.5
    # MobiTagbot beats Tagoram's DAH in prevalent multipath (MobiTagbot §6.2)
    assert r["mobitagbot"]["x_err_median_cm"] < r["tagoram-dah"]["x_err_median_cm"]


def test_fast_misplaced_books_found():
    r = _agg(PREV, {"n_misplaced": -1}, ["default", "tagorder-grouped"], 4)
    # the default calls a book misplaced only when it is sure: no false alarm
    assert r["default"]["misplaced_precision"] >= 0.99
    assert r["default"]["misplaced_recall"] >= 0.7
    assert r["tagorder-grouped"]["misplaced_recall"] >= 0.85


def test_fast_no_false_alarm_on_clean_close_shelves_in_the_matched_room(monkeypatch):
    """Issue 9: on clean 1-3 cm shelves at most one false alarm per 20 shelves. In the
    matched room, in continuous motion with 16 channels, the per-row σ alone
    (``sigma='model'``) flagged 45 books on 20 such shelves (bench/results/README.md); the
    default's σ (the larger of it and the block sandwich) must flag none on these three,
    and the per-row σ alone is the control that shows the check can fail."""
    from tagorder.bench import accuracy as acc

    ov = {"environment": "matched", "spacing_min_m": 0.01, "spacing_max_m": 0.03}
    st = Setting("t", "t", PREV, ov, ["default", "default-model-sigma"])
    monkeypatch.setitem(acc.EXTRA, "default-model-sigma", ("default", {"sigma": "model"}))
    scenes = [run_scene(st, s) for s in (100, 101, 102)]
    assert sum(sc["default"]["fp"] for sc in scenes) == 0
    assert sum(sc["default-model-sigma"]["fp"] for sc in scenes) >= 2


@pytest.mark.slow
@pytest.mark.parametrize("preset,lo,hi,exact,within1", [
    (PREV, 0.01, 0.03, 0.95, None),
    (PREV, 0.03, 0.06, 0.99, 1.0),
    (LOW, 0.01, 0.03, None, 1.0),
    (LOW, 0.03, 0.06, None, 1.0),
])
def test_issue_targets_ordering(preset, lo, hi, exact, within1):
    methods = ["tagorder-grouped", "mobitagbot", "mobitagbot-mf", "tagoram-dah"]
    r = _agg(preset, {"spacing_min_m": lo, "spacing_max_m": hi}, methods, 20)
    d = r["tagorder-grouped"]
    if exact is not None:
        assert d["exact"] >= exact
    if within1 is not None:
        assert d["within1"] >= within1
    if preset == PREV:
        assert d["x_err_median_cm"] <= 1.5
    # default at least as good as every paper method at ordering
    assert d["exact"] >= max(r[m]["exact"] for m in methods[1:]) - 1e-9


@pytest.mark.slow
def test_issue_targets_misplaced():
    r = _agg(PREV, {"n_misplaced": -1}, ["tagorder-grouped"], 20)
    assert r["tagorder-grouped"]["misplaced_recall"] >= 0.99
    assert r["tagorder-grouped"]["misplaced_precision"] >= 0.99


def test_aggregate_pools_tags_and_counts():
    scenes = [{"m": {"n": 10, "exact": 9, "within1": 10, "x_err": [0.01] * 10, "tp": 1,
                     "fp": 0, "fn": 1, "time_s": 1.0}},
              {"m": {"n": 10, "exact": 7, "within1": 9, "x_err": [0.03] * 10, "tp": 2,
                     "fp": 1, "fn": 0, "time_s": 2.0}}]
    a = aggregate(scenes, ["m"])["m"]
    assert a["exact"] == pytest.approx(0.8)
    assert a["within1"] == pytest.approx(0.95)
    assert a["x_err_median_cm"] == pytest.approx(2.0)
    assert a["misplaced_precision"] == pytest.approx(0.75)
    assert a["misplaced_recall"] == pytest.approx(0.75)
    assert (a["misplaced_found"], a["false_alarms"], a["misplaced_missed"]) == (3, 1, 1)
    assert np.isfinite(a["time_per_scene_s"])


def test_bench_accuracy_quick_writes_results(tmp_path):
    import json

    from tagorder.bench.accuracy import run

    rep = run(tmp_path, seeds=1, quick=True, workers=1, progress=False)
    js = json.loads((tmp_path / "accuracy.json").read_text())
    assert js["settings"][0]["results"]["default"]["scenes"] == 1
    assert {s["name"] for s in rep["settings"]} == {"matched 1-3 cm", "prevalent 1-3 cm",
                                                    "low 1-3 cm"}
    assert rep["settings"][0]["overrides"]["environment"] == "matched"  # the default room
    md = (tmp_path / "accuracy.md").read_text()
    assert "| prevalent 1-3 cm | default |" in md
    # default's reliability per group, beside the pooled table
    assert "## default's reliability per group" in md
    per_group = md.split("## default's reliability per group")[1]
    assert "| matched | [" in per_group and "| low-1m | [" in per_group
    assert (tmp_path / "accuracy_cdf.png").stat().st_size > 0


def test_a_targets_setting_runs_its_own_number_of_scenes(tmp_path, monkeypatch):
    """The ``targets`` group's settings run their fixed number of scenes whatever
    ``--seeds`` (issue 9's false alarms per 20 shelves need more than 20), and the report
    says how many."""
    from tagorder.bench import accuracy as acc

    named = {s.name: s for s in acc.settings()}
    assert named["matched 1-3 cm, 100 shelves"].scenes == 100
    assert named["matched misplaced 1-3, 3-6 cm, 100 shelves"].methods == ["default"]
    few = Setting("few", "targets", PREV, {"n_tags": 6}, ["default"], scenes=3)
    monkeypatch.setattr(acc, "settings", lambda quick=False, environment="matched": [few])
    rep = acc.run(tmp_path, seeds=1, workers=1, progress=False)
    assert rep["settings"][0]["results"]["default"]["scenes"] == 3
    assert "3 per `targets` setting" in (tmp_path / "accuracy.md").read_text()
