"""STPP's accuracy targets on ≥ 20 seeded scenes each (slow: ``make test-slow``).

Thresholds sit below what the benchmark measures (bench/results/stpp.md), with margin.
"""

from __future__ import annotations

import pytest

from tagorder.bench.stpp import CONV, LIB, Setting, aggregate, run_scene

pytestmark = pytest.mark.slow

SEEDS = range(20)


def _acc(setting: Setting) -> dict:
    scenes = [run_scene(setting, seed) for seed in SEEDS]
    return aggregate(scenes, list(setting.variants))


def test_belt_10cm_x() -> None:
    r = _acc(Setting("belt", "x", CONV, {"n_tags": 20, "spacing_min_m": 0.1,
                                        "spacing_max_m": 0.1}))["stpp"]
    assert r["exact"] >= 0.95


def test_belt_population_30() -> None:
    r = _acc(Setting("belt", "x", CONV, {"n_tags": 30, "spacing_min_m": 0.02,
                                        "spacing_max_m": 0.1}))["stpp"]
    assert r["exact"] >= 0.90


def test_library_shelf() -> None:
    r = _acc(Setting("library", "x", LIB, {}))["stpp"]
    assert r["exact"] >= 0.88


def test_misplaced_books() -> None:
    for k in (1, 2, 3):
        r = _acc(Setting(f"{k}", "table2", LIB, {"n_misplaced": k},
                         metric="misplaced"))["stpp"]
        assert r["detection_rate"] >= 0.98


def test_y_order_three_rows_on_the_belt() -> None:
    r = _acc(Setting("y", "table1", CONV, {"n_tags": 10, "spacing_min_m": 0.02,
                                          "spacing_max_m": 0.1,
                                          "shelf_levels_z_m": (0.35, 0.5, 0.65)},
                     metric="y"))["stpp"]
    assert r["y"] >= 0.85
