"""The papers' metrics against ``truth.json``."""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass
from typing import Any

import numpy as np

from tagorder.model import Truth


@dataclass
class Score:
    """Metrics of one result against truth.

    Ordering accuracy follows MobiTagbot §6.1 / STPP: a tag counts when its rank is exactly
    right (``exact``) or off by at most one (``within1``); ranks are compared among the
    tags both truth and the result contain, and a tag the result did not place counts
    as wrong. Localization errors are over placed tags: along the shelf (|Δx|) and in the
    plane of the path and the shelf (x–y distance); ``None`` for methods that only order.
    """

    n_tags: int
    n_placed: int
    exact: float
    within1: float
    x_err_median_m: float | None
    x_err_p90_m: float | None
    xy_err_median_m: float | None
    xy_err_p90_m: float | None
    misplaced_precision: float | None
    misplaced_recall: float | None
    x_errors_m: list[float]

    def to_json(self) -> dict[str, Any]:
        d = asdict(self)
        d.pop("x_errors_m")
        return d


def score_result(result: dict[str, Any], truth: Truth) -> Score:
    """Score a result JSON dict (``tagorder-result/1``) against truth."""
    tags = {t["epc"]: t for t in result.get("tags", [])}
    true_rank = truth.rank_of()
    true_pos = truth.position_of()
    common = [e for e in true_rank if e in tags]
    n = len(true_rank)
    t_order = sorted(common, key=lambda e: true_rank[e])
    r_order = sorted(common, key=lambda e: tags[e]["rank"])
    t_idx = {e: i for i, e in enumerate(t_order)}
    r_idx = {e: i for i, e in enumerate(r_order)}
    diffs = np.array([abs(t_idx[e] - r_idx[e]) for e in common], dtype=float)
    exact = float((diffs == 0).sum() / n) if n else float("nan")
    within1 = float((diffs <= 1).sum() / n) if n else float("nan")
    xe, xye = [], []
    for e in common:
        t = tags[e]
        if t.get("x_m") is None:
            continue
        p = true_pos[e]
        xe.append(abs(t["x_m"] - p[0]))
        if t.get("y_m") is not None:
            xye.append(float(np.hypot(t["x_m"] - p[0], t["y_m"] - p[1])))

    def q(v: list[float], p: float) -> float | None:
        return float(np.percentile(v, p)) if v else None

    prec = rec = None
    if "misplaced" in result:
        found = set(result["misplaced"])
        real = set(truth.misplaced)
        hit = len(found & real)
        prec = hit / len(found) if found else 1.0
        rec = hit / len(real) if real else 1.0
    return Score(n, len(common), exact, within1, q(xe, 50), q(xe, 90), q(xye, 50), q(xye, 90),
                 prec, rec, xe)


def tag_correct(result: dict[str, Any], truth: Truth) -> dict[str, tuple[float | None, bool]]:
    """Per placed truth tag: (stated confidence, whether its rank among the truth tags the
    result placed is exactly right)."""
    rank = truth.rank_of()
    placed = {t["epc"]: t for t in result.get("tags", []) if t["epc"] in rank}
    order = sorted(placed, key=lambda e: placed[e]["rank"])
    t_order = sorted(placed, key=lambda e: rank[e])
    t_idx = {e: i for i, e in enumerate(t_order)}
    return {e: (placed[e].get("confidence"), i == t_idx[e]) for i, e in enumerate(order)}


CONFIDENCE_BINS = (0.0, 0.5, 0.8, 0.95, 0.99, 1.0)

Z_90 = 1.6448536269514722
"""The standard normal's 95th percentile: a reliability row's intervals are 90 %."""


def cluster_icc(residual: np.ndarray, label: np.ndarray) -> float:
    """The intra-cluster correlation of ``residual`` (one-way ANOVA estimator, clipped to
    [0, 1]): 0 where every cluster has one member; NaN where there is one cluster (the
    correlation is then not estimable).

    Parameters
    ----------
    residual : ndarray, shape (n,)
    label : ndarray of int, shape (n,)
        Cluster index 0 … k − 1 of each value.
    """
    r = np.asarray(residual, dtype=np.float64)
    n_total = len(r)
    sizes = np.bincount(label)
    used = sizes > 0
    k = int(np.count_nonzero(used))
    if k < 2:
        return float("nan")
    if n_total <= k:
        return 0.0
    sums = np.bincount(label, r)
    mean_k = sums / np.maximum(sizes, 1)
    msb = float(np.sum(sizes[used] * (mean_k[used] - r.mean()) ** 2)) / (k - 1)
    msw = float(np.sum((r - mean_k[label]) ** 2)) / (n_total - k)
    n0 = (n_total - float(np.sum(sizes[used] ** 2)) / n_total) / (k - 1)
    denom = msb + (n0 - 1.0) * msw
    if not denom > 0:
        return 0.0
    return float(np.clip((msb - msw) / denom, 0.0, 1.0))


def wilson_interval(p_hat: float, n: float, z: float = Z_90) -> tuple[float, float]:
    """Wilson's score interval for a rate ``p_hat`` observed on ``n`` (possibly
    fractional, an effective count) trials; it stays inside [0, 1] and is not empty
    where every trial succeeded."""
    if not n > 0:
        return 0.0, 1.0
    z2 = z * z / n
    mid = (p_hat + z2 / 2.0) / (1.0 + z2)
    half = z * math.sqrt(p_hat * (1.0 - p_hat) / n + z2 / (4.0 * n)) / (1.0 + z2)
    return max(0.0, mid - half), min(1.0, mid + half)


def reliability(pairs: list[tuple[float | None, bool]],
                bins: tuple[float, ...] = CONFIDENCE_BINS, *,
                clusters: list[Any] | None = None) -> list[dict[str, Any]]:
    """A reliability table: tags grouped by stated confidence (the last bin closed), with
    their count, mean stated confidence and observed rate of correct placement.

    Parameters
    ----------
    pairs : list of (confidence or None, correct)
        One per tag; a tag without a confidence is left out.
    bins : tuple of float
        Bin edges, ascending.
    clusters : list, optional
        One label per pair (hashable) naming the unit whose outcomes are shared: a real
        recording's physical tag, whose placement error repeats run after run (its
        phase pattern is its own), so that 24 runs of the same 8 tags are not 192
        independent trials. Each row then also has

        - ``clusters``: the distinct labels in the bin;
        - ``icc``: the intra-cluster correlation of the table's residuals (correct −
          stated; :func:`cluster_icc`, over every bin; 1, the cautious value, where the
          table has a single cluster);
        - ``n_eff``: the bin's effective number of trials, n / (1 + (m − 1)·icc), m =
          Σ nᵢ² / n over its clusters' counts nᵢ (Kish's design effect of a cluster
          sample: unequal clusters count as fewer trials than equal ones);
        - ``observed_90`` / ``excess_90``: Wilson's 90 % interval of the observed rate
          on ``n_eff`` trials (:func:`wilson_interval`), and that interval less the
          bin's stated mean.
    """
    keep = [i for i, p in enumerate(pairs) if p[0] is not None]
    c = np.array([pairs[i][0] for i in keep], dtype=float)
    ok = np.array([pairs[i][1] for i in keep], dtype=bool)
    if clusters is not None and len(clusters) != len(pairs):
        raise ValueError(f"{len(clusters)} cluster labels for {len(pairs)} tags")
    label = None
    icc = 0.0
    if clusters is not None:
        names = {k: j for j, k in enumerate(dict.fromkeys(clusters[i] for i in keep))}
        label = np.array([names[clusters[i]] for i in keep], dtype=np.int64)
        if len(label):
            icc = cluster_icc(ok.astype(float) - c, label)
            if not math.isfinite(icc):
                icc = 1.0
    rows = []
    for i, (lo, hi) in enumerate(zip(bins[:-1], bins[1:], strict=True)):
        last = i == len(bins) - 2
        m = (c >= lo) & ((c <= hi) if last else (c < hi))
        if not m.any():
            continue
        row: dict[str, Any] = {"bin": f"[{lo:g}, {hi:g}{']' if last else ')'}",
                               "n": int(m.sum()), "stated": float(c[m].mean()),
                               "observed": float(ok[m].mean())}
        if label is not None:
            counts = np.bincount(label[m])
            counts = counts[counts > 0]
            k = len(counts)
            size = float(np.sum(counts ** 2)) / row["n"]
            n_eff = row["n"] / (1.0 + (size - 1.0) * icc)
            lo_p, hi_p = wilson_interval(row["observed"], n_eff)
            row.update(clusters=k, icc=icc, n_eff=float(n_eff), observed_90=[lo_p, hi_p],
                       excess_90=[lo_p - row["stated"], hi_p - row["stated"]])
        rows.append(row)
    return rows


def pool_reliability(tables: list[list[dict[str, Any]]]) -> list[dict[str, Any]]:
    """Pool reliability tables made by :func:`reliability` with the same bins (e.g. one
    per benchmark setting) into the table of all their tags: counts add, stated and
    observed are count-weighted means (exactly what :func:`reliability` would give on the
    pooled tags). Bins in their numeric order."""
    merged: dict[str, list[float]] = {}
    for table in tables:
        for row in table:
            acc = merged.setdefault(row["bin"], [0, 0.0, 0.0])
            acc[0] += row["n"]
            acc[1] += row["stated"] * row["n"]
            acc[2] += row["observed"] * row["n"]
    return [{"bin": b, "n": int(n), "stated": st / n, "observed": ob / n}
            for b, (n, st, ob) in sorted(merged.items(),
                                         key=lambda kv: float(kv[0][1:].split(",")[0]))]
