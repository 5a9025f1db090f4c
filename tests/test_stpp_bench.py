"""The STPP benchmark runs end to end in quick mode and writes its JSON and markdown."""

from __future__ import annotations

import json

from tagorder.bench.stpp import run, settings


def test_quick_benchmark(tmp_path) -> None:
    report = run(tmp_path, quick=True)
    assert (tmp_path / "stpp.json").exists() and (tmp_path / "stpp.md").exists()
    data = json.loads((tmp_path / "stpp.json").read_text())
    groups = {s["group"] for s in data["settings"]}
    assert {"table1", "fig12", "fig17", "table2"} <= groups
    assert data["seeds_per_setting"] == 3
    lat = report["latency"]["stpp"]
    assert lat["localizer_median_s"] > 0
    md = (tmp_path / "stpp.md").read_text()
    assert "Table 1" in md and "Fig. 12" in md and "Table 2" in md and "latency" in md


def test_full_settings_cover_the_paper() -> None:
    full = settings()
    groups = {s.group for s in full}
    assert {"table1", "fig12", "fig13", "fig14", "fig17", "table2", "table3"} <= groups
    t1 = [s for s in full if s.group == "table1"]
    assert {s.param[2] for s in t1} == {5, 10, 15, 20, 25, 30}


def test_only_reruns_a_group_and_merges(tmp_path) -> None:
    import pytest

    with pytest.raises(ValueError, match="unknown groups"):
        run(tmp_path, quick=True, only=["bogus"])
    old = {"command": "tagorder bench stpp --seeds 20", "wall_s": 1.0, "latency": None,
           "fig12_kernel": None, "seeds_per_setting": 20, "python": "3", "machine": "m",
           "paper": {}, "settings": [{"name": "kept", "group": "other", "preset": "x",
                                      "overrides": {}, "metric": "x", "param": None,
                                      "results": {}}]}
    (tmp_path / "stpp.json").write_text(json.dumps(old))
    run(tmp_path, quick=True, only=["home"], progress=False)
    data = json.loads((tmp_path / "stpp.json").read_text())
    names = [s["name"] for s in data["settings"]]
    assert names[0] == "kept" and any(s["group"] == "home" for s in data["settings"])
    assert data["command"] == old["command"] and len(data["commands"]) == 2
    assert "--only home" in data["commands"][1]
    home = next(s for s in data["settings"] if s["group"] == "home")
    assert home["results"]["stpp"]["scenes"] == 3
