"""Every bad bundle input raises a BundleError naming the file, the row and the column."""

from __future__ import annotations

import json
import math
from pathlib import Path

import pyarrow as pa
import pyarrow.parquet as pq
import pytest

from tagorder.errors import BundleError
from tagorder.io import load_bundle, read_result, write_result

SURVEY_TEXT = """{
  "format": "tagorder-survey/1",
  "antennas": {
    "1": {"offset_m": [0.0, 0.0, 0.3], "boresight": [0, 1, 0]},
    "2": {"offset_m": [0.0, 0.0, 0.6], "boresight": [0, 1, 0]}
  }
}
"""
HEADER = "time_s,epc,antenna,frequency_hz,phase_rad"
ROWS = [
    "0.0,E2000001,1,920625000.0,0.5",
    "0.5,E2000002,2,920875000.0,1.5",
    "1.0,E2000001,1,920625000.0,2.5",
    "1.5,E2000002,2,920875000.0,3.5",
]
POSES = "time_s,x_m,y_m,z_m,heading_rad\n0.0,0.0,0.0,0.0,0.0\n2.0,0.1,0.0,0.0,0.0\n"


def bundle(tmp_path: Path, *, survey: str = SURVEY_TEXT, reads: str | None = None,
           poses: str | None = POSES, catalog: str | None = None,
           truth: str | None = None) -> Path:
    root = tmp_path / "b"
    root.mkdir(exist_ok=True)
    if survey is not None:
        (root / "survey.json").write_text(survey)
    if reads is not None:
        (root / "reads.csv").write_text(reads)
    if poses is not None:
        (root / "poses.csv").write_text(poses)
    if catalog is not None:
        (root / "catalog.csv").write_text(catalog)
    if truth is not None:
        (root / "truth.json").write_text(truth)
    return root


def reads_with(row_index: int | None = None, row: str | None = None,
               extra: list[str] | None = None) -> str:
    """The good reads, with data row ``row_index`` (0-based) replaced by ``row``."""
    rows = list(ROWS)
    if row_index is not None:
        rows[row_index] = row  # type: ignore[assignment]
    return "\n".join([HEADER, *rows, *(extra or [])]) + "\n"


def fails(path: Path, file: str, row: int | None, column: str | None) -> BundleError:
    with pytest.raises(BundleError) as info:
        load_bundle(path)
    err = info.value
    assert Path(err.file).name == file, str(err)
    assert err.row == row, str(err)
    assert err.column == column, str(err)
    text = str(err)
    assert file in text
    if row is not None:
        assert f"row {row}" in text
    if column is not None:
        assert f"column '{column}'" in text
    return err


# ---------------------------------------------------------------------------- files
def test_good_bundle_loads(tmp_path: Path) -> None:
    assert len(load_bundle(bundle(tmp_path, reads=reads_with())).reads) == 4


@pytest.mark.parametrize("missing", ["survey.json", "reads.csv", "poses.csv"])
def test_missing_required_file(tmp_path: Path, missing: str) -> None:
    root = bundle(tmp_path, reads=reads_with())
    (root / missing).unlink()
    err = fails(root, missing, None, None)
    assert "missing required file" in err.message


def test_bundle_path_missing_or_a_file(tmp_path: Path) -> None:
    with pytest.raises(BundleError, match="not found"):
        load_bundle(tmp_path / "nope")
    (tmp_path / "f").write_text("x")
    with pytest.raises(BundleError, match="directory"):
        load_bundle(tmp_path / "f")


def test_both_reads_formats_present(tmp_path: Path) -> None:
    root = bundle(tmp_path, reads=reads_with())
    (root / "reads.parquet").write_bytes(b"")
    with pytest.raises(BundleError, match="keep one"):
        load_bundle(root)


def test_empty_reads_file(tmp_path: Path) -> None:
    err = fails(bundle(tmp_path, reads=""), "reads.csv", 1, None)
    assert "empty" in err.message


def test_header_only(tmp_path: Path) -> None:
    err = fails(bundle(tmp_path, reads=HEADER + "\n"), "reads.csv", 2, None)
    assert "header only" in err.message


def test_truncated_last_line(tmp_path: Path) -> None:
    text = reads_with()[:-12]  # cut mid-row: "1.5,E2000002,2,9208"
    assert text.endswith(",2,9208")
    err = fails(bundle(tmp_path, reads=text), "reads.csv", 5, "phase_rad")
    assert "truncated" in err.message


def test_row_with_extra_fields(tmp_path: Path) -> None:
    fails(bundle(tmp_path, reads=reads_with(1, ROWS[1] + ",9")), "reads.csv", 3, None)


def test_missing_required_column(tmp_path: Path) -> None:
    text = "\n".join(r.rsplit(",", 1)[0] for r in [HEADER, *ROWS]) + "\n"
    fails(bundle(tmp_path, reads=text), "reads.csv", 1, "phase_rad")


def test_non_numeric_value(tmp_path: Path) -> None:
    err = fails(bundle(tmp_path, reads=reads_with(2, "1.0,E2000001,1,9.2e8 MHz,2.5")),
                "reads.csv", 4, "frequency_hz")
    assert "not a number" in err.message


def test_row_numbers_count_blank_lines(tmp_path: Path) -> None:
    text = HEADER + "\n" + ROWS[0] + "\n\n\n" + ROWS[1] + "\n0.7,E2000002,9,9e8,1\n"
    fails(bundle(tmp_path, reads=text), "reads.csv", 6, "antenna")


def test_row_numbers_count_multiline_quoted_fields(tmp_path: Path) -> None:
    text = (HEADER + ",note\n" + ROWS[0] + ',"two\nlines"\n' + ROWS[1] + ",ok\n"
            + "0.7,E2000002,2,9e8,-1,x\n")
    fails(bundle(tmp_path, reads=text), "reads.csv", 5, "phase_rad")


@pytest.mark.parametrize("epc", ["E200XYZ", "", "0x12", "E2 00"])
def test_epc_not_hex(tmp_path: Path, epc: str) -> None:
    err = fails(bundle(tmp_path, reads=reads_with(3, f"1.5,{epc},2,920875000.0,3.5")),
                "reads.csv", 5, "epc")
    assert "hexadecimal" in err.message


def test_epc_not_utf8(tmp_path: Path) -> None:
    root = bundle(tmp_path, reads=reads_with())
    data = (root / "reads.csv").read_bytes().replace(b"E2000002", b"E20\xff0002", 1)
    (root / "reads.csv").write_bytes(data)
    fails(root, "reads.csv", 3, None)


@pytest.mark.parametrize("phase", ["nan", "", "inf", "-0.1", repr(2 * math.pi), "7"])
def test_phase_missing_or_out_of_range(tmp_path: Path, phase: str) -> None:
    fails(bundle(tmp_path, reads=reads_with(1, f"0.5,E2000002,2,920875000.0,{phase}")),
          "reads.csv", 3, "phase_rad")


@pytest.mark.parametrize("t", ["nan", "", "-inf"])
def test_time_missing(tmp_path: Path, t: str) -> None:
    fails(bundle(tmp_path, reads=reads_with(0, f"{t},E2000001,1,920625000.0,0.5")),
          "reads.csv", 2, "time_s")


@pytest.mark.parametrize("f", ["0", "-920625000", "nan"])
def test_non_positive_frequency(tmp_path: Path, f: str) -> None:
    fails(bundle(tmp_path, reads=reads_with(2, f"1.0,E2000001,1,{f},2.5")),
          "reads.csv", 4, "frequency_hz")


@pytest.mark.parametrize("ant", ["3", "1.5", ""])
def test_bad_antenna_port(tmp_path: Path, ant: str) -> None:
    fails(bundle(tmp_path, reads=reads_with(1, f"0.5,E2000002,{ant},920875000.0,1.5")),
          "reads.csv", 3, "antenna")


def test_read_outside_pose_span(tmp_path: Path) -> None:
    err = fails(bundle(tmp_path, reads=reads_with(extra=["3.5,E2000001,1,920625000.0,0.5"])),
                "reads.csv", 6, "time_s")
    assert "time span" in err.message


def test_channel_must_be_an_integer(tmp_path: Path) -> None:
    text = (HEADER + ",channel\n" + ROWS[0] + ",3\n" + ROWS[1] + ",\n" + ROWS[2] + ",2.5\n")
    fails(bundle(tmp_path, reads=text), "reads.csv", 4, "channel")


# ---------------------------------------------------------------------------- parquet
def parquet_bundle(tmp_path: Path, **cols) -> Path:
    root = bundle(tmp_path)
    base = {"time_s": [0.0, 0.5, 1.0], "epc": ["E1", "E2", "E1"], "antenna": [1, 2, 1],
            "frequency_hz": [9.2e8] * 3, "phase_rad": [0.1, 0.2, 0.3]}
    base.update(cols)
    pq.write_table(pa.table(base), root / "reads.parquet")
    return root


def test_parquet_epc_as_number(tmp_path: Path) -> None:
    err = fails(parquet_bundle(tmp_path, epc=[123, 456, 123]), "reads.parquet", 1, "epc")
    assert "strings" in err.message


def test_parquet_bad_phase_names_record(tmp_path: Path) -> None:
    fails(parquet_bundle(tmp_path, phase_rad=[0.1, 0.2, 6.3]), "reads.parquet", 3, "phase_rad")


def test_parquet_null_epc(tmp_path: Path) -> None:
    fails(parquet_bundle(tmp_path, epc=["E1", None, "E1"]), "reads.parquet", 2, "epc")


def test_parquet_missing_column_and_wrong_type(tmp_path: Path) -> None:
    root = bundle(tmp_path)
    pq.write_table(pa.table({"time_s": [0.0], "epc": ["E1"], "antenna": [1],
                             "frequency_hz": [9e8]}), root / "reads.parquet")
    fails(root, "reads.parquet", None, "phase_rad")
    pq.write_table(pa.table({"time_s": ["0"], "epc": ["E1"], "antenna": [1],
                             "frequency_hz": [9e8], "phase_rad": [0.1]}), root / "reads.parquet")
    fails(root, "reads.parquet", 1, "time_s")


# ---------------------------------------------------------------------------- survey.json
def test_survey_wrong_format(tmp_path: Path) -> None:
    survey = SURVEY_TEXT.replace("tagorder-survey/1", "tagorder-survey/2")
    err = fails(bundle(tmp_path, survey=survey, reads=reads_with()), "survey.json", 2, "format")
    assert "tagorder-survey/1" in err.message


def test_survey_missing_format(tmp_path: Path) -> None:
    survey = SURVEY_TEXT.replace('  "format": "tagorder-survey/1",\n', "")
    fails(bundle(tmp_path, survey=survey, reads=reads_with()), "survey.json", 1, "format")


def test_survey_malformed_json(tmp_path: Path) -> None:
    survey = SURVEY_TEXT.replace('[0, 1, 0]},\n    "2"', '[0, 1, 0]}\n"2"')  # a lost comma
    err = fails(bundle(tmp_path, survey=survey, reads=reads_with()), "survey.json", 5, "char 1")
    assert "malformed JSON" in err.message


def test_antenna_missing_offset(tmp_path: Path) -> None:
    survey = SURVEY_TEXT.replace('"offset_m": [0.0, 0.0, 0.6], ', "")
    fails(bundle(tmp_path, survey=survey, reads=reads_with()), "survey.json", 5,
          "antennas.2.offset_m")


@pytest.mark.parametrize("bad, column", [
    ('"offset_m": [0.0, 0.0]', "antennas.2.offset_m"),
    ('"offset_m": [0.0, "a", 0.6]', "antennas.2.offset_m"),
])
def test_antenna_bad_offset(tmp_path: Path, bad: str, column: str) -> None:
    survey = SURVEY_TEXT.replace('"offset_m": [0.0, 0.0, 0.6]', bad)
    fails(bundle(tmp_path, survey=survey, reads=reads_with()), "survey.json", 5, column)


@pytest.mark.parametrize("antennas", ['{}', '[]', None])
def test_survey_without_antennas(tmp_path: Path, antennas: str | None) -> None:
    doc = json.loads(SURVEY_TEXT)
    if antennas is None:
        del doc["antennas"]
    else:
        doc["antennas"] = json.loads(antennas)
    fails(bundle(tmp_path, survey=json.dumps(doc), reads=reads_with()), "survey.json", 1,
          "antennas")


def test_antenna_port_not_integer(tmp_path: Path) -> None:
    survey = SURVEY_TEXT.replace('"2":', '"left":')
    fails(bundle(tmp_path, survey=survey, reads=reads_with()), "survey.json", 5,
          "antennas.left")


def test_survey_bad_speed_calibration(tmp_path: Path) -> None:
    doc = json.loads(SURVEY_TEXT)
    doc["speed_calibration"] = {"commanded_m_s": 0.05, "duration_s": 0, "measured_distance_m": 1}
    text = json.dumps(doc, indent=1)
    line = 1 + text[: text.index('"duration_s"')].count("\n")
    fails(bundle(tmp_path, survey=text, reads=reads_with()), "survey.json", line,
          "speed_calibration.duration_s")


# ---------------------------------------------------------------------------- poses.csv
def test_poses_nan(tmp_path: Path) -> None:
    poses = POSES.replace("2.0,0.1,0.0", "2.0,nan,0.0")
    fails(bundle(tmp_path, reads=reads_with(), poses=poses), "poses.csv", 3, "x_m")


def test_poses_non_increasing_time(tmp_path: Path) -> None:
    poses = POSES + "2.0,0.2,0.0,0.0,0.0\n"
    err = fails(bundle(tmp_path, reads=reads_with(), poses=poses), "poses.csv", 4, "time_s")
    assert "increase" in err.message
    poses = POSES + "1.0,0.2,0.0,0.0,0.0\n"
    fails(bundle(tmp_path, reads=reads_with(), poses=poses), "poses.csv", 4, "time_s")


def test_poses_header_only(tmp_path: Path) -> None:
    fails(bundle(tmp_path, reads=reads_with(), poses=POSES.splitlines()[0] + "\n"),
          "poses.csv", 2, None)


# ---------------------------------------------------------------------------- catalog.csv
def test_catalog_duplicate_epc(tmp_path: Path) -> None:
    cat = "epc,shelf,position,label\nE2000001,A,0,x\nE2000002,A,1,y\ne2000001,A,2,z\n"
    err = fails(bundle(tmp_path, reads=reads_with(), catalog=cat), "catalog.csv", 4, "epc")
    assert "row 2" in err.message


def test_catalog_duplicate_place(tmp_path: Path) -> None:
    cat = "epc,shelf,position,label\nE2000001,A,0,x\nE2000002,B,0,y\nE2000003,A,0,z\n"
    fails(bundle(tmp_path, reads=reads_with(), catalog=cat), "catalog.csv", 4, "position")


def test_catalog_bad_position(tmp_path: Path) -> None:
    cat = "epc,shelf,position,label\nE2000001,A,0,x\nE2000002,A,first,y\n"
    fails(bundle(tmp_path, reads=reads_with(), catalog=cat), "catalog.csv", 3, "position")


# ---------------------------------------------------------------------------- truth.json
def test_truth_malformed(tmp_path: Path) -> None:
    truth = '{"tags": [\n  {"epc": "E2000001", "x_m": 0.1, "y_m": 1, "z_m": 0.3, "rank": 0},\n'
    fails(bundle(tmp_path, reads=reads_with(), truth=truth), "truth.json", 3, "char 1")


def test_truth_duplicate_rank(tmp_path: Path) -> None:
    truth = ('{"tags": [\n'
             '  {"epc": "E2000001", "x_m": 0.1, "y_m": 1, "z_m": 0.3, "rank": 0},\n'
             '  {"epc": "E2000002", "x_m": 0.2, "y_m": 1, "z_m": 0.3, "rank": 0}\n'
             '], "misplaced": []}\n')
    fails(bundle(tmp_path, reads=reads_with(), truth=truth), "truth.json", 3, "tags[1].rank")


def test_truth_bad_epc_and_missing_tags(tmp_path: Path) -> None:
    truth = '{"tags": [{"epc": 12, "rank": 0}]}'
    fails(bundle(tmp_path, reads=reads_with(), truth=truth), "truth.json", 1, "tags[0].epc")
    fails(bundle(tmp_path, reads=reads_with(), truth='{"misplaced": []}'), "truth.json", 1,
          "tags")


# ---------------------------------------------------------------------------- results
def test_result_errors(tmp_path: Path) -> None:
    p = tmp_path / "r.json"
    p.write_text('{"format": "tagorder-result/1", "method": "x", "tags": [\n'
                 '{"epc": "A", "x_m": 1, "y_m": null, "z_m": null, "rank": 0},\n'
                 '{"epc": "B", "x_m": 2, "y_m": null, "z_m": null, "rank": 0}]}\n')
    with pytest.raises(BundleError) as info:
        read_result(p)
    assert (info.value.row, info.value.column) == (3, "tags[1].rank")
    p.write_text('{"format": "tagorder-result/0", "method": "x", "tags": []}')
    with pytest.raises(BundleError, match="format"):
        read_result(p)
    with pytest.raises(BundleError, match="rank"):
        write_result({"format": "tagorder-result/1", "method": "x",
                      "tags": [{"epc": "A", "rank": None}]}, tmp_path / "out.json")
    assert not (tmp_path / "out.json").exists()
