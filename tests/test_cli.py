"""The CLI end to end through Typer's runner: simulate → inspect → locate → score."""

import json

import pytest
from typer.testing import CliRunner

from tagorder.cli import app

runner = CliRunner()


@pytest.fixture(scope="module")
def bundle_dir(tmp_path_factory):
    d = tmp_path_factory.mktemp("cli") / "shelf"
    r = runner.invoke(app, ["simulate", "library-demo", "--seed", "2", "--out", str(d)])
    assert r.exit_code == 0, r.output
    return d


def test_simulate_list():
    r = runner.invoke(app, ["simulate", "--list"])
    assert r.exit_code == 0
    assert "mobitagbot-prevalent" in r.output


def test_simulate_bad_override_names_the_key(tmp_path):
    r = runner.invoke(app, ["simulate", "mobitagbot-low", "--set", "no_such_field=1",
                            "--out", str(tmp_path / "b")])
    assert r.exit_code != 0
    assert "no_such_field" in r.output


def test_inspect(bundle_dir, tmp_path):
    png = tmp_path / "phases.png"
    r = runner.invoke(app, ["inspect", str(bundle_dir), "--plot", str(png)])
    assert r.exit_code == 0, r.output
    assert "20 tags" in r.output
    assert png.stat().st_size > 1000


def test_locate_and_score(bundle_dir, tmp_path):
    out = tmp_path / "result.json"
    r = runner.invoke(app, ["locate", str(bundle_dir), "--out", str(out)])
    assert r.exit_code == 0, r.output
    res = json.loads(out.read_text())
    assert res["format"] == "tagorder-result/1"
    assert res["method"] == "default"
    assert sorted(t["rank"] for t in res["tags"]) == list(range(20))
    assert "misplaced" in res
    r = runner.invoke(app, ["score", str(bundle_dir), str(out)])
    assert r.exit_code == 0, r.output
    score = json.loads(r.output)
    assert score["within1"] >= 0.9
    assert score["misplaced_recall"] >= 2 / 3


def test_locate_unknown_method_fails_cleanly(bundle_dir):
    r = runner.invoke(app, ["locate", str(bundle_dir), "--method", "nope"])
    assert r.exit_code == 2
    assert "unknown method" in r.output


def test_locate_misplaced_rate_is_passed_and_checked(bundle_dir, tmp_path):
    """A lower prior rate of misplaced books can only shorten the list (the shelf
    posterior falls with it); a rate outside (0, 1) is refused with its name."""
    lists = {}
    for rate in ("0.3", "0.001"):
        out = tmp_path / f"r{rate}.json"
        r = runner.invoke(app, ["locate", str(bundle_dir), "--misplaced-rate", rate,
                                "--out", str(out)])
        assert r.exit_code == 0, r.output
        lists[rate] = set(json.loads(out.read_text())["misplaced"])
    assert lists["0.001"] <= lists["0.3"]
    assert lists["0.3"]  # the demo shelf has misplaced books to find
    r = runner.invoke(app, ["locate", str(bundle_dir), "--misplaced-rate", "1.5"])
    assert r.exit_code != 0
    assert "rate must be in (0, 1)" in r.output
    assert "wrote" not in r.output


def test_locate_bad_bundle_names_file_row_column(bundle_dir, tmp_path):
    import shutil

    bad = tmp_path / "bad"
    shutil.copytree(bundle_dir, bad)
    lines = (bad / "reads.csv").read_text().splitlines()
    cols = lines[0].split(",")
    row = lines[5].split(",")
    row[cols.index("phase_rad")] = "nan"
    lines[5] = ",".join(row)
    (bad / "reads.csv").write_text("\n".join(lines) + "\n")
    out = tmp_path / "r.json"
    r = runner.invoke(app, ["locate", str(bad), "--out", str(out)])
    assert r.exit_code == 2
    assert "reads.csv" in r.output and "row 6" in r.output and "phase_rad" in r.output
    assert not out.exists()


def test_methods_lists_registry():
    r = runner.invoke(app, ["methods"])
    assert r.exit_code == 0
    for name in ("default", "mobitagbot", "tagoram-dah", "mobitagbot-mf"):
        assert name in r.output


def test_demo(tmp_path):
    r = runner.invoke(app, ["demo", "--out", str(tmp_path / "demo")])
    assert r.exit_code == 0, r.output
    assert "MISPLACED" in r.output
    for f in ("hologram.png", "shelf.png", "result.json"):
        assert (tmp_path / "demo" / f).stat().st_size > 0


def test_locate_stream_and_local_dask_match_in_memory(bundle_dir, tmp_path):
    """The streaming and Dask paths give the same order as the in-memory one."""
    pq_dir = tmp_path / "pq"
    r = runner.invoke(app, ["simulate", "library-demo", "--seed", "2", "--parquet", "--out",
                            str(pq_dir)])
    assert r.exit_code == 0, r.output
    orders = {}
    for name, extra in (("memory", []), ("stream", ["--stream"]),
                        ("dask", ["--workers", "1"])):
        out = tmp_path / f"{name}.json"
        r = runner.invoke(app, ["locate", str(pq_dir), "--out", str(out), *extra])
        assert r.exit_code == 0, r.output
        res = json.loads(out.read_text())
        orders[name] = [t["epc"] for t in sorted(res["tags"], key=lambda t: t["rank"])]
    assert orders["stream"] == orders["memory"]
    assert orders["dask"] == orders["memory"]


def test_the_clis_misplaced_rate_defaults_are_the_librarys():
    """The CLIs keep their imports light, so their defaults are literals: they must stay
    slots.RATE, and serve refuses a rate outside (0, 1) before it starts."""
    import inspect

    from tagorder.cli import locate
    from tagorder.order.slots import RATE
    from tagorder.service.cli import serve
    from tagorder.service.settings import Settings

    for fn in (locate, serve):
        assert inspect.signature(fn).parameters["misplaced_rate"].default == RATE
    assert Settings().misplaced_rate == RATE
    with pytest.raises(ValueError, match="rate"):
        Settings(misplaced_rate=float("nan"))
    r = runner.invoke(app, ["serve", "--misplaced-rate", "2"])
    assert r.exit_code != 0
    assert "misplaced rate must be in (0, 1)" in r.output
