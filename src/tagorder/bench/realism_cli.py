"""The ``tagorder bench realism`` command (registered on the bench app by ``cli.py``)."""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path
from typing import Annotated

import typer
from rich.console import Console


def register(bench_app: typer.Typer, console: Console, fail: Callable[[Exception], None]
             ) -> None:
    """Add ``realism`` to ``bench_app``."""

    @bench_app.command("realism")
    def bench_realism(
        data: Annotated[Path, typer.Option(help="Folder of converted real sets (tagorder "
                                           "import --format adarf ... --out DATA).")],
        set_: Annotated[list[str] | None, typer.Option(
            "--set", help="Real set(s) to compare (repeatable); default D2-test.")] = None,
        out: Annotated[Path, typer.Option(help="Results folder.")] = Path("bench/results"),
        sim_seeds: Annotated[int, typer.Option(help="Simulated scenes per environment.")]
        = 16,
        environment: Annotated[list[str] | None, typer.Option(
            help="Simulated environment(s) (repeatable); the first is the accuracy "
                 "comparison's. Default: matched, prevalent, cluttered.")] = None,
        accuracy: Annotated[bool, typer.Option(
            "--accuracy", help="Also compare each method's exact accuracy, real vs "
                               "simulated.")] = False,
        accuracy_seeds: Annotated[int, typer.Option(help="Simulated scenes for the "
                                                    "accuracy comparison.")] = 20,
        real_json: Annotated[Path | None, typer.Option(
            help="Take the real accuracy from this `tagorder bench real` real.json.")]
        = None,
        fit: Annotated[bool, typer.Option("--fit", help="Also run and record the room's "
                                                        "grid search on D2-train.")] = False,
        workers: Annotated[int, typer.Option(help="Worker processes.")] = 2,
    ) -> None:
        """Phase-error statistics of real recordings beside the simulator's (spread,
        residual at the true position, change between locations, neighbour
        correlations); writes realism.md and realism.json."""
        from tagorder.bench.realism import STAT_ROWS, run

        sets = set_ or ["D2-test"]
        try:
            rep = run(out, data, sets=sets, sim_seeds=sim_seeds, environments=environment,
                      with_accuracy=accuracy, accuracy_seeds=accuracy_seeds,
                      real_json=real_json, with_fit=fit, workers=workers)
        except ValueError as exc:
            fail(exc)
            return
        cols = list(rep["stats"])
        console.print(f"{'statistic':58s}" + "".join(f"{c:>16s}" for c in cols))
        for label, key in STAT_ROWS:
            console.print(f"{label:58s}" + "".join(
                f"{rep['stats'][c][key]:16.3f}" for c in cols))
        for m, r in rep.get("accuracy", {}).get("methods", {}).items():
            console.print(f"  {m:14s} exact real {r['real_exact']:.3f}  "
                          f"sim {r['sim_exact']:.3f}")
        console.print(f"written: {out / 'realism.md'}, {out / 'realism.json'}")
