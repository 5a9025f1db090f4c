"""Ranks from order keys."""

from __future__ import annotations

from tagorder.model import TagEstimate


def assign_ranks(estimates: list[TagEstimate]) -> list[TagEstimate]:
    """Sort by ``order_key`` along +x (ties broken by EPC, so ranks are unique and
    deterministic) and set each estimate's 0-based ``rank``. Returns them in rank order."""
    ordered = sorted(estimates, key=lambda e: (e.order_key, e.epc))
    for i, e in enumerate(ordered):
        e.rank = i
    return ordered
