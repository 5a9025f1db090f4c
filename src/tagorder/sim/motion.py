"""Motion: where the antennas and the tags truly are at each time, and what odometry says.

Physics is computed in a fixed *world* frame. The bundle is written in the *survey* frame,
in which the tags stand still (survey-format.md):

- robot ('continuous', 'stop-and-go', 'still'): survey frame = world frame; the robot base
  moves along +x at the true speed ``speed_m_s * (1 + speed_drift)`` with a little wobble,
  while odometry (poses.csv) reports the commanded motion (MobiTagbot §5.2).
- 'conveyor': the tags ride a belt moving along -x past fixed antennas; the survey frame is
  the belt's (Tagoram eq. 6, virtual antennas ``A_mn = A_m - V * dt_mn``), so poses.csv
  shows the fixed antennas moving along +x at the belt's nominal speed.
- 'turntable': the tags ride a circular track (counter-clockwise); the survey frame turns
  with it, so poses.csv shows the antennas (a rigid body about the track's centre) turning
  clockwise at the nominal rate.
- ``known_track=False`` (moving tags only): the survey frame is the world frame, poses.csv is
  one still row and the tags move (Tagoram §5); truth holds their places at t = 0.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from tagorder.model import Poses, SpeedCalibration
from tagorder.sim.scene import Scene

ROBOT_MOTIONS = ("continuous", "stop-and-go", "still")


def _rot_z(heading: np.ndarray, v: np.ndarray) -> np.ndarray:
    """Rotate vectors ``v`` (n, 3) or (3,) about +z by ``heading`` (n,)."""
    c, s = np.cos(heading), np.sin(heading)
    v = np.broadcast_to(v, (len(heading), 3))
    return np.stack([c * v[:, 0] - s * v[:, 1], s * v[:, 0] + c * v[:, 1], v[:, 2]], axis=1)


@dataclass(frozen=True, eq=False)
class Kinematics:
    """True motion of a scene. Build with :func:`build_kinematics`.

    Attributes
    ----------
    scene : Scene
    duration_s : float
        Survey duration.
    path_length_m : float
        Commanded path length (robot, belt); 0 for 'still' and 'turntable'.
    origin_x_m : float
        Robot base x at the start (0; mid-shelf for 'still').
    offsets_true_m : ndarray, shape (n_ports, 3)
        True antenna phase centres in the body frame (survey.json's plus placement error).
    boresights : ndarray, shape (n_ports, 3)
        Unit boresights in the body frame.
    """

    scene: Scene
    duration_s: float
    path_length_m: float
    offsets_true_m: np.ndarray
    boresights: np.ndarray
    origin_x_m: float
    _var: np.ndarray  # (3, 3): amplitude, angular frequency, phase of the speed variation
    _wobble_phase: np.ndarray  # (2,)

    # ------------------------------------------------------------------ scalar laws
    @property
    def kind(self) -> str:
        return self.scene.motion

    @property
    def is_robot(self) -> bool:
        return self.kind in ROBOT_MOTIONS

    @property
    def omega_rad_s(self) -> float:
        """Nominal angular rate of the turntable (counter-clockwise)."""
        return self.scene.speed_m_s / self.scene.track_radius_m

    def commanded_s(self, t: np.ndarray) -> np.ndarray:
        """Commanded displacement along the path (m) at times ``t`` (n,)."""
        sc = self.scene
        t = np.clip(np.asarray(t, dtype=np.float64), 0.0, self.duration_s)
        if self.kind in ("still", "turntable"):
            return np.zeros_like(t)
        if self.kind == "stop-and-go":
            t_move = sc.stop_step_m / sc.speed_m_s
            cycle = sc.stop_dwell_s + t_move
            k = np.floor(t / cycle)
            frac = np.clip((t - k * cycle - sc.stop_dwell_s) / t_move, 0.0, 1.0)
            return np.minimum(sc.stop_step_m * (k + frac), self.path_length_m)
        return sc.speed_m_s * t

    def true_s(self, t: np.ndarray) -> np.ndarray:
        """True displacement along the path (m): drift and speed variation applied."""
        sc = self.scene
        s = self.commanded_s(t)
        if self.kind in ("continuous", "conveyor") and sc.speed_variation > 0:
            tt = np.clip(np.asarray(t, dtype=np.float64), 0.0, self.duration_s)[:, None]
            a, w, ph = self._var
            s = s + sc.speed_m_s * np.sum(a / w * (np.sin(w * tt + ph) - np.sin(ph)), axis=1)
        return (1.0 + sc.speed_drift) * s

    def _wobble(self, s: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        sc = self.scene
        k = 2 * np.pi / sc.wobble_wavelength_m
        y = sc.wobble_y_m * np.sin(k * s + self._wobble_phase[0])
        h = sc.wobble_heading_rad * np.sin(0.77 * k * s + self._wobble_phase[1])
        return y, h

    # ------------------------------------------------------------------ positions
    def antenna_world(self, t: np.ndarray, port_idx: np.ndarray
                      ) -> tuple[np.ndarray, np.ndarray]:
        """True antenna phase centres and boresights in the world frame.

        Parameters
        ----------
        t : ndarray, shape (n,)
        port_idx : ndarray, shape (n,), int
            Index into ``scene.antenna_ports``.

        Returns
        -------
        xyz_m, boresight : ndarray, shape (n, 3)
        """
        t = np.asarray(t, dtype=np.float64)
        off = self.offsets_true_m[port_idx]
        bore = self.boresights[port_idx]
        if self.is_robot:
            s = self.true_s(t)
            wy, heading = self._wobble(s)
            base = np.stack([self.origin_x_m + s, wy, np.zeros_like(s)], axis=1)
            return base + _rot_z(heading, off), _rot_z(heading, bore)
        base = self._fixed_base()
        return base + off, bore.copy()

    def _fixed_base(self) -> np.ndarray:
        if self.kind == "turntable":
            c = self.scene.track_centre_m
            return np.array([c[0], c[1], 0.0])
        return np.zeros(3)

    def tags_world(self, t: np.ndarray, xyz_m: np.ndarray) -> np.ndarray:
        """World positions at times ``t`` (n,) of tags whose t = 0 positions are ``xyz_m``
        (n, 3)."""
        t = np.asarray(t, dtype=np.float64)
        if self.is_robot:
            return np.asarray(xyz_m, dtype=np.float64)
        if self.kind == "conveyor":
            s = self.true_s(t)
            wy, _ = self._wobble(s)
            return xyz_m + np.stack([-s, wy, np.zeros_like(s)], axis=1)
        c = np.asarray(self.scene.track_centre_m, dtype=np.float64)
        theta = (1.0 + self.scene.speed_drift) * self.omega_rad_s * t
        return c + _rot_z(theta, xyz_m - c)

    def antenna_survey(self, t: np.ndarray, port_idx: np.ndarray) -> np.ndarray:
        """True antenna phase centres in the survey frame: where the tags stand still
        (:meth:`antenna_tagframe`), or for an unknown track the world frame. Shape (n, 3)."""
        if not self.is_robot and not self.scene.known_track:
            return self.antenna_world(t, port_idx)[0]
        return self.antenna_tagframe(t, port_idx)

    def antenna_tagframe(self, t: np.ndarray, port_idx: np.ndarray) -> np.ndarray:
        """True antenna phase centres in the frame where the tags stand still (the world
        frame for robots, the belt's or the turntable's otherwise). Shape (n, 3)."""
        xyz, _ = self.antenna_world(t, port_idx)
        if self.is_robot:
            return xyz
        t = np.asarray(t, dtype=np.float64)
        if self.kind == "conveyor":
            s = self.true_s(t)
            wy, _ = self._wobble(s)
            return xyz + np.stack([s, -wy, np.zeros_like(s)], axis=1)
        c = np.asarray(self.scene.track_centre_m, dtype=np.float64)
        theta = (1.0 + self.scene.speed_drift) * self.omega_rad_s * t
        return c + _rot_z(-theta, xyz - c)

    # ------------------------------------------------------------------ what is written
    def odometry(self) -> Poses:
        """poses.csv: the commanded motion at ``odometry_rate_hz`` (plus the stop-and-go
        corners, so that linear interpolation is exact), in the survey frame."""
        sc = self.scene
        if self.kind == "still" or (not self.is_robot and not sc.known_track):
            b = self._fixed_base() if not self.is_robot else np.array([self.origin_x_m, 0, 0])
            return Poses.still(float(b[0]), float(b[1]), float(b[2]))
        t = np.arange(0.0, self.duration_s, 1.0 / sc.odometry_rate_hz)
        extra = [self.duration_s]
        if self.kind == "stop-and-go":
            t_move = sc.stop_step_m / sc.speed_m_s
            cycle = sc.stop_dwell_s + t_move
            k = np.arange(0, int(np.ceil(self.duration_s / cycle)) + 1)
            extra += list(k * cycle) + list(k * cycle + sc.stop_dwell_s)
        t = np.unique(np.clip(np.concatenate([t, extra]), 0.0, self.duration_s))
        t = t[np.concatenate([[True], np.diff(t) > 1e-9])]  # drop float near-duplicates
        zeros = np.zeros_like(t)
        if self.kind == "turntable":
            c = sc.track_centre_m
            return Poses(time_s=t, x_m=zeros + c[0], y_m=zeros + c[1], z_m=zeros,
                         heading_rad=-self.omega_rad_s * t)
        return Poses(time_s=t, x_m=self.origin_x_m + self.commanded_s(t), y_m=zeros,
                     z_m=zeros.copy(), heading_rad=zeros.copy())

    def speed_calibration(self, rng: np.random.Generator) -> SpeedCalibration | None:
        """MobiTagbot §5.2: ``calibration_duration_s`` at the commanded speed, the true
        distance measured with std ``calibration_error_m``; None when not calibrated or not
        meaningful (still, turntable, unknown track)."""
        sc = self.scene
        if (not sc.calibration or self.kind in ("still", "turntable")
                or (not self.is_robot and not sc.known_track)):
            return None
        d = sc.speed_m_s * (1.0 + sc.speed_drift) * sc.calibration_duration_s
        d += rng.normal(0.0, sc.calibration_error_m)
        return SpeedCalibration(commanded_m_s=sc.speed_m_s,
                                duration_s=sc.calibration_duration_s,
                                measured_distance_m=round(float(d), 4))

    def motion_extra(self) -> dict:
        """survey.json ``motion``: how things moved (no truth: nominal values only)."""
        sc = self.scene
        if self.is_robot:
            return {"kind": "robot", "profile": self.kind}
        if not sc.known_track:
            return {"kind": "tags-moving"}
        if self.kind == "conveyor":
            return {"kind": "conveyor", "belt_velocity_m_s": [-sc.speed_m_s, 0.0, 0.0]}
        c = sc.track_centre_m
        return {"kind": "turntable", "centre_m": [c[0], c[1]],
                "angular_velocity_rad_s": self.omega_rad_s}


def build_kinematics(scene: Scene, tag_xyz_m: np.ndarray,
                     rng: np.random.Generator) -> Kinematics:
    """The motion of ``scene`` for tags at ``tag_xyz_m`` (n, 3), survey frame, t = 0."""
    ports = len(scene.antenna_ports)
    offsets = np.asarray(scene.antenna_offsets_m, dtype=np.float64)
    err = rng.normal(0.0, scene.phase_centre_error_m, (ports, 3))
    bores = np.asarray(scene.antenna_boresights, dtype=np.float64)
    bores = bores / np.linalg.norm(bores, axis=1, keepdims=True)
    n_var = 3
    amp = rng.dirichlet(np.ones(n_var)) * scene.speed_variation
    omega = 2 * np.pi / (scene.speed_variation_period_s * rng.uniform(0.6, 1.6, n_var))
    var = np.stack([amp, omega, rng.uniform(0, 2 * np.pi, n_var)])
    wobble_phase = rng.uniform(0, 2 * np.pi, 2)
    origin = 0.0
    if scene.motion == "turntable":
        length = 0.0
        omega_track = scene.speed_m_s / scene.track_radius_m
        duration = scene.n_laps * 2 * np.pi / omega_track
    elif scene.motion == "still":
        length, duration = 0.0, scene.still_duration_s
        origin = float(np.round(np.median(tag_xyz_m[:, 0]), 3))
    else:
        length = float(tag_xyz_m[:, 0].max() + scene.path_margin_m)
        if scene.motion == "stop-and-go":
            n_steps = int(np.ceil(length / scene.stop_step_m))
            length = n_steps * scene.stop_step_m
            duration = n_steps * (scene.stop_dwell_s + scene.stop_step_m / scene.speed_m_s)
            duration += scene.stop_dwell_s
        else:
            duration = length / scene.speed_m_s
    kin = Kinematics(scene=scene, duration_s=float(duration), path_length_m=length,
                     offsets_true_m=offsets + err, boresights=bores, origin_x_m=origin,
                     _var=var,
                     _wobble_phase=wobble_phase)
    return kin
