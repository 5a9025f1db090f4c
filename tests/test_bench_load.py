"""The load benchmark runs end to end and writes its JSON (no timing assertion)."""

from __future__ import annotations

import json
from pathlib import Path

from tagorder.bench.load import run


def test_bench_load_writes_json(tmp_path: Path) -> None:
    result = run(tmp_path, n_reads=20_000, repeats=1)
    doc = json.loads((tmp_path / "load.json").read_text())
    assert doc == result
    assert doc["n_reads"] == 20_000 and doc["command"] == "tagorder bench load"
    for key in ("n_tags", "repeats", "python", "pyarrow", "numpy", "platform"):
        assert key in doc
    for fmt in ("csv", "parquet"):
        for stat in ("min_s", "median_s", "max_s"):
            assert doc[fmt][stat] > 0
        assert doc[fmt]["min_s"] <= doc[fmt]["median_s"] <= doc[fmt]["max_s"]
