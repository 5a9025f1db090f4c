"""Known-track tracking in real time (Tagoram §4.3.2): one read at a time.

Each read of antenna A_m at t0 + Δ becomes one virtual antenna A_mn = g_Δ⁻¹(A_m) (eq. 6)
and one sub-hologram added to a running :class:`~tagorder.localize.realtime.
IncrementalHologram` over the grid of initial positions; :meth:`RealtimeTracker.position`
is the running image's peak f(t0) carried along the track to the time asked for.
"""

from __future__ import annotations

import numpy as np

from tagorder.localize.hologram import Grid
from tagorder.localize.realtime import IncrementalHologram, Method
from tagorder.model import Reads
from tagorder.track.tracks import Track


class RealtimeTracker:
    """One tag's known-track tracker, updated read by read.

    Parameters
    ----------
    track : LinearTrack or CircularTrack
    region_m : ndarray, shape (3, 2)
        Where the tag can be at its first read.
    step_m : float
        Grid step of the initial-position hologram, metres (the peak is interpolated
        between cells).
    method : {'dah', 'ah', 'nh', 'grouped'}
        The running hologram (eq. 11 with each row referenced to its first read; eq. 10;
        eq. 9; tagorder's per-row grouped sum).
    """

    def __init__(self, track: Track, region_m: np.ndarray, *, step_m: float = 0.005,
                 method: Method = "dah") -> None:
        self.grid = Grid.regular(np.asarray(region_m, dtype=np.float64), step_m)
        self.track = track
        self.holo = IncrementalHologram(self.grid, method=method)
        self.t0_s: float | None = None

    def update(self, reads: Reads) -> None:
        """Add reads (time order, ``antenna_xyz_m`` = the fixed antennas, world frame)."""
        if len(reads) == 0:
            return
        if self.t0_s is None:
            self.t0_s = float(reads.time_s[0])
        va = self.track.virtual_antennas(reads.antenna_xyz_m, reads.time_s - self.t0_s)
        self.holo.update(reads.with_positions(va))

    def start(self) -> np.ndarray:
        """The current estimate of f(t0), shape (3,)."""
        xyz, _ = self.holo.estimate()
        return np.asarray(xyz, dtype=np.float64)

    def position(self, time_s: float) -> np.ndarray:
        """The current estimate of the tag's position at ``time_s``, shape (3,)."""
        if self.t0_s is None:
            raise ValueError("no reads yet")
        return self.track.position(self.start(), np.array([time_s - self.t0_s]))[0]
