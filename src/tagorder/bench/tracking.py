"""Tracking benchmark (Tagoram §7–8 on the simulator): known linear and circular tracks
with NH, AH, DAH and tagorder's own (``tagorder-grouped``: the absolute multi-frequency
model with joint refinement of neighbours, which places a conveyor tag to millimetres; the
shelf default's differential model gives up that precision for robustness to a real
room's smooth phase error) initial positions; accuracy against
speed and antenna distance; baggage pass order at a TrackPoint; the unknown track (the
paper's chain against tagorder's RTS smoother); real-time per-read latency and the time
from a tag's first read to a position within 1 cm.

Run: ``tagorder bench tracking`` or ``python -m tagorder.bench.tracking OUT_DIR
[--seeds N]``. Writes ``OUT_DIR/tracking.json`` (with a ``targets`` section: each target
of issue 12, its value, ok), ``OUT_DIR/tracking.md`` and ``OUT_DIR/tracking_cdf.png``.
Errors of a known track are those of the initial position f(t0) against the simulator's
truth at the tag's first read (as the paper's camera snapshot measures); for an unknown
track, of the whole trajectory at every round edge.
"""

from __future__ import annotations

import json
import os
import sys
import time
from pathlib import Path
from typing import Any

import numpy as np

from tagorder.model import TagReads
from tagorder.pipeline import search_region
from tagorder.sim import run as simulate_scene
from tagorder.sim import scene_for
from tagorder.track import make_track, track_known
from tagorder.track.fit import fit_trajectory
from tagorder.track.known import fixed_antenna_reads
from tagorder.track.order import pass_order
from tagorder.track.realtime import RealtimeTracker
from tagorder.track.unknown import smooth, track_unknown_tag

COMMAND = "tagorder bench tracking --seeds {seeds}"
METHODS = {"NH": "tagoram-nh", "AH": "tagoram-ah", "DAH": "tagoram-dah",
           "own": "tagorder-grouped"}


def _q(a: np.ndarray) -> dict[str, float | int]:
    a = np.asarray(a, dtype=np.float64)
    if len(a) == 0:
        return {"n": 0}
    return {"median_mm": round(float(np.median(a)) * 1e3, 2),
            "p90_mm": round(float(np.percentile(a, 90)) * 1e3, 2), "n": int(len(a))}


def _track_for(sim) -> Any:
    sc = sim.scene
    if sc.motion == "turntable":
        return make_track("circular", speed_m_s=sc.speed_m_s, centre_m=sc.track_centre_m,
                          radius_m=sc.track_radius_m)
    return make_track("linear", speed_m_s=sc.speed_m_s)


def known_errors(sim, method: str) -> dict[str, np.ndarray]:
    """Per-tag start errors (x, y, combined) and 2σ coverage of one scene and method."""
    res = track_known(sim.bundle, _track_for(sim), method=method)
    ex, ey, cov = [], [], []
    for t in res.tags:
        d = (t.start_m - sim.truth_xyz(t.epc, [t.t0_s])[0])[:2]
        ex.append(abs(d[0]))
        ey.append(abs(d[1]))
        cov.append(np.hypot(*d) <= 2 * np.hypot(*t.start_sigma_m[:2]))
    n_miss = len(res.unplaced)
    return {"x": np.array(ex), "y": np.array(ey), "c": np.hypot(ex, ey),
            "cover": np.array(cov), "unplaced": n_miss}


def known_case(preset: str, seeds: int, methods: dict[str, str], **over) -> dict:
    acc: dict[str, dict[str, list]] = {k: {"x": [], "y": [], "c": [], "cover": []}
                                      for k in methods}
    unplaced = dict.fromkeys(methods, 0)
    for seed in range(seeds):
        sim = simulate_scene(scene_for(preset, seed=seed, known_track=False, **over))
        for k, m in methods.items():
            e = known_errors(sim, m)
            for f in ("x", "y", "c", "cover"):
                acc[k][f].append(e[f])
            unplaced[k] += e["unplaced"]
    out: dict[str, Any] = {}
    raw: dict[str, Any] = {}
    for k in methods:
        a = {f: np.concatenate(v) for f, v in acc[k].items()}
        out[k] = {"x": _q(a["x"]), "y": _q(a["y"]), "combined": _q(a["c"]),
                  "within_2sigma": round(float(np.mean(a["cover"])), 3),
                  "unplaced": unplaced[k]}
        raw[k] = a
    return {"preset": preset, "seeds": seeds, "overrides": over, "methods": out,
            "_raw": raw}


CHANNEL_SWEEP_HZ = (920.625e6, 921.875e6, 923.125e6, 924.375e6)


def channel_case(seeds: int) -> dict:
    """Fig. 11: DAH and own on the linear track with the reader fixed on one channel."""
    two = {"DAH": METHODS["DAH"], "own": METHODS["own"]}
    return {f"{f / 1e6:.3f} MHz": _strip(known_case("tagoram-linear", seeds, two,
                                                    frequencies_hz=(f,)))
            for f in CHANNEL_SWEEP_HZ}


def trackpoint_case(seeds: int) -> dict:
    out = {}
    for k in ("DAH", "own"):
        exact, tags, gaps = [], 0, []
        for seed in range(seeds):
            sim = simulate_scene(scene_for("tagoram-trackpoint", seed=seed))
            res = track_known(sim.bundle, make_track("linear", speed_m_s=0.3),
                              method=METHODS[k])
            po = pass_order(res)
            x = sim.bundle.truth.xyz_m[:, 0]
            true = np.array(sim.bundle.truth.epc)[np.argsort(x)]
            if len(po.epc) == len(true):
                exact.append(float(np.sum(po.epc == true)))
                gaps.append(np.abs(po.spacing_m - np.diff(np.sort(x))))
            tags += len(true)
        out[k] = {"exact_order": round(float(np.sum(exact)) / max(tags, 1), 4),
                  "spacing_error": _q(np.concatenate(gaps) if gaps else np.array([])),
                  "tags": tags}
    return {"preset": "tagoram-trackpoint", "seeds": seeds, "methods": out}


def unknown_case(seeds: int) -> dict:
    """Tagoram's chain ('paper'), the chain through the Kalman/RTS smoother ('rts') and
    tagorder's trajectory fit ('own'), errors at the chain's round edges / the fit's knots."""
    errs = {"paper": [], "rts": [], "own": []}
    speeds, true_speeds = [], []
    example = None
    t_total = 0.0
    for seed in range(seeds):
        sim = simulate_scene(scene_for("tagoram-unknown", seed=seed))
        work, _ = fixed_antenna_reads(sim.bundle)
        reads = work.reads
        region = search_region(work.survey, work.poses, reads.antenna_xyz_m)
        ants = {int(p): reads.antenna_xyz_m[int(np.flatnonzero(reads.antenna == p)[0])]
                for p in np.unique(reads.antenna)}
        ports = np.array(sorted(ants))
        amat = np.array([ants[int(p)] for p in ports])
        for tag in reads.by_tag():
            t0 = time.perf_counter()
            ut = track_unknown_tag(tag, ants, region)
            sm, _ = smooth(ut)
            r = tag.reads.sorted_by_time()
            kt, pk, _ = fit_trajectory(TagReads(tag.epc, r), amat,
                                       np.searchsorted(ports, r.antenna), ut.time_s,
                                       sm[:, :2], float(np.mean(region[2])))
            t_total += time.perf_counter() - t0
            truth = sim.truth_xyz(tag.epc, ut.time_s)
            errs["paper"].append(np.hypot(*(ut.xyz_m - truth)[:, :2].T))
            errs["rts"].append(np.hypot(*(sm - truth)[:, :2].T))
            errs["own"].append(np.hypot(*(pk - sim.truth_xyz(tag.epc, kt)[:, :2]).T))
            speeds.append(np.hypot(ut.velocity_m_s[:, 0], ut.velocity_m_s[:, 1]))
            true_speeds.append(sim.scene.speed_m_s)
            if example is None:
                example = {"truth": truth, "paper": ut.xyz_m, "rts": sm, "own": pk}
    out = {k: _q(np.concatenate(v)) for k, v in errs.items()}
    sp = np.concatenate(speeds)
    return {"preset": "tagoram-unknown", "seeds": seeds, "methods": out,
            "speed_mean_m_s": round(float(np.mean(sp)), 4),
            "speed_true_m_s": float(np.mean(true_speeds)),
            "seconds_per_tag": round(t_total / max(len(errs["own"]), 1), 2),
            "_raw": {k: np.concatenate(v) for k, v in errs.items()}, "_example": example}


def realtime_case(seed: int = 0, methods: tuple[str, ...] = ("dah", "grouped")) -> dict:
    """Per-read update latency and time from the first read to within 1 cm (and staying
    there), one read at a time, for every tag of a linear-track scene."""
    sim = simulate_scene(scene_for("tagoram-linear", seed=seed, known_track=False))
    work, _ = fixed_antenna_reads(sim.bundle)
    region = search_region(work.survey, work.poses, work.reads.antenna_xyz_m)
    track = _track_for(sim)
    out = {}
    for m in methods:
        lat, ttf, cells = [], [], 0
        for tag in work.reads.by_tag():
            rt = RealtimeTracker(track, region, method=m)
            cells = rt.grid.size
            r = tag.reads
            rt.update(r.take(np.arange(1)))  # compile / first-read set-up, not timed
            err_t, err_v = [], []
            for i in range(1, len(r)):
                one = r.take(np.arange(i, i + 1))
                t0 = time.perf_counter()
                rt.update(one)
                lat.append(time.perf_counter() - t0)
                if i % 10 == 0 or i == len(r) - 1:
                    p = rt.position(float(r.time_s[i]))
                    tru = sim.truth_xyz(tag.epc, [r.time_s[i]])[0]
                    err_t.append(float(r.time_s[i] - r.time_s[0]))
                    err_v.append(float(np.hypot(*(p - tru)[:2])))
            ev = np.array(err_v)
            bad = np.flatnonzero(ev > 0.01)
            if len(bad) == 0:
                ttf.append(err_t[0])
            elif bad[-1] < len(ev) - 1:
                ttf.append(err_t[bad[-1] + 1])
            else:
                ttf.append(np.inf)
        la = np.array(lat) * 1e3
        tt = np.array(ttf)
        out[m] = {"per_read_ms": {"median": round(float(np.median(la)), 3),
                                  "p90": round(float(np.percentile(la, 90)), 3),
                                  "max": round(float(la.max()), 3)},
                  "grid_cells": int(cells),
                  "time_to_1cm_s": {"median": round(float(np.median(tt)), 2),
                                    "max": (round(float(np.max(tt)), 2)
                                            if np.all(np.isfinite(tt)) else None),
                                    "never": int(np.sum(~np.isfinite(tt)))},
                  "tags": len(tt)}
    return {"preset": "tagoram-linear", "seed": seed, "methods": out}


def _plot(res: dict, path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(2, 3, figsize=(13, 7.5))
    for j, f in enumerate(("x", "y", "c")):
        ax = axes[0, j]
        for k, a in res["linear"]["_raw"].items():
            v = np.sort(a[f]) * 1e3
            ax.plot(v, np.arange(1, len(v) + 1) / len(v), label=k)
        ax.set_xscale("log")
        ax.set_xlabel({"x": "x error (mm)", "y": "y error (mm)", "c": "combined (mm)"}[f])
        ax.set_ylabel("CDF")
        ax.set_title(f"linear track ({'x' if f == 'x' else 'y' if f == 'y' else 'x,y'})")
        ax.legend(fontsize=8)
    ax = axes[1, 0]
    for k, a in res["circular"]["_raw"].items():
        v = np.sort(a["c"]) * 1e3
        ax.plot(v, np.arange(1, len(v) + 1) / len(v), label=k)
    ax.set_xscale("log")
    ax.set_xlabel("combined error (mm)")
    ax.set_title("circular track")
    ax.legend(fontsize=8)
    ax = axes[1, 1]
    for k, a in res["unknown"]["_raw"].items():
        v = np.sort(a) * 1e2
        ax.plot(v, np.arange(1, len(v) + 1) / len(v), label=k)
    ax.set_xlabel("trajectory error (cm)")
    ax.set_title("unknown track: paper chain, RTS, own fit")
    ax.legend(fontsize=8)
    ax = axes[1, 2]
    ex = res["unknown"]["_example"]
    if ex is not None:
        for k in ("truth", "paper", "rts", "own"):
            ax.plot(ex[k][:, 0], ex[k][:, 1], label=k, lw=1)
        ax.set_aspect("equal", adjustable="datalim")
        ax.legend(fontsize=8)
    ax.set_title("unknown track: one tag (Fig. 16)")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def _strip(d: Any) -> Any:
    if isinstance(d, dict):
        return {k: _strip(v) for k, v in d.items() if not k.startswith("_")}
    return d


def targets(res: dict, speed_json: Path | None = None) -> dict:
    """Issue 12's targets: measured value and whether it is met (the aisle's from
    ``speed_json``, :func:`aisle_target`)."""
    lin = res["linear"]["methods"]
    circ = res["circular"]["methods"]
    unk = res["unknown"]["methods"]
    tp = res["trackpoint"]["methods"]
    rt = res["realtime"]["methods"]

    def best(d: dict, keys: tuple[str, ...], f: str) -> dict:
        return {k: d[k][f]["median_mm"] for k in keys}

    t = {}
    v = best(lin, ("DAH", "own"), "combined")
    t["known_linear_combined_median_le_10_mm"] = {"value": v,
                                                  "ok": {k: x <= 10 for k, x in v.items()}}
    v = best(lin, ("DAH", "own"), "x")
    t["known_linear_x_median_le_4_mm"] = {"value": v, "ok": {k: x <= 4 for k, x in v.items()}}
    v = best(circ, ("DAH", "own"), "combined")
    t["known_circular_combined_median_le_6_mm"] = {"value": v,
                                                   "ok": {k: x <= 6 for k, x in v.items()}}
    v = {k: round(unk[k]["median_mm"] / 10, 2) for k in ("paper", "rts", "own")}
    t["unknown_track_4_antennas_median_le_8_cm"] = {"value": v,
                                                    "ok": {k: x <= 8 for k, x in v.items()}}
    v = {k: tp[k]["exact_order"] for k in tp}
    t["trackpoint_order_exact_ge_98pct"] = {"value": v, "ok": {k: x >= 0.98 for k, x in
                                                              v.items()}}
    v = {k: rt[k]["per_read_ms"]["median"] for k in rt}
    t["realtime_per_read_le_2_ms"] = {"value": v, "ok": {k: x <= 2 for k, x in v.items()}}
    t["aisle_ge_500_tags_per_s"] = aisle_target(speed_json)
    return t


def aisle_target(speed_json: Path | None) -> dict:
    """Issue 12 item 7's target, measured by the speed benchmark (``tagorder bench speed
    --only aisle``: the 10 000-tag, 5 M-read aisle, whole process, 2 workers, ``default``)
    and copied from its ``speed.json``."""
    if speed_json is None or not Path(speed_json).is_file():
        return {"value": None, "ok": False, "note": "no speed.json beside tracking.json"}
    sp = json.loads(Path(speed_json).read_text())
    t = sp.get("targets", {}).get("aisle_ge_500_tags_per_s")
    if t is None:
        return {"value": None, "ok": False,
                "note": "speed.json has no aisle_ge_500_tags_per_s (rerun tagorder bench "
                        "speed --only aisle)"}
    runs = [r for r in sp.get("reruns", []) if "aisle" in r.get("parts", [])]
    when = runs[-1] if runs else {"command": sp.get("command"),
                                  "machine": sp.get("machine_before")}
    return {**t, "source": "speed.json", "command": when["command"],
            "load_average_1min": (when.get("machine") or {}).get("load_average_1min")}


def _md(res: dict, command: str) -> str:
    lines = ["# Tracking benchmark (Tagoram §7–8 on the simulator)", "",
             f"Command: `{command}` ({res['total_s']:.0f} s wall, load average "
             f"{res['load_average_1min_before']}–{res['load_average_1min_after']} on this "
             "2-core machine shared with other jobs). Errors in mm unless noted; "
             "known tracks: the initial position f(t0) per tag against the truth at its "
             "first read; unknown track: the trajectory at every round edge.", ""]
    for case, title in (("linear", "Known linear track (Fig. 8, 10; paper DAH: 5 / 13 / "
                                   "14 mm)"),
                        ("circular", "Known circular track (Fig. 9; paper DAH: 4.14 / 4.98 "
                                     "/ 7.29 mm)")):
        c = res[case]
        lines += [f"## {title}", "", f"`{c['preset']}`, {c['seeds']} seeds.", "",
                  "| method | x median | x p90 | y median | combined median | combined p90 "
                  "| within 2σ | unplaced |", "|---|---|---|---|---|---|---|---|"]
        for k, m in c["methods"].items():
            lines.append(f"| {k} | {m['x'].get('median_mm')} | {m['x'].get('p90_mm')} | "
                         f"{m['y'].get('median_mm')} | {m['combined'].get('median_mm')} | "
                         f"{m['combined'].get('p90_mm')} | {m['within_2sigma']} | "
                         f"{m['unplaced']} |")
        lines.append("")
    for key, title in (("channel", "Accuracy against channel (linear, one fixed channel; "
                                   "Fig. 11, combined median mm)"),
                       ("speed", "Accuracy against belt speed (linear, combined median mm)"),
                       ("distance", "Accuracy against antenna distance (circular, one "
                                    "antenna; Fig. 13, combined median mm)")):
        lines += [f"## {title}", "", "| setting | DAH | own | tags |", "|---|---|---|---|"]
        for s, c in res.get(key, {}).items():
            m = c["methods"]
            lines.append(f"| {s} | {m['DAH']['combined'].get('median_mm')} | "
                         f"{m['own']['combined'].get('median_mm')} | "
                         f"{m['own']['combined'].get('n')} |")
        lines.append("")
    tp = res["trackpoint"]
    lines += ["## Baggage order at a TrackPoint (§8; STPP Table 3: 95 %)", "",
              f"`{tp['preset']}`, {tp['seeds']} seeds, bags 10–20 cm apart at 0.3 m/s.", "",
              "| method | exact order | spacing error median (mm) | tags |", "|---|---|---|---|"]
    for k, m in tp["methods"].items():
        lines.append(f"| {k} | {m['exact_order']:.1%} | "
                     f"{m['spacing_error'].get('median_mm')} | {m['tags']} |")
    u = res["unknown"]
    lines += ["", "## Unknown track (§5, §7.2; paper: median 12.3 cm)", "",
              f"`{u['preset']}`, {u['seeds']} seeds; mean fitted speed "
              f"{u['speed_mean_m_s']} m/s (true {u['speed_true_m_s']}; Fig. 15); "
              f"{u['seconds_per_tag']} s per tag.", "",
              "| method | median (cm) | p90 (cm) | samples |", "|---|---|---|---|"]
    for k, m in u["methods"].items():
        lines.append(f"| {k} | {m['median_mm'] / 10:.1f} | {m['p90_mm'] / 10:.1f} | "
                     f"{m['n']} |")
    rt = res["realtime"]
    lines += ["", "## Real time (§4.3.2, Fig. 17; paper: 33 ms between reads, ~2.5 s to "
              "a stable position)", "",
              "| hologram | per-read median (ms) | p90 | grid cells | time to 1 cm median "
              "(s) | max | never |", "|---|---|---|---|---|---|---|"]
    for k, m in rt["methods"].items():
        lines.append(f"| {k} | {m['per_read_ms']['median']} | {m['per_read_ms']['p90']} | "
                     f"{m['grid_cells']} | {m['time_to_1cm_s']['median']} | "
                     f"{m['time_to_1cm_s']['max']} | {m['time_to_1cm_s']['never']} |")
    for rr in res.get("reruns", []):
        lines += ["", f"Rerun since: `{rr['command']}` ({rr['wall_s']:.0f} s wall, load "
                  f"average {rr['load_average_1min']})."]
    lines += ["", "## Targets (issue 12)", "", "| target | value | ok |", "|---|---|---|"]
    for k, v in res["targets"].items():
        lines.append(f"| {k} | {v['value']} | {v['ok']} |")
    lines += ["", "![CDFs](tracking_cdf.png)", ""]
    return "\n".join(lines)


def rerun(out: Path | str, only: str, *, seeds: int) -> dict:
    """Rerun one case (``trackpoint``, ``realtime``, ``channel``; ``aisle`` only copies the
    aisle target from speed.json) into an existing tracking.json and
    rewrite tracking.md (tracking_cdf.png, whose curves are not in the JSON, is kept);
    the rerun's command is listed under ``reruns``."""
    out = Path(out)
    res = json.loads((out / "tracking.json").read_text())
    t_start = time.perf_counter()
    if only == "trackpoint":
        res["trackpoint"] = trackpoint_case(seeds)
    elif only == "realtime":
        res["realtime"] = realtime_case()
    elif only == "channel":
        res["channel"] = channel_case(seeds)
    elif only != "aisle":  # aisle: only the target, copied from speed.json
        raise ValueError(f"--only must be 'trackpoint', 'realtime', 'channel' or 'aisle', "
                         f"got {only!r}")
    res.setdefault("reruns", []).append(
        {"command": f"tagorder bench tracking --only {only} --seeds {seeds}",
         "wall_s": round(time.perf_counter() - t_start, 1),
         "load_average_1min": round(os.getloadavg()[0], 2)})
    res["targets"] = targets(res, out / "speed.json")
    (out / "tracking.json").write_text(json.dumps(_strip(res), indent=1) + "\n")
    (out / "tracking.md").write_text(_md(res, res["command"]))
    return res


def run(out: Path | str = "bench/results", *, seeds: int = 10) -> dict:
    """Run every case and write tracking.json, tracking.md and tracking_cdf.png."""
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    t_start = time.perf_counter()
    res: dict[str, Any] = {"benchmark": "tracking", "command": COMMAND.format(seeds=seeds),
                           "load_average_1min_before": round(os.getloadavg()[0], 2)}
    def note(what: str) -> None:
        print(f"[{time.perf_counter() - t_start:7.1f} s] {what}", file=sys.stderr, flush=True)

    note("known linear")
    res["linear"] = known_case("tagoram-linear", seeds, METHODS)
    note("known circular")
    res["circular"] = known_case("tagoram-circular", seeds, METHODS)
    two = {"DAH": METHODS["DAH"], "own": METHODS["own"]}
    note("speed and distance sweeps")
    few = max(2, seeds // 3)
    res["speed"] = {f"{v} m/s": _strip(known_case("tagoram-linear", few, two, speed_m_s=v))
                    for v in (0.1, 0.2, 0.3)}
    res["distance"] = {}
    for d in (1.0, 2.0, 4.0):
        res["distance"][f"{d} m"] = _strip(known_case(
            "tagoram-circular", few, two, antenna_ports=(1,),
            antenna_offsets_m=((0.0, -d, 0.25),), antenna_boresights=((0.0, 1.0, 0.0),)))
    note("channels")
    res["channel"] = channel_case(few)
    note("trackpoint")
    res["trackpoint"] = trackpoint_case(seeds)
    note("unknown track")
    res["unknown"] = unknown_case(max(2, seeds // 2))
    note("real time")
    res["realtime"] = realtime_case()
    res["total_s"] = round(time.perf_counter() - t_start, 1)
    res["load_average_1min_after"] = round(os.getloadavg()[0], 2)
    res["targets"] = targets(res, out / "speed.json")
    _plot(res, out / "tracking_cdf.png")
    (out / "tracking.json").write_text(json.dumps(_strip(res), indent=1) + "\n")
    (out / "tracking.md").write_text(_md(res, res["command"]))
    return _strip(res)


if __name__ == "__main__":  # pragma: no cover
    args = sys.argv[1:]
    n = int(args[args.index("--seeds") + 1]) if "--seeds" in args else 10
    dest = next((a for a in args if not a.startswith("--") and not a.isdigit()),
                "bench/results")
    print(json.dumps(run(dest, seeds=n)["targets"], indent=1))
