"""``--only GROUP``: rerun some groups of a settings benchmark and merge them into its
previous report (shared by ``bench accuracy`` and ``bench stpp``; ``bench speed`` selects
its parts with :func:`select_groups` too)."""

from __future__ import annotations

import json
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any, TypeVar

S = TypeVar("S")


def select_groups(sets: Sequence[S], only: Sequence[str] | None, *,
                  key: Callable[[S], str] | None = None, what: str = "groups") -> list[S]:
    """The settings whose ``group`` (or ``key(setting)``) is in ``only`` (all when
    ``only`` is empty), in their order.

    Raises
    ------
    ValueError
        ``only`` names a group no setting has (the message lists the ``what``: groups,
        or parts for ``bench speed``).
    """
    if not only:
        return list(sets)
    name = key or (lambda s: s.group)  # type: ignore[attr-defined]
    groups = {name(s) for s in sets}
    unknown = set(only) - groups
    if unknown:
        raise ValueError(f"unknown {what} {sorted(unknown)}; {what}: {sorted(groups)}")
    return [s for s in sets if name(s) in only]


def merge_previous(report: dict[str, Any], previous: Path, *, command: str,
                   keep: Sequence[str] = ("command", "wall_s")) -> dict[str, Any]:
    """Merge a partial (``--only``) ``report`` into the ``previous`` JSON report, if any.

    The fresh settings replace the previous ones of the same name (in their place; a new
    one follows the last of its group, or ends the list), ``commands`` lists every command
    that contributed, and the keys in ``keep`` (what the full run measured: its command,
    wall time, ...) stay the previous report's. Returns ``report`` unchanged when
    ``previous`` does not exist.
    """
    if not previous.exists():
        return report
    prev = json.loads(previous.read_text())
    fresh = {s["name"]: s for s in report["settings"]}
    merged = dict(report)
    settings = [fresh.pop(s["name"], s) for s in prev["settings"]]
    for s in fresh.values():  # a new setting goes after the last one of its group
        at = max((i for i, t in enumerate(settings) if t.get("group") == s.get("group")),
                 default=len(settings) - 1)
        settings.insert(at + 1, s)
    merged["settings"] = settings
    merged["commands"] = prev.get("commands", [prev["command"]]) + [command]
    for key in keep:
        merged[key] = prev.get(key)
    return merged
