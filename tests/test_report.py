"""The CLI's shelf table: the status stands on the row of the measured item it is about;
long aisles print a summary and the misplaced items only (``--all`` for every row)."""

from __future__ import annotations

import numpy as np
from rich.console import Console

from tagorder.model import Catalog, TagEstimate
from tagorder.pipeline import assemble_result
from tagorder.report import print_result


def shelf(n: int, moves: dict[int, int]):
    """n books at 2 cm; book i of the catalogue stands at measured place moves.get(i, i)
    (the others shift), so the moved books are misplaced."""
    epcs = [f"E2{i:06X}" for i in range(n)]
    catalog = Catalog(epc=np.array(epcs), shelf=np.array(["A"] * n),
                      position=np.arange(n), label=np.array([f"book {i}" for i in range(n)]))
    order = [i for i in range(n) if i not in moves]
    for i, place in sorted(moves.items(), key=lambda kv: kv[1]):
        order.insert(place, i)
    est = [TagEstimate(epcs[i], 0.02 * k, 1.0, 0.3, 0.02 * k, 0.9) for k, i in
           enumerate(order)]
    return assemble_result("test", est, {}, [], catalog), catalog, order


def render(result, catalog, **kw) -> list[str]:
    con = Console(record=True, width=250, color_system=None)
    print_result(con, result, catalog, **kw)
    return con.export_text().splitlines()


def test_status_on_the_row_of_the_measured_item():
    result, catalog, order = shelf(10, {8: 1})
    assert result.misplaced == ["E2000008"]
    lines = render(result, catalog)
    rows = [ln for ln in lines if "│" in ln and "book" in ln]
    assert len(rows) == 10
    flagged = [ln for ln in rows if "MISPLACED" in ln]
    assert len(flagged) == 1
    row = flagged[0]
    cells = [c.strip() for c in row.split("│") if c.strip()]
    # rank, measured item, x, conf, its catalogue place, its status
    assert cells[0] == "1" and cells[1] == "book 8" and cells[4] == "8"
    assert cells[5].startswith("MISPLACED: belongs between book 7 and book 9")
    # the row of the catalogue's book 1 (now measured at place 2) is ok
    by_item = {[c.strip() for c in ln.split("│") if c.strip()][1]: ln for ln in rows}
    assert "MISPLACED" not in by_item["book 1"] and by_item["book 1"].rstrip(" │").endswith("ok")


def test_long_aisle_summary_and_all():
    result, catalog, _ = shelf(300, {250: 3, 10: 200})
    assert sorted(result.misplaced) == ["E200000A", "E20000FA"]
    lines = render(result, catalog)
    assert len(lines) < 40
    assert any("300 items placed" in ln and "2 misplaced" in ln for ln in lines)
    rows = [ln for ln in lines if "│" in ln and "book" in ln]
    assert len(rows) == 2 and all("MISPLACED" in ln for ln in rows)
    full = render(result, catalog, show_all=True)
    assert len([ln for ln in full if "│" in ln and "book" in ln]) == 300
