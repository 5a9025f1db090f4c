"""Radio propagation: the one-way channel antenna -> tag, direct path plus reflections.

One-way channel (dimensionless, ``|g|**2`` = free-space power gain with the antennas' peak
gains left out)::

    g = sum_p  a_p * exp(+j * 2 pi f L_p / c)

- direct path: ``a = F(u_direct) * lambda / (4 pi L)``;
- planes (image method, first order): ``L = |A - T'|`` with ``T'`` the tag's mirror image;
  ``a = Gamma * F(u) * lambda / (4 pi L)``, counted only when the antenna and the tag are on
  the plane's reflecting side and the reflection point lies on the (finite) plane, with a
  5 cm soft edge;
- point scatterers (bistatic radar equation): ``L = |A - S| + |S - T|``,
  ``a = rho * F(u) * lambda / (4 pi |A - S| |S - T|)``, ``rho = sqrt(RCS / 4 pi)`` (metres,
  complex: its phase is the scatterer's own);
- a person walking by: a point scatterer moving along +x during part of the survey.
  (Scatterers more than ``SCATTER_CULL_M`` along x from the antennas are left out.)

``F`` is the reader antenna's amplitude pattern, evaluated at the direction in which each
path leaves the antenna. The backscatter channel is ``g**2`` (monostatic: the reply comes
back along the same paths), so the pattern enters twice, as transmit and as receive
pattern. The tag antenna is taken as isotropic.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from tagorder import C_M_S
from tagorder.sim.room import shelf_reflectors
from tagorder.sim.scene import Scene

CHUNK = 1 << 15
EDGE_TAPER_M = 0.05
SCATTER_CULL_M = 4.0


@dataclass(frozen=True, eq=False)
class Plane:
    """A reflecting plane.

    Attributes
    ----------
    name : str
    point_m, normal : ndarray, shape (3,)
        A point on the plane; the unit normal, pointing to the reflecting side.
    reflection : complex
        Reflection coefficient of the field (``-0.6`` = 0.6 with a phase of pi).
    bounds_m : ndarray, shape (3, 2)
        Box the reflection point must lie in (``+-inf`` for unbounded axes).
    """

    name: str
    point_m: np.ndarray
    normal: np.ndarray
    reflection: complex
    bounds_m: np.ndarray


@dataclass(frozen=True, eq=False)
class Environment:
    """The reflectors of a scene (world frame).

    Attributes
    ----------
    planes : list of Plane
    scatterer_xyz_m : ndarray, shape (n_s, 3)
    scatterer_rho_m : ndarray, shape (n_s,), complex
    person_start_m : ndarray, shape (3,) or None
        The person's position at ``person_t_s[0]``; moves at ``person_velocity_m_s``.
    person_velocity_m_s : ndarray, shape (3,)
    person_t_s : (float, float)
        When the person is in the scene.
    person_rho_m : complex
    pattern_exponent : float
        Amplitude pattern ``cos(theta) ** pattern_exponent`` (half the power exponent).
    pattern_floor : float
        Amplitude floor of the pattern (front-to-back ratio).
    """

    planes: list[Plane]
    scatterer_xyz_m: np.ndarray
    scatterer_rho_m: np.ndarray
    person_start_m: np.ndarray | None
    person_velocity_m_s: np.ndarray
    person_t_s: tuple[float, float]
    person_rho_m: complex
    pattern_exponent: float
    pattern_floor: float

    @property
    def n_paths(self) -> int:
        return 1 + len(self.planes) + len(self.scatterer_xyz_m) + (
            self.person_start_m is not None)

    def describe(self) -> str:
        planes = ", ".join(f"{p.name} |G|={abs(p.reflection):.2f}" for p in self.planes)
        rho = np.abs(self.scatterer_rho_m)
        sc = (f"{len(rho)} scatterers rho {rho.min():.3f}-{rho.max():.3f} m" if len(rho)
              else "no scatterers")
        person = "a person walking by" if self.person_start_m is not None else "no person"
        return f"planes: {planes or 'none'}; {sc}; {person}"


def pattern_exponent(beamwidth_deg: float) -> float:
    """Amplitude exponent ``m`` of ``cos(theta)**m`` whose power pattern ``cos**(2m)`` has
    a half-power beam width of ``beamwidth_deg``."""
    half = np.deg2rad(beamwidth_deg) / 2
    return float(np.log(0.5) / np.log(np.cos(half)) / 2)


def antenna_pattern(u: np.ndarray, boresight: np.ndarray, exponent: float,
                    floor: float) -> np.ndarray:
    """Amplitude pattern for unit directions ``u`` (..., 3) and boresights (..., 3)."""
    cos = np.clip(np.sum(u * boresight, axis=-1), 0.0, 1.0)
    return np.maximum(cos**exponent, floor)


def build_environment(scene: Scene, kin, tag_xyz_m: np.ndarray,
                      rng: np.random.Generator) -> Environment:
    """Planes, scatterers and the person of ``scene`` (world frame).

    Parameters
    ----------
    kin : tagorder.sim.motion.Kinematics
    tag_xyz_m : ndarray, shape (n, 3)
        Shelf tags at t = 0 (survey frame).
    """
    exp_ = pattern_exponent(scene.beamwidth_deg)
    floor_amp = 10 ** (-scene.front_to_back_db / 20)
    inf = np.inf
    if kin.is_robot:
        x_lo, x_hi = -0.0, max(kin.path_length_m, 2 * kin.origin_x_m)
    else:
        base = kin._fixed_base()
        x_lo, x_hi = base[0] - 1.5, base[0] + 1.5
    z_lo = float(tag_xyz_m[:, 2].min())
    z_hi = float(tag_xyz_m[:, 2].max())
    y_shelf = scene.shelf_distance_m
    planes: list[Plane] = []
    if not scene.multipath:
        return Environment([], np.zeros((0, 3)), np.zeros(0, complex), None, np.zeros(3),
                           (0.0, 0.0), 0j, exp_, floor_amp)
    if scene.floor_reflection > 0:
        planes.append(Plane("floor", np.zeros(3), np.array([0.0, 0.0, 1.0]),
                            -scene.floor_reflection,
                            np.array([[-inf, inf], [-inf, inf], [-inf, inf]])))
    if scene.back_reflection > 0 and scene.motion != "turntable":
        if kin.is_robot:
            xb = [float(tag_xyz_m[:, 0].min()) - 0.1, float(tag_xyz_m[:, 0].max()) + 0.1]
        else:
            xb = [-inf, inf]
        planes.append(Plane("shelf back", np.array([0.0, y_shelf + scene.back_gap_m, 0.0]),
                            np.array([0.0, -1.0, 0.0]), -scene.back_reflection,
                            np.array([xb, [-inf, inf], [0.0, z_hi + 0.3]])))
    if scene.side_reflection > 0:
        xs = x_hi + scene.side_gap_m
        planes.append(Plane("side", np.array([xs, 0.0, 0.0]), np.array([-1.0, 0.0, 0.0]),
                            -scene.side_reflection,
                            np.array([[-inf, inf], [-0.5, y_shelf + scene.back_gap_m],
                                      [0.0, 1.5]])))
    if scene.rear_reflection > 0:
        planes.append(Plane("rear wall", np.array([0.0, -scene.rear_wall_m, 0.0]),
                            np.array([0.0, 1.0, 0.0]), -scene.rear_reflection,
                            np.array([[-inf, inf], [-inf, inf], [-inf, inf]])))
    xyz = _scatterer_positions(scene, kin, scene.n_scatterers, (x_lo, x_hi), (z_lo, z_hi),
                               rng)
    lo, hi = scene.scatterer_strength_m
    rho = rng.uniform(lo, hi, len(xyz)) * np.exp(1j * rng.uniform(0, 2 * np.pi, len(xyz)))
    person = None
    p_t = (0.0, 0.0)
    vel = np.array([scene.person_speed_m_s, 0.0, 0.0])
    if scene.dynamic_multipath:
        walk_s = (x_hi - x_lo + 2.0) / scene.person_speed_m_s
        t0 = scene.person_start_s
        if t0 is None:
            t0 = float(rng.uniform(0.0, max(kin.duration_s - walk_s, 0.0)))
        person = np.array([x_lo - 1.0, scene.person_y_m, scene.person_z_m])
        p_t = (float(t0), float(t0) + walk_s)
    if scene.shelf_clutter_per_m > 0 and kin.is_robot:
        cx, crho = _shelf_clutter(scene, tag_xyz_m, rng)
        xyz = np.vstack([xyz, cx])
        rho = np.concatenate([rho, crho])
    if scene.shelf_reflectors_per_m > 0 and kin.is_robot:
        rx, rrho = shelf_reflectors(scene, tag_xyz_m, rng)
        xyz = np.vstack([xyz, rx])
        rho = np.concatenate([rho, rrho])
    return Environment(planes, xyz, rho, person, vel, p_t,
                       complex(scene.person_strength_m), exp_, floor_amp)


def _shelf_clutter(scene: Scene, tag_xyz_m: np.ndarray, rng: np.random.Generator
                   ) -> tuple[np.ndarray, np.ndarray]:
    """Small scatterers inside the shelf among the tags (``shelf_clutter_per_m``), at
    least 2 cm from every tag; drawn after everything else so the other draws of a seed
    stay as they were."""
    x0 = float(tag_xyz_m[:, 0].min()) - 0.1
    x1 = float(tag_xyz_m[:, 0].max()) + 0.1
    n = int(round(scene.shelf_clutter_per_m * (x1 - x0)))
    z0 = float(tag_xyz_m[:, 2].min()) - 0.06
    z1 = float(tag_xyz_m[:, 2].max()) + 0.06
    pts = np.column_stack([rng.uniform(x0, x1, n),
                           scene.shelf_distance_m + rng.uniform(0.01, 0.10, n),
                           rng.uniform(z0, z1, n)])
    d = np.linalg.norm(pts[:, None, :] - tag_xyz_m[None, :, :], axis=2).min(axis=1)
    near = d < 0.02
    pts[near, 1] += 0.02  # push behind the spines
    lo, hi = scene.shelf_clutter_rho_m
    rho = rng.uniform(lo, hi, n) * np.exp(1j * rng.uniform(0, 2 * np.pi, n))
    return pts, rho


def _scatterer_positions(scene: Scene, kin, n: int, x_span: tuple[float, float],
                         z_band: tuple[float, float], rng: np.random.Generator) -> np.ndarray:
    """Clutter: half on the shelf above / below the tagged row, a quarter around the
    reader, a quarter low on the floor between reader and shelf (never on the direct
    line of sight)."""
    if n == 0:
        return np.zeros((0, 3))
    if kin.kind == "turntable":
        c = np.asarray(scene.track_centre_m)
        r = rng.uniform(scene.track_radius_m + 0.2, 1.6, n)
        a = rng.uniform(0, 2 * np.pi, n)
        return np.stack([c[0] + r * np.cos(a), c[1] + r * np.sin(a),
                         rng.uniform(0.0, 1.2, n)], axis=1)
    y_shelf = scene.shelf_distance_m
    region = rng.choice(3, size=n, p=[0.5, 0.25, 0.25])
    if y_shelf < 0.6:
        region[region == 2] = 0
    x = rng.uniform(x_span[0] - 0.2, x_span[1] + 0.2, n)
    y = np.empty(n)
    z = np.empty(n)
    shelf = region == 0
    m = int(shelf.sum())
    above = rng.random(m) < 0.5
    y[shelf] = y_shelf + rng.uniform(-0.25, 0.1, m)
    z[shelf] = np.where(above, z_band[1] + rng.uniform(0.12, 0.6, m),
                        np.maximum(z_band[0] - rng.uniform(0.12, 0.5, m), 0.02))
    reader = region == 1
    m = int(reader.sum())
    y[reader] = rng.uniform(-0.7, -0.2, m)
    z[reader] = rng.uniform(0.1, 1.3, m)
    low = region == 2
    m = int(low.sum())
    y[low] = rng.uniform(0.25, max(y_shelf - 0.25, 0.25), m)
    z[low] = rng.uniform(0.0, 0.12, m)
    return np.stack([x, y, z], axis=1)


def one_way_channel(ant_m: np.ndarray, boresight: np.ndarray, tag_m: np.ndarray,
                    freq_hz: np.ndarray, time_s: np.ndarray, env: Environment
                    ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The one-way channel of each (antenna, tag, frequency, time) row.

    Parameters
    ----------
    ant_m, boresight, tag_m : ndarray, shape (n, 3)
        Antenna phase centre, its unit boresight, tag position (world frame).
    freq_hz, time_s : ndarray, shape (n,)

    Returns
    -------
    g : ndarray, shape (n,), complex
        Sum over all paths.
    direct : ndarray, shape (n,), complex
        The direct path alone.
    strongest : ndarray, shape (n,)
        Largest reflected-path amplitude relative to the direct path's.
    """
    n = len(freq_hz)
    g = np.empty(n, dtype=np.complex128)
    direct = np.empty(n, dtype=np.complex128)
    strongest = np.empty(n)
    for a in range(0, n, CHUNK):
        b = min(a + CHUNK, n)
        g[a:b], direct[a:b], strongest[a:b] = _chunk(
            ant_m[a:b], boresight[a:b], tag_m[a:b], freq_hz[a:b], time_s[a:b], env)
    return g, direct, strongest


def _norm(v: np.ndarray) -> np.ndarray:
    """Euclidean norm over the last axis (faster than ``np.linalg.norm`` here)."""
    sub = "ij,ij->i" if v.ndim == 2 else "ijk,ijk->ij"
    return np.sqrt(np.einsum(sub, v, v))


def _pattern_of(v: np.ndarray, L: np.ndarray, bore: np.ndarray, env: Environment
                ) -> np.ndarray:
    """Antenna amplitude pattern toward vectors ``v`` (n, 3) or (n, m, 3) of length ``L``."""
    cos = (np.einsum("ij,ij->i", v, bore) if v.ndim == 2
           else np.einsum("ijk,ik->ij", v, bore)) / L
    return np.maximum(np.clip(cos, 0.0, 1.0) ** env.pattern_exponent, env.pattern_floor)


def _chunk(A, bore, T, f, t, env: Environment):
    k = 2 * np.pi * f / C_M_S
    scale = C_M_S / f / (4 * np.pi)  # lambda / 4 pi
    v = T - A
    L = _norm(v)
    amp_d = _pattern_of(v, L, bore, env) * scale / L
    direct = amp_d * np.exp(1j * k * L)
    g = direct.copy()
    strongest = np.zeros(len(f))
    for pl in env.planes:
        nrm = pl.normal
        da = (A - pl.point_m) @ nrm
        dt = (T - pl.point_m) @ nrm
        ok = (da > 0) & (dt > 0)
        if not ok.any():
            continue
        vi = v - (2 * dt)[:, None] * nrm  # T' - A, T' the tag's mirror image
        Li = _norm(vi)
        s = np.where(ok, da / np.where(ok, da + dt, 1.0), 0.0)
        R = A + s[:, None] * vi
        taper = ok.astype(np.float64)
        for ax in range(3):
            lo, hi = pl.bounds_m[ax]
            if np.isfinite(lo):
                taper *= np.clip((R[:, ax] - lo) / EDGE_TAPER_M + 0.5, 0, 1)
            if np.isfinite(hi):
                taper *= np.clip((hi - R[:, ax]) / EDGE_TAPER_M + 0.5, 0, 1)
        amp = abs(pl.reflection) * taper * _pattern_of(vi, Li, bore, env) * scale / Li
        g += amp * np.exp(1j * (k * Li + np.angle(pl.reflection)))
        strongest = np.maximum(strongest, amp / amp_d)
    # scatterers further than SCATTER_CULL_M along x from every antenna of the chunk add
    # less than ~1% of the direct field: leave them out (keeps long aisles linear in cost)
    near = ((env.scatterer_xyz_m[:, 0] > A[:, 0].min() - SCATTER_CULL_M)
            & (env.scatterer_xyz_m[:, 0] < A[:, 0].max() + SCATTER_CULL_M))
    if near.any():
        S = env.scatterer_xyz_m[near][None, :, :]
        rho = env.scatterer_rho_m[near]
        v1 = S - A[:, None, :]
        L1 = _norm(v1)
        L2 = _norm(T[:, None, :] - S)
        amp = np.abs(rho) * _pattern_of(v1, L1, bore, env) * (scale[:, None] / (L1 * L2))
        g += np.einsum("ij,ij->i", amp, np.exp(1j * (k[:, None] * (L1 + L2)
                                                     + np.angle(rho))))
        strongest = np.maximum(strongest, amp.max(axis=1) / amp_d)
    if env.person_start_m is not None:
        t0, t1 = env.person_t_s
        active = (t >= t0) & (t <= t1)
        if active.any():
            S = env.person_start_m + (t - t0)[:, None] * env.person_velocity_m_s
            v1 = S - A
            L1 = _norm(v1)
            L2 = _norm(T - S)
            amp = active * abs(env.person_rho_m) * _pattern_of(v1, L1, bore, env) * scale / (
                L1 * L2)
            g += amp * np.exp(1j * (k * (L1 + L2) + np.angle(env.person_rho_m)))
            strongest = np.maximum(strongest, amp / amp_d)
    return g, direct, strongest
