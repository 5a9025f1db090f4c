"""``tagorder bench real``: every method on every converted real recording.

The data are bundles converted by ``tagorder import --format adarf`` into
``DATA/<set>/<experiment>/`` (only experiments with ``truth.json`` are scored). Per set
and method: exact and ±1 order accuracy (pooled over the set's tags), median and 90th
percentile along-shelf error, misplaced-item false alarms (the recordings' shelves are in
catalogue order, so every item reported misplaced is a false alarm), and a reliability
table of the stated confidence (tags grouped by confidence, observed rate of correct
placement).

The recordings carry no licence: nothing of them, nor of this benchmark's per-experiment
output, is committed; ``real.md`` / ``real.json`` hold the aggregate numbers only.
"""

from __future__ import annotations

import json
import math
import os
import platform
import time
from pathlib import Path
from typing import Any

import numpy as np

from tagorder.bench._pool import run_scenes
from tagorder.score import reliability

METHODS = ["default", "tagorder-grouped", "adarf-l1", "adarf-l2", "mobitagbot-mf",
           "mobitagbot", "tagoram-dah", "tagoram-ah", "stpp", "grssi"]


def experiments(data: Path) -> dict[str, list[Path]]:
    """Set name -> bundle folders with a truth.json, sorted."""
    out: dict[str, list[Path]] = {}
    for s in sorted(p for p in Path(data).iterdir() if p.is_dir()):
        runs = sorted(p for p in s.iterdir() if (p / "truth.json").is_file())
        if runs:
            out[s.name] = runs
    return out


def evenly_spaced(runs: list[Path], max_runs: int | None) -> list[Path]:
    """At most ``max_runs`` of ``runs``, evenly spaced through them (all where None)."""
    if not max_runs or len(runs) <= max_runs:
        return runs
    idx = np.unique(np.linspace(0, len(runs) - 1, max_runs).round().astype(int))
    return [runs[i] for i in idx]


def _one(job: tuple[str, list[str], dict[str, dict]], _seed: int) -> dict[str, Any]:
    """Every method on one bundle (a module-level function: it runs in pool workers)."""
    from tagorder.io import load_bundle
    from tagorder.pipeline import locate_bundle
    from tagorder.score import score_result, tag_correct

    path, methods, options = job
    b = load_bundle(path)
    truth_rank = b.truth.rank_of()
    out: dict[str, Any] = {"path": path, "n_tags": len(truth_rank), "methods": {}}
    for m in methods:
        t0 = time.perf_counter()
        try:
            res = locate_bundle(b, m, options=options.get(m))
        except Exception as exc:  # recorded, never hidden
            out["methods"][m] = {"error": f"{type(exc).__name__}: {exc}"}
            continue
        js = res.to_json()
        sc = score_result(js, b.truth)
        correct = tag_correct(js, b.truth)
        out["methods"][m] = {
            "exact": sc.exact, "within1": sc.within1, "x_errors_m": sc.x_errors_m,
            "all_exact": bool(sc.exact == 1.0),
            "false_alarms": len(js.get("misplaced", [])),
            "conf": list(correct.values()), "conf_epcs": list(correct),
            # truth tags the method did not place: not exact (as score_result counts them)
            "unplaced_epcs": [e for e in truth_rank if e not in correct],
            "seconds": time.perf_counter() - t0,
        }
    return out


def _set_name(row: dict[str, Any]) -> str:
    """The set a bundle's row belongs to (its folder's parent under DATA)."""
    return Path(row["path"]).parent.name


def aggregate(rows: list[dict[str, Any]], methods: list[str]) -> dict[str, Any]:
    """Pooled metrics per method over one set's experiments."""
    out: dict[str, Any] = {}
    for m in methods:
        ex = w1 = n = 0.0
        xe: list[float] = []
        fa = runs = runs_exact = 0
        conf: list = []
        tags: list[str] = []
        per_tag: dict[str, list[int]] = {}
        errors = []
        secs = 0.0
        for r in rows:
            d = r["methods"].get(m)
            if d is None:
                continue
            if "error" in d:
                errors.append(d["error"])
                continue
            k = r["n_tags"]
            ex += d["exact"] * k
            w1 += d["within1"] * k
            n += k
            xe += d["x_errors_m"]
            fa += d["false_alarms"]
            runs += 1
            runs_exact += d["all_exact"]
            conf += d["conf"]
            keys = [f"{_set_name(r)}/{e}" for e in d["conf_epcs"]]
            tags += keys
            outcomes = [bool(ok) for _, ok in d["conf"]]
            for e in d.get("unplaced_epcs", []):
                keys.append(f"{_set_name(r)}/{e}")
                outcomes.append(False)
            for key, ok in zip(keys, outcomes, strict=True):
                acc = per_tag.setdefault(key, [0, 0])
                acc[0] += ok
                acc[1] += 1
            secs += d["seconds"]
        out[m] = {
            "runs": runs, "tags": int(n),
            "exact": ex / n if n else None, "within1": w1 / n if n else None,
            "runs_all_exact": runs_exact / runs if runs else None,
            "x_err_median_m": float(np.median(xe)) if xe else None,
            "x_err_p90_m": float(np.percentile(xe, 90)) if xe else None,
            "false_alarms_per_run": fa / runs if runs else None,
            # a physical tag's error repeats run after run: its runs are one cluster
            "reliability": reliability(conf, clusters=tags),
            # exact placements and runs per physical tag, for the paired comparison
            "tag_exact": per_tag,
            "seconds_per_run": secs / runs if runs else None,
            "errors": errors[:3], "n_errors": len(errors),
        }
    return out


def paired_against(agg: dict[str, Any], base: str = "default") -> None:
    """Each method's exact-order difference from ``base`` on one set, paired by physical
    tag, in place (``agg[m]["vs_default"]``; none where either lacks per-tag counts).

    A tag's error repeats run after run, so the set's tags, not its tag-runs, are the
    independent trials: per tag present for both, d = (its exact share under the method)
    − (under ``base``); the difference is the mean of d, its 90 % interval Student's t on
    the tags' d's (k − 1 degrees of freedom; none for one tag, or where every tag's d is
    the same: no spread to scale it by, which the table says). A truth tag the method
    did not place counts as not exact in that run."""
    from scipy.stats import t as student

    ref = agg.get(base, {}).get("tag_exact")
    for m, a in agg.items():
        a.pop("vs_default", None)
        mine = a.get("tag_exact")
        if m == base or not ref or not mine:
            continue
        keys = sorted(set(ref) & set(mine))
        if not keys:
            continue
        d = np.array([mine[k][0] / mine[k][1] - ref[k][0] / ref[k][1] for k in keys])
        out: dict[str, Any] = {"diff": float(d.mean()), "tags": len(keys)}
        if len(keys) > 1 and d.std(ddof=1) > 0:
            half = float(student.ppf(0.95, len(keys) - 1) * d.std(ddof=1) / math.sqrt(len(keys)))
            out["interval_90"] = [out["diff"] - half, out["diff"] + half]
        a["vs_default"] = out


def _merge_base(path: Path, runs: dict[str, int]) -> dict[str, Any]:
    """The results in ``path`` to merge into, checked before anything runs: the same sets
    with the same numbers of runs (so the pooled reliability stays pooled over them)."""
    if not path.is_file():
        raise ValueError(f"--merge: no {path} to merge into")
    old = json.loads(path.read_text(encoding="utf-8"))
    if old.get("runs") != runs:
        raise ValueError(f"--merge: {path} has the sets and runs {old.get('runs')}, this "
                         f"run {runs}: rerun with the same --max-runs, and no --set")
    return old


def merged(path: Path, new: dict[str, Any], methods: list[str]) -> dict[str, Any]:
    """The results in ``path`` with ``methods``' rows and reliability taken from ``new``
    (see :func:`run`'s ``merge``)."""
    old = _merge_base(path, new["runs"])
    for name, agg in new["sets"].items():
        for m in methods:
            old["sets"][name][m] = agg[m]
        paired_against(old["sets"][name])
    for m in methods:
        old["reliability"][m] = new["reliability"][m]
    cmd = new["command"] + "".join(f" --method {m}" for m in methods) + " --merge"
    if new.get("workers") is not None:
        cmd += f" --workers {new['workers']}"
    old.setdefault("reruns", []).append(
        f"{', '.join(methods)} rows: `{cmd}` ({new['seconds']:.0f} s), merged into this file")
    return old


def _fmt(v: float | None, pct: bool = False, cm: bool = False) -> str:
    if v is None:
        return "–"
    if pct:
        return f"{100 * v:.1f}"
    if cm:
        return f"{100 * v:.2f}"
    return f"{v:.2f}"


RELIABILITY_HEADER = ("| bin | tags | physical | n eff | stated | observed | observed 90 % "
                      "| observed − stated 90 % |")
RELIABILITY_RULE = "|---|---|---|---|---|---|---|---|---|"


def _reliability_cells(r: dict[str, Any]) -> str:
    """A reliability row's cells after its label (– where a row from before session 22
    has no cluster intervals)."""
    def span(key: str, signed: bool = False) -> str:
        if key not in r:
            return "–"
        f = "{:+.3f}" if signed else "{:.3f}"
        return f"{f.format(r[key][0])} … {f.format(r[key][1])}"

    n_eff = f"{r['n_eff']:.1f}" if "n_eff" in r else "–"
    return (f"{r['bin']} | {r['n']} | {r.get('clusters', '–')} | {n_eff} | {r['stated']:.3f} | "
            f"{r['observed']:.3f} | {span('observed_90')} | {span('excess_90', True)}")


def _paired_cell(a: dict[str, Any]) -> str:
    """A set's row's difference from ``default`` (points, with its interval), or –."""
    v = a.get("vs_default")
    if v is None:
        return "–"
    cell = f"{100 * v['diff']:+.1f}"
    if "interval_90" in v:
        lo, hi = v["interval_90"]
        cell += f" ({100 * lo:+.1f} … {100 * hi:+.1f})"
    elif v["tags"] > 1:
        cell += " (no spread)"
    return cell + f", {v['tags']} tags"


def _icc_line(tables: dict[str, list[dict[str, Any]]]) -> str:
    """The tables' intra-cluster correlations, one per label that has one."""
    have = [f"{k} {rel[0]['icc']:.2f}" for k, rel in tables.items() if rel and "icc" in rel[0]]
    return "ICC (correct − stated within a physical tag): " + (", ".join(have) or "–")


def write_markdown(path: Path, res: dict[str, Any]) -> None:
    lines = ["# Real recordings (AdaRF, development sets)", "",
             f"Command: `{res['command']}`  ", f"Machine: {res['machine']}; "
             f"{res['seconds']:.0f} s.", "",
             *[f"Rerun since: {r}  " for r in res.get("reruns", [])],
             *([""] if res.get("reruns") else []),
             "Pooled over each set's tags: exact / ±1 order accuracy (%), runs ordered "
             "entirely right (%), along-shelf error median / p90 (cm), misplaced items "
             "reported per run (every one a false alarm: the shelves are in catalogue "
             "order). The last column is the method's exact order less `default`'s, in "
             "points, paired by physical tag: a set is a few tags recorded run after run, "
             "each with an error that repeats, so its tags are the independent trials "
             "(the mean over tags of each tag's difference in exact share, Student's t "
             "90 % interval over them; `tagorder.bench.real.paired_against`).", ""]
    for name, agg in res["sets"].items():
        lines += [f"## {name} ({res['runs'][name]} runs)", "",
                  "| method | exact | ±1 | runs exact | median | p90 | false alarms/run | "
                  "s/run | exact − default's (90 %, paired by tag) |",
                  "|---|---|---|---|---|---|---|---|---|"]
        for m, a in agg.items():
            err = f" ({a['n_errors']} errors: {a['errors'][0]})" if a["n_errors"] else ""
            lines.append(f"| {m}{err} | {_fmt(a['exact'], pct=True)} | "
                         f"{_fmt(a['within1'], pct=True)} | "
                         f"{_fmt(a['runs_all_exact'], pct=True)} | "
                         f"{_fmt(a['x_err_median_m'], cm=True)} | "
                         f"{_fmt(a['x_err_p90_m'], cm=True)} | "
                         f"{_fmt(a['false_alarms_per_run'])} | "
                         f"{_fmt(a['seconds_per_run'])} | {_paired_cell(a)} |")
        lines.append("")
    lines += ["## Confidence reliability (all sets pooled)", "",
              "Tags grouped by stated confidence; observed = share placed exactly right. "
              "A set is a few physical tags recorded run after run, and a tag's error "
              "repeats from run to run, so the runs of one physical tag are not "
              "independent trials: *physical* counts the distinct (set, EPC) tags in the "
              "bin, *n eff* is the bin's effective number of trials given the table's "
              "intra-cluster correlation of correct − stated (the ICC line below the "
              "table), and the 90 % intervals are Wilson's on n eff "
              "(`tagorder.score.reliability`). A bin whose interval for observed − "
              "stated holds 0 shows no miscalibration; one whose interval lies inside "
              "±0.1 shows it within the target.", "",
              "| method " + RELIABILITY_HEADER, RELIABILITY_RULE]
    for m, rel in res["reliability"].items():
        lines += [f"| {m} | {_reliability_cells(r)} |" for r in rel]
    lines += ["", _icc_line(res["reliability"])]
    per_set = [(name, agg["default"]["reliability"]) for name, agg in res["sets"].items()
               if "default" in agg and agg["default"].get("reliability")]
    if per_set:
        lines += ["", "## `default`'s confidence reliability per set", "",
                  "The pooled table's tags by set (the train sets have one channel, the "
                  "test sets eight; small bins are noisy).", "",
                  "| set " + RELIABILITY_HEADER, RELIABILITY_RULE]
        for name, rel in per_set:
            lines += [f"| {name} | {_reliability_cells(r)} |" for r in rel]
        lines += ["", _icc_line(dict(per_set))]
    path.write_text("\n".join(lines) + "\n", encoding="utf-8")


def run(out: Path, data: Path, *, methods: list[str] | None = None,
        sets: list[str] | None = None, max_runs: int = 0, workers: int | None = None,
        options: dict[str, dict] | None = None, write: bool = True,
        merge: bool = False) -> dict[str, Any]:
    """Score every method on every converted set under ``data``.

    Parameters
    ----------
    max_runs : int
        At most this many experiments per set, evenly spaced (0: all).
    options : dict
        Method name -> options for it.
    write : bool
        Write ``real.md`` and ``real.json`` into ``out``.
    merge : bool
        Replace only the rerun methods' rows (per set, and their reliability) in the
        existing ``real.json``, keep every other method's, and list the rerun under
        "Rerun since" (its sets must be the file's, with the same runs per set).

    Raises
    ------
    ValueError
        No converted set, an unknown set, or (``merge``) no real.json to merge into, or
        a set or run count that differs from the file's.
    """
    from tagorder.localize import available_methods

    t0 = time.time()
    methods = [m for m in (methods or METHODS) if m in available_methods()]
    found = experiments(Path(data))
    if sets:
        unknown = sorted(set(sets) - set(found))
        if unknown:
            raise ValueError(f"no converted set(s) {unknown} under {data}; have {sorted(found)}")
        found = {k: v for k, v in found.items() if k in sets}
    if not found:
        raise ValueError(f"no converted bundles with truth.json under {data} "
                         "(run tagorder import --format adarf first)")
    jobs = []
    for name, runs in found.items():
        runs = found[name] = evenly_spaced(runs, max_runs)
        jobs += [((str(p), methods, options or {}), 0) for p in runs]
    if merge:
        if sets:
            raise ValueError("--merge replaces rows pooled over every set: drop --set")
        _merge_base(out / "real.json", {k: len(v) for k, v in found.items()})
    workers = workers if workers is not None else min(2, os.cpu_count() or 1)
    rows = run_scenes(_one, jobs, workers=workers, progress_every=20)
    res: dict[str, Any] = {
        "command": "tagorder bench real --data DATA" + (f" --max-runs {max_runs}"
                                                        if max_runs else ""),
        "machine": f"{platform.machine()}, {os.cpu_count()} cores",
        "runs": {k: len(v) for k, v in found.items()}, "sets": {}, "reliability": {},
        "workers": workers,
    }
    for name in found:
        sub = [r for r in rows if _set_name(r) == name]
        res["sets"][name] = aggregate(sub, methods)
        paired_against(res["sets"][name])
    pooled = aggregate(rows, methods)
    res["reliability"] = {m: pooled[m]["reliability"] for m in methods}
    res["seconds"] = time.time() - t0
    if merge:
        res = merged(out / "real.json", res, methods)
    if write:
        out.mkdir(parents=True, exist_ok=True)
        (out / "real.json").write_text(json.dumps(res, indent=1) + "\n", encoding="utf-8")
        write_markdown(out / "real.md", res)
    return res
