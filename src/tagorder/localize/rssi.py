"""RSSI baselines of STPP's evaluation (§2.1, §4.4): G-RSSI and OTrack.

Both order tags along the antenna's path by *when* a tag was "closest", mapped through the
antenna's position along x at that time when the poses move (``order_key``); like STPP they
order and do not locate (``x_m`` None).

* **G-RSSI** (STPP §2.1, §4.4: "uses RSSI value changes to infer tag orders"): the time of
  the peak of the tag's smoothed RSSI. Multipath shifts that peak (STPP Fig. 2), which is
  why it orders poorly.
* **OTrack** (Shangguan et al., INFOCOM 2013, as STPP §4.4 describes it: "combines RSSI
  dynamics and tag successful reading rates"): per time bin, the tag's read rate (reads per
  second, which is highest when the tag sits in the antenna's main lobe) and its mean
  received power, each normalised to its own maximum; their product is the evidence that
  the tag is abeam the antenna, and the tag's passing time is the evidence-weighted centroid
  of the bins above half the peak. Our reading: OTrack's own paper also tracks the order
  over time with these two signals; STPP compares against its ordering only.
"""

from __future__ import annotations

from typing import Any, ClassVar

import numpy as np

from tagorder.localize.base import Context, Localizer, NotLocatable
from tagorder.model import TagEstimate, TagReads


def _primary_antenna(tag: TagReads) -> np.ndarray:
    """Rows of the antenna that read the tag most often."""
    ant = tag.reads.antenna
    vals, cnt = np.unique(ant, return_counts=True)
    return np.flatnonzero(ant == vals[np.argmax(cnt)])


def _moving(tag: TagReads) -> bool:
    xyz = tag.reads.antenna_xyz_m
    return xyz is not None and float(np.ptp(xyz[:, 0])) > 0.01


def _order_key(tag: TagReads, rows: np.ndarray, t_star: float) -> tuple[float, str]:
    t = tag.reads.time_s[rows]
    if _moving(tag):
        return float(np.interp(t_star, t, tag.reads.antenna_xyz_m[rows, 0])), "path_m"
    return float(t_star), "time_s"


def _gauss_smooth(t: np.ndarray, y: np.ndarray, t0: float, step: float, n: int,
                  sigma: float) -> np.ndarray:
    """Gaussian-kernel (Nadaraya-Watson) smoothing of irregular samples onto the grid
    ``t0 + step·k``, k < n: samples are binned to the grid, then values and counts are
    convolved with the kernel (truncated at 4σ) and divided. NaN where no sample is near."""
    k = np.clip(np.round((t - t0) / step).astype(np.int64), 0, n - 1)
    num = np.bincount(k, weights=y, minlength=n)
    den = np.bincount(k, minlength=n).astype(float)
    half = max(1, int(np.ceil(4 * sigma / step)))
    ker = np.exp(-0.5 * (np.arange(-half, half + 1) * step / sigma) ** 2)
    num = np.convolve(num, ker, mode="same")
    den = np.convolve(den, ker, mode="same")
    ok = den > 1e-9
    return np.where(ok, num / np.where(ok, den, 1.0), np.nan)


class GRSSI(Localizer):
    """G-RSSI: order by the time of each tag's smoothed peak RSSI (STPP §2.1, §4.4).

    Parameters
    ----------
    smooth_s : float
        Std of the Gaussian kernel smoothing the RSSI over time, seconds.
    step_s : float
        Spacing of the time grid the smoothed RSSI is evaluated on.
    """

    name: ClassVar[str] = "grssi"
    locates: ClassVar[bool] = False
    min_reads: ClassVar[int] = 3

    def __init__(self, *, smooth_s: float = 0.2, step_s: float = 0.02, **options: Any) -> None:
        super().__init__(**options)
        if smooth_s <= 0 or step_s <= 0:
            raise ValueError(f"smooth_s ({smooth_s}) and step_s ({step_s}) must be > 0")
        self.smooth_s = float(smooth_s)
        self.step_s = float(step_s)

    def _locate_tag(self, tag: TagReads, ctx: Context) -> TagEstimate:
        rows = _primary_antenna(tag)
        t = tag.reads.time_s[rows]
        rssi = tag.reads.rssi_dbm[rows]
        ok = np.isfinite(rssi)
        if ok.sum() < self.min_reads:
            raise NotLocatable(f"{int(ok.sum())} reads with RSSI (need {self.min_reads})")
        t, rssi, rows = t[ok], rssi[ok], rows[ok]
        n = int(np.floor((t[-1] - t[0]) / self.step_s)) + 1
        sm = _gauss_smooth(t, rssi, float(t[0]), self.step_s, n, self.smooth_s)
        i = int(np.nanargmax(sm))
        t_star = float(t[0] + i * self.step_s)
        key, axis = _order_key(tag, rows, t_star)
        spread = float(np.nanmax(sm) - np.nanmedian(sm))
        conf = float(np.clip(spread / 6.0, 0.0, 1.0))
        return TagEstimate(epc=tag.epc, x_m=None, y_m=None, z_m=None, order_key=key,
                           confidence=conf,
                           info={"peak_time_s": t_star, "peak_rssi_dbm": float(sm[i]),
                                 "order_axis": axis})


class OTrack(Localizer):
    """OTrack: RSSI dynamics combined with the tag's read rate (STPP §4.4; Shangguan et al.,
    INFOCOM 2013).

    Parameters
    ----------
    bin_s : float
        Width of the time bins read rate and power are measured in.
    smooth_bins : int
        Length of the moving average applied to both signals, in bins.
    """

    name: ClassVar[str] = "otrack"
    locates: ClassVar[bool] = False
    min_reads: ClassVar[int] = 3

    def __init__(self, *, bin_s: float = 0.1, smooth_bins: int = 3, **options: Any) -> None:
        super().__init__(**options)
        if bin_s <= 0 or smooth_bins < 1:
            raise ValueError(f"bin_s ({bin_s}) must be > 0 and smooth_bins ({smooth_bins}) "
                             ">= 1")
        self.bin_s = float(bin_s)
        self.smooth_bins = int(smooth_bins)

    def _locate_tag(self, tag: TagReads, ctx: Context) -> TagEstimate:
        rows = _primary_antenna(tag)
        t = tag.reads.time_s[rows]
        rssi = tag.reads.rssi_dbm[rows]
        edges = np.arange(t[0], t[-1] + self.bin_s, self.bin_s)
        if len(edges) < 2:
            edges = np.array([t[0], t[0] + self.bin_s])
        b = np.clip(np.searchsorted(edges, t, side="right") - 1, 0, len(edges) - 2)
        nb = len(edges) - 1
        rate = np.bincount(b, minlength=nb) / self.bin_s
        ok = np.isfinite(rssi)
        power_mw = np.where(ok, 10.0 ** (np.where(ok, rssi, 0.0) / 10.0), 0.0)
        psum = np.bincount(b, weights=power_mw, minlength=nb)
        pcnt = np.bincount(b, weights=ok.astype(float), minlength=nb)
        power = np.where(pcnt > 0, psum / np.where(pcnt > 0, pcnt, 1.0), 0.0)
        if self.smooth_bins > 1:
            ker = np.ones(self.smooth_bins) / self.smooth_bins
            rate = np.convolve(rate, ker, mode="same")
            power = np.convolve(power, ker, mode="same")
        if rate.max() <= 0:
            raise NotLocatable("no reads to bin")
        r = rate / rate.max()
        p = power / power.max() if power.max() > 0 else np.ones_like(r)  # no RSSI: rate only
        ev = r * p
        top = ev >= 0.5 * ev.max()
        centres = 0.5 * (edges[:-1] + edges[1:])
        t_star = float(np.sum(centres[top] * ev[top]) / np.sum(ev[top]))
        key, axis = _order_key(tag, rows, t_star)
        width = float(top.sum() * self.bin_s)
        conf = float(np.clip(1.0 / (1.0 + width), 0.0, 1.0))
        return TagEstimate(epc=tag.epc, x_m=None, y_m=None, z_m=None, order_key=key,
                           confidence=conf,
                           info={"pass_time_s": t_star, "evidence_width_s": width,
                                 "order_axis": axis})
