"""The papers' metrics against ``truth.json``."""

from __future__ import annotations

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


def reliability(pairs: list[tuple[float | None, bool]],
                bins: tuple[float, ...] = CONFIDENCE_BINS) -> list[dict[str, Any]]:
    """A reliability table: tags grouped by stated confidence (the last bin closed), with
    their count, mean stated confidence and observed rate of correct placement."""
    c = np.array([p[0] for p in pairs if p[0] is not None], dtype=float)
    ok = np.array([p[1] for p in pairs if p[0] is not None], dtype=bool)
    rows = []
    for i, (lo, hi) in enumerate(zip(bins[:-1], bins[1:], strict=True)):
        last = i == len(bins) - 2
        m = (c >= lo) & ((c <= hi) if last else (c < hi))
        if m.any():
            rows.append({"bin": f"[{lo:g}, {hi:g}{']' if last else ')'}", "n": int(m.sum()),
                         "stated": float(c[m].mean()), "observed": float(ok[m].mean())})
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
