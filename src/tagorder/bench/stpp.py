"""``tagorder bench stpp``: STPP's evaluation (NSDI 2015, §4–5) reproduced on the simulator.

Settings (each ``seeds`` seeded scenes; all methods of a setting see the same scenes):

- **Table 1**: tag population 5–30, adjacent spacing drawn in [2, 10] cm, tag-moving
  (``stpp-conveyor``) and antenna-moving (``stpp-library``) cases; X order on one row of
  tags, Y order on three rows at different heights (distances from the antenna's path).
- **Fig. 12**: segment width ``w`` of segmented DTW vs ordering accuracy and time per tag
  (plain DTW and the paper's literal segment distance as extra rows).
- **Figs. 13–14**: fixed spacing 2–10 cm, both cases, X (one row) and Y (rows that far
  apart in height).
- **Fig. 17**: STPP vs G-RSSI vs OTrack, spacing 1–10 cm, both cases.
- **Table 2**: 1–3 books moved 2–10 places on the library shelf, detected by
  :func:`tagorder.order.find_misplaced` on STPP's order.
- **Table 3**: baggage on the belt at peak (5–20 cm apart) and off-peak (20–60 cm) spacing:
  STPP, OTrack, G-RSSI.
- **Latency**: ordering 100 tags on the belt (the localizer alone and the whole pipeline).
- **Stress** rows (not in the paper): the 'prevalent' and 'matched' multipath environments,
  16 hopping channels, the π ambiguity.
- **Home ground** (issue 9): ``stpp-home`` (20 books 8–12 cm apart at 1 m, two antennas at
  0.30 / 0.60 m, 16 channels, continuous motion, low multipath) at STPP's cart speed
  0.3 m/s, at the simulator's read rate and at 0.3 of it (``read_miss_prob`` 0.7); STPP
  beside ``mobitagbot-mf`` and ``default`` (since session 14), and STPP without the
  reference-profile steps and paper-literal (``tagoram-dah`` is left out to keep the run
  short). The robot's 5 cm/s is the slow test
  ``test_stpp_home_ground_20_seeds``.
- **π flips** (issue 9): ``stpp-home-pi`` (30 % of reads flipped by π) at both read rates,
  STPP, ``mobitagbot-mf`` and ``default`` with their π handling on (auto) and off, so that
  "π handling never does worse than none" can be read off one table.

Ordering accuracy is STPP's eq. 2: the fraction of tags whose rank is exactly right (±1
also given); tags a method could not place count as wrong. Y accuracy: the tags sorted by
``info['y_rank']`` are cut into groups the size of the true rows (nearest row first); a tag
counts when it lands in its own row's group.
"""

from __future__ import annotations

import json
import os
import platform
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from tagorder.bench._groups import merge_previous, select_groups
from tagorder.bench._pool import run_scenes

LIB, CONV = "stpp-library", "stpp-conveyor"
CASES = {"tag-moving": CONV, "antenna-moving": LIB}
ROWS_Z = {CONV: (0.35, 0.50, 0.65), LIB: (0.45, 0.60, 0.75)}
"""Heights of the three rows of the Y experiments (antenna at 0.25 m / 0.30 m)."""
WINDOWS = (1, 2, 3, 4, 5, 6, 8, 10)

PAPER: dict[str, Any] = {
    "table1": {
        "tag-moving X": [0.963, 0.954, 0.952, 0.937, 0.906, 0.884],
        "tag-moving Y": [0.917, 0.903, 0.878, 0.874, 0.863, 0.856],
        "antenna-moving X": [0.873, 0.865, 0.861, 0.852, 0.841, 0.813],
        "antenna-moving Y": [0.809, 0.806, 0.798, 0.779, 0.765, 0.754],
    },
    "fig12": "~98 % at w = 3, slightly lower at w = 5, sharp drop for w > 5; w = 5 chosen",
    "fig13": {"2 cm": {"X": 0.42, "Y": 0.23}, "10 cm": {"X": 0.92, "Y": 0.88}},
    "fig14": "antenna-moving: accuracy stays high for spacing above 8 cm",
    "fig17": {"STPP": "> 88", "OTrack": "< 50", "G-RSSI": "< 25"},
    "table2": {1: 0.98, 2: 0.97, 3: 0.98},
    "table3": {"7:00-9:00 (peak, < 20 cm)": {"stpp": 0.97, "otrack": 0.88, "grssi": 0.59},
               "13:00-15:00 (off-peak)": {"stpp": 0.97, "otrack": 0.95, "grssi": 0.72},
               "19:00-21:00 (peak, < 20 cm)": {"stpp": 0.96, "otrack": 0.88, "grssi": 0.51}},
    "latency_s": 1.473,
    "headline": {"library": "STPP 84 % (§5.1, 90 books 3–8 cm)",
                 "belt": "STPP 92 % X at 10 cm (Fig. 13); 95–97 % baggage (Table 3)"},
}


@dataclass
class Setting:
    name: str
    group: str
    preset: str
    overrides: dict[str, Any] = field(default_factory=dict)
    variants: dict[str, tuple[str, dict[str, Any]]] = field(
        default_factory=lambda: {"stpp": ("stpp", {})})
    metric: str = "x"  # "x", "y" or "misplaced"
    param: Any = None


def _spacing(lo: float, hi: float) -> dict[str, float]:
    return {"spacing_min_m": lo, "spacing_max_m": hi}


def _three(name: str) -> dict[str, tuple[str, dict[str, Any]]]:
    return {"stpp": ("stpp", {}), "otrack": ("otrack", {}), "grssi": ("grssi", {})}


HOME, HOME_PI = "stpp-home", "stpp-home-pi"
HOLOGRAMS = ("mobitagbot-mf", "default", "tagoram-dah")


def _home_variants() -> dict[str, tuple[str, dict[str, Any]]]:
    v: dict[str, tuple[str, dict[str, Any]]] = {
        "stpp": ("stpp", {}),
        "stpp without reference steps": ("stpp", {"scan": False, "verify": 0.0,
                                                  "refine_channels": 0}),
        "stpp paper-literal": ("stpp", {"seg_weight": "min", "seg_distance": "gap",
                                        "circular": False, "candidates": 1,
                                        "refine_below": 0.0, "scan": False, "verify": 0.0,
                                        "refine_channels": 0}),
    }
    v.update({m: (m, {}) for m in HOLOGRAMS[:2]})
    return v


def _pi_variants() -> dict[str, tuple[str, dict[str, Any]]]:
    v: dict[str, tuple[str, dict[str, Any]]] = {
        "stpp": ("stpp", {}), "stpp π off": ("stpp", {"half_wave": False})}
    for m in HOLOGRAMS[:2]:
        v[m] = (m, {})
        v[f"{m} π off"] = (m, {"pi_ambiguity": False})
    return v


def home_settings(quick: bool = False) -> list[Setting]:
    """STPP's home ground and the π-flip settings (groups ``home`` and ``pi``)."""
    fast, sparse = {"speed_m_s": 0.3}, {"speed_m_s": 0.3, "read_miss_prob": 0.7}
    if quick:
        return [Setting("home 0.3 m/s, read rate x0.3", "home", HOME, sparse,
                        {"stpp": ("stpp", {})}, param="sparse")]
    return [
        Setting("home: cart 0.3 m/s", "home", HOME, fast, _home_variants(), param="cart"),
        Setting("home: cart 0.3 m/s, read rate x0.3", "home", HOME, sparse, _home_variants(),
                param="sparse"),
        Setting("home π 30 %: cart 0.3 m/s", "pi", HOME_PI, fast, _pi_variants(),
                param="home-pi"),
        Setting("home π 30 %: cart 0.3 m/s, read rate x0.3", "pi", HOME_PI, sparse,
                _pi_variants(), param="home-pi-sparse"),
    ]


def settings(quick: bool = False) -> list[Setting]:
    """Every setting of the benchmark (``quick``: a few small ones, for a test)."""
    out: list[Setting] = [
        Setting("library shelf: 30 books 3-8 cm, cart 0.3 m/s ±20 %", "headline", LIB, {},
                _three("headline"), param="library"),
        Setting("belt: 12 tags 10 cm apart, 0.3 m/s", "headline", CONV, {},
                _three("headline"), param="belt"),
    ]
    if quick:
        out = out[:1]
    pops = (10,) if quick else (5, 10, 15, 20, 25, 30)
    for case, preset in CASES.items():
        for n in pops:
            out.append(Setting(f"{case} n={n} X", "table1", preset,
                               {"n_tags": n, **_spacing(0.02, 0.10)}, metric="x",
                               param=(case, "X", n)))
            if not quick:
                out.append(Setting(f"{case} n={n} Y", "table1", preset,
                                   {"n_tags": n, **_spacing(0.02, 0.10),
                                    "shelf_levels_z_m": ROWS_Z[preset]}, metric="y",
                                   param=(case, "Y", n)))
    wins = (3, 5) if quick else WINDOWS
    # the window sweep measures DTW itself: the reference-profile steps (issue 9) are off
    # in every row but the default's
    dtw = {"scan": False, "verify": 0.0, "refine_channels": 0}
    variants = {f"w={w}": ("stpp", {"window": w, "refine_below": 0.0, **dtw}) for w in wins}
    variants["w=5 (default: refinement on)"] = ("stpp", {})
    if not quick:
        variants["plain DTW"] = ("stpp", {"window": None, **dtw})
        variants["w=5 paper-literal"] = ("stpp", {"seg_weight": "min", "seg_distance": "gap",
                                                  "circular": False, "candidates": 1,
                                                  "refine_below": 0.0, **dtw})
        variants["w=5 one candidate, no refinement"] = ("stpp", {"candidates": 1,
                                                                  "refine_below": 0.0, **dtw})
        variants["w=5 no refinement"] = ("stpp", {"refine_below": 0.0, **dtw})
        variants["w=5 DTW refinement, no reference steps"] = ("stpp", dtw)
    for case, preset in (CASES.items() if not quick else [("antenna-moving", LIB)]):
        ov = {} if preset == LIB else {"n_tags": 20, **_spacing(0.02, 0.10)}
        out.append(Setting(f"{case} window sweep", "fig12", preset, ov, dict(variants),
                           param=case))
    if not quick:
        for case, preset in CASES.items():
            grp = "fig13" if case == "tag-moving" else "fig14"
            for s in (0.02, 0.04, 0.06, 0.08, 0.10):
                out.append(Setting(f"{case} {100 * s:.0f} cm X", grp, preset,
                                   {"n_tags": 20, **_spacing(s, s)}, metric="x",
                                   param=(case, "X", s)))
                z0 = ROWS_Z[preset][0]
                out.append(Setting(f"{case} {100 * s:.0f} cm Y", grp, preset,
                                   {"n_tags": 21, **_spacing(s, s),
                                    "shelf_levels_z_m": (z0, z0 + s, z0 + 2 * s)},
                                   metric="y", param=(case, "Y", s)))
    for case, preset in (CASES.items() if not quick else [("tag-moving", CONV)]):
        out.append(Setting(f"{case} 1-10 cm", "fig17", preset,
                           {"n_tags": 20, **_spacing(0.01, 0.10)}, _three("fig17"),
                           param=case))
    for k in ((1,) if quick else (1, 2, 3)):
        out.append(Setting(f"{k} misplaced", "table2", LIB, {"n_misplaced": k},
                           metric="misplaced", param=k))
    if not quick:
        for period, sp in (("7:00-9:00 (peak, < 20 cm)", (0.05, 0.20)),
                           ("13:00-15:00 (off-peak)", (0.20, 0.60)),
                           ("19:00-21:00 (peak, < 20 cm)", (0.03, 0.20))):
            out.append(Setting(period, "table3", CONV, {"n_tags": 20, **_spacing(*sp)},
                               _three("table3"), param=period))
        stress = [("library prevalent", LIB, {"environment": "prevalent"}),
                  ("library matched", LIB, {"environment": "matched"}),
                  ("belt prevalent", CONV, {"environment": "prevalent", "n_tags": 20,
                                            **_spacing(0.02, 0.10)}),
                  ("library 16 hopping channels", LIB, {"frequencies_hz": None,
                                                        "channel_plan": "china"}),
                  ("library pi ambiguity", LIB, {"pi_ambiguity": True})]
        for name, preset, ov in stress:
            out.append(Setting(name, "stress", preset, ov, _three("stress"), param=name))
    return out + home_settings(quick)


# --------------------------------------------------------------------------- scoring
def x_hits(ranked: list[Any], truth: Any) -> tuple[int, int, int]:
    """(exact, within ±1, n) of ranked estimates against the true order along +x."""
    xs = {str(e): float(p[0]) for e, p in zip(truth.epc, truth.xyz_m, strict=True)}
    true_order = sorted(xs, key=lambda e: (xs[e], e))
    t_idx = {e: i for i, e in enumerate(true_order)}
    placed = [e.epc for e in ranked if e.epc in t_idx]
    common = sorted(placed, key=lambda e: t_idx[e])
    c_idx = {e: i for i, e in enumerate(common)}
    d = np.array([abs(c_idx[e] - i) for i, e in enumerate(placed)], dtype=int)
    return int((d == 0).sum()), int((d <= 1).sum()), len(xs)


def y_hits(estimates: list[Any], bundle: Any, antenna_yz: np.ndarray) -> tuple[int, int]:
    """(hits, n): rows are the catalogue's shelves, ordered by distance from the antenna's
    path; the tags sorted by ``y_rank`` are cut into groups of the rows' sizes."""
    cat = bundle.catalog
    row_of = {str(e): str(s) for e, s in zip(cat.epc, cat.shelf, strict=True)}
    pos = {str(e): p for e, p in zip(bundle.truth.epc, bundle.truth.xyz_m, strict=True)}
    dist: dict[str, list[float]] = {}
    for e, r in row_of.items():
        p = pos[e]
        dist.setdefault(r, []).append(float(np.hypot(p[1] - antenna_yz[0], p[2] - antenna_yz[1])))
    rows = sorted(dist, key=lambda r: np.mean(dist[r]))
    rank_of_row = {r: i for i, r in enumerate(rows)}
    est = sorted((e for e in estimates if "y_rank" in e.info and e.epc in row_of),
                 key=lambda e: e.info["y_rank"])
    sizes = np.bincount([rank_of_row[row_of[e.epc]] for e in est], minlength=len(rows))
    bounds = np.cumsum(sizes)
    hits = sum(int(np.searchsorted(bounds, i, side="right")) == rank_of_row[row_of[e.epc]]
               for i, e in enumerate(est))
    return int(hits), len(row_of)


def misplaced_hits(ranked: list[Any], bundle: Any) -> dict[str, int]:
    """Per-book detection of the truly moved books with :func:`find_misplaced` on the
    measured order, shelf by shelf."""
    from tagorder.order import find_misplaced

    cat = bundle.catalog
    found: set[str] = set()
    for shelf in cat.shelves():
        expected = cat.expected_order(shelf)
        eset = set(expected)
        measured = [e for e in ranked if e.epc in eset]
        found |= set(find_misplaced([e.epc for e in measured], expected,
                                    [e.confidence for e in measured]))
    real = set(bundle.truth.misplaced)
    return {"tp": len(found & real), "fp": len(found - real), "fn": len(real - found),
            "exact_scene": int(found == real)}


# --------------------------------------------------------------------------- one scene
def run_scene(setting: Setting, seed: int) -> dict[str, Any]:
    """Simulate one scene, run every variant of the setting on it, score each."""
    from tagorder import sim
    from tagorder.localize import Context, get_method
    from tagorder.order import assign_ranks
    from tagorder.pipeline import prepare, search_region

    bundle = sim.simulate(setting.preset, seed=seed, **setting.overrides)
    work, _ = prepare(bundle)
    xyz = work.reads.antenna_xyz_m
    tags = list(work.reads.by_tag())
    ctx = Context(work.survey, work.poses, search_region(work.survey, work.poses, xyz),
                  n_tags=len(tags))
    antenna_yz = np.median(xyz[:, 1:3], axis=0)
    out: dict[str, Any] = {}
    for vname, (method, opts) in setting.variants.items():
        loc = get_method(method, **opts)
        t0 = time.perf_counter()
        est, unplaced = loc.locate(tags, ctx)
        dt = time.perf_counter() - t0
        ranked = assign_ranks(est)
        r: dict[str, Any] = {"time_s": dt, "n_tags": len(tags), "unplaced": len(unplaced)}
        if setting.metric == "x" or setting.group in ("fig12", "fig17", "table3", "stress",
                                                      "headline", "home", "pi"):
            r["exact"], r["within1"], r["n"] = x_hits(ranked, bundle.truth)
        if setting.preset == CONV and setting.metric != "y":
            # belt frame, exact poses: order_key (path at the nadir / peak) estimates x
            xs = {str(e): float(p[0]) for e, p in zip(bundle.truth.epc, bundle.truth.xyz_m,
                                                      strict=True)}
            r["x_err"] = [abs(e.order_key - xs[e.epc]) for e in ranked if e.epc in xs]
        if setting.metric == "y":
            r["y_hits"], r["n"] = y_hits(ranked, bundle, antenna_yz)
        if setting.metric == "misplaced":
            r["exact"], r["within1"], r["n"] = x_hits(ranked, bundle.truth)
            r.update(misplaced_hits(ranked, bundle))
        out[vname] = r
    return out


def aggregate(scenes: list[dict[str, Any]], variants: list[str]) -> dict[str, Any]:
    agg: dict[str, Any] = {}
    for v in variants:
        rows = [s[v] for s in scenes]
        n = sum(r.get("n", 0) for r in rows)
        tags = sum(r["n_tags"] for r in rows)
        a: dict[str, Any] = {"scenes": len(rows), "tags": n,
                             "ms_per_tag": 1e3 * sum(r["time_s"] for r in rows) / max(tags, 1),
                             "unplaced": sum(r["unplaced"] for r in rows)}
        if "exact" in rows[0]:
            a["exact"] = sum(r["exact"] for r in rows) / n
            a["within1"] = sum(r["within1"] for r in rows) / n
            per = [r["exact"] / r["n"] for r in rows]
            a["exact_scene_min"] = float(np.min(per))
            a["exact_scene_median"] = float(np.median(per))
        if "x_err" in rows[0]:
            xe = np.concatenate([r["x_err"] for r in rows])
            a["x_err_median_cm"] = float(100 * np.median(xe)) if len(xe) else None
            a["x_err_p90_cm"] = float(100 * np.percentile(xe, 90)) if len(xe) else None
        if "y_hits" in rows[0]:
            a["y"] = sum(r["y_hits"] for r in rows) / n
        if "tp" in rows[0]:
            tp, fp, fn = (sum(r[k] for r in rows) for k in ("tp", "fp", "fn"))
            a["detection_rate"] = tp / (tp + fn) if tp + fn else None
            a["precision"] = tp / (tp + fp) if tp + fp else None
            a["scene_success"] = sum(r["exact_scene"] for r in rows) / len(rows)
        agg[v] = a
    return agg


# --------------------------------------------------------------------------- latency
def latency(n_tags: int = 100, seeds: int = 5, repeats: int = 5) -> dict[str, Any]:
    """Ordering latency for ``n_tags`` tags on the belt (10–30 cm apart), in this process:
    the localizer alone (after a warm-up) and the whole :func:`locate_bundle`."""
    from tagorder import sim
    from tagorder.localize import Context, get_method
    from tagorder.pipeline import locate_bundle, prepare, search_region

    res: dict[str, Any] = {"n_tags": n_tags, "scenes": seeds, "repeats": repeats}
    for method in ("stpp", "otrack", "grssi"):
        loc_t: list[float] = []
        pipe_t: list[float] = []
        reads = []
        for seed in range(seeds):
            b = sim.simulate(CONV, seed=1000 + seed, n_tags=n_tags, **_spacing(0.10, 0.30))
            work, _ = prepare(b)
            xyz = work.reads.antenna_xyz_m
            tags = list(work.reads.by_tag())
            ctx = Context(work.survey, work.poses,
                          search_region(work.survey, work.poses, xyz), n_tags=len(tags))
            loc = get_method(method)
            loc.locate(tags, ctx)  # warm-up (compilation is cached on disk)
            for _ in range(repeats):
                t0 = time.perf_counter()
                loc.locate(tags, ctx)
                loc_t.append(time.perf_counter() - t0)
                t0 = time.perf_counter()
                locate_bundle(b, method)
                pipe_t.append(time.perf_counter() - t0)
            reads.append(len(b.reads))
        res[method] = {"localizer_median_s": float(np.median(loc_t)),
                       "localizer_min_s": float(np.min(loc_t)),
                       "pipeline_median_s": float(np.median(pipe_t)),
                       "pipeline_min_s": float(np.min(pipe_t)),
                       "reads_per_scene": int(np.median(reads))}
    return res


def dtw_kernel_timing(windows: tuple[int | None, ...] = (None, *WINDOWS), seeds: int = 3,
                      repeats: int = 3) -> dict[str, Any]:
    """Fig. 12's cost side without the per-tag overheads: the V-zone matching alone
    (:func:`~tagorder.localize.stpp.core.vzone_candidates`, all trial offsets) per tag, and
    the DTW cells (reference × measured elements, summed over offsets) it fills."""
    from tagorder import sim
    from tagorder.localize import Context
    from tagorder.localize.dtw import segment_profile
    from tagorder.localize.stpp import STPP, phase_profiles
    from tagorder.localize.stpp.core import vzone_candidates
    from tagorder.pipeline import prepare, search_region

    out: dict[str, Any] = {}
    scenes = []
    for seed in range(seeds):
        work, _ = prepare(sim.simulate(LIB, seed=seed))
        xyz = work.reads.antenna_xyz_m
        ctx = Context(work.survey, work.poses, search_region(work.survey, work.poses, xyz))
        profs = {t.epc: phase_profiles(t) for t in work.reads.by_tag()}
        scenes.append((ctx, profs))
    for w in windows:
        per_tag: list[float] = []
        cells = 0
        n = 0
        for ctx, profs in scenes:
            m = STPP(window=w)
            m._half = False
            ref = m._references(profs, ctx)[1]
            flat = [p[0] for p in profs.values()]
            for p in flat:  # warm-up and cell count
                vzone_candidates(p, ref)
                nq = len(segment_profile(p.time_s, p.phase_rad, w)) if w else len(p)
                nr = (ref.packed.start[-1] if ref.packed is not None
                      else ref.phases.size)
                cells += int(nr) * nq
                n += 1
            best = np.inf
            for _ in range(repeats):
                t0 = time.perf_counter()
                for p in flat:
                    vzone_candidates(p, ref)
                best = min(best, time.perf_counter() - t0)
            per_tag.append(best / len(flat))
        out["plain DTW" if w is None else f"w={w}"] = {
            "us_per_tag": 1e6 * float(np.median(per_tag)), "cells_per_tag": cells / max(n, 1)}
    return out


# --------------------------------------------------------------------------- run
def run(out_dir: Path, *, seeds: int = 20, quick: bool = False, workers: int | None = None,
        progress: bool = True, only: list[str] | None = None) -> dict[str, Any]:
    """Run the benchmark; write ``stpp.json`` and ``stpp.md`` to ``out_dir``.

    ``quick``: 3 seeds and a handful of settings (for a test). ``only``: run just these
    groups (and no latency / kernel timing) and replace them in an existing ``stpp.json``;
    the report lists the commands that produced it.
    """
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    if quick:
        seeds = min(seeds, 3)
        workers = 1
    sets = settings(quick)
    sets = select_groups(sets, only)
    jobs = [(s, seed) for s in sets for seed in range(seeds)]
    workers = workers or min(2, os.cpu_count() or 1)
    t0 = time.perf_counter()
    load0 = os.getloadavg()[0]
    results: dict[str, list[dict[str, Any]]] = {s.name: [] for s in sets}
    for (s, _), res in zip(jobs, run_scenes(run_scene, jobs, workers=workers,
                                             progress_every=100 if progress else 0),
                           strict=True):
        results[s.name].append(res)
    lat = kern = None
    if not only:
        lat = latency(n_tags=100, seeds=1 if quick else 5, repeats=2 if quick else 5)
        kern = dtw_kernel_timing((None, 5) if quick else (None, *WINDOWS),
                                 seeds=1 if quick else 3)
    command = (f"tagorder bench stpp --seeds {seeds}" + (" --quick" if quick else "")
               + "".join(f" --only {g}" for g in only or []))
    report = {
        "command": command,
        "seeds_per_setting": seeds,
        "wall_s": round(time.perf_counter() - t0, 1),
        "python": platform.python_version(),
        "machine": (f"{platform.machine()}, {os.cpu_count()} CPUs, load average "
                    f"{load0:.1f} at the start and {os.getloadavg()[0]:.1f} at the end (timings "
                    "scale with it)"),
        "paper": PAPER,
        "settings": [{"name": s.name, "group": s.group, "preset": s.preset,
                      "overrides": {k: v for k, v in s.overrides.items()},
                      "metric": s.metric, "param": s.param,
                      "results": aggregate(results[s.name], list(s.variants))}
                     for s in sets],
        "latency": lat,
        "fig12_kernel": kern,
    }
    if only:
        report = merge_previous(report, out_dir / "stpp.json",
                                command=f"{command} ({report['wall_s']} s wall)",
                                keep=("command", "wall_s", "latency", "fig12_kernel",
                                      "seeds_per_setting", "machine", "python"))
    (out_dir / "stpp.json").write_text(json.dumps(report, indent=1, default=str))
    (out_dir / "stpp.md").write_text(markdown(report))
    return report


# --------------------------------------------------------------------------- markdown
def _p(v: float | None) -> str:
    return "–" if v is None else f"{100 * v:.1f}"


def _find(report: dict[str, Any], group: str) -> list[dict[str, Any]]:
    return [s for s in report["settings"] if s["group"] == group]


def markdown(report: dict[str, Any]) -> str:
    """The tables of ``report`` with the paper's numbers beside ours (percent)."""
    P = report["paper"]
    L = ["# STPP benchmark (NSDI 2015, §4–5, on the simulator)\n",
         f"`{report['command']}`: {report['seeds_per_setting']} seeded scenes per setting, "
         f"{report['wall_s']} s wall, Python {report['python']}, {report['machine']}.\n",
         "Ordering accuracy (STPP eq. 2): % of tags whose rank is exactly right; ±1 in "
         "brackets where given. Cells read `ours (paper)`.\n"]
    head = _find(report, "headline")
    if head:
        L += _method_table(head, "headline", "Headline: the two presets", P)
    t1 = _find(report, "table1")
    if t1:
        L += ["## Table 1: tag population vs ordering accuracy (spacing 2–10 cm)\n"]
        pops = sorted({s["param"][2] for s in t1})
        L.append("| case | axis | " + " | ".join(f"n={n}" for n in pops) + " |")
        L.append("|---|---|" + "---|" * len(pops))
        for case in CASES:
            for axis in ("X", "Y"):
                cells = []
                for n in pops:
                    s = next((s for s in t1 if s["param"] == [case, axis, n]
                              or s["param"] == (case, axis, n)), None)
                    if s is None:
                        cells.append("–")
                        continue
                    r = s["results"]["stpp"]
                    ours = r.get("exact") if axis == "X" else r.get("y")
                    paper = P["table1"][f"{case} {axis}"]
                    k = [5, 10, 15, 20, 25, 30].index(n) if n in (5, 10, 15, 20, 25, 30) else None
                    cells.append(f"{_p(ours)} ({_p(paper[k]) if k is not None else '–'})")
                if any(c != "–" for c in cells):
                    L.append(f"| {case} | {axis} | " + " | ".join(cells) + " |")
        L.append("\nX: one row of tags; Y: three rows at different heights, scored as the "
                 "share of tags placed in their own row.\n")
    f12 = _find(report, "fig12")
    if f12:
        L += [f"## Fig. 12: segment width w vs accuracy and time\n\nPaper: {P['fig12']}.\n"]
        L.append("| variant | " + " | ".join(f"{s['param']} exact (±1) | ms/tag" for s in f12)
                 + " |")
        L.append("|---|" + "---|---|" * len(f12))
        for v in f12[0]["results"]:
            cells = []
            for s in f12:
                r = s["results"][v]
                cells.append(f"{_p(r['exact'])} ({_p(r['within1'])}) | {r['ms_per_tag']:.3f}")
            L.append(f"| {v} | " + " | ".join(cells) + " |")
        L.append("\nms/tag: the localizer's wall time over all tags of a scene (one process "
                 "per core, the machine shared).\n")
    kern = report.get("fig12_kernel")
    if kern:
        L += ["V-zone matching alone (all trial offsets), library scenes, one process:\n",
              "| variant | µs per tag | DTW cells per tag |", "|---|---|---|"]
        for v, r in kern.items():
            L.append(f"| {v} | {r['us_per_tag']:.0f} | {r['cells_per_tag']:.0f} |")
        L.append("")
    for grp, title in (("fig13", "Fig. 13: tag-moving case, spacing"),
                       ("fig14", "Fig. 14: antenna-moving case, spacing")):
        rows = _find(report, grp)
        if not rows:
            continue
        L += [f"## {title}\n"]
        sp = sorted({s["param"][2] for s in rows})
        L.append("| axis | " + " | ".join(f"{100 * v:.0f} cm" for v in sp) + " |")
        L.append("|---|" + "---|" * len(sp))
        for axis in ("X", "Y"):
            cells = []
            for v in sp:
                s = next(s for s in rows if s["param"][1] == axis and s["param"][2] == v)
                r = s["results"]["stpp"]
                cells.append(_p(r.get("exact") if axis == "X" else r.get("y")))
            L.append(f"| {axis} | " + " | ".join(cells) + " |")
        paper = P[grp]
        if isinstance(paper, dict):
            paper = "; ".join(f"{k}: X {_p(v['X'])}, Y {_p(v['Y'])}" for k, v in paper.items())
        L.append(f"\nPaper: {paper}. Y: three rows whose heights differ by the spacing.\n")
    rows = _find(report, "fig17")
    if rows:
        L += _method_table(rows, "fig17", "Fig. 17: STPP vs OTrack vs G-RSSI (spacing 1–10 cm)",
                           P)
    _table2_and_latency(report, L)
    for grp, title in (("table3", "Table 3: baggage on the belt"),
                       ("stress", "Stress (not in the paper)")):
        rows = _find(report, grp)
        if rows:
            L += _method_table(rows, grp, title, P)
    for grp, title in (("home", "STPP's home ground (issue 9)"),
                       ("pi", "π flips on 30 % of reads: π handling on (auto) and off")):
        rows = _find(report, grp)
        if rows:
            L += _variant_table(rows, title)
    if "commands" in report:
        L.append("Groups rerun since the full run: " + "; ".join(
            f"`{c}`" for c in report["commands"][1:]) + "\n")
    return "\n".join(L) + "\n"


def _variant_table(rows: list[dict[str, Any]], title: str) -> list[str]:
    """Variants down, settings across: exact (±1) and the worst scene's exact, in %."""
    names = list(dict.fromkeys(v for s in rows for v in s["results"]))
    L = [f"## {title}\n", "Cells: exact (±1) / worst scene's exact, % of tags, "
         f"{rows[0]['results'][names[0]]['scenes']} scenes per setting.\n",
         "| variant | " + " | ".join(s["name"] for s in rows) + " |",
         "|---|" + "---|" * len(rows)]
    for v in names:
        cells = []
        for s in rows:
            r = s["results"].get(v)
            cells.append("–" if r is None else f"{_p(r['exact'])} ({_p(r['within1'])}) / "
                         f"{_p(r['exact_scene_min'])}")
        L.append(f"| {v} | " + " | ".join(cells) + " |")
    L.append("")
    return L


def _method_table(rows: list[dict[str, Any]], grp: str, title: str,
                  P: dict[str, Any]) -> list[str]:
    L = [f"## {title}\n", "| setting | STPP | OTrack | G-RSSI | paper (STPP / OTrack / "
         "G-RSSI) | belt x error median / p90, cm (STPP / OTrack / G-RSSI) |",
         "|---|---|---|---|---|---|"]
    for s in rows:
        r = s["results"]
        cells = [f"{_p(r[m]['exact'])} ({_p(r[m]['within1'])})"
                 for m in ("stpp", "otrack", "grssi")]
        if grp == "table3":
            pp = P["table3"][s["param"]]
            paper = f"{_p(pp['stpp'])} / {_p(pp['otrack'])} / {_p(pp['grssi'])}"
        elif grp == "fig17":
            paper = " / ".join(P["fig17"].values())
        elif grp == "headline":
            paper = P["headline"][s["param"]]
        else:
            paper = "–"
        err = "–"
        if r["stpp"].get("x_err_median_cm") is not None:
            err = " / ".join(f"{r[m]['x_err_median_cm']:.1f}/{r[m]['x_err_p90_cm']:.1f}"
                             for m in ("stpp", "otrack", "grssi"))
        L.append(f"| {s['name']} | " + " | ".join(cells) + f" | {paper} | {err} |")
    L.append("")
    return L


def _table2_and_latency(report: dict[str, Any], L: list[str]) -> None:
    P = report["paper"]
    t2 = _find(report, "table2")
    if t2:
        L += ["## Table 2: misplaced books (moved 2–10 places; `find_misplaced` on STPP's "
              "order)\n", "| books moved | detection rate | precision | scenes all found, "
              "none wrong | X exact | paper |", "|---|---|---|---|---|---|"]
        for s in t2:
            r = s["results"]["stpp"]
            paper = P["table2"].get(s["param"], P["table2"].get(str(s["param"])))
            L.append(f"| {s['param']} | {_p(r['detection_rate'])} | {_p(r['precision'])} | "
                     f"{_p(r['scene_success'])} | {_p(r['exact'])} | {_p(paper)} |")
        L.append("")
    lat = report.get("latency")
    if lat:
        L += [f"## Ordering latency, {lat['n_tags']} tags on the belt\n",
              f"Paper: STPP {P['latency_s']} s (Java, Celeron G530). Target here ≤ 50 ms.\n",
              "| method | localizer median | localizer min | whole pipeline median | reads |",
              "|---|---|---|---|---|"]
        for m in ("stpp", "otrack", "grssi"):
            r = lat[m]
            L.append(f"| {m} | {1e3 * r['localizer_median_s']:.1f} ms | "
                     f"{1e3 * r['localizer_min_s']:.1f} ms | "
                     f"{1e3 * r['pipeline_median_s']:.1f} ms | {r['reads_per_scene']} |")
        L.append("")


if __name__ == "__main__":  # pragma: no cover
    from tagorder.bench._argv import out_dir_or_usage

    out = out_dir_or_usage(sys.argv[1:], "stpp")
    if isinstance(out, int):
        raise SystemExit(out)
    run(out)
