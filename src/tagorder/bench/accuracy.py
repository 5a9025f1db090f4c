"""``tagorder bench accuracy``: MobiTagbot's evaluation (§6, Tables 2–6, Figs. 12–22)
reproduced on the simulator for every hologram method, with the paper's numbers beside.

Each table setting runs ``seeds`` seeded scenes, each sweep point half as many, each
``targets`` setting its own number (:attr:`Setting.scenes`); every method sees the same
scenes. Metrics are
pooled over the scenes' tags: exact and ±1 ordering accuracy, along-shelf error median and
90th percentile, misplaced-item precision and recall (pooled TP/FP/FN).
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
from tagorder.score import pool_reliability, reliability

METHODS = ["tagoram-dah", "mobitagbot-mf", "mobitagbot", "adarf-l1", "tagorder-grouped", "default"]
DEFAULT_ENVIRONMENT = "matched"
"""The room of the ``matched`` group and of every sweep: the one whose phase-error
statistics match the real recordings (``tagorder bench realism``, tagorder.sim.room)."""
EXTRA = {"mobitagbot-weight": ("mobitagbot", {"suppression": "weight"}),
         "tagoram-dah-first": ("tagoram-dah", {"reference": "first"}),
         "default-short": ("default", {"baseline": "short"})}

TARGETS = "targets"
"""The group of settings that run a fixed number of scenes (:attr:`Setting.scenes`)."""


PAPER = {
    "matched": "the room matched to the real recordings (bench/results/realism.md); paper "
               "rooms for comparison: MobiTagbot Table 2/3 exact 84–88 % (prevalent)",
    "baseline": "tagorder's adaptive baseline (session 9): default against its short pairs "
                "alone (default-short) where MobiTagbot's continuous reader meets closer "
                "spacing or more white noise than the paper's rooms",
    "prevalent-1m": "MobiTagbot Table 2/3 (prevalent, 1 m): exact MobiTagbot 84–88 %, Tagoram "
                    "66–74 %, STPP 38–52 %; ±1 MobiTagbot 98–100 %, Tagoram 88–92 %; Fig. 12 "
                    "error median/p90 MobiTagbot 3.4/4.8 cm, Tagoram 5.6/6.8, STPP 8.6/11.2",
    "low-1m": "Table 4/5 (low, 1 m): exact MobiTagbot 86–90 %, Tagoram 82–86 %, STPP 42–54 %; "
              "±1 MobiTagbot 100 %, Tagoram 90–94 %; Fig. 15 median/p90 MobiTagbot 2.8/3.3 "
              "cm, Tagoram 3.8/4.2, STPP 7.4/8.8",
    "suppression": "Table 6 (±1, 3 cm spacing): without suppression 88–92 %, with 98–100 %; "
                   "Fig. 19 median/p90 4.3/6.4 cm without, 2.9/4.1 cm with",
    TARGETS: "issue 9's misplaced targets, default on 100 shelves each (seeds 0-99): "
               "clean 1-3 cm shelves, at most one false alarm per 20 (FA / 5); 1-3 "
               "misplaced books a shelf, 3-6 cm apart, precision >= 99 %, recall >= 90 %",
    "distance": "Figs. 13/16: error grows with distance for all; MobiTagbot flattest",
    "channels": "Fig. 20: error falls with channels, flat beyond ~10",
    "spacing": "Fig. 22: flat above 3 cm, degrades at 1 and 0.5 cm (coupling)",
    "read-rate": "Figs. 14/17: STPP degrades sharply at low read rate, holograms less so",
}


@dataclass
class Setting:
    name: str
    group: str
    preset: str
    overrides: dict[str, Any] = field(default_factory=dict)
    methods: list[str] = field(default_factory=lambda: list(METHODS))
    sweep: bool = False
    """Sweeps (the figures) run half the seeds of the headline settings (the tables)."""
    scenes: int | None = None
    """This many scenes (seeds 0, 1, …) whatever ``--seeds``: the ``targets`` group's
    checks, where 20 scenes are too few to tell one false alarm per 20 shelves from three."""


def settings(quick: bool = False, environment: str = DEFAULT_ENVIRONMENT) -> list[Setting]:
    """Every setting of the benchmark (``quick``: the headline ones).

    ``environment`` is the room of the ``matched`` group and of every sweep (the table
    settings named after MobiTagbot's rooms keep those rooms).
    """
    prev, low = "mobitagbot-prevalent", "mobitagbot-low"
    env = {"environment": environment}
    main = [
        Setting(f"{environment} 1-3 cm", "matched", prev,
                dict(env, spacing_min_m=0.01, spacing_max_m=0.03), METHODS + ["default-short"]),
        Setting(f"{environment} 3-6 cm", "matched", prev,
                dict(env, spacing_min_m=0.03, spacing_max_m=0.06), METHODS + ["default-short"]),
        Setting("prevalent 1-3 cm", "prevalent-1m", prev,
                {"spacing_min_m": 0.01, "spacing_max_m": 0.03}, METHODS + list(EXTRA)),
        Setting("prevalent 3-6 cm", "prevalent-1m", prev,
                {"spacing_min_m": 0.03, "spacing_max_m": 0.06}),
        Setting("low 1-3 cm", "low-1m", low, {"spacing_min_m": 0.01, "spacing_max_m": 0.03}),
        Setting("low 3-6 cm", "low-1m", low, {"spacing_min_m": 0.03, "spacing_max_m": 0.06}),
        Setting("cluttered 1-3 cm", "cluttered", prev,
                {"environment": "cluttered", "spacing_min_m": 0.01, "spacing_max_m": 0.03}),
        Setting("cluttered 3-6 cm", "cluttered", prev,
                {"environment": "cluttered", "spacing_min_m": 0.03, "spacing_max_m": 0.06}),
    ]
    if _has_stpp():
        for s in main:
            s.methods.append("stpp")
    if quick:
        return main[:1] + main[2:3] + main[4:5]
    out = main + [
        Setting(f"{environment} misplaced 1-3", "misplaced", prev,
                dict(env, n_misplaced=-1)),
        # issue 9's misplaced target as it states it: 1-3 misplaced books, 3-6 cm apart
        Setting(f"{environment} misplaced 1-3, 3-6 cm", "misplaced", prev,
                dict(env, n_misplaced=-1, spacing_min_m=0.03, spacing_max_m=0.06)),
        # 1-3 misplaced books 1-3 cm apart in MobiTagbot's cluttered room, where surveys
        # take the long pairs
        Setting("cluttered misplaced 1-3", "misplaced", prev,
                {"environment": "cluttered", "n_misplaced": -1, "spacing_min_m": 0.01,
                 "spacing_max_m": 0.03}),
        Setting("prevalent 0.5-1.5 cm", "baseline", prev,
                {"spacing_min_m": 0.005, "spacing_max_m": 0.015}, METHODS + ["default-short"]),
        Setting("cluttered 0.5-1.5 cm", "baseline", prev,
                {"environment": "cluttered", "spacing_min_m": 0.005, "spacing_max_m": 0.015},
                METHODS + ["default-short"]),
        Setting("prevalent noisy 1-3 cm", "baseline", prev,
                {"phase_noise_rad": 0.5, "phase_noise_max_rad": 1.5, "spacing_min_m": 0.01,
                 "spacing_max_m": 0.03}, METHODS + ["default-short"]),
        Setting("suppression 3 cm", "suppression", prev,
                dict(env, spacing_min_m=0.03, spacing_max_m=0.03),
                ["mobitagbot-mf", "mobitagbot", "mobitagbot-weight", "default"]),
    ]
    # issue 9's misplaced targets on 100 shelves each, default only (seeds 0-99; the
    # tables' 20 are the first of them)
    out += [
        Setting(f"{environment} 1-3 cm, 100 shelves", TARGETS, prev,
                dict(env, spacing_min_m=0.01, spacing_max_m=0.03), ["default"], scenes=100),
        Setting(f"{environment} misplaced 1-3, 3-6 cm, 100 shelves", TARGETS, prev,
                dict(env, n_misplaced=-1, spacing_min_m=0.03, spacing_max_m=0.06),
                ["default"], scenes=100),
    ]
    sweeps_from = len(out)
    for d in (0.4, 0.6, 0.8, 1.0, 1.2):
        out.append(Setting(f"distance {d:.1f} m", "distance", prev, dict(env, shelf_distance_m=d)))
    for keep in (1.0, 0.5, 0.25, 0.1):
        out.append(Setting(f"read rate x{keep:g}", "read-rate", prev,
                           dict(env, read_miss_prob=1.0 - 0.98 * keep)))
    for n in (4, 8, 12, 16):
        out.append(Setting(f"channels {n}", "channels", prev, dict(env, n_channels=n)))
    for step in (0.02, 0.05, 0.1, 0.2):
        out.append(Setting(f"stop-and-go step {100 * step:g} cm", "locations", prev,
                           dict(env, motion="stop-and-go", stop_step_m=step)))
    for s in (0.005, 0.01, 0.02, 0.03, 0.05):
        out.append(Setting(f"spacing {100 * s:g} cm", "spacing", prev,
                           dict(env, spacing_min_m=s, spacing_max_m=s)))
    out += [
        Setting("continuous", "motion", prev, dict(env, motion="continuous")),
        Setting("stop-and-go", "motion", prev, dict(env, motion="stop-and-go")),
        Setting("drift 5% calibrated", "drift", prev,
                dict(env, speed_drift=0.05, calibration=True)),
        Setting("drift 5% uncalibrated", "drift", prev,
                dict(env, speed_drift=0.05, calibration=False)),
        Setting("pi ambiguity", "pi", prev, dict(env, pi_ambiguity=True)),
    ]
    for s in out[sweeps_from:]:
        s.sweep = True
    return out


def _has_stpp() -> bool:
    from tagorder.localize import available_methods

    return "stpp" in available_methods()


def _method(name: str) -> tuple[str, dict[str, Any]]:
    return EXTRA.get(name, (name, {}))


def run_scene(setting: Setting, seed: int) -> dict[str, Any]:
    """One scene: simulate, run every method of the setting, score each."""
    from tagorder import sim
    from tagorder.pipeline import locate_bundle
    from tagorder.score import score_result, tag_correct

    ov = dict(setting.overrides)
    if ov.get("n_misplaced") == -1:
        ov["n_misplaced"] = 1 + seed % 3
    bundle = sim.simulate(setting.preset, seed=seed, **ov)
    out: dict[str, Any] = {}
    for m in setting.methods:
        base, opts = _method(m)
        t0 = time.perf_counter()
        res = locate_bundle(bundle, base, options=opts)
        dt = time.perf_counter() - t0
        js = res.to_json()
        s = score_result(js, bundle.truth)
        found = set(js.get("misplaced", []))
        real = set(bundle.truth.misplaced)
        out[m] = {"n": s.n_tags, "exact": s.exact * s.n_tags, "within1": s.within1 * s.n_tags,
                  "x_err": s.x_errors_m, "tp": len(found & real), "fp": len(found - real),
                  "fn": len(real - found), "time_s": dt,
                  "conf": list(tag_correct(js, bundle.truth).values())}
    return out


def aggregate(scenes: list[dict[str, Any]], methods: list[str]) -> dict[str, Any]:
    agg: dict[str, Any] = {}
    for m in methods:
        rows = [s[m] for s in scenes]
        n = sum(r["n"] for r in rows)
        xe = np.concatenate([r["x_err"] for r in rows]) if rows else np.array([])
        tp, fp, fn = (sum(r[k] for r in rows) for k in ("tp", "fp", "fn"))
        agg[m] = {
            "scenes": len(rows),
            "exact": sum(r["exact"] for r in rows) / n if n else None,
            "within1": sum(r["within1"] for r in rows) / n if n else None,
            "x_err_median_cm": float(100 * np.median(xe)) if len(xe) else None,
            "x_err_p90_cm": float(100 * np.percentile(xe, 90)) if len(xe) else None,
            "misplaced_precision": tp / (tp + fp) if tp + fp else None,
            "misplaced_recall": tp / (tp + fn) if tp + fn else None,
            "misplaced_found": tp, "false_alarms": fp, "misplaced_missed": fn,
            "time_per_scene_s": float(np.median([r["time_s"] for r in rows])),
            "x_err_cdf_cm": [round(float(v), 3) for v in np.percentile(
                100 * xe, np.arange(0, 101, 5))] if len(xe) else [],
            "reliability": reliability([p for r in rows for p in r.get("conf", [])]),
        }
    return agg


def run(out_dir: Path, *, seeds: int = 20, quick: bool = False, workers: int | None = None,
        progress: bool = True, only: list[str] | None = None,
        environment: str = DEFAULT_ENVIRONMENT) -> dict[str, Any]:
    """Run the benchmark; write ``accuracy.json``, ``accuracy.md`` and plots to ``out_dir``.

    ``only``: run just these groups and replace them in an existing ``accuracy.json``
    (the other groups' rows are kept, and the report lists which groups each command ran).
    """
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    sets = settings(quick, environment)
    sets = select_groups(sets, only)
    jobs = [(s, seed) for s in sets
            for seed in range(s.scenes or (max(2, seeds // 2) if s.sweep else seeds))]
    workers = workers or min(2, os.cpu_count() or 1)
    t0 = time.perf_counter()
    results: dict[str, list[dict[str, Any]]] = {s.name: [] for s in sets}
    for (s, _), res in zip(jobs, run_scenes(run_scene, jobs, workers=workers,
                                             progress_every=20 if progress else 0),
                           strict=True):
        results[s.name].append(res)
    command = (f"tagorder bench accuracy --seeds {seeds}" + (" --quick" if quick else "")
               + (f" --environment {environment}" if environment != DEFAULT_ENVIRONMENT
                  else "")
               + "".join(f" --only {g}" for g in only or []))
    report = {
        "command": command,
        "seeds_per_setting": seeds,
        "seeds_per_sweep_setting": max(2, seeds // 2),
        "wall_s": round(time.perf_counter() - t0, 1),
        "python": platform.python_version(),
        "paper": PAPER,
        "settings": [{"name": s.name, "group": s.group, "preset": s.preset,
                      "overrides": s.overrides, "results": aggregate(results[s.name], s.methods)}
                     for s in sets],
    }
    if only:
        report = merge_previous(report, out_dir / "accuracy.json", command=command)
    (out_dir / "accuracy.json").write_text(json.dumps(report, indent=1))
    (out_dir / "accuracy.md").write_text(markdown(report))
    try:
        plot(report, out_dir)
    except Exception as exc:  # pragma: no cover - plots are a convenience
        print(f"plots failed: {exc}", file=sys.stderr)
    return report


def _pct(v: float | None) -> str:
    return "-" if v is None else f"{100 * v:.1f}"


def _cm(v: float | None) -> str:
    return "-" if v is None else f"{v:.2f}"


def markdown(report: dict[str, Any]) -> str:
    fixed = sorted({r["scenes"] for st in report["settings"] if st["group"] == TARGETS
                    for r in st["results"].values()})
    lines = [f"# Accuracy benchmark\n\n`{report['command']}` — {report['seeds_per_setting']} "
             f"seeded scenes per table setting, {report['seeds_per_sweep_setting']} per sweep "
             f"(figure) setting" + "".join(f", {n} per `targets` setting" for n in fixed)
             + f", {report['wall_s']} s wall.\n",
             "exact / ±1: ordering accuracy (% of tags); |Δx|: along-shelf error (cm); "
             "P / R: misplaced-book precision / recall (%), pooled over scenes (P is 0 "
             "where a method flagged books in scenes with none misplaced); FA: books "
             "flagged that were not misplaced (false alarms), over all the setting's "
             "scenes.\n"]
    if "commands" in report:
        lines.append("Groups rerun since: " + "; ".join(
            f"`{c}`" for c in report["commands"][1:]) + "\n")
    group = None
    for s in report["settings"]:
        if s["group"] != group:
            group = s["group"]
            lines.append(f"\n## {group}\n")
            if group in report["paper"]:
                lines.append(f"Paper: {report['paper'][group]}\n")
            lines.append("| setting | method | exact | ±1 | |Δx| median | |Δx| p90 | P | R "
                         "| FA |")
            lines.append("|---|---|---|---|---|---|---|---|---|")
        for m, r in s["results"].items():
            lines.append(
                f"| {s['name']} | {m} | {_pct(r['exact'])} | {_pct(r['within1'])} | "
                f"{_cm(r['x_err_median_cm'])} | {_cm(r['x_err_p90_cm'])} | "
                f"{_pct(r['misplaced_precision'])} | {_pct(r['misplaced_recall'])} | "
                f"{r.get('false_alarms', '-')} |")
    lines += ["\n## Confidence reliability (every setting pooled but the `targets` group's)\n",
              "Tags grouped by stated confidence; observed = share placed exactly right "
              "(a calibrated method's observed rate matches its stated confidence).\n",
              "| method | bin | tags | stated | observed |", "|---|---|---|---|---|"]
    pooled: dict[str, list] = {}
    by_group: dict[str, list] = {}
    for s in report["settings"]:
        for m, r in s["results"].items():
            # not the targets group: its first 20 seeds are the tables' scenes again, and
            # its 100-shelf settings would outweigh the others
            if s["group"] != TARGETS:
                pooled.setdefault(m, []).append(r.get("reliability", []))
            if m == "default":
                by_group.setdefault(s["group"], []).append(r.get("reliability", []))
    lines += _reliability_rows(pooled)
    lines += ["\n## default's reliability per group\n",
              "The pooled table can hide a room where the confidence errs one way behind "
              "another where it errs the other: `default`'s (the confidence its misplaced "
              "list is drawn from), pooled over each group's settings.\n",
              "| group | bin | tags | stated | observed |", "|---|---|---|---|---|"]
    lines += _reliability_rows(by_group)
    return "\n".join(lines) + "\n"


def _reliability_rows(tables: dict[str, list]) -> list[str]:
    """One markdown row per (label, bin) of each label's pooled reliability tables."""
    return [f"| {label} | {row['bin']} | {row['n']} | {row['stated']:.3f} | "
            f"{row['observed']:.3f} |"
            for label, ts in tables.items() for row in pool_reliability(ts)]


def plot(report: dict[str, Any], out_dir: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    by_group: dict[str, list[dict[str, Any]]] = {}
    for s in report["settings"]:
        by_group.setdefault(s["group"], []).append(s)
    # CDFs (Figs. 12 and 15)
    fig, axes = plt.subplots(1, 2, figsize=(10, 3.6))
    for ax, name in zip(axes, ("prevalent 1-3 cm", "low 1-3 cm"), strict=True):
        s = next((s for s in report["settings"] if s["name"] == name), None)
        if s is None:
            continue
        for m, r in s["results"].items():
            if r["x_err_cdf_cm"]:  # order-only methods (STPP) have no positions
                ax.plot(r["x_err_cdf_cm"], np.arange(0, 101, 5) / 100, label=m)
        ax.set_xlabel("along-shelf error (cm)")
        ax.set_ylabel("CDF")
        ax.set_title(name)
        ax.set_xlim(0, 6)
        ax.legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(out_dir / "accuracy_cdf.png", dpi=100)
    plt.close(fig)
    sweeps = [g for g in ("distance", "read-rate", "channels", "locations", "spacing")
              if g in by_group]
    if not sweeps:
        return
    fig, axes = plt.subplots(1, len(sweeps), figsize=(4 * len(sweeps), 3.4), squeeze=False)
    for ax, g in zip(axes[0], sweeps, strict=True):
        names = [s["name"] for s in by_group[g]]
        for m in METHODS:
            ys = [s["results"].get(m, {}).get("x_err_median_cm") for s in by_group[g]]
            ax.plot(range(len(names)), [np.nan if y is None else y for y in ys], "o-", label=m)
        ax.set_xticks(range(len(names)), [n.split(" ", 1)[-1] for n in names], rotation=30,
                      fontsize=7)
        ax.set_title(g)
        ax.set_ylabel("median |Δx| (cm)")
    axes[0][0].legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(out_dir / "accuracy_sweeps.png", dpi=100)
    plt.close(fig)
