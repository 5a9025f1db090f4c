"""``--only GROUP``: rerun some groups of a settings benchmark and merge them into its
previous report (shared by ``bench accuracy`` and ``bench stpp``)."""

from __future__ import annotations

import json
from collections.abc import Sequence
from pathlib import Path
from typing import Any, TypeVar

S = TypeVar("S")


def select_groups(sets: Sequence[S], only: Sequence[str] | None) -> list[S]:
    """The settings whose ``group`` is in ``only`` (all when ``only`` is empty).

    Raises
    ------
    ValueError
        ``only`` names a group no setting has (the message lists the groups).
    """
    if not only:
        return list(sets)
    groups = {s.group for s in sets}  # type: ignore[attr-defined]
    unknown = set(only) - groups
    if unknown:
        raise ValueError(f"unknown groups {sorted(unknown)}; groups: {sorted(groups)}")
    return [s for s in sets if s.group in only]  # type: ignore[attr-defined]


def merge_previous(report: dict[str, Any], previous: Path, *, command: str,
                   keep: Sequence[str] = ("command", "wall_s")) -> dict[str, Any]:
    """Merge a partial (``--only``) ``report`` into the ``previous`` JSON report, if any.

    The fresh settings replace the previous ones of the same name (in their place; new
    ones are appended), ``commands`` lists every command that contributed, and the keys in
    ``keep`` (what the full run measured: its command, wall time, ...) stay the previous
    report's. Returns ``report`` unchanged when ``previous`` does not exist.
    """
    if not previous.exists():
        return report
    prev = json.loads(previous.read_text())
    fresh = {s["name"]: s for s in report["settings"]}
    merged = dict(report)
    merged["settings"] = [fresh.pop(s["name"], s) for s in prev["settings"]] + list(
        fresh.values())
    merged["commands"] = prev.get("commands", [prev["command"]]) + [command]
    for key in keep:
        merged[key] = prev.get(key)
    return merged
