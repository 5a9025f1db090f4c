"""tagorder's own default method: a weighted differential hologram with calibrated errors.

Designed from what the real recordings show (issue 9; ``bench/results/real.md``): in a real
room a tag's phase carries, besides one offset per (antenna, channel) row, an error of
0.7–0.9 rad rms that is a *smooth, tag-specific function of the reader position* (it changes
~0.13 rad between locations 2 cm apart). A model with one offset per row over the whole
aperture (DAH, MobiTagbot, ``tagorder-grouped``) fits that error's low-frequency part as a
position shift; a model of phase *differences between nearby locations* cancels it to first
order. So:

1. **Differential likelihood** (:mod:`.hologram.pairs`): per row, each virtual antenna is
   paired with the ones ``gaps_m`` further along the path; the image is the von Mises
   log-likelihood Σ w cos(Δθ_meas − k·Δd) (AdaRF's L1 is the unweighted one-gap case).
   Two gaps, 2 and 4 cm: on the real development sets the pair of gaps ordered as well as
   or better than either alone (``bench/results/real.md``).
2. **Weights from the signal**: a pair's weight is the product of its two virtual
   antennas' weights, by default the bin's resultant length (repeated reads that disagree
   mark a location where the phase wandered). ``weighting='rssi'`` also multiplies by the
   received amplitude 10^(RSSI/20); it was measured *worse* on the real recordings
   (D2 test 0.69 vs 0.93 exact on 12 runs), so it is an option, not the default.
3. **π ambiguity** detected per tag and handled with doubled phases (shared preprocessing);
   a tag with too few close reads for its own test takes the survey's verdict
   (:func:`survey_pi`, session 14).
4. **Along-shelf σ from the data**, the larger of two estimates (``sigma='larger'``):
   (a) σ_x² = τ · σ_r² / Σ w g², σ_r² the weighted variance of the pair residuals,
   g = ∂(k·Δd)/∂x, τ = 1 + 2 Σ_ℓ ρ_ℓ the residuals' integrated autocorrelation along each
   row (:func:`correlation_factor`, Geyer's initial positive sequence, per gap set;
   :func:`pair_sigma_x`); (b) a block sandwich H⁻¹ S H⁻¹ in x and depth, the pairs'
   scores w·r·g summed over 10 cm of path across *all* rows (:func:`sandwich_sigma_x`).
   (a) treats the rows (channels) as independent looks; a tag's own direction-dependent
   error is the same on every channel, which (b) counts once. On the real stop-and-go
   recordings (a) alone was calibrated to within 0.15, but in continuous motion with 16
   channels (the refit ``matched`` room, session 8) it was far too sure: 34-45 false alarms
   on 10-20 clean 1-3 cm shelves, where the larger of the two gives none
   (``bench/results/README.md``, "The default's σ (session 8)"). ``sigma_scale``
   multiplies the result (1 by default: no constant fitted to data).
5. **Peak search**: the shared coarse-to-fine search compiled whole, on a coarser grid
   and with local-maximum lobes and compass refinement, since pair images are smooth
   (:mod:`.hologram.pairsearch`; 1/8 of the evaluations of the shared schedule; on the
   development sets positions within 3.4 mm of it, every real set's orders unchanged, 2 of
   300 aisle tags swapped), its height sweep every 10 cm and its coarse stages in float32
   (:attr:`DefaultLocalizer.lean_options`).
6. **Confidence** = the probability that the tag is on the right side of both its measured
   neighbours under those σ's, and the catalogue diff calls an item misplaced only when the
   probability that it is out of its slot is ≥ 0.99 (:mod:`tagorder.order.misplaced`).
7. **Baseline chosen by the survey** (``baseline='adaptive'``, :mod:`.baseline`): every
   tag is also placed with long pairs (gaps 2–64 cm, :data:`LONG_GAPS_M`), and the tags
   are placed again from each half of their channels. The halves share a smooth error and
   not white noise, so their disagreement measures the placements' white error, and the
   short and long placements' disagreement, less that, the long pairs' bias: the survey
   takes the long pairs where their estimated excess risk, averaged over its tags, is
   negative (:func:`~tagorder.localize.baseline.split_risk`; nothing fitted). E.g. a
   white-noise-dominated survey (a fast reader's few reads per bin), where short
   differences amplify the noise. The rule kept the short pairs in every one of the 226
   real development runs (session 11; since session 14 18 of 250 D1 training runs take
   the long ones, all still exact; the sign test over predicted variances of sessions
   9–10 switched one and missed most of the gain in MobiTagbot's rooms:
   ``bench/results/README.md``, "Session 11"). Tags without long pairs keep their short
   placement. A split tag's σ is never below half its halves' disagreement (|S_A − S_B|/2,
   or |L_A − L_B|/2: one sample of its white error's spread, which a wrong choice of peak
   inflates): on 10 clean matched-room shelves 0.4 m from the reader that halved the false
   alarms (35 → 18) and left the misplaced books found at 3–6 cm as they were. So a tag
   of a survey larger than :data:`~tagorder.localize.baseline.SAMPLE_TAGS`, where only a
   hash-chosen sample of about that many is split, has the floor only if it is in the
   sample (``sample_tags`` raises it). A long placement's σ is its own, never below the
   short one's, in quadrature with the two placements' disagreement less the survey's
   common shift between them (:func:`long_sigma`). Where the short pairs are few, the
   long searches' window about the short peak widens with its white σ
   (:data:`WINDOW_SIGMAS`) and the test's n_S is never below that σ² (session 14).
8. **Angle taper** (session 13): a tag's error grows with the viewing angle (the real
   recordings' residual at the true position: 0.34 rad at broadside, 1.07 rad at
   |u| 0.6–0.75, ``bench/results/realism.md``), and its part odd in u cannot be told from a
   shift of the tag. So the short pairs are searched again within
   :data:`LONG_WINDOW_M` of the first peak with every virtual antenna's weight divided by
   1 + g·u² (g = ``angle_taper``, :data:`ANGLE_TAPER`; u the sine of its angle from
   broadside seen from the first peak), and the long pairs and the halves are weighted
   alike (tapered about the first peak, though the long search is centred on the second).
   Chosen on the development data (``bench/results/README.md``, "Session 13"), all runs:
   D3 train 70.8 → 73.0 % exact, D2 train 99.2 → 100 %, D2 test unchanged at
   95.3 % (it drops above g = 1); in the matched room at 3–6 cm the misplaced books found
   144 → 147 of 160 with 4 → 0 false alarms (seeds 140–219), at the price of more false
   alarms where the reader is close (0.4 m: 45 → 62 on 60 shelves) and of one more
   search per tag.

9. **The coherent regime** (session 15): every tag of a survey of 5 to
   :data:`COHERENT_MAX_TAGS` tags is also placed by the per-row coherent image (one offset
   per (antenna, channel) row, ``mobitagbot-mf``'s) over its whole region, and where the
   median over the tags of that image's normalised peak (in single phases' terms) is at
   least :data:`COHERENT_PEAK` (0.975: the residual about one offset per row near white)
   every tag takes it (:func:`choose_coherent`; ``baseline`` ``'rows'``), with a σ as the
   long placement's (its own, never below the pairs', in quadrature with the two
   placements' disagreement less the survey's common shift). Only with
   ``baseline='adaptive'``. Where the phase error is white the coherent model compares
   every read of a row with every other, the pairs only reads a few cm apart: with few
   reads a row (a cart at 0.3 m/s and a third of the read rate, FCC's 50 channels,
   0.5 m/s) the pairs' peak is often on the wrong lobe. 20 dev scenes, exact: the sparse
   cart 0.745 → 0.993 (with 30 % of reads flipped 0.365 → 0.495), FCC 0.975 → 1.000,
   0.5 m/s 0.515 → 0.578, the low room at a tenth of the read rate 0.970 → 0.997; the
   matched room at 2 % of its read rate 0.105 → 0.098 (its rows of two reads fit one
   offset each whatever the error); 18 other settings unchanged (the matched room's
   peaks 0.78–0.94). The search costs about as much as the rest of the method (a 120-tag
   matched shelf 0.30 → 0.81 s), hence the survey size limit. On the real development
   sets no order changed (37 of 250 D1 training runs take it, still exact; D2 and D3
   never).

10. **Neighbour-correlated surveys** (session 16): where adjacent tags' residuals about
    their coherent placements correlate (the median over the survey's adjacent pairs of
    :func:`~tagorder.localize.neighbours.residual_correlation` at least
    :data:`COHERENT_RHO`, 0.75), the error of the per-row model is mostly common to
    neighbours (a reflector that tags a few cm apart see alike): it moves them together,
    not past each other, and what the pairs gain by cancelling it buys no order. So the
    survey takes the coherent placements, refines them jointly with their neighbours
    (``tagorder-grouped``'s common-mode cancellation: each tag located again with its
    phases corrected by each neighbour's residuals, the relative positions combined by
    least squares; :func:`~tagorder.localize.grouped.joint_refine`), and keeps their own
    σ but where a tag's coherent and pairs' placements lie more than
    :data:`GROSS_SIGMAS` of the pairs' σ apart (then that disagreement in quadrature)
    (:func:`choose_coherent`; ``coherent_by`` ``'neighbours'``). 20 dev scenes (seeds
    100-119), exact: the cluttered room at 0.5-1.5 cm 0.835 -> 0.898 (``tagorder-grouped``
    0.905), at 1-3 cm 0.963 -> 1.000; its misplaced books found 31 -> 41 of 41, no false
    alarm; every other setting of the dev sweep unchanged. The real recordings' adjacent
    tags correlate at most 0.66 (the issue's 0.15-0.4 at the true positions), the matched
    room's at most 0.64, so neither switches. The residual tables cost ~0.8 ms a tag
    whether the survey switches or not (a 120-tag matched shelf 0.84 -> 0.93 s).

11. **Confidence from the survey** (session 17): two changes to what the σ's say, none to
    any placement. (a) A tag's σ below the survey's median is pulled half-way (in log)
    towards it (:func:`pool_sigma`): its residuals cannot show all of its error, and
    within a survey the error grows far more slowly than σ (log-log slope 0.13-0.8 on the
    real sets, 0.19-0.30 in the matched room). (b) The confidence's prior on the true gap
    between two neighbours is the survey's own spacing, a gamma law with the mean and
    variance of its gaps (:mod:`tagorder.order.confidence`), not flat: items stand about
    a spacing apart, rarely at zero. Development data, session 17: 100 clean matched
    1-3 cm dev shelves 14 -> 8 false alarms with the misplaced books found at 3-6 cm
    unchanged (186 of 200, no false alarm); the real sets' reliability, pooled, in
    [0.5, 0.8) 0.666 stated / 0.886 observed -> 0.651 / 0.872 and in [0.8, 0.95)
    0.880 / 0.975 -> 0.885 / 0.981 (as far off as before; 278 tags above 0.99, 246
    before, all right); the simulated settings' pooled reliability within 0.08 in every
    bin on dev seeds, on the bench's 0.102 under-confident in [0.5, 0.8) (0.041 before session 17).
    On the bench's 100 ``targets`` shelves the clean false alarms went 12 -> 6 but the
    misplaced books found at 3-6 cm 87.4 -> 84.9 % (``bench/results/README.md``,
    "Session 17"). Since session 18 the prior's variance is the maximum-likelihood one
    given the tags' σ's (:func:`tagorder.order.slots.gap_variance`, shapes 1-100; the
    lag-variance slope where fewer than five tags have a finite σ; since session 19 a tag
    without one is a step of the walk that is not observed), which need not count the
    placement errors as scatter of the gaps: dev seeds 100-109 pooled, [0.5, 0.8) 0.076
    -> 0.057 under-confident (the bench's seeds: 0.102 -> 0.076); the real sets'
    [0, 0.5) 0.37 / 0.45 -> 0.37 / 0.38 and [0.8, 0.95) 0.89 / 0.98 -> 0.89 / 0.96,
    [0.5, 0.8) 0.65 / 0.87 -> 0.65 / 0.86. Since session 19 a gap's error is Student's t
    with :data:`~tagorder.order.confidence.ERROR_DOF` = 4 degrees of freedom at the σ's
    (``error_dof``; :mod:`tagorder.order.confidence`, "Heavy tails"): the real errors over
    their σ are peaked with long tails. The real sets' [0.5, 0.8) 0.65 / 0.86 -> 0.64 /
    0.72, [0.8, 0.95) 0.89 / 0.96 -> 0.90 / 0.96; the bench's simulated settings, pooled,
    [0, 0.5) 0.38 / 0.42 -> 0.40 / 0.34, [0.5, 0.8) 0.62 / 0.69 -> 0.64 / 0.62.

12. **A shared depth** (session 19; on since session 21, ``shared_depth_m=0`` turns it
    off). The items of one shelf stand at about one distance from the reader's path, but
    one antenna along one line leaves each tag's depth poorly determined (the first pass's
    depths scatter by a median absolute deviation of ~12 cm on the real sets and in the
    matched room), and a wrong depth moves x or picks a wrong lobe. So every tag
    is placed a second time with the search's depth held to the first pass's shared depth
    ± ``shared_depth_m`` (:meth:`second_context`, a second per-tag pass of
    :func:`tagorder.pipeline.locate`; surveys of at least :data:`SHARED_DEPTH_MIN_TAGS`
    placed tags) and takes that placement unless its short pairs' peak there is below its
    own by more than ``shared_depth_drop`` (3 %) of the own peak's magnitude
    (:meth:`combine_passes`); the coherent candidate (item 9) stays the first pass's, and
    the doubled-phase one (item 3) passes the same test. The shared depth is the median of
    three medians over the tags: of the short pairs' depths, the long pairs' and the
    coherent placements' (session 20: a sparse survey's few short pairs put its depths at
    the region's bounds, 6 cm from the truth on average on ``stpp-home-pi`` with a
    third of the read rate, where the long and coherent ones are within 1.5 and 0.7 cm).
    Development data, paired against one pass: matched 1-3 cm +2.2 ± 0.5 points (dev
    seeds 100-399), 3-6 cm +2.1 ± 0.7, stop-and-go +4.1, the 1 m baseline +4.4, no
    setting measured worse; ``stpp-home-pi`` with a sparse cart +0.5 ± 0.7 (100 seeds;
    −3.6 ± 1.4 with the short pairs' median alone); real D3 train 73.0 → 74.0 % (96
    runs). **The own-depth model judges the order** (session 21): the depth is held to
    choose a placement, but it is not known, and the σ's of placements made with it held do
    not count its freedom. So each tag's first-pass estimate is handed on
    (:data:`OWN_DEPTH_KEY`), the whole-survey phase runs for that own-depth model too, and
    each gap's order probability is that model's probability of the order the shared depth
    gives (:func:`~tagorder.localize.grouped.order_confidence`, ``judge_by``; below 0.5
    where it orders the pair the other way); no placement changes. Surveys of more than
    :data:`SHARED_DEPTH_MAX_TAGS` tags (an aisle rather than a shelf) have no
    shared-depth pass. A tag with an item 13 band has one placement, in its band, for
    both models (with the depth held where item 12 runs). With
    the shared model's own probabilities the real D3 set's low bin was too sure (D3 train,
    all 96 runs: [0, 0.5) 0.39 stated, 0.27 observed, a run-block bootstrap's 90 % interval
    of the difference −0.20 to −0.04; 0.38 / 0.39 with one pass), which kept item 12 off in
    sessions 19-20; the mean of the two models' 0.38 / 0.29; the own-depth model's 0.36 /
    0.36, [0.5, 0.8) 0.65 / 0.67, [0.8, 0.95) 0.88 / 0.91 (chosen among these and the
    smaller of the two on the real development sets; ``bench/results/README.md``, "Session
    21"). It costs a second search of every tag, less its coherent one (item 9: the first
    pass's candidate is kept, ``Context.reuse_survey_candidates``): the 20-tag
    ``mobitagbot-prevalent`` preset 0.137 → 0.197 s in process.

13. **The read centre** (session 20; ``centre_check``, on). A reader hears a tag
    loudest about where it passes it, so the RSSI-weighted mean antenna x of a tag's
    reads (its read centre, :func:`~tagorder.localize.readcentre.read_centre_x`) follows
    its x: loosely (on the real recordings up to 0.33 m off, a short aperture pulling
    the end tags' centres inwards), but a placement on a far lobe of a phase image
    lies further off than that. Sparse surveys make such lobes: with a third of the
    read rate, 16 hopping channels and two antennas a tag has 1-2 reads per (antenna,
    channel) row, and a coherent or long-pair image then has near-equal peaks tens of
    cm apart (``stpp-home``: 3 tags of 40 surveys 0.4-0.76 m off, each moving up to 9
    places; with 30 % of reads π-flipped, 106 tags). After the first pass
    (:meth:`second_context`) a line is fitted through the survey's centres against its
    placements (Theil-Sen; :func:`~tagorder.localize.readcentre.centre_windows`); a tag
    any of whose candidate placements (short, long, coherent, and its doubled-phase
    alternative's) lies more than 5 robust σ of the residuals, and at least
    :data:`~tagorder.localize.readcentre.CENTRE_FLOOR_M` (0.4 m), out of line is placed
    again within 3 robust σ, at least 0.15 m, of where its centre puts it, and takes that
    placement (:meth:`combine_passes`; ``info["read_centre"]``), unless its candidates
    all lie out of line within 5 cm of each other (the phase data agree with themselves:
    the centre is the likelier outlier). Reads without RSSI, surveys of fewer than 5
    such tags, or centres that do not follow the placements (slope < 0.2): no check.
    Development data, paired against no check (exact order, seeds 0-99 or dev 100-199):
    ``stpp-home`` with a sparse cart 0.973 → 0.996, with 30 % π flips 0.608 → 0.828;
    the matched room at 0.4 m 0.292 → 0.355, a tenth of the read rate 0.309 → 0.334;
    one right tag of one survey in 100 moved at 1 m, at 4 channels and with misplaced
    books at 3-6 cm (−0.001 to −0.003); every real set unchanged (no tag is out of
    line); see ``bench/results/README.md``, "Session 20".

14. **Neighbours' errors counted as correlated** (session 23; ``neighbour_gaps``, on).
    Items 11-12 treat two neighbours' errors as independent, the gap's sd
    √(σ₁² + σ₂²). Where a survey passes item 10's test (its adjacent tags' coherent
    residuals correlate at least :data:`COHERENT_RHO`, 0.75, over enough pairs:
    :func:`neighbours_agree`) the error is mostly common to neighbours, and a gap's sd is
    √(σ₁² + σ₂² − 2ρσ₁σ₂) with ρ that correlation, at most :data:`GAP_RHO_MAX`
    (:func:`gap_rho`; ``info["gap_rho"]``; :func:`~tagorder.localize.grouped.
    order_confidence`, ``rho``). Only the confidence changes; no placement, σ or
    misplaced test. The own-depth model that judges the order (item 12) takes the same
    ρ: its coherent rows are the first pass's, so its neighbour test is the same. The
    spacing prior's variance (item 11) is still fitted with independent errors, tighter
    than with ρ; the surveys concerned place their tags right at ≥ 0.99 either way.
    Those surveys were far too unsure: dev seeds 100-105, worst reliability bin of at
    least 30 tags, the ``prevalent-1m`` group's 0.107 → 0.019 ([0.8, 0.95): 67 tags
    stated 0.89, all right, move to ≥ 0.99), the ``baseline`` group's 0.303 → 0.279;
    ``cluttered`` (whose surveys pass too), ``low-1m``, ``matched`` and ``misplaced``
    within 0.003, and every real run unchanged (none passes: their correlations reach
    0.64 at most, D3 train; ``bench/results/README.md``, "Session 23"). With every
    survey's correlation counted, ungated, the real pooled table's [0.5, 0.8) went
    0.116 → 0.07 under-confident, but only because D3 train's became 0.08 too sure, and
    the simulated hard rooms grew surer than they are (pooled [0.5, 0.8) 0.654 / 0.656
    → 0.657 / 0.607): the real neighbours' coherent residuals correlate −0.08 to 0.26
    (median run of a set) where their apparent shifts do not (``bench/results/
    shifts.md``, *adj.*, −0.48 to +0.01 but D1 train's known-depth 0.64).

Dropped from ``tagorder-grouped`` because the real recordings showed no gain: IRLS, and
the joint refinement of neighbours everywhere (the real tags' residual curves correlate
only 0.15–0.4; it is kept for the surveys of item 10); its per-row coherent model is kept
only for the surveys of items 9 and 10.
"""

from __future__ import annotations

import copy
import math
import numbers
from dataclasses import replace
from typing import Any, ClassVar, Literal

import numba as nb
import numpy as np

from tagorder.localize.base import Context, NotLocatable
from tagorder.localize.baseline import SAMPLE_TAGS, in_sample, split_risk, split_rows, sub_array
from tagorder.localize.grouped import joint_refine, order_confidence, row_residuals
from tagorder.localize.holobase import HologramLocalizer
from tagorder.localize.hologram import Combine, Problem, search
from tagorder.localize.hologram.pairs import TOLERANCE_M as PAIR_TOLERANCE_M
from tagorder.localize.hologram.pairs import make_pairs
from tagorder.localize.hologram.pairsearch import pair_search
from tagorder.localize.neighbours import (
    JointTag,
    ResidualTable,
    cell_keys,
    joint_tag,
    residual_correlation,
    residual_table,
)
from tagorder.localize.preprocess import PI_MIN_TAGS, VirtualArray, pi_declared, virtual_array
from tagorder.localize.readcentre import centre_windows, read_centre_x
from tagorder.model import TagEstimate, TagReads
from tagorder.order.confidence import ERROR_DOF, check_dof

__all__ = ["DefaultLocalizer", "order_confidence", "pair_residuals", "pair_sigma_x",
           "sandwich_sigma_x"]

LONG_WINDOW_M = (0.1, 0.2, 0.1)
"""Half-widths (x, depth, height) of the long pairs' search about the short pairs' peak,
metres. The height window (session 10; the whole region before) leaves the height to the
short pairs' sweep: a third less time for the long search on the aisle, the same exact
order on 10 scenes of each of six settings (two shelf rows in one). Narrower in x and depth
(6 × 12 cm) is faster again but lost 9 points of exact order at a tenth of the read rate
(10 scenes: 0.33 → 0.24), where the short peak is often further off."""

WINDOW_SIGMAS = 3.0
"""The long pairs' window about the short placement (:data:`LONG_WINDOW_M`) widens where this
many of the short placement's white σ (``sigma_white_x_m``: its pairs' information alone, no
correlation factor) exceed its x half-width: x to that many σ, depth by the same factor
(so twice as many σ; height unchanged) (session 14). With few pairs
(a cart at 1 m and a third of the read rate: ~10 short pairs a tag, σ_white 5-35 cm) the
short peak is often 10-50 cm off, and a fixed window kept the long search (and the halves'
long searches, so the baseline test) about it: on STPP's home ground at that read rate
``default`` ordered 52.5 % of the tags of 20 dev scenes exactly where ``mobitagbot-mf``
orders 98 %; with this window and the baseline test's white-σ floor
(:func:`~tagorder.localize.baseline.split_risk`) 74.5 % (``bench/results/README.md``,
"Session 14"). Scaled by the white σ, not the full one: in the
matched room the full σ is large where the smooth error correlates the residuals though the
peak is well determined, and widening there let the long search reach other lobes (a
quarter of the read rate, 20 dev scenes: 59.3 % exact before, 57.8 % with the full σ,
59.8 % with the white one)."""

COHERENT_PEAK = 0.975
"""The survey takes every tag's per-row coherent placement (module docstring, item 9)
where the median over its tags of that image's normalised peak reaches this (for doubled
phases its 1/4th power: white noise of σ rad gives about exp(−m²σ²/2) at phase multiple
m): the residual about one offset per row is then near white (~0.22 rad rms), and the
coherent model compares every read of a row with every other where the pairs compare
reads a few cm apart. A smooth error that the coherent fit absorbs as a shift of the tag
also fits well, so the line sits above every survey seen with one: the matched room at
the real recordings' geometry (20 dev scenes: peaks 0.72-0.965; at 0.95 some of its
surveys switched), a synthetic 0.8 rad smooth error on the AdaRF layout (0.951-0.961,
``tests/test_adarf.py``), the real D2 and D3 runs (0.78-0.96, where the coherent
placement ordered worse below 0.93); the surveys that gain are at 0.977-0.997 (the sparse
cart, FCC's 50 channels, 0.5 m/s, the low room at a tenth of the read rate). Rows of very
few reads fit one offset each whatever the error (the matched room at 2 % of its read rate
reaches 0.99 and loses 0.7 points). Chosen on development data (session 15,
``bench/results/README.md``). 1 turns it off."""

COHERENT_RHO = 0.75
"""The survey also takes its coherent placements, refined jointly with their neighbours
(module docstring, item 10), where the median over its adjacent tags of their residuals'
correlation (:func:`~tagorder.localize.neighbours.residual_correlation` on
:data:`RHO_CELL_M` cells, at the coherent placements) reaches this: the per-row model's
error is then mostly common to neighbours, so it moves them together and not past each
other. Measured on development data (session 16, ``bench/results/README.md``; 20 dev
scenes a setting): the cluttered room's surveys 0.79-0.98 at 0.5-1.5 cm and 0.83-0.96 at
1-3 cm, the prevalent room's 0.71-0.93 (most of them take the coherent placements by
their fit, item 9, first); the matched room's at most 0.38 at 1-3 cm and 0.64 with books
0.5 cm apart (its near-field coupling); every other setting's at most 0.46 (1.2 m from the
reader) but the prevalent room's (FCC's 50 channels up to 0.88, where the fit decides
first); the real
recordings' at most 0.66 (all 426 runs of D1-D3 with truth; with 1 cm cells and a line of
0.6, 4 D3 training runs switched, lost 0.5 points of exact order and added 2 false alarms).
Outside the dev sweep, STPP's library cart (one antenna, one channel) and the demo's shelf
reach medians of 0.69-0.75 (at most 0.84) and 1 to 4 of 20 surveys switch, with the same
orders and no false alarm (40 of 40 misplaced books found either way).
A survey whose adjacent tags share too few well-read cells to tell (fewer than 5 a row:
the matched room at a quarter of its read rate, a 120-tag shelf whose tags are read 85
times each, D1 test) keeps its pairs. 1 turns it off."""

JOINT_RADIUS_M = 0.08
"""Neighbours within this along x relocate each other in the joint refinement of item 10
(``tagorder-grouped``'s ``joint_radius_m``)."""

GROSS_SIGMAS = 2.0
"""In item 10, a tag whose coherent placement lies further than this many of its pairs'
σ from its pairs' placement (the survey's common shift between them taken out) is not sure
of either: its σ takes that disagreement in quadrature (:func:`choose_coherent`). In the
cluttered room (2 320 tags of 120 dev shelves) 20 tags are that far apart (the pairs' σ
there about 2 cm, the median disagreement 0.17 cm), and of those the coherent placement
is more than 5 cm off in 5, the pairs' in 8."""

CELL_M = 0.01
"""Position cell in which two tags' reads match in item 10's joint refinement
(``tagorder-grouped``'s ``cell_m``)."""

RHO_CELL_M = 0.05
"""Position cell in which two tags' residuals are compared for :data:`COHERENT_RHO`
(the residual is smooth over a few cm: 0.13 rad per 2 cm on the real recordings)."""

COHERENT_MAX_TAGS = 256
"""Surveys of more tags, of fewer than :data:`MIN_SHIFT_TAGS` (a tracker locates each tag
as a survey of one) or of an unknown number are never placed coherently: the search costs
about as much as the rest of ``default`` together (a 2 000-tag white-noise aisle, where
every tag would take it, 518 -> ~270 tags/s, against the aisle's target of 500)."""

GAP_RHO_MAX = 0.8
"""Most correlation item 14 gives two neighbours' errors: a gap between two tags of equal
σ keeps an sd of at least 0.63 σ (√(2·(1 − 0.8))). Where surveys of the bench's rooms
pass item 10's test their residual correlations are 0.75-0.98 and their adjacent tags'
placement errors correlate 0.77-0.94 (median per setting, dev seeds 100-105): the cap
keeps the confidence's correlation below the errors' in every such setting but the
cluttered room at 3-6 cm (errors 0.77)."""

MIN_SHIFT_TAGS = 5
"""Fewest tags with a long placement for :func:`long_sigma` to take out their common shift
(with fewer the median would be largely the tag's own disagreement), and fewest split tags
for :func:`choose_baseline` to take the long pairs."""

POOL_MIN_TAGS = 5
"""Fewest tags with a finite σ for :func:`pool_sigma` to take the survey's median (with
fewer it would be largely the tag's own)."""

ANGLE_TAPER = 0.5
"""g of the default's angle taper (:meth:`DefaultLocalizer.weights`): each virtual
antenna's weight divided by 1 + g·u² about the tag's first placement (module docstring,
item 8)."""


SHARED_DEPTH_M = 0.03
"""Half-width of the second pass's depth window about the survey's median depth, metres
(module docstring, item 12; on since session 21); 0 turns item 12's pass off (item 13's
re-placement of a few tags still runs)."""

SHARED_DEPTH_DROP = 0.03
"""A tag keeps its first pass (its own depth) where its short pairs' peak in the shared
window is lower than its own by more than this share (item 12)."""

BAND_TOLERANCE_M = 1e-6
"""How far outside its item 13 band (m) a second placement may lie and count as in it
(the search's last step rounds)."""

SHARED_DEPTH_MIN_TAGS = 5
"""Fewest tags placed in the first pass for a survey's median depth."""

SHARED_DEPTH_MAX_TAGS = 256
"""Most tags of a survey given one shared depth (item 12): a shelf's worth (a 5 m
bookcase row of books 2 cm apart). One depth for a longer survey, a whole aisle along
tens of metres where the path drifts from the shelves, is not a model of it (a depth
that follows the survey along x would be; not built), and there the second pass doubles
the per-tag time for nothing measured (the speed bench's 300-tag aisle: the same exact
order, 1.6 times the time)."""

OWN_DEPTH_KEY = "_own_depth"
"""``info`` key under which :meth:`DefaultLocalizer.combine_passes` hands each tag's
own-depth estimate (a copy of its first-pass one) to the whole-survey phase, which takes
it out (item 12's confidence)."""


def _unit_number(name: str, value: Any) -> float:
    """``value`` as a float in [0, 1] (a real number, not a bool), else ValueError."""
    if isinstance(value, bool | np.bool_) or not isinstance(value, numbers.Real) \
            or not 0 <= value <= 1:
        raise ValueError(f"{name} must be a number in [0, 1], got {value!r}")
    return float(value)


def _flag(name: str, value: Any) -> bool:
    """``value`` as a bool (a bool or numpy bool only, not 0/1 or a string), else
    ValueError naming option ``name``."""
    if not isinstance(value, bool | np.bool_):
        raise ValueError(f"{name} must be true or false, got {value!r}")
    return bool(value)


def _finite_at_least_0(name: str, value: Any) -> float:
    """``value`` as a float, or ValueError naming option ``name`` unless it is a finite real
    number >= 0 (not a bool, a string or a complex number)."""
    if isinstance(value, bool) or not (isinstance(value, int | float | np.integer
                                                  | np.floating)
                                       and math.isfinite(value) and value >= 0):
        raise ValueError(f"{name} must be a finite number >= 0, got {value!r}")
    return float(value)


def _candidate_xs(est: TagEstimate) -> list[float]:
    """x (m) of every placement the whole-survey phase may give ``est``: its own (the
    short pairs'), its long and coherent ones, and its doubled-phase alternative's."""
    out = []
    for e in (est, est.info.get("pi_alt")):
        if e is None:
            continue
        out.append(e.x_m)
        for key in ("long", "rows"):
            cand = e.info.get(key)
            if cand is not None:
                out.append(cand.get("x_m"))
    return out


def _about(region: np.ndarray, near_m: np.ndarray, scale: float = 1.0) -> np.ndarray:
    """``region`` (shape (3, 2), m) narrowed to :data:`LONG_WINDOW_M` about ``near_m`` on
    every axis where that leaves an interval, the x and depth half-widths times ``scale``
    (:data:`WINDOW_SIGMAS`)."""
    reg = np.array(region, dtype=np.float64)
    for ax in range(len(LONG_WINDOW_M)):
        half = LONG_WINDOW_M[ax] * (scale if ax < 2 else 1.0)
        lo = max(reg[ax, 0], near_m[ax] - half)
        hi = min(reg[ax, 1], near_m[ax] + half)
        if hi > lo:
            reg[ax] = (lo, hi)
    return reg


LONG_COARSE_STEP_M = (0.02, 0.03, 0.0)
"""The long pairs' coarse grid (x, y, z), metres: the shared search's usual one (the lean
schedule's 9 × 18 cm steps over their fringes: in white noise at the AdaRF geometry
0.70 cm rms in x, 0.11 cm on this grid; 3 × 4.5 cm in a 6 × 12 cm window gave 0.15 cm at
~2/3 of the cost, not adopted: the benchmarks ran with this one)."""

SANDWICH_BLOCK_M = 0.1
"""The σ sandwich's block of path, metres (longer for a pair set with longer gaps)."""

LONG_GAPS_M = (0.02, 0.04, 0.08, 0.16, 0.32, 0.64)
"""The long pair set of the adaptive baseline, metres (:mod:`.baseline`): gaps doubling up
to 64 cm."""

COARSE_STEP_M = (0.09, 0.18, 0.0)
"""The default method's coarse grid (x, y, z), metres: 4.5 and 6 times the shared search's.
Its pair images are smooth (no fringes at the wavelength): the lean schedule from (6, 9) cm
moved positions by at most 3.4 mm on the development sets, left every real set's orders
unchanged and swapped 2 of 300 aisle tags (``bench/results/README.md``, "The compiled
search"); (9, 18) cm then moved them by at most 0.9 mm more, with every real set's orders
unchanged ("The compiled preparation (session 6)")."""


@nb.njit(cache=True, nogil=True)
def _unit_and_depth(ant, xyz):  # pragma: no cover - compiled
    """Unit vectors from each antenna to ``xyz``, shape (K, 3) (norms floored at 1 µm),
    and the unit depth direction (0, ey, ez): from the antennas' mean height and depth to
    the tag, across the track ((1, 0) when the tag is on the track's axis)."""
    n_ant = ant.shape[0]
    u = np.empty((n_ant, 3))
    my = 0.0
    mz = 0.0
    for i in range(n_ant):
        vx = xyz[0] - ant[i, 0]
        vy = xyz[1] - ant[i, 1]
        vz = xyz[2] - ant[i, 2]
        d = max(math.sqrt(vx * vx + vy * vy + vz * vz), 1e-6)
        u[i, 0] = vx / d
        u[i, 1] = vy / d
        u[i, 2] = vz / d
        my += ant[i, 1]
        mz += ant[i, 2]
    ey = xyz[1] - my / max(n_ant, 1)
    ez = xyz[2] - mz / max(n_ant, 1)
    en = math.sqrt(ey * ey + ez * ez)
    if en > 1e-9:
        ey /= en
        ez /= en
    else:
        ey, ez = 1.0, 0.0
    return u, ey, ez


@nb.njit(cache=True, nogil=True)
def _pair_gradients(ant, k, a, b, w, xyz):  # pragma: no cover - compiled
    """Each pair's g = ∂(k_b d_b − k_a d_a)/∂(x, depth) at ``xyz`` (two arrays, shape
    (P,)) and the weighted information H = Σ w g gᵀ (hxx, hxe, hee), summed in pair order;
    depth as :func:`_unit_and_depth`."""
    u, ey, ez = _unit_and_depth(ant, xyz)
    n = len(a)
    gx = np.empty(n)
    ge = np.empty(n)
    hxx = 0.0
    hxe = 0.0
    hee = 0.0
    for p in range(n):
        i = a[p]
        j = b[p]
        gx[p] = k[j] * u[j, 0] - k[i] * u[i, 0]
        ge[p] = (k[j] * u[j, 1] - k[i] * u[i, 1]) * ey + (k[j] * u[j, 2] - k[i] * u[i, 2]) * ez
        hxx += w[p] * gx[p] * gx[p]
        hxe += w[p] * gx[p] * ge[p]
        hee += w[p] * ge[p] * ge[p]
    return gx, ge, hxx, hxe, hee


def pair_residuals(prob: Problem, xyz_m: np.ndarray) -> np.ndarray:
    """wrap(Δθ_meas − k·(d_b − d_a)) of every pair at ``xyz_m``, shape (P,) (the same
    values as ``np.angle(np.exp(1j·r))`` of numpy's norms: a compiled pass, then numpy's
    arctan2 of the cosines and sines)."""
    ps = prob.pairs
    assert ps is not None
    c, s = _residual_cos_sin(prob.ant_xyz_m, prob.k_rad_m, ps.a, ps.b, ps.dtheta_rad,
                             np.ascontiguousarray(xyz_m, dtype=np.float64))
    return np.arctan2(s, c)


@nb.njit(cache=True, nogil=True)
def _residual_cos_sin(ant, k, a, b, dtheta, xyz):  # pragma: no cover - compiled
    """cos and sin of r = Δθ − (k_b d_b − k_a d_a), d as numpy's norm sums (x² + y²) + z²."""
    n_ant = ant.shape[0]
    ph = np.empty(n_ant)
    for i in range(n_ant):
        dx = ant[i, 0] - xyz[0]
        dy = ant[i, 1] - xyz[1]
        dz = ant[i, 2] - xyz[2]
        ph[i] = k[i] * math.sqrt(dx * dx + dy * dy + dz * dz)
    n = len(a)
    c = np.empty(n)
    s = np.empty(n)
    for p in range(n):
        r = dtheta[p] - (ph[b[p]] - ph[a[p]])
        c[p] = math.cos(r)
        s[p] = math.sin(r)
    return c, s


def correlation_factor(residual_rad: np.ndarray, seq: np.ndarray, *,
                       max_lag: int = 60) -> float:
    """Variance inflation τ = 1 + 2 Σ_ℓ ρ_ℓ of residuals correlated along the path.

    ρ_ℓ is the autocorrelation at lag ℓ of the residuals within each sequence (``seq``
    labels rows of consecutive virtual antennas or pairs, in path order), pooled over
    sequences; the sum runs over the initial positive run of lags (ρ_ℓ > 0.05), as in
    Geyer's initial-sequence estimator of an integrated autocorrelation time. White
    residuals give τ ≈ 1; a smooth error spanning the aperture gives τ of the order of
    the samples per row, so the σ it implies counts one look, not hundreds.
    """
    r = np.ascontiguousarray(residual_rad, dtype=np.float64)
    return float(_correlation_factor(r, np.ascontiguousarray(seq, dtype=np.int64),
                                     int(max_lag)))


@nb.njit(cache=True, nogil=True)
def _correlation_factor(r, seq, max_lag):  # pragma: no cover - compiled
    """:func:`correlation_factor`'s loop over lags, compiled (sums in sequence order: the
    last bits of τ may differ from numpy's pairwise means)."""
    n = len(r)
    if n < 4:
        return 1.0
    var = 0.0
    for i in range(n):
        var += r[i] * r[i]
    var /= n
    if var <= 0:
        return 1.0
    tau = 1.0
    for lag in range(1, min(max_lag, n - 1) + 1):
        total = 0.0
        cnt = 0
        for i in range(n - lag):
            if seq[i + lag] == seq[i]:
                total += r[i + lag] * r[i]
                cnt += 1
        if cnt < 3:
            break
        rho = total / cnt / var
        if rho <= 0.05:
            break
        tau += 2.0 * rho
    return tau


def grouped_sigma_x(prob: Problem, xyz_m: np.ndarray, residual_rad: np.ndarray) -> float:
    """Standard deviation of x of the absolute (one offset per row) model at ``xyz_m``,
    metres: σ_r² / Σ w (g − ḡ_row)², g = k·∂d/∂x (each row's offset absorbs its mean
    slope), times the residuals' correlation factor along each row (:func:`correlation_factor`)."""
    v = np.asarray(xyz_m)[None, :] - prob.ant_xyz_m
    d = np.maximum(np.linalg.norm(v, axis=1), 1e-6)
    g = prob.k_rad_m * v[:, 0] / d
    w = prob.weight
    rows = np.repeat(np.arange(prob.n_rows), np.diff(prob.row_start))
    wsum_row = np.bincount(rows, w, prob.n_rows)
    gbar = np.bincount(rows, w * g, prob.n_rows) / np.maximum(wsum_row, 1e-300)
    gc = g - gbar[rows]
    wsum = float(w.sum())
    if wsum <= 0:
        return float("inf")
    var = max(float((w * residual_rad ** 2).sum() / wsum), 1e-8)
    info = float((w * gc ** 2).sum()) / var
    if not info > 0:
        return float("inf")
    return float(np.sqrt(correlation_factor(residual_rad, rows) / info))


def pair_sigma_x(prob: Problem, xyz_m: np.ndarray, residual_rad: np.ndarray, *,
                 max_lag: int = 60) -> float:
    """Standard deviation of x at the peak, metres (module docstring, item 4); with
    ``max_lag=0`` the residuals are taken as white (no correlation factor: τ = 1).

    Returns inf when the pairs carry no information on x.
    """
    ps = prob.pairs
    assert ps is not None
    return float(_pair_sigma(prob.ant_xyz_m, prob.k_rad_m, ps.a, ps.b, ps.weight,
                             np.ascontiguousarray(xyz_m, dtype=np.float64),
                             np.ascontiguousarray(residual_rad, dtype=np.float64),
                             int(max_lag)))


@nb.njit(cache=True, nogil=True)
def _pair_sigma(ant, k, a, b, w, xyz, r, max_lag):  # pragma: no cover - compiled
    """:func:`pair_sigma_x` compiled: g = k_b ∂d_b/∂x − k_a ∂d_a/∂x, σ_r² and Σ w g² summed
    in pair order (the last bits differ from numpy's pairwise sums), the pairs' sequences
    (a new one wherever ``a`` does not step by one: pairs run in (gap, row, path) order)
    for :func:`correlation_factor`."""
    ux = _unit_and_depth(ant, xyz)[0][:, 0]
    n = len(a)
    wsum = 0.0
    wr2 = 0.0
    wg2 = 0.0
    seq = np.empty(n, dtype=np.int64)
    for p in range(n):
        g = k[b[p]] * ux[b[p]] - k[a[p]] * ux[a[p]]
        wsum += w[p]
        wr2 += w[p] * r[p] * r[p]
        wg2 += w[p] * g * g
        seq[p] = 0 if p == 0 else seq[p - 1] + (a[p] != a[p - 1] + 1)
    if not wsum > 0:
        return np.inf
    var = max(wr2 / wsum, 1e-8)
    info = wg2 / var
    if not info > 0:
        return np.inf
    return math.sqrt(_correlation_factor(r, seq, max_lag) / info)


def sandwich_sigma_x(prob: Problem, path_m: np.ndarray, xyz_m: np.ndarray,
                     residual_rad: np.ndarray, *, block_m: float = 0.1) -> float:
    """Standard deviation of x at the peak from the pairs' scores summed in blocks of path,
    metres (a block "sandwich" estimate, H⁻¹ S H⁻¹, in x and depth).

    Each pair's score is w·r·g, with g = ∂(k_b d_b − k_a d_a)/∂(x, depth) (depth: the
    direction from the antennas' mean height and depth to the tag, across the track) and r
    its residual; the scores of all rows are summed per ``block_m`` of path (the pair's
    mid-point), so an error common to every channel at one place counts once, however
    many channels saw it, and S is the sum of the blocks' outer products. H = Σ w g gᵀ.
    Blocks longer than the residuals' correlation are taken as independent.

    Parameters
    ----------
    prob : Problem
        A PAIRS problem.
    path_m : ndarray, shape (K,)
        Path coordinate of each virtual antenna (m).
    xyz_m : ndarray, shape (3,)
    residual_rad : ndarray, shape (P,)
        :func:`pair_residuals` at ``xyz_m``.

    Returns inf when the pairs carry no information on x.
    """
    if not block_m > 0:
        raise ValueError(f"block_m must be positive, got {block_m!r}")
    ps = prob.pairs
    assert ps is not None
    mid = 0.5 * (np.asarray(path_m, dtype=np.float64)[ps.a]
                 + np.asarray(path_m, dtype=np.float64)[ps.b])
    return float(_sandwich_sigma(prob.ant_xyz_m, prob.k_rad_m, ps.a, ps.b, ps.weight,
                                 np.ascontiguousarray(xyz_m, dtype=np.float64),
                                 np.ascontiguousarray(residual_rad, dtype=np.float64),
                                 np.ascontiguousarray(mid), float(block_m)))


@nb.njit(cache=True, nogil=True)
def _sandwich_sigma(ant, k, a, b, w, xyz, r, mid, block_m):  # pragma: no cover - compiled
    """:func:`sandwich_sigma_x` compiled."""
    n = len(a)
    if n == 0:
        return np.inf
    lo = mid[0]
    hi = mid[0]
    for p in range(n):
        lo = min(lo, mid[p])
        hi = max(hi, mid[p])
    n_blk = int((hi - lo) / block_m) + 1
    sx = np.zeros(n_blk)
    se = np.zeros(n_blk)
    gx, ge, hxx, hxe, hee = _pair_gradients(ant, k, a, b, w, xyz)
    for p in range(n):
        q = int((mid[p] - lo) / block_m)
        sx[q] += w[p] * r[p] * gx[p]
        se[q] += w[p] * r[p] * ge[p]
    det = hxx * hee - hxe * hxe
    if not det > 1e-12 * max(hxx * hee, 1e-300):
        return np.inf  # x and depth not separable: no information on x alone
    # row x of H^-1: (hee, -hxe) / det; var_x = h M h^T
    h0 = hee / det
    h1 = -hxe / det
    var = 0.0
    for q in range(n_blk):
        t = h0 * sx[q] + h1 * se[q]
        var += t * t
    return math.sqrt(var)


class DefaultLocalizer(HologramLocalizer):
    """``default``: tagorder's method (module docstring).

    Parameters
    ----------
    gaps_m : sequence of float
        Path distances of the pairs, metres.
    weighting : {'rssi', 'resultant', 'none'}
        Virtual-antenna weights (a pair's is the product of its two).
    sigma_scale : float
        Factor on the computed along-shelf σ.
    sigma : {'larger', 'model', 'sandwich'}
        The along-shelf σ: ``'model'`` the pairs' Fisher information inflated by the
        residuals' autocorrelation along each row (:func:`pair_sigma_x`), ``'sandwich'``
        the block sandwich over all rows (:func:`sandwich_sigma_x`, 10 cm blocks),
        ``'larger'`` (default) the larger of the two (module docstring, item 4).
    search : {'lean', 'grid'}
        The peak search: ``'lean'`` (default) is :mod:`~.hologram.pairsearch`'s schedule for
        smooth pair images (lobes are local maxima, compass refinement) from a coarse grid
        of ``coarse_step_m`` = (9, 18, 0) cm; ``'grid'`` is the shared
        :func:`~.hologram.search` (pass ``coarse_step_m=(0.02, 0.03, 0.0)`` for its usual
        grid). Both compiled; ``bench/results/README.md`` compares them.
    baseline : {'adaptive', 'short', 'long'}
        Which pairs place the tags: ``'short'`` the ``gaps_m`` pairs, ``'long'`` the
        ``long_gaps_m`` pairs, ``'adaptive'`` (default) the long ones only where the
        survey's split-half estimate of their excess risk is negative
        (:mod:`~tagorder.localize.baseline`; module docstring, item 7).
    long_gaps_m : sequence of float
        The long pair set's gaps (its longest pair is twice the longest gap, or
        ``max_gap_m`` if that is longer).
    window_sigmas : float
        The long search's window about the short placement widens where this many of its
        white σ exceed :data:`LONG_WINDOW_M`'s x half-width: x to that many σ, depth by the
        same factor (:data:`WINDOW_SIGMAS`); 0 keeps the fixed window, as before session
        14 (the baseline test's white-σ floor stays).
    survey_pi : bool
        With π detection on (``pi_ambiguity`` None), a tag with too few close reads for
        its own test is placed with single and with doubled phases and takes the survey's
        verdict (:func:`survey_pi`); False keeps its single phases, as before session 14.
    coherent_peak : float
        The survey's median coherent peak from which its tags take their per-row coherent
        placements (module docstring, item 9; :data:`COHERENT_PEAK`); 1 never, as before
        session 15.
    coherent_rho : float
        The survey's median correlation of adjacent tags' coherent residuals from which
        its tags take their coherent placements, refined jointly (module docstring, item
        10; :data:`COHERENT_RHO`); 1 never, as before session 16.
    angle_taper : float
        g of the angle taper (module docstring, item 8): weights divided by 1 + g·u²
        about the first peak, and the short pairs searched again; 0 places each tag
        with one search and untapered weights, as before session 13.
    sigma_pool : bool
        A σ below the survey's median becomes its geometric mean with the median
        (:func:`pool_sigma`; module docstring, item 11); False keeps every tag's own, as
        before session 17.
    spacing_prior : bool
        The confidence's prior on the true gap between neighbours is the survey's own
        spacing (:mod:`tagorder.order.confidence`; item 11); False the flat prior,
        Φ(gap/σ), as before session 17.
    error_dof : int or None
        The confidence's law of a gap's error: Student's t with this many degrees of
        freedom (≥ 3) at the tags' σ's (:data:`~tagorder.order.confidence.ERROR_DOF`, 4;
        :mod:`tagorder.order.confidence`, "Heavy tails"); None Gaussian, as before
        session 19.
    shared_depth_m : float
        Half-width (m) of the second pass's depth window about the survey's median
        depth (:data:`SHARED_DEPTH_M`; module docstring, item 12); 0 one pass (no other
        second pass than item 13's), as before session 21.
    centre_check : bool
        A tag placed far out of line with where it was heard loudest is placed again
        near where its read centre puts it (module docstring, item 13;
        :mod:`tagorder.localize.readcentre`); False leaves every first placement, as
        before session 20.
    neighbour_gaps : bool
        Where item 10's test finds the survey's neighbours' residuals correlated, the
        confidence counts their errors as correlated as well (module docstring, item 14;
        :func:`gap_rho`); False counts every pair's errors as independent, as before
        session 23.
    shared_depth_drop : float
        A tag keeps its own depth where its short peak in the shared window is lower by
        more than this share (:data:`SHARED_DEPTH_DROP`).
    sample_tags : int
        With ``baseline='adaptive'``, about how many tags of a larger survey are split
        for the risk estimate (:func:`~tagorder.localize.baseline.in_sample`; default
        :data:`~tagorder.localize.baseline.SAMPLE_TAGS`).
    max_gap_m : float
        Longest pair: a virtual antenna is paired with the next one of its row at least a
        gap ahead if that one is within 1.5 times the row's revisit distance (in continuous
        motion a hopping reader comes back to a channel only every several centimetres) or
        twice the gap, whichever is longer, and within ``max_gap_m``
        (:func:`~tagorder.localize.hologram.pairs.make_pairs`).
    """

    name = "default"
    lean_options: ClassVar[dict[str, Any]] = {"sweep_step_m": 0.1,
                                              "coarse_precision": "float32",
                                              "stencil": "cross", "cross_below_m": 1.0}
    """The lean schedule's height sweep every 10 cm (5 before), its coarse stages in
    float32, and compass steps on the 11-point cross (the axes and the height-depth
    diagonals) instead of the 27-point cube (``bench/results/README.md``, "The compiled
    preparation (session 6)": on every development set the same exact and ±1 orders)."""

    def __init__(self, *, gaps_m: tuple[float, ...] | list[float] = (0.02, 0.04),
                 weighting: Literal["rssi", "resultant", "none"] = "resultant",
                 sigma_scale: float = 1.0, max_gap_m: float = 0.25,
                 search: Literal["lean", "grid"] = "lean",
                 sigma: Literal["model", "sandwich", "larger"] = "larger",
                 baseline: Literal["adaptive", "short", "long"] = "adaptive",
                 long_gaps_m: tuple[float, ...] | list[float] = LONG_GAPS_M,
                 sample_tags: int = SAMPLE_TAGS, angle_taper: float = ANGLE_TAPER,
                 window_sigmas: float = WINDOW_SIGMAS, survey_pi: bool = True,
                 coherent_peak: float = COHERENT_PEAK, coherent_rho: float = COHERENT_RHO,
                 sigma_pool: bool = True, spacing_prior: bool = True,
                 error_dof: int | None = ERROR_DOF,
                 shared_depth_m: float = SHARED_DEPTH_M,
                 shared_depth_drop: float = SHARED_DEPTH_DROP,
                 centre_check: bool = True, neighbour_gaps: bool = True,
                 **options: Any) -> None:
        options.setdefault("coarse_step_m", COARSE_STEP_M)
        super().__init__(**options)
        if search not in ("lean", "grid"):
            raise ValueError(f"search must be 'lean' or 'grid', got {search!r}")
        self.lean_search = search == "lean"
        gaps = tuple(float(g) for g in np.atleast_1d(gaps_m))
        if not gaps or min(gaps) <= 0:
            raise ValueError(f"gaps_m must be positive path distances, got {gaps_m!r}")
        if weighting not in ("rssi", "resultant", "none"):
            raise ValueError(f"weighting must be 'rssi', 'resultant' or 'none', "
                             f"got {weighting!r}")
        if not sigma_scale > 0:
            raise ValueError(f"sigma_scale must be positive, got {sigma_scale!r}")
        if sigma not in ("model", "sandwich", "larger"):
            raise ValueError(f"sigma must be 'model', 'sandwich' or 'larger', got {sigma!r}")
        self.sigma = sigma
        self.gaps_m = gaps
        self.weighting = weighting
        self.sigma_scale = float(sigma_scale)
        if not max_gap_m >= 2 * max(gaps):
            raise ValueError(f"max_gap_m must be at least twice the largest gap, "
                             f"got {max_gap_m!r}")
        self.max_gap_m = float(max_gap_m)
        if baseline not in ("adaptive", "short", "long"):
            raise ValueError(f"baseline must be 'adaptive', 'short' or 'long', got {baseline!r}")
        long_gaps = tuple(float(g) for g in np.atleast_1d(long_gaps_m))
        if not long_gaps or not all(math.isfinite(g) and g > PAIR_TOLERANCE_M
                                    for g in long_gaps):
            raise ValueError(f"long_gaps_m must be finite path distances above "
                             f"{PAIR_TOLERANCE_M:g} m, got {long_gaps_m!r}")
        if isinstance(sample_tags, bool) or not isinstance(sample_tags, int | np.integer) \
                or sample_tags < 1:
            raise ValueError(f"sample_tags must be a positive integer, got {sample_tags!r}")
        self.baseline = baseline
        self.long_gaps_m = long_gaps
        self.sample_tags = int(sample_tags)
        self.angle_taper = _finite_at_least_0("angle_taper", angle_taper)
        self.window_sigmas = _finite_at_least_0("window_sigmas", window_sigmas)
        self.survey_pi = _flag("survey_pi", survey_pi)
        self.sigma_pool = _flag("sigma_pool", sigma_pool)
        self.spacing_prior = _flag("spacing_prior", spacing_prior)
        self.error_dof = check_dof(error_dof)
        self.shared_depth_m = _finite_at_least_0("shared_depth_m", shared_depth_m)
        self.shared_depth_drop = _unit_number("shared_depth_drop", shared_depth_drop)
        self.centre_check = _flag("centre_check", centre_check)
        self.neighbour_gaps = _flag("neighbour_gaps", neighbour_gaps)
        self.coherent_peak = _unit_number("coherent_peak", coherent_peak)
        self.coherent_rho = _unit_number("coherent_rho", coherent_rho)

    @property
    def coherent(self) -> bool:
        """Whether a survey may take its coherent placements (items 9 and 10)."""
        return self.baseline == "adaptive" and (self.coherent_peak < 1 or self.coherent_rho < 1)

    def weights(self, va: VirtualArray, near_m: np.ndarray | None = None) -> np.ndarray:
        """Per virtual antenna weight, shape (K,); with ``near_m`` (a first placement, m)
        and ``angle_taper`` g > 0, divided by 1 + g·u², u the sine of the antenna's angle
        from broadside seen from there (module docstring, item 8)."""
        w = self._weights(va)
        if near_m is None or self.angle_taper == 0:
            return w
        d = va.xyz_m - np.asarray(near_m, dtype=np.float64)[None, :]
        u = d[:, 0] / np.maximum(np.linalg.norm(d, axis=1), 1e-9)
        return w / (1.0 + self.angle_taper * u * u)

    def _weights(self, va: VirtualArray) -> np.ndarray:
        w = np.abs(va.phasor)
        if self.weighting == "none":
            return np.ones(len(va))
        if self.weighting == "rssi" and va.rssi_dbm is not None:
            r = va.rssi_dbm
            fin = np.isfinite(r)
            if fin.any():
                r = np.where(fin, r, r[fin].min())
                w = w * 10.0 ** ((r - r[fin].max()) / 20.0)
        return w

    def problem(self, va: VirtualArray, tag: TagReads, ctx: Context, *,
                near_m: np.ndarray | None = None) -> Problem:
        """The short pairs' problem (weights :meth:`weights`, tapered about ``near_m``)."""
        base = va.problem(Combine.GROUPED)
        ps = make_pairs(base.theta_rad, va.path_m, va.row_start, gap_m=self.gaps_m,
                        weight=self.weights(va, near_m), max_gap_m=self.max_gap_m)
        if len(ps) == 0 or not ps.weight.sum() > 0:
            raise NotLocatable("no two reads of one channel a pair's gap apart "
                               f"({', '.join(f'{g:g}' for g in self.gaps_m)} m)")
        return replace(base, combine=Combine.PAIRS, pairs=ps)

    def _median_depth(self, estimates: list[TagEstimate]) -> float | None:
        """The first pass's shared depth: the median of three medians over the tags, of
        the depths of the short pairs' placement (``y_m``), the long pairs' (``"long"``)
        and the coherent one (``"rows"``), each over the tags that have it; None where a
        second pass is off, fewer than :data:`SHARED_DEPTH_MIN_TAGS` tags have a
        finite short one or more than :data:`SHARED_DEPTH_MAX_TAGS` are placed (the mean
        of two where no tag has one of the others). A sparse survey's few short pairs
        pull its depths to the region's bounds; the median of three follows the two that
        agree."""
        if self.shared_depth_m == 0 or len(estimates) > SHARED_DEPTH_MAX_TAGS:
            return None
        meds = []
        for key in (None, "long", "rows"):
            y = np.array([e.y_m if key is None else (e.info.get(key) or {}).get("y_m")
                          for e in estimates], dtype=np.float64)
            y = y[np.isfinite(y)]
            if key is None and len(y) < SHARED_DEPTH_MIN_TAGS:
                return None
            if len(y):
                meds.append(float(np.median(y)))
        return float(np.median(meds))

    def _depth_window(self, estimates: list[TagEstimate], ctx: Context
                      ) -> tuple[float, float] | None:
        """Item 12's depth window (m) about the first pass's shared depth, within the
        region; None (off, too few tags, or a region no deeper than that window)."""
        y = self._median_depth(estimates)
        if y is None:
            return None
        reg = np.array(ctx.region_m, dtype=np.float64)
        lo = min(max(reg[1, 0], y - self.shared_depth_m), reg[1, 1])
        hi = max(min(reg[1, 1], y + self.shared_depth_m), lo)
        if lo <= reg[1, 0] and hi >= reg[1, 1]:
            return None  # the depth is held already (a known depth): nothing to search again
        return lo, hi

    def _windows(self, estimates: list[TagEstimate], ctx: Context
                 ) -> dict[str, tuple[float, float]]:
        """Item 13's x bands (within the region's x bounds) of the tags with a candidate
        placement out of line with their read centres ({} off)."""
        if not self.centre_check:
            return {}
        x_lo, x_hi = (float(v) for v in np.asarray(ctx.region_m, dtype=np.float64)[0])
        return centre_windows(estimates, _candidate_xs, within_m=(x_lo, x_hi))

    def second_context(self, estimates: list[TagEstimate], ctx: Context) -> Context | None:
        """The second pass's context, or None (nothing to place again): item 12's search
        region with its depth held to the first pass's shared depth ± ``shared_depth_m``
        (every tag placed again), and item 13's band of x for each tag out of line with
        its read centre (only those tags placed again where item 12 is off)."""
        depth = self._depth_window(estimates, ctx)
        bands = self._windows(estimates, ctx)
        if depth is None and not bands:
            return None
        out = ctx
        if depth is not None:
            reg = np.array(ctx.region_m, dtype=np.float64)
            reg[1] = depth
            # combine_passes keeps the first pass's coherent candidates (but a banded
            # tag's, searched in its band)
            out = replace(out, region_m=reg, reuse_survey_candidates=True, depth_held=True)
        if bands:
            out = replace(out, x_windows_m=bands, only_windowed=depth is None)
        return out

    def combine_passes(self, first: list[TagEstimate], second: list[TagEstimate],
                       ctx: Context | None = None) -> list[TagEstimate]:
        """Each tag's estimate from the two passes, ``first`` itself where ``second`` is
        ``first``; ``ctx`` the second pass's context (its item 13 bands).

        A tag with a band takes its second placement where that lies in the band
        (``info["read_centre"]``: the band, the first x, ``placed`` True); where the
        second pass could not place it there it keeps its first, marked ``placed``
        False (:func:`widen_unbanded` widens its σ after the whole-survey choices).
        Otherwise (item 12, where ``ctx`` held the depth, or ``ctx`` is None) its
        shared-depth estimate unless its short pairs' peak there is lower than in the
        first pass by more than ``shared_depth_drop`` of it (or the second pass did not
        place it); ``info["depth"]`` says which (``'shared'`` or ``'own'``),
        ``info["shared_depth_m"]`` the window's centre. With item 12 every estimate
        returned carries its own-depth model's estimate under :data:`OWN_DEPTH_KEY` (a
        copy of its first-pass one; a banded tag's band placement, which both models
        share), which :meth:`_locate_all` takes out for the confidence."""
        if second is first:
            return first
        # item 12 ran only where second_context held the depth (not for a known depth,
        # whose region is no deeper than the window, with item 13's bands alone)
        held = ctx is None or ctx.depth_held
        y = self._median_depth(first) if held else None
        bands = dict(ctx.x_windows_m or {}) if ctx is not None else {}
        by_epc = {e.epc: e for e in second}
        out = []
        for e in first:
            s = by_epc.get(e.epc)
            if s is e:
                out.append(e)
                continue
            band = bands.get(e.epc)
            if band is not None:
                lo, hi = band
                placed = s is not None and s.x_m is not None \
                    and lo - BAND_TOLERANCE_M <= s.x_m <= hi + BAND_TOLERANCE_M
                pick = s if placed else e
                assert pick is not None
                for est in (pick, pick.info.get("pi_alt")):  # the alternative alike
                    if est is not None:
                        est.info["read_centre"] = {"window_m": [lo, hi],
                                                   "first_x_m": e.x_m, "placed": placed}
                if y is not None:  # one placement, in its band, for either depth model
                    pick.info[OWN_DEPTH_KEY] = copy.deepcopy(pick)
                out.append(pick)
                continue
            if y is None:
                out.append(e)
                continue
            # the own-depth model's estimate, before either is labelled (item 12)
            own = copy.deepcopy(e)
            own.info.pop(OWN_DEPTH_KEY, None)
            if s is None or not self._fits_as_well(s, e):
                pick, labels = e, [(e, "own"), (e.info.get("pi_alt"), "own")]
            else:
                # the survey-level candidates keep the first pass's search: the coherent
                # placement (item 9's regime test reads every tag's fit over the whole
                # region) always, the doubled-phase one (item 3) unless it passes the same
                # test (both passes make these candidates for the same tags)
                pick = s
                if "rows" in e.info:
                    s.info["rows"] = e.info["rows"]
                alt_e, alt_s = e.info.get("pi_alt"), s.info.get("pi_alt")
                if alt_e is not None and not (alt_s is not None
                                              and self._fits_as_well(alt_s, alt_e)):
                    s.info["pi_alt"] = alt_e
                alt = s.info.get("pi_alt")
                labels = [(s, "shared"), (alt, "own" if alt is alt_e else "shared")]
            for est, label in labels:
                if est is not None:
                    est.info["depth"] = label
                    est.info["shared_depth_m"] = y
            pick.info[OWN_DEPTH_KEY] = own
            out.append(pick)
        return out

    def _fits_as_well(self, shared: TagEstimate, own: TagEstimate) -> bool:
        """Whether ``shared``'s short peak is at most ``shared_depth_drop`` of ``own``'s
        (absolute) value below it."""
        pf, ps = own.info.get("peak"), shared.info.get("peak")
        return pf is not None and ps is not None and ps >= pf - self.shared_depth_drop * abs(pf)

    def _locate_all(self, tags, ctx, progress):  # type: ignore[override]
        tags = list(tags)
        ests, unplaced = super()._locate_all(tags, ctx, progress)
        ctx2 = self.second_context(ests, ctx)
        if ctx2 is not None:
            again, _ = super()._locate_all(tags, ctx2, None)
            ests = self.combine_passes(ests, again, ctx2)
        owns = [e.info.pop(OWN_DEPTH_KEY, None) for e in ests]
        self._survey_choices(ests)
        judge_by = None
        if ests and all(o is not None for o in owns):
            # item 12: the same whole-survey choices for the own-depth model, which
            # judges the order the shared depth gives
            self._survey_choices(owns)
            judge_by = {o.epc: o for o in owns}
        # item 14: one ρ for both depth models (the own-depth one's coherent rows are the
        # first pass's, so its neighbour test is the same)
        rho = gap_rho(ests, self.coherent_rho) if self.neighbour_gaps else 0.0
        if rho > 0.0:
            for e in ests:
                e.info["gap_rho"] = rho
        order_confidence(ests, spacing_prior=self.spacing_prior, error_dof=self.error_dof,
                         judge_by=judge_by, rho=rho)
        return ests, unplaced

    def _survey_choices(self, ests: list[TagEstimate]) -> None:
        """The whole-survey phase before the confidence, in place: the survey's π
        verdict, the long placements' σ, the baseline, the coherent regime, the
        unplaced bands' σ and the σ pooling."""
        if self.pi_ambiguity is None and self.survey_pi:
            survey_pi(ests)
        long_sigma(ests)
        if self.baseline == "adaptive":
            choose_baseline(ests)
        elif self.baseline == "long":
            for e in ests:
                take_long(e)
        if self.coherent:
            choose_coherent(ests, self.coherent_peak, self.coherent_rho)
        widen_unbanded(ests)
        if self.sigma_pool:
            pool_sigma(ests)

    def _search_near(self, prob: Problem, region: np.ndarray, near_m: np.ndarray,
                     scale: float = 1.0):
        """The peak of a pair problem within :data:`LONG_WINDOW_M` (x and depth times
        ``scale``) of ``near_m``, on the finer grid :data:`LONG_COARSE_STEP_M` (long pairs'
        images have fringes a coarse grid steps over)."""
        reg = _about(region, near_m, scale)
        assert prob.pairs is not None
        return pair_search(prob.ant_xyz_m, prob.k_rad_m, prob.pairs, reg,
                           coarse_step_m=LONG_COARSE_STEP_M, fine_step_m=self.fine_step_m,
                           lean=self.lean_search,
                           **(self.lean_options if self.lean_search else {}))

    def _placement(self, prob: Problem, va: VirtualArray, region: np.ndarray,
                   gaps_m: tuple[float, ...], *, near_m: np.ndarray | None = None,
                   scale: float = 1.0) -> dict[str, Any]:
        """Peak, σ and diagnostics of one pair problem (its pairs' gaps ``gaps_m``);
        ``near_m``: searched only about this point (:meth:`_search_near`, its window's x
        and depth times ``scale``). ``sigma_white_x_m``: the σ of the pairs' information
        alone (:func:`pair_sigma_x` without its correlation factor), for the long
        window's width and the baseline test (:data:`WINDOW_SIGMAS`)."""
        pk = self._search(prob, region) if near_m is None else \
            self._search_near(prob, region, near_m, scale)
        xyz = pk.xyz_m
        r = pair_residuals(prob, xyz)
        if self.sigma == "model":
            sigma_x = pair_sigma_x(prob, xyz, r)
        else:
            # blocks no shorter than the set's longest gap, so overlapping pairs share one
            sigma_x = sandwich_sigma_x(prob, va.path_m, xyz, r,
                                       block_m=max(SANDWICH_BLOCK_M, max(gaps_m)))
            if self.sigma == "larger":
                sigma_x = max(sigma_x, pair_sigma_x(prob, xyz, r))
        x, y, z = (float(v) for v in xyz)
        return {"x_m": x, "y_m": y, "z_m": z, "peak": pk.value, "sharpness": pk.sharpness,
                "residual_rad": float(np.sqrt(np.mean(r ** 2))) / va.mult,
                "pairs": len(prob.pairs), "sigma_x_m": sigma_x * self.sigma_scale,
                "sigma_white_x_m": pair_sigma_x(prob, xyz, r, max_lag=0)}

    def _coherent_placement(self, prob: Problem, va: VirtualArray, region: np.ndarray
                            ) -> dict[str, Any]:
        """Peak and σ of the per-row coherent problem ``prob`` over all of ``region`` (the
        shared search on :data:`LONG_COARSE_STEP_M`: its image has fringes), σ of x from
        its residuals about one offset per row (:func:`grouped_sigma_x`)."""
        pk = search(prob, region, coarse_step_m=LONG_COARSE_STEP_M, fine_step_m=self.fine_step_m)
        pk = replace(pk, value=float(np.clip(pk.value, 0.0, 1.0)))
        r = row_residuals(prob, pk.xyz_m)
        sigma_x = grouped_sigma_x(prob, pk.xyz_m, r)
        x, y, z = (float(v) for v in pk.xyz_m)
        return {"x_m": x, "y_m": y, "z_m": z, "peak": pk.value, "sharpness": pk.sharpness,
                "residual_rad": float(np.sqrt(np.mean(r ** 2))) / va.mult,
                "sigma_x_m": sigma_x * self.sigma_scale,
                "fit": float(pk.value) ** (1.0 / va.mult ** 2)}

    def _coherent(self, va: VirtualArray, info: dict[str, Any], place: dict[str, Any],
                  near_m: np.ndarray | None, region: np.ndarray) -> None:
        """The coherent candidate (:data:`COHERENT_PEAK`): ``info["rows"]``, the per-row
        coherent placement over all of ``region`` (weights as the short pairs'), its own
        σ (``sigma_x_m``: from its residuals about one offset per row), that σ never
        below the short one's (``sigma_own_x_m``, item 9's) and its fit: the normalised peak,
        for doubled phases (π ambiguity) its 1/4th power, the single phases' equivalent
        (white noise of σ rad gives a peak of about exp(−m²σ²/2) at phase multiple m),
        and (``"_joint"``, taken out by :func:`choose_coherent`) what item 10's
        correlation and joint refinement need of the tag."""
        prob = va.problem(Combine.GROUPED, weight=self.weights(va, near_m))
        rc = self._coherent_placement(prob, va, region)
        rc["sigma_own_x_m"] = max(rc["sigma_x_m"], place["sigma_x_m"])
        if self.coherent_rho < 1:
            xyz = np.array([rc["x_m"], rc["y_m"], rc["z_m"]])
            rc["_joint"] = (joint_tag(va, prob, region, xyz, CELL_M),
                            residual_table(va, xyz, cell_keys(va, RHO_CELL_M)))
        info["rows"] = rc

    def _split_x(self, va: VirtualArray, tag: TagReads, ctx: Context, region: np.ndarray,
                 near_m: np.ndarray | None = None, scale: float = 1.0
                 ) -> list[float] | None:
        """x of the short and the long placement from each half of the tag's rows
        (:func:`~tagorder.localize.baseline.split_rows`), each half placed as the whole
        tag is but for one search of the short pairs over all of ``region`` (the long
        pairs' about the half's short peak), so the halves' disagreement includes a wrong
        choice of peak:
        [S_A, S_B, L_A, L_B], metres; None where the rows cannot be split or a half has
        no pairs of either set. ``near_m``: the whole tag's first placement, which the
        halves' weights are tapered about, as the whole tag's short and long ones are;
        ``scale``: the whole tag's long window's (:data:`WINDOW_SIGMAS`), so a half's long
        search is not held about its own short peak where the whole tag's is not."""
        halves = split_rows(va)
        if halves is None:
            return None
        short, long = [], []
        for rows in halves:
            half = sub_array(va, rows)
            try:
                prob = self.problem(half, tag, ctx, near_m=near_m)
            except NotLocatable:
                return None
            long_prob = self._long_problem(half, prob, near_m)
            if long_prob is None:
                return None
            peak = self._search(prob, region).xyz_m
            short.append(float(peak[0]))
            long.append(float(self._search_near(long_prob, region, peak, scale).xyz_m[0]))
        return short + long

    def _locate_tag(self, tag: TagReads, ctx: Context) -> TagEstimate:
        va, prob, region = self._prepare(tag, ctx)
        # item 12's pass keeps the first pass's coherent candidate of a tag without a
        # band (combine_passes), so it is not searched again; the doubled-phase one is
        reuse = ctx.reuse_survey_candidates and tag.epc not in (ctx.x_windows_m or {})
        est = self._locate_va(tag, ctx, va, prob, region, coherent=not reuse)
        if self.pi_ambiguity is None and self.survey_pi:
            est.info["pi_source"] = "tag"
            if va.pi_stats is not None:
                est.info["pi_stats"] = va.pi_stats
            elif ctx.n_tags is not None and ctx.n_tags - 1 < PI_MIN_TAGS:
                est.info["pi_source"] = "none"  # no survey verdict possible (e.g. a track)
            else:  # too few close reads to tell: placed both ways (:func:`survey_pi`)
                est.info["pi_source"] = "none"
                va2 = virtual_array(tag, bin_m=self.bin_m, location_m=self.location_m,
                                    pi_ambiguity=True)
                try:
                    alt = self._locate_va(tag, ctx, va2, self.problem(va2, tag, ctx), region)
                except NotLocatable:
                    alt = None
                if alt is not None:
                    est.info["pi_alt"] = alt
        if self.centre_check:
            centre = read_centre_x(tag.reads)
            for e in (est, est.info.get("pi_alt")):
                if e is not None:
                    e.info["read_centre_x_m"] = centre
        return est

    def _locate_va(self, tag: TagReads, ctx: Context, va: VirtualArray, prob: Problem,
                   region: np.ndarray, *, coherent: bool = True) -> TagEstimate:
        """One tag placed from its virtual antennas ``va`` (short pairs' problem ``prob``,
        search region ``region``): :meth:`_locate_tag` without the π fallback.
        ``coherent`` False: no coherent candidate (item 9) is made."""
        near = None
        if self.angle_taper > 0:  # again with the weights tapered about the first peak,
            near = self._search(prob, region).xyz_m  # whose σ is not needed
            prob = self.problem(va, tag, ctx, near_m=near)
            place = self._placement(prob, va, _about(region, near), self.gaps_m)
        else:
            place = self._placement(prob, va, region, self.gaps_m)
        info: dict[str, Any] = {"virtual_antennas": len(va), "phase_mult": va.mult,
                                "baseline": "short"}
        long_prob = None if self.baseline == "short" else self._long_problem(va, prob, near)
        if long_prob is not None:
            xyz = np.array([place["x_m"], place["y_m"], place["z_m"]])
            scale = self.window_scale(place["sigma_white_x_m"])
            if self.baseline == "adaptive" and in_sample(tag.epc, ctx.n_tags,
                                                         sample=self.sample_tags):
                split = self._split_x(va, tag, ctx, region, near, scale)
                if split is not None:
                    info["split_x_m"] = split
            alt = self._placement(long_prob, va, region, self.long_gaps_m, near_m=xyz,
                                  scale=scale)
            if "split_x_m" in info:  # never surer than the tag's own halves agree
                s_a, s_b, l_a, l_b = info["split_x_m"]
                place["sigma_x_m"] = max(place["sigma_x_m"], abs(s_a - s_b) / 2)
                alt["sigma_x_m"] = max(alt["sigma_x_m"], abs(l_a - l_b) / 2)
            # a smooth error the long pairs share does not show in their residuals: never
            # claim more than the short pairs' σ (the placements' disagreement is added
            # in the whole-survey phase, :func:`long_sigma`)
            alt["sigma_x_m"] = alt["sigma_own_x_m"] = max(alt["sigma_x_m"],
                                                          place["sigma_x_m"])
            info["long"] = alt
        if coherent and self.coherent and ctx.n_tags is not None \
                and MIN_SHIFT_TAGS <= ctx.n_tags <= COHERENT_MAX_TAGS:
            self._coherent(va, info, place, near, region)
        info.update(place)
        return TagEstimate(tag.epc, place["x_m"], place["y_m"], place["z_m"],
                           order_key=place["x_m"], confidence=float(place["peak"]), info=info)

    def window_scale(self, sigma_white_m: float) -> float:
        """How much wider than :data:`LONG_WINDOW_M` (x and depth) the long search about a
        short placement of white σ ``sigma_white_m`` is: ``window_sigmas`` σ over the x
        half-width, at least 1. A non-finite σ (pairs with no information on x) leaves
        the window at 1: such a σ says nothing about how far off the peak is."""
        if not math.isfinite(sigma_white_m):
            return 1.0
        return max(1.0, self.window_sigmas * sigma_white_m / LONG_WINDOW_M[0])

    def _long_problem(self, va: VirtualArray, prob: Problem,
                      near_m: np.ndarray | None = None) -> Problem | None:
        """``prob`` with the long pairs (None where there are none; weights tapered about
        ``near_m`` as :meth:`problem`'s)."""
        ps = make_pairs(prob.theta_rad, va.path_m, va.row_start, gap_m=self.long_gaps_m,
                        weight=self.weights(va, near_m),
                        max_gap_m=max(self.max_gap_m, 2 * max(self.long_gaps_m)))
        if len(ps) == 0 or not ps.weight.sum() > 0:
            return None
        return replace(prob, pairs=ps)


def survey_pi(ests: list[TagEstimate]) -> None:
    """The survey's verdict on π flips for the tags too sparsely read to have their own.

    A tag's π detector needs close consecutive reads of one row
    (:func:`~tagorder.localize.preprocess.detect_pi_ambiguity`); a cart at 1 m with a
    third of the read rate leaves 15 % of
    the tags without enough, and those were placed from single phases though the reader
    flips 30 % of the reads. Whether a reader flips is the reader's (and the tag chip's)
    property, so such a tag (placed both ways by :meth:`DefaultLocalizer._locate_tag`,
    ``info["pi_alt"]``) takes the verdict of the survey's tags that have statistics:
    their mean statistics through the same test
    (:func:`~tagorder.localize.preprocess.pi_declared`), with at least
    :data:`~tagorder.localize.preprocess.PI_MIN_TAGS` of them; with fewer it keeps single
    phases, as before. Tags with statistics keep their own verdict. Replaces the
    estimates in ``ests`` in place; ``info["pi_source"]`` says which verdict a tag took:
    ``'tag'`` its own, ``'survey'`` the survey's (flips or none), ``'none'`` neither
    (single phases: too few tags with statistics, or no doubled-phase placement).
    Idempotent (the alternatives are used up)."""
    stats = [e.info["pi_stats"] for e in ests if e.info.get("pi_stats") is not None]
    verdict = len(stats) >= PI_MIN_TAGS
    flips = verdict and pi_declared(tuple(np.mean(stats, axis=0)))
    for i, e in enumerate(ests):
        alt = e.info.pop("pi_alt", None)
        if alt is None:
            continue
        e.info["pi_source"] = alt.info["pi_source"] = "survey" if verdict else "none"
        if flips:
            ests[i] = alt


def long_sigma(ests: list[TagEstimate]) -> None:
    """Each long placement's σ (``info["long"]["sigma_x_m"]``): its own σ, never below the
    short one's (``sigma_own_x_m``), in quadrature with the two placements' disagreement
    less the survey's common shift between them (the median of x_long − x_short over its
    tags; 0 with fewer than :data:`MIN_SHIFT_TAGS`, where the median would be largely the
    tag's own disagreement).

    The disagreement stands for the long pairs' bias that their residuals cannot show
    (without it: 3–9 false alarms on 20 matched-room 3–6 cm shelves; none with it, the
    shift taken out or not, on seeds 100–119). A shift of the whole survey moves no tag
    against its neighbours, so it is not counted: counting it lowered P(out) of a clearly
    misplaced book in the emulated library survey from ≥ 0.9989 (short pairs) to
    0.994–0.996, a hair above the 0.99 line (20 recordings, session 10; now ≥ 0.9986).
    Idempotent; tags already on their long placement keep it in step."""
    pairs = [(e, e.info["long"], e.info.get("short", e.info)) for e in ests
             if e.info.get("long") is not None and "sigma_own_x_m" in e.info["long"]]
    if not pairs:
        return
    shift = (float(np.median([alt["x_m"] - short["x_m"] for _, alt, short in pairs]))
             if len(pairs) >= MIN_SHIFT_TAGS else 0.0)
    for e, alt, short in pairs:
        alt["sigma_x_m"] = math.hypot(alt["sigma_own_x_m"], alt["x_m"] - short["x_m"] - shift)
        alt["shift_x_m"] = shift
        if e.info.get("baseline") == "long":
            e.info["sigma_x_m"], e.info["shift_x_m"] = alt["sigma_x_m"], shift


def choose_baseline(ests: list[TagEstimate]) -> None:
    """The survey's baseline (:func:`~tagorder.localize.baseline.split_risk`): where the
    split tags' mean estimated excess risk of the long placement is negative, every tag
    that has one takes it (its short one kept as ``info["short"]``). Records ``baseline``
    and the estimate (``baseline_test``: risk in m², number of split tags) in each
    ``info``. Fewer than :data:`MIN_SHIFT_TAGS` split tags keep the short pairs (one tag's
    noisy estimate must not switch a survey). Run after :func:`long_sigma`, whose common
    shift it takes out."""
    split = [(short["x_m"], e.info["long"]["x_m"], e.info["split_x_m"],
              short.get("sigma_white_x_m", 0.0))
             for e in ests if e.info.get("long") is not None and "split_x_m" in e.info
             for short in (e.info.get("short", e.info),)]
    shift = next((float(e.info["long"]["shift_x_m"]) for e in ests
                  if "shift_x_m" in (e.info.get("long") or {})), 0.0)
    if split:
        xs, xl, halves, white = zip(*split, strict=True)
        risk, n = split_risk(np.array(xs), np.array(xl), np.array(halves), shift_m=shift,
                             sigma_short_m=np.array(white))
    else:
        risk, n = float("nan"), 0
    for e in ests:
        e.info["baseline_test"] = (risk, n)
        if n >= MIN_SHIFT_TAGS and risk < 0:
            take_long(e)


Work = tuple[JointTag, ResidualTable]
"""What item 10 needs of a tag (``info["rows"]["_joint"]``): its joint-refinement work and
its residual table on :data:`RHO_CELL_M` cells."""


def neighbour_rho(ests: list[TagEstimate], work: dict[str, Work | None]
                  ) -> tuple[float, int]:
    """The median over adjacent tags of their residuals' correlation
    (:func:`~tagorder.localize.neighbours.residual_correlation`) and how many adjacent
    pairs had one; (nan, 0) where none had. Adjacent: consecutive in the order of the
    coherent placements' x (``info["rows"]``). On a shelf of several levels consecutive
    tags may sit on different levels; their correlation is then lower, so such a survey
    switches less readily, the safe side. Windows in height (0.15 m) and along x
    (:data:`JOINT_RADIUS_M`) were tried and dropped: where one antenna height leaves
    the height unresolved they paired tags further apart, and the real recordings' tags,
    8 cm apart, kept so few pairs that one D3 training run's median reached 0.80 (0.66
    at most, all runs, without); a depth window likewise (books 0.5 cm apart in the
    matched room: 0.80, one dev survey switched and lost). ``work``: each tag's
    :data:`Work` by EPC, None where it has none."""
    ranked = sorted(ests, key=lambda e: e.info["rows"]["x_m"])
    rho = []
    for a, b in zip(ranked[:-1], ranked[1:], strict=True):
        wa, wb = work.get(a.epc), work.get(b.epc)
        if wa is not None and wb is not None:
            r = residual_correlation(wa[1], wb[1])
            if r is not None:
                rho.append(r)
    return (float(np.median(rho)), len(rho)) if rho else (float("nan"), 0)


def pool_sigma(ests: list[TagEstimate]) -> None:
    """No tag claims to be placed much better than its survey's typical tag (module
    docstring, item 11): a σ below the survey's median σ̃ becomes the geometric mean
    √(σ·σ̃); σ's at or above it are kept. Its own is kept as ``info["sigma_tag_x_m"]``.

    A tag's σ is computed from its own residuals, and the part of its error that they
    cannot show (a smooth, tag-specific phase error odd about broadside moves the peak
    without leaving a residual) does not shrink with them. Measured: within a survey, the
    log of the along-shelf error grows with the log of σ with slope 0.13-0.8 on the real
    development sets (D2 0.13-0.27, D1 0.57-0.63, D3 0.80) and 0.19-0.30 in the matched
    room, not 1; the matched room's sixth of tags with the smallest σ (1-3 cm apart, 100
    dev shelves) were off by more than 3 σ 22 % of the time, and gave most false alarms.
    Half-way in log (slope ½) sits in the middle of those; only the low side is pulled in,
    since on the large side the extra width is what keeps a tag read far off or through
    multipath from a false alarm (the full shrinkage, both sides, took the 0.4-1.2 m sweep
    from 15 to 24 false alarms on 50 shelves). Surveys of fewer than
    :data:`POOL_MIN_TAGS` tags with a finite σ are left as they are. Idempotent."""
    own = np.array([e.info.get("sigma_tag_x_m", e.info.get("sigma_x_m", np.nan))
                    for e in ests], dtype=np.float64)
    ok = np.isfinite(own) & (own > 0)
    if ok.sum() < POOL_MIN_TAGS:
        return
    typical = float(np.median(own[ok]))
    for e, v, fine in zip(ests, own, ok, strict=True):
        if fine:
            e.info["sigma_tag_x_m"] = float(v)
            e.info["sigma_x_m"] = float(max(v, math.sqrt(v * typical)))


def widen_unbanded(ests: list[TagEstimate]) -> None:
    """Item 13: a tag the second pass could not place in its band (``info["read_centre"]``
    with ``placed`` False) keeps its first placement, which its read centre puts out of
    line: its σ takes its distance from the band's middle in quadrature. Once per tag
    (``"widened"`` is recorded)."""
    for e in ests:
        rc = e.info.get("read_centre")
        if rc is None or rc.get("placed", True) or rc.get("widened") or e.x_m is None:
            continue
        mid = 0.5 * (rc["window_m"][0] + rc["window_m"][1])
        e.info["sigma_x_m"] = math.hypot(e.info["sigma_x_m"], e.x_m - mid)
        rc["widened"] = True


def neighbours_agree(rho: float, n_rho: int, n_rows: int, min_rho: float = COHERENT_RHO
                     ) -> bool:
    """Item 10's test.

    Parameters
    ----------
    rho : float
        The median correlation of adjacent tags' coherent residuals
        (:func:`neighbour_rho`).
    n_rho : int
        The adjacent pairs it is over.
    n_rows : int
        The survey's tags with a coherent placement.
    min_rho : float
        The least ``rho`` that passes (< 1; 1: nothing passes).

    Returns
    -------
    bool
        ``rho`` reaches ``min_rho`` over at least ``MIN_SHIFT_TAGS - 1`` pairs and at least
        half the survey's gaps.
    """
    return (min_rho < 1 and n_rho >= max(MIN_SHIFT_TAGS - 1, (n_rows - 1) / 2)
            and rho >= min_rho)


def gap_rho(ests: list[TagEstimate], min_rho: float = COHERENT_RHO) -> float:
    """The correlation the confidence gives two neighbours' errors (module docstring,
    item 14).

    Parameters
    ----------
    ests : list of TagEstimate
        One survey's estimates after :func:`choose_coherent` (``info["neighbour_test"]``,
        ``info["rows"]``).
    min_rho : float
        Item 10's threshold (:func:`neighbours_agree`).

    Returns
    -------
    float
        The survey's ``neighbour_test`` correlation where it passes the test, at most
        :data:`GAP_RHO_MAX`; else 0 (independent errors).
    """
    test = next((e.info["neighbour_test"] for e in ests
                 if e.info.get("neighbour_test") is not None), None)
    if test is None:
        return 0.0
    rho, n_rho = float(test[0]), int(test[1])
    n_rows = sum(1 for e in ests if e.info.get("rows") is not None)
    if not (math.isfinite(rho) and neighbours_agree(rho, n_rho, n_rows, min_rho)):
        return 0.0
    return min(rho, GAP_RHO_MAX)


def choose_coherent(ests: list[TagEstimate], min_fit: float = COHERENT_PEAK,
                    min_rho: float = COHERENT_RHO) -> None:
    """The survey's model (:data:`COHERENT_PEAK`, :data:`COHERENT_RHO`): every tag takes
    its coherent placement (``baseline`` ``'rows'``; its pairs' placement kept as
    ``info["pairs_placement"]``) where, with at least :data:`MIN_SHIFT_TAGS` such tags,

    - the median over its tags of the coherent placement's fit (``info["rows"]["fit"]``:
      its normalised peak in single phases' terms, :meth:`DefaultLocalizer._coherent`)
      reaches ``min_fit`` (< 1; item 9; ``coherent_by`` ``'fit'``): its σ is its own
      (never below the pairs' one) in quadrature with the two placements' disagreement
      less the survey's common shift between them, as :func:`long_sigma`'s;
    - or else the median correlation of adjacent tags' coherent residuals
      (:func:`neighbour_rho`, from at least ``MIN_SHIFT_TAGS - 1`` adjacent pairs and
      at least half as many as the survey has gaps between its tags with a coherent
      placement, whether or not a gap's two tags had a correlation or sit on one level)
      reaches ``min_rho`` (< 1; item 10; ``coherent_by``
      ``'neighbours'``): the placements are refined jointly with their neighbours'
      within :data:`JOINT_RADIUS_M` (:func:`~tagorder.localize.grouped.joint_refine`;
      the coherent x kept as ``info["x_independent_m"]``) and each σ is the coherent
      placement's own (``info["rows"]["sigma_x_m"]``), but where its disagreement with
      the pairs' placement, less the survey's common shift, exceeds
      :data:`GROSS_SIGMAS` of the pairs' σ: then one of the two is on a wrong lobe
      and the σ is the own one in quadrature with that disagreement. The pairs'
      disagreement is otherwise mostly their own error (the cluttered room's pairs order
      0.835 of the tags at 0.5-1.5 cm where the coherent placements order 0.86), and
      counted everywhere it left 10 of 41 misplaced books unfound on 20 cluttered dev
      shelves; not counted at all, three tags of one such shelf 20 cm off on a wrong lobe
      were flagged misplaced with near certainty.

    The σ of the pairs' placement a tag leaves (for a tag on its long pairs,
    :func:`long_sigma`'s, which already holds the long and short placements'
    disagreement) is the scale of :data:`GROSS_SIGMAS`; ``info["rows"]["sigma_x_m"]``
    keeps the coherent placement's own σ in item 10 (item 9 writes the widened one
    there too, as before). Records ``coherent_test`` (median fit, tags) and, where any
    adjacent pair had a correlation, ``neighbour_test`` (median correlation, pairs) in
    every tag's ``info``. The joint refinement's relocations run in this process (no
    ``joint_map``: a 256-tag survey's take about 0.4 s).
    Takes every tag's ``info["rows"]["_joint"]`` out. Run after :func:`choose_baseline`.
    Idempotent."""
    rows = [e for e in ests if e.info.get("rows") is not None]
    work = {e.epc: e.info["rows"].pop("_joint", None) for e in rows}
    if len(rows) < MIN_SHIFT_TAGS:
        return
    med = float(np.median([e.info["rows"]["fit"] for e in rows]))
    rho, n_rho = neighbour_rho(rows, work)
    for e in ests:
        e.info["coherent_test"] = (med, len(rows))
        if n_rho:
            e.info["neighbour_test"] = (rho, n_rho)
    todo = [e for e in rows if e.info.get("baseline") != "rows"]
    by_fit = min_fit < 1 and med >= min_fit
    by_rho = neighbours_agree(rho, n_rho, len(rows), min_rho)
    if not todo or not (by_fit or by_rho):
        return
    shift = float(np.median([e.info["rows"]["x_m"] - e.x_m for e in todo]))
    keep = ("x_m", "y_m", "z_m", "peak", "sharpness", "residual_rad", "pairs", "sigma_x_m",
            "sigma_white_x_m", "sigma_own_x_m", "shift_x_m", "baseline")
    for e in todo:
        alt = e.info["rows"]
        apart = alt["x_m"] - e.x_m - shift
        if by_fit:
            sigma = alt["sigma_x_m"] = math.hypot(
                max(alt["sigma_own_x_m"], e.info["sigma_x_m"]), apart)
        elif abs(apart) > GROSS_SIGMAS * e.info["sigma_x_m"]:
            sigma = math.hypot(alt["sigma_x_m"], apart)
        else:
            sigma = alt["sigma_x_m"]
        e.info["pairs_placement"] = {k: e.info[k] for k in keep if k in e.info}
        for k in ("pairs", "sigma_white_x_m", "sigma_own_x_m", "shift_x_m"):
            e.info.pop(k, None)
        e.info.update({k: alt[k] for k in ("x_m", "y_m", "z_m", "peak", "sharpness",
                                             "residual_rad")})
        e.info["sigma_x_m"] = sigma
        e.info["baseline"] = "rows"
        e.info["coherent_by"] = "fit" if by_fit else "neighbours"
        e.x_m, e.y_m, e.z_m = alt["x_m"], alt["y_m"], alt["z_m"]
        e.order_key = alt["x_m"]
        e.confidence = float(alt["peak"])
    if not by_fit:
        joined = [e for e in rows if work.get(e.epc) is not None]
        joint_refine(joined, {e.epc: work[e.epc][0] for e in joined}, JOINT_RADIUS_M)
        for e in joined:
            e.info["x_m"] = e.x_m


def take_long(e: TagEstimate) -> None:
    """Give ``e`` its long pairs' placement, if it has one (the short one kept as
    ``info["short"]``)."""
    alt = e.info.get("long")
    if alt is None or e.info.get("baseline") in ("long", "rows"):
        return
    e.info["short"] = {key: e.info[key] for key in alt if key in e.info}
    e.info.update(alt)
    e.info["baseline"] = "long"
    e.x_m, e.y_m, e.z_m = alt["x_m"], alt["y_m"], alt["z_m"]
    e.order_key = alt["x_m"]
    e.confidence = float(alt["peak"])
