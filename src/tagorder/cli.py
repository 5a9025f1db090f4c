"""The ``tagorder`` command line (Typer). A thin shell over :mod:`tagorder.pipeline`."""

from __future__ import annotations

import json
import sys
from pathlib import Path
from typing import Annotated

import typer
from rich.console import Console
from rich.progress import BarColumn, MofNCompleteColumn, Progress, TimeElapsedColumn
from rich.table import Table

from tagorder.errors import TagorderError

app = typer.Typer(add_completion=False, no_args_is_help=True,
                  help="Find the spatial order of RFID-tagged items from phase readings.")
bench_app = typer.Typer(no_args_is_help=True, help="Accuracy and speed benchmarks.")
app.add_typer(bench_app, name="bench")
console = Console()
err = Console(stderr=True)


def _fail(exc: Exception) -> None:
    err.print("[bold red]error:[/] ", end="")
    err.print(str(exc), markup=False, highlight=False, soft_wrap=True)
    raise typer.Exit(code=2)


def _parse_options(opts: list[str] | None) -> dict:
    out: dict = {}
    for o in opts or []:
        if "=" not in o:
            raise typer.BadParameter(f"--option wants KEY=VALUE, got {o!r}")
        k, v = o.split("=", 1)
        try:
            out[k] = json.loads(v)
        except json.JSONDecodeError:
            out[k] = v
    return out


@app.command()
def simulate(
    preset: Annotated[str, typer.Argument(help="Scene preset (see --list).")] = "library-demo",
    seed: Annotated[int, typer.Option(help="Random seed: the same seed gives the same survey.")]
    = 0,
    out: Annotated[Path, typer.Option(help="Bundle directory to write.")] = Path("bundle"),
    parquet: Annotated[bool, typer.Option(help="Write reads.parquet instead of reads.csv.")]
    = False,
    set_: Annotated[list[str] | None, typer.Option("--set", help="Override a scene field, "
                                                   "KEY=VALUE (JSON value).")] = None,
    list_: Annotated[bool, typer.Option("--list", help="List the presets and exit.")] = False,
) -> None:
    """Simulate a survey with ground truth and write it as a bundle."""
    from tagorder import sim
    from tagorder.io import write_bundle

    if list_:
        for name, desc in sim.PRESETS.items():
            console.print(f"[bold]{name}[/]: {desc}")
        return
    try:
        bundle = sim.simulate(preset, seed=seed, **_parse_options(set_))
    except (KeyError, TypeError, ValueError) as exc:
        _fail(exc)
    path = write_bundle(bundle, out, reads_format="parquet" if parquet else "csv")
    console.print(f"wrote {path}: {len(bundle.reads)} reads of {bundle.reads.n_tags} tags")


@app.command("import")
def import_(
    source: Annotated[Path, typer.Argument(help="ItemTest CSV export, sllurp JSON-lines, or "
                                           "(--format adarf) an AdaRF checkout, split or "
                                           "experiment folder.")],
    out: Annotated[Path, typer.Option(help="Bundle directory to write (adarf: a folder of "
                                      "sets D<N>-<split>/<experiment>/).")] = Path("bundle"),
    kind: Annotated[str, typer.Option("--kind", "--format",
                                      help="auto, itemtest, sllurp or adarf.")] = "auto",
    hop_table: Annotated[str | None, typer.Option(
        help="sllurp: comma-separated hop table in Hz (ChannelIndex is 1-based into it).")]
    = None,
    every: Annotated[int, typer.Option(help="adarf: convert every N-th experiment of a "
                                       "split.")] = 1,
    include_acceptance: Annotated[bool, typer.Option(
        help="adarf: also convert dataset/4/test, which a whole checkout skips (it is kept "
        "for acceptance).")] = False,
) -> None:
    """Import another tool's recording (Impinj ItemTest, sllurp tag reports, the AdaRF
    recordings) as bundles."""
    from tagorder.io import import_any, write_bundle

    if kind == "adarf":
        from tagorder.io.adarf import convert_adarf

        try:
            with Progress("[progress.description]{task.description}", BarColumn(),
                          MofNCompleteColumn(), TimeElapsedColumn(), console=err) as bar:
                task = bar.add_task("converting", total=None)

                def step(done: int, total: int, name: str) -> None:
                    bar.update(task, completed=done, total=total, description=name)

                summary = convert_adarf(source, out, every=every,
                                        include_acceptance=include_acceptance, progress=step)
        except (TagorderError, ValueError, OSError) as exc:
            _fail(exc)
        for name, s in summary.items():
            console.print(f"{out / name}: {s['experiments']} experiments, "
                          f"{s['with_truth']} with truth")
        return
    hops = [float(v) for v in hop_table.split(",")] if hop_table else None
    try:
        bundle = import_any(source, kind=kind, hop_table_hz=hops)
    except (TagorderError, ValueError) as exc:
        _fail(exc)
    path = write_bundle(bundle, out)
    for note in bundle.notes:
        console.print(f"[yellow]note:[/] {note}")
    console.print(f"wrote {path}: {len(bundle.reads)} reads of {bundle.reads.n_tags} tags")


@app.command()
def inspect(
    bundle_dir: Annotated[Path, typer.Argument(help="Survey bundle directory.")],
    plot: Annotated[Path | None, typer.Option(help="Write a PNG of phase profiles.")] = None,
    max_tags: Annotated[int, typer.Option(help="Tags shown in the table.")] = 50,
) -> None:
    """Summarise a bundle: tags, reads per tag per channel and antenna, duration, RSSI."""
    from tagorder.inspect import summarize
    from tagorder.io import load_bundle

    try:
        bundle = load_bundle(bundle_dir)
    except TagorderError as exc:
        _fail(exc)
    s = summarize(bundle)
    console.print(f"[bold]{bundle_dir}[/]: {s['n_reads']} reads, {s['n_tags']} tags, "
                  f"{s['duration_s']:.1f} s, {s['n_channels']} channels, antennas "
                  f"{s['antennas']}")
    for note in bundle.notes:
        console.print(f"[yellow]note:[/] {note}")
    table = Table("epc", "reads", "channels", "reads/channel", *[f"ant {a}" for a in
                  s["antennas"]], "RSSI dBm (median)")
    for row in s["tags"][:max_tags]:
        table.add_row(row["epc"], str(row["reads"]), str(row["channels"]),
                      f"{row['reads_per_channel']:.1f}",
                      *[str(row["per_antenna"].get(a, 0)) for a in s["antennas"]],
                      "-" if row["rssi_median_dbm"] is None else f"{row['rssi_median_dbm']:.1f}")
    console.print(table)
    if plot is not None:
        from tagorder.plots import plot_phase_profiles

        plot_phase_profiles(bundle, plot)
        console.print(f"wrote {plot}")


def _progress() -> Progress:
    return Progress("[progress.description]{task.description}", BarColumn(),
                    MofNCompleteColumn(), TimeElapsedColumn(), console=err,
                    transient=True, disable=not sys.stderr.isatty())


@app.command()
def locate(
    bundle_dir: Annotated[Path, typer.Argument(
        help="Survey bundle directory, or a recording to import on the fly (an Impinj "
             "ItemTest CSV export, sllurp JSON lines; `tagorder import` for the options).")],
    method: Annotated[str, typer.Option(help="Method name (see `tagorder methods`).")]
    = "default",
    out: Annotated[Path | None, typer.Option(help="Result JSON to write.")] = None,
    option: Annotated[list[str] | None, typer.Option(
        "--option", "-o", help="Method option KEY=VALUE (JSON value).")] = None,
    stream: Annotated[bool, typer.Option(
        help="Stream the bundle's reads (reads.parquet by row group, reads.csv by block) "
             "per tag in bounded memory (large surveys); with --workers N, in N local "
             "processes.")] = False,
    scheduler: Annotated[str | None, typer.Option(
        help="Run the per-tag work on a Dask cluster, e.g. tcp://HOST:8786 (Parquet "
             "bundles are read by the workers, at the same path; CSV bundles and "
             "recordings are sent to them).")] = None,
    workers: Annotated[int | None, typer.Option(
        min=1, help="With --stream: N local worker processes. Without: a local Dask "
                    "cluster of N workers.")] = None,
    survey: Annotated[Path | None, typer.Option(
        help="A recording's antenna geometry (a survey.json; default: every port at the "
             "origin).")] = None,
    poses: Annotated[Path | None, typer.Option(
        help="A recording's odometry (a poses.csv on the reads' clock; default: still).")]
    = None,
    all_: Annotated[bool, typer.Option(
        "--all", help="Print every row, also for long aisles (over 60 items).")] = False,
    misplaced_rate: Annotated[float, typer.Option(
        help="Prior probability that a book is misplaced (the catalogue diff's: an item is "
             "listed only where P(out of place) >= 0.99 given it), in (0, 1). Lower for a "
             "tidier library: a shorter, surer list.")] = 0.1,  # slots.RATE (a test checks)
) -> None:
    """Locate and order the tags of a bundle or recording; list misplaced items if it has a
    catalogue."""
    if stream and scheduler is None and (workers or 1) > 1:  # the workers' fork server
        from tagorder._forkserver import worker_context  # first: it loads the kernels

        worker_context()  # while the pipeline imports and the file is scanned
    from tagorder.io import load_poses, load_survey
    from tagorder.io.resultio import write_result
    from tagorder.pipeline import InProcess, Processes, locate, open_source
    from tagorder.pipeline.executors import Executor
    from tagorder.report import print_result

    opts = _parse_options(option)
    try:
        dask = scheduler is not None or (workers is not None and not stream)
        # worker processes first: their fork server loads its kernels while the source's
        # first pass reads the file
        local: Executor = (Processes(workers) if not dask and stream and (workers or 1) > 1
                           else InProcess())
        source = open_source(bundle_dir, stream=stream or dask,
                             survey=None if survey is None else load_survey(survey),
                             poses=None if poses is None else load_poses(poses))
        if dask:
            from tagorder.pipeline.dask import DaskCluster

            executor = DaskCluster(scheduler, workers)
        else:
            executor = local
        with _progress() as prog:
            task = prog.add_task(f"{method}", total=None)
            tick = lambda n: prog.advance(task, n)  # noqa: E731
            result = locate(source, method, options=opts, executor=executor, progress=tick,
                            misplaced_rate=misplaced_rate)
    except (TagorderError, KeyError, TypeError, ValueError) as exc:
        _fail(exc)
    for note in source.notes:
        console.print(f"[yellow]note:[/] {note}")
    print_result(console, result, source.catalog, show_all=all_)
    if out is not None:
        write_result(result, out)
        console.print(f"wrote {out}")


@app.command()
def score(
    bundle_dir: Annotated[Path, typer.Argument(help="Bundle with truth.json.")],
    result_json: Annotated[Path, typer.Argument(help="Result JSON from `locate`.")],
) -> None:
    """Score a result against truth: ordering accuracy, localization error, misplaced P/R."""
    from tagorder.io import load_bundle
    from tagorder.io.resultio import read_result
    from tagorder.score import score_result

    try:
        bundle = load_bundle(bundle_dir, resolve=False)
        result = read_result(result_json)
    except TagorderError as exc:
        _fail(exc)
    if bundle.truth is None:
        _fail(TagorderError(f"{bundle_dir}: no truth.json to score against"))
    s = score_result(result, bundle.truth)
    console.print_json(json.dumps(s.to_json()))


@app.command()
def methods() -> None:
    """List the methods in the registry."""
    from tagorder.localize import available_methods, method_class

    for name in available_methods():
        doc = (method_class(name).__doc__ or "").strip().splitlines()[0]
        console.print(f"[bold]{name}[/]: {doc}")


@app.command()
def demo(
    out: Annotated[Path, typer.Option(help="Folder for the bundle, result and pictures.")]
    = Path("demo-output"),
    seed: Annotated[int, typer.Option(help="Scene seed.")] = 7,
) -> None:
    """Simulate a library shelf in a cluttered room with misplaced books, locate them, show
    the order beside the catalogue's and write pictures."""
    from tagorder.demo import run_demo

    run_demo(out, seed=seed, console=console)


@bench_app.command("accuracy")
def bench_accuracy(
    out: Annotated[Path, typer.Option(help="Results folder.")] = Path("bench/results"),
    seeds: Annotated[int, typer.Option(
        help="Seeded scenes per table setting (half as many per sweep point; the "
             "targets group always runs 100).")] = 20,
    quick: Annotated[bool, typer.Option(help="A small run (few seeds and settings).")] = False,
    only: Annotated[list[str] | None, typer.Option(
        help="Rerun just this group (repeatable) and merge it into accuracy.json.")] = None,
    environment: Annotated[str, typer.Option(
        help="Room of the 'matched' group and the sweeps.")] = "matched",
) -> None:
    """MobiTagbot's evaluation reproduced on the simulator, for every hologram method."""
    from tagorder.bench.accuracy import run

    try:
        run(out, seeds=seeds, quick=quick, only=only, environment=environment)
    except ValueError as exc:
        _fail(exc)


@bench_app.command("real")
def bench_real(
    data: Annotated[Path, typer.Option(help="Folder of converted sets (tagorder import "
                                       "--format adarf ... --out DATA).")],
    out: Annotated[Path, typer.Option(help="Results folder.")] = Path("bench/results"),
    method: Annotated[list[str] | None, typer.Option(help="Only this method (repeatable).")]
    = None,
    set_: Annotated[list[str] | None, typer.Option("--set", help="Only this set "
                                                   "(repeatable), e.g. D2-test.")] = None,
    max_runs: Annotated[int, typer.Option(help="At most N runs per set, evenly spaced "
                                          "(0: all).")] = 0,
    workers: Annotated[int, typer.Option(help="Worker processes.")] = 2,
    merge: Annotated[bool, typer.Option(help="Replace only these methods' rows in the "
                                        "existing real.json / real.md (same sets and "
                                        "runs), keeping the others'.")] = False,
) -> None:
    """Every method on every converted real recording: exact/±1 order, x error, false
    alarms, each method's exact order less default's paired by physical tag, and
    confidence reliability (each bin's physical tags and 90 % intervals, a tag's runs
    counted as one cluster); writes real.md and real.json."""
    from tagorder.bench.real import run

    try:
        res = run(out, data, methods=method, sets=set_, max_runs=max_runs, workers=workers,
                  merge=merge)
    except ValueError as exc:
        _fail(exc)
    for name, agg in res["sets"].items():
        console.print(f"[bold]{name}[/] ({res['runs'][name]} runs)")
        for m, a in agg.items():
            ex = "–" if a["exact"] is None else f"{100 * a['exact']:.1f}"
            w1 = "–" if a["within1"] is None else f"{100 * a['within1']:.1f}"
            console.print(f"  {m:14s} exact {ex:>5} %  ±1 {w1:>5} %")


@bench_app.command("stpp")
def bench_stpp(
    out: Annotated[Path, typer.Option(help="Results folder.")] = Path("bench/results"),
    seeds: Annotated[int, typer.Option(help="Seeded scenes per setting.")] = 20,
    quick: Annotated[bool, typer.Option(help="A small run.")] = False,
    only: Annotated[list[str] | None, typer.Option(
        help="Rerun just this group (repeatable; e.g. home, pi) and merge it into "
             "stpp.json.")] = None,
) -> None:
    """STPP's evaluation reproduced on the simulator (STPP, G-RSSI, OTrack), and STPP's
    home ground and π flips beside the hologram methods."""
    from tagorder.bench.stpp import run

    try:
        run(out, seeds=seeds, quick=quick, only=only)
    except ValueError as exc:
        _fail(exc)


@bench_app.command("speed")
def bench_speed(
    out: Annotated[Path, typer.Option(help="Results folder.")] = Path("bench/results"),
    quick: Annotated[bool, typer.Option(help="A small run (seconds, for a smoke test).")]
    = False,
    only: Annotated[list[str] | None, typer.Option(
        help="Rerun only these parts (kernel, float32, end_to_end, growth, coarse_to_fine, "
             "realtime, aisle, distributed), keeping the others' results.")] = None,
) -> None:
    """Kernel vs numpy reference, end-to-end locate time, cost growth, streaming aisle
    (whole process, Parquet and CSV), real-time updates and Dask workers; writes
    speed.json and prints it."""
    from tagorder.bench.speed import run, select_parts

    try:
        select_parts(only or None)  # an unknown part is an error before anything runs
    except ValueError as exc:
        _fail(exc)
    console.print_json(json.dumps(run(out, quick=quick, only=only or None)))


@bench_app.command("load")
def bench_load(
    out: Annotated[Path, typer.Option(help="Results folder.")] = Path("bench/results"),
    n_reads: Annotated[int, typer.Option(help="Reads in the synthetic bundle.")] = 1_000_000,
    repeats: Annotated[int, typer.Option(help="Timed repeats.")] = 5,
) -> None:
    """Time loading a 1 M-read bundle from CSV and from Parquet."""
    from tagorder.bench.load import run

    console.print_json(json.dumps(run(out, n_reads=n_reads, repeats=repeats)))


from tagorder.acquire.commands import register as _register_acquire  # noqa: E402

_register_acquire(app, bench_app)  # survey, emulate*, calibrate-speed, bench survey
from tagorder.service.cli import register as _register_service  # noqa: E402

_register_service(app)
from tagorder.track.cli import register as _register_track  # noqa: E402

_register_track(app, _fail, console, bench_app)
from tagorder.bench.realism_cli import register as _register_realism  # noqa: E402

_register_realism(bench_app, console, _fail)


if __name__ == "__main__":  # pragma: no cover
    app()
