"""``tagorder bench shifts``: how much of each tag's phase error looks like a shift of the tag?

A tag's direction-dependent phase error (issue 9: smooth in the reader position, the same
on every channel and at every depth) has a part that looks exactly like a shift of the tag:
to first order a tag moved by δ along the shelf changes the phase of a read by
−k·u·δ (k = 4π f / c, u the sine of the reader's direction from the shelf normal), so in the
reads of one pass an error with a component along that signature cannot be told from the
tag standing δ further on. This bench measures that component for every tag at its true
position, how much of ``default``'s error it explains, and the order it leaves.

Apparent shift (:func:`apparent_shifts`)
    The least-squares projection of the tag's residual phase at its true position
    (:func:`tagorder.bench.realism.residual_curves`: per row (antenna, channel) and 2 cm
    reader location, after one offset per row) onto the shift's signature:

        R[row, loc] ≈ o_row − k_row · (u_loc · δx + c_loc · δy),   c = cos of the angle,

    the row offsets o_row and (``depth="free"``) the depth change δy fitted with it;
    ``depth="known"`` holds the depth at the truth. It is the first-order displacement of
    the peak of a flat per-row coherent fit started at the truth. **A reference, not a
    bound**: a method that weighs the locations differently (``default``'s differential
    pairs and angle taper) projects the same error differently and can be displaced less
    (on real D2 test ``default`` orders 0.953 exactly where the tags at truth + shift order
    0.859), and a method can also do worse (wrong peaks, noise).
Relative shift
    Each run's shifts less their median: an order sees only differences between tags. A
    run of few tags loses to that median more than its share (D1 test's runs have 3 tags,
    so a third of its relative shifts are 0 and its rms reads low by about a tenth).
Order at truth + shift (``shifted``)
    The exact order of each run's own tags placed at truth + apparent shift.
Independent-shift order at a spacing (:func:`independent_shift_exact`)
    Rows of :data:`ROW_BOOKS` books, gaps uniform in [lo, hi], each book displaced by a
    relative shift drawn (with replacement) from the measured ones: the share of books whose
    rank in the displaced row is their true rank. The draws are independent between books;
    ``adjacent_corr`` is the measured correlation of true neighbours' shifts (the real
    sets' neighbours are 8 cm apart: how books 1–3 cm apart correlate is not measured, and
    a positive correlation orders better than these rows).

Nothing of a recording is written: the report holds aggregates only.
"""

from __future__ import annotations

import json
import math
import time
from pathlib import Path
from typing import Any

import numpy as np

from tagorder import C_M_S
from tagorder.model import Bundle

ROW_BOOKS = 20
"""Books per independent-shift row (:func:`independent_shift_exact`), as the bench's
simulated shelves."""

SPACINGS_M = ((0.01, 0.03), (0.03, 0.06), (0.08, 0.08))
"""Gap ranges (lo, hi) of the independent-shift rows: issue 9's 1–3 and 3–6 cm, and the real
recordings' 8 cm."""

MIN_POINTS = 10
"""Fewest (row, location) residuals beyond the fit's unknowns (one offset per row, the
shift, the depth) for a tag's shift; fewer gives NaN."""

ROBOT_SETTINGS = ("matched 1-3 cm", "matched 3-6 cm", "prevalent 1-3 cm", "cluttered 1-3 cm")
"""``bench accuracy`` settings measured beside the real sets."""

ROOMS = ("matched", "prevalent", "cluttered")
"""Simulated rooms at the D2 geometry (preset ``adarf-d2``), beside the real sets."""

SET_DISTANCES_M = (0.5, 0.6, 0.7, 0.8)
"""Distances of a simulated *set*: one seed (one row of tags, their phase patterns, the
shelf's reflectors) recorded again at each, as a real set is one row of physical tags
recorded run after run at 0.45–0.9 m (:func:`tag_persistence`)."""

MIN_COMMON_TAGS = 5
"""Fewest physical tags two real sets share for the correlation of their shifts (with 3, a
correlation of ±0.96 comes by chance one time in five)."""


def apparent_shifts(bundle: Bundle, *, depth: str = "free") -> np.ndarray:
    """Apparent along-shelf displacement of each truth tag (module docstring), metres.

    Parameters
    ----------
    bundle : Bundle
        With ``truth``.
    depth : {"free", "known"}
        Whether the depth change is fitted with the shift or held at the truth.

    Returns
    -------
    ndarray, shape (n_truth_tags,)
        In true order (``truth.rank``); NaN for a tag with fewer than :data:`MIN_POINTS`
        residuals.
    """
    from tagorder.bench.realism import residual_curves

    if depth not in ("free", "known"):
        raise ValueError(f"depth must be 'free' or 'known', got {depth!r}")
    c = residual_curves(bundle)
    k_row = 4 * np.pi * np.array([f for _, f in c.rows]) / C_M_S
    out = np.full(len(c.x_m), np.nan)
    for t in range(len(c.x_m)):
        res = c.residual_rad[t]
        rr, ll = np.nonzero(np.isfinite(res))
        n_rows = len(np.unique(rr))
        if len(rr) < MIN_POINTS + n_rows + (2 if depth == "free" else 1):
            continue  # not MIN_POINTS more residuals than unknowns
        dx = c.loc_x_m[ll] - c.x_m[t]
        dist = np.hypot(dx, c.range_m[t])
        rows, ri = np.unique(rr, return_inverse=True)
        cols = [np.eye(len(rows))[ri], (-k_row[rr] * dx / dist)[:, None]]
        if depth == "free":
            cols.append((-k_row[rr] * c.range_m[t] / dist)[:, None])
        design = np.hstack(cols)
        beta = np.linalg.lstsq(design, res[rr, ll], rcond=None)[0]
        out[t] = beta[len(rows)]
    return out


def relative(shifts: np.ndarray) -> np.ndarray:
    """``shifts`` less their median (NaN kept): what an order sees of one run's shifts."""
    s = np.asarray(shifts, dtype=float)
    fin = np.isfinite(s)
    return s - np.median(s[fin]) if fin.any() else s


def independent_shift_exact(rel_shifts_m: np.ndarray, lo_m: float, hi_m: float, *,
                  n_books: int = ROW_BOOKS, draws: int = 4000, seed: int = 0) -> float:
    """Exact-order share of rows of ``n_books`` books with gaps uniform in [lo, hi], each
    displaced by a shift drawn from ``rel_shifts_m`` (module docstring)."""
    s = np.asarray(rel_shifts_m, dtype=float)
    s = s[np.isfinite(s)]
    if len(s) == 0:
        raise ValueError("no finite shifts to draw from")
    if not 0 <= lo_m <= hi_m:
        raise ValueError(f"need 0 <= lo <= hi, got {lo_m!r}, {hi_m!r}")
    rng = np.random.default_rng(seed)
    x = np.cumsum(rng.uniform(lo_m, hi_m, (draws, n_books)), axis=1)
    xa = x + rng.choice(s, (draws, n_books))
    ranks = np.argsort(np.argsort(xa, axis=1), axis=1)
    return float(np.mean(ranks == np.arange(n_books)[None, :]))


def _exact_of(truth_x_m: np.ndarray, placed_x_m: np.ndarray) -> float:
    """Share of tags (true order) whose rank among the placed ones by ``placed_x_m`` is
    their true rank; an unplaced tag (NaN) counts as wrong, as in ``score_result``."""
    fin = np.isfinite(placed_x_m)
    if not fin.any():
        return 0.0
    t_rank = np.argsort(np.argsort(truth_x_m[fin]))
    p_rank = np.argsort(np.argsort(placed_x_m[fin]))
    return float(np.sum(t_rank == p_rank) / len(truth_x_m))


def _truth_x(bundle: Bundle) -> tuple[np.ndarray, list[str]]:
    truth = bundle.truth
    order = np.argsort(truth.rank)
    xyz = np.asarray(truth.xyz_m, dtype=float)[order]
    if np.ptp(xyz[:, 2]) > 0.1:
        raise ValueError("the shifts bench takes one row of tags (truth heights span "
                         f"{np.ptp(xyz[:, 2]):.2f} m)")
    return xyz[:, 0], [str(e).upper() for e in np.asarray(truth.epc)[order]]


def bundle_stats(bundle: Bundle, method: str = "default") -> dict[str, Any]:
    """One run's shifts (both depths), ``method``'s along-shelf errors and both exact
    orders (placed at the truth plus the shift, and by ``method``)."""
    from tagorder.pipeline import locate_bundle

    x_true, epcs = _truth_x(bundle)
    free = apparent_shifts(bundle, depth="free")
    known = apparent_shifts(bundle, depth="known")
    res = locate_bundle(bundle, method)
    est = {t.epc.upper(): t.x_m for t in res.tags if t.x_m is not None}
    x_m = np.array([est.get(e, np.nan) for e in epcs], dtype=float)
    return {"tags": epcs,
            "shift_free_m": relative(free).tolist(), "shift_known_m": relative(known).tolist(),
            "error_m": relative(x_m - x_true).tolist(),
            "exact_shifted_free": _exact_of(x_true, x_true + free),
            "exact_shifted_known": _exact_of(x_true, x_true + known),
            "exact_method": _exact_of(x_true, x_m)}


def _rms(v: np.ndarray) -> float:
    v = v[np.isfinite(v)]
    return float(np.sqrt(np.mean(v ** 2))) if len(v) else float("nan")


def _corr(a: np.ndarray, b: np.ndarray) -> float | None:
    """Pearson correlation over the entries finite in both (None: fewer than 3, or one
    side constant)."""
    ok = np.isfinite(a) & np.isfinite(b)
    if ok.sum() < 3 or np.std(a[ok]) == 0 or np.std(b[ok]) == 0:
        return None
    return round(float(np.corrcoef(a[ok], b[ok])[0, 1]), 3)


def _adjacent_corr(per_run: list[np.ndarray]) -> float | None:
    """Correlation of the shifts of true neighbours, pooled over runs."""
    return _corr(np.concatenate([v[:-1] for v in per_run]),
                 np.concatenate([v[1:] for v in per_run]))


def summarise(runs: list[dict[str, Any]]) -> dict[str, Any]:
    """Pooled statistics of :func:`bundle_stats` results (one set or setting)."""
    out: dict[str, Any] = {"runs": len(runs)}
    err = np.concatenate([np.asarray(r["error_m"], float) for r in runs])
    for d in ("free", "known"):
        s = np.concatenate([np.asarray(r[f"shift_{d}_m"], float) for r in runs])
        fin = s[np.isfinite(s)]
        out[d] = {
            "tags": int(len(fin)),
            "rms_cm": round(100 * _rms(s), 2),
            "mad_cm": round(148.26 * float(np.median(np.abs(fin))), 2) if len(fin) else None,
            "adjacent_corr": _adjacent_corr([np.asarray(r[f"shift_{d}_m"], float)
                                             for r in runs]),
            "corr_with_error": _corr(s, err),
            "exact_shifted": round(float(np.mean([r[f"exact_shifted_{d}"] for r in runs])), 4),
            "independent": {f"{100 * lo:g}-{100 * hi:g} cm" if lo != hi else f"{100 * lo:g} cm":
                        round(independent_shift_exact(fin, lo, hi), 4) for lo, hi in SPACINGS_M}
            if len(fin) else {},
        }
    out["error_rms_cm"] = round(100 * _rms(err), 2)
    out["exact_method"] = round(float(np.mean([r["exact_method"] for r in runs])), 4)
    return out


def _tag_shifts(runs: list[dict[str, Any]], depth: str) -> dict[str, list[float]]:
    """Each tag's finite shifts (m) over ``runs`` (:func:`bundle_stats` results) at
    ``depth`` (``'free'`` or ``'known'``), by its key in ``tags``."""
    out: dict[str, list[float]] = {}
    for r in runs:
        for k, v in zip(r["tags"], r[f"shift_{depth}_m"], strict=True):
            if v is not None and math.isfinite(v):
                out.setdefault(str(k), []).append(v)
    return out


def tag_persistence(runs: list[dict[str, Any]]) -> dict[str, Any]:
    """How much of the shift stays with the physical tag over the runs of one set.

    A set's runs hold the same physical tags (by ``tags``: EPCs for a real set, seed and
    EPC for a simulated one), in the same order and at about the same places, recorded at
    several distances. An ICC near 1 is a shift that no repeated pass at another distance
    averages out (whether it is the tag's own or its place's, one set cannot tell:
    :func:`cross_set_correlation`).

    Parameters
    ----------
    runs : list of dict
        :func:`bundle_stats` results, each with ``tags`` and the two depths' shifts (m).

    Returns
    -------
    dict
        Per depth (``'free'``, ``'known'``): ``icc`` the shifts' intra-tag correlation
        (one-way ANOVA, :func:`tagorder.score.cluster_icc`; None where no tag has two
        finite shifts, or there is one tag), ``sd_cm`` their sd (cm), ``tags`` and
        ``values`` counted.
    """
    from tagorder.score import cluster_icc

    out: dict[str, Any] = {}
    for d in ("free", "known"):
        by_tag = _tag_shifts(runs, d)
        keys = [k for k, v in by_tag.items() for _ in v]
        vals = [x for v in by_tag.values() for x in v]
        names, label = np.unique(np.asarray(keys, dtype=object).astype(str),
                                 return_inverse=True)
        repeated = bool(vals) and int(np.bincount(label).max()) >= 2
        icc = cluster_icc(np.asarray(vals, dtype=float), label) if repeated else float("nan")
        out[d] = {"icc": None if not math.isfinite(icc) else round(icc, 3),
                  "sd_cm": round(100 * float(np.std(vals)), 2) if vals else None,
                  "tags": int(len(names)), "values": len(vals)}
    return out


def cross_set_correlation(per_set: dict[str, list[dict[str, Any]]]) -> list[dict[str, Any]]:
    """For each pair of real sets sharing at least :data:`MIN_COMMON_TAGS` physical tags
    (EPCs): the correlation, over those tags, of each tag's mean shift in one set with its
    mean shift in the other, per depth.

    The recordings hold the same tags in the same order on other days; D2 train and D2
    test at about the same places, D3 train at other spacings (4–10 cm against 8) and so
    other places. A shift that stays with a tag from set to set is not one day's hand
    placement; it is the tag's own or that of its mounting and neighbours, which the same
    order in every set cannot separate.

    Parameters
    ----------
    per_set : dict
        Set name -> its runs' :func:`bundle_stats` results.

    Returns
    -------
    list of dict
        Per pair: ``sets`` (the two names), and per depth (``'free'``, ``'known'``)
        ``{"corr": …, "tags": …}`` (the correlation, None with fewer than 3 tags or no
        spread, and the tags it is over).
    """
    means: dict[str, dict[str, dict[str, float]]] = {}
    for name, runs in per_set.items():
        means[name] = {}
        for d in ("free", "known"):
            means[name][d] = {k: float(np.mean(v)) for k, v in _tag_shifts(runs, d).items()}
    out = []
    names = sorted(per_set)
    for i, a in enumerate(names):
        for b in names[i + 1:]:
            common = sorted(set(means[a]["free"]) & set(means[b]["free"]))
            if len(common) < MIN_COMMON_TAGS:
                continue
            row: dict[str, Any] = {"sets": [a, b]}
            for d in ("free", "known"):
                ca = [k for k in common if k in means[a][d] and k in means[b][d]]
                row[d] = {"corr": _corr(np.array([means[a][d][k] for k in ca]),
                                        np.array([means[b][d][k] for k in ca])),
                          "tags": len(ca)}
            out.append(row)
    return out


def _real_job(path: str, _seed: int) -> dict[str, Any]:
    from tagorder.io import load_bundle

    return bundle_stats(load_bundle(path))


def _sim_job(job: tuple[str, str, dict[str, Any]], seed: int) -> dict[str, Any]:
    from tagorder import sim

    preset, _label, overrides = job
    ov = dict(overrides)
    if ov.get("n_misplaced") == -1:
        ov["n_misplaced"] = 1 + seed % 3
    return bundle_stats(sim.simulate(preset, seed=seed, **ov))


def _sim_set_job(job: tuple[str, float], seed: int) -> dict[str, Any]:
    """One run of a simulated set: the seed's row at one distance, its tags keyed by seed."""
    from tagorder import sim

    room, distance_m = job
    r = bundle_stats(sim.simulate("adarf-d2", seed=seed, environment=room,
                                  shelf_distance_m=distance_m))
    r["tags"] = [f"{seed}:{e}" for e in r["tags"]]
    return r


def run(out: Path, data: Path | None, *, sets: list[str] | None = None,
        max_runs: int | None = None, sim_seeds: int = 12, robot_seeds: int = 20,
        set_seeds: int = 6, seed0: int = 1000, workers: int = 2) -> dict[str, Any]:
    """Apparent shifts and the orders they leave on the real sets, the simulated rooms at
    the D2 geometry and the simulated robot settings; writes ``shifts.md`` and
    ``shifts.json``.

    Parameters
    ----------
    data : Path or None
        Converted real sets (``tagorder import --format adarf``); None: simulated only.
    sets : list of str, optional
        Real sets; default every folder of ``data`` with truth.
    max_runs : int, optional
        At most this many runs per real set (evenly spaced).
    sim_seeds, robot_seeds : int
        Scenes per simulated room (D2 geometry) and per robot setting.
    set_seeds : int
        Simulated *sets* per room (:data:`SET_DISTANCES_M`, :func:`tag_persistence`);
        0: none.
    seed0 : int
        First seed of the simulated scenes (the bench's own seeds, not ``bench
        accuracy``'s 0–19).
    """
    from tagorder.bench._pool import run_scenes
    from tagorder.bench.accuracy import settings
    from tagorder.bench.real import evenly_spaced, experiments

    if set_seeds < 0:
        raise ValueError(f"set_seeds must be at least 0, got {set_seeds}")
    t0 = time.perf_counter()
    rep: dict[str, Any] = {"real": {}, "rooms": {}, "robot": {}, "persistence": {},
                           "cross_set": []}
    per_set: dict[str, list[dict[str, Any]]] = {}
    if data is not None:
        found = experiments(Path(data))
        unknown = sorted(set(sets or []) - set(found))
        if unknown:
            raise ValueError(f"no converted set(s) {unknown} with truth.json under {data}; "
                             f"have {sorted(found)}")
        for s in sets or sorted(found):
            runs = evenly_spaced(found[s], max_runs)
            per_set[s] = run_scenes(_real_job, [(str(p), 0) for p in runs], workers=workers)
            rep["real"][s] = summarise(per_set[s])
            rep["persistence"][s] = tag_persistence(per_set[s])
        rep["cross_set"] = cross_set_correlation(per_set)
    seeds = range(seed0, seed0 + sim_seeds)
    for room in ROOMS:
        job = ("adarf-d2", room, {"environment": room})
        rep["rooms"][room] = summarise(run_scenes(_sim_job, [(job, s) for s in seeds],
                                                  workers=workers))
    for room in ROOMS if set_seeds > 0 else ():
        jobs = [((room, d), s) for s in range(seed0, seed0 + set_seeds)
                for d in SET_DISTANCES_M]
        rep["persistence"][f"sim {room}"] = tag_persistence(
            run_scenes(_sim_set_job, jobs, workers=workers))
    by_name = {s.name: s for s in settings()}
    for name in ROBOT_SETTINGS:
        st = by_name[name]
        job = (st.preset, name, dict(st.overrides))
        rep["robot"][name] = summarise(run_scenes(
            _sim_job, [(job, s) for s in range(seed0, seed0 + robot_seeds)], workers=workers))
    rep["command"] = ("tagorder bench shifts" + (" --data DATA" if data is not None else "")
                      + "".join(f" --set {s}" for s in sets or [])
                      + (f" --max-runs {max_runs}" if max_runs else "")
                      + f" --sim-seeds {sim_seeds} --robot-seeds {robot_seeds}"
                      + f" --set-seeds {set_seeds}")
    rep["wall_s"] = round(time.perf_counter() - t0, 1)
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    (out / "shifts.json").write_text(json.dumps(_finite(rep), indent=1, ensure_ascii=False))
    (out / "shifts.md").write_text(markdown(rep))
    return rep


def _finite(v: Any) -> Any:
    """``v`` with every non-finite float as None (JSON has no NaN)."""
    if isinstance(v, dict):
        return {k: _finite(x) for k, x in v.items()}
    if isinstance(v, list | tuple):
        return [_finite(x) for x in v]
    if isinstance(v, float) and not math.isfinite(v):
        return None
    return v


def _f(v: Any, nd: int = 3) -> str:
    return "–" if v is None or (isinstance(v, float) and not np.isfinite(v)) else f"{v:.{nd}f}"


def markdown(rep: dict[str, Any]) -> str:
    spac = [f"{100 * lo:g}-{100 * hi:g} cm" if lo != hi else f"{100 * lo:g} cm"
            for lo, hi in SPACINGS_M]
    lines = ["# Apparent shifts: the part of each tag's phase error that looks like a shift\n",
             f"Command: `{rep['command']}` ({rep['wall_s']} s). Definitions: "
             "`src/tagorder/bench/shifts.py` (a reference, not a bound: a method that weighs "
             "the reader locations otherwise is displaced otherwise). Shifts are each run's "
             "less their median (cm); *adj.* = correlation of true neighbours' shifts; "
             "*corr* = correlation of the shifts with `default`'s errors (each run's less "
             "their median); *shifted* = exact order of the runs' tags at truth + shift; "
             f"*indep.* = exact order of rows of {ROW_BOOKS} books at that spacing, each "
             "displaced by a measured shift drawn independently; *default* = `default`'s "
             "exact order on the same runs and its error rms (cm).\n"]
    for group, title in (("real", "Real recordings"),
                         ("rooms", "Simulated rooms, D2 geometry (`adarf-d2`)"),
                         ("robot", "Simulated robot settings (`bench accuracy`'s)")):
        if not rep[group]:
            continue
        lines += [f"\n## {title}\n",
                  "| set | runs | depth | tags | shift rms | MAD | adj. | corr | shifted | "
                  + " | ".join(f"indep. {s}" for s in spac) + " | default | error rms |",
                  "|---|---|---|---|---|---|---|---|---|" + "---|" * len(spac) + "---|---|"]
        for name, r in rep[group].items():
            for d in ("free", "known"):
                q = r[d]
                lines.append(
                    f"| {name} | {r['runs']} | {d} | {q['tags']} | {_f(q['rms_cm'], 2)} | "
                    f"{_f(q['mad_cm'], 2)} | {_f(q['adjacent_corr'], 2)} | "
                    f"{_f(q['corr_with_error'], 2)} | {_f(q['exact_shifted'])} | "
                    + " | ".join(_f(q["independent"].get(s)) for s in spac)
                    + f" | {_f(r['exact_method'])} | {_f(r['error_rms_cm'], 2)} |")
    if rep.get("persistence"):
        d_list = ", ".join(f"{d:g}" for d in SET_DISTANCES_M)
        lines += ["\n## Is the shift the tag's own?\n",
                  "Over the runs of one set (one row of physical tags recorded again at "
                  "several distances), the share of the shifts' variance that stays with "
                  "the tag: their intra-tag correlation (one-way ANOVA, "
                  "`tag_persistence`), and their sd (cm). A simulated set is one seed "
                  f"(`adarf-d2`: its tags, patterns and reflectors) at {d_list} m.\n",
                  "| set | tags | shifts | ICC free | ICC known | sd free | sd known |",
                  "|---|---|---|---|---|---|---|"]
        for name, p in rep["persistence"].items():
            lines.append(f"| {name} | {p['free']['tags']} | {p['free']['values']} | "
                         f"{_f(p['free']['icc'], 2)} | {_f(p['known']['icc'], 2)} | "
                         f"{_f(p['free']['sd_cm'], 2)} | {_f(p['known']['sd_cm'], 2)} |")
    if rep.get("cross_set"):
        lines += ["\nThe same physical tags (EPCs) in other real sets, sharing at least "
                  f"{MIN_COMMON_TAGS}: other days, the same order; D2 train and D2 test at "
                  "about the same places, D3 train at other spacings (4-10 cm) and so other "
                  "places. The correlation over them of each tag's mean shift in one set "
                  "with its mean shift in the other (`cross_set_correlation`).\n",
                  "| sets | tags | corr free | corr known |", "|---|---|---|---|"]
        for row in rep["cross_set"]:
            lines.append(f"| {row['sets'][0]} / {row['sets'][1]} | {row['free']['tags']} | "
                         f"{_f(row['free']['corr'], 2)} | {_f(row['known']['corr'], 2)} |")
    return "\n".join(lines) + "\n"
