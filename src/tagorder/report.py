"""Readable tables of a result for people (the CLI and the demo)."""

from __future__ import annotations

from rich.console import Console
from rich.table import Table

from tagorder.model import Catalog, Result


def print_result(console: Console, result: Result, catalog: Catalog | None) -> None:
    """The measured order beside the catalogue's, misplaced books marked, and where each
    misplaced book is and belongs."""
    labels = catalog.label_of() if catalog is not None else {}
    expected = catalog.expected_order() if catalog is not None else []
    moved = {m.epc: m for m in result.misplacements}
    table = Table(title=f"order along the shelf ({result.method})")
    table.add_column("rank", justify="right")
    table.add_column("measured", style="bold")
    table.add_column("x (m)", justify="right")
    table.add_column("conf", justify="right")
    if expected:
        table.add_column("catalogue")
        table.add_column("status")
    for i, t in enumerate(result.tags):
        x = "-" if t.x_m is None else f"{t.x_m:.3f}"
        name = labels.get(t.epc, "") or t.epc
        row = [str(t.rank), name if t.epc not in moved else f"[red]{name}[/]", x,
               f"{t.confidence:.2f}"]
        if expected:
            cat = expected[i] if i < len(expected) else ""
            row.append(labels.get(cat, cat))
            row.append("[red]MISPLACED[/]" if t.epc in moved else
                       ("[yellow]?[/]" if t.epc in result.uncertain else ""))
        table.add_row(*row)
    console.print(table)
    if result.misplaced is not None:
        if not result.misplacements:
            console.print("[green]no misplaced items[/]")
        for m in result.misplacements:
            def nm(e: str | None) -> str:
                return "(shelf end)" if e is None else (labels.get(e) or e)
            x = "" if m.found_x_m is None else f" at x = {m.found_x_m:.3f} m"
            console.print(
                f"[red]misplaced[/] {nm(m.epc)} ({m.epc}): found{x} between "
                f"{nm(m.found_between[0])} and {nm(m.found_between[1])}; belongs at "
                f"catalogue position {m.expected_position}, between "
                f"{nm(m.belongs_between[0])} and {nm(m.belongs_between[1])}")
    if result.unplaced:
        console.print("[yellow]not placed:[/] " + ", ".join(
            f"{e} ({result.notes.get(e, '')})" for e in result.unplaced))
    if result.missing:
        console.print("[yellow]catalogued but not found:[/] " + ", ".join(result.missing))
    if result.ignored:
        console.print(f"ignored {len(result.ignored)} EPCs not in the catalogue")
