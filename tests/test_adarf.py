"""The AdaRF recording importer, on small checkouts written here in that layout (the real
recordings carry no licence and are never part of the repository), and bench real."""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import pytest
from typer.testing import CliRunner

from tagorder.cli import app
from tagorder.errors import BundleError
from tagorder.io import load_bundle
from tagorder.io.adarf import adarf_experiments, convert_adarf, import_adarf_experiment

C = 299792458.0
FREQS = [920625000 + 500000 * i for i in range(8)]
EPCS = [f"9427{i:020d}" for i in (7, 1, 2, 3, 4, 5, 6, 8)]

CONFIG_PY = f"""
import numpy as np
EPC_T2 = [{", ".join(f"b'{e}'" for e in EPCS)}]
EPC_C2 = [{", ".join(f"b'{e}'" for e in EPCS[:6])}]
EPC_T4 = EPC_T2
EPC_T5 = EPC_T2
FRE_TEST = [920625000]
CONFIG_D2_TEST = {{'EPC': EPC_T2, 'separation': 8, 'frequency': FRE_TEST, 'path': '../dataset/2/test/', 'year': '19'}}
CONFIG_D2_TRAIN = {{'EPC': EPC_C2, 'separation': 8, 'frequency': FRE_TEST, 'path': '../dataset/2/train/', 'year': '19'}}
CONFIG_D4_TEST = {{'EPC': EPC_T4, 'separation': 8, 'frequency': FRE_TEST, 'path': '../dataset/4/test/', 'year': '19'}}
CONFIG_D5_TEST = {{'EPC': EPC_T5, 'separation': 4, 'frequency': FRE_TEST, 'path': '../dataset/5/test/', 'year': '19', 'line': [4, 2, 2], 'line_spacing': [0, 12.5, -12.5]}}
"""  # noqa: E501
CONFIG_TXT = """number,x_center,y,num_location,num_fre
0110 1-2:50 62 50 8
0109 1-1:50 70 50 8
0112 1-1:50 60 50 8
0118 1-1:50 62 50 8
"""
HEADER = "\ufeffepc,antennaIndex,frequency,time,RSSI,phase,dopplerShift,velocity,x,y,z,angle\n"


def write_experiment(folder: Path, tags: dict[str, tuple[float, float]], *, seed: int = 0,
                     points: int = 50, reads: int = 3, stray: str | None = None,
                     smooth_rad: float = 0.0) -> None:
    """One experiment: ``points`` CSVs, free-space phases + offsets + 0.02 rad noise, plus
    (``smooth_rad``) a smooth tag-specific error of that amplitude along the path, as the
    real recordings show (two random sinusoids of 0.6-1.5 m period per tag)."""
    rng = np.random.default_rng(seed)
    folder.mkdir(parents=True)
    off = {e: rng.uniform(0, 2 * np.pi, len(FREQS)) for e in [*tags, stray or ""]}
    wav = {e: (rng.uniform(0.6, 1.5, 2), rng.uniform(0, 2 * np.pi, 2)) for e in tags}
    for i in range(points):
        x_a = 0.02 * (i + 1) - 4e-6
        lines = []
        for e, (x, y) in tags.items():
            d = math.hypot(x - x_a, y)
            period, phase0 = wav[e]
            err = smooth_rad * float(np.sin(2 * np.pi * x_a / period + phase0).sum()) / 1.41
            for c, f in enumerate(FREQS):
                for _ in range(reads):
                    ph = (4 * np.pi * d * f / C + off[e][c] + err + rng.normal(0, 0.02)
                          ) % (2 * np.pi)
                    rssi = -50 - 20 * d
                    lines.append(f"{e},1,{f},0,{rssi:.1f},{float(ph)!r},0,0,{x_a},1.63,0,0\n")
        if stray is not None and i % 3 == 0:  # a tag elsewhere in the room, rarely read
            lines.append(f"{stray},1,{FREQS[0]},0,-70,1.0,0,0,{x_a},1.63,0,0\n")
        (folder / f"{i}.csv").write_text(HEADER + "".join(lines), encoding="utf-8")


@pytest.fixture(scope="module")
def checkout(tmp_path_factory) -> Path:
    root = tmp_path_factory.mktemp("adarf")
    (root / "codes").mkdir()
    (root / "codes" / "config.py").write_text(CONFIG_PY)
    (root / "dataset").mkdir()
    (root / "dataset" / "config.txt").write_text(CONFIG_TXT)
    row = {e: (0.50 + 0.08 * (i - 3.5), 0.62) for i, e in enumerate(EPCS)}
    for j in (1, 2):
        write_experiment(root / "dataset/2/test" / f"190110-0{j}-50-8", row, seed=j,
                         stray="E2000000000000000000AAAA")
    # train: the config lists 6 tags but 8 are on the shelf -> ambiguous
    write_experiment(root / "dataset/2/train/190109-01-50-8",
                     {e: (0.5 + 0.08 * (i - 3.5), 0.70) for i, e in enumerate(EPCS)}, seed=5)
    # the acceptance split: a whole-checkout conversion must not open it
    write_experiment(root / "dataset/4/test/190112-01-50-8", row, seed=7, points=3)
    write_experiment(root / "dataset/5/test/190118-01-50-8", row, seed=8, points=3)
    return root


def test_truth_catalogue_and_geometry(checkout):
    b = import_adarf_experiment(checkout / "dataset/2/test/190110-01-50-8")
    assert b.truth is not None and list(b.truth.epc) == EPCS
    # README: x = X + S·(i − (n−1)/2), y = Y, in metres
    np.testing.assert_allclose(b.truth.xyz_m[:, 0], 0.5 + 0.08 * (np.arange(8) - 3.5))
    np.testing.assert_allclose(b.truth.xyz_m[:, 1], 0.62)
    assert list(b.catalog.expected_order()) == EPCS
    assert "E2000000000000000000AAAA" in set(b.reads.epcs)  # the stray is kept
    assert len(b.reads) == 50 * 8 * 8 * 3 + 17
    # leading zeros of EPCs survive (read as text, never as numbers)
    assert all(len(e) == 24 for e in b.reads.epcs)
    # one still pose span per point at the CSV's x
    xyz = b.reads.antenna_xyz_m
    assert xyz is None or np.allclose(xyz[:, 1:], 0)
    assert b.survey.search_region.z_m == (0.0, 0.0)


def test_ambiguous_truth_is_refused_with_the_reason(checkout):
    b = import_adarf_experiment(checkout / "dataset/2/train/190109-01-50-8")
    assert b.truth is None and b.catalog is None
    assert any("not the measured row" in n for n in b.notes)
    b = import_adarf_experiment(checkout / "dataset/5/test/190118-01-50-8")
    assert b.truth is None and any("lines" in n for n in b.notes)


def test_whole_checkout_skips_the_acceptance_split(checkout):
    _, dirs = adarf_experiments(checkout)
    names = {d.parent.parent.name + "/" + d.parent.name for d in dirs}
    assert "4/test" not in names and "2/test" in names
    _, dirs = adarf_experiments(checkout, include_acceptance=True)
    assert "4/test" in {d.parent.parent.name + "/" + d.parent.name for d in dirs}


def _broken(checkout: Path, tmp_path: Path, name: str, edit) -> Path:
    import shutil

    root = tmp_path / name
    shutil.copytree(checkout / "codes", root / "codes")
    (root / "dataset").mkdir()
    shutil.copy(checkout / "dataset" / "config.txt", root / "dataset")
    exp = root / "dataset/2/test/190110-01-50-8"
    shutil.copytree(checkout / "dataset/2/test/190110-01-50-8", exp)
    edit(exp)
    return exp


@pytest.mark.parametrize("edit, row, column, message", [
    (lambda e: (e / "3.csv").write_text((e / "3.csv").read_text().replace(
        ",1,920625000,", ",1,920.625,", 1)), 2, "frequency", "hertz"),
    (lambda e: (e / "4.csv").write_text(
        (e / "4.csv").read_text().split("\n", 3)[0] + "\n" + "\n".join(
            (e / "4.csv").read_text().split("\n")[1:3]).replace(",0,0,0.1", ",nan,0,0.1")
        + "\n" + "942700000000000000000001,1,920625000,0,-50,nan,0,0,0.1,1.63,0,0\n"),
     4, "phase", "finite"),
    (lambda e: (e / "5.csv").write_text(HEADER + "9427000000000000000Z0001,1,920625000,0,"
                                        "-50,1.0,0,0,0.1,1.63,0,0\n"), 2, "epc",
     "hexadecimal"),
])
def test_bad_input_names_file_row_column(checkout, tmp_path, edit, row, column, message):
    exp = _broken(checkout, tmp_path, column, edit)
    with pytest.raises(BundleError, match=message) as ei:
        import_adarf_experiment(exp)
    assert ei.value.column == column and ei.value.row == row
    assert ei.value.file.endswith(".csv")


def test_missing_point_file_and_truncated_csv(checkout, tmp_path):
    exp = _broken(checkout, tmp_path, "gap", lambda e: (e / "7.csv").unlink())
    with pytest.raises(BundleError, match="7.csv is missing"):
        import_adarf_experiment(exp)
    exp = _broken(checkout, tmp_path, "trunc", lambda e: (e / "9.csv").write_text(
        (e / "9.csv").read_text()[:-40]))
    with pytest.raises(BundleError) as ei:
        import_adarf_experiment(exp)
    assert ei.value.file.endswith("9.csv")


def test_cli_import_and_bench_real(checkout, tmp_path):
    out = tmp_path / "bundles"
    r = CliRunner().invoke(app, ["import", "--format", "adarf", str(checkout), "--out",
                                 str(out)])
    assert r.exit_code == 0, r.output
    assert "D2-test: 2 experiments, 2 with truth" in " ".join(r.output.split())
    assert not (out / "D4-test").exists()
    b = load_bundle(out / "D2-test" / "190110-01-50-8")
    assert b.truth is not None and b.catalog is not None
    # a rerun resumes: nothing converted twice
    assert convert_adarf(checkout, out)["D2-test"]["with_truth"] == 2
    res_dir = tmp_path / "res"
    r = CliRunner().invoke(app, ["bench", "real", "--data", str(out), "--out", str(res_dir),
                                 "--method", "default", "--method", "adarf-l1",
                                 "--workers", "1"])
    assert r.exit_code == 0, r.output
    res = json.loads((res_dir / "real.json").read_text())
    for m in ("default", "adarf-l1"):
        a = res["sets"]["D2-test"][m]
        assert a["runs"] == 2 and a["tags"] == 16
        # free space, 8 cm apart: both order every tag and place it within a centimetre
        assert a["exact"] == 1.0 and a["x_err_p90_m"] < 0.01
        assert a["false_alarms_per_run"] == 0
    md = (res_dir / "real.md").read_text()
    assert "| default |" in md
    # the paired comparison with default, over the 8 physical tags (both exact on all)
    vs = res["sets"]["D2-test"]["adarf-l1"]["vs_default"]
    assert vs == {"diff": 0.0, "tags": 8}  # every tag's difference 0: no interval
    assert "vs_default" not in res["sets"]["D2-test"]["default"]
    assert "+0.0 (no spread), 8 tags |" in md
    # default's reliability per set, from the same tags as the pooled table
    per_set = md[md.index("## `default`'s confidence reliability per set"):]
    rel = res["sets"]["D2-test"]["default"]["reliability"]
    assert sum(r["n"] for r in rel) == 16
    assert all(f"| D2-test | {r['bin']} | {r['n']} | {r['clusters']} |" in per_set
               for r in rel)
    # two runs of the same 8 physical tags: at most 8 clusters in any bin, and no bin
    # counts more effective trials than tags
    assert all(1 <= r["clusters"] <= 8 for r in rel)
    assert sum(r["clusters"] for r in rel) >= 8  # every tag is in some bin
    # --merge reruns one method and keeps the other's rows
    before = res["sets"]["D2-test"]["adarf-l1"]
    r = CliRunner().invoke(app, ["bench", "real", "--data", str(out), "--out", str(res_dir),
                                 "--method", "default", "--workers", "1", "--merge"])
    assert r.exit_code == 0, r.output
    res = json.loads((res_dir / "real.json").read_text())
    assert set(res["sets"]["D2-test"]) == {"default", "adarf-l1"}
    assert res["sets"]["D2-test"]["adarf-l1"] == before
    assert res["sets"]["D2-test"]["default"]["exact"] == 1.0
    assert "--method default --merge" in res["reruns"][-1]
    # a merge into a file whose default rows predate the per-tag counts: no stale
    # comparison survives for the other methods
    stale = json.loads((res_dir / "real.json").read_text())
    del stale["sets"]["D2-test"]["default"]["tag_exact"]
    (res_dir / "real.json").write_text(json.dumps(stale))
    r = CliRunner().invoke(app, ["bench", "real", "--data", str(out), "--out", str(res_dir),
                                 "--method", "adarf-l1", "--workers", "1", "--merge"])
    assert r.exit_code == 0, r.output
    res = json.loads((res_dir / "real.json").read_text())
    assert "vs_default" not in res["sets"]["D2-test"]["adarf-l1"]
    assert "Rerun since: default rows" in (res_dir / "real.md").read_text()
    r = CliRunner().invoke(app, ["bench", "real", "--data", str(out), "--out",
                                 str(tmp_path / "empty"), "--method", "default",
                                 "--workers", "1", "--merge"])
    assert r.exit_code != 0 and "no " in r.output and "real.json" in r.output
    r = CliRunner().invoke(app, ["bench", "real", "--data", str(out), "--out", str(res_dir),
                                 "--method", "default", "--set", "D2-test", "--merge"])
    assert r.exit_code != 0 and "drop --set" in r.output
    r = CliRunner().invoke(app, ["bench", "real", "--data", str(out), "--out", str(res_dir),
                                 "--method", "default", "--max-runs", "1", "--merge"])
    assert r.exit_code != 0 and "same --max-runs" in " ".join(r.output.split())


def test_differential_default_resists_a_smooth_tag_specific_error(checkout, tmp_path):
    """The reason the default is differential: a smooth error along the path (0.8 rad, as
    measured on the real recordings) biases a model with one offset per row (the former
    default, tagorder-grouped) far more than the pair likelihood."""
    import shutil

    root = tmp_path / "smooth"
    shutil.copytree(checkout / "codes", root / "codes")
    (root / "dataset").mkdir()
    shutil.copy(checkout / "dataset" / "config.txt", root / "dataset")
    row = {e: (0.50 + 0.08 * (i - 3.5), 0.62) for i, e in enumerate(EPCS)}
    err = {"default": [], "tagorder-grouped": []}
    for j in (1, 2):
        exp = root / "dataset/2/test" / f"190110-0{j}-50-8"
        write_experiment(exp, row, seed=20 + j, reads=1, smooth_rad=0.8)
        b = import_adarf_experiment(exp)
        for m in err:
            from tagorder.pipeline import locate_bundle
            from tagorder.score import score_result

            err[m] += score_result(locate_bundle(b, m).to_json(), b.truth).x_errors_m
    med = {m: float(np.median(v)) for m, v in err.items()}
    assert med["default"] < 0.85 * med["tagorder-grouped"], med


def test_paired_against_default_counts_physical_tags():
    """Each method's exact share less default's, paired by physical tag: the mean of the
    tags' differences with Student's t interval over the tags; a method or a default
    without per-tag counts (a row from before session 22) gets none."""
    from scipy.stats import t as student

    from tagorder.bench.real import paired_against

    agg = {"default": {"tag_exact": {"S/a": [4, 4], "S/b": [2, 4], "S/c": [3, 3]}},
           "other": {"tag_exact": {"S/a": [2, 4], "S/b": [2, 4], "S/c": [0, 3],
                                   "S/stray": [1, 1]}},
           "old": {"exact": 0.5}, "alone": {"tag_exact": {"T/x": [1, 1]}}}
    paired_against(agg)
    vs = agg["other"]["vs_default"]
    d = np.array([-0.5, 0.0, -1.0])  # a, b, c; the stray tag is not default's
    assert vs["tags"] == 3 and vs["diff"] == pytest.approx(d.mean())
    half = student.ppf(0.95, 2) * d.std(ddof=1) / np.sqrt(3)
    assert vs["interval_90"] == pytest.approx([d.mean() - half, d.mean() + half])
    assert "vs_default" not in agg["default"] and "vs_default" not in agg["old"]
    assert "vs_default" not in agg["alone"]  # no tag in common
    # one tag in common: a difference, no interval
    agg = {"default": {"tag_exact": {"S/a": [1, 2]}}, "m": {"tag_exact": {"S/a": [2, 2]}}}
    paired_against(agg)
    assert agg["m"]["vs_default"] == {"diff": 0.5, "tags": 1}


def test_paired_counts_count_unplaced_tags_as_not_exact():
    """A truth tag a method did not place in a run is a miss in its per-tag counts, as
    score_result counts it, so the paired comparison cannot flatter a method that drops
    tags."""
    from tagorder.bench.real import aggregate, paired_against

    def row(path, d_ok, m_ok, m_unplaced):
        base = {"exact": 1.0, "within1": 1.0, "x_errors_m": [], "all_exact": True,
                "false_alarms": 0, "seconds": 0.1}
        return {"path": path, "n_tags": 2, "methods": {
            "default": dict(base, conf=[(0.9, d_ok), (0.9, True)], conf_epcs=["a", "b"],
                            unplaced_epcs=[]),
            "m": dict(base, conf=[(0.9, m_ok)], conf_epcs=["a"], unplaced_epcs=m_unplaced)}}

    rows = [row("DATA/S/run1", True, True, ["b"]), row("DATA/S/run2", True, True, ["b"])]
    agg = aggregate(rows, ["default", "m"])
    assert agg["m"]["tag_exact"] == {"S/a": [2, 2], "S/b": [0, 2]}
    assert agg["default"]["tag_exact"] == {"S/a": [2, 2], "S/b": [2, 2]}
    paired_against(agg)
    assert agg["m"]["vs_default"]["diff"] == pytest.approx(-0.5)
    assert agg["m"]["vs_default"]["tags"] == 2
