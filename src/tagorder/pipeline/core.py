"""What every path through the pipeline shares: the search region, the preparation of a
bundle in memory, and the result from per-tag estimates."""

from __future__ import annotations

import numpy as np

from tagorder import DEFAULT_METHOD as DEFAULT_METHOD  # re-exported (tagorder.pipeline)
from tagorder.model import Bundle, Catalog, Poses, Result, Survey, TagEstimate
from tagorder.model.geometry import extent, resolve_antenna_positions
from tagorder.order import assign_ranks, misplaced_report
from tagorder.order.slots import RATE


def search_region(survey: Survey, poses: Poses, antenna_xyz_m: np.ndarray | None) -> np.ndarray:
    """Search bounds, shape (3, 2): ``search_region`` where given, else guessed.

    Missing axes are guessed from the ``shelf`` hint (y = shelf ± 0.3 m) and the antennas'
    reach (x over the antennas' span ± 0.6 m; z over their heights ± 0.4 m; y from 0.2 to
    2.0 m in front of the path when no shelf is given).
    """
    reg = np.full((3, 2), np.nan)
    sr = survey.search_region
    if sr is not None:
        for i, ax in enumerate((sr.x_m, sr.y_m, sr.z_m)):
            if ax is not None:
                reg[i] = ax
    if antenna_xyz_m is not None and len(antenna_xyz_m):
        lo, hi = extent(antenna_xyz_m)
    else:
        lo = hi = np.array([poses.x_m.min(), poses.y_m.min(), poses.z_m.min()])
    if np.isnan(reg[0, 0]):
        reg[0] = (lo[0] - 0.6, hi[0] + 0.6)
    if np.isnan(reg[1, 0]):
        reg[1] = ((survey.shelf_y_m - 0.3, survey.shelf_y_m + 0.3)
                  if survey.shelf_y_m is not None else (hi[1] + 0.2, hi[1] + 2.0))
    if np.isnan(reg[2, 0]):
        reg[2] = (max(lo[2] - 0.4, 0.0), hi[2] + 0.4)
    return reg


def prepare(bundle: Bundle) -> tuple[Bundle, list[str]]:
    """Resolve antenna positions and, when there is a catalogue, drop reads of EPCs the
    catalogue does not know (stray tags in the room). Returns the bundle to work on and
    the ignored EPCs."""
    reads = bundle.reads
    ignored: list[str] = []
    if bundle.catalog is not None:
        known = np.isin(reads.epcs, bundle.catalog.epc)
        ignored = [str(e) for e in reads.epcs[~known]]
        if ignored:
            reads = reads.take(known[reads.epc_index]).compact()
    if reads.antenna_xyz_m is None:
        reads = resolve_antenna_positions(reads, bundle.poses, bundle.survey)
    out = Bundle(bundle.survey, reads, bundle.poses, bundle.catalog, None, bundle.path,
                 list(bundle.notes))
    return out, ignored


def assemble_result(name: str, estimates: list[TagEstimate], unplaced: dict[str, str],
                    ignored: list[str], catalog: Catalog | None, *,
                    misplaced_rate: float = RATE) -> Result:
    """A Result from per-tag estimates: ranks, the catalogue diff (``misplaced_rate``: the
    prior rate of misplaced books, :func:`tagorder.order.misplaced_report`) and the notes
    (every executor's, :func:`tagorder.pipeline.locate`)."""
    ranked = assign_ranks(estimates)
    result = Result(method=name, tags=ranked, unplaced=sorted(unplaced), notes=dict(unplaced))
    result.notes.update({e: "not in the catalogue (ignored)" for e in ignored})
    if catalog is not None:
        rep = misplaced_report(ranked, catalog, rate=misplaced_rate)
        result.misplaced = [m.epc for m in rep.misplaced]
        result.misplacements = rep.misplaced
        result.uncertain = rep.uncertain
        result.uncertain_reason = rep.uncertain_reason
        result.missing = rep.missing
    result.ignored = ignored
    return result
