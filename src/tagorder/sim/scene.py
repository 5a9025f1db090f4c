"""The physical scene a survey is simulated from: every parameter in one frozen dataclass.

A :class:`Scene` is plain data. Fields left ``None`` are *resolved* when the scene is built:
environment-specific fields take the values of ``ENVIRONMENTS[environment]``, and
``speed_drift`` / ``n_scatterers`` are drawn from the scene's seed. So a constructed scene
always holds concrete numbers, and :func:`tagorder.sim.simulate` is a pure function of it.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, fields
from typing import Any

import numpy as np

MHZ = 1e6

CHANNEL_PLANS: dict[str, tuple[float, ...]] = {
    # China 920.625-924.375 MHz, 16 channels 250 kHz apart (MobiTagbot §5.1, Tagoram §6).
    "china": tuple((920.625 + 0.25 * k) * MHZ for k in range(16)),
    # FCC part 15: 50 channels 902.75-927.25 MHz, 500 kHz apart.
    "fcc": tuple((902.75 + 0.5 * k) * MHZ for k in range(50)),
    # ETSI EN 302 208: the 4 high-power channels.
    "etsi": (865.7 * MHZ, 866.3 * MHZ, 866.9 * MHZ, 867.5 * MHZ),
}
"""Channel plans, name -> carrier frequencies in Hz (ascending)."""

ENVIRONMENT_FIELDS = (
    "floor_reflection", "back_reflection", "side_reflection", "rear_reflection",
    "n_scatterers_range", "scatterer_strength_m", "dynamic_multipath",
    "shelf_clutter_per_m", "shelf_reflectors_per_m", "shelf_reflector_rho_m",
    "shelf_reflector_min_distance_m", "tag_pattern_phase_rad", "tag_pattern_cycles",
    "tag_pattern_axis", "tag_pattern_growth", "tag_coupling_rho_m",
)

NO_SHELF_REFLECTORS: dict[str, Any] = dict(shelf_reflectors_per_m=0.0,
                                           shelf_reflector_rho_m=(0.0, 0.0),
                                           shelf_reflector_min_distance_m=0.1,
                                           tag_pattern_phase_rad=0.0,
                                           tag_pattern_cycles=(1.0, 2.0),
                                           tag_pattern_axis="sine", tag_pattern_growth=0.0,
                                           tag_coupling_rho_m=(0.0, 0.0))
"""The shelf reflectors, tag phase patterns and tag coupling switched off (all rooms but
``matched`` and ``coupled``)."""

MATCHED_SHELF_REFLECTORS: dict[str, Any] = dict(shelf_reflectors_per_m=15.0,
                                                shelf_reflector_rho_m=(0.02, 0.04),
                                                shelf_reflector_min_distance_m=0.1,
                                                tag_pattern_phase_rad=0.25,
                                                tag_pattern_cycles=(0.6, 1.4),
                                                tag_pattern_axis="tangent",
                                                tag_pattern_growth=12.0,
                                                tag_coupling_rho_m=(0.0, 0.0))
"""The shelf reflectors and tag phase patterns of the ``matched`` room. Session 8 refit it
to the real recordings' error *profile over the viewing angle* (``bench/results/
realism.md``, "The profile over the viewing angle"): there the error is small and slow at
broadside and grows toward |u| = 0.75, ~3x in rms and 3-4x in its change per 2 cm, which the
earlier room (reflectors of 0.04-0.08 m, a 0.6 rad pattern in the sine of the angle) did
not show. Earlier fits: ``tagorder.bench.realism.fit_room``, recorded in the same file."""

ENVIRONMENTS: dict[str, dict[str, Any]] = {
    # No reflections at all: the direct path only.
    "free": dict(floor_reflection=0.0, back_reflection=0.0, side_reflection=0.0,
                 rear_reflection=0.0, n_scatterers_range=(0, 0),
                 scatterer_strength_m=(0.0, 0.0), dynamic_multipath=False,
                 shelf_clutter_per_m=0.0, **NO_SHELF_REFLECTORS),
    # MobiTagbot §6.3 "relatively open space where only walls and tables generate a low
    # amount of multipath": a wooden floor, a wooden shelf back, weak walls, 0-2 weak
    # objects. Strongest reflection <= ~0.15 of the direct path.
    "low": dict(floor_reflection=0.22, back_reflection=0.10, side_reflection=0.25,
                rear_reflection=0.3, n_scatterers_range=(0, 2),
                scatterer_strength_m=(0.003, 0.010), dynamic_multipath=False,
                shelf_clutter_per_m=2.0, **NO_SHELF_REFLECTORS),
    # MobiTagbot §6.2 "multiple objects are placed around RFID tagged objects": a metal
    # shelf back (its coefficient includes the two passes through the books), a tiled
    # floor, a metal cabinet at the shelf's end, 8-15 strong objects near the shelf and
    # the reader, and a person walking by. Strongest reflection ~0.2-0.5 of the direct path.
    "prevalent": dict(floor_reflection=0.35, back_reflection=0.55, side_reflection=0.6,
                      rear_reflection=0.4, n_scatterers_range=(8, 15),
                      scatterer_strength_m=(0.02, 0.06), dynamic_multipath=True,
                      shelf_clutter_per_m=8.0, **NO_SHELF_REFLECTORS),
    # Heavier than MobiTagbot's room, for robustness checks: a strongly reflecting metal
    # back, a reflective floor and 20-30 strong objects (metal bookends, carts, cabinets).
    # Strongest reflection ~0.5-0.9 of the direct path.
    "cluttered": dict(floor_reflection=0.5, back_reflection=0.85, side_reflection=0.7,
                      rear_reflection=0.5, n_scatterers_range=(20, 30),
                      scatterer_strength_m=(0.05, 0.12), dynamic_multipath=True,
                      shelf_clutter_per_m=15.0, **NO_SHELF_REFLECTORS),
    # The room matched to the real AdaRF recordings (bench/results/realism.md; the fit is
    # tagorder.bench.realism.fit_room): MobiTagbot's low-multipath room plus strong
    # reflectors in the shelf around the tag row (book ends, uprights, the books' far
    # sides, the shelf back), which make each tag's phase error a smooth function of the
    # reader position of its own (tagorder.sim.room).
    "matched": dict(floor_reflection=0.22, back_reflection=0.10, side_reflection=0.25,
                    rear_reflection=0.3, n_scatterers_range=(0, 2),
                    scatterer_strength_m=(0.003, 0.010), dynamic_multipath=False,
                    shelf_clutter_per_m=2.0, **MATCHED_SHELF_REFLECTORS),
}
"""Multipath environments, name -> values of the environment-specific Scene fields."""

# The matched room with the tags coupled to their neighbours (tagorder.sim.room.
# tag_coupling): fitted by hand to real D3 train's exact order per spacing, 4-10 cm
# (bench/results/README.md, session 24).
ENVIRONMENTS["coupled"] = dict(ENVIRONMENTS["matched"], tag_coupling_rho_m=(0.01, 0.03))

MOTIONS = ("continuous", "stop-and-go", "still", "conveyor", "turntable")

STREAMS = {"scene": 1, "layout": 2, "motion": 3, "environment": 4, "offsets": 5,
           "hop": 6, "inventory": 7, "noise": 8, "pi": 9, "rssi": 10, "calibration": 11,
           "preset": 12, "tag-pattern": 13, "coupling": 14}
"""Independent random streams (so switching one effect off leaves the others' draws alone)."""


def rng_for(seed: int, stream: str) -> np.random.Generator:
    """The numpy Generator of one named stream of a seed."""
    return np.random.default_rng(np.random.SeedSequence([int(seed), STREAMS[stream]]))


Vec3 = tuple[float, float, float]


@dataclass(frozen=True)
class Scene:
    """Every physical parameter of a simulated survey (SI units: m, s, rad, Hz, dBm, dB).

    Build one with :func:`tagorder.sim.scene_for` (a preset plus overrides, whose names are
    these fields). Fields marked *resolved* may be left ``None`` and are filled when the
    scene is constructed (from ``environment`` or drawn from ``seed``).

    Frame (survey-format.md): x along the path, y from the path toward the shelf (the
    antennas look along +y), z up. The robot starts at x = 0, y = 0; the first tag is at
    ``x = path_margin_m``.

    Attributes
    ----------
    preset, seed : str, int
        Name of the preset the scene came from; the seed of every random draw.
    n_tags : int
        Tagged items (books) on the shelf, over all ``shelf_levels_z_m`` (or the number of
        tags on a belt / track).
    spacing_min_m, spacing_max_m : float
        Spacing between adjacent tags along x, drawn uniformly in this range.
    shelf_distance_m : float
        y of the shelf face (tag spines); for belts, the belt's distance from the antenna.
    tag_y_jitter_m : float
        Std of each tag's depth about ``shelf_distance_m`` (books pushed in unevenly).
    tag_height_m, tag_height_jitter_m : float
        Tag z, and the half-width of a uniform jitter about it.
    shelf_levels_z_m : tuple of float
        Heights of several shelf levels (aisle); empty = one level at ``tag_height_m``.
        Tags are shared evenly among levels; each level is its own catalogue shelf.
    path_margin_m : float
        The path runs past the whole shelf with this margin on each side.
    n_misplaced : int
        Books moved ``misplace_min_positions``-``misplace_max_positions`` places from their
        catalogue position (STPP §5.1).
    n_stray_tags : int
        Extra tags in the room (on a cart beyond the shelf ends), unknown to the catalogue
        and absent from the truth, as in real recordings.
    shadowing : bool
        Tags closer than ``shadow_distance_m`` couple (MobiTagbot §6.4.4): their forward power
        drops by up to ``shadow_loss_db``, their read probability is multiplied by down to
        ``shadow_read_factor`` and they get a per-channel phase error of std up to
        ``shadow_phase_std_rad``, all scaled by ``1 - d / shadow_distance_m``.
    antenna_ports, antenna_offsets_m, antenna_boresights : tuple
        Reader ports and, per port, the phase centre (body frame, m) and boresight (unit
        vector, body frame) as written to survey.json.
    phase_centre_error_m : float
        Std per axis of the difference between the true phase centre and the one written to
        survey.json (placement error), drawn once per port.
    tx_power_dbm, antenna_gain_dbi, tag_gain_dbi : float
        Link budget.
    beamwidth_deg, front_to_back_db : float
        Antenna pattern: power ``cos(theta)**n`` with ``n`` such that the half-power beam is
        ``beamwidth_deg`` wide, floored ``front_to_back_db`` below the peak.
    link_loss_db : float
        One-way losses: polarisation mismatch (circular antenna, linear tag), cable, tag
        detuning on a book.
    backscatter_loss_db : float
        Tag modulation loss on the reverse link.
    tag_sensitivity_dbm, reader_sensitivity_dbm : float
        A tag answers only if its forward power reaches ``tag_sensitivity_dbm``; the reader
        decodes only replies above ``reader_sensitivity_dbm``.
    read_miss_prob : float
        Probability a singleton reply is still lost (decoding error).
    channel_plan : str
        A key of :data:`CHANNEL_PLANS`.
    n_channels : int or None
        Use this many channels of the plan, evenly spread; None = all.
    frequencies_hz : tuple of float or None
        Explicit channel list (overrides the plan's list; ``n_channels`` then picks from it).
    channel_dwell_s : float
        Frequency hopping dwell per channel; the hop sequence is a fresh pseudo-random
        permutation of the channels each cycle.
    slot_success_s, slot_collision_s, slot_empty_s, round_overhead_s : float
        Gen2 slotted-ALOHA timing (frame size 2**Q ~ population in view).
    view_dt_s : float
        Time step at which the set of tags in view is evaluated.
    view_margin_db : float
        Tags whose direct-path forward power is more than this above the sensitivity are
        in view without evaluating multipath (a deeper fade needs the reflections to cancel
        ~70% of the direct field at 10 dB), those more than this below are not; the
        multipath channel decides in between. Lower is faster, less exact.
    phase_noise_rad : float
        Thermal phase noise std at strong signal (Tagoram §2: 0.1 rad).
    rssi_ref_dbm, phase_noise_max_rad : float
        Below ``rssi_ref_dbm`` the noise std grows as ``10**((rssi_ref - rssi) / 20)``, capped.
    pi_ambiguity : bool
        Each read reports theta + pi with probability ``pi_flip_prob`` (Impinj).
    pi_flip_prob : float
        Probability that a read is flipped by pi when ``pi_ambiguity`` is on (0.5 by
        default: θ and θ + π equally likely; 0.3 is a reader that flips a minority).
    tag_offsets, antenna_phase_offsets, channel_offsets : bool
        Unknown phase offsets, uniform on [0, 2pi): per tag (Tagoram's diversity term), per
        antenna port, per channel (the reader's frequency response).
    tag_channel_offset_std_rad : float
        Std of a per-tag-per-channel phase term (the tag's frequency response).
    phase_bits : int
        Phase quantisation (12 bits = 4096 levels like Impinj); 0 = none.
    rssi_noise_db, rssi_step_db : float
        RSSI noise std and quantisation step.
    environment : str
        A key of :data:`ENVIRONMENTS` ('free', 'low', 'prevalent').
    multipath : bool
        Master switch: False keeps the direct path only.
    floor_reflection : float, resolved
        Floor (z = 0) reflection magnitude (phase pi).
    back_reflection, back_gap_m : float
        Shelf back at ``y = shelf_distance_m + back_gap_m``, spanning the shelf.
    side_reflection, side_gap_m : float
        Side wall / cabinet perpendicular to x, ``side_gap_m`` past the path's end.
    rear_reflection, rear_wall_m : float
        Wall behind the path at ``y = -rear_wall_m``.
    n_scatterers : int, resolved
        Static point scatterers near the shelf and the reader; if None, drawn from
        ``n_scatterers_range`` per 2 m of path.
    n_scatterers_range : (int, int), resolved
    scatterer_strength_m : (float, float), resolved
        Range of the scatterers' effective scattering length rho = sqrt(RCS / 4pi), metres.
    dynamic_multipath : bool, resolved
        A person walks past during the survey (a moving point scatterer).
    shelf_clutter_per_m : float, resolved
        Small scatterers *inside the shelf among the tags* (spiral bindings, foil, metal
        bookends), per metre of shelf: each tag sees the few nearest strongly, so its
        multipath differs from its neighbours' (tag-specific errors, unlike the room's).
    shelf_clutter_rho_m : (float, float)
        Their scattering lengths, metres; kept at least 2 cm from every tag.
    shelf_reflectors_per_m : float, resolved
        Strong reflectors in the shelf around the tag row (book ends, uprights, the
        books' far sides), per metre of row (:mod:`tagorder.sim.room`): from the row's
        depth to ``shelf_reflector_depth_m`` behind it, ``shelf_reflector_margin_m``
        beyond its ends, +-0.1 m about its height, never nearer than
        ``shelf_reflector_min_distance_m`` to a tag, nor between the reader and the row.
    shelf_reflector_rho_m : (float, float), resolved
        Their scattering lengths (m, drawn uniformly; a random phase each).
    shelf_reflector_min_distance_m : float, resolved
    shelf_reflector_depth_m, shelf_reflector_margin_m : float
    tag_pattern_phase_rad : float, resolved
        RMS of each tag's own angle-dependent phase response (its antenna and what it is
        stuck on, :func:`tagorder.sim.room.tag_phase_pattern`), rad; 0 = none.
    tag_pattern_cycles : (float, float), resolved
        Range of its spatial frequencies, cycles per unit of ``tag_pattern_axis``.
    tag_pattern_axis : {'sine', 'tangent'}, resolved
        What the pattern is a function of: ``'sine'`` the sine of the angle between the
        reader's direction and the shelf normal (rooms before session 8), ``'tangent'``
        its tangent (the reader's offset along the rail over its distance: a pattern of
        even pace in reader travel at every angle).
    tag_pattern_growth : float, resolved
        The pattern's amplitude is ``tag_pattern_phase_rad * (1 + growth * u**2)`` (u the
        sine of the angle): 0 = flat.
    tag_coupling_rho_m : (float, float), resolved
        Coupling between neighbouring tags (:func:`tagorder.sim.room.tag_coupling`): each
        tag's coupling length is drawn uniformly in this range (m) and a pair couples
        with the geometric mean of its two; (0, 0) = none.
    tag_coupling_range_m : float
        Tags further apart than this (m) do not couple.
    tag_coupling_max : float
        The coupled field at a read (summed over the tag's neighbours) is never stronger
        than this times the direct path's (the point-scatterer law grows without bound as
        two tags touch).
    person_strength_m, person_y_m, person_z_m, person_speed_m_s : float
        The person's scattering length, lane (y), torso height and walking speed along +x.
    person_start_s : float or None
        When the person appears, 1 m before the start of the scene along x (s); None =
        drawn from the seed so that the walk falls within the survey.
    motion : str
        'continuous', 'stop-and-go' (robot), 'still' (nothing moves), 'conveyor' (tags on a
        belt past fixed antennas), 'turntable' (tags on a circular track).
    speed_m_s : float
        Commanded robot speed; belt speed; tangential speed on the track.
    speed_drift : float, resolved
        True speed = commanded * (1 + speed_drift) (floor friction, MobiTagbot §5.2); if None,
        drawn uniformly from ``speed_drift_range``.
    speed_variation, speed_variation_period_s : float
        Relative amplitude (max) and typical period of a smooth speed variation (hand cart).
    wobble_y_m, wobble_heading_rad, wobble_wavelength_m : float
        Lateral wobble and heading oscillation of the robot, as functions of the distance
        travelled (so they freeze during stops); for belts, the belt's lateral wobble.
    stop_step_m, stop_dwell_s : float
        Stop-and-go: move this far, then stand still this long.
    still_duration_s : float
        Duration of a 'still' survey.
    odometry_rate_hz : float
        Pose rows per second in poses.csv (odometry reports the *commanded* motion).
    calibration : bool
        Write ``speed_calibration`` (a run of ``calibration_duration_s`` at the commanded
        speed, its true distance measured with std ``calibration_error_m``).
    known_track : bool
        For moving tags: False writes one still pose row and ``motion.kind = 'tags-moving'``
        (Tagoram §5, unknown track).
    track_radius_m, track_centre_m : float, (x, y, z)
        Circular track (turntable); its centre is the robot base of the pose rows.
    n_laps : float
        Turntable survey duration in laps.
    track_reach_m : float
        Unknown-track conveyor (world frame): the search region spans the antennas' x
        ± this (where a tag can be when first read).
    search_z_m : (float, float) or None
        survey.json's search_region z; None = the tag band +-0.15 m.
    search_y_m : (float, float) or None
        survey.json's search_region y (a known track); None = ``shelf_distance_m`` +-0.2 m.
    search_x_margin_m : float
        The search region's x spans the shelf tags +- this (a known track).
    search_x_beyond_path_m : float or None
        If set, the search region's x spans the shelf tags +- (``path_margin_m`` + this):
        the reader's path +- this, what ``tagorder import --format adarf`` writes (a known
        track; overrides ``search_x_margin_m``).
    """

    preset: str = "custom"
    seed: int = 0
    # ------------------------------------------------------------------ tags
    n_tags: int = 20
    spacing_min_m: float = 0.01
    spacing_max_m: float = 0.06
    shelf_distance_m: float = 1.0
    tag_y_jitter_m: float = 0.003
    tag_height_m: float = 0.45
    tag_height_jitter_m: float = 0.02
    shelf_levels_z_m: tuple[float, ...] = ()
    path_margin_m: float = 0.5
    n_misplaced: int = 0
    misplace_min_positions: int = 2
    misplace_max_positions: int = 10
    n_stray_tags: int = 0
    shadowing: bool = True
    shadow_distance_m: float = 0.02
    shadow_loss_db: float = 3.0
    shadow_read_factor: float = 0.6
    shadow_phase_std_rad: float = 0.15
    # ------------------------------------------------------------------ reader, antennas
    antenna_ports: tuple[int, ...] = (1, 2)
    antenna_offsets_m: tuple[Vec3, ...] = ((0.0, 0.0, 0.30), (0.0, 0.0, 0.60))
    antenna_boresights: tuple[Vec3, ...] = ((0.0, 1.0, 0.0), (0.0, 1.0, 0.0))
    phase_centre_error_m: float = 0.0
    tx_power_dbm: float = 30.0
    antenna_gain_dbi: float = 9.0
    tag_gain_dbi: float = 2.0
    beamwidth_deg: float = 70.0
    front_to_back_db: float = 20.0
    link_loss_db: float = 11.0
    backscatter_loss_db: float = 10.0
    tag_sensitivity_dbm: float = -18.0
    reader_sensitivity_dbm: float = -84.0
    read_miss_prob: float = 0.02
    channel_plan: str = "china"
    n_channels: int | None = None
    frequencies_hz: tuple[float, ...] | None = None
    channel_dwell_s: float = 0.2
    slot_success_s: float = 1.6e-3
    slot_collision_s: float = 1.0e-3
    slot_empty_s: float = 0.3e-3
    round_overhead_s: float = 0.5e-3
    view_dt_s: float = 0.05
    view_margin_db: float = 10.0
    # ------------------------------------------------------------------ phase, RSSI
    phase_noise_rad: float = 0.1
    rssi_ref_dbm: float = -55.0
    phase_noise_max_rad: float = 0.6
    pi_ambiguity: bool = False
    pi_flip_prob: float = 0.5
    tag_offsets: bool = True
    antenna_phase_offsets: bool = True
    channel_offsets: bool = True
    tag_channel_offset_std_rad: float = 0.1
    phase_bits: int = 12
    rssi_noise_db: float = 0.5
    rssi_step_db: float = 0.5
    # ------------------------------------------------------------------ environment
    environment: str = "low"
    multipath: bool = True
    floor_reflection: float | None = None
    back_reflection: float | None = None
    back_gap_m: float = 0.25
    side_reflection: float | None = None
    side_gap_m: float = 0.3
    rear_reflection: float | None = None
    rear_wall_m: float = 1.5
    n_scatterers: int | None = None
    n_scatterers_range: tuple[int, int] | None = None
    scatterer_strength_m: tuple[float, float] | None = None
    dynamic_multipath: bool | None = None
    shelf_clutter_per_m: float | None = None
    shelf_clutter_rho_m: tuple[float, float] = (0.002, 0.006)
    shelf_reflectors_per_m: float | None = None
    shelf_reflector_rho_m: tuple[float, float] | None = None
    shelf_reflector_min_distance_m: float | None = None
    shelf_reflector_depth_m: float = 0.4
    shelf_reflector_margin_m: float = 0.4
    tag_pattern_phase_rad: float | None = None
    tag_pattern_cycles: tuple[float, float] | None = None
    tag_pattern_axis: str | None = None
    tag_pattern_growth: float | None = None
    tag_coupling_rho_m: tuple[float, float] | None = None
    tag_coupling_range_m: float = 0.25
    tag_coupling_max: float = 1.0
    person_strength_m: float = 0.3
    person_y_m: float = -0.4
    person_z_m: float = 1.0
    person_speed_m_s: float = 1.2
    person_start_s: float | None = None
    # ------------------------------------------------------------------ motion
    motion: str = "continuous"
    speed_m_s: float = 0.05
    speed_drift: float | None = None
    speed_drift_range: tuple[float, float] = (-0.05, 0.05)
    speed_variation: float = 0.0
    speed_variation_period_s: float = 4.0
    wobble_y_m: float = 0.002
    wobble_heading_rad: float = 0.005
    wobble_wavelength_m: float = 0.3
    stop_step_m: float = 0.02
    stop_dwell_s: float = 1.0
    still_duration_s: float = 10.0
    odometry_rate_hz: float = 20.0
    calibration: bool = True
    calibration_duration_s: float = 20.0
    calibration_error_m: float = 0.002
    known_track: bool = True
    track_radius_m: float = 0.27
    track_centre_m: Vec3 = (0.0, 1.0, 0.0)
    n_laps: float = 2.0
    track_reach_m: float = 1.6
    search_z_m: tuple[float, float] | None = None
    search_y_m: tuple[float, float] | None = None
    search_x_margin_m: float = 0.3
    search_x_beyond_path_m: float | None = None

    # ------------------------------------------------------------------ resolution
    def _check_types(self) -> None:
        """Each scalar field (``bool``, ``int``, ``float``, optionally None) holds a value
        of its type: ``TypeError`` naming the field, not a numpy error deep in the run (an
        ``int`` or ``float`` field takes no bool, an ``int`` field no float; a ``float``
        field takes an int)."""
        for f in fields(self):
            v = getattr(self, f.name)
            kind, _, rest = str(f.type).partition(" | ")
            if v is None and rest == "None":
                continue
            if kind == "bool":
                ok = isinstance(v, bool | np.bool_)
            elif kind == "int":
                ok = isinstance(v, int | np.integer) and not isinstance(v, bool | np.bool_)
            elif kind == "float":
                ok = (isinstance(v, int | float | np.integer | np.floating)
                      and not isinstance(v, bool | np.bool_))
            else:
                continue
            if not ok:
                raise TypeError(f"Scene.{f.name}={v!r}: expected {f.type}, "
                                f"got {type(v).__name__}")

    def __post_init__(self) -> None:
        self._check_types()  # before anything below uses a field (and again, resolved)
        if self.environment not in ENVIRONMENTS:
            raise ValueError(f"environment={self.environment!r}: expected one of "
                             f"{sorted(ENVIRONMENTS)}")
        env = ENVIRONMENTS[self.environment]
        for name in ENVIRONMENT_FIELDS:
            if getattr(self, name) is None:
                object.__setattr__(self, name, env[name])
        rng = rng_for(self.seed, "scene")
        if self.speed_drift is None:
            lo, hi = self.speed_drift_range
            object.__setattr__(self, "speed_drift", float(rng.uniform(lo, hi)))
        if self.n_scatterers is None:
            lo, hi = self.n_scatterers_range
            per_2m = rng.integers(lo, hi + 1)
            object.__setattr__(self, "n_scatterers",
                               int(round(per_2m * max(1.0, self.path_length_m / 2.0))))
        # tuples, not lists, so the scene stays hashable and comparable
        for name in ("shelf_levels_z_m", "antenna_ports", "speed_drift_range",
                     "track_centre_m", "n_scatterers_range", "scatterer_strength_m",
                     "shelf_clutter_rho_m", "shelf_reflector_rho_m", "tag_pattern_cycles",
                     "tag_coupling_rho_m"):
            object.__setattr__(self, name, tuple(getattr(self, name)))
        object.__setattr__(self, "antenna_offsets_m",
                           tuple(tuple(float(v) for v in o) for o in self.antenna_offsets_m))
        object.__setattr__(self, "antenna_boresights",
                           tuple(tuple(float(v) for v in o) for o in self.antenna_boresights))
        if self.search_z_m is not None:
            object.__setattr__(self, "search_z_m", tuple(float(v) for v in self.search_z_m))
        if self.search_y_m is not None:
            object.__setattr__(self, "search_y_m", tuple(float(v) for v in self.search_y_m))
        if self.frequencies_hz is not None:
            object.__setattr__(self, "frequencies_hz",
                               tuple(float(f) for f in self.frequencies_hz))
        self._validate()

    def _validate(self) -> None:
        def bad(name: str, why: str) -> ValueError:
            return ValueError(f"Scene.{name}={getattr(self, name)!r}: {why}")

        self._check_types()

        if self.channel_plan not in CHANNEL_PLANS:
            raise bad("channel_plan", f"expected one of {sorted(CHANNEL_PLANS)}")
        if self.motion not in MOTIONS:
            raise bad("motion", f"expected one of {list(MOTIONS)}")
        if self.n_tags < 1:
            raise bad("n_tags", "need at least one tag")
        if not 0 < self.spacing_min_m <= self.spacing_max_m:
            raise bad("spacing_min_m", f"need 0 < spacing_min_m <= spacing_max_m "
                      f"({self.spacing_max_m})")
        if self.shelf_distance_m <= 0:
            raise bad("shelf_distance_m", "must be positive (the shelf is on the +y side)")
        if self.speed_m_s <= 0:
            raise bad("speed_m_s", "must be positive")
        n_ports = len(self.antenna_ports)
        if n_ports == 0 or len(set(self.antenna_ports)) != n_ports:
            raise bad("antenna_ports", "need one or more distinct ports")
        if len(self.antenna_offsets_m) != n_ports or len(self.antenna_boresights) != n_ports:
            raise bad("antenna_offsets_m", f"need one offset and one boresight per port "
                      f"({n_ports} ports)")
        for b in self.antenna_boresights:
            if len(b) != 3 or math.hypot(*b) < 1e-9:
                raise bad("antenna_boresights", "each must be a non-zero 3-vector")
        if not 0 < self.beamwidth_deg < 180:
            raise bad("beamwidth_deg", "must be in (0, 180)")
        if self.n_channels is not None and not 1 <= self.n_channels <= len(self.plan_hz):
            raise bad("n_channels", f"must be in [1, {len(self.plan_hz)}]")
        if self.frequencies_hz is not None and len(self.frequencies_hz) == 0:
            raise bad("frequencies_hz", "must not be empty")
        if not 0 <= self.misplace_min_positions <= self.misplace_max_positions:
            raise bad("misplace_min_positions", "need 0 <= min <= max")
        per_level = self.n_tags // max(1, len(self.shelf_levels_z_m))
        if self.n_misplaced < 0 or (self.n_misplaced > 0
                                    and self.n_misplaced * 3 > per_level):
            raise bad("n_misplaced", f"must be in [0, {per_level // 3}] for {per_level} "
                      f"tags per level")
        if self.n_misplaced > 0 and per_level < self.misplace_min_positions + 2:
            raise bad("n_misplaced", "too few tags per level to move a book "
                      f"{self.misplace_min_positions} positions")
        if self.phase_noise_rad < 0 or self.phase_noise_max_rad < self.phase_noise_rad:
            raise bad("phase_noise_rad", "need 0 <= phase_noise_rad <= phase_noise_max_rad")
        if self.phase_bits < 0:
            raise bad("phase_bits", "must be >= 0 (0 = no quantisation)")
        if self.channel_dwell_s <= 0 or self.view_dt_s <= 0:
            raise bad("channel_dwell_s", "dwell and view_dt_s must be positive")
        if self.motion == "stop-and-go" and (self.stop_step_m <= 0 or self.stop_dwell_s < 0):
            raise bad("stop_step_m", "need stop_step_m > 0 and stop_dwell_s >= 0")
        if self.speed_drift <= -1:
            raise bad("speed_drift", "must be > -1")
        if not 0 <= self.speed_variation < 1:
            raise bad("speed_variation", "must be in [0, 1)")
        if not 0 <= self.read_miss_prob < 1:
            raise bad("read_miss_prob", "must be in [0, 1)")
        if not self.tag_pattern_phase_rad >= 0:
            raise bad("tag_pattern_phase_rad", "must be >= 0")
        if not (len(self.tag_pattern_cycles) == 2
                and 0 <= self.tag_pattern_cycles[0] <= self.tag_pattern_cycles[1]):
            raise bad("tag_pattern_cycles", "expected (low, high) with 0 <= low <= high")
        if not (math.isfinite(self.search_x_margin_m) and self.search_x_margin_m >= 0):
            raise bad("search_x_margin_m", "must be finite and >= 0")
        if self.search_x_beyond_path_m is not None and not (
                math.isfinite(self.search_x_beyond_path_m) and self.search_x_beyond_path_m >= 0):
            raise bad("search_x_beyond_path_m", "must be finite and >= 0")
        if self.tag_pattern_axis not in ("sine", "tangent"):
            raise bad("tag_pattern_axis", "expected 'sine' or 'tangent'")
        if not self.tag_pattern_growth >= 0:
            raise bad("tag_pattern_growth", "must be >= 0")
        if not (len(self.tag_coupling_rho_m) == 2
                and 0 <= self.tag_coupling_rho_m[0] <= self.tag_coupling_rho_m[1]
                and math.isfinite(self.tag_coupling_rho_m[1])):
            raise bad("tag_coupling_rho_m", "expected (low, high) with 0 <= low <= high")
        if not (math.isfinite(self.tag_coupling_range_m) and self.tag_coupling_range_m >= 0):
            raise bad("tag_coupling_range_m", "must be finite and >= 0")
        if not (math.isfinite(self.tag_coupling_max) and self.tag_coupling_max >= 0):
            raise bad("tag_coupling_max", "must be finite and >= 0")
        if self.search_y_m is not None and not (len(self.search_y_m) == 2
                                                and self.search_y_m[0] <= self.search_y_m[1]):
            raise bad("search_y_m", "expected (low, high) with low <= high")
        if not 0 <= self.pi_flip_prob <= 1:
            raise bad("pi_flip_prob", "must be in [0, 1]")
        if self.n_stray_tags < 0:
            raise bad("n_stray_tags", "must be >= 0")

    # ------------------------------------------------------------------ derived
    @property
    def plan_hz(self) -> tuple[float, ...]:
        """The channel list channels are picked from (``frequencies_hz`` or the plan)."""
        if self.search_z_m is not None:
            object.__setattr__(self, "search_z_m", tuple(float(v) for v in self.search_z_m))
        if self.frequencies_hz is not None:
            return self.frequencies_hz
        return CHANNEL_PLANS[self.channel_plan]

    def channels(self) -> tuple[np.ndarray, np.ndarray]:
        """The channels in use.

        Returns
        -------
        freq_hz : ndarray, shape (n_ch,)
            Carrier frequencies, ascending.
        index : ndarray, shape (n_ch,), int
            The reader's 1-based channel index of each (its place in the channel plan when
            the frequency belongs to it, else its place in ``frequencies_hz``).
        """
        pool = np.asarray(sorted(self.plan_hz), dtype=np.float64)
        if self.n_channels is not None and self.n_channels < len(pool):
            n = self.n_channels
            pick = np.floor((np.arange(n) + 0.5) * len(pool) / n).astype(int)
            pool = pool[pick]
        plan = np.asarray(CHANNEL_PLANS[self.channel_plan])
        index = np.empty(len(pool), dtype=np.int64)
        for i, f in enumerate(pool):
            hit = np.flatnonzero(np.abs(plan - f) < 1.0)
            index[i] = hit[0] + 1 if len(hit) else i + 1
        return pool, index

    @property
    def levels_z_m(self) -> tuple[float, ...]:
        """Heights of the shelf levels (one level at ``tag_height_m`` by default)."""
        return self.shelf_levels_z_m or (self.tag_height_m,)

    @property
    def shelf_length_m(self) -> float:
        """Expected length of one level's row of tags (mean spacing x gaps)."""
        per_level = math.ceil(self.n_tags / len(self.levels_z_m))
        return 0.5 * (self.spacing_min_m + self.spacing_max_m) * max(per_level - 1, 0)

    @property
    def path_length_m(self) -> float:
        """Expected length of the (commanded) path."""
        return self.shelf_length_m + 2 * self.path_margin_m

    @classmethod
    def field_names(cls) -> list[str]:
        """Names of every field (the valid override names)."""
        return [f.name for f in fields(cls)]
