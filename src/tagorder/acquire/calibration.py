"""Speed calibration: MobiTagbot §5.2 with a tape measure, and (beyond the paper, as its
§7 suggests) from reference tags of known spacing read during the survey itself.

§5.2: the robot is commanded ``v`` for ``t`` seconds on the floor it will survey; the
distance it really covered, ``d``, gives ``Δv = d / t − v`` (stored per floor), and the
bundle's ``speed_calibration`` scales odometry by ``d / (v t)``.

Reference tags: odometry positions are the true ones divided by the true/commanded speed
ratio ``s``, so tags located from uncalibrated odometry stand ``1/s`` too close together.
Given two or more tags whose true positions along the shelf are known (a reference strip),
:func:`calibration_from_references` fits ``x_true = a + s · x_located`` by least squares and
returns the equivalent §5.2 calibration.
"""

from __future__ import annotations

import json
from collections.abc import Mapping
from pathlib import Path

import numpy as np

from tagorder.acquire.clock import Clock
from tagorder.model import Result, SpeedCalibration


def drive_for(robot, speed_m_s: float, duration_s: float, clock: Clock
              ) -> tuple[float, float]:
    """Start the robot, drive straight at ``speed_m_s`` for ``duration_s`` (emulated)
    seconds, stop. Returns the encoder odometry's distance (m) and the time really spent
    between the drive and the stop commands (s), which is what the measured distance
    divides by."""
    if not 0 < speed_m_s <= 0.5 or not duration_s > 0:
        raise ValueError(f"need 0 < speed <= 0.5 m/s and duration > 0, got {speed_m_s!r}, "
                         f"{duration_s!r}")
    robot.start()
    try:
        robot.drive(speed_m_s)
        t0 = clock.now_s()
        while clock.now_s() - t0 < duration_s:
            robot.read_odometry()
            clock.sleep(min(0.05, max(duration_s - (clock.now_s() - t0), 0.0)))
        t1 = clock.now_s()
        robot.stop()
        clock.sleep(0.1)
        x, _, _ = robot.read_odometry()
    finally:
        robot.close()
    return float(x), float(t1 - t0)


def store_calibration(path: str | Path, floor: str, commanded_m_s: float, duration_s: float,
                      measured_m: float) -> dict:
    """Add (or replace) ``floor``'s calibration in the JSON file ``path``; returns it."""
    if not measured_m > 0:
        raise ValueError(f"measured distance must be > 0 m, got {measured_m!r}")
    p = Path(path)
    data = json.loads(p.read_text()) if p.is_file() else {}
    data.setdefault("format", "tagorder-speed-calibration/1")
    entry = {"commanded_m_s": commanded_m_s, "duration_s": duration_s,
             "measured_distance_m": measured_m,
             "delta_v_m_s": measured_m / duration_s - commanded_m_s,
             "scale": measured_m / (commanded_m_s * duration_s)}
    data.setdefault("floors", {})[floor] = entry
    p.write_text(json.dumps(data, indent=2) + "\n")
    return entry


def calibration_from_references(result: Result, reference_x_m: Mapping[str, float], *,
                                commanded_m_s: float, duration_s: float = 20.0
                                ) -> SpeedCalibration:
    """The speed calibration implied by reference tags of known position.

    Parameters
    ----------
    result : Result
        Tags located from odometry *without* a speed calibration.
    reference_x_m : mapping EPC -> float
        True positions along the shelf (m; any origin) of two or more tags of ``result``.
    commanded_m_s, duration_s : float
        Written into the returned calibration (only their product's ratio matters).

    Raises
    ------
    ValueError
        Fewer than two reference tags were located, or they coincide.
    """
    located = {t.epc: t.x_m for t in result.tags if t.x_m is not None}
    pairs = [(located[e], float(x)) for e, x in reference_x_m.items() if e in located]
    if len(pairs) < 2:
        raise ValueError(f"need at least two located reference tags, got {len(pairs)} of "
                         f"{len(reference_x_m)}")
    xl, xt = np.asarray(pairs).T
    if np.ptp(xl) < 1e-3:
        raise ValueError("the reference tags were located at the same place")
    scale = float(np.polyfit(xl, xt, 1)[0])
    return SpeedCalibration(commanded_m_s=commanded_m_s, duration_s=duration_s,
                            measured_distance_m=scale * commanded_m_s * duration_s)
