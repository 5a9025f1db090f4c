"""Speed and scale benchmark: the hologram kernels, the default method end to end, how cost
grows, a 10 000-tag aisle streamed per tag, Dask workers, and Tagoram's real-time updates.

Run: ``tagorder bench speed`` or ``python -m tagorder.bench.speed [OUT_DIR] [--quick]
[--only PART ...]`` (``--only aisle``: rerun one part, keeping the others' results).
Writes ``OUT_DIR/speed.json`` (see bench/results/README.md for every field). Every timing
is repeated and reported as ``{"min", "median", "max", "n"}``; ratios are of medians
measured in the same run on the same problem.
"""

from __future__ import annotations

import cProfile
import io
import json
import math
import os
import platform
import pstats
import statistics
import subprocess
import sys
import tempfile
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np

from tagorder import C_M_S
from tagorder.bench._argv import out_dir_or_usage
from tagorder.bench._groups import select_groups
from tagorder.localize.hologram import Combine, Grid, Problem, fast, image, image_reference
from tagorder.localize.hologram import kernels as legacy

COMMAND = "python -m tagorder.bench.speed bench/results"
"""What made the committed results (the same run as ``tagorder bench speed``)."""
PARTS = ("kernel", "float32", "end_to_end", "growth", "coarse_to_fine", "realtime", "aisle",
         "distributed")
"""The benchmark's parts, in the order they run (``--only PART``)."""
CHINA_HZ = 920.625e6 + 0.25e6 * np.arange(16)


# ------------------------------------------------------------------------ helpers
def stats(xs: list[float], digits: int = 6) -> dict[str, float]:
    """min / median / max of repeated measurements."""
    return {"min": round(min(xs), digits), "median": round(statistics.median(xs), digits),
            "max": round(max(xs), digits), "n": len(xs)}


def timed(fn: Callable[[], Any], repeats: int, warmup: int = 1) -> list[float]:
    for _ in range(warmup):
        fn()
    out = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        fn()
        out.append(time.perf_counter() - t0)
    return out


def rates(n: float, times: list[float]) -> dict[str, float]:
    return stats([n / t for t in times], 0)


def machine() -> dict[str, Any]:
    import numba

    return {"python": platform.python_version(), "numpy": np.__version__,
            "numba": numba.__version__, "platform": platform.platform(),
            "cpu_count": os.cpu_count(), "numba_threads": numba.get_num_threads(),
            "threading_layer": _threading_layer(),
            "load_average_1min": round(os.getloadavg()[0], 2)}


def _threading_layer() -> str | None:
    import numba

    try:
        return numba.threading_layer()
    except ValueError:  # no parallel region has run yet
        return None


# ------------------------------------------------------------------------ kernel
def kernel_problem(n_locations: int = 20, freqs_hz: np.ndarray = CHINA_HZ, *,
                   seed: int = 0) -> Problem:
    """A stop-and-go tag: ``n_locations`` stops along x, every channel read at each, one
    row per channel with its own offset, thermal noise; weights as the default method's."""
    rng = np.random.default_rng(seed)
    tag = np.array([1.0, 1.0, 0.4])
    stops = np.column_stack([np.linspace(0.1, 1.9, n_locations), np.zeros(n_locations),
                             np.full(n_locations, 0.4)])
    ant = np.tile(stops, (len(freqs_hz), 1))
    f = np.repeat(freqs_hz, n_locations)
    k = 4 * np.pi * f / C_M_S
    d = np.linalg.norm(ant - tag, axis=1)
    off = np.repeat(rng.uniform(0, 2 * np.pi, len(freqs_hz)), n_locations)
    th = np.angle(np.exp(1j * (k * d + off + rng.normal(0, 0.1, len(f)))))
    row_start = np.arange(0, len(f) + 1, n_locations, dtype=np.int64)
    return Problem(ant, k, th, rng.uniform(0.5, 1.5, len(f)), row_start, Combine.GROUPED)


def kernel_grid(step_m: float = 0.01, width_m: float = 2.0, depth_m: float = 1.5) -> Grid:
    """A plane of ``width × depth`` at ``step`` (2 m × 1.5 m at 1 cm: 30 000 points)."""
    return Grid.regular(np.array([[0.0, width_m - step_m], [0.5, 0.5 + depth_m - step_m],
                                  [0.4, 0.4]]), step_m)


def bench_kernel(quick: bool) -> dict[str, Any]:
    prob = kernel_problem()
    grid = kernel_grid()
    pts = grid.points()
    ev = grid.size * prob.n_virtual
    rep = 5 if quick else 30
    out: dict[str, Any] = {"problem": {"grid_points": grid.size, "grid": "2 m x 1.5 m at 1 cm",
                                       "virtual_antennas": prob.n_virtual, "locations": 20,
                                       "channels": 16, "evaluations": ev,
                                       "path": fast.choose(prob),
                                       "serial_below_evaluations": fast.SERIAL_EVALUATIONS}}
    cases = {
        "engine_float64": lambda: image(prob, grid),
        "engine_float32": lambda: image(prob, grid, precision="float32"),
        "direct_float64": lambda: fast.fast_image(prob, pts, dtype=np.float64, path="direct"),
        "direct_float32": lambda: fast.fast_image(prob, pts, dtype=np.float32, path="direct"),
        "legacy_numba_kernel": lambda: legacy.grouped_kernel(
            pts, prob.ant_xyz_m, prob.k_rad_m, prob.theta_rad, prob.weight, prob.row_start),
        "numpy_reference": lambda: image_reference(prob, grid),
    }
    for name, fn in cases.items():
        n = {"legacy_numba_kernel": max(3, rep // 5), "numpy_reference": 1 if quick else 3}.get(
            name, rep)
        ts = timed(fn, n)
        out[name] = {"seconds": stats(ts), "evals_per_s": rates(ev, ts)}
    ref = image_reference(prob, grid)
    out["max_abs_diff_vs_numpy"] = {
        "engine_float64": float(np.abs(image(prob, grid) - ref).max()),
        "engine_float32": float(np.abs(image(prob, grid, precision="float32") - ref).max())}
    med = {k: v["evals_per_s"]["median"] for k, v in out.items() if isinstance(v, dict)
           and "evals_per_s" in v}
    out["kernel_evals_per_s"] = med["engine_float64"]
    out["kernel_float32_evals_per_s"] = med["engine_float32"]
    out["numpy_evals_per_s"] = med["numpy_reference"]
    out["ratio"] = round(med["engine_float64"] / med["numpy_reference"], 1)
    out["ratio_float32"] = round(med["engine_float32"] / med["numpy_reference"], 1)
    out["ratio_vs_legacy_kernel"] = round(med["engine_float64"] / med["legacy_numba_kernel"], 1)
    return out


def float32_study(n: int) -> dict[str, Any]:
    """Peak position float32 vs float64 on ``n`` random noisy tags (2 mm grid, sub-grid
    interpolation), as tests/test_fast_kernels.py checks."""
    from tagorder.localize.hologram.peak import _subgrid

    rng = np.random.default_rng(11)
    diffs, flat = [], 0
    for i in range(n):
        tag = np.array([rng.uniform(0.3, 1.7), rng.uniform(0.85, 1.15), 0.4])
        prob = kernel_problem(20 if i % 2 else 60, CHINA_HZ, seed=1000 + i)
        d = np.linalg.norm(prob.ant_xyz_m - tag, axis=1)
        th = np.angle(np.exp(1j * (prob.k_rad_m * d + np.repeat(rng.uniform(
            0, 2 * np.pi, 16), len(d) // 16) + rng.normal(0, 0.1, len(d)))))
        prob = Problem(prob.ant_xyz_m, prob.k_rad_m, th, prob.weight, prob.row_start,
                       Combine.GROUPED)
        g = Grid.around(tag + rng.normal(0, 0.003, 3), np.array([0.024, 0.024, 0.0]), 0.002)
        i64 = image(prob, g).reshape(g.shape)
        i32 = image(prob, g, precision="float32").reshape(g.shape)
        p64 = _subgrid(i64, g, g.unravel(int(np.argmax(i64))))
        p32 = _subgrid(i32, g, g.unravel(int(np.argmax(i32))))
        dd = float(np.abs(p64 - p32).max())
        diffs.append(dd)
        if dd > 1e-4 and i64.max() - i64.ravel()[int(np.argmax(i32))] < 1e-6:
            flat += 1
    a = np.array(diffs) * 1e3
    return {"problems": n, "max_mm": round(float(a.max()), 5),
            "p99_mm": round(float(np.quantile(a, 0.99)), 5),
            "median_mm": round(float(np.median(a)), 6),
            "over_0p1_mm": int((a > 0.1).sum()), "over_0p1_mm_on_flat_ridges": flat}


# ------------------------------------------------------------------------ end to end
_FRESH = r"""
import json, sys, time
t0 = time.perf_counter()
from tagorder.io import load_bundle
from tagorder.pipeline import locate_bundle
t1 = time.perf_counter()
r = locate_bundle(load_bundle(sys.argv[1]), "default")
t2 = time.perf_counter()
r = locate_bundle(load_bundle(sys.argv[1]), "default")
t3 = time.perf_counter()
print(json.dumps({"import_s": t1 - t0, "first_s": t2 - t1, "second_s": t3 - t2}))
"""


def _profile(fn: Callable[[], Any], top: int = 12) -> list[dict[str, Any]]:
    pr = cProfile.Profile()
    pr.enable()
    fn()
    pr.disable()
    st = pstats.Stats(pr, stream=io.StringIO())
    rows = []
    for (file, line, func), (_, nc, tt, ct, _) in st.stats.items():  # type: ignore[attr-defined]
        rows.append({"function": f"{Path(file).name}:{line}({func})", "calls": nc,
                     "tottime_s": round(tt, 4), "cumtime_s": round(ct, 4)})
    rows.sort(key=lambda r: -r["tottime_s"])
    return rows[:top]


def bench_end_to_end(tmp: Path, quick: bool) -> dict[str, Any]:
    from tagorder.io import load_bundle, write_bundle
    from tagorder.pipeline import locate_bundle
    from tagorder.score import score_result
    from tagorder.sim import simulate

    b = simulate("mobitagbot-prevalent", seed=0)
    root = write_bundle(b, tmp / "mobitagbot-prevalent", reads_format="parquet")
    fresh = json.loads(subprocess.run([sys.executable, "-c", _FRESH, str(root)], check=True,
                                      capture_output=True, text=True).stdout)
    whole = timed(lambda: subprocess.run(
        [sys.executable, "-m", "tagorder.cli", "locate", str(root), "--out",
         str(tmp / "whole-process.json")], check=True, capture_output=True),
        2 if quick else 5, warmup=1)
    run = lambda: locate_bundle(load_bundle(root), "default")  # noqa: E731
    ts = timed(run, 3 if quick else 15, warmup=2)
    loads = timed(lambda: load_bundle(root), 5, warmup=0)
    res = run()
    sc = score_result(res.to_json(), b.truth).to_json()
    return {"preset": "mobitagbot-prevalent", "seed": 0, "n_tags": b.reads.n_tags,
            "n_reads": len(b.reads), "reads_format": "parquet",
            "seconds_including_load": stats(ts, 4), "load_seconds": stats(loads, 4),
            "fresh_process": {k: round(v, 3) for k, v in fresh.items()},
            "whole_process_s": stats(whole, 3),
            "exact_order": sc["exact"], "profile_top_tottime": _profile(run)}


# ------------------------------------------------------------------------ growth
def bench_growth(tmp: Path, quick: bool) -> dict[str, Any]:
    from tagorder.bench.aisle import write_aisle_bundle
    from tagorder.io import load_bundle
    from tagorder.pipeline import locate_bundle
    from tagorder.sim import simulate

    rep = 2 if quick else 3
    out: dict[str, Any] = {"tags": [], "reads_per_tag": [], "grid": [], "channels": []}
    for n in ([5, 10] if quick else [10, 20, 40, 80]):
        b = simulate("mobitagbot-prevalent", seed=0, n_tags=n)
        ts = timed(lambda b=b: locate_bundle(b, "default"), rep)
        out["tags"].append({"n_tags": n, "n_reads": len(b.reads), "seconds": stats(ts, 4),
                            "seconds_per_tag": round(statistics.median(ts) / n, 5)})
    for r in ([125, 250] if quick else [125, 250, 500, 1000]):
        root = write_aisle_bundle(tmp / f"rpt{r}", 20, reads_per_tag=r, seed=2)
        bb = load_bundle(root)
        ts = timed(lambda bb=bb: locate_bundle(bb, "default"), rep)
        out["reads_per_tag"].append({"reads_per_tag": r, "n_tags": 20,
                                     "seconds": stats(ts, 4),
                                     "seconds_per_tag": round(statistics.median(ts) / 20, 5)})
    prob = kernel_problem()
    for step in ([0.02, 0.01] if quick else [0.02, 0.01, 0.005, 0.0025]):
        g = kernel_grid(step)
        ev = g.size * prob.n_virtual
        ts = timed(lambda g=g: image(prob, g), 3 if quick else 10)
        out["grid"].append({"grid_points": g.size, "step_m": step, "seconds": stats(ts),
                            "evals_per_s": rates(ev, ts)})
    g = kernel_grid()
    for n_ch in ([4, 16] if quick else [4, 8, 16, 32, 50]):
        freqs = (920.625e6 + 0.25e6 * np.arange(n_ch) if n_ch <= 16
                 else 902.75e6 + 0.5e6 * np.arange(n_ch))
        p = kernel_problem(20, freqs)
        ev = g.size * p.n_virtual
        ts = timed(lambda p=p: image(p, g), 3 if quick else 10)
        out["channels"].append({"channels": n_ch, "virtual_antennas": p.n_virtual,
                                "seconds": stats(ts), "evals_per_s": rates(ev, ts)})
    return out


# ------------------------------------------------------------------------ aisle (stream)
def _run_watched(cmd: list[str], log: Path, *, sample_s: float = 0.1,
                 refresh_s: float = 0.5) -> tuple[float, float]:
    """Run ``cmd``; return (seconds, peak RSS in MB of it and its children together).

    The RSS is summed every ``sample_s`` over the processes found at the last refresh
    (every ``refresh_s``; listing a process's children scans every process of the
    machine). Listing them at every 50 ms sample cost the watcher ~2 s of CPU during a
    19 s aisle run (a tenth of a core taken from the run it measures); now ~0.3 s.
    """
    import psutil

    t0 = time.perf_counter()
    with open(log, "wb") as err:
        p = subprocess.Popen(cmd, stdout=subprocess.DEVNULL, stderr=err)
        proc = psutil.Process(p.pid)
        procs = [proc]
        peak = 0
        refreshed = -math.inf
        while p.poll() is None:
            now = time.perf_counter()
            if now - refreshed >= refresh_s:
                try:
                    procs = [proc, *proc.children(recursive=True)]
                except psutil.Error:
                    pass
                refreshed = now
            rss = 0
            for q in procs:
                try:
                    rss += q.memory_info().rss
                except psutil.Error:
                    pass
            peak = max(peak, rss)
            time.sleep(sample_s)
    dt = time.perf_counter() - t0
    if p.returncode:
        raise RuntimeError(f"{cmd} failed (rc {p.returncode}): "
                           f"{log.read_text(errors='replace')[-3000:]}")
    return dt, peak / 2**20


def stream_run(root: Path, workers: int, out: Path, method: str = "default"
               ) -> dict[str, Any]:
    """``python -m tagorder.stream`` in a subprocess: ``wall_s`` is the whole process
    (interpreter start, imports, numba's cache, both passes, the workers' start, writing
    the result), ``locate_s`` the pipeline call inside it; ``tags_per_s`` is per
    ``wall_s``, ``tags_per_s_in_process`` per ``locate_s``."""
    stats_p = out.with_suffix(".stats.json")
    dt, rss = _run_watched([sys.executable, "-m", "tagorder.stream", str(root), "--workers",
                            str(workers), "--method", method, "--out", str(out), "--stats",
                            str(stats_p)], out.with_suffix(".log"))
    st = json.loads(stats_p.read_text())
    return {"workers": workers, "method": method, "wall_s": round(dt, 2),
            "locate_s": round(st["extra"]["seconds"], 2),
            "tags_per_s": round(st["n_tags"] / dt, 1),
            "tags_per_s_in_process": round(st["n_tags"] / st["extra"]["seconds"], 1),
            "peak_rss_mb": round(rss, 1), "n_tags": st["n_tags"], "n_rows": st["n_rows"],
            "peak_buffered_reads": st["peak_buffered_reads"],
            "peak_buffered_tags": st["peak_buffered_tags"]}


AISLE_REPEATS = 3
"""Whole runs of the 10 000-tag aisle; ``stream`` is the median one (by wall time)."""


def bench_aisle(tmp: Path, quick: bool) -> dict[str, Any]:
    import shutil

    from tagorder.bench.aisle import write_aisle_bundle
    from tagorder.io import load_bundle, write_bundle
    from tagorder.io.bundle import load_truth
    from tagorder.io.resultio import read_result
    from tagorder.score import score_result

    n_main = 500 if quick else 10_000
    t0 = time.perf_counter()
    root = write_aisle_bundle(tmp / "aisle", n_main, reads_per_tag=500)
    gen = time.perf_counter() - t0
    # the whole run three times: this machine's speed drifts by ±20-30 % over minutes,
    # so one run may land in a slow minute; the median run is the row (all three kept)
    runs = [stream_run(root, 2, tmp / f"aisle.result{i}.json")
            for i in range(1 if quick else AISLE_REPEATS)]
    med = sorted(range(len(runs)), key=lambda i: runs[i]["wall_s"])[len(runs) // 2]
    main = {**runs[med], "peak_rss_mb": max(r["peak_rss_mb"] for r in runs),
            "repeats_wall_s": [r["wall_s"] for r in runs],
            "repeats_tags_per_s": [r["tags_per_s"] for r in runs],
            "repeats_same_result": all(
                read_result(tmp / f"aisle.result{i}.json")
                == read_result(tmp / "aisle.result0.json") for i in range(len(runs)))}
    shutil.copy(tmp / f"aisle.result{med}.json", tmp / "aisle.result.json")
    sc = score_result(read_result(tmp / "aisle.result.json"), load_truth(root / "truth.json"))
    out: dict[str, Any] = {
        "n_tags": n_main, "reads_per_tag": 500, "n_reads": n_main * 500,
        "reads_file_mb": round((root / "reads.parquet").stat().st_size / 1e6, 1),
        "generate_s": round(gen, 1), "stream": main,
        "exact_order": round(sc.exact, 4), "within1_order": round(sc.within1, 4),
        "linearity": []}
    # the same survey as reads.csv (streamed by block), and the former default method
    csv_root = tmp / "aisle-csv"
    write_bundle(load_bundle(root, resolve=False), csv_root)
    out["csv"] = stream_run(csv_root, 2, tmp / "aisle-csv.result.json")
    out["csv"]["reads_file_mb"] = round((csv_root / "reads.csv").stat().st_size / 1e6, 1)
    out["csv"]["same_result_as_parquet"] = (read_result(tmp / "aisle-csv.result.json")
                                            == read_result(tmp / "aisle.result.json"))
    shutil.rmtree(csv_root)
    out["tagorder_grouped"] = stream_run(root, 2, tmp / "aisle-g.result.json",
                                         "tagorder-grouped")
    for n in ([100, 200] if quick else [1250, 2500, 5000]):
        r = write_aisle_bundle(tmp / f"aisle{n}", n, reads_per_tag=500)
        row = stream_run(r, 2, tmp / f"aisle{n}.json")
        out["linearity"].append({"n_tags": n, "locate_s": row["locate_s"],
                                 "seconds_per_tag": round(row["locate_s"] / n, 5),
                                 "peak_rss_mb": row["peak_rss_mb"]})
    out["linearity"].append({"n_tags": n_main, "locate_s": main["locate_s"],
                             "seconds_per_tag": round(main["locate_s"] / n_main, 5),
                             "peak_rss_mb": main["peak_rss_mb"]})
    small = write_aisle_bundle(tmp / "aisle-w", 200 if quick else 1000, reads_per_tag=500)
    out["workers"] = [stream_run(small, w, tmp / f"w{w}.json") for w in (1, 2)]
    return out


# ------------------------------------------------------------------------ distributed
def bench_distributed(tmp: Path, quick: bool) -> dict[str, Any]:
    from tagorder.bench.aisle import write_aisle_bundle
    from tagorder.distributed import locate_distributed

    n = 100 if quick else 1000
    root = write_aisle_bundle(tmp / "dist", n, reads_per_tag=500, seed=3)
    rows = []
    for w in (1, 2):
        t0 = time.perf_counter()
        res = locate_distributed(root, workers=w, processes=True)
        dt = time.perf_counter() - t0
        rows.append({"workers": w, "seconds_including_cluster_start": round(dt, 2),
                     "tags_per_s": round(n / dt, 1), "n_placed": len(res.tags)})
    return {"n_tags": n, "reads_per_tag": 500, "local_cluster": "processes, 1 thread each",
            "runs": rows, "speedup_2_vs_1": round(rows[0]["seconds_including_cluster_start"]
                                                  / rows[1]["seconds_including_cluster_start"],
                                                  2)}


# ------------------------------------------------------------------------ real time
def conveyor_reads(n: int, *, seed: int = 0):
    """Tagoram's linear track in the track frame: two antennas 0.67 m and 0.71 m either
    side of the belt moving past at 0.176 m/s, 16 hopping channels, offsets and noise."""
    from tagorder.model import Reads

    rng = np.random.default_rng(seed)
    tag = np.array([0.5, 0.67, 0.25])
    t = np.sort(rng.uniform(0, 8, n))
    port = rng.integers(1, 3, n)
    ant = np.column_stack([-0.2 + 0.176 * t, np.where(port == 1, 0.0, 1.38),
                           np.full(n, 0.25)])
    ch = rng.integers(0, 16, n)
    f = CHINA_HZ[ch]
    d = np.linalg.norm(ant - tag, axis=1)
    off = rng.uniform(0, 2 * np.pi, (3, 16))
    ph = np.mod(4 * np.pi * f * d / C_M_S + off[port, ch] + rng.normal(0, 0.1, n), 2 * np.pi)
    return Reads.from_columns(time_s=t, epc=["AB"] * n, antenna=port, frequency_hz=f,
                              phase_rad=ph).with_positions(ant)


def bench_realtime(quick: bool) -> dict[str, Any]:
    from tagorder.localize.realtime import IncrementalHologram, batch_problem

    grid = Grid.regular(np.array([[0.0, 0.999], [0.17, 1.169], [0.25, 0.25]]), 0.001)
    reads = conveyor_reads(400)
    n_rep = 20 if quick else 100

    def per_read(h: IncrementalHologram, start: int = 200) -> list[float]:
        # 200 reads first: every (antenna, channel) row has its reference (DAH) and its
        # running sum (grouped), so each timed read does a full update
        h.update(reads.take(np.arange(0, start)))
        out = []
        for i in range(start, start + n_rep):
            t0 = time.perf_counter()
            h.update(reads.take(np.arange(i, i + 1)))
            out.append((time.perf_counter() - t0) * 1e3)
        return out

    res: dict[str, Any] = {"grid_cells": grid.size, "grid": "1 m x 1 m at 1 mm", "plain": {},
                           "hashtable": {}}
    for m in ("nh", "ah", "dah", "grouped"):
        res["plain"][m] = {mode: stats(per_read(IncrementalHologram(
            grid, method=m, parallel=mode == "parallel")), 3) for mode in ("serial", "parallel")}
    for m, kappa in (("nh", 1.0), ("ah", 3.0)):
        h = IncrementalHologram(grid, method=m, hashtable=True, kappa=kappa, table_margin_m=1.5)
        t0 = time.perf_counter()
        h.update(reads.take(np.arange(0, 1)))  # builds the table
        build = time.perf_counter() - t0
        ms = []
        for i in range(1, 1 + n_rep):
            t0 = time.perf_counter()
            h.update(reads.take(np.arange(i, i + 1)))
            ms.append((time.perf_counter() - t0) * 1e3)
        plain = IncrementalHologram(grid, method=m, parallel=False)
        plain.update(reads.take(np.arange(0, 1 + n_rep)))
        p0, _ = plain.estimate()
        p1, _ = h.estimate()
        res["hashtable"][m] = {
            "kappa": kappa, "per_read_ms": stats(ms, 3), "build_s": round(build, 2),
            "cells_updated_fraction": round(h.candidates / (grid.size * h.n_reads), 4),
            "max_abs_diff_vs_plain": float(np.abs(h.image() - plain.image()).max()),
            "peak_distance_vs_plain_m": float(np.linalg.norm(p1 - p0))}
    small = Grid.regular(np.array([[0.3, 0.7], [0.47, 0.87], [0.25, 0.25]]), 0.002)
    eq = {}
    for m in ("nh", "ah", "dah", "grouped"):
        h = IncrementalHologram(small, method=m, dtype=np.float64, parallel=False)
        for i in range(len(reads)):
            h.update(reads.take(np.arange(i, i + 1)))
        eq[m] = float(np.abs(h.image() - image(batch_problem(reads, m), small).reshape(
            small.shape)).max())
    res["max_abs_diff_vs_batch_float64"] = eq
    res["paper_ms_per_read"] = {"without_hashtable": 118, "with_hashtable": 25}
    return res


# ------------------------------------------------------------------------ coarse to fine
def bench_coarse_to_fine(tmp: Path, quick: bool) -> dict[str, Any]:
    """The hologram methods' coarse-to-fine ``search`` against the full grid at 5 mm over
    the same region, on every simulated tag's grouped problem (``tagorder-grouped``'s, at
    its steps), and the default method's lean pair search (:mod:`.hologram.pairsearch`)
    against the full grid of its own pair image (``pairs_lean``).

    ``search``: the search's own peak; ``search_polished``: after ``tagorder-grouped``'s
    continuous refinement from it, against the same refinement from the full grid's peak.
    Same peak: within 1 cm in 3D, or a value at least the full grid's maximum (− 1e-4;
    on the flat ridge in height two points of equal value can be centimetres apart).
    """
    from tagorder.bench.aisle import write_aisle_bundle
    from tagorder.io import load_bundle
    from tagorder.localize import Context, get_method
    from tagorder.localize.holobase import tag_region
    from tagorder.localize.hologram import search
    from tagorder.localize.hologram.peak import _subgrid
    from tagorder.localize.hologram.point import refine_grouped
    from tagorder.pipeline import prepare, search_region
    from tagorder.sim import simulate

    loc = get_method("tagorder-grouped")
    lean = get_method("default")
    surveys = [simulate("mobitagbot-prevalent", seed=s) for s in range(1 if quick else 6)]
    surveys += [simulate("mobitagbot-low", seed=s) for s in range(0 if quick else 4)]
    surveys.append(load_bundle(write_aisle_bundle(tmp / "c2f-aisle", 40 if quick else 100,
                                                  reads_per_tag=500, seed=7)))
    rows: dict[str, list[list[float]]] = {"search": [], "search_polished": [],
                                          "pairs_lean": []}
    lean_full_work: list[float] = []
    lean_source: list[str] = []
    source: list[str] = []
    full_work, fine_work, times = [], [], []
    lean_aisle_stop = 10**9
    for b in surveys:
        kind = "aisle" if b.truth is not None and len(b.truth.epc) >= 40 else "mobitagbot"
        if kind == "aisle":
            lean_aisle_stop = len(lean_full_work) + (2 if quick else 10)
        work, _ = prepare(b)
        ctx = Context(work.survey, work.poses,
                      search_region(work.survey, work.poses, work.reads.antenna_xyz_m))
        for tag in list(work.reads.by_tag())[: 5 if quick else None]:
            va = loc.virtual_antennas(tag)
            prob = va.problem(Combine.GROUPED, loc.base_weights(va))
            region = tag_region(tag, ctx)
            full = Grid.regular(region, 0.005)
            img = image(prob, full, precision="float32").reshape(full.shape)
            idx = full.unravel(int(np.argmax(img)))
            ref, ref_value = _subgrid(img, full, idx), float(img[idx])
            t0 = time.perf_counter()
            pk = search(prob, region, coarse_step_m=loc.coarse_step_m,
                        fine_step_m=loc.fine_step_m)
            times.append(time.perf_counter() - t0)
            pol, pol_value, _ = refine_grouped(prob, pk.xyz_m, region)
            ref_pol, ref_pol_value, _ = refine_grouped(prob, ref, region)
            for name, got, v, want, want_v in (
                    ("search", pk.xyz_m, pk.value, ref, ref_value),
                    ("search_polished", pol, pol_value, ref_pol, ref_pol_value)):
                rows[name].append([float(np.linalg.norm(got - want)),
                                   abs(float(got[0] - want[0])), float(v) - want_v,
                                   pk.evaluations])
            # the pair kernel on a full 3D aisle grid takes ~40 s a tag: 10 are enough
            if kind != "aisle" or len(lean_full_work) < lean_aisle_stop:
                _, pprob, _ = lean._prepare(tag, ctx)
                pimg = image(pprob, full, precision="float32").reshape(full.shape)
                pidx = full.unravel(int(np.argmax(pimg)))
                pref, pref_value = _subgrid(pimg, full, pidx), float(pimg[pidx])
                ppk = lean._search(pprob, region)
                rows["pairs_lean"].append([float(np.linalg.norm(ppk.xyz_m - pref)),
                                           abs(float(ppk.xyz_m[0] - pref[0])),
                                           float(ppk.value) - pref_value, ppk.evaluations])
                lean_full_work.append(full.size * pprob.n_virtual)
                lean_source.append(kind)
            source.append(kind)
            full_work.append(full.size * prob.n_virtual)
            span = region[:, 1] - region[:, 0]
            fine_work.append(float(np.prod(np.floor(span / loc.fine_step_m + 1e-9) + 1))
                             * prob.n_virtual)
    out: dict[str, Any] = {"tags": len(full_work), "full_grid_step_m": 0.005,
                           "search_fine_step_m": loc.fine_step_m,
                           "same_peak": "within 1 cm in 3D, or a value at least the full "
                                        "grid's maximum - 1e-4 (a flat ridge in height)",
                           "seconds_per_tag": stats(times, 5)}
    for name, r in rows.items():
        src = np.array(lean_source if name == "pairs_lean" else source)
        a = np.array(r)
        same = (a[:, 0] <= 0.01) | (a[:, 2] >= -1e-4)
        out[name] = {
            "same_peak_fraction": round(float(same.mean()), 4),
            "same_peak_fraction_by_survey": {k: round(float(same[src == k].mean()), 4)
                                             for k in ("mobitagbot", "aisle")},
            "value_deficit_max": round(float(-a[:, 2].min()), 5),
            "within_1cm_3d_fraction": round(float((a[:, 0] <= 0.01).mean()), 4),
            "within_5mm_along_x_fraction": round(float((a[:, 1] <= 0.005).mean()), 4),
            "distance_median_mm": round(float(np.median(a[:, 0])) * 1e3, 3),
        }
    ev = np.array(rows["search"])[:, 3]
    out["evaluations_per_tag_median"] = float(np.median(ev))
    out["work_ratio_vs_5mm_grid"] = round(float(np.sum(full_work) / ev.sum()), 1)
    out["work_ratio_vs_2mm_grid"] = round(float(np.sum(fine_work) / ev.sum()), 1)
    lev = np.array(rows["pairs_lean"])[:, 3]
    out["pairs_lean"]["evaluations_per_tag_median"] = float(np.median(lev))
    out["pairs_lean"]["work_ratio_vs_5mm_grid"] = round(float(np.sum(lean_full_work)
                                                              / lev.sum()), 1)
    return out


# ------------------------------------------------------------------------ run
def targets(r: dict[str, Any]) -> dict[str, Any]:
    k, e, a = r["kernel"], r["end_to_end"], r.get("aisle")
    out = {
        "engine_vs_numpy_ge_20x": {"value": k["ratio"], "ok": k["ratio"] >= 20},
        "engine_evals_per_s_ge_5e8": {"value": k["kernel_evals_per_s"],
                                      "ok": k["kernel_evals_per_s"] >= 5e8},
        "preset_20_tags_le_0p5_s": {"value": e["seconds_including_load"]["median"],
                                    "ok": e["seconds_including_load"]["median"] <= 0.5},
        "whole_process_locate_le_0p6_s": {
            "value": e["whole_process_s"]["median"] if "whole_process_s" in e else None,
            "ok": "whole_process_s" in e and e["whole_process_s"]["median"] <= 0.6},
        "float32_peak_within_0p1_mm": {"value": r["float32"]["p99_mm"],
                                       "ok": r["float32"]["over_0p1_mm"]
                                       == r["float32"]["over_0p1_mm_on_flat_ridges"]},
        "coarse_to_fine_same_peak_ge_99pct_and_10x_less_work": {
            "value": [r["coarse_to_fine"]["search"]["same_peak_fraction"],
                      r["coarse_to_fine"]["work_ratio_vs_5mm_grid"]],
            "ok": r["coarse_to_fine"]["search"]["same_peak_fraction"] >= 0.99
            and r["coarse_to_fine"]["work_ratio_vs_5mm_grid"] >= 10},
        "pair_search_lean_same_peak_ge_99pct_and_10x_less_work": {
            "value": [r["coarse_to_fine"]["pairs_lean"]["same_peak_fraction"],
                      r["coarse_to_fine"]["pairs_lean"]["work_ratio_vs_5mm_grid"]],
            "ok": r["coarse_to_fine"]["pairs_lean"]["same_peak_fraction"] >= 0.99
            and r["coarse_to_fine"]["pairs_lean"]["work_ratio_vs_5mm_grid"] >= 10},
        "realtime_per_read_le_2_ms": {
            "value": {m: min(v["serial"]["median"], v["parallel"]["median"])
                      for m, v in r["realtime"]["plain"].items()},
            "ok": {m: min(v["serial"]["median"], v["parallel"]["median"]) <= 2.0
                   for m, v in r["realtime"]["plain"].items()}},
    }
    if a is not None:
        out["aisle_peak_memory_le_2_gb"] = {"value": a["stream"]["peak_rss_mb"],
                                            "ok": a["stream"]["peak_rss_mb"] <= 2048}
        out["aisle_ge_200_tags_per_s"] = {"value": a["stream"]["tags_per_s"],
                                          "ok": a["stream"]["tags_per_s"] >= 200}
        out["aisle_ge_500_tags_per_s"] = aisle_500(a)
        out["aisle_ge_5M_reads"] = {"value": a["n_reads"], "ok": a["n_reads"] >= 5_000_000}
    return out


def aisle_500(aisle: dict[str, Any]) -> dict[str, Any]:
    """Issue 12's target: the 10 000-tag, 5 M-read aisle at ≥ 500 tags/s, whole process,
    2 workers, within 2 GB, with ``default`` (from an ``aisle`` part of speed.json): the
    median of its repeated runs, the peak memory the largest of theirs."""
    st = aisle["stream"]
    ok = (st["tags_per_s"] >= 500 and st["peak_rss_mb"] <= 2048
          and aisle["n_reads"] >= 5_000_000 and st.get("method", "default") == "default")
    out = {"value": st["tags_per_s"], "peak_rss_mb": st["peak_rss_mb"], "ok": ok}
    if "repeats_tags_per_s" in st:
        out["repeats_tags_per_s"] = st["repeats_tags_per_s"]
    return out


def select_parts(only: list[str] | None) -> list[str]:
    """The parts to run, in :data:`PARTS` order: all, or those in ``only``.

    Raises
    ------
    ValueError
        ``only`` names a part there is not (the message lists the parts).
    """
    return select_groups(PARTS, only, key=str, what="parts")


def run(out_dir: Path, *, quick: bool = False, only: list[str] | None = None
        ) -> dict[str, Any]:
    """Run every part (or the parts in ``only``), write ``out_dir/speed.json`` and return
    the same dict.

    ``quick`` shrinks every part (a smoke test, minutes → seconds); the committed results
    are from a full run. With ``only``, the other parts and their targets are kept from
    the existing ``speed.json`` and the parts run are listed in ``reruns``. A part
    ``only`` names that there is not is a ValueError (:func:`select_parts`) before
    anything runs.
    """
    names = select_parts(only)
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    t0 = time.perf_counter()
    prev_p = out_dir / "speed.json"
    prev = json.loads(prev_p.read_text()) if only and prev_p.is_file() else {}
    r: dict[str, Any] = {"benchmark": "speed",
                         "command": COMMAND + (" --quick" if quick else ""),
                         "quick": quick, "machine_before": machine()}
    if prev:
        r = {**prev, "machine_before": prev.get("machine_before")}
    parts: list[tuple[str, Callable[[Path], Any]]] = [
        ("kernel", lambda tmp: bench_kernel(quick)),
        ("float32", lambda tmp: float32_study(40 if quick else 400)),
        ("end_to_end", lambda tmp: bench_end_to_end(tmp, quick)),
        ("growth", lambda tmp: bench_growth(tmp, quick)),
        ("coarse_to_fine", lambda tmp: bench_coarse_to_fine(tmp, quick)),
        ("realtime", lambda tmp: bench_realtime(quick)),
        ("aisle", lambda tmp: bench_aisle(tmp, quick)),
        ("distributed", lambda tmp: bench_distributed(tmp, quick)),
    ]
    assert [n for n, _ in parts] == list(PARTS)
    parts = [(n, f) for n, f in parts if n in names]
    with tempfile.TemporaryDirectory(prefix="tagorder-bench-speed-") as td:
        for name, fn in parts:
            print(f"[{time.perf_counter() - t0:7.1f} s] {name}", file=sys.stderr, flush=True)
            r[name] = fn(Path(td))
    r["targets"] = targets(r)
    if only:
        r.setdefault("reruns", []).append({
            "command": COMMAND + "".join(f" --only {n}" for n in only)
            + (" --quick" if quick else ""), "parts": list(only),
            "machine": machine(), "seconds": round(time.perf_counter() - t0, 1)})
    else:
        r["machine_after"] = machine()
        r["total_s"] = round(time.perf_counter() - t0, 1)
    (out_dir / "speed.json").write_text(json.dumps(r, indent=2) + "\n", encoding="utf-8")
    return r


def main(argv: list[str] | None = None) -> int:  # pragma: no cover
    args = list(sys.argv[1:] if argv is None else argv)
    quick = "--quick" in args
    args = [a for a in args if a != "--quick"]
    only: list[str] = []
    while "--only" in args:
        i = args.index("--only")
        if i + 1 >= len(args) or args[i + 1].startswith("-"):
            return int(out_dir_or_usage(["--only"], "speed", " [--quick] [--only PART ...]"))
        only.append(args[i + 1])
        del args[i:i + 2]
    out = out_dir_or_usage(args, "speed", f" [--quick] [--only PART ...]; parts: "
                           f"{', '.join(PARTS)}")
    if isinstance(out, int):
        return out
    try:
        select_parts(only or None)
    except ValueError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    r = run(out, quick=quick, only=only or None)
    print(json.dumps(r["targets"], indent=2))
    return 0


if __name__ == "__main__":  # pragma: no cover
    raise SystemExit(main())


__all__ = ["COMMAND", "PARTS", "kernel_grid", "kernel_problem", "run", "select_parts", "stats"]
