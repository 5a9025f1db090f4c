"""Strong reflectors in the shelf around the tag row: what makes a tag's phase error its own.

Measured on the real AdaRF recordings (issue 9, ``tagorder bench realism``): at the true
tag position the residual phase (one offset per antenna and channel removed) is ~0.85 rad
rms, yet it changes only ~0.17-0.19 rad rms between reader locations 2 cm apart;
adjacent tags' residual curves correlate ~0.25, tags further apart not (or slightly
negatively), and tag i's curve does not match tag i+1's shifted by the spacing, so no
pattern shared by all tags relative to their position (an antenna pattern) explains it.
The repository's rooms of planes and distant scatterers give errors that are small
(``low``: 0.08 rad), or shared by neighbours and a function of the position relative to
the tag (``prevalent``: 0.34 rad, adjacent 0.82, shifted 0.61).

What reproduces the measurements is a set of strong reflectors *in the shelf around the
row*, a shelf-length density of them (book ends, uprights, the far sides of books, the
shelf back and its edges): each tag sees the few nearest at 15-50 cm, at different angles
from its neighbours', so its error is its own smooth function of the reader position.
They are point scatterers (bistatic radar equation, :mod:`tagorder.sim.propagation`):

- ``shelf_reflectors_per_m`` of them per metre of row, uniform in x over the row
  extended by ``shelf_reflector_margin_m`` at each end, in y from the row's depth to
  ``shelf_reflector_depth_m`` behind it (never between the reader and the row), in z
  within +-0.1 m of the row's height;
- never nearer than ``shelf_reflector_min_distance_m`` to a tag (rejection sampling): a
  reflector a few cm from a tag changes slowly with the reader position, and a per-row
  offset absorbs it; the smoothness measured (a correlation length of ~10 cm in reader
  position) asks for reflectors tens of cm from the tags;
- scattering length ``rho`` uniform in ``shelf_reflector_rho_m`` (m), a random phase each.

Their number per metre (not per tag) keeps the room the same whatever the tag spacing.

Each tag also has its own angle-dependent phase response (:func:`tag_phase_pattern`).
Session 8 found what the statistics above missed: on the real recordings the error is
small and slow at broadside and grows toward the aperture's edges, about 3x in rms and
3-4x in its change per 2 cm (``residual_by_u``, ``step_by_u`` of :mod:`tagorder.bench.realism`),
while these reflectors and a pattern in the sine of the angle gave a flat profile whose
change per 2 cm was largest at broadside. The ``matched`` room now takes the pattern in
the angle's tangent, growing toward grazing angles, with reflectors half as strong; the
pattern carries most of the error and the reflectors most of the neighbours' correlation.
Before that, the values were fitted by grid searches (:func:`tagorder.bench.realism.fit_room`, every
round recorded in ``bench/results/realism.md``) on the development sets' statistics, with
the fit's own seeds (1000-), never the seeds the comparison reports: three rounds on
D2-train's 6-tag geometry, then, because the simulated residual grows with the number of
tags (1.11 rad with 8 tags where the same room gave 0.88 with 6; the real sets show
0.83 and 0.85), a last round on D2-test's 8-tag geometry, the accuracy comparison's.
"""

from __future__ import annotations

import numpy as np

from tagorder.sim.scene import Scene

Z_HALF_M = 0.1
"""Half-height of the band the reflectors are placed in, about the row's height (m)."""

GROWTH_U_MAX = 0.75
"""The pattern's growth toward grazing angles stops at this |u|: the real recordings
measure it up to |u| = 0.75 (``bench/results/realism.md``), nothing beyond."""

TAN_MAX = 3.0
"""The ``'tangent'`` axis is bounded at +-3 (|u| = 0.95): the tangent grows without bound
at grazing angles (a reader beside the tag, a turntable's or a belt's geometry)."""


def shelf_reflectors(scene: Scene, tag_xyz_m: np.ndarray, rng: np.random.Generator
                     ) -> tuple[np.ndarray, np.ndarray]:
    """The shelf reflectors of ``scene`` around the tags.

    Parameters
    ----------
    scene : Scene
        ``shelf_reflectors_per_m``, ``shelf_reflector_rho_m``,
        ``shelf_reflector_min_distance_m``, ``shelf_reflector_depth_m``,
        ``shelf_reflector_margin_m``, ``shelf_distance_m``.
    tag_xyz_m : ndarray, shape (n, 3)
        Shelf tags (survey frame: +y from the reader toward the shelf).
    rng : numpy.random.Generator

    Returns
    -------
    xyz_m : ndarray, shape (m, 3)
    rho_m : ndarray, shape (m,), complex
        Scattering lengths (m) with each reflector's own phase.
    """
    tags = np.asarray(tag_xyz_m, dtype=float)
    margin = scene.shelf_reflector_margin_m
    x0, x1 = float(tags[:, 0].min()) - margin, float(tags[:, 0].max()) + margin
    n = int(round(scene.shelf_reflectors_per_m * (x1 - x0)))
    if n == 0:
        return np.zeros((0, 3)), np.zeros(0, complex)
    y0 = float(tags[:, 1].min())
    zc = float(tags[:, 2].mean())
    d_min = scene.shelf_reflector_min_distance_m
    kept = np.zeros((0, 3))
    for _ in range(20):  # rejection sampling, in batches
        m = 4 * n
        cand = np.column_stack([rng.uniform(x0, x1, m),
                                y0 + rng.uniform(0.0, scene.shelf_reflector_depth_m, m),
                                zc + rng.uniform(-Z_HALF_M, Z_HALF_M, m)])
        d = np.linalg.norm(cand[:, None, :] - tags[None, :, :], axis=2).min(axis=1)
        kept = np.vstack([kept, cand[d >= d_min]])
        if len(kept) >= n:
            break
    kept = kept[:n]
    lo, hi = scene.shelf_reflector_rho_m
    rho = rng.uniform(lo, hi, len(kept)) * np.exp(1j * rng.uniform(0, 2 * np.pi, len(kept)))
    return kept, rho


def tag_phase_pattern(scene: Scene, tag_to_reader_m: np.ndarray, tag: np.ndarray,
                      n_tags: int, rng: np.random.Generator) -> np.ndarray:
    """Each tag's own angle-dependent phase response, per read (rad).

    A tag antenna's phase response depends on the direction it is read from, and more so
    when it is stuck on a book (its dielectric and foil) beside other tags: a smooth
    function of the direction, different for each tag, the same on every channel and at
    every reading distance (what the real recordings show, issue 9). Modelled per tag as
    a sum of three cosines of a direction coordinate ``w``::

        psi_t(w) = sigma * (1 + growth * u**2) * sqrt(2 / 3) * sum_j cos(2 pi f_tj w + phi_tj)

    ``u`` is the sine of the angle between the reader's direction (seen from the tag) and
    the shelf normal in the horizontal plane; ``w`` is ``u`` (``tag_pattern_axis='sine'``)
    or the angle's tangent (``'tangent'``: the reader's offset along the rail over its
    distance, so the pattern changes at an even pace in reader travel, where one in ``u``
    slows toward the edges as ``cos**3`` of the angle). ``f_tj`` is uniform in
    ``tag_pattern_cycles`` (cycles per unit of ``w``), ``phi_tj`` uniform; ``sigma =
    tag_pattern_phase_rad`` is the rms at broadside and ``growth = tag_pattern_growth``
    makes it grow toward grazing angles, up to |u| = :data:`GROWTH_U_MAX` and constant
    beyond, as the real error does (AdaRF's D2: a residual of 0.34-0.48 rad at |u| < 0.15
    and 1.07-1.16 rad at 0.6-0.75 after one offset per row, ``bench/results/realism.md``).
    ``w`` on the tangent axis is bounded at +-:data:`TAN_MAX`.

    Parameters
    ----------
    tag_to_reader_m : ndarray, shape (n_reads, 3)
        Reader antenna minus tag position at each read (m).
    tag : ndarray, shape (n_reads,), int
        Tag (layout row) of each read.
    n_tags : int
        Tags in the layout.
    """
    v = np.asarray(tag_to_reader_m, dtype=float)
    u = v[:, 0] / np.maximum(np.hypot(v[:, 0], v[:, 1]), 1e-9)
    if scene.tag_pattern_axis == "tangent":
        w = np.clip(v[:, 0] / np.maximum(np.abs(v[:, 1]), 1e-9), -TAN_MAX, TAN_MAX)
    else:
        w = u
    lo, hi = scene.tag_pattern_cycles
    f = rng.uniform(lo, hi, (n_tags, 3))
    phi = rng.uniform(0, 2 * np.pi, (n_tags, 3))
    arg = 2 * np.pi * f[tag] * w[:, None] + phi[tag]
    uc = np.minimum(np.abs(u), GROWTH_U_MAX)
    amp = scene.tag_pattern_phase_rad * (1.0 + scene.tag_pattern_growth * uc * uc)
    return amp * np.sqrt(2.0 / 3.0) * np.cos(arg).sum(axis=1)


def tag_coupling(scene: Scene, ant_m: np.ndarray, boresight: np.ndarray, tag_m: np.ndarray,
                 freq_hz: np.ndarray, time_s: np.ndarray, tag: np.ndarray, kin,
                 tag_xyz_m: np.ndarray, env, direct: np.ndarray,
                 rng: np.random.Generator) -> np.ndarray:
    """The field coupled into each read's tag by its neighbours (one-way, complex).

    Tags a few cm apart are not independent: each tag antenna re-radiates part of the
    field it receives, and its neighbours pick it up (mutual coupling). On the real
    recordings the error grows as the tags close up: AdaRF's D3 train holds one row of 8
    tags at 4, 6, 8 and 10 cm, and there the residual at the true position is 1.07, 1.02,
    0.94 and 0.75 rad, ``default``'s median error (the run's common shift removed) 3.2,
    3.6, 1.8 and 1.7 cm and its exact order 0.49, 0.65, 0.89 and 0.94, where the matched
    room without coupling keeps 1.3-1.8 cm and 0.86-1.00 at every spacing
    (``bench/results/README.md``, session 24). Modelled as a point scatterer at each other
    tag j within ``tag_coupling_range_m`` of tag i, with the bistatic law of the room's
    scatterers (:mod:`tagorder.sim.propagation`: amplitude ``|rho| / (L1 L2)`` times the
    reader's pattern toward j, ``L1`` reader to j, ``L2`` j to i, phase ``k (L1 + L2) +
    arg rho``). By reciprocity a pair couples alike both ways: ``rho_ij = rho_ji =
    sqrt(m_i m_j) exp(i (a_i + a_j))``, each tag's ``m`` uniform in ``tag_coupling_rho_m``
    and ``a`` uniform. Where the coupled field at a read, summed over its neighbours, is
    stronger than ``tag_coupling_max`` times the direct path's, it is scaled down to that
    (the point-scatterer law has no bound as two tags touch; the recordings measure
    nothing below 4 cm).

    Parameters
    ----------
    ant_m, boresight, tag_m : ndarray, shape (n, 3)
        Each read's antenna phase centre, boresight and tag position (world frame, m).
    freq_hz, time_s, tag : ndarray, shape (n,)
        Carrier (Hz), time (s) and tag (layout row) of each read.
    kin : tagorder.sim.motion.Kinematics
        Where the tags are at each time (``tags_world``).
    tag_xyz_m : ndarray, shape (n_tags, 3)
        Every tag's layout position (survey frame, m).
    env : tagorder.sim.propagation.Environment
        The reader antenna's pattern.
    direct : ndarray, shape (n,), complex
        Each read's direct path (:func:`tagorder.sim.propagation.one_way_channel`).

    Returns
    -------
    ndarray, shape (n,), complex
        To be added to the one-way channel of each read.
    """
    from tagorder import C_M_S
    from tagorder.sim.propagation import _norm, _pattern_of

    n_t = len(tag_xyz_m)
    out = np.zeros(len(freq_hz), dtype=np.complex128)
    lo, hi = scene.tag_coupling_rho_m
    if hi <= 0 or n_t < 2 or len(freq_hz) == 0:
        return out
    strength = rng.uniform(lo, hi, n_t)
    phase = rng.uniform(0.0, 2 * np.pi, n_t)
    # each tag's neighbours within range, by x first (a long aisle has thousands of tags)
    xyz = np.asarray(tag_xyz_m, dtype=np.float64)
    by_x = np.argsort(xyz[:, 0], kind="stable")
    xs = xyz[by_x, 0]
    reach = scene.tag_coupling_range_m
    pairs: list[np.ndarray] = [np.zeros(0, dtype=np.int64)] * n_t  # by layout row
    for pos, i in enumerate(by_x):
        a, b = np.searchsorted(xs, [xs[pos] - reach, xs[pos] + reach], side="left")
        js = by_x[a:b]
        pairs[i] = js[(js != i) & (np.linalg.norm(xyz[js] - xyz[i], axis=1) < reach)]
    width = max((len(js) for js in pairs), default=0)
    if width == 0:
        return out
    nb = np.full((n_t, width), -1, dtype=np.int64)
    for i, js in enumerate(pairs):
        nb[i, :len(js)] = js
    k = 2 * np.pi * freq_hz / C_M_S
    scale = C_M_S / freq_hz / (4 * np.pi)
    for slot in range(width):
        j = nb[tag, slot]
        sel = np.flatnonzero(j >= 0)
        if len(sel) == 0:
            continue
        j = j[sel]
        i = tag[sel]
        tj = kin.tags_world(time_s[sel], xyz[j])
        v1 = tj - ant_m[sel]
        l1 = _norm(v1)
        l2 = np.maximum(_norm(tag_m[sel] - tj), 1e-3)
        rho = np.sqrt(strength[i] * strength[j])
        amp = rho * _pattern_of(v1, l1, boresight[sel], env) * scale[sel] / (l1 * l2)
        out[sel] += amp * np.exp(1j * (k[sel] * (l1 + l2) + phase[i] + phase[j]))
    limit = scene.tag_coupling_max * np.abs(direct)
    big = np.abs(out) > limit
    out[big] *= limit[big] / np.abs(out[big])
    return out
