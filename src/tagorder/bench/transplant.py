"""``tagorder bench transplant``: which part of the real phase error decides each method's accuracy?

A real recording keeps its reads (times, antenna positions, channels, RSSI); its phases are
replaced by synthetic ones built from the geometry at the *true* tag positions plus a
transform of the recording's own residual curve (:func:`tagorder.bench.realism.residual_curves`:
per tag, row (antenna, channel) and 2 cm reader location, the phase error at the true
position after one offset per row):

    θ = 4π f d_true / c + o_row + T(R)[tag, row, location] + n,   n ~ N(0, noise_rad²)

with ``o_row`` an arbitrary offset per row. The transforms ``T`` (``MODES``):

``same``
    ``R`` itself. If a method's accuracy here equals its accuracy on the untouched
    recording, the residual at the true positions is all that decides it (the reads' other
    properties, and anything between the locations, do not).
``none``
    no residual: geometry and noise only (an upper bound; every method should be ~1).
``negated``
    ``−R``.
``mirrored``
    ``R`` mirrored about the tag (the location at ``2 x_tag − x``): the same curve with
    the sides of the tag swapped.
``other-tag``
    the curve of the tag three places on in the true order (cyclically), at the same reader
    locations: an error of the same statistics, not tied to this tag's position.
``smooth``
    a cubic in ``u`` (the sine of the reader's direction from the tag's normal, in the
    horizontal plane), fitted per tag to its channel-averaged, unwrapped curve;
``rough``
    ``R`` minus that cubic;
``central``
    ``R`` where ``|u| < 0.4``, the cubic elsewhere (the wide-angle detail removed).

Nothing of a recording is written: the report holds accuracies only.
"""

from __future__ import annotations

import json
import time
import warnings
from dataclasses import replace
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from tagorder import C_M_S
from tagorder.model import Bundle

if TYPE_CHECKING:
    from tagorder.bench.realism import TagCurves

MODES = ("same", "none", "negated", "mirrored", "other-tag", "smooth", "rough", "central")
METHODS = ["default", "adarf-l1", "mobitagbot-mf", "tagoram-dah"]
CENTRAL_U = 0.4
"""``central``: the real curve is kept where ``|u|`` is below this."""


def _cubic_in_u(curves: np.ndarray, u: np.ndarray) -> np.ndarray:
    """Per location, the cubic in ``u`` fitted to the channel-averaged, unwrapped curve.

    Parameters
    ----------
    curves : ndarray, shape (n_rows, n_loc)
        One tag's residual curves (rad, NaN where unread).
    u : ndarray, shape (n_loc,)

    Returns
    -------
    ndarray, shape (n_loc,)
        The fit at every location (rad); zeros when fewer than 8 locations were read.
    """
    with warnings.catch_warnings():  # locations no row read: NaN, on purpose
        warnings.simplefilter("ignore", RuntimeWarning)
        mean = np.angle(np.nanmean(np.exp(1j * curves), axis=0))
    ok = np.isfinite(mean) & np.isfinite(u)
    if ok.sum() < 8:
        return np.zeros(len(u))
    coef = np.polynomial.polynomial.polyfit(u[ok], np.unwrap(mean[ok]), 3)
    return np.polynomial.polynomial.polyval(np.where(np.isfinite(u), u, 0.0), coef)


def transplant_bundle(bundle: Bundle, mode: str, *, step_m: float = 0.02,
                      noise_rad: float = 0.02, seed: int = 0,
                      curves: TagCurves | None = None) -> Bundle:
    """``bundle`` with its truth tags' phases rebuilt from the geometry and ``mode``'s
    transform of their residual curves (module docstring). Other EPCs' reads are kept
    unchanged.

    Parameters
    ----------
    bundle : Bundle
        With ``truth.json``.
    mode : str
        One of ``MODES``.
    step_m : float
        Reader-location bin along x (m), as for the residual curves.
    noise_rad : float
        Standard deviation of the fresh phase noise (rad).
    curves : TagCurves, optional
        ``residual_curves(bundle, step_m=step_m)``, when the caller already has them
        (several modes of one bundle).

    Raises
    ------
    ValueError
        Unknown mode, or no truth (:func:`~tagorder.bench.realism.residual_curves`).
    """
    from tagorder.bench.realism import residual_curves, truth_tag_reads
    from tagorder.model.geometry import resolve_antenna_positions

    if mode not in MODES:
        raise ValueError(f"unknown transplant mode {mode!r}; modes: {', '.join(MODES)}")
    if curves is None:
        curves = residual_curves(bundle, step_m=step_m)
    reads = bundle.reads
    if reads.antenna_xyz_m is None:
        reads = resolve_antenna_positions(reads, bundle.poses, bundle.survey)
    ant = reads.antenna_xyz_m
    loc = np.round(ant[:, 0] / step_m).astype(np.int64)
    lo = int(loc.min())
    n_loc = int(loc.max()) - lo + 1
    loc_x = (np.arange(n_loc) + lo) * step_m
    row_of = {r: i for i, r in enumerate(curves.rows)}
    tag_xyz, tag_reads = truth_tag_reads(bundle, reads)
    reader_y = float(np.mean(ant[:, 1]))
    rng = np.random.default_rng(seed)
    phase = reads.phase_rad.copy()
    n_tags = len(tag_xyz)
    for t, m in tag_reads:
        r = curves.residual_rad[t].copy()
        dx = loc_x - tag_xyz[t, 0]
        u = dx / np.hypot(dx, reader_y - tag_xyz[t, 1])
        if mode == "none":
            r = np.zeros_like(r)
        elif mode == "negated":
            r = -r
        elif mode == "mirrored":
            src = 2 * int(round(tag_xyz[t, 0] / step_m)) - lo - np.arange(n_loc)
            inside = (src >= 0) & (src < n_loc)
            r = np.full_like(r, np.nan)
            r[:, inside] = curves.residual_rad[t][:, src[inside]]
        elif mode == "other-tag":
            r = curves.residual_rad[(t + 3) % n_tags].copy()
        elif mode in ("smooth", "rough", "central"):
            cubic = _cubic_in_u(r, u)[None, :]
            if mode == "smooth":
                r = np.where(np.isfinite(r), cubic, np.nan)
            elif mode == "rough":
                r = r - cubic
            else:
                r = np.where(np.abs(u)[None, :] < CENTRAL_U, r, cubic)
        rows = np.array([row_of[(int(a), float(f))] for a, f in
                         zip(reads.antenna[m], reads.frequency_hz[m], strict=True)])
        err = r[rows, loc[m] - lo]
        err = np.where(np.isfinite(err), err, 0.0)
        d = np.linalg.norm(ant[m] - tag_xyz[t], axis=1)
        phase[m] = np.mod(4 * np.pi * reads.frequency_hz[m] * d / C_M_S + 0.7 * rows + err
                          + rng.normal(0.0, noise_rad, len(m)), 2 * np.pi)
    return replace(bundle, reads=replace(reads, phase_rad=phase))


def _job(job: tuple[str, list[str], list[str]], _seed: int) -> dict[str, Any]:
    from tagorder.bench.realism import residual_curves
    from tagorder.io import load_bundle
    from tagorder.pipeline import locate_bundle
    from tagorder.score import score_result

    path, methods, modes = job
    b = load_bundle(path)
    curves = residual_curves(b)
    out: dict[str, Any] = {}
    for mode in ("recording", *modes):
        hb = b if mode == "recording" else transplant_bundle(b, mode, curves=curves)
        for m in methods:
            sc = score_result(locate_bundle(hb, m).to_json(), b.truth)
            out[f"{mode}|{m}"] = (sc.exact * sc.n_tags, sc.n_tags)
    return out


def run(out: Path, data: Path, *, sets: list[str], methods: list[str] | None = None,
        modes: list[str] | None = None, max_runs: int | None = None,
        workers: int = 2) -> dict[str, Any]:
    """Every method on every run of ``sets`` untouched and under each transplant mode;
    writes ``transplant.md`` and ``transplant.json`` to ``out`` (exact-order accuracy
    pooled over tags)."""
    from tagorder.bench._pool import run_scenes

    methods = methods or list(METHODS)
    modes = modes or list(MODES)
    bad = [m for m in modes if m not in MODES]
    if bad:
        raise ValueError(f"unknown transplant modes {bad}; modes: {', '.join(MODES)}")
    t0 = time.perf_counter()
    rep: dict[str, Any] = {"methods": methods, "modes": ["recording", *modes], "sets": {}}
    for s in sets:
        runs = sorted(p for p in (Path(data) / s).iterdir() if (p / "survey.json").is_file())
        if not runs:
            raise ValueError(f"{Path(data) / s}: no bundles")
        runs = runs[:max_runs] if max_runs else runs
        jobs = [(str(p), methods, modes) for p in runs]
        results = run_scenes(_job, [(j, 0) for j in jobs], workers=workers)
        table: dict[str, dict[str, float]] = {}
        for mode in rep["modes"]:
            for m in methods:
                k = f"{mode}|{m}"
                hit = sum(r[k][0] for r in results)
                n = sum(r[k][1] for r in results)
                table.setdefault(mode, {})[m] = round(hit / n, 4) if n else None
        rep["sets"][s] = {"runs": len(runs), "exact": table}
    cmd = ("tagorder bench transplant --data DATA" + "".join(f" --set {s}" for s in sets)
           + "".join(f" --method {m}" for m in methods) + "".join(f" --mode {m}" for m in modes)
           + (f" --max-runs {max_runs}" if max_runs else ""))
    rep["command"] = cmd
    rep["wall_s"] = round(time.perf_counter() - t0, 1)
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    (out / "transplant.json").write_text(json.dumps(rep, indent=1))
    (out / "transplant.md").write_text(markdown(rep))
    return rep


def markdown(rep: dict[str, Any]) -> str:
    lines = ["# Transplant: real reads, synthetic phases from the residual at the true "
             "positions\n", f"Command: `{rep['command']}` ({rep['wall_s']} s). Modes: "
             "`src/tagorder/bench/transplant.py`. Exact-order accuracy pooled over tags; "
             "`recording` is the untouched recording.\n"]
    for s, r in rep["sets"].items():
        lines += [f"\n## {s} ({r['runs']} runs)\n",
                  "| mode | " + " | ".join(rep["methods"]) + " |",
                  "|---|" + "---|" * len(rep["methods"])]
        for mode, row in r["exact"].items():
            lines.append(f"| {mode} | " + " | ".join(
                "–" if row[m] is None else f"{row[m]:.3f}" for m in rep["methods"]) + " |")
    return "\n".join(lines) + "\n"
