"""Where each read's antenna was: pose interpolation, speed calibration, body offsets."""

from __future__ import annotations

from typing import Any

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
    n = len(t)
    if len(p) == 1:  # as interpolate_poses: the one pose everywhere
        px, py, pz, h = (np.full(n, c[0]) for c in (p.x_m, p.y_m, p.z_m, p.heading_rad))
    else:  # a constant column (a straight aisle's y, z and heading) interpolates to itself
        px, py, pz, h = (np.full(n, c[0]) if _constant(c) else np.interp(t, p.time_s, c)
                         for c in (p.x_m, p.y_m, p.z_m, heading))
    if speed_scale != 1.0:
        px = p.x_m[0] + speed_scale * (px - p.x_m[0])
        py = p.y_m[0] + speed_scale * (py - p.y_m[0])
    k = np.clip(np.searchsorted(ports, antenna), 0, len(ports) - 1)
    if n and (h == h[0]).all():  # one heading: its cosine and sine once, broadcast
        return _place(px, py, pz, np.cos(h[:1]), np.sin(h[:1]), k, offsets)
    return _place(px, py, pz, np.cos(h), np.sin(h), k, offsets)


def _constant(c: np.ndarray) -> bool:
    """All values equal and finite (np.interp then gives that value exactly: a zero slope
    times a finite offset, plus the value)."""
    return bool(len(c) and np.isfinite(c[0]) and (c == c[0]).all())


def _place(px: np.ndarray, py: np.ndarray, pz: np.ndarray, c: np.ndarray, s: np.ndarray,
           k: np.ndarray, offsets: np.ndarray) -> np.ndarray:
    """Each read's pose plus its port's (index ``k`` into ``offsets``) body offset rotated
    by the heading (cosine ``c``, sine ``s``), shape (n, 3). numpy, not numba: the
    stream's main process places whole batches (one call per 262 144 rows) and, with no
    numba call, never pays numba's start-up (~1.6 s of CPU); columns are gathered and
    combined contiguously (a gather of (n, 3) offsets and strided columns took twice as
    long). The arithmetic is the former compiled loop's, term by term."""
    if offsets.shape[0] == 1:
        ox, oy, oz = offsets[0, 0], offsets[0, 1], offsets[0, 2]
    else:
        ox, oy, oz = (offsets[:, j].take(k) for j in range(3))
    out = np.empty((len(px), 3))
    out[:, 0] = px + c * ox - s * oy
    out[:, 1] = py + s * ox + c * oy
    out[:, 2] = pz + oz
    return out


def extent(xyz_m: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Per-axis minimum and maximum of points ``xyz_m`` (n, 3), each shape (3,).

    The same values as ``xyz_m.min(axis=0)`` and ``.max(axis=0)`` (a minimum is exact,
    NaN propagates either way), column by column: a reduction along the strided axis 0 of
    a C-ordered (n, 3) array is ~10 times slower."""
    lo = np.array([xyz_m[:, j].min() for j in range(xyz_m.shape[1])])
    hi = np.array([xyz_m[:, j].max() for j in range(xyz_m.shape[1])])
    return lo, hi


def antenna_extent(poses: Poses, survey: Survey, time_s: np.ndarray, antenna: np.ndarray
                   ) -> tuple[np.ndarray, np.ndarray]:
    """``extent(antenna_positions(poses, survey, time_s, antenna))``, bit for bit, without
    placing every read when the heading is one value over the reads (a straight aisle).

    Then each coordinate of a read's position is its pose's coordinate plus a constant of
    its port (the rotated body offset), computed as :func:`_place` computes it: rounding
    is monotone, so per port the extreme positions are :func:`_place` of the extreme pose
    coordinates, and only those are placed. Otherwise every read is placed.

    Parameters
    ----------
    time_s : ndarray, shape (n,)
    antenna : ndarray, shape (n,), int
        Ports; every one must be a key of ``survey.antennas`` (as for
        :func:`antenna_positions`).

    Returns
    -------
    lo, hi : ndarray, shape (3,)
    """
    p, heading, ports, offsets = _calibrated_track(poses, survey)
    t = np.asarray(time_s, dtype=np.float64)
    n = len(t)
    if n == 0 or not (len(p) == 1 or _constant(heading)):
        return extent(antenna_positions(poses, survey, t, antenna))
    if len(p) == 1:
        cols = [np.full(1, c[0]) for c in (p.x_m, p.y_m, p.z_m)]
    else:
        cols = [np.full(1, c[0]) if _constant(c) else np.interp(t, p.time_s, c)
                for c in (p.x_m, p.y_m, p.z_m)]
    h = heading[:1]
    c, s = np.cos(h), np.sin(h)
    ant = np.asarray(antenna)
    lo = np.full(3, np.inf)
    hi = np.full(3, -np.inf)
    for j, port in enumerate(ports):
        rows = None if len(ports) == 1 else ant == port
        if rows is not None and not rows.any():
            continue
        ends = []  # per coordinate: its least and greatest value over the port's reads
        for v in cols:
            w = v if len(v) == 1 or rows is None else v[rows]
            ends.append(np.array([w.min(), w.max()]))
        b_lo, b_hi = extent(_place(*ends, c, s, np.full(2, j), offsets))
        lo, hi = np.minimum(lo, b_lo), np.maximum(hi, b_hi)  # NaN propagates, as extent's
    return lo, hi


def resolve_antenna_positions(reads: Reads, poses: Poses, survey: Survey) -> Reads:
    """``reads`` with ``antenna_xyz_m`` filled in (see :func:`antenna_positions`)."""
    return reads.with_positions(antenna_positions(poses, survey, reads.time_s, reads.antenna))
