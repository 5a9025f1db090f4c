"""Bundle reading and writing: round trips, handwritten bundles, documented recoveries."""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq
import pytest

from tagorder.bench.load import synthetic_bundle
from tagorder.io import (
    _csv,
    load_bundle,
    read_result,
    write_bundle,
    write_result,
)
from tagorder.model import (
    Catalog,
    Reads,
    Result,
    SearchRegion,
    SpeedCalibration,
    TagEstimate,
    Truth,
)
from tagorder.model.geometry import resolve_antenna_positions

SURVEY = {
    "format": "tagorder-survey/1",
    "antennas": {"1": {"offset_m": [0.0, 0.0, 0.3], "boresight": [0, 1, 0]},
                 "2": {"offset_m": [0.0, 0.0, 0.6], "boresight": [0, 1, 0]}},
}
READS = """time_s,epc,antenna,frequency_hz,phase_rad
0.0,E2000001,1,920625000.0,0.5
0.5,E2000002,2,920875000.0,1.5
1.0,E2000001,1,920625000.0,2.5
1.5,E2000002,2,920875000.0,3.5
"""
POSES = """time_s,x_m,y_m,z_m,heading_rad
0.0,0.0,0.0,0.0,0.0
2.0,0.1,0.0,0.0,0.0
"""

READ_ARRAYS = ("time_s", "epc_index", "antenna", "frequency_hz", "phase_rad", "rssi_dbm",
               "channel", "doppler_hz", "antenna_xyz_m")


def make_bundle(root: Path, *, survey: dict | str | None = None, reads: str | None = READS,
                poses: str | None = POSES, catalog: str | None = None,
                truth: str | None = None) -> Path:
    root.mkdir(parents=True, exist_ok=True)
    s = SURVEY if survey is None else survey
    (root / "survey.json").write_text(s if isinstance(s, str) else json.dumps(s, indent=2))
    if reads is not None:
        (root / "reads.csv").write_text(reads)
    if poses is not None:
        (root / "poses.csv").write_text(poses)
    if catalog is not None:
        (root / "catalog.csv").write_text(catalog)
    if truth is not None:
        (root / "truth.json").write_text(truth)
    return root


def assert_same_reads(a: Reads, b: Reads) -> None:
    np.testing.assert_array_equal(a.epcs, b.epcs)
    for name in READ_ARRAYS:
        x, y = getattr(a, name), getattr(b, name)
        if x is None or y is None:
            assert x is None and y is None, name
            continue
        assert x.dtype == y.dtype, name
        np.testing.assert_array_equal(x, y, err_msg=name)


def full_bundle(n: int = 500):
    b = synthetic_bundle(n, seed=3)
    b.survey.speed_calibration = SpeedCalibration(0.05, 20.0, 0.973)
    b.survey.search_region = SearchRegion(x_m=(0.1, 1.4), y_m=(0.8, 1.2), z_m=(0.3, 0.3))
    b.survey.shelf_y_m = 1.0
    b.survey.extra = {"site": "library B", "robot": {"name": "create2", "wheel_mm": 72.0}}
    epcs = b.reads.epcs[:6]
    b.catalog = Catalog(epc=epcs, shelf=np.array(["A"] * 3 + ["B, top"] * 3),
                        position=np.array([0, 1, 2, 0, 1, 2]),
                        label=np.array(['QA76 "x"', "b", "c,d", "", "é", "f"]))
    b.truth = Truth(epc=epcs, xyz_m=np.c_[np.arange(6) * 0.1, np.ones(6), np.full(6, np.nan)],
                    rank=np.arange(6), misplaced=[str(epcs[2])])
    return b


@pytest.mark.parametrize("fmt", ["csv", "parquet"])
def test_round_trip_identical_arrays(tmp_path: Path, fmt: str) -> None:
    b = full_bundle()
    b = type(b)(survey=b.survey, reads=resolve_antenna_positions(b.reads, b.poses, b.survey),
                poses=b.poses, catalog=b.catalog, truth=b.truth)
    path = write_bundle(b, tmp_path / "b", reads_format=fmt)  # type: ignore[arg-type]
    assert (path / ("reads." + fmt)).is_file()
    got = load_bundle(path)
    assert got.notes == []
    assert_same_reads(b.reads, got.reads)
    for c in ("time_s", "x_m", "y_m", "z_m", "heading_rad"):
        np.testing.assert_array_equal(getattr(b.poses, c), getattr(got.poses, c))
    s, g = b.survey, got.survey
    assert sorted(g.antennas) == [1, 2]
    for k in s.antennas:
        np.testing.assert_array_equal(s.antennas[k].offset_m, g.antennas[k].offset_m)
        np.testing.assert_array_equal(s.antennas[k].boresight, g.antennas[k].boresight)
    np.testing.assert_array_equal(s.frequencies_hz, g.frequencies_hz)
    assert g.speed_calibration == s.speed_calibration
    assert g.search_region == s.search_region
    assert g.shelf_y_m == 1.0
    assert g.extra == s.extra
    for c in ("epc", "shelf", "position", "label"):
        np.testing.assert_array_equal(getattr(b.catalog, c), getattr(got.catalog, c))
    np.testing.assert_array_equal(b.truth.epc, got.truth.epc)
    np.testing.assert_array_equal(b.truth.xyz_m, got.truth.xyz_m)
    np.testing.assert_array_equal(b.truth.rank, got.truth.rank)
    assert got.truth.misplaced == b.truth.misplaced
    # and a second write of what was read gives the same files
    again = write_bundle(got, tmp_path / "c", reads_format=fmt)  # type: ignore[arg-type]
    for name in ("survey.json", "poses.csv", "catalog.csv", "truth.json"):
        assert (again / name).read_text() == (path / name).read_text(), name


def test_written_survey_json_follows_the_format(tmp_path: Path) -> None:
    b = synthetic_bundle(100)
    b.survey.frequencies_hz = None
    path = write_bundle(b, tmp_path / "b")
    doc = json.loads((path / "survey.json").read_text())
    assert list(doc) == ["format", "antennas"]
    assert doc["format"] == "tagorder-survey/1"
    assert doc["antennas"]["1"] == {"offset_m": [0.0, 0.0, 0.3], "boresight": [0.0, 1.0, 0.0]}
    header = (path / "reads.csv").read_text().splitlines()[0]
    assert header == "time_s,epc,antenna,frequency_hz,phase_rad,rssi_dbm,channel,doppler_hz"
    assert (path / "poses.csv").read_text().splitlines()[0] == "time_s,x_m,y_m,z_m,heading_rad"
    assert not (path / "catalog.csv").exists() and not (path / "truth.json").exists()


def test_optional_read_columns_written_only_when_present(tmp_path: Path) -> None:
    b = load_bundle(make_bundle(tmp_path / "src"))
    path = write_bundle(b, tmp_path / "out")
    header = (path / "reads.csv").read_text().splitlines()[0]
    assert header == "time_s,epc,antenna,frequency_hz,phase_rad"
    rssi = np.full(len(b.reads), np.nan)
    rssi[1] = -50.5
    b2 = type(b)(survey=b.survey, poses=b.poses,
                 reads=Reads(b.reads.time_s, b.reads.epc_index, b.reads.epcs, b.reads.antenna,
                             b.reads.frequency_hz, b.reads.phase_rad, rssi_dbm=rssi))
    path = write_bundle(b2, tmp_path / "out")
    lines = (path / "reads.csv").read_text().splitlines()
    assert lines[0].endswith(",rssi_dbm") and lines[1].endswith(",") and lines[2].endswith("-50.5")
    got = load_bundle(path)
    np.testing.assert_array_equal(got.reads.rssi_dbm, rssi)
    assert np.all(got.reads.channel == -1)


def test_rewriting_in_place_removes_stale_files(tmp_path: Path) -> None:
    b = full_bundle(50)
    path = write_bundle(b, tmp_path / "b", reads_format="parquet")
    b.catalog, b.truth = None, None
    write_bundle(b, path, reads_format="csv")
    assert not (path / "reads.parquet").exists()
    assert not (path / "catalog.csv").exists() and not (path / "truth.json").exists()
    assert load_bundle(path).catalog is None


def test_loader_matches_from_columns(tmp_path: Path) -> None:
    got = load_bundle(make_bundle(tmp_path), resolve=False)
    ref = Reads.from_columns(time_s=[0.0, 0.5, 1.0, 1.5],
                             epc=["E2000001", "E2000002", "E2000001", "E2000002"],
                             antenna=[1, 2, 1, 2], frequency_hz=[920625000.0, 920875000.0] * 2,
                             phase_rad=[0.5, 1.5, 2.5, 3.5])
    assert got.reads.antenna_xyz_m is None
    assert_same_reads(ref, got.reads)


def test_resolve_fills_antenna_positions(tmp_path: Path) -> None:
    got = load_bundle(make_bundle(tmp_path))
    xyz = got.reads.antenna_xyz_m
    assert xyz.shape == (4, 3)
    np.testing.assert_allclose(xyz[:, 0], [0.0, 0.025, 0.05, 0.075])
    np.testing.assert_allclose(xyz[:, 2], [0.3, 0.6, 0.3, 0.6])


def test_handwritten_bundle_loads(tmp_path: Path) -> None:
    root = tmp_path / "hand"
    root.mkdir()
    (root / "survey.json").write_bytes(
        b'{\r\n "antennas": {"3": {"boresight": [0, 1, 0], "offset_m": [0.1, 0, 0.25]}},\r\n'
        b' "format": "tagorder-survey/1", "operator": "jo"\r\n}\r\n')
    (root / "reads.csv").write_bytes(
        b"\xef\xbb\xbfepc,phase_rad,note,antenna,time_s,frequency_hz\r\n"
        b"000123,0.25,first,3,2.5,922375000\r\n"
        b"e280116060000209,6.2831853,\"a, b\",3,1.0,9.22625e8\r\n"
        b"\r\n"
        b"123456789012345678901234,0,,3.0,1.5,922875000\r\n")
    (root / "poses.csv").write_bytes(b"time_s,x_m,y_m,z_m,heading_rad\r\n0,0.5,0,0,0\r\n")
    (root / "catalog.csv").write_bytes(
        b"shelf,position,epc,label\r\nA,1,000123,\"Knuth, TAOCP\"\r\n"
        b"A,0,E280116060000209,Sipser\r\n")
    b = load_bundle(root)
    r = b.reads
    assert list(r.epc) == ["E280116060000209", "123456789012345678901234", "000123"]
    np.testing.assert_array_equal(r.time_s, [1.0, 1.5, 2.5])
    np.testing.assert_array_equal(r.frequency_hz, [922625000.0, 922875000.0, 922375000.0])
    np.testing.assert_array_equal(r.phase_rad, [6.2831853, 0.0, 0.25])
    assert r.antenna.tolist() == [3, 3, 3]
    np.testing.assert_allclose(r.antenna_xyz_m, [[0.6, 0, 0.25]] * 3)
    assert b.survey.extra == {"operator": "jo"}
    assert b.catalog.expected_order("A") == ["E280116060000209", "000123"]
    assert b.catalog.label_of()["000123"] == "Knuth, TAOCP"
    assert any("sorted" in n for n in b.notes)


def test_unknown_columns_and_column_order_parquet(tmp_path: Path) -> None:
    root = make_bundle(tmp_path, reads=None)
    pq.write_table(pa.table({
        "extra": [1, 2], "phase_rad": [0.1, 0.2], "epc": ["00ab", "00AB"],
        "frequency_hz": pa.array([9.2e8, 9.2e8], type=pa.float32()),
        "antenna": pa.array([1, 2], type=pa.int8()), "time_s": [0.5, 0.25],
    }), root / "reads.parquet")
    b = load_bundle(root)
    assert list(b.reads.epcs) == ["00AB"]
    np.testing.assert_array_equal(b.reads.time_s, [0.25, 0.5])
    assert b.reads.antenna.tolist() == [2, 1]


def test_single_pose_means_any_time(tmp_path: Path) -> None:
    reads = READS + "500.0,E2000001,1,920625000.0,0.5\n"
    b = load_bundle(make_bundle(tmp_path, reads=reads, poses=POSES.splitlines()[0] +
                                "\n3,1,2,0,0\n"))
    assert len(b.poses) == 1
    np.testing.assert_allclose(b.reads.antenna_xyz_m[-1], [1, 2, 0.3])


def test_reads_within_time_tolerance_are_accepted(tmp_path: Path) -> None:
    reads = READS + "2.99,E2000001,1,920625000.0,0.5\n-0.99,E2000001,1,920625000.0,0.5\n"
    b = load_bundle(make_bundle(tmp_path, reads=reads))
    assert len(b.reads) == 6


# ---------------------------------------------------------------------------- recoveries
def test_unsorted_reads_are_sorted_and_noted(tmp_path: Path) -> None:
    lines = READS.splitlines()
    reads = "\n".join([lines[0], lines[3], lines[1], lines[4], lines[2]]) + "\n"
    b = load_bundle(make_bundle(tmp_path, reads=reads))
    np.testing.assert_array_equal(b.reads.time_s, [0.0, 0.5, 1.0, 1.5])
    np.testing.assert_array_equal(b.reads.phase_rad, [0.5, 1.5, 2.5, 3.5])
    assert b.notes == ["reads.csv: rows not in time order; sorted by time_s"]


def test_exact_duplicate_reads_dropped_and_counted(tmp_path: Path) -> None:
    lines = READS.splitlines()
    near = "1.0,E2000001,1,920625000.0,2.6"  # same time, other phase: a real read
    reads = "\n".join([*lines, lines[3], lines[1], near, lines[3]]) + "\n"
    b = load_bundle(make_bundle(tmp_path, reads=reads))
    assert len(b.reads) == 5
    assert "reads.csv: 3 exactly duplicated read row(s) dropped" in b.notes
    assert sorted(b.reads.phase_rad.tolist()) == [0.5, 1.5, 2.5, 2.6, 3.5]


def test_duplicates_with_missing_optional_values(tmp_path: Path) -> None:
    reads = ("time_s,epc,antenna,frequency_hz,phase_rad,rssi_dbm\n"
             "0,AA,1,9e8,1,\n0,AA,1,9e8,1,\n0,AA,1,9e8,1,-50\n")
    b = load_bundle(make_bundle(tmp_path, reads=reads))
    assert len(b.reads) == 2
    assert any("1 exactly duplicated" in n for n in b.notes)


def test_duplicate_pose_rows_dropped(tmp_path: Path) -> None:
    lines = POSES.splitlines()
    poses = "\n".join([lines[0], lines[1], lines[1], lines[2], lines[2]]) + "\n"
    b = load_bundle(make_bundle(tmp_path, poses=poses))
    assert len(b.poses) == 2
    assert "poses.csv: 2 duplicate pose row(s) dropped" in b.notes


def test_lower_case_and_padded_epcs(tmp_path: Path) -> None:
    reads = READS.replace("0.0,E2000001", "0.0, e2000001 ")
    b = load_bundle(make_bundle(tmp_path, reads=reads))
    assert list(b.reads.epcs) == ["E2000001", "E2000002"]
    assert b.reads.epc_index.tolist() == [0, 1, 0, 1]
    assert any("trimmed" in n for n in b.notes)


def test_spaces_around_numbers_are_accepted(tmp_path: Path) -> None:
    reads = READS.replace("0.5,E2000002,2", " 0.5 ,E2000002, 2")
    b = load_bundle(make_bundle(tmp_path, reads=reads))
    np.testing.assert_array_equal(b.reads.time_s, [0.0, 0.5, 1.0, 1.5])
    assert b.reads.antenna.tolist() == [1, 2, 1, 2]


def test_python_reader_fallback_gives_the_same_reads(tmp_path: Path, monkeypatch) -> None:
    """When pyarrow refuses a file that Python's csv reads cleanly, the slow path is used
    (and noted) and gives exactly what the fast path gives."""
    src = synthetic_bundle(300, seed=5)
    path = write_bundle(src, tmp_path / "b")
    fast = load_bundle(path)

    def refuse(*args, **kwargs):
        raise pa.ArrowInvalid("CSV parse error: simulated")

    monkeypatch.setattr(_csv.pacsv, "read_csv", refuse)
    slow = load_bundle(path)
    assert_same_reads(fast.reads, slow.reads)
    assert sum("Python csv reader" in n for n in slow.notes) == 2  # reads.csv, poses.csv


def test_missing_boresight_defaults(tmp_path: Path) -> None:
    survey = json.loads(json.dumps(SURVEY))
    del survey["antennas"]["2"]["boresight"]
    survey["antennas"]["1"]["boresight"] = [0, 2, 0]
    b = load_bundle(make_bundle(tmp_path, survey=survey))
    np.testing.assert_array_equal(b.survey.antennas[2].boresight, [0, 1, 0])
    np.testing.assert_array_equal(b.survey.antennas[1].boresight, [0, 1, 0])
    assert len(b.notes) == 2


# ---------------------------------------------------------------------------- results
def test_result_round_trip(tmp_path: Path) -> None:
    res = Result(method="mobitagbot", tags=[
        TagEstimate("E2", 0.9, 1.0, 0.3, 0.9, 0.5, rank=1),
        TagEstimate("E1", 0.1, 1.0, math.nan, 0.1, 0.93, rank=0),
    ], misplaced=["E2"])
    p = write_result(res, tmp_path / "result.json")
    doc = read_result(p)
    assert doc["format"] == "tagorder-result/1"
    assert [t["epc"] for t in doc["tags"]] == ["E1", "E2"]
    assert doc["tags"][0]["z_m"] is None
    assert doc["misplaced"] == ["E2"]
    assert not list(tmp_path.glob(".*tmp"))


def test_writer_refuses_what_the_loader_refuses(tmp_path: Path) -> None:
    b = synthetic_bundle(50)
    ph = b.reads.phase_rad.copy()
    ph[7] = np.mod(-1e-17, 2 * np.pi)  # == 2π exactly
    bad = type(b)(survey=b.survey, poses=b.poses,
                  reads=Reads(b.reads.time_s, b.reads.epc_index, b.reads.epcs, b.reads.antenna,
                              b.reads.frequency_hz, ph))
    with pytest.raises(ValueError, match="read 7 has phase_rad"):
        write_bundle(bad, tmp_path / "b")
    assert not (tmp_path / "b").exists()


def test_mhz_frequencies_are_noted(tmp_path: Path) -> None:
    b = load_bundle(make_bundle(tmp_path, reads=READS.replace("920625000.0", "920.625")))
    assert any("MHz" in n for n in b.notes)
