"""``make demo``: a library shelf in a cluttered room with misplaced books, end to end."""

from __future__ import annotations

from pathlib import Path

import numpy as np
from rich.console import Console

from tagorder.report import print_result


def run_demo(out: Path, *, seed: int = 7, console: Console | None = None) -> dict:
    """Simulate the ``library-demo`` preset, write the bundle, locate with ``default``,
    print the measured order beside the catalogue's, score it against truth and write
    ``hologram.png`` and ``shelf.png``. Returns the score as a dict."""
    from tagorder import sim
    from tagorder.io import load_bundle, write_bundle
    from tagorder.io.resultio import write_result
    from tagorder.localize import Context, get_method
    from tagorder.localize.holobase import tag_region
    from tagorder.localize.hologram import Grid, image
    from tagorder.pipeline import locate_bundle, prepare, search_region
    from tagorder.plots import plot_hologram, plot_shelf
    from tagorder.score import score_result

    console = console or Console()
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    bundle_dir = write_bundle(sim.simulate("library-demo", seed=seed), out / "bundle")
    bundle = load_bundle(bundle_dir)
    console.print(f"simulated [bold]library-demo[/] (seed {seed}): {len(bundle.reads)} reads "
                  f"of {bundle.reads.n_tags} books -> {bundle_dir}")
    result = locate_bundle(bundle, "default")
    write_result(result, out / "result.json")
    print_result(console, result, bundle.catalog)
    s = score_result(result.to_json(), bundle.truth) if bundle.truth is not None else None
    if s is not None:
        console.print(
            f"against truth: exact order {s.exact:.0%}, within ±1 {s.within1:.0%}, "
            f"median |Δx| {100 * (s.x_err_median_m or 0):.2f} cm, misplaced precision "
            f"{s.misplaced_precision:.0%} recall {s.misplaced_recall:.0%}")
    # a hologram of one misplaced book (or the first book) with the truth marked
    work, _ = prepare(bundle)
    target = result.misplaced[0] if result.misplaced else result.tags[0].epc
    tag = work.reads.for_epc(target)
    loc = get_method("default")
    ctx = Context(work.survey, work.poses,
                  search_region(work.survey, work.poses, work.reads.antenna_xyz_m))
    region = tag_region(tag, ctx)
    zmid = float(np.mean(region[2]))
    grid = Grid.regular(np.array([region[0], region[1], [zmid, zmid]]), (0.004, 0.004, 1.0))
    va = loc.virtual_antennas(tag)
    img = image(loc.problem(va, tag, ctx), grid).reshape(grid.shape)[:, :, 0]
    est = result.by_epc()[target]
    truth_xy = None
    if bundle.truth is not None:
        p = bundle.truth.position_of()[target]
        truth_xy = (float(p[0]), float(p[1]))
    plot_hologram(grid.axes[0], grid.axes[1], img, out / "hologram.png", truth_xy=truth_xy,
                  estimate_xy=(est.x_m, est.y_m), title=f"hologram of {target}")
    plot_shelf(result, bundle, out / "shelf.png")
    console.print(f"wrote {out / 'result.json'}, {out / 'hologram.png'}, {out / 'shelf.png'}")
    return {} if s is None else s.to_json()

