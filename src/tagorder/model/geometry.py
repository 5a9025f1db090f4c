"""Where each read's antenna was: pose interpolation, speed calibration, body offsets."""

from __future__ import annotations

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


_TRACK: list[tuple[Poses, Survey, Poses, np.ndarray]] = []


def _calibrated_track(poses: Poses, survey: Survey) -> tuple[Poses, np.ndarray]:
    """:func:`calibrated_poses` and its unwrapped heading, kept for the last (poses,
    survey) pair: a stream resolves every tag of a survey against the same odometry, and
    redoing both per tag cost more than the tag's own interpolation on a long aisle
    (O(poses) per tag). The cache holds the objects themselves and matches them by
    identity, so a new or changed Poses object is never served a stale track."""
    if _TRACK and _TRACK[0][0] is poses and _TRACK[0][1] is survey:
        return _TRACK[0][2], _TRACK[0][3]
    p = calibrated_poses(poses, survey)
    heading = np.unwrap(p.heading_rad) if len(p) > 1 else p.heading_rad
    _TRACK[:] = [(poses, survey, p, heading)]
    return p, heading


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
    p, heading = _calibrated_track(poses, survey)
    t = np.asarray(time_s, dtype=np.float64)
    if len(p) == 1:
        pose = interpolate_poses(p, t)
    else:
        pose = np.stack([np.interp(t, p.time_s, c)
                         for c in (p.x_m, p.y_m, p.z_m, heading)], axis=1)
    if speed_scale != 1.0:
        pose[:, 0] = p.x_m[0] + speed_scale * (pose[:, 0] - p.x_m[0])
        pose[:, 1] = p.y_m[0] + speed_scale * (pose[:, 1] - p.y_m[0])
    ports = np.array(sorted(survey.antennas), dtype=np.int64)
    offsets = np.array([survey.antennas[int(k)].offset_m for k in ports], dtype=np.float64)
    idx = np.searchsorted(ports, antenna)
    idx = np.clip(idx, 0, len(ports) - 1)
    off = offsets[idx]
    c, s = np.cos(pose[:, 3]), np.sin(pose[:, 3])
    out = np.empty((len(time_s), 3))
    out[:, 0] = pose[:, 0] + c * off[:, 0] - s * off[:, 1]
    out[:, 1] = pose[:, 1] + s * off[:, 0] + c * off[:, 1]
    out[:, 2] = pose[:, 2] + off[:, 2]
    return out


def resolve_antenna_positions(reads: Reads, poses: Poses, survey: Survey) -> Reads:
    """``reads`` with ``antenna_xyz_m`` filled in (see :func:`antenna_positions`)."""
    return reads.with_positions(antenna_positions(poses, survey, reads.time_s, reads.antenna))
