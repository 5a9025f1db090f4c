"""Importers: Impinj ItemTest CSV and sllurp tag reports, and import_any's detection."""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import pytest

from tagorder.errors import BundleError
from tagorder.io import (
    import_any,
    import_itemtest,
    import_sllurp_jsonl,
    import_sllurp_reports,
    load_bundle,
    read_sllurp_jsonl,
    write_bundle,
)
from tagorder.model import Antenna, Poses, Survey

ITEMTEST = """// Triggers=Disabled, ReaderMode=AutoSetDenseReader, SearchMode=DualTarget, Session=1
// Antennas=1,2, TxPower=30.00, RxSensitivity=-70.00
Timestamp, EPC, TID, Antenna, RSSI, Frequency, Hostname, PhaseAngle, DopplerFrequency
2016-03-14T10:22:33.123456-05:00,E2801160600002090000A1B2,E2801160200074CF,1,"-54,5","922,375",SpeedwayR-10-9F-3F,"1,5339",0.0000
2016-03-14T10:22:33.223456-05:00,e2801160600002090000a1b3,E2801160200074D0,2,-61.00,922.625,SpeedwayR-10-9F-3F,0.7854,-1.25
2016-03-14T10:22:34.1234567-05:00,000000000000000000000001,,1,-70,922.875,SpeedwayR-10-9F-3F,6.2831853071795862,
"""
HOP = [920.625e6 + 0.25e6 * k for k in range(16)]


def write(tmp_path: Path, text: str, name: str = "itemtest.csv") -> Path:
    p = tmp_path / name
    p.write_text(text)
    return p


# ---------------------------------------------------------------------------- ItemTest
def test_itemtest_basic(tmp_path: Path) -> None:
    b = import_itemtest(write(tmp_path, ITEMTEST))
    r = b.reads
    assert len(r) == 3
    np.testing.assert_allclose(r.time_s, [0.0, 0.1, 1.0])
    assert list(r.epc) == ["E2801160600002090000A1B2", "E2801160600002090000A1B3",
                           "000000000000000000000001"]
    np.testing.assert_array_equal(r.frequency_hz, [922.375e6, 922.625e6, 922.875e6])
    np.testing.assert_allclose(r.phase_rad, [1.5339, 0.7854, 0.0])  # 2π wrapped to 0
    np.testing.assert_array_equal(r.rssi_dbm, [-54.5, -61.0, -70.0])
    np.testing.assert_array_equal(r.doppler_hz[:2], [0.0, -1.25])
    assert np.isnan(r.doppler_hz[2])
    assert r.antenna.tolist() == [1, 2, 1]
    assert sorted(b.survey.antennas) == [1, 2]
    np.testing.assert_array_equal(b.survey.antennas[2].offset_m, [0, 0, 0])
    np.testing.assert_array_equal(b.survey.antennas[2].boresight, [0, 1, 0])
    assert len(b.poses) == 1
    assert any("wrapped" in n for n in b.notes)
    assert any("motion unknown" in n for n in b.notes)


def test_itemtest_microsecond_timestamps_and_commented_header(tmp_path: Path) -> None:
    text = ("// some settings\n"
            "// Timestamp,EPC,TID,Antenna,RSSI,Frequency,Hostname,PhaseAngle,DopplerFrequency\n"
            "1457968953623456,ABCD,,1,-50,920.625,h,3.0,0\n"
            "1457968953123456,ABCE,,1,-50,920.625,h,2.0,0\n")
    b = import_itemtest(write(tmp_path, text))
    np.testing.assert_allclose(b.reads.time_s, [0.0, 0.5])
    assert list(b.reads.epc) == ["ABCE", "ABCD"]


def test_itemtest_semicolon_file_and_survey(tmp_path: Path) -> None:
    text = ("Timestamp;EPC;Antenna;Frequency;PhaseAngle\n"
            "2020-01-01 00:00:00,5;AB;2;922,375;1,0\n"
            "2020-01-01 00:00:01,5;AB;2;922,375;2,0\n")
    survey = Survey(antennas={2: Antenna(np.array([0, 0, 0.5]), np.array([0, 1, 0]))})
    poses = Poses(np.array([0.0, 1.0]), np.array([0.0, 0.1]), np.zeros(2), np.zeros(2),
                  np.zeros(2))
    b = import_itemtest(write(tmp_path, text), survey=survey, poses=poses)
    np.testing.assert_allclose(b.reads.time_s, [0.0, 1.0])
    np.testing.assert_allclose(b.reads.phase_rad, [1.0, 2.0])
    assert b.survey.antennas is survey.antennas and b.poses is poses
    assert b.survey.extra["import"]["source"] == "itemtest"


def test_itemtest_imported_bundle_writes_and_loads(tmp_path: Path) -> None:
    b = import_itemtest(write(tmp_path, ITEMTEST))
    got = load_bundle(write_bundle(b, tmp_path / "bundle"))
    np.testing.assert_array_equal(got.reads.phase_rad, b.reads.phase_rad)
    assert got.survey.extra["import"]["notes"] == b.notes  # what was assumed travels along
    np.testing.assert_array_equal(got.reads.epcs, b.reads.epcs)


@pytest.mark.parametrize("old, new, row, column", [
    ("e2801160600002090000a1b3", "E28-XY", 5, "EPC"),
    ("922.625", "922.6x", 5, "Frequency"),
    ("0.7854", "0.7854 deg", 5, "PhaseAngle"),
    ("0.7854", "45.0", 5, "PhaseAngle"),
    ("2016-03-14T10:22:33.223456-05:00", "yesterday", 5, "Timestamp"),
    (",2,-61.00", ",two,-61.00", 5, "Antenna"),
    (",0.7854,-1.25\n", ",0.7854\n", 5, "DopplerFrequency"),
])
def test_itemtest_errors_name_row_and_column(tmp_path: Path, old: str, new: str, row: int,
                                             column: str) -> None:
    assert old in ITEMTEST
    with pytest.raises(BundleError) as info:
        import_itemtest(write(tmp_path, ITEMTEST.replace(old, new, 1)))
    e = info.value
    assert (Path(e.file).name, e.row, e.column) == ("itemtest.csv", row, column), str(e)


def test_itemtest_missing_column_and_unknown_antenna(tmp_path: Path) -> None:
    with pytest.raises(BundleError) as info:
        import_itemtest(write(tmp_path, ITEMTEST.replace("PhaseAngle", "Phase Offset")))
    assert (info.value.row, info.value.column) == (3, "PhaseAngle")
    survey = Survey(antennas={1: Antenna(np.zeros(3), np.array([0, 1, 0]))})
    with pytest.raises(BundleError) as info:
        import_itemtest(write(tmp_path, ITEMTEST), survey=survey)
    assert (info.value.row, info.value.column) == (5, "Antenna")
    with pytest.raises(BundleError, match="no reads"):
        import_itemtest(write(tmp_path, "\n".join(ITEMTEST.splitlines()[:3]) + "\n"))


# ---------------------------------------------------------------------------- sllurp
def report(**over) -> dict:
    r = {"EPC": bytes.fromhex("E28011606000020900000001"), "AntennaID": (1,),
         "ChannelIndex": (3,), "FirstSeenTimestampUTC": (1_700_000_000_500_000,),
         "ImpinjRFPhaseAngle": (1024,), "ImpinjPeakRSSI": (-5250,),
         "ImpinjRFDopplerFrequency": (-32,)}
    r.update(over)
    return r


def test_sllurp_reports_conversions() -> None:
    reports = [
        report(),
        report(**{"EPC": None}) | {"EPC-96": b"e28011606000020900000002"},
        report(EPC="E28011606000020900000003", AntennaID=2, ChannelIndex=[16],
               FirstSeenTimestampUTC=1_700_000_000_000_000, ImpinjRFPhaseAngle=4095,
               ImpinjPeakRSSI=-6000, ImpinjRFDopplerFrequency=65536 - 16),
    ]
    del reports[1]["EPC"]
    b = import_sllurp_reports(reports, hop_table_hz=HOP)
    r = b.reads
    np.testing.assert_allclose(r.time_s, [0.0, 0.5, 0.5])
    assert r.epc[0] == "E28011606000020900000003"
    np.testing.assert_allclose(r.phase_rad[0], 4095 / 4096 * 2 * math.pi)
    np.testing.assert_allclose(r.phase_rad[1:], [math.pi / 2] * 2)
    np.testing.assert_array_equal(r.frequency_hz, [HOP[15], HOP[2], HOP[2]])
    np.testing.assert_array_equal(r.rssi_dbm, [-60.0, -52.5, -52.5])
    np.testing.assert_array_equal(r.doppler_hz, [-1.0, -2.0, -2.0])
    assert r.channel.tolist() == [16, 3, 3]
    assert sorted(r.epcs) == ["E28011606000020900000001", "E28011606000020900000002",
                              "E28011606000020900000003"]
    assert sorted(b.survey.antennas) == [1, 2]


def test_sllurp_t0_and_optional_fields() -> None:
    reps = [report(), report(FirstSeenTimestampUTC=1_700_000_001_500_000)]
    for r in reps:
        del r["ImpinjPeakRSSI"], r["ImpinjRFDopplerFrequency"]
    b = import_sllurp_reports(reps, hop_table_hz=HOP, t0_us=1_700_000_000_000_000)
    np.testing.assert_allclose(b.reads.time_s, [0.5, 1.5])
    assert np.isnan(b.reads.rssi_dbm).all() and np.isnan(b.reads.doppler_hz).all()


@pytest.mark.parametrize("over, key", [
    ({"ChannelIndex": (17,)}, "ChannelIndex"),
    ({"ImpinjRFPhaseAngle": (4096,)}, "ImpinjRFPhaseAngle"),
    ({"AntennaID": "one"}, "AntennaID"),
    ({"EPC": "E2-01"}, "EPC"),
    ({"EPC": 1234}, "EPC"),
])
def test_sllurp_errors_name_index_and_key(over: dict, key: str) -> None:
    with pytest.raises(BundleError) as info:
        import_sllurp_reports([report(), report(**over)], hop_table_hz=HOP)
    e = info.value
    assert (e.row, e.column) == (2, key), str(e)
    assert "reports[1]" in str(e)


def test_sllurp_missing_key_and_hop_table() -> None:
    r = report()
    del r["ImpinjRFPhaseAngle"]
    with pytest.raises(BundleError) as info:
        import_sllurp_reports([report(), report(), r], hop_table_hz=HOP)
    assert (info.value.row, info.value.column) == (3, "ImpinjRFPhaseAngle")
    with pytest.raises(BundleError, match="hop_table_hz"):
        import_sllurp_reports([report()], hop_table_hz=[])
    with pytest.raises(BundleError, match="MHz"):
        import_sllurp_reports([report()], hop_table_hz=[920.625, 920.875, 921.125])


def jsonl(tmp_path: Path, lines: list[str]) -> Path:
    p = tmp_path / "reads.jsonl"
    p.write_text("\n".join(lines) + "\n")
    return p


def as_json(r: dict) -> str:
    return json.dumps({k: (v.hex() if isinstance(v, bytes) else v) for k, v in r.items()})


def test_sllurp_jsonl(tmp_path: Path) -> None:
    p = jsonl(tmp_path, ["# recorded by tagorder", json.dumps({"hop_table_hz": HOP}), "",
                         as_json(report()), as_json(report(AntennaID=[2]))])
    assert len(read_sllurp_jsonl(p)) == 2
    b = import_sllurp_jsonl(p)
    assert b.reads.antenna.tolist() == [1, 2]
    assert import_any(p).reads.antenna.tolist() == [1, 2]
    bad = jsonl(tmp_path, [as_json(report()), as_json(report(ChannelIndex=0))])
    with pytest.raises(BundleError) as info:
        import_sllurp_jsonl(bad, hop_table_hz=HOP)
    assert (info.value.row, info.value.column) == (2, "ChannelIndex")
    assert "line 2" in str(info.value)
    with pytest.raises(BundleError, match="hop table"):
        import_sllurp_jsonl(bad)


def test_sllurp_jsonl_malformed_line(tmp_path: Path) -> None:
    p = jsonl(tmp_path, [as_json(report()), '{"EPC": "AB", "AntennaID": 1,'])
    with pytest.raises(BundleError) as info:
        read_sllurp_jsonl(p)
    assert info.value.row == 2 and info.value.file == str(p)


# ---------------------------------------------------------------------------- import_any
def test_import_any_detects(tmp_path: Path) -> None:
    p = write(tmp_path, ITEMTEST)
    assert len(import_any(p).reads) == 3
    assert len(import_any(p, "itemtest").reads) == 3
    bundle_dir = write_bundle(import_any(p), tmp_path / "bundle")
    assert len(import_any(bundle_dir).reads) == 3
    plain = write(tmp_path, "Timestamp,EPC,Antenna,Frequency,PhaseAngle\n0,AB,1,920.625,1\n",
                  "plain.csv")
    assert len(import_any(plain).reads) == 1
    other = write(tmp_path, "a,b,c\n1,2,3\n", "other.csv")
    with pytest.raises(BundleError, match="cannot tell"):
        import_any(other)
    with pytest.raises(BundleError, match="not found"):
        import_any(tmp_path / "missing.csv")
