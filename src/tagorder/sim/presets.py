"""Named scenes mirroring the papers' setups, and :func:`scene_for` (a preset + overrides).

Each preset is a function ``(rng) -> dict`` of :class:`~tagorder.sim.scene.Scene` fields;
fields it leaves out keep the Scene defaults (MobiTagbot's robot: 20 books 1-6 cm apart,
1 m away, two antennas at 0.30 and 0.60 m, 16 channels, 5 cm/s, speed calibration).
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import numpy as np

from tagorder.sim.scene import Scene, rng_for

FIXED_CHANNEL_HZ = 922.375e6
"""The single channel of the STPP presets (STPP §4.1: "the 6th channel in the 920-926 MHz
band"; here the China plan's 922.375 MHz)."""


def _mobitagbot_low(rng: np.random.Generator) -> dict[str, Any]:
    """MobiTagbot, low multipath (MobiTagbot §6.3): 20 books 1-6 cm apart on a shelf 1 m
    from the path, robot at 5 cm/s with two antennas (0.30 and 0.60 m high, 16 channels
    920.625-924.375 MHz), speed drift with calibration (§5.2), open room."""
    return dict(environment="low")


def _mobitagbot_prevalent(rng: np.random.Generator) -> dict[str, Any]:
    """MobiTagbot, multipath prevalent (MobiTagbot §6.2): as ``mobitagbot-low`` but with a
    metal shelf back, a metal cabinet, 8-15 strong objects around and a person walking by."""
    return dict(environment="prevalent")


def _library_demo(rng: np.random.Generator) -> dict[str, Any]:
    """The demo: ``mobitagbot-prevalent`` with 3 misplaced books, each moved 2-10 places
    from its catalogue position (STPP §5.1's misplaced-book case on MobiTagbot's robot)."""
    return dict(environment="prevalent", n_misplaced=3)


def _stpp_library(rng: np.random.Generator) -> dict[str, Any]:
    """STPP's library case (STPP §5.1, §4.3 antenna-moving case): one antenna on a hand cart
    pushed past a shelf at ~0.3 m/s with its speed varying +-20% (odometry knows only the
    nominal speed; no calibration), 30 books 3-8 cm thick whose spines stand 0.2-0.4 m from
    the antenna at different depths, the antenna below the tags (STPP §4.2), one fixed
    channel."""
    return dict(
        environment="low", n_tags=30, spacing_min_m=0.03, spacing_max_m=0.08,
        shelf_distance_m=float(np.round(rng.uniform(0.2, 0.4), 3)), tag_y_jitter_m=0.01,
        tag_height_m=0.50, antenna_ports=(1,), antenna_offsets_m=((0.0, 0.0, 0.30),),
        antenna_boresights=((0.0, 1.0, 0.0),), frequencies_hz=(FIXED_CHANNEL_HZ,),
        speed_m_s=0.3, speed_variation=0.2, speed_variation_period_s=2.0,
        calibration=False, wobble_y_m=0.005, wobble_heading_rad=0.02,
    )


def _stpp_home(rng: np.random.Generator) -> dict[str, Any]:
    """STPP's home ground on MobiTagbot's robot: 20 books 8-12 cm apart (STPP Fig. 14:
    "accuracy remains high for tag-to-tag distances larger than 8 cm"), low multipath
    (STPP §4.3's white board; MobiTagbot §6.3's open room), the antenna moving
    continuously along the shelf 1 m away, two antennas at different heights (0.30 m below
    the tags, 0.60 m above them), 16 hopping channels 920.625-924.375 MHz. The robot moves
    at 5 cm/s with speed calibration (MobiTagbot §5.2); ``--set speed_m_s=0.3`` is STPP's
    cart speed (§4.3). What differs from ``stpp-library``: two antennas at two heights, a
    1 m range and a hopping reader."""
    return dict(environment="low", spacing_min_m=0.08, spacing_max_m=0.12)


def _stpp_home_pi(rng: np.random.Generator) -> dict[str, Any]:
    """``stpp-home`` read by a reader that reports θ + π on 30 % of reads: the π ambiguity
    of Impinj readers such as STPP's R420 (STPP §4.1), with a minority of reads flipped."""
    return dict(_stpp_home(rng), pi_ambiguity=True, pi_flip_prob=0.3)


def _stpp_conveyor(rng: np.random.Generator) -> dict[str, Any]:
    """STPP's tag-moving case (STPP §4.3, §5.2 baggage): 12 tags 10 cm apart on a belt moving
    at 0.3 m/s past one fixed antenna 0.3-0.5 m away and below the tags, one fixed channel.
    Written in the belt's frame (the antenna moves at +0.3 m/s along +x)."""
    return dict(
        environment="low", motion="conveyor", n_tags=12, spacing_min_m=0.10,
        spacing_max_m=0.10, shelf_distance_m=float(np.round(rng.uniform(0.3, 0.5), 3)),
        tag_y_jitter_m=0.005, tag_height_m=0.40, tag_height_jitter_m=0.01,
        antenna_ports=(1,), antenna_offsets_m=((0.0, 0.0, 0.25),),
        antenna_boresights=((0.0, 1.0, 0.0),), frequencies_hz=(FIXED_CHANNEL_HZ,),
        speed_m_s=0.3, speed_drift_range=(0.0, 0.0), calibration=False,
        wobble_y_m=0.001, wobble_heading_rad=0.0,
    )


def _tagoram_linear(rng: np.random.Generator) -> dict[str, Any]:
    """Tagoram's linear track (Tagoram §7.1, Fig. 7a): tags on a toy train at 0.176 m/s
    between two antennas on either side of the track, 0.67 m and 0.71 m from it, all at
    one height (2D: z is known), 16 hopping channels. Written in the track's frame (virtual
    antennas, Tagoram eq. 6)."""
    return dict(
        environment="low", motion="conveyor", n_tags=6, spacing_min_m=0.08,
        spacing_max_m=0.2, shelf_distance_m=0.67, tag_y_jitter_m=0.03, tag_height_m=0.25,
        tag_height_jitter_m=0.0, antenna_ports=(1, 2),
        antenna_offsets_m=((0.0, 0.0, 0.25), (0.0, 0.67 + 0.71, 0.25)),
        antenna_boresights=((0.0, 1.0, 0.0), (0.0, -1.0, 0.0)), back_reflection=0.0,
        speed_m_s=0.176, speed_drift_range=(0.0, 0.0), calibration=False,
        wobble_y_m=0.0, wobble_heading_rad=0.0, search_z_m=(0.25, 0.25),
        path_margin_m=0.8,
    )


def _tagoram_circular(rng: np.random.Generator) -> dict[str, Any]:
    """Tagoram's circular track (Tagoram §7.1 Fig. 7b, §7.2's four antennas): 6 tags on a
    track of 0.54 m diameter turning at 0.176 m/s, four antennas 1.2 m from its centre
    facing it, all at one height (2D), 16 hopping channels, two laps. Written in the
    track's (rotating) frame: the antennas circle the centre."""
    d = 1.2
    return dict(
        environment="low", motion="turntable", n_tags=6, spacing_min_m=0.1,
        spacing_max_m=0.25, track_radius_m=0.27, track_centre_m=(0.0, 1.0, 0.0),
        tag_y_jitter_m=0.0, tag_height_m=0.25, tag_height_jitter_m=0.0,
        antenna_ports=(1, 2, 3, 4),
        antenna_offsets_m=((0.0, -d, 0.25), (d, 0.0, 0.25), (0.0, d, 0.25), (-d, 0.0, 0.25)),
        antenna_boresights=((0.0, 1.0, 0.0), (-1.0, 0.0, 0.0), (0.0, -1.0, 0.0),
                            (1.0, 0.0, 0.0)),
        speed_m_s=0.176, speed_drift_range=(0.0, 0.0), calibration=False, n_laps=2.0,
        search_z_m=(0.25, 0.25), shelf_distance_m=1.0,
    )


def _tagoram_trackpoint(rng: np.random.Generator) -> dict[str, Any]:
    """A TrackPoint (Tagoram §8, Fig. 18c-d): three antennas across a 1.3 m belt at x = 0,
    two at the belt's sides 0.65 m from its centre line and one 0.8 m above it; 10 bags
    10-20 cm apart (peak hours) whose tags lie anywhere across the middle of the belt, at
    0.3 m/s, 16 channels; the bags start 2.2 m down the belt, outside the read zone (the
    overhead antenna reads to ~1.9 m), and the search region spans ±2 m. Written in the
    world frame (fixed antennas, tags moving: ``known_track=False``); track it with
    ``tagorder track --track linear --speed 0.3``."""
    return dict(
        environment="low", motion="conveyor", known_track=False, n_tags=10,
        spacing_min_m=0.10, spacing_max_m=0.20, shelf_distance_m=0.65, tag_y_jitter_m=0.08,
        tag_height_m=0.25, tag_height_jitter_m=0.0, antenna_ports=(1, 2, 3),
        antenna_offsets_m=((0.0, 0.0, 0.25), (0.0, 1.3, 0.25), (0.0, 0.65, 1.05)),
        antenna_boresights=((0.0, 1.0, 0.0), (0.0, -1.0, 0.0), (0.0, 0.0, -1.0)),
        back_reflection=0.0, speed_m_s=0.3, speed_drift_range=(0.0, 0.0),
        calibration=False, wobble_y_m=0.0, wobble_heading_rad=0.0,
        search_z_m=(0.25, 0.25), path_margin_m=2.2, track_reach_m=2.0,
    )


def _tagoram_unknown(rng: np.random.Generator) -> dict[str, Any]:
    """Tagoram's uncontrollable case (§7.2, Fig. 14): tags on a track the tracker is not
    told (here the 0.54 m circle at 0.176 m/s), four antennas at (±2 m, ±2 m) from its
    centre facing it, one channel (922.375 MHz: eq. 12 differences adjacent reads, which
    hopping would put on different channels), two laps, world frame (``known_track=False``);
    ``tagorder track --track unknown``."""
    d = 2.0
    offs = ((d, d, 0.25), (-d, d, 0.25), (-d, -d, 0.25), (d, -d, 0.25))
    s = 1 / np.sqrt(2)
    bores = ((-s, -s, 0.0), (s, -s, 0.0), (s, s, 0.0), (-s, s, 0.0))
    return dict(
        environment="low", motion="turntable", known_track=False, n_tags=3,
        spacing_min_m=0.3, spacing_max_m=0.5, track_radius_m=0.27,
        track_centre_m=(0.0, 1.0, 0.0), tag_y_jitter_m=0.0, tag_height_m=0.25,
        tag_height_jitter_m=0.0, antenna_ports=(1, 2, 3, 4), antenna_offsets_m=offs,
        antenna_boresights=bores, frequencies_hz=(FIXED_CHANNEL_HZ,), speed_m_s=0.176,
        speed_drift_range=(0.0, 0.0), calibration=False, n_laps=2.0,
        search_z_m=(0.25, 0.25), shelf_distance_m=1.0,
    )


def _aisle(rng: np.random.Generator) -> dict[str, Any]:
    """A library aisle: 2000 books on four shelf levels (0.25-1.30 m), 1-6 cm apart, 1 m
    from the path, the robot at 5 cm/s with two antennas (0.45 and 1.10 m), 16 channels,
    low multipath. A scale test (MobiTagbot §1's building-floor survey); n_tags up to
    10000 works (time and memory grow linearly)."""
    return dict(
        environment="low", n_tags=2000, shelf_levels_z_m=(0.25, 0.60, 0.95, 1.30),
        antenna_offsets_m=((0.0, 0.0, 0.45), (0.0, 0.0, 1.10)), view_dt_s=0.2,
        view_margin_db=6.0,
    )


_BUILDERS: dict[str, Callable[[np.random.Generator], dict[str, Any]]] = {
    "mobitagbot-low": _mobitagbot_low,
    "mobitagbot-prevalent": _mobitagbot_prevalent,
    "library-demo": _library_demo,
    "stpp-library": _stpp_library,
    "stpp-conveyor": _stpp_conveyor,
    "stpp-home": _stpp_home,
    "stpp-home-pi": _stpp_home_pi,
    "tagoram-linear": _tagoram_linear,
    "tagoram-circular": _tagoram_circular,
    "tagoram-trackpoint": _tagoram_trackpoint,
    "tagoram-unknown": _tagoram_unknown,
    "aisle": _aisle,
}

PRESETS: dict[str, str] = {
    "mobitagbot-low": "MobiTagbot §6.3: 20 books 1-6 cm apart at 1 m, robot with 2 antennas, "
                      "16 channels, 5 cm/s, low multipath",
    "mobitagbot-prevalent": "MobiTagbot §6.2: as mobitagbot-low in a cluttered room (metal "
                            "shelf back, cabinet, 8-15 objects, a person walking by)",
    "library-demo": "the demo: mobitagbot-prevalent with 3 books misplaced 2-10 places "
                    "(STPP §5.1)",
    "stpp-library": "STPP §5.1: hand cart past 30 books 3-8 cm thick at 0.2-0.4 m, one "
                    "antenna, one channel, speed +-20%",
    "stpp-conveyor": "STPP §4.3: 12 tags 10 cm apart on a belt at 0.3 m/s past one fixed "
                     "antenna 0.3-0.5 m away, one channel",
    "stpp-home": "STPP's home ground: 20 books 8-12 cm apart at 1 m, robot with 2 antennas "
                 "at 0.30/0.60 m moving continuously, 16 channels, low multipath",
    "stpp-home-pi": "stpp-home with 30 % of reads flipped by pi",
    "tagoram-linear": "Tagoram §7.1: tags on a linear track at 0.176 m/s between two "
                      "antennas, 2D, 16 channels",
    "tagoram-circular": "Tagoram §7.1-7.2: tags on a 0.54 m circular track, four antennas "
                        "around it, 2D, 16 channels",
    "tagoram-trackpoint": "Tagoram §8: a TrackPoint, 3 antennas across a 1.3 m belt, 10 bags "
                          "10-20 cm apart at 0.3 m/s, world frame",
    "tagoram-unknown": "Tagoram §7.2: tags on a track the tracker is not told, 4 antennas at "
                       "(+-2, +-2) m, one channel, world frame",
    "aisle": "scale test: 2000 books on 4 shelf levels along an aisle, 2 antennas, "
             "16 channels (n_tags up to 10000)",
}
"""Preset name -> short description (the builder's docstring has the details)."""


def preset_builder(name: str) -> Callable[[np.random.Generator], dict[str, Any]]:
    """The function that builds preset ``name`` (its docstring documents the preset)."""
    try:
        return _BUILDERS[name]
    except KeyError:
        raise ValueError(f"unknown preset {name!r}; presets: {sorted(_BUILDERS)}") from None


def scene_for(preset: str, seed: int = 0, **overrides: Any) -> Scene:
    """The scene of a preset, with overrides.

    Parameters
    ----------
    preset : str
        A key of :data:`PRESETS`.
    seed : int
        Seeds every random draw (preset choices, speed drift, layout, offsets, noise, ...).
    **overrides
        Scene field values (see :class:`~tagorder.sim.scene.Scene`), applied over the
        preset's. Changing ``environment`` also brings that environment's reflector values
        unless they are overridden too.

    Raises
    ------
    TypeError
        An override that is not a Scene field (the message names it and lists valid ones).
    ValueError
        An unknown preset, or an invalid value (the message names the field).
    """
    builder = preset_builder(preset)
    valid = [n for n in Scene.field_names() if n not in ("preset", "seed")]
    unknown = sorted(set(overrides) - set(valid))
    if unknown:
        raise TypeError(f"unknown scene override(s) {unknown} for preset {preset!r}; "
                        f"valid names: {', '.join(valid)}")
    fields = builder(rng_for(seed, "preset"))
    fields.update(overrides)
    return Scene(preset=preset, seed=int(seed), **fields)


# ---------------------------------------------------------------------------------------
# The AdaRF recordings' geometry (issue 9, item 3: a simulator as hard as the real rooms).
# Kept in its own block so that other presets can be added above without conflicts.

ADARF_CHANNELS_HZ = tuple((920.625 + 0.5 * k) * 1e6 for k in range(8))
"""The 8 channels of AdaRF's D2 test recordings (920.625-924.125 MHz, 0.5 MHz apart)."""


def _adarf_d2(rng: np.random.Generator) -> dict[str, Any]:
    """AdaRF's dataset 2 (the real recordings of ``tagorder import --format adarf``, see
    :mod:`tagorder.io.adarf`): one antenna stopping at 51 points 2 cm apart along a 1 m
    rail (boresight +y), 8 tags 8 cm apart on a line 0.45-0.85 m away at the antenna's
    height, 8 channels 920.625-924.125 MHz, an Impinj-like reader (phase noise 0.015 rad,
    at most 0.05 rad), exact positions (a rail: no drift, no wobble), in the ``matched``
    room (:mod:`tagorder.sim.room`). The recordings are 2-D, so the search region's z is
    the tags' height; its x and y are what ``tagorder import --format adarf`` writes for the
    recordings (the aperture +- 0.1 m, y from 0.3 to 1.2 m), so the methods know no more
    of the depth here than there."""
    h = 0.8
    distance = float(np.round(rng.uniform(0.45, 0.85), 3))
    margin = float(np.round(rng.uniform(0.20, 0.24), 3))
    return dict(
        environment="matched", n_tags=8, spacing_min_m=0.08, spacing_max_m=0.08,
        shelf_distance_m=distance, tag_y_jitter_m=0.002,
        tag_height_m=h, tag_height_jitter_m=0.0, shadowing=False,
        path_margin_m=margin, search_x_beyond_path_m=0.1, search_y_m=(0.3, 1.2),
        antenna_ports=(1,), antenna_offsets_m=((0.0, 0.0, h),),
        antenna_boresights=((0.0, 1.0, 0.0),), frequencies_hz=ADARF_CHANNELS_HZ,
        channel_dwell_s=0.1, motion="stop-and-go", stop_step_m=0.02, stop_dwell_s=0.8,
        speed_m_s=0.2, speed_drift_range=(0.0, 0.0), calibration=False, wobble_y_m=0.0,
        wobble_heading_rad=0.0, phase_noise_rad=0.015, phase_noise_max_rad=0.05,
        rssi_ref_dbm=-65.0, search_z_m=(h, h),
    )


_BUILDERS["adarf-d2"] = _adarf_d2
PRESETS["adarf-d2"] = ("AdaRF dataset 2 (real recordings' geometry): one antenna stopping "
                       "every 2 cm over 1 m, 8 tags 8 cm apart at 0.45-0.85 m, 8 channels, "
                       "Impinj-like noise, the matched room")
