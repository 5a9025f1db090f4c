"""Benchmark: how long :func:`tagorder.io.load_bundle` takes on a large survey.

Synthesises a valid bundle (random EPCs, 2 antennas, 16 channels, a pose every 0.1 s),
writes it as CSV and as Parquet, and times ``load_bundle(path, resolve=True)`` on each.

Run: ``tagorder bench load`` or ``python -m tagorder.bench.load [OUT_DIR]``.
"""

from __future__ import annotations

import json
import os
import platform
import statistics
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

import numpy as np
import pyarrow as pa

from tagorder.io.bundle import load_bundle, write_bundle
from tagorder.model.reads import Reads
from tagorder.model.survey import Antenna, Bundle, Poses, Survey

COMMAND = "tagorder bench load"
CHINA_PLAN_HZ = 920.625e6 + 0.25e6 * np.arange(16)


def synthetic_bundle(n_reads: int, *, seed: int = 0, speed_m_s: float = 0.05,
                     reads_per_s: float = 400.0) -> Bundle:
    """A random but valid bundle of ``n_reads`` reads.

    Parameters
    ----------
    n_reads : int
    seed : int
    speed_m_s : float
        The robot moves along +x at this speed.
    reads_per_s : float
        Read rate; sets the survey's duration (``n_reads / reads_per_s`` seconds).

    Returns
    -------
    Bundle
        20–2000 distinct EPCs (24 hex digits, some with leading zeros), antennas 1 and 2,
        the 16-channel China plan, RSSI, channel and Doppler columns, poses every 0.1 s.
    """
    rng = np.random.default_rng(seed)
    duration = max(n_reads / reads_per_s, 1.0)
    n_tags = int(rng.integers(20, 2001))
    words = rng.integers(0, 2**32, size=(n_tags, 3))
    epcs = np.array([f"E280{a & 0xFFFF:04X}{b:08X}{c:08X}" for a, b, c in words])
    epcs[:5] = [f"{k:024X}" for k in range(1, 6)]  # all digits, leading zeros
    t = np.sort(rng.uniform(0.0, duration, n_reads))
    ch = rng.integers(0, 16, n_reads)
    reads = Reads.from_columns(
        time_s=t,
        epc=epcs[rng.integers(0, n_tags, n_reads)],
        antenna=rng.integers(1, 3, n_reads),
        frequency_hz=CHINA_PLAN_HZ[ch],
        phase_rad=rng.uniform(0.0, 2 * np.pi, n_reads),
        rssi_dbm=np.round(rng.uniform(-75.0, -40.0, n_reads), 1),
        channel=ch + 1,
        doppler_hz=np.round(rng.normal(0.0, 1.0, n_reads), 4),
    )
    pt = np.arange(0.0, duration + 0.1, 0.1)
    poses = Poses(time_s=pt, x_m=speed_m_s * pt, y_m=np.zeros_like(pt),
                  z_m=np.zeros_like(pt), heading_rad=np.zeros_like(pt))
    survey = Survey(
        antennas={1: Antenna(np.array([0.0, 0.0, 0.3]), np.array([0.0, 1.0, 0.0])),
                  2: Antenna(np.array([0.0, 0.0, 0.6]), np.array([0.0, 1.0, 0.0]))},
        frequencies_hz=CHINA_PLAN_HZ.copy(),
    )
    return Bundle(survey=survey, reads=reads, poses=poses)


def _time_load(path: Path, repeats: int) -> dict[str, float]:
    times, bare = [], []
    for _ in range(repeats):
        t0 = time.perf_counter()
        b = load_bundle(path, resolve=True)
        times.append(time.perf_counter() - t0)
        del b
        t0 = time.perf_counter()
        b = load_bundle(path, resolve=False)
        bare.append(time.perf_counter() - t0)
        del b
    return {"min_s": min(times), "median_s": statistics.median(times), "max_s": max(times),
            "median_no_resolve_s": statistics.median(bare)}


def run(out_dir: Path, *, n_reads: int = 1_000_000, repeats: int = 5) -> dict[str, Any]:
    """Time :func:`load_bundle` on a synthetic survey as CSV and as Parquet.

    Parameters
    ----------
    out_dir : Path
        ``load.json`` is written here.
    n_reads : int
        Reads in the synthetic survey.
    repeats : int
        Timed loads per format (after one untimed warm-up load).

    Returns
    -------
    dict
        ``{"benchmark", "command", "n_reads", "n_tags", "n_poses", "repeats", "csv":
        {min_s, median_s, max_s, median_no_resolve_s, file_mb}, "parquet": {...},
        "python", "pyarrow", "numpy", "platform", "cpu_count", "load_average_1min"}``
        (other work on the machine while it ran), as written to
        ``load.json``. ``min/median/max_s`` time ``load_bundle(path, resolve=True)``;
        ``median_no_resolve_s`` the same without resolving antenna positions.
    """
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    bundle = synthetic_bundle(n_reads)
    result: dict[str, Any] = {
        "benchmark": "load",
        "command": COMMAND,
        "n_reads": int(n_reads),
        "n_tags": int(bundle.reads.n_tags),
        "n_poses": len(bundle.poses),
        "repeats": int(repeats),
    }
    with tempfile.TemporaryDirectory(prefix="tagorder-bench-load-") as tmp:
        for fmt in ("csv", "parquet"):
            path = write_bundle(bundle, Path(tmp) / fmt, reads_format=fmt)  # type: ignore[arg-type]
            load_bundle(path, resolve=True)  # warm-up: imports, page cache
            stats = _time_load(path, max(1, repeats))
            reads_file = path / ("reads.csv" if fmt == "csv" else "reads.parquet")
            stats["file_mb"] = round(reads_file.stat().st_size / 1e6, 2)
            result[fmt] = {k: (round(v, 4) if k.endswith("_s") else v) for k, v in stats.items()}
    result.update({
        "python": platform.python_version(),
        "pyarrow": pa.__version__,
        "numpy": np.__version__,
        "platform": platform.platform(),
        "cpu_count": os.cpu_count(),
        "load_average_1min": round(os.getloadavg()[0], 2) if hasattr(os, "getloadavg") else None,
    })
    (out_dir / "load.json").write_text(json.dumps(result, indent=2) + "\n", encoding="utf-8")
    return result


if __name__ == "__main__":  # pragma: no cover
    from tagorder.bench._argv import out_dir_or_usage

    out = out_dir_or_usage(sys.argv[1:], "load")
    if isinstance(out, int):
        raise SystemExit(out)
    print(json.dumps(run(out), indent=2))
