"""The ``tagorder bench realism``, ``transplant`` and ``shifts`` commands (registered on the
bench app by ``cli.py``)."""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path
from typing import Annotated

import typer
from rich.console import Console


def register(bench_app: typer.Typer, console: Console, fail: Callable[[Exception], None]
             ) -> None:
    """Add ``realism``, ``transplant`` and ``shifts`` to ``bench_app``."""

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
                 "comparison's unless --accuracy-environment says. Default: matched, "
                 "prevalent, cluttered.")] = None,
        accuracy: Annotated[bool, typer.Option(
            "--accuracy", help="Also compare each method's exact accuracy, real vs "
                               "simulated (and, on a set whose runs differ in spacing, "
                               "per spacing).")] = False,
        accuracy_seeds: Annotated[int, typer.Option(
            help="Simulated sets for the accuracy comparison: each one row of tags (one "
                 "seed) laid out as each of the real set's runs.")] = 20,
        accuracy_set: Annotated[list[str] | None, typer.Option(
            "--accuracy-set", help="Real set(s) of the accuracy comparison (repeatable), "
                                   "one table each; default the last --set.")] = None,
        accuracy_environment: Annotated[list[str] | None, typer.Option(
            "--accuracy-environment", help="Room(s) of the accuracy comparison "
                                           "(repeatable), one table per set each; default "
                                           "the first --environment.")] = None,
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
                      real_json=real_json, with_fit=fit, workers=workers,
                      accuracy_sets=accuracy_set,
                      accuracy_environments=accuracy_environment)
        except ValueError as exc:
            fail(exc)
            return
        cols = list(rep["stats"])
        console.print(f"{'statistic':58s}" + "".join(f"{c:>16s}" for c in cols))
        for label, key in STAT_ROWS:
            console.print(f"{label:58s}" + "".join(
                f"{rep['stats'][c][key]:16.3f}" for c in cols))
        for acc in rep.get("accuracy", []):
            console.print(f"accuracy, real {acc['real_set']} vs simulated "
                          f"({acc['environment']}):")
            for m, r in acc["methods"].items():
                q = r.get("sim_set_q")
                console.print(f"  {m:14s} exact real {r['real_exact']:.3f}  "
                              f"sim {r['sim_exact']:.3f}"
                              + (f"  sets 10/50/90 % {q[0]:.2f}/{q[1]:.2f}/{q[2]:.2f}"
                                 if q else ""))
        console.print(f"written: {out / 'realism.md'}, {out / 'realism.json'}")

    @bench_app.command("transplant")
    def bench_transplant(
        data: Annotated[Path, typer.Option(help="Folder of converted real sets (tagorder "
                                           "import --format adarf ... --out DATA).")],
        set_: Annotated[list[str] | None, typer.Option(
            "--set", help="Real set(s) (repeatable); default D2-test.")] = None,
        method: Annotated[list[str] | None, typer.Option(
            help="Method(s) (repeatable); default default, adarf-l1, mobitagbot-mf, "
                 "tagoram-dah.")] = None,
        mode: Annotated[list[str] | None, typer.Option(
            help="Transplant mode(s) (repeatable): same, none, negated, mirrored, "
                 "other-tag, smooth, rough, central; default all.")] = None,
        max_runs: Annotated[int | None, typer.Option(help="At most this many runs per "
                                                     "set.")] = None,
        out: Annotated[Path, typer.Option(help="Results folder.")] = Path("bench/results"),
        workers: Annotated[int, typer.Option(help="Worker processes.")] = 2,
    ) -> None:
        """Real reads with synthetic phases built from the residual at the true positions
        (and transforms of it): which part of the real error decides each method's
        accuracy; writes transplant.md and transplant.json."""
        from tagorder.bench.transplant import run

        try:
            rep = run(out, data, sets=set_ or ["D2-test"], methods=method, modes=mode,
                      max_runs=max_runs, workers=workers)
        except (ValueError, OSError) as exc:
            fail(exc)
            return
        for s, r in rep["sets"].items():
            console.print(f"[bold]{s}[/] ({r['runs']} runs)")
            for md, row in r["exact"].items():
                console.print(f"  {md:10s} " + "  ".join(
                    f"{m} {v:.3f}" for m, v in row.items() if v is not None))
        console.print(f"written: {out / 'transplant.md'}, {out / 'transplant.json'}")

    @bench_app.command("shifts")
    def bench_shifts(
        data: Annotated[Path | None, typer.Option(
            help="Folder of converted real sets (tagorder import --format adarf ... --out "
                 "DATA); without it, the simulated rooms only.")] = None,
        set_: Annotated[list[str] | None, typer.Option(
            "--set", help="Real set(s) (repeatable); default every set with truth.")] = None,
        max_runs: Annotated[int | None, typer.Option(help="At most this many runs per "
                                                     "set.")] = None,
        sim_seeds: Annotated[int, typer.Option(help="Scenes per simulated room at the D2 "
                                                    "geometry.")] = 12,
        robot_seeds: Annotated[int, typer.Option(help="Scenes per simulated robot "
                                                      "setting.")] = 20,
        set_seeds: Annotated[int, typer.Option(help="Simulated sets per room (one seed at "
                                                    "0.5, 0.6, 0.7 and 0.8 m) for the share "
                                                    "of the shift that stays with the tag; "
                                                    "0: none.")] = 6,
        out: Annotated[Path, typer.Option(help="Results folder.")] = Path("bench/results"),
        workers: Annotated[int, typer.Option(help="Worker processes.")] = 2,
    ) -> None:
        """Each tag's apparent shift (the part of its phase error at the true position that
        looks like a shift of the tag), how much of default's error it explains and the
        order it leaves, on real and simulated tags; how much of it stays with the physical
        tag from run to run and from set to set; writes shifts.md and shifts.json."""
        from tagorder.bench.shifts import run

        try:
            rep = run(out, data, sets=set_, max_runs=max_runs, sim_seeds=sim_seeds,
                      robot_seeds=robot_seeds, set_seeds=set_seeds, workers=workers)
        except (ValueError, OSError) as exc:
            fail(exc)
            return
        for group in ("real", "rooms", "robot"):
            for name, r in rep[group].items():
                q = r["free"]
                console.print(f"{name:18s} shift rms {q['rms_cm']:5.2f} cm (depth known "
                              f"{r['known']['rms_cm']:5.2f})  independent shifts: "
                              + "  ".join(f"{k} {v:.3f}" for k, v in q["independent"].items())
                              + f"  default {r['exact_method']:.3f}")
        def num(v: float | None) -> str:
            return "–" if v is None else f"{v:.2f}"

        for name, p in rep["persistence"].items():
            console.print(f"{name:18s} share of the shift that stays with the tag (ICC): "
                          f"free {num(p['free']['icc'])}, known {num(p['known']['icc'])}")
        for row in rep["cross_set"]:
            console.print(f"{' / '.join(row['sets']):18s} {row['free']['tags']} tags in both: "
                          f"their shifts correlate {num(row['free']['corr'])} (depth known "
                          f"{num(row['known']['corr'])})")
        console.print(f"written: {out / 'shifts.md'}, {out / 'shifts.json'}")
