"""MobiTagbot (Shangguan & Jamieson, MobiSys 2016): multi-frequency holography (§4.1,
eq. 4) and entropy-based multipath suppression (§4.2, eq. 5–6).

Reading of eq. 4 in the presence of per-channel offsets: the reader's and the tag's phase
responses differ per channel, so summing raw phases coherently across channels rotates
each channel's sum at random. Each row (one antenna port on one channel) is therefore
aligned to its own best offset before the coherent sum, which makes eq. 4
Σ_rows |Σ_k C(s_t(A_k, f_l), s_r(A_k, f_l, g))| (the offsets of eq. 1–2 cancel).
"""

from __future__ import annotations

import math
from typing import Any, Literal

import numpy as np

from tagorder.localize.base import Context
from tagorder.localize.holobase import HologramLocalizer
from tagorder.localize.hologram import Combine, Problem
from tagorder.localize.preprocess import VirtualArray
from tagorder.model import TagReads


def location_entropy(va: VirtualArray, *, min_channels: int = 4) -> np.ndarray:
    """Eq. 5: the entropy e_k of the N−1 phase differences between consecutive channels at
    each reader location k, shape (n_locations,); NaN where fewer than ``min_channels``
    channels were read at that location.

    Reading of eq. 5 (the text leaves the signs open):
    1. θ̄_l is the circular mean phase of channel l at the location.
    2. Each channel pair's constant offset difference (reader/tag response) is removed by
       subtracting the circular mean over all locations of that pair's difference.
    3. Δθ_l is wrapped to (−π, π] and made positive by adding π, so p_l = Δθ_l / ΣΔθ is
       a distribution: equal differences (a clean, linear phase-vs-frequency line) give
       e_k = 1, irregular ones (multipath) give less.
    4. lg in eq. 5 is read as ln, matching the 1/ln(N−1) normaliser so e_k ∈ [0, 1].
    """
    n_loc = int(va.location.max()) + 1
    freqs = np.unique(va.freq_hz)
    ch = np.searchsorted(freqs, va.freq_hz)
    z = np.zeros((n_loc, len(freqs)), dtype=complex)
    np.add.at(z, (va.location, ch), va.phasor * va.count)
    have = np.abs(z) > 0
    zn = np.where(have, z / np.where(have, np.abs(z), 1.0), 0)
    # differences between consecutive *present* channels are only defined where both are
    pair_ok = have[:, 1:] & have[:, :-1]
    dz = zn[:, 1:] * np.conj(zn[:, :-1])
    pair_mean = np.where(pair_ok, dz, 0).sum(axis=0)
    align = np.where(np.abs(pair_mean) > 0, np.conj(pair_mean) / np.maximum(
        np.abs(pair_mean), 1e-300), 1.0)
    dtheta = np.angle(dz * align[None, :]) + math.pi  # (0, 2π]
    e = np.full(n_loc, np.nan)
    for k in range(n_loc):
        d = dtheta[k, pair_ok[k]]
        if len(d) + 1 < min_channels:
            continue
        p = d / d.sum()
        p = p[p > 0]
        e[k] = float(-(p * np.log(p)).sum() / math.log(len(d))) if len(d) > 1 else 1.0
    return e


def entropy_weights(e: np.ndarray) -> np.ndarray:
    """Eq. 6 as printed: w_k = e_k / (M − Σ_i e_i). Locations without an entropy get the
    mean weight. Only ratios matter to the image (|·| is normalised)."""
    ok = np.isfinite(e)
    if not np.any(ok):
        return np.ones_like(e)
    m = int(ok.sum())
    den = m - float(np.nansum(e))
    den = den if den > 1e-12 else 1e-12
    w = np.where(ok, e / den, np.nan)
    return np.where(ok, w, np.nanmean(w))


def exclusion_weights(e: np.ndarray, *, z_cut: float = 2.0) -> np.ndarray:
    """The other reading of §4.2 ("exclude phase readings from these locations"): weight 0
    for locations whose entropy is below the median by more than ``z_cut`` robust
    standard deviations (1.4826·MAD), 1 elsewhere; never excludes more than half."""
    ok = np.isfinite(e)
    w = np.ones_like(e)
    if ok.sum() < 4:
        return w
    med = float(np.median(e[ok]))
    mad = 1.4826 * float(np.median(np.abs(e[ok] - med))) + 1e-12
    bad = ok & ((med - e) / mad > z_cut)
    if bad.sum() <= 0.5 * ok.sum():
        w[bad] = 0.0
    return w


class MobiTagbotMF(HologramLocalizer):
    """``mobitagbot-mf``: multi-frequency hologram, eq. 4, no multipath suppression.
    A reader location A_k spans ``location_m`` of path (option of the base class)."""

    name = "mobitagbot-mf"

    def location_weights(self, va: VirtualArray) -> np.ndarray:
        return np.ones(int(va.location.max()) + 1)

    def problem(self, va: VirtualArray, tag: TagReads, ctx: Context) -> Problem:
        w_loc = self.location_weights(va)
        return va.problem(Combine.GROUPED, w_loc[va.location])


class MobiTagbot(MobiTagbotMF):
    """``mobitagbot``: eq. 4 with the entropy-based multipath suppression of eq. 5–6.

    Parameters
    ----------
    suppression : {'weight', 'exclude'}
        'weight' is eq. 6 as printed (w_k ∝ e_k); 'exclude' drops the locations whose
        entropy is an outlier on the low side (§4.2: "excluding phase readings from these
        locations"). See the accuracy benchmark for which is better.
    """

    name = "mobitagbot"

    def __init__(self, *, suppression: Literal["weight", "exclude"] = "exclude",
                 **options: Any) -> None:
        super().__init__(**options)
        if suppression not in ("weight", "exclude"):
            raise ValueError(f"suppression must be 'weight' or 'exclude', got {suppression!r}")
        self.suppression = suppression

    def location_weights(self, va: VirtualArray) -> np.ndarray:
        e = location_entropy(va)
        return entropy_weights(e) if self.suppression == "weight" else exclusion_weights(e)
