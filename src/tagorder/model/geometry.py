"""Where each read's antenna was: pose interpolation, speed calibration, body offsets."""

from __future__ import annotations

from typing import Any

import numba as nb
import numpy as np

from tagorder.model.reads import Reads
from tagorder.model.survey import Poses, Survey


def interpolate_poses(poses: Poses, time_s: np.ndarray) -> np.ndarray:
    """Linearly interpolate the pose at each time.

    Parameters
    ----------
    poses : Poses
        Sorted by time. One pose means nothing moves.
    time_s : ndarray, shape (n,)

    Returns
    -------
    ndarray, shape (n, 4)
        ``x_m, y_m, z_m, heading_rad`` at each time (heading unwrapped before
        interpolating, so a turn through ±π is interpolated the short way).
    """
    t = np.asarray(time_s, dtype=np.float64)
    if len(poses) == 1:
        row = np.array([poses.x_m[0], poses.y_m[0], poses.z_m[0], poses.heading_rad[0]])
        return np.broadcast_to(row, (len(t), 4)).copy()
    heading = np.unwrap(poses.heading_rad)
    cols = [np.interp(t, poses.time_s, c) for c in (poses.x_m, poses.y_m, poses.z_m, heading)]
    return np.stack(cols, axis=1)


def calibrated_poses(poses: Poses, survey: Survey) -> Poses:
    """Apply ``speed_calibration``: odometry displacements from the first pose are scaled
    by measured / (commanded · duration) (MobiTagbot §5.2). Heights are not scaled."""
    cal = survey.speed_calibration
    if cal is None or len(poses) == 1:
        return poses
    s = cal.scale
    return Poses(
        time_s=poses.time_s,
        x_m=poses.x_m[0] + s * (poses.x_m - poses.x_m[0]),
        y_m=poses.y_m[0] + s * (poses.y_m - poses.y_m[0]),
        z_m=poses.z_m,
        heading_rad=poses.heading_rad,
    )


_TRACK: list[tuple[Poses, tuple[Any, ...], tuple[Poses, np.ndarray, np.ndarray, np.ndarray]]] = []


def _survey_key(survey: Survey) -> tuple[Any, ...]:
    """What of a (mutable) Survey the track depends on: the speed calibration and every
    port's body offset, by value."""
    cal = survey.speed_calibration
    return (None if cal is None else cal.scale,
            tuple((int(k), np.asarray(a.offset_m, dtype=np.float64).tobytes())
                  for k, a in sorted(survey.antennas.items())))


def _calibrated_track(poses: Poses, survey: Survey
                      ) -> tuple[Poses, np.ndarray, np.ndarray, np.ndarray]:
    """:func:`calibrated_poses`, its unwrapped heading, the sorted ports and their body
    offsets (P, 3), kept for the last (poses, survey): a stream resolves every tag of a
    survey against the same odometry, and redoing these per tag cost more than the tag's
    own interpolation on a long aisle (O(poses) per tag).

    The cache matches the Poses object by identity (it is frozen; its arrays are never
    written in place by tagorder) and the survey by the values the track depends on
    (:func:`_survey_key`: a Survey is mutable, so a calibration or an offset changed in
    place is seen). One entry, read once per call, so a thread that replaces it never
    hands another its half. It keeps the last poses alive until the next survey.

    Raises
    ------
    ValueError
        The survey has no antennas.
    """
    if not survey.antennas:
        raise ValueError("the survey has no antennas: no read can be placed")
    key = _survey_key(survey)
    hit = _TRACK[0] if _TRACK else None
    if hit is not None and hit[0] is poses and hit[1] == key:
        return hit[2]
    p = calibrated_poses(poses, survey)
    heading = np.unwrap(p.heading_rad) if len(p) > 1 else p.heading_rad
    ports = np.array(sorted(survey.antennas), dtype=np.int64)
    offsets = np.array([survey.antennas[int(k)].offset_m for k in ports], dtype=np.float64)
    track = (p, heading, ports, offsets.reshape(len(ports), 3))
    _TRACK[:] = [(poses, key, track)]
    return track


def antenna_positions(
    poses: Poses, survey: Survey, time_s: np.ndarray, antenna: np.ndarray,
    *, speed_scale: float = 1.0,
) -> np.ndarray:
    """The antenna phase centre in the survey frame at each read.

    Parameters
    ----------
    poses, survey
        Odometry and metadata; the survey's speed calibration is applied.
    time_s : ndarray, shape (n,)
    antenna : ndarray, shape (n,), int
        Ports; every one must be a key of ``survey.antennas`` (checked by the loader).
    speed_scale : float
        An extra factor on the path displacement (used by autofocus), 1 = none.

    Returns
    -------
    ndarray, shape (n, 3)
    """
    p, heading, ports, offsets = _calibrated_track(poses, survey)
    t = np.asarray(time_s, dtype=np.float64)
    if len(p) == 1:
        pose = interpolate_poses(p, t)
    else:
        pose = np.stack([np.interp(t, p.time_s, c)
                         for c in (p.x_m, p.y_m, p.z_m, heading)], axis=1)
    if speed_scale != 1.0:
        pose[:, 0] = p.x_m[0] + speed_scale * (pose[:, 0] - p.x_m[0])
        pose[:, 1] = p.y_m[0] + speed_scale * (pose[:, 1] - p.y_m[0])
    idx = np.searchsorted(ports, antenna)
    return _place(pose, np.cos(pose[:, 3]), np.sin(pose[:, 3]), idx, offsets)


@nb.njit(cache=True, nogil=True)
def _place(pose, c, s, idx, offsets):  # pragma: no cover - compiled
    """Each read's pose plus its port's body offset rotated by the heading, shape (n, 3)
    (the same operations in the same order as the numpy expression it replaced; ``idx``
    is clipped to the table, as there)."""
    n = pose.shape[0]
    out = np.empty((n, 3))
    last = offsets.shape[0] - 1
    for i in range(n):
        k = min(max(idx[i], 0), last)
        ox, oy, oz = offsets[k, 0], offsets[k, 1], offsets[k, 2]
        out[i, 0] = pose[i, 0] + c[i] * ox - s[i] * oy
        out[i, 1] = pose[i, 1] + s[i] * ox + c[i] * oy
        out[i, 2] = pose[i, 2] + oz
    return out


def resolve_antenna_positions(reads: Reads, poses: Poses, survey: Survey) -> Reads:
    """``reads`` with ``antenna_xyz_m`` filled in (see :func:`antenna_positions`)."""
    return reads.with_positions(antenna_positions(poses, survey, reads.time_s, reads.antenna))
