"""The simulation itself: scene -> reads -> bundle, with the hidden truth kept alongside.

Reported phase of a read (survey-format.md, Tagoram §2)::

    phase = ( angle(g**2) + phi_tag + phi_antenna + phi_channel(f) + phi_tag_channel(f)
              + phi_coupling(f) + noise [+ pi] ) mod 2 pi,   quantised to 2**phase_bits

where ``g`` is the one-way channel (:mod:`tagorder.sim.propagation`), so that with no
multipath ``phase = 4 pi d f / c + offsets``, growing with the distance ``d``.
RSSI = Tx + 2 (G_ant + G_tag - losses) + 20 log10 |g**2| - backscatter loss
(+ noise, quantised).
"""

from __future__ import annotations

import time
from dataclasses import dataclass

import numpy as np

from tagorder import C_M_S
from tagorder.model import (
    Antenna,
    Bundle,
    Catalog,
    Reads,
    SearchRegion,
    Survey,
    Truth,
)
from tagorder.sim.inventory import (
    channel_at,
    hop_sequence,
    link_gain_db,
    run_inventory,
    view_grid,
)
from tagorder.sim.layout import Layout, build_layout
from tagorder.sim.motion import Kinematics, build_kinematics
from tagorder.sim.propagation import Environment, build_environment, one_way_channel
from tagorder.sim.room import tag_coupling, tag_phase_pattern
from tagorder.sim.scene import Scene, rng_for

TWO_PI = 2 * np.pi


def _wrap(x: np.ndarray) -> np.ndarray:
    """Wrap to (-pi, pi]."""
    return np.angle(np.exp(1j * x))


@dataclass(frozen=True, eq=False)
class Simulation:
    """A simulated survey: the bundle, and the hidden truth behind every read.

    Per-read arrays have shape (n_reads,) (or (n_reads, 3)) and follow the rows of
    ``bundle.reads`` (sorted by time).

    Attributes
    ----------
    scene : Scene
    bundle : Bundle
        What a localizer sees (plus truth.json).
    layout : Layout
        Every tag (rows = ``tag_index`` values), strays included.
    environment : Environment
        The reflectors (world frame).
    kinematics : Kinematics
        The true motion (``antenna_world``, ``tags_world``, ``duration_s``, ...).
    freq_hz : ndarray, shape (n_ch,)
        Channels in use; ``channel_index`` points into it.
    tag_index, port_index, channel_index : ndarray, shape (n_reads,), int
        The tag (row of ``layout``), antenna (index into ``scene.antenna_ports``) and
        channel of each read.
    antenna_world_m, tag_world_m : ndarray, shape (n_reads, 3)
        True positions at the read, world frame.
    antenna_survey_m : ndarray, shape (n_reads, 3)
        True antenna position in the survey frame (where the tags stand still).
    distance_m : ndarray, shape (n_reads,)
        True direct-path distance.
    channel_phase_rad : ndarray, shape (n_reads,)
        ``angle(g**2)``: the noiseless, offset-free phase with multipath, in [0, 2pi).
    direct_phase_rad : ndarray, shape (n_reads,)
        ``4 pi f d / c mod 2pi``: what the direct path alone would give.
    strongest_reflection : ndarray, shape (n_reads,)
        Largest reflected one-way amplitude relative to the direct path's.
    noise_rad : ndarray, shape (n_reads,)
        Thermal noise added (before quantisation).
    pi_flip : ndarray, shape (n_reads,), bool
        Reads reported as theta + pi.
    tag_offset_rad : ndarray, shape (n_tags,)
    antenna_offset_rad : ndarray, shape (n_ports,)
    channel_offset_rad : ndarray, shape (n_ch,)
    tag_channel_offset_rad : ndarray, shape (n_tags, n_ch)
        Per-tag-per-channel term, coupling (shadowing) term included.
    generation_s : float
        Wall time of the simulation.
    """

    scene: Scene
    bundle: Bundle
    layout: Layout
    environment: Environment
    kinematics: Kinematics
    freq_hz: np.ndarray
    tag_index: np.ndarray
    port_index: np.ndarray
    channel_index: np.ndarray
    antenna_world_m: np.ndarray
    antenna_survey_m: np.ndarray
    tag_world_m: np.ndarray
    distance_m: np.ndarray
    channel_phase_rad: np.ndarray
    direct_phase_rad: np.ndarray
    strongest_reflection: np.ndarray
    noise_rad: np.ndarray
    pi_flip: np.ndarray
    tag_offset_rad: np.ndarray
    antenna_offset_rad: np.ndarray
    channel_offset_rad: np.ndarray
    tag_channel_offset_rad: np.ndarray
    generation_s: float

    @property
    def duration_s(self) -> float:
        return self.kinematics.duration_s

    def truth_xyz(self, epc: str, time_s: np.ndarray) -> np.ndarray:
        """The true world-frame position of tag ``epc`` at ``time_s`` (n,), shape (n, 3)
        (its trajectory for moving tags; survey frame = world frame for robots)."""
        idx = np.flatnonzero(self.layout.epc == epc)
        if len(idx) == 0:
            raise KeyError(f"no tag {epc!r} in this simulation")
        t = np.atleast_1d(np.asarray(time_s, dtype=np.float64))
        x0 = np.broadcast_to(self.layout.xyz_m[idx[0]], (len(t), 3))
        return self.kinematics.tags_world(t, x0)

    def offsets_rad(self) -> np.ndarray:
        """The sum of the unknown offsets of each read, shape (n_reads,)."""
        return (self.tag_offset_rad[self.tag_index]
                + self.antenna_offset_rad[self.port_index]
                + self.channel_offset_rad[self.channel_index]
                + self.tag_channel_offset_rad[self.tag_index, self.channel_index])

    def _group_rms(self, err: np.ndarray) -> float:
        if len(err) == 0:
            return float("nan")
        n_p, n_c = len(self.antenna_offset_rad), len(self.freq_hz)
        key = (self.tag_index * n_p + self.port_index) * n_c + self.channel_index
        _, inv = np.unique(key, return_inverse=True)
        z = (np.bincount(inv, np.cos(err)) + 1j * np.bincount(inv, np.sin(err)))
        resid = _wrap(err - np.angle(z)[inv])
        return float(np.sqrt(np.mean(resid**2)))

    def multipath_phase_rms_rad(self) -> float:
        """RMS deviation of the multipath phase ``angle(g**2)`` from the direct-path phase
        ``4 pi f d / c``, after removing a constant per (tag, antenna, channel): the phase
        error multipath alone causes (rad)."""
        return self._group_rms(self.channel_phase_rad - self.direct_phase_rad)

    def phase_error_rms_rad(self) -> float:
        """As :meth:`multipath_phase_rms_rad` but from the *reported* phases (offsets
        removed; noise and quantisation included; pi flips removed when known)."""
        ph = self.bundle.reads.phase_rad - np.pi * self.pi_flip - self.offsets_rad()
        return self._group_rms(ph - self.direct_phase_rad)

    def reads_per_tag(self) -> np.ndarray:
        """Reads of each layout tag, shape (n_tags,)."""
        return np.bincount(self.tag_index, minlength=len(self.layout))


def run(scene: Scene) -> Simulation:
    """Simulate ``scene``.

    A pure function of the scene: every random draw comes from ``scene.seed``, one
    independent stream per effect (layout, motion, environment, offsets, hopping,
    inventory, noise, pi flips, RSSI), so switching one effect leaves the others' draws
    alone.

    Parameters
    ----------
    scene : Scene
        From :func:`tagorder.sim.scene_for` (or built directly).

    Returns
    -------
    Simulation
        ``.bundle`` is what ``tagorder.io.write_bundle`` writes; the other attributes are
        the hidden truth behind each read.
    """
    t_start = time.perf_counter()
    seed = scene.seed
    layout = build_layout(scene, rng_for(seed, "layout"))
    shelf_xyz = layout.xyz_m[layout.shelf_tags]
    kin = build_kinematics(scene, shelf_xyz, rng_for(seed, "motion"))
    env = build_environment(scene, kin, shelf_xyz, rng_for(seed, "environment"))
    freq_hz, chan_number = scene.channels()
    n_ch, n_p, n_t = len(freq_hz), len(scene.antenna_ports), len(layout)
    seq = hop_sequence(n_ch, scene.channel_dwell_s, kin.duration_s, rng_for(seed, "hop"))

    # ---- who is read when
    view = view_grid(scene, kin, env, layout.xyz_m, layout.coupling, freq_hz, seq)
    read_prob = (1.0 - scene.read_miss_prob) * (
        1.0 - (1.0 - scene.shadow_read_factor) * layout.coupling)
    t, tag, k = run_inventory(scene, view, kin.duration_s, read_prob,
                              rng_for(seed, "inventory"))
    order = np.argsort(t, kind="stable")
    t, tag, k = t[order], tag[order], k[order]
    ch = channel_at(t, seq, scene.channel_dwell_s)
    f = freq_hz[ch]

    # ---- the signal at each read
    A, bore = kin.antenna_world(t, k)
    T = kin.tags_world(t, layout.xyz_m[tag])
    g, direct, strongest = one_way_channel(A, bore, T, f, t, env)
    if scene.tag_coupling_rho_m[1] > 0:
        g = g + tag_coupling(scene, A, bore, T, f, t, tag, kin, layout.xyz_m, env, direct,
                             rng_for(seed, "coupling"))
    d = np.linalg.norm(T - A, axis=1)

    rng_off = rng_for(seed, "offsets")
    tag_off = rng_off.uniform(0, TWO_PI, n_t) * scene.tag_offsets
    ant_off = rng_off.uniform(0, TWO_PI, n_p) * scene.antenna_phase_offsets
    ch_off = rng_off.uniform(0, TWO_PI, n_ch) * scene.channel_offsets
    tc_off = rng_off.normal(0.0, 1.0, (n_t, n_ch)) * scene.tag_channel_offset_std_rad
    tc_off += (rng_off.normal(0.0, 1.0, (n_t, n_ch))
               * (scene.shadow_phase_std_rad * layout.coupling)[:, None])

    gain = link_gain_db(scene)
    rssi_true = (scene.tx_power_dbm + 2 * gain + 40 * np.log10(np.abs(g) + 1e-30)
                 - scene.backscatter_loss_db - 2 * scene.shadow_loss_db * layout.coupling[tag])
    rng_rssi = rng_for(seed, "rssi")
    rssi = rssi_true + rng_rssi.normal(0.0, scene.rssi_noise_db, len(t))
    if scene.rssi_step_db > 0:
        rssi = np.round(rssi / scene.rssi_step_db) * scene.rssi_step_db
    sigma = np.minimum(scene.phase_noise_rad * 10 ** (
        np.maximum(scene.rssi_ref_dbm - rssi_true, 0.0) / 20), scene.phase_noise_max_rad)
    noise = rng_for(seed, "noise").normal(0.0, 1.0, len(t)) * sigma
    flip = rng_for(seed, "pi").random(len(t)) < scene.pi_flip_prob
    flip &= scene.pi_ambiguity
    chan_phase = np.mod(2 * np.angle(g), TWO_PI)
    phase = chan_phase + tag_off[tag] + ant_off[k] + ch_off[ch] + tc_off[tag, ch] + noise
    if scene.tag_pattern_phase_rad > 0:
        phase += tag_phase_pattern(scene, A - T, tag, n_t, rng_for(seed, "tag-pattern"))
    phase = np.mod(phase + np.pi * flip, TWO_PI)
    if scene.phase_bits > 0:
        levels = 1 << scene.phase_bits
        phase = np.mod(np.round(phase / TWO_PI * levels), levels) * (TWO_PI / levels)
    phase[phase >= TWO_PI] = 0.0  # np.mod(-1e-17, 2pi) == 2pi

    keep = rssi >= scene.reader_sensitivity_dbm
    sel = np.flatnonzero(keep)
    ports = np.asarray(scene.antenna_ports, dtype=np.int64)
    reads = Reads.from_columns(
        time_s=np.round(t[sel], 6), epc=layout.epc[tag[sel]], antenna=ports[k[sel]],
        frequency_hz=f[sel], phase_rad=phase[sel], rssi_dbm=rssi[sel],
        channel=chan_number[ch[sel]], sort=False)

    bundle = _bundle(scene, layout, kin, reads, freq_hz)
    sim = Simulation(
        scene=scene, bundle=bundle, layout=layout, environment=env, kinematics=kin,
        freq_hz=freq_hz, tag_index=tag[sel], port_index=k[sel], channel_index=ch[sel],
        antenna_world_m=A[sel], antenna_survey_m=kin.antenna_survey(t[sel], k[sel]),
        tag_world_m=T[sel], distance_m=d[sel], channel_phase_rad=chan_phase[sel],
        direct_phase_rad=np.mod(4 * np.pi * f[sel] * d[sel] / C_M_S, TWO_PI),
        strongest_reflection=strongest[sel], noise_rad=noise[sel], pi_flip=flip[sel],
        tag_offset_rad=tag_off, antenna_offset_rad=ant_off, channel_offset_rad=ch_off,
        tag_channel_offset_rad=tc_off, generation_s=0.0)
    elapsed = time.perf_counter() - t_start
    object.__setattr__(sim, "generation_s", elapsed)
    bundle.notes.extend(_notes(sim))
    return sim


def _bundle(scene: Scene, layout: Layout, kin: Kinematics, reads: Reads,
            freq_hz: np.ndarray) -> Bundle:
    antennas = {
        int(p): Antenna(offset_m=np.asarray(o, dtype=np.float64),
                        boresight=np.asarray(b, dtype=np.float64) / np.linalg.norm(b))
        for p, o, b in zip(scene.antenna_ports, scene.antenna_offsets_m,
                           scene.antenna_boresights, strict=True)
    }
    shelf = layout.shelf_tags
    xyz = layout.xyz_m[shelf]
    levels = np.asarray(scene.levels_z_m)
    z_rng = scene.search_z_m or (float(levels.min() - 0.15), float(levels.max() + 0.15))
    if scene.motion == "turntable":
        c = scene.track_centre_m
        r = scene.track_radius_m + 0.1
        region = SearchRegion(x_m=(c[0] - r, c[0] + r), y_m=(c[1] - r, c[1] + r),
                              z_m=tuple(z_rng))
        shelf_y = None
    elif not scene.known_track:
        # world frame, tags moving past fixed antennas: where a tag can be when first
        # read (the antennas' x span +- reach), across the belt as for the belt frame
        ax = np.asarray(scene.antenna_offsets_m)[:, 0]
        region = SearchRegion(
            x_m=(float(ax.min() - scene.track_reach_m), float(ax.max() + scene.track_reach_m)),
            y_m=(scene.shelf_distance_m - 0.2, scene.shelf_distance_m + 0.2), z_m=tuple(z_rng))
        shelf_y = None
    else:
        xm = (scene.search_x_margin_m if scene.search_x_beyond_path_m is None
              else scene.path_margin_m + scene.search_x_beyond_path_m)
        region = SearchRegion(
            x_m=(float(xyz[:, 0].min() - xm), float(xyz[:, 0].max() + xm)),
            y_m=scene.search_y_m or (scene.shelf_distance_m - 0.2,
                                     scene.shelf_distance_m + 0.2),
            z_m=tuple(z_rng))
        shelf_y = scene.shelf_distance_m
    region = SearchRegion(*(tuple(round(float(v), 3) for v in r) for r in
                            (region.x_m, region.y_m, region.z_m)))
    survey = Survey(
        antennas=antennas,
        frequencies_hz=np.asarray(freq_hz, dtype=np.float64),
        speed_calibration=kin.speed_calibration(rng_for(scene.seed, "calibration")),
        search_region=region,
        shelf_y_m=shelf_y,
        extra={"motion": kin.motion_extra(),
               "generator": {"name": "tagorder.sim", "preset": scene.preset,
                             "seed": int(scene.seed)}},
    )
    order = np.lexsort((xyz[:, 0],))
    rank = np.empty(len(shelf), dtype=np.int64)
    rank[order] = np.arange(len(shelf))
    truth = Truth(epc=layout.epc[shelf], xyz_m=xyz.copy(), rank=rank,
                  misplaced=[str(e) for e in layout.epc[shelf][layout.misplaced[shelf]]])
    catalog = None
    if scene.motion != "turntable":
        cat = shelf[np.lexsort((layout.position[shelf], layout.level[shelf]))]
        catalog = Catalog(epc=layout.epc[cat], shelf=layout.shelf[cat],
                          position=layout.position[cat].astype(np.int64),
                          label=layout.label[cat])
    return Bundle(survey=survey, reads=reads, poses=kin.odometry(), catalog=catalog,
                  truth=truth)


def _notes(sim: Simulation) -> list[str]:
    sc = sim.scene
    rpt = sim.reads_per_tag()[sim.layout.shelf_tags]
    n = len(sim.bundle.reads)
    return [
        f"simulated: preset {sc.preset!r}, seed {sc.seed}, environment {sc.environment!r}, "
        f"motion {sc.motion!r}, {len(sim.freq_hz)} channels, {len(sc.antenna_ports)} "
        f"antennas",
        f"simulated: {n} reads in {sim.duration_s:.1f} s ({n / max(sim.duration_s, 1e-9):.0f}"
        f"/s), reads per tag median {np.median(rpt):.0f} (min {rpt.min()}, max {rpt.max()})",
        f"simulated: true speed / commanded = {1 + sc.speed_drift:.4f}",
        f"simulated: {sim.environment.describe()}; multipath phase error "
        f"{sim.multipath_phase_rms_rad():.3f} rad RMS, strongest reflection median "
        f"{np.median(sim.strongest_reflection) if n else float('nan'):.2f} of the direct path",
        f"simulated in {sim.generation_s:.2f} s",
    ]
