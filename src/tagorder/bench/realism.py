"""``tagorder bench realism``: is the simulator as hard as the real rooms?

Statistics of the phase error that any bundle with ``truth.json`` shows, computed the same
way for a real recording and a simulated one, so the two can be printed side by side.

The reads are grouped by *reader location*: the antenna's x (survey frame) binned at
``step_m`` (the AdaRF recordings stop every 2 cm), per antenna port. For each truth tag and
each *row* (antenna port, channel):

``spread``
    within one location, the rms of the wrapped deviations of the repeated reads from
    their circular mean (locations with >= 2 reads); the median over (tag, row, location)
    groups is reported (rad).
``residual``
    per location, the circular mean phase minus the direct-path phase ``4 pi f d / c`` at
    the *true* tag position, minus one best offset per row (the circular mean of the
    differences over the row's locations), wrapped; its rms over the tag's locations and
    rows (rad, one value per tag).
``step``
    the rms of the wrapped change of that residual between adjacent locations (bins one
    ``step_m`` apart; rad, one value per tag).
``corr_adjacent``, ``corr_two``, ``corr_four``
    Pearson correlation of the residual curves (over the locations both tags have, per
    row, averaged over rows) of tags 1, 2 and 4 places apart in the true order.
``residual_by_u``, ``step_by_u``
    ``residual`` and ``step`` per band of ``|u|`` (:data:`U_EDGES`), u the sine of the
    angle between the reader's direction seen from the tag and the normal to the antenna
    track: the error's profile over the viewing angle (median over tags of each tag's rms
    in the band). On the real recordings the rms grows 2.4-3.2x and the step 3.1-3.8x
    from broadside to |u| = 0.6-0.75;
    a method of phase differences between nearby locations (``default``, AdaRF's L1)
    weighs broadside most, one offset per row over the aperture (DAH, MobiTagbot) the
    edges, so the profile decides which of them a room favours.
``corr_shifted``
    tag i's curve against tag i+1's shifted by their true spacing (rounded to bins), i.e.
    the two compared at the same reader position *relative to the tag*: a pattern shared
    by all tags (an antenna pattern, a common reflector geometry) makes this large.

Residual curves are wrapped to (-pi, pi] about their row offset; where the residual rms
is near 1 rad some samples wrap and the correlations are slightly underestimated for
real and simulated data alike.
"""

from __future__ import annotations

import json
import time
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

import numpy as np

from tagorder import C_M_S
from tagorder.model import Bundle

MIN_COMMON = 8
"""Fewest common locations for a correlation of two residual curves."""

U_EDGES = (0.0, 0.15, 0.3, 0.45, 0.6, 0.75)
"""Bands of |u| (sine of the viewing angle) of ``residual_by_u`` and ``step_by_u``."""


def _wrap(x: np.ndarray) -> np.ndarray:
    return np.angle(np.exp(1j * x))


@dataclass
class TagCurves:
    """One bundle's residual curves at the true positions.

    Attributes
    ----------
    x_m : ndarray, shape (n_tags,)
        True along-shelf position of each truth tag, in true order.
    rows : list of tuple
        (antenna port, frequency in Hz) of each row.
    residual_rad : ndarray, shape (n_tags, n_rows, n_loc)
        Residual phase per location (NaN where the tag has no read there).
    spreads_rad : ndarray, shape (n_groups,)
        Within-location rms spread of each (tag, row, location) group with >= 2 reads.
    loc_x_m : ndarray, shape (n_loc,)
        Along-track position of each location bin's centre.
    range_m : ndarray, shape (n_tags,)
        Each tag's distance from the antenna track (the median antenna y and z).
    """

    x_m: np.ndarray
    rows: list[tuple[int, float]]
    residual_rad: np.ndarray
    spreads_rad: np.ndarray
    loc_x_m: np.ndarray
    range_m: np.ndarray

    def abs_u(self) -> np.ndarray:
        """|u| of every (tag, location), shape (n_tags, n_loc)."""
        dx = self.loc_x_m[None, :] - self.x_m[:, None]
        return np.abs(dx) / np.maximum(np.hypot(dx, self.range_m[:, None]), 1e-9)


def truth_tag_reads(bundle: Bundle, reads) -> tuple[np.ndarray, list[tuple[int, np.ndarray]]]:
    """The truth tags of ``bundle`` in true order and the indices of their reads.

    Returns
    -------
    tag_xyz_m : ndarray, shape (n_truth, 3)
        True positions, in true order.
    tag_reads : list of (int, ndarray)
        (position in true order, indices into ``reads``) of every truth tag with reads.
    """
    truth = bundle.truth
    order = np.argsort(truth.rank)
    epcs = [str(e).upper() for e in np.asarray(truth.epc)[order]]
    index_of = {str(e): i for i, e in enumerate(reads.epcs)}
    out = []
    for t, epc in enumerate(epcs):
        if epc in index_of:
            m = np.flatnonzero(reads.epc_index == index_of[epc])
            if len(m):
                out.append((t, m))
    return np.asarray(truth.xyz_m, dtype=float)[order], out


def residual_curves(bundle: Bundle, *, step_m: float = 0.02) -> TagCurves:
    """Residual phase curves of every truth tag of ``bundle`` (see the module docstring).

    Parameters
    ----------
    bundle : Bundle
        With ``truth``; antenna positions are resolved from the poses when missing.
    step_m : float
        Location bin along x (m).

    Raises
    ------
    ValueError
        The bundle has no truth, or none of the truth tags was read.
    """
    if bundle.truth is None:
        raise ValueError("realism statistics need a bundle with truth.json")
    reads = bundle.reads
    if reads.antenna_xyz_m is None:
        from tagorder.model.geometry import resolve_antenna_positions

        reads = resolve_antenna_positions(reads, bundle.poses, bundle.survey)
    tag_xyz, tag_reads = truth_tag_reads(bundle, reads)
    ant = reads.antenna_xyz_m
    loc = np.round(ant[:, 0] / step_m).astype(np.int64)
    lo, hi = int(loc.min()), int(loc.max())
    n_loc = hi - lo + 1
    rows = sorted({(int(a), float(f)) for a, f in zip(reads.antenna, reads.frequency_hz,
                                                      strict=True)})
    row_of = {r: i for i, r in enumerate(rows)}
    row_idx = np.array([row_of[(int(a), float(f))] for a, f in
                        zip(reads.antenna, reads.frequency_hz, strict=True)])
    n_rows = len(rows)
    res = np.full((len(tag_xyz), n_rows, n_loc), np.nan)
    spreads: list[np.ndarray] = []
    any_read = False
    for t, m in tag_reads:
        any_read = True
        key = row_idx[m] * n_loc + (loc[m] - lo)
        uniq, inv, cnt = np.unique(key, return_inverse=True, return_counts=True)
        z = np.bincount(inv, np.cos(reads.phase_rad[m]), len(uniq)) + 1j * np.bincount(
            inv, np.sin(reads.phase_rad[m]), len(uniq))
        dev = _wrap(reads.phase_rad[m] - np.angle(z)[inv])
        sq = np.bincount(inv, dev**2, len(uniq))
        many = cnt >= 2
        spreads.append(np.sqrt(sq[many] / cnt[many]))
        # mean antenna position and frequency per group -> direct-path phase
        pos = np.stack([np.bincount(inv, ant[m, k], len(uniq)) / cnt for k in range(3)], 1)
        f = np.bincount(inv, reads.frequency_hz[m], len(uniq)) / cnt
        d = np.linalg.norm(pos - tag_xyz[t], axis=1)
        r = np.angle(z * np.exp(-1j * 4 * np.pi * f * d / C_M_S))
        g_row, g_loc = uniq // n_loc, uniq % n_loc
        for k in np.unique(g_row):
            sel = g_row == k
            off = np.angle(np.exp(1j * r[sel]).sum())
            res[t, k, g_loc[sel]] = _wrap(r[sel] - off)
    if not any_read:
        raise ValueError("none of the truth tags was read")
    sp = np.concatenate(spreads) if spreads else np.zeros(0)
    track_yz = np.median(ant[:, 1:], axis=0)
    return TagCurves(x_m=tag_xyz[:, 0], rows=rows, residual_rad=res, spreads_rad=sp,
                     loc_x_m=(np.arange(n_loc) + lo) * step_m,
                     range_m=np.linalg.norm(tag_xyz[:, 1:] - track_yz, axis=1))


def _corr(a: np.ndarray, b: np.ndarray) -> float:
    """Mean over rows of the Pearson correlation of two (n_rows, n_loc) curves."""
    vals = []
    for ra, rb in zip(a, b, strict=True):
        ok = np.isfinite(ra) & np.isfinite(rb)
        if ok.sum() < MIN_COMMON:
            continue
        x, y = ra[ok] - ra[ok].mean(), rb[ok] - rb[ok].mean()
        den = np.sqrt((x * x).sum() * (y * y).sum())
        if den > 0:
            vals.append(float((x * y).sum() / den))
    return float(np.mean(vals)) if vals else float("nan")


def _shift(curve: np.ndarray, s: int) -> np.ndarray:
    """``out[..., l] = curve[..., l + s]`` (NaN outside)."""
    out = np.full_like(curve, np.nan)
    n = curve.shape[-1]
    if s >= 0:
        out[..., : n - s] = curve[..., s:]
    else:
        out[..., -s:] = curve[..., : n + s]
    return out


def curve_stats(c: TagCurves, *, step_m: float = 0.02) -> dict[str, list[float]]:
    """Per-tag and per-pair values of one bundle's curves (lists, to pool over bundles)."""
    out: dict[str, list[float]] = {"residual": [], "step": [], "corr_adjacent": [],
                                   "corr_two": [], "corr_four": [], "corr_shifted": []}
    n_u = len(U_EDGES) - 1
    for k in range(n_u):
        out[f"residual_u{k}"] = []
        out[f"step_u{k}"] = []
    abs_u = c.abs_u()
    for t in range(len(c.x_m)):
        r = c.residual_rad[t]
        if np.isfinite(r).sum() < MIN_COMMON:
            continue
        out["residual"].append(float(np.sqrt(np.nanmean(r**2))))
        dr = _wrap(np.diff(r, axis=1))
        if np.isfinite(dr).any():
            out["step"].append(float(np.sqrt(np.nanmean(dr**2))))
        band = np.digitize(abs_u[t], U_EDGES) - 1
        band_step = np.digitize(0.5 * (abs_u[t, 1:] + abs_u[t, :-1]), U_EDGES) - 1
        for k in range(n_u):
            v = r[:, band == k]
            v = v[np.isfinite(v)]
            if len(v) >= MIN_COMMON:
                out[f"residual_u{k}"].append(float(np.sqrt(np.mean(v**2))))
            v = dr[:, band_step == k]
            v = v[np.isfinite(v)]
            if len(v) >= MIN_COMMON:
                out[f"step_u{k}"].append(float(np.sqrt(np.mean(v**2))))
    n = len(c.x_m)
    for gap, name in ((1, "corr_adjacent"), (2, "corr_two"), (4, "corr_four")):
        for t in range(n - gap):
            v = _corr(c.residual_rad[t], c.residual_rad[t + gap])
            if np.isfinite(v):
                out[name].append(v)
    for t in range(n - 1):
        s = int(round((c.x_m[t + 1] - c.x_m[t]) / step_m))
        v = _corr(c.residual_rad[t], _shift(c.residual_rad[t + 1], s))
        if np.isfinite(v):
            out["corr_shifted"].append(v)
    return out


@dataclass
class RealismStats:
    """Statistics pooled over bundles (rad; correlations dimensionless).

    ``*_q`` are the 25th and 75th percentiles over tags (or tag pairs).
    """

    bundles: int
    tags: int
    spread_rad: float
    residual_rad: float
    residual_q: tuple[float, float]
    step_rad: float
    step_q: tuple[float, float]
    corr_adjacent: float
    corr_two: float
    corr_four: float
    corr_shifted: float
    corr_adjacent_q: tuple[float, float]
    residual_by_u: list[float]
    step_by_u: list[float]

    def as_dict(self) -> dict[str, Any]:
        return asdict(self)


def pooled_stats(bundles: list[Bundle], *, step_m: float = 0.02) -> RealismStats:
    """:class:`RealismStats` over ``bundles`` (median per-tag residual and step, mean
    correlations over tag pairs, median within-location spread)."""
    acc: dict[str, list[float]] = {}
    spreads = []
    for b in bundles:
        c = residual_curves(b, step_m=step_m)
        spreads.append(c.spreads_rad)
        for k, v in curve_stats(c, step_m=step_m).items():
            acc.setdefault(k, []).extend(v)

    def med(k: str) -> float:
        return float(np.median(acc[k])) if acc.get(k) else float("nan")

    def mean(k: str) -> float:
        return float(np.mean(acc[k])) if acc.get(k) else float("nan")

    def q(k: str) -> tuple[float, float]:
        if not acc.get(k):
            return (float("nan"), float("nan"))
        return (float(np.percentile(acc[k], 25)), float(np.percentile(acc[k], 75)))

    sp = np.concatenate(spreads) if spreads else np.zeros(0)
    return RealismStats(
        bundles=len(bundles), tags=len(acc.get("residual", [])),
        spread_rad=float(np.median(sp)) if len(sp) else float("nan"),
        residual_rad=med("residual"), residual_q=q("residual"),
        step_rad=med("step"), step_q=q("step"),
        corr_adjacent=mean("corr_adjacent"), corr_two=mean("corr_two"),
        corr_four=mean("corr_four"), corr_shifted=mean("corr_shifted"),
        corr_adjacent_q=q("corr_adjacent"),
        residual_by_u=[med(f"residual_u{k}") for k in range(len(U_EDGES) - 1)],
        step_by_u=[med(f"step_u{k}") for k in range(len(U_EDGES) - 1)])


STAT_ROWS = [
    ("within-location spread (rad, median)", "spread_rad"),
    ("residual rms at true position (rad, median tag)", "residual_rad"),
    ("change between adjacent locations (rad rms, median tag)", "step_rad"),
    ("correlation, adjacent tags", "corr_adjacent"),
    ("correlation, tags two apart", "corr_two"),
    ("correlation, tags four apart", "corr_four"),
    ("correlation, tag i vs i+1 shifted by the spacing", "corr_shifted"),
]


def load_set(data: Path, name: str) -> list[Bundle]:
    """Every bundle with a truth.json under ``data/name``."""
    from tagorder.io import load_bundle

    folder = Path(data) / name
    if not folder.is_dir():
        raise ValueError(f"no set {name!r} under {data}")
    runs = sorted(p for p in folder.iterdir() if (p / "truth.json").is_file())
    if not runs:
        raise ValueError(f"no bundles with truth.json under {folder}")
    return [load_bundle(p) for p in runs]


def simulated(preset: str, seeds: int, **overrides: Any) -> list[Bundle]:
    """``seeds`` simulated bundles of ``preset`` (seeds 0 ... seeds-1)."""
    from tagorder import sim

    return [sim.simulate(preset, seed=s, **overrides) for s in range(seeds)]


def _f(v: float) -> str:
    return "–" if v is None or not np.isfinite(v) else f"{v:.3f}"


def markdown(rep: dict[str, Any]) -> str:
    cols = list(rep["stats"])
    lines = ["# Realism: real recordings beside the simulator", "",
             f"Command: `{rep['command']}` ({rep['seconds']:.0f} s).", "",
             "Statistics of the phase error at the true tag positions (definitions: "
             "`src/tagorder/bench/realism.py`). Real: converted AdaRF recordings "
             "(aggregates only). Simulated: preset `adarf-d2` (the D2 geometry), seeds "
             f"0–{rep['sim_seeds'] - 1}, per environment; a column *sim ENV as SET* lays "
             "each seed out as one of the real set's runs (its tag count, spacing, "
             "distance, channels and aperture: `mirrored`).", "",
             "| statistic | " + " | ".join(cols) + " |",
             "|---|" + "---|" * len(cols)]
    for label, key in STAT_ROWS:
        lines.append(f"| {label} | " + " | ".join(_f(rep["stats"][c][key]) for c in cols)
                     + " |")
    lines.append("| residual rms, tags' 25–75 % | " + " | ".join(
        f"{_f(rep['stats'][c]['residual_q'][0])}–{_f(rep['stats'][c]['residual_q'][1])}"
        for c in cols) + " |")
    lines.append("| tags / bundles | " + " | ".join(
        f"{rep['stats'][c]['tags']} / {rep['stats'][c]['bundles']}" for c in cols) + " |")
    if all("residual_by_u" in rep["stats"][c] for c in cols):
        lines += ["", "## The profile over the viewing angle", "",
                  "Residual rms at the true position / its change per 2 cm (rad, median "
                  "tag) per band of |u|, the sine of the angle from the track's normal "
                  "(`residual_by_u`, `step_by_u`).", "",
                  "| |u| | " + " | ".join(cols) + " |", "|---|" + "---|" * len(cols)]
        for k in range(len(U_EDGES) - 1):
            lines.append(f"| {U_EDGES[k]:g}–{U_EDGES[k + 1]:g} | " + " | ".join(
                f"{_f(rep['stats'][c]['residual_by_u'][k])} / "
                f"{_f(rep['stats'][c]['step_by_u'][k])}" for c in cols) + " |")
    accs = rep.get("accuracy") or []
    for acc in [accs] if isinstance(accs, dict) else accs:
        lines += _accuracy_lines(acc)
    for bs in rep.get("by_spacing") or []:
        lines += _spacing_lines(bs)
    for i, fit in enumerate(rep.get("fits", [])):
        lines += ["", f"## Fit of the matched room, round {i + 1} (on {fit['set']})", "",
                  f"`{fit.get('command', 'tagorder bench realism --fit')}`; seeds "
                  f"{fit['seeds'][0]}–{fit['seeds'][-1]}; loss = sum(((sim − real) / "
                  "scale)²) over " + ", ".join(f"{k} (scale {v})" for k, v in
                                              fit["targets"].items()) + ".", "",
                  "| parameters | loss | " + " | ".join(fit["targets"]) + " |",
                  "|---|---|" + "---|" * len(fit["targets"]),
                  f"| **real {fit['set']}** | – | " + " | ".join(
                      _f(fit["real"][k]) for k in fit["targets"]) + " |"]
        for r in fit["rows"]:
            par = ", ".join(f"{k}={v}" for k, v in r["params"].items())
            lines.append(f"| {par} | {r['loss']:.1f} | " + " | ".join(
                _f(r[k]) for k in fit["targets"]) + " |")
    if rep.get("notes"):
        lines += ["", "## Notes", ""] + [f"- {n}" for n in rep["notes"]]
    if rep.get("history_from"):
        lines += ["", f"The fits and notes above are kept from an earlier run: "
                      f"`{rep['history_from']}`."]
    return "\n".join(lines) + "\n"


def _accuracy_lines(acc: dict[str, Any]) -> list[str]:
    """One real set's accuracy table (:func:`accuracy`) as markdown lines."""
    n_sets = acc.get("sim_sets", acc.get("sim_seeds"))
    lines = ["", f"## Exact-order accuracy, real `{acc['real_set']}` vs simulated "
             f"(`{acc['environment']}`)", "",
             f"Real: `{acc['real_set']}` ({acc['real_runs']} runs, every method on every "
             f"run). Simulated: `adarf-d2`, environment `{acc['environment']}`"]
    geoms = acc.get("geometries")
    if geoms:
        spacings = sorted({g["spacing_min_m"] for g in geoms})
        lines[-1] += (f", {n_sets} sets (seeds 0–{n_sets - 1}), each one row of tags laid "
                      f"out as each of {len(geoms)} of the real set's run geometries ("
                      + "/".join(str(v) for v in sorted({g['n_tags'] for g in geoms}))
                      + " tags, spacing "
                      + ", ".join(f"{100 * v:g}" for v in spacings) + " cm, "
                      + ", ".join(f"{d:g}" for d in acc["distances_m"]) + " m, "
                      + "/".join(str(v) for v in sorted({g['channels'] for g in geoms}))
                      + " channels, the real aperture).")
    elif "distances_m" in acc:
        lines[-1] += (f", {n_sets} sets (seeds 0–{n_sets - 1}), each one row of tags at the "
                      "real set's distances (" + ", ".join(f"{d:g}" for d in
                                                          acc["distances_m"]) + " m).")
    else:
        lines[-1] += f", {n_sets} seeds."
    sets_cols = "distances_m" in acc
    if sets_cols:
        lines[-1] += (" A real set is one row of physical tags recorded again and again, so "
                      "its accuracy is one draw of a row: \"sim sets 10/50/90 %\" is the "
                      "spread of the simulated rows' accuracies, \"sets ≤ real\" the share "
                      "of them at or below the real figure.")
    lines[-1] += " Exact / ±1 order accuracy pooled over tags."
    lines += ["", "| method | real exact | sim exact | difference | "
              + ("sim sets 10/50/90 % | sets ≤ real | " if sets_cols else "")
              + "real ±1 | sim ±1 |",
              "|---|---|---|---|" + ("---|---|" if sets_cols else "") + "---|---|"]
    for m, r in acc["methods"].items():
        d = (r["sim_exact"] - r["real_exact"]
             if r["sim_exact"] is not None and r["real_exact"] is not None else None)
        extra = ""
        if sets_cols:
            q = r["sim_set_q"]
            extra = (f"{q[0]:.2f} / {q[1]:.2f} / {q[2]:.2f} | "
                     f"{_f(r['sim_sets_at_or_below_real'])} | ")
        lines.append(f"| {m} | {_f(r['real_exact'])} | {_f(r['sim_exact'])} | "
                     f"{'–' if d is None else f'{d:+.3f}'} | {extra}"
                     f"{_f(r['real_within1'])} | {_f(r['sim_within1'])} |")
    return lines


def _spacing_lines(bs: dict[str, Any]) -> list[str]:
    """:func:`by_spacing`'s table as markdown lines."""
    sp = bs["spacings_m"]
    lines = ["", f"## Exact order per tag spacing, real `{bs['real_set']}` vs simulated", "",
             f"Real: {bs['real_runs']} of `{bs['real_set']}`'s runs (evenly spaced), every "
             f"method on each; simulated: {bs['sim_sets']} sets laid out as its runs, per "
             "room (`by_spacing`). Exact order pooled over the tags of each spacing.", "",
             "| method | data | " + " | ".join(f"{100 * v:g} cm" for v in sp) + " |",
             "|---|---|" + "---|" * len(sp)]
    for m, vals in bs["real"].items():
        rows = [("real", vals)] + [(f"sim {e}", bs["sim"][e][m]) for e in bs["sim"]]
        for label, v in rows:
            lines.append(f"| {m} | {label} | " + " | ".join(_f(x) for x in v) + " |")
    return lines


def keep_history(rep: dict[str, Any], previous: Path) -> None:
    """Carry the room's fits and the notes of an earlier ``realism.json`` into ``rep``
    where this run made none (a rerun of the statistics and accuracies must not drop the
    record of how the room was fitted); ``history_from`` names the run they came from.
    Nothing is carried where ``previous`` does not exist or this run fitted."""
    if "fits" in rep or not previous.exists():
        return
    old = json.loads(previous.read_text(encoding="utf-8"))
    if not (old.get("fits") or old.get("notes")):
        return
    for key in ("fits", "notes"):
        if old.get(key):
            rep[key] = old[key]
    rep["history_from"] = old.get("history_from") or old.get("command", "")


MAX_GEOMETRIES = 16
"""At most this many distinct run geometries of a real set are mirrored by each simulated
set (shared out among its spacings, each spacing's evenly spaced by distance): D3 train
has 32."""


def run_geometry(bundle: Bundle) -> dict[str, Any]:
    """``adarf-d2`` overrides that lay a simulated run out as the real run ``bundle``.

    Its tag count; its spacing (the median gap of its true x, to 5 mm: the recordings
    space their rows evenly); its row's distance (the median true depth, to 1 cm); its
    channels; and its aperture: the rail's length is the antennas' span of x, and the
    simulated row sits centred on it (``path_margin_m``: half of the rail beyond the
    row, at least 5 cm). The preset draws its margin for an 8-tag row 8 cm apart, so a
    6-tag row on the same 1 m rail would get a 0.84 m aperture and see smaller angles,
    where the matched room's error is smaller (``bench/results/README.md``, session 24).
    """
    t = np.asarray(bundle.truth.xyz_m, dtype=np.float64)
    x = np.sort(t[:, 0])
    if bundle.reads.antenna_xyz_m is not None:
        ax = np.asarray(bundle.reads.antenna_xyz_m[:, 0], dtype=np.float64)
    else:
        ax = np.asarray(bundle.poses.x_m, dtype=np.float64)
    if not np.ptp(ax) > 0:
        raise ValueError(f"{bundle.path or 'bundle'}: the antennas never move along x; "
                         "run_geometry lays out a reader passing a row")
    spacing = round(float(np.median(np.diff(x))) * 200) / 200 if len(x) > 1 else 0.08
    row = spacing * (len(x) - 1)
    return {"n_tags": len(x), "spacing_min_m": spacing, "spacing_max_m": spacing,
            "shelf_distance_m": round(float(np.median(t[:, 1])), 2),
            "frequencies_hz": tuple(float(f) for f in bundle.survey.frequencies_hz),
            "path_margin_m": round(max((float(np.ptp(ax)) - row) / 2, 0.05), 2)}


def real_geometries(data: Path, real_set: str, max_geometries: int = MAX_GEOMETRIES
                    ) -> list[dict[str, Any]]:
    """The distinct run geometries (:func:`run_geometry`) of a real set, sorted by
    spacing, then distance. At most ``max_geometries`` (but one a spacing at least):
    shared out among the spacings in proportion to their geometries (rounded down), each
    spacing's evenly spaced in distance, its nearest and farthest kept where it keeps two
    or more."""
    bundles = load_set(data, real_set)
    seen: dict[tuple, dict[str, Any]] = {}
    for b in bundles:
        g = run_geometry(b)
        seen.setdefault(tuple(sorted(g.items())), g)
    out = sorted(seen.values(), key=lambda g: (g["spacing_min_m"], g["shelf_distance_m"],
                                               g["n_tags"], g["path_margin_m"]))
    if len(out) <= max_geometries:
        return out
    groups: dict[float, list[dict[str, Any]]] = {}
    for g in out:
        groups.setdefault(g["spacing_min_m"], []).append(g)
    kept = []
    for grp in groups.values():
        quota = max(1, max_geometries * len(grp) // len(out))
        idx = np.unique(np.linspace(0, len(grp) - 1, min(quota, len(grp))).round()
                        .astype(int))
        kept += [grp[i] for i in idx]
    return kept


def _sim_accuracy_job(job: tuple[str, list[str], dict[str, Any]], seed: int) -> dict:
    from tagorder import sim
    from tagorder.pipeline import locate_bundle
    from tagorder.score import score_result

    preset, methods, overrides = job
    b = sim.simulate(preset, seed=seed, **overrides)
    out = {}
    for m in methods:
        sc = score_result(locate_bundle(b, m).to_json(), b.truth)
        out[m] = (sc.exact * sc.n_tags, sc.within1 * sc.n_tags, sc.n_tags)
    return out


ACCURACY_METHODS = ["default", "adarf-l1", "mobitagbot-mf", "mobitagbot", "tagoram-dah", "stpp"]


def accuracy(data: Path, real_set: str, sim_sets: int, environment: str, *,
             methods: list[str] | None = None, workers: int = 2,
             real_json: Path | None = None,
             max_geometries: int = MAX_GEOMETRIES) -> dict[str, Any]:
    """Each method's exact / ±1 accuracy on the real set and on ``sim_sets`` simulated
    *sets* of ``adarf-d2`` in ``environment``.

    A real set is one row of physical tags recorded again at several distances: every run
    of D2 test holds the same 8 tags in the same order, and a tag's error is its own and
    much the same in every run (``bench/results/realism.md``). So its accuracy is one
    draw of a row of tags, not an average over independent ones. A simulated set is the
    same: one seed (one row: its tags' phase patterns, the shelf's reflectors) laid out
    as each of the real set's runs is (:func:`real_geometries`: its tag count, spacing,
    distance, channels and aperture). The report gives the accuracy pooled over all
    simulated sets, the spread of the sets' accuracies (10th, 50th and 90th percentiles)
    and the share of simulated sets at or below the real one, so a real figure can be
    read against the room's spread of rows rather than against its mean.

    ``real_json``: take the real numbers from this ``tagorder bench real`` output (it must
    hold ``real_set`` and every method) instead of running the methods on the set again.
    """
    from tagorder.bench import real
    from tagorder.bench._pool import run_scenes
    from tagorder.localize import available_methods

    if sim_sets < 1:
        raise ValueError(f"the accuracy comparison needs at least one simulated set, "
                         f"got {sim_sets}")
    methods = [m for m in (methods or ACCURACY_METHODS) if m in available_methods()]
    if real_json is not None:
        rr = json.loads(Path(real_json).read_text(encoding="utf-8"))
        missing = [m for m in methods if m not in rr.get("sets", {}).get(real_set, {})]
        if missing:
            raise ValueError(f"{real_json}: no {real_set} results for {missing} (run "
                             f"tagorder bench real --set {real_set})")
    else:
        rr = real.run(Path("."), Path(data), methods=methods, sets=[real_set],
                      workers=workers, write=False)
    agg = rr["sets"][real_set]
    geoms = real_geometries(data, real_set, max_geometries)
    jobs = [(("adarf-d2", methods, dict(g, environment=environment)), s)
            for s in range(sim_sets) for g in geoms]
    rows = run_scenes(_sim_accuracy_job, jobs, workers=workers)
    out: dict[str, Any] = {}
    for m in methods:
        # jobs run seed by seed, each over every geometry: one row per set
        counts = np.array([r[m] for r in rows], dtype=np.float64).reshape(
            sim_sets, len(geoms), 3)
        ex, w1, n = counts.sum(axis=1).T
        per_set = ex / np.maximum(n, 1)
        real_exact = agg[m]["exact"]
        out[m] = {"real_exact": real_exact, "real_within1": agg[m]["within1"],
                  "sim_exact": float(ex.sum() / n.sum()) if n.sum() else None,
                  "sim_within1": float(w1.sum() / n.sum()) if n.sum() else None,
                  "sim_set_exact": [float(v) for v in per_set],
                  "sim_set_q": [float(np.percentile(per_set, q)) for q in (10, 50, 90)],
                  "sim_sets_at_or_below_real": (
                      None if real_exact is None
                      else float(np.mean(per_set <= real_exact + 1e-9))),
                  # exact and tags per geometry, over every set (by_spacing's)
                  "sim_geometry_counts": counts[:, :, [0, 2]].sum(axis=0).tolist()}
    return {"real_set": real_set, "real_runs": rr["runs"][real_set], "sim_sets": sim_sets,
            "distances_m": sorted({g["shelf_distance_m"] for g in geoms}),
            "geometries": [{k: v for k, v in g.items() if k != "frequencies_hz"}
                           | {"channels": len(g["frequencies_hz"])} for g in geoms],
            "environment": environment, "methods": out}


SPACING_METHODS = ["default", "adarf-l1", "mobitagbot-mf"]
"""The methods of :func:`by_spacing` (the fast ones: it runs each on every real run)."""


def _real_run_job(job: tuple[str, list[str]], _seed: int) -> dict[str, Any]:
    from tagorder.io import load_bundle
    from tagorder.pipeline import locate_bundle
    from tagorder.score import score_result

    path, methods = job
    b = load_bundle(path)
    out: dict[str, Any] = {"spacing_m": run_geometry(b)["spacing_min_m"]}
    for m in methods:
        sc = score_result(locate_bundle(b, m).to_json(), b.truth)
        out[m] = (sc.exact * sc.n_tags, sc.n_tags)
    return out


def by_spacing(data: Path, real_set: str, sim_sets: int, environments: list[str], *,
               methods: list[str] | None = None, max_runs: int | None = 24,
               workers: int = 2, accuracies: list[dict[str, Any]] | None = None
               ) -> dict[str, Any]:
    """Exact order per tag spacing, on a real set whose runs space their rows
    differently (AdaRF's D3 train: 4, 6, 8 and 10 cm) and on ``sim_sets`` simulated sets
    laid out as its runs (:func:`real_geometries`) in each of ``environments``.

    The real runs are ``max_runs`` of the set's, evenly spaced (``bench real``'s
    ``--max-runs``), every one of ``methods`` (default :data:`SPACING_METHODS`) on each.
    Returns {"spacings_m", "real": {method: [exact per spacing]}, "sim": {environment:
    {method: [...]}}, "real_runs"}; None where the set has one spacing only.
    ``accuracies``: :func:`accuracy`'s results for this set, one per environment, whose
    simulated scenes are these (the same sets and geometries): their counts per geometry
    are pooled instead of simulating the scenes again.
    """
    from tagorder.bench._pool import run_scenes
    from tagorder.bench.real import evenly_spaced

    methods = methods or SPACING_METHODS
    geoms = real_geometries(data, real_set)
    spacings = sorted({g["spacing_min_m"] for g in geoms})
    if len(spacings) < 2:
        return None
    folder = Path(data) / real_set
    runs = evenly_spaced(sorted(p for p in folder.iterdir() if (p / "truth.json").is_file()),
                         max_runs)
    real_rows = run_scenes(_real_run_job, [((str(p), methods), 0) for p in runs],
                           workers=workers)

    def per_spacing(rows: list[dict[str, Any]], spacing_of: list[float]) -> dict[str, list]:
        out = {}
        for m in methods:
            vals = []
            for sp in spacings:
                # (exact, tags) or the accuracy job's (exact, within ±1, tags): the
                # tags are the last count
                got = [r[m] for r, s in zip(rows, spacing_of, strict=True) if s == sp]
                n = sum(c[-1] for c in got)
                vals.append(sum(c[0] for c in got) / n if n else None)
            out[m] = vals
        return out

    res: dict[str, Any] = {"real_set": real_set, "spacings_m": spacings,
                           "real_runs": len(runs), "sim_sets": sim_sets,
                           "real": per_spacing(real_rows,
                                               [r["spacing_m"] for r in real_rows]),
                           "sim": {}}
    done = {a["environment"]: a for a in accuracies or []
            if a["real_set"] == real_set and a["sim_sets"] == sim_sets
            and all("sim_geometry_counts" in a["methods"].get(m, {}) for m in methods)}
    for env in environments:
        if env in done:  # the accuracy comparison's scenes, counted per geometry
            rows = [{m: done[env]["methods"][m]["sim_geometry_counts"][k] for m in methods}
                    for k in range(len(geoms))]
            res["sim"][env] = per_spacing(rows, [g["spacing_min_m"] for g in geoms])
            continue
        jobs = [(("adarf-d2", methods, dict(g, environment=env)), s)
                for s in range(sim_sets) for g in geoms]
        rows = run_scenes(_sim_accuracy_job, jobs, workers=workers)
        res["sim"][env] = per_spacing(rows, [j[0][2]["spacing_min_m"] for j in jobs])
    return res


def mirrored(data: Path, real_set: str, seeds: int, environment: str) -> list[Bundle]:
    """``seeds`` simulated ``adarf-d2`` bundles in ``environment`` laid out as the real
    set's runs (:func:`real_geometries`): seed ``s`` as geometry ``s`` modulo their number,
    or, with fewer seeds than geometries, as geometries evenly spread through them."""
    from tagorder import sim

    geoms = real_geometries(data, real_set)
    pick = ([s % len(geoms) for s in range(seeds)] if seeds >= len(geoms)
            else [s * len(geoms) // seeds for s in range(seeds)])
    return [sim.simulate("adarf-d2", seed=s, environment=environment, **geoms[i])
            for s, i in enumerate(pick)]


def run(out: Path, data: Path, *, sets: list[str], sim_seeds: int = 16,
        environments: list[str] | None = None, with_accuracy: bool = False,
        accuracy_seeds: int = 20, workers: int = 2, real_json: Path | None = None,
        with_fit: bool = False, write: bool = True,
        accuracy_sets: list[str] | None = None,
        accuracy_environments: list[str] | None = None) -> dict[str, Any]:
    """Real sets beside simulated ``adarf-d2`` scenes; write realism.md / realism.json.

    Parameters
    ----------
    sets : list of str
        Real sets under ``data``. Each gets a column of its own statistics and one of
        simulated scenes laid out as its runs (:func:`mirrored`) per room of the accuracy
        comparison (the first environment's without one).
    sim_seeds : int
        Simulated scenes per environment (seeds 0 ... sim_seeds - 1).
    environments : list of str
        Environments of the simulated columns (``adarf-d2`` as the preset lays it out);
        the first is the accuracy comparison's unless ``accuracy_environments`` says.
    with_accuracy, accuracy_seeds, real_json
        Also compare each method's accuracy (:func:`accuracy`) and, for a real set whose
        runs differ in spacing, the exact order per spacing (:func:`by_spacing`, which
        runs its methods on the real runs again whatever ``real_json``).
    accuracy_sets : list of str, optional
        The real sets of the accuracy comparison, one table each; default the last of
        ``sets``.
    accuracy_environments : list of str, optional
        The rooms of the accuracy comparison, one table per set each; default the first
        of ``environments``.
    with_fit : bool
        Also run the room's grid search (:func:`fit_room`) and record it.
    """
    t0 = time.time()
    envs = environments or ["matched", "prevalent", "cluttered"]
    acc_sets = accuracy_sets or sets[-1:]
    acc_envs = accuracy_environments or envs[:1]
    stats: dict[str, dict[str, Any]] = {}
    for s in sets:
        stats[f"real {s}"] = pooled_stats(load_set(data, s)).as_dict()
        for env in (acc_envs if with_accuracy else envs[:1]):
            stats[f"sim {env} as {s}"] = pooled_stats(
                mirrored(data, s, sim_seeds, env)).as_dict()
    for env in envs:
        stats[f"sim {env}"] = pooled_stats(simulated("adarf-d2", sim_seeds,
                                                     environment=env)).as_dict()
    cmd = ("tagorder bench realism --data DATA" + "".join(f" --set {s}" for s in sets)
           + f" --sim-seeds {sim_seeds}" + "".join(f" --environment {e}" for e in envs)
           + (f" --accuracy --accuracy-seeds {accuracy_seeds}" if with_accuracy else "")
           + ("".join(f" --accuracy-set {s}" for s in acc_sets)
              if with_accuracy and accuracy_sets else "")
           + ("".join(f" --accuracy-environment {e}" for e in acc_envs)
              if with_accuracy and accuracy_environments else "")
           + (" --real-json REAL_JSON" if with_accuracy and real_json else "")
           + (" --fit" if with_fit else ""))
    rep: dict[str, Any] = {"command": cmd, "sim_seeds": sim_seeds, "stats": stats}
    if with_fit:
        rep["fits"] = [fit_room(data)]
    if with_accuracy:
        rep["accuracy"] = [accuracy(data, s, accuracy_seeds, env, workers=workers,
                                    real_json=real_json)
                           for env in acc_envs for s in acc_sets]
        spaced = [by_spacing(data, s, accuracy_seeds, acc_envs, workers=workers,
                             accuracies=rep["accuracy"]) for s in acc_sets]
        rep["by_spacing"] = [b for b in spaced if b is not None]
    rep["seconds"] = time.time() - t0
    if write:
        out = Path(out)
        out.mkdir(parents=True, exist_ok=True)
        keep_history(rep, out / "realism.json")
        (out / "realism.json").write_text(json.dumps(rep, indent=1) + "\n", encoding="utf-8")
        (out / "realism.md").write_text(markdown(rep), encoding="utf-8")
    return rep


# ------------------------------------------------------------------------------- fitting
FIT_SET = "D2-test"
"""The development set the room's last round was matched on (its geometry, 8 tags, is the
accuracy comparison's; rounds on D2-train's 6-tag geometry are recorded in realism.md)."""
FIT_TARGETS = {"residual_rad": 0.05, "step_rad": 0.02, "corr_adjacent": 0.05,
               "corr_shifted": 0.05}
"""Statistic -> scale of its mismatch in the fit's loss ``sum(((sim - real) / scale)**2)``."""
FIT_DWELL_S = 0.25
"""Stop dwell of the fit's scenes (s): fewer reads per location than the preset's 0.8 s
(the statistics use per-location means, and the noise is ~0.015 rad), 3x faster."""
FIT_SEEDS = range(1000, 1006)
"""Seeds of the fit's simulated scenes (never the seeds the comparison reports)."""
FIT_GRID = {"shelf_reflector_rho_max_m": (0.03, 0.04, 0.05),
            "tag_pattern_phase_rad": (0.2, 0.25, 0.3)}
"""The grid searched (scattering lengths are drawn from [max / 2, max]), about the room
refit in session 8. That refit matched the profile over the viewing angle by hand (its
prototypes are in ``realism.md``'s notes); the loss below does not hold the profile, and
rounds 1-4 in ``realism.md`` searched the earlier room (a pattern in the sine of the angle,
no growth, reflectors of 0.06-0.09 m), so their commands do not reproduce on this one."""


def _fit_geometry(bundles: list[Bundle]) -> dict[str, Any]:
    """Overrides making ``adarf-d2`` look like the fitted set's first run
    (:func:`run_geometry`: its tags and aperture) on one channel, shorter dwells."""
    g = run_geometry(bundles[0])
    return {"n_tags": g["n_tags"],
            # one channel: the statistics are per (antenna, channel) row, and on adarf-d2
            # seeds 1000-1003 1 and 8 channels gave 1.108 and 1.115 rad
            "frequencies_hz": g["frequencies_hz"][:1],
            "stop_dwell_s": FIT_DWELL_S,
            # the same aperture as the recordings (the preset's margin is for 8 tags)
            "path_margin_m": g["path_margin_m"]}


def fit_room(data: Path, *, grid: dict[str, tuple] | None = None,
             seeds: range = FIT_SEEDS, progress: bool = True,
             fit_set: str = FIT_SET) -> dict[str, Any]:
    """Grid search of the ``matched`` room's near-field terms against ``FIT_SET``.

    Every grid point simulates ``adarf-d2`` (with the fitted set's tag count and channels)
    for ``seeds`` and scores ``sum(((sim - real) / scale)**2)`` over ``FIT_TARGETS``.
    Returns the real statistics, every grid point's statistics and loss, and the best.
    """
    import itertools

    from tagorder import sim

    grid = grid or FIT_GRID
    real_b = load_set(data, fit_set)
    real = pooled_stats(real_b).as_dict()
    geo = _fit_geometry(real_b)
    keys = list(grid)
    rows = []
    for values in itertools.product(*(grid[k] for k in keys)):
        p = dict(zip(keys, values, strict=True))
        rmax = p.pop("shelf_reflector_rho_max_m")
        ov = dict(geo, environment="matched", shelf_reflector_rho_m=(rmax / 2, rmax), **p)
        st = pooled_stats([sim.simulate("adarf-d2", seed=s, **ov) for s in seeds]).as_dict()
        loss = sum(((st[k] - real[k]) / sc) ** 2 for k, sc in FIT_TARGETS.items())
        row = {"params": dict(p, shelf_reflector_rho_max_m=rmax), "loss": float(loss),
               **{k: st[k] for k in FIT_TARGETS}}
        rows.append(row)
        if progress:
            print(f"  fit {row}", flush=True)
    rows.sort(key=lambda r: r["loss"])
    return {"set": fit_set, "real": {k: real[k] for k in FIT_TARGETS}, "seeds": list(seeds),
            "targets": FIT_TARGETS, "grid": {k: list(v) for k, v in grid.items()},
            "rows": rows, "best": rows[0]}
