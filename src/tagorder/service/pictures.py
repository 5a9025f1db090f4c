"""A tag's hologram picture for the dashboard: the default method's 2D hologram at the
tag's height (as ``make demo`` draws it), with the survey's estimate marked. Drawn on
first request and kept in ``data_dir/pictures/<digest>/<epc>.png``."""

from __future__ import annotations

import threading
from pathlib import Path

import numpy as np

_draw = threading.Lock()  # pyplot is not thread-safe


def hologram_png(bundle_dir: Path, epc: str, estimate_xy: tuple[float, float] | None,
                 out: Path, *, step_m: float = 0.004) -> Path:
    """Draw the hologram of ``epc`` (from the bundle at ``bundle_dir``) into ``out``.

    Raises
    ------
    KeyError
        The bundle has no reads of ``epc``.
    """
    from tagorder.io import load_bundle
    from tagorder.localize import Context, get_method
    from tagorder.localize.holobase import tag_region
    from tagorder.localize.hologram import Grid, image
    from tagorder.pipeline import prepare, search_region
    from tagorder.plots import plot_hologram

    if out.is_file():
        return out
    bundle = load_bundle(bundle_dir)
    if epc not in set(str(e) for e in bundle.reads.epcs):
        raise KeyError(f"the survey has no reads of {epc}")
    bundle.catalog = None  # every read tag, known to a catalogue or not
    work, _ = prepare(bundle)
    tag = work.reads.for_epc(epc)
    loc = get_method("default")
    ctx = Context(work.survey, work.poses,
                  search_region(work.survey, work.poses, work.reads.antenna_xyz_m))
    region = tag_region(tag, ctx)
    zmid = float(np.mean(region[2]))
    grid = Grid.regular(np.array([region[0], region[1], [zmid, zmid]]), (step_m, step_m, 1.0))
    img = image(loc.problem(loc.virtual_antennas(tag), tag, ctx), grid).reshape(grid.shape)
    out.parent.mkdir(parents=True, exist_ok=True)
    tmp = out.with_name(f".{out.name}.{threading.get_ident()}.tmp.png")
    with _draw:
        plot_hologram(grid.axes[0], grid.axes[1], img[:, :, 0], tmp, estimate_xy=estimate_xy,
                      title=f"hologram of {epc}")
    tmp.replace(out)
    return out
