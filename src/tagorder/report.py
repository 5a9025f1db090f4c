"""Readable tables of a result for people (the CLI and the demo)."""

from __future__ import annotations

from rich.console import Console
from rich.table import Table

from tagorder.model import Catalog, Result


def print_result(console: Console, result: Result, catalog: Catalog | None, *,
                 show_all: bool = False, max_rows: int = 60) -> None:
    """The measured order, one row per measured item: its catalogue place and its status
    (misplaced items marked on their own row, with where they belong); then where each
    misplaced book is and belongs.

    A result of more than ``max_rows`` items (a whole aisle) prints a summary and only the
    misplaced and uncertain rows, unless ``show_all``.
    """
    labels = catalog.label_of() if catalog is not None else {}
    where: dict[str, tuple[str, int]] = {}
    if catalog is not None:
        for shelf in catalog.shelves():
            for i, e in enumerate(catalog.expected_order(shelf)):
                where[e] = (shelf, i)
    many_shelves = catalog is not None and len(catalog.shelves()) > 1
    moved = {m.epc: m for m in result.misplacements}
    uncertain = set(result.uncertain)
    tags = sorted(result.tags, key=lambda t: t.rank or 0)
    short = not show_all and len(tags) > max_rows
    if short:
        console.print(
            f"{len(tags)} items placed ({result.method}); {len(moved)} misplaced, "
            f"{len(uncertain)} uncertain, {len(result.missing)} catalogued but not found, "
            f"{len(result.unplaced)} not placed. Rows shown: misplaced and uncertain "
            "items only (--all for every row).")
        tags = [t for t in tags if t.epc in moved or t.epc in uncertain]
    table = Table(title=f"order along the shelf ({result.method})")
    table.add_column("rank", justify="right")
    table.add_column("measured item", style="bold")
    table.add_column("x (m)", justify="right")
    table.add_column("conf", justify="right")
    if catalog is not None:
        table.add_column("catalogue place", justify="right")
        table.add_column("status of this item")

    def nm(e: str | None) -> str:
        return "(shelf end)" if e is None else (labels.get(e) or e)

    for t in tags:
        x = "-" if t.x_m is None else f"{t.x_m:.3f}"
        name = labels.get(t.epc, "") or t.epc
        row = [str(t.rank), name if t.epc not in moved else f"[red]{name}[/]", x,
               f"{t.confidence:.2f}"]
        if catalog is not None:
            shelf, pos = where.get(t.epc, ("", -1))
            row.append("-" if pos < 0 else (f"{shelf}:{pos}" if many_shelves else str(pos)))
            if t.epc in moved:
                m = moved[t.epc]
                row.append(f"[red]MISPLACED[/]: belongs between {nm(m.belongs_between[0])} "
                           f"and {nm(m.belongs_between[1])}")
            elif t.epc in uncertain:
                row.append("[yellow]? (one place off, within tolerance)[/]")
            else:
                row.append("ok")
        table.add_row(*row)
    if tags:
        console.print(table)
    if result.misplaced is not None:
        if not result.misplacements:
            console.print("[green]no misplaced items[/]")
        for m in result.misplacements:
            x = "" if m.found_x_m is None else f" at x = {m.found_x_m:.3f} m"
            console.print(
                f"[red]misplaced[/] {nm(m.epc)} ({m.epc}): found{x} between "
                f"{nm(m.found_between[0])} and {nm(m.found_between[1])}; belongs at "
                f"catalogue position {m.expected_position}, between "
                f"{nm(m.belongs_between[0])} and {nm(m.belongs_between[1])}")
    def some(items: list[str]) -> str:
        if short and len(items) > 20:
            return ", ".join(items[:20]) + f", ... ({len(items) - 20} more; --all)"
        return ", ".join(items)

    if result.unplaced:
        console.print("[yellow]not placed:[/] " + some(
            [f"{e} ({result.notes.get(e, '')})" for e in result.unplaced]))
    if result.missing:
        console.print("[yellow]catalogued but not found:[/] " + some(result.missing))
    if result.ignored:
        console.print(f"ignored {len(result.ignored)} EPCs not in the catalogue")
