"""``--only``: selecting benchmark groups and merging a partial run into the last report."""

import json
from dataclasses import dataclass

import pytest

from tagorder.bench._groups import merge_previous, select_groups


@dataclass
class _S:
    name: str
    group: str


SETS = [_S("a1", "a"), _S("a2", "a"), _S("b1", "b")]


def test_select_groups_keeps_the_named_groups_and_rejects_unknown_ones():
    assert select_groups(SETS, None) == SETS
    assert [s.name for s in select_groups(SETS, ["b"])] == ["b1"]
    with pytest.raises(ValueError, match=r"unknown groups \['c'\]; groups: \['a', 'b'\]"):
        select_groups(SETS, ["b", "c"])


def test_merge_replaces_rerun_settings_in_place_and_keeps_the_full_runs_keys(tmp_path):
    prev = {"command": "full", "wall_s": 100.0, "settings": [
        {"name": "a1", "v": 1}, {"name": "b1", "v": 2}]}
    path = tmp_path / "r.json"
    fresh = {"command": "part", "wall_s": 3.0, "settings": [{"name": "b1", "v": 20},
                                                            {"name": "c1", "v": 30}]}
    assert merge_previous(fresh, path, command="part") is fresh  # nothing to merge into
    path.write_text(json.dumps(prev))
    out = merge_previous(fresh, path, command="part --only b")
    assert [(s["name"], s["v"]) for s in out["settings"]] == [("a1", 1), ("b1", 20),
                                                              ("c1", 30)]
    assert out["commands"] == ["full", "part --only b"]
    assert (out["command"], out["wall_s"]) == ("full", 100.0)
    again = merge_previous({**fresh, "settings": []}, path, command="x")
    assert again["settings"] == prev["settings"]
    # a setting new to its group follows that group's last one, not the end of the list
    grouped = {"command": "full", "settings": [{"name": "a1", "group": "a"},
                                               {"name": "b1", "group": "b"},
                                               {"name": "a2", "group": "a"},
                                               {"name": "c1", "group": "c"}]}
    path.write_text(json.dumps(grouped))
    part = {"command": "p", "settings": [{"name": "a1", "group": "a", "v": 1},
                                         {"name": "a3", "group": "a"},
                                         {"name": "d1", "group": "d"}]}
    out = merge_previous(part, path, command="p --only a")
    assert [s["name"] for s in out["settings"]] == ["a1", "b1", "a2", "a3", "c1", "d1"]


def test_select_groups_by_key_names_what_it_selects():
    parts = [("k", 1), ("a", 2)]
    assert select_groups(parts, ["a"], key=lambda p: p[0], what="parts") == [("a", 2)]
    with pytest.raises(ValueError, match=r"unknown parts \['x'\]; parts: \['a', 'k'\]"):
        select_groups(parts, ["x"], key=lambda p: p[0], what="parts")


def test_bench_speed_only_is_checked_before_anything_runs_and_its_help_is_true(tmp_path):
    import re

    from typer.testing import CliRunner

    from tagorder.bench.speed import PARTS, select_parts
    from tagorder.cli import app

    assert select_parts(None) == list(PARTS)
    assert select_parts(["aisle", "kernel"]) == ["kernel", "aisle"]  # in run order
    r = CliRunner().invoke(app, ["bench", "speed", "--out", str(tmp_path), "--only",
                                 "kernel", "--only", "nope"])
    assert r.exit_code == 2
    assert "unknown parts ['nope']; parts: [" in " ".join(r.output.split())
    assert not list(tmp_path.iterdir())  # nothing ran, nothing written
    help_text = CliRunner().invoke(app, ["bench", "speed", "--help"],
                                   env={"COLUMNS": "200"}).output
    listed = re.search(r"\(([a-z_0-9, ]+)\), keeping", " ".join(
        help_text.replace("│", " ").split()))
    assert listed and listed.group(1).split(", ") == list(PARTS)


def test_module_entries_never_take_an_option_for_the_results_folder(capsys):
    """``python -m tagorder.bench.speed --help`` printed nothing and ran the whole bench
    into a folder named ``--help``: an option is refused with a usage line."""
    from pathlib import Path

    from tagorder.bench._argv import out_dir_or_usage

    assert out_dir_or_usage([], "speed") == Path("bench/results")
    assert out_dir_or_usage(["out"], "speed") == Path("out")
    assert out_dir_or_usage(["--help"], "speed") == 0
    assert out_dir_or_usage(["-h"], "load") == 0
    assert out_dir_or_usage(["--bogus"], "stpp") == 2
    assert out_dir_or_usage(["a", "b"], "stpp") == 2
    assert "usage: python -m tagorder.bench.stpp" in capsys.readouterr().err
