"""Known track functions (Tagoram §3.3 eq. 4, §4.1 eq. 6): where a tag is at time t0 + Δ
given where it was at t0, and the virtual antennas that follow from it.

A known track moves every tag rigidly: f(t0 + Δ) = g_Δ(f(t0)) with g_Δ a translation
(linear track, constant velocity V: eq. 4 with V constant) or a rotation about the
track's centre (circular track, constant angular velocity ω). Distances are preserved by
a rigid motion, so |f(t0 + Δ) − A_m| = |f(t0) − g_Δ⁻¹(A_m)|: the virtual antenna of a read
taken by the fixed antenna A_m at Δ is A_mn = g_Δ⁻¹(A_m), which for the linear track is
eq. 6, A_mn = A_m − V·Δ_mn, and for the circular track the antenna turned back by −ωΔ
about the centre (the paper treats the circular track the same way without writing it).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from tagorder.errors import TagorderError


def _rot_z(angle_rad: np.ndarray, v: np.ndarray) -> np.ndarray:
    """Rotate vectors ``v`` (n, 3) about +z by ``angle_rad`` (n,)."""
    c, s = np.cos(angle_rad), np.sin(angle_rad)
    return np.stack([c * v[:, 0] - s * v[:, 1], s * v[:, 0] + c * v[:, 1], v[:, 2]], axis=1)


@dataclass(frozen=True)
class LinearTrack:
    """A straight track at constant velocity (a conveyor belt).

    Attributes
    ----------
    velocity_m_s : tuple of float, shape (3,)
        The belt's velocity in the world frame, m/s.
    """

    velocity_m_s: tuple[float, float, float]

    kind = "linear"

    def position(self, start_m: np.ndarray, dt_s: np.ndarray) -> np.ndarray:
        """f(t0 + Δ) for f(t0) = ``start_m`` (3,) at ``dt_s`` (n,): shape (n, 3)."""
        v = np.asarray(self.velocity_m_s, dtype=np.float64)
        return np.asarray(start_m, dtype=np.float64) + np.asarray(dt_s)[:, None] * v

    def virtual_antennas(self, antenna_m: np.ndarray, dt_s: np.ndarray) -> np.ndarray:
        """Eq. 6: A_mn = A_m − V·Δ_mn, for antennas ``antenna_m`` (n, 3) at ``dt_s`` (n,)."""
        v = np.asarray(self.velocity_m_s, dtype=np.float64)
        return np.asarray(antenna_m, dtype=np.float64) - np.asarray(dt_s)[:, None] * v

    def rotate(self, vec: np.ndarray, dt_s: np.ndarray) -> np.ndarray:
        """How an error vector (3,) of f(t0) appears at t0 + Δ: unchanged, shape (n, 3)."""
        return np.broadcast_to(np.asarray(vec, dtype=np.float64), (len(dt_s), 3)).copy()

    def to_json(self) -> dict:
        return {"kind": "linear", "velocity_m_s": [float(v) for v in self.velocity_m_s]}


@dataclass(frozen=True)
class CircularTrack:
    """A circular track turning at a constant angular velocity about a vertical axis.

    Attributes
    ----------
    centre_m : tuple of float, shape (3,)
        A point on the axis (world frame), metres.
    angular_velocity_rad_s : float
        Counter-clockwise positive, rad/s (tangential speed / radius).
    """

    centre_m: tuple[float, float, float]
    angular_velocity_rad_s: float

    kind = "circular"

    def position(self, start_m: np.ndarray, dt_s: np.ndarray) -> np.ndarray:
        """f(t0 + Δ): ``start_m`` (3,) turned by ωΔ about the centre, shape (n, 3)."""
        c = np.asarray(self.centre_m, dtype=np.float64)
        dt = np.asarray(dt_s, dtype=np.float64)
        q = np.broadcast_to(np.asarray(start_m, dtype=np.float64) - c, (len(dt), 3))
        return c + _rot_z(self.angular_velocity_rad_s * dt, q)

    def virtual_antennas(self, antenna_m: np.ndarray, dt_s: np.ndarray) -> np.ndarray:
        """A_mn = g_Δ⁻¹(A_m): each antenna turned by −ωΔ about the centre, shape (n, 3)."""
        c = np.asarray(self.centre_m, dtype=np.float64)
        q = np.asarray(antenna_m, dtype=np.float64) - c
        return c + _rot_z(-self.angular_velocity_rad_s * np.asarray(dt_s), q)

    def rotate(self, vec: np.ndarray, dt_s: np.ndarray) -> np.ndarray:
        """How an error vector (3,) of f(t0) appears at t0 + Δ: turned by ωΔ, (n, 3)."""
        v = np.broadcast_to(np.asarray(vec, dtype=np.float64), (len(dt_s), 3))
        return _rot_z(self.angular_velocity_rad_s * np.asarray(dt_s), v)

    def to_json(self) -> dict:
        return {"kind": "circular", "centre_m": [float(v) for v in self.centre_m],
                "angular_velocity_rad_s": float(self.angular_velocity_rad_s)}


Track = LinearTrack | CircularTrack

TRACK_KINDS = ("linear", "circular")


def make_track(kind: str, *, speed_m_s: float | None = None,
               direction: tuple[float, float, float] | None = None,
               centre_m: tuple[float, float, float] | None = None,
               radius_m: float | None = None, motion: dict | None = None) -> Track:
    """A track function from the command line's options and the survey's ``motion``.

    Parameters
    ----------
    kind : {'linear', 'circular'}
    speed_m_s : float, optional
        Belt speed (linear) or tangential speed at ``radius_m`` (circular), m/s.
    direction : (float, float, float), optional
        Direction of travel (linear); default −x, or the survey's belt velocity.
    centre_m : (float, float, float), optional
        The circular track's centre; default the survey's ``motion.centre_m``.
    radius_m : float, optional
        Track radius for turning ``speed_m_s`` into an angular velocity (circular).
    motion : dict, optional
        survey.json ``motion`` (``belt_velocity_m_s``; ``centre_m``,
        ``angular_velocity_rad_s``, ``track_radius_m``); options override it.

    Raises
    ------
    TagorderError
        An unknown kind, a missing parameter or a non-positive speed (named).
    """
    motion = motion or {}
    if kind not in TRACK_KINDS:
        raise TagorderError(f"--track must be one of {TRACK_KINDS}, got {kind!r}")
    if speed_m_s is not None and not (speed_m_s > 0 and math.isfinite(speed_m_s)):
        raise TagorderError(f"--speed must be a positive number of m/s, got {speed_m_s!r}")
    if kind == "linear":
        v0 = motion.get("belt_velocity_m_s")
        if direction is None:
            direction = tuple(v0) if v0 is not None else (-1.0, 0.0, 0.0)
        d = np.asarray(direction, dtype=np.float64)
        if d.shape != (3,) or not np.all(np.isfinite(d)) or np.linalg.norm(d) < 1e-12:
            raise TagorderError(f"--direction must be a non-zero x,y,z vector, got {direction!r}")
        d = d / np.linalg.norm(d)
        if speed_m_s is None:
            if v0 is None:
                raise TagorderError("a linear track needs --speed (the survey's motion has "
                                    "no belt_velocity_m_s)")
            speed_m_s = float(np.linalg.norm(v0))
        return LinearTrack(tuple(float(x) for x in speed_m_s * d))
    c = centre_m if centre_m is not None else motion.get("centre_m")
    if c is None:
        raise TagorderError("a circular track needs --centre X,Y (the survey's motion has "
                            "no centre_m)")
    c = tuple(float(x) for x in c) + (0.0,) * (3 - len(c))
    if len(c) != 3 or not all(math.isfinite(x) for x in c):
        raise TagorderError(f"--centre must be X,Y or X,Y,Z metres, got {centre_m!r}")
    if speed_m_s is None:
        w = motion.get("angular_velocity_rad_s")
        if w is None:
            raise TagorderError("a circular track needs --speed (the survey's motion has no "
                                "angular_velocity_rad_s)")
        return CircularTrack(c, float(w))
    r = radius_m if radius_m is not None else motion.get("track_radius_m")
    if r is None or not r > 0:
        raise TagorderError(f"a circular track with --speed needs a positive --radius, got {r!r}")
    return CircularTrack(c, float(speed_m_s) / float(r))
