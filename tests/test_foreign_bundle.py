"""A bundle written by another tool (plain csv/json, columns in another order, an extra
column, CRLF line ends, leading-zero EPCs, no search region) loads and locates."""

import csv
import json

import numpy as np
from typer.testing import CliRunner

from tagorder.cli import app

C = 299792458.0


def write_foreign_bundle(d, rng):
    d.mkdir()
    freqs = 920.625e6 + 250e3 * np.arange(8)
    tags = {"000000000000000000000A01": 0.40, "300833B2DDD9014000000000": 0.43,
            "000000000000000000000123": 0.47, "E2801160600002084A5C3D0F": 0.52}
    rows = []
    for stop in range(60):  # stop-and-go: a stop every 2 cm, 8 channels
        x = -0.2 + 0.02 * stop
        for ch, f in enumerate(freqs):
            for epc, tx in tags.items():
                d_m = np.sqrt((x - tx) ** 2 + 0.8 ** 2 + 0.05 ** 2)
                if abs(x - tx) > 0.7:
                    continue
                ph = (4 * np.pi * f * d_m / C + 1.3 * ch + int(epc[-2:], 16) % 7
                      + rng.normal(0, 0.05)) % (2 * np.pi)
                rows.append((epc, f"{stop * 1.0 + ch * 0.1 + 0.01:.3f}", 1, f, ph, -55.0,
                             "extra"))
    rng.shuffle(rows)  # any order: the loader sorts by time
    with open(d / "reads.csv", "w", newline="") as fh:
        w = csv.writer(fh, lineterminator="\r\n")
        w.writerow(["epc", "time_s", "antenna", "frequency_hz", "phase_rad", "rssi_dbm",
                    "note"])
        w.writerows(rows)
    with open(d / "poses.csv", "w", newline="") as fh:
        w = csv.writer(fh)
        w.writerow(["time_s", "x_m", "y_m", "z_m", "heading_rad"])
        for stop in range(60):
            x = -0.2 + 0.02 * stop
            w.writerow([stop * 1.0, x, 0, 0, 0])
            w.writerow([stop * 1.0 + 0.9, x, 0, 0, 0])
    (d / "survey.json").write_text(json.dumps({
        "format": "tagorder-survey/1",
        "antennas": {"1": {"offset_m": [0.0, 0.0, 0.4], "boresight": [0, 1, 0]}},
    }))
    return sorted(tags, key=tags.get)


def test_foreign_bundle_locates(tmp_path):
    truth_order = write_foreign_bundle(tmp_path / "b", np.random.default_rng(0))
    out = tmp_path / "r.json"
    r = CliRunner().invoke(app, ["locate", str(tmp_path / "b"), "--out", str(out)])
    assert r.exit_code == 0, r.output
    res = json.loads(out.read_text())
    measured = [t["epc"] for t in sorted(res["tags"], key=lambda t: t["rank"])]
    assert measured == truth_order  # leading-zero and all-digit EPCs kept as strings
