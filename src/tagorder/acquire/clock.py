"""A time-scaled clock shared by the emulators and the survey (``--time-scale K``).

With ``K = 1`` it is the host clock. With ``K > 1`` emulated time runs K times faster
than the wall clock, so a 30 s survey takes 30/K s in a test; every component of one run
(robot emulator, reader emulator, survey) must use the same K.
"""

from __future__ import annotations

import time

Y2000_UTC_US = 946_684_800_000_000
"""2000-01-01T00:00:00Z in µs since the Unix epoch: what a reader whose clock was never
set reports (its clock starts there at boot)."""


class Clock:
    """Emulated seconds since construction, and an emulated UTC in µs.

    Parameters
    ----------
    scale : float
        Emulated seconds per wall second (> 0).
    """

    def __init__(self, scale: float = 1.0) -> None:
        if not scale > 0:
            raise ValueError(f"time scale must be > 0, got {scale!r}")
        self.scale = float(scale)
        self._mono0 = time.monotonic()
        self._utc0_us = time.time_ns() // 1000

    def now_s(self) -> float:
        """Emulated seconds since the clock started."""
        return (time.monotonic() - self._mono0) * self.scale

    def utc_us(self, t_s: float | None = None) -> int:
        """Emulated UTC (µs since the epoch) at emulated time ``t_s`` (default now)."""
        t = self.now_s() if t_s is None else t_s
        return self._utc0_us + int(round(t * 1e6))

    def sleep(self, dt_s: float) -> None:
        """Sleep ``dt_s`` emulated seconds."""
        if dt_s > 0:
            time.sleep(dt_s / self.scale)

    def wall(self, dt_s: float) -> float:
        """Wall seconds of ``dt_s`` emulated seconds."""
        return dt_s / self.scale
