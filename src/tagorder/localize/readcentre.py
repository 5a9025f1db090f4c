"""The read centre: where along the path a tag was heard loudest, as a check on its
placement (``default``'s item 13).

A reader hears a tag loudest about where it passes it (the antenna's beam and the range
both peak there), so the RSSI-weighted mean of the antenna positions of a tag's reads,
its *read centre*, follows its along-shelf position. Not closely: the beam is wide, a
short aperture pulls the centres of the tags at its ends inwards (the AdaRF recordings'
1 m of stops: slope about 0.5) and multipath moves it, so the centres of one survey's
tags scatter by several cm about a line in their placements. A placement on a wrong lobe
of a phase image, though, can lie tens of cm from where the tag was heard; this module
finds such placements and the band of x the tag's read centre allows.

Functions
---------
read_centre_x(reads)
    One tag's read centre (m), or None.
centre_windows(estimates, candidates)
    Per tag with a placement too far from the survey's line: the x band its read centre
    allows.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence

import numpy as np
from scipy.stats import theilslopes

from tagorder.model import Reads, TagEstimate

CENTRE_SIGMAS = 5.0
"""A tag's read centre further than this many robust σ (1.4826 × the median absolute
deviation) of the survey's residuals from the line through the survey's centres is out
of line, at least :data:`CENTRE_FLOOR_M` (module docstring of
:mod:`tagorder.localize.default`, item 13)."""

CENTRE_FLOOR_M = 0.4
"""The least distance (m, in read-centre terms) from the survey's line that puts a
placement out of line. On the real recordings no candidate placement lies further than
0.36 m out of line (D3 train; their centres lie up to 0.33 m from the true x); in the
matched room a few centres are 0.35-0.45 m off (a reflector near a few neighbours), and
a floor of 0.3 m moved 1-2 right tags in 100 dense surveys (0.4 m: one)."""

BAND_SIGMAS = 3.0
"""A tag out of line is placed again within this many robust σ of the survey's residuals
of where its read centre puts it, at least :data:`BAND_FLOOR_M`: held closer than the
test that found it (dev, paired: ``stpp-home-pi`` with a sparse cart 0.770 → 0.828
against a band as wide as the test, the matched room at 0.4 m 0.341 → 0.355)."""

BAND_FLOOR_M = 0.15
"""The least half-width (m, in read-centre terms) of the band a tag out of line is
placed again in."""

AGREE_M = 0.05
"""A tag whose candidate placements all lie out of line but within this distance (m) of
each other is left: the phase data agree with themselves, and a far lobe shows as
candidates that disagree, so its read centre is the likelier outlier (in the matched
room a reflector pulls a few neighbours' centres 0.35-0.45 m; dev: 3 right tags of 300
dense surveys were moved without this, 1 with it)."""

CENTRE_MIN_READS = 8
"""A tag with fewer reads that carry an RSSI has no read centre (``default``'s fewest
reads to place a tag)."""

CENTRE_MIN_TAGS = 5
"""Fewer tags with a read centre and a placement: no check."""

CENTRE_MIN_SLOPE = 0.2
"""A survey whose centres follow its placements with a slope below this (the line's,
by Theil and Sen) says nothing about x by its read centres: no check."""

CENTRE_MAX_FIT = 400
"""The line is fitted to at most this many tags (evenly spaced in their order along x;
the Theil-Sen estimate is quadratic in their number), its residuals taken for all."""


def read_centre_x(reads: Reads, min_reads: int = CENTRE_MIN_READS) -> float | None:
    """The RSSI-weighted (linear power) mean antenna x of ``reads`` (m), over the reads
    with a finite RSSI and antenna x; None where fewer than ``min_reads`` have both (no
    RSSI reported, or no antenna positions resolved).

    Parameters
    ----------
    reads : Reads
        One tag's reads, antenna positions resolved (``antenna_xyz_m``, shape (n, 3), m).
    min_reads : int
        The fewest reads with an RSSI to take a centre from (:data:`CENTRE_MIN_READS`).
    """
    xyz = reads.antenna_xyz_m
    if xyz is None or len(reads) == 0:
        return None
    rssi = np.asarray(reads.rssi_dbm, dtype=np.float64)
    x = np.asarray(xyz[:, 0], dtype=np.float64)
    ok = np.isfinite(rssi) & np.isfinite(x)
    if ok.sum() < max(min_reads, 1):
        return None
    rssi, x = rssi[ok], x[ok]
    w = np.power(10.0, (rssi - rssi.max()) / 10.0)
    return float(np.sum(w * x) / np.sum(w))


def centre_windows(estimates: Sequence[TagEstimate],
                   candidates: Callable[[TagEstimate], list[float]] | None = None, *,
                   sigmas: float = CENTRE_SIGMAS, floor_m: float = CENTRE_FLOOR_M,
                   band_sigmas: float = BAND_SIGMAS, band_floor_m: float = BAND_FLOOR_M,
                   agree_m: float = AGREE_M, within_m: tuple[float, float] | None = None
                   ) -> dict[str, tuple[float, float]]:
    """The tags with a placement out of line with their read centre
    (``info["read_centre_x_m"]``), each with the band of x its centre allows.

    A line ``c = a + b x`` is fitted by Theil and Sen to the tags' read centres ``c``
    against their placements ``x`` (the median of a tag's ``candidates``); a placement
    whose residual lies further than ``t = max(sigmas × s, floor_m)`` from the
    residuals' median ``m`` (``s``: 1.4826 × the tags' residuals' median absolute
    deviation) is out of line. A tag with any candidate out of line gets the band
    ``(c − a − m) / b ± h / b``, ``h = max(band_sigmas × s, band_floor_m)``: where its
    centre puts it, unless it has two or more candidates, every one out of line, all
    within ``agree_m`` of each other (:data:`AGREE_M`).

    Parameters
    ----------
    candidates : callable, optional
        A tag's candidate placements' x (m), finite ones counted; default its ``x_m``.
    within_m : (float, float), optional
        The search region's x bounds (m): each band is clipped to them, and a tag whose
        band misses them gets none.

    Returns
    -------
    dict
        EPC -> (x_lo, x_hi), metres; empty where fewer than :data:`CENTRE_MIN_TAGS` tags
        have both, or the slope is below :data:`CENTRE_MIN_SLOPE`.
    """
    pick = candidates if candidates is not None else (lambda e: [e.x_m])
    have = []
    for e in estimates:
        c = e.info.get("read_centre_x_m")
        xs = [float(v) for v in pick(e) if v is not None and math.isfinite(v)]
        if c is not None and math.isfinite(c) and xs:
            have.append((e.epc, float(np.median(xs)), float(c), xs))
    if len(have) < CENTRE_MIN_TAGS:
        return {}
    have.sort(key=lambda t: (t[1], t[0]))  # ties by EPC: the same fit in any order
    x = np.array([t[1] for t in have])
    c = np.array([t[2] for t in have])
    fit = np.unique(np.linspace(0, len(have) - 1, min(len(have), CENTRE_MAX_FIT)).round()
                    .astype(int))
    if np.ptp(x[fit]) <= 0:
        return {}
    slope, intercept = (float(v) for v in theilslopes(c[fit], x[fit])[:2])
    if not slope >= CENTRE_MIN_SLOPE:
        return {}
    res = c - (intercept + slope * x)
    med = float(np.median(res))
    s = 1.4826 * float(np.median(np.abs(res - med)))
    thr = max(sigmas * s, floor_m)
    half = max(band_sigmas * s, band_floor_m)
    out: dict[str, tuple[float, float]] = {}
    for epc, _, ci, xs in have:
        out_of_line = [abs(ci - intercept - slope * xc - med) > thr for xc in xs]
        if not any(out_of_line) or (len(xs) > 1 and all(out_of_line)
                                    and max(xs) - min(xs) <= agree_m):
            continue
        mid = (ci - intercept - med) / slope
        lo, hi = mid - half / slope, mid + half / slope
        if within_m is not None:
            lo, hi = max(lo, within_m[0]), min(hi, within_m[1])
        if hi > lo:
            out[epc] = (lo, hi)
    return out
