"""The simulator driven live: reads of a scene from where the robot *truly* is, a slice of
time at a time, for the reader emulator.

:func:`tagorder.sim.run` simulates a whole survey from a scripted motion. Here the motion
comes from outside (the robot emulator's true position, or a scripted path), so the same
physics is applied per slice ``[t0, t1)``: the scene's layout, reflectors and unknown
offsets are drawn once from the seed exactly as :func:`tagorder.sim.engine.run` draws
them (same named random streams), then each slice runs the simulator's own tags-in-view
grid and ALOHA inventory (:mod:`tagorder.sim.inventory`) and its phase/RSSI model
(:mod:`tagorder.sim.engine`'s formula, restated in :meth:`LiveScene._signal`) along the
given trajectory.
"""

from __future__ import annotations

import threading
from dataclasses import dataclass, field

import numpy as np

from tagorder.model import Catalog, Truth
from tagorder.sim.engine import TWO_PI
from tagorder.sim.inventory import (
    channel_at,
    hop_sequence,
    link_gain_db,
    reach_x_m,
    run_inventory,
    view_grid,
)
from tagorder.sim.layout import build_layout
from tagorder.sim.motion import Kinematics, build_kinematics
from tagorder.sim.propagation import build_environment, one_way_channel
from tagorder.sim.scene import CHANNEL_PLANS, Scene, rng_for


class MotionTrack:
    """The robot base's true displacement along +x over (emulated) time, thread-safe.

    The robot emulator appends samples (with the true speed from then on); the reader
    emulator interpolates, and past the last sample extrapolates at that speed (the
    robot keeps moving between two of the emulator's ticks).
    """

    def __init__(self) -> None:
        self._lock = threading.Lock()
        self._t: list[float] = [0.0]
        self._s: list[float] = [0.0]
        self._v = 0.0

    def append(self, t_s: float, s_m: float, v_m_s: float = 0.0) -> None:
        """Add a sample: at ``t_s`` the base is at ``s_m`` moving at ``v_m_s``."""
        with self._lock:
            if t_s > self._t[-1]:
                self._t.append(float(t_s))
                self._s.append(float(s_m))
            self._v = float(v_m_s)

    def at(self, t_s: np.ndarray) -> np.ndarray:
        """True displacement (m) at emulated times ``t_s``."""
        with self._lock:
            tt, ss, v = np.asarray(self._t), np.asarray(self._s), self._v
        t = np.asarray(t_s, dtype=np.float64)
        return np.interp(t, tt, ss) + v * np.maximum(t - tt[-1], 0.0)

    @property
    def last_time_s(self) -> float:
        with self._lock:
            return self._t[-1]


class ScriptedTrack(MotionTrack):
    """A scripted path: continuous motion at ``speed_m_s`` from t = 0 (``emulate-reader``
    without a robot)."""

    def __init__(self, speed_m_s: float, length_m: float) -> None:
        super().__init__()
        self.append(length_m / speed_m_s, length_m)


@dataclass(frozen=True, eq=False)
class _SliceKinematics(Kinematics):
    """The scene's kinematics with the true path taken from a track, time shifted so that
    the slice starts at 0 (what :func:`view_grid` and :func:`run_inventory` expect)."""

    track: MotionTrack = field(default=None)  # type: ignore[assignment]
    t0_s: float = 0.0

    def true_s(self, t: np.ndarray) -> np.ndarray:  # noqa: D102
        return self.track.at(np.asarray(t, dtype=np.float64) + self.t0_s)


@dataclass
class LiveReads:
    """Reads of one slice (absolute emulated times), one entry per read.

    ``tag`` indexes :attr:`LiveScene.epc`; ``port`` is the antenna port number;
    ``channel`` the 0-based index into :attr:`LiveScene.freq_hz`.
    """

    time_s: np.ndarray
    tag: np.ndarray
    port: np.ndarray
    channel: np.ndarray
    phase_rad: np.ndarray
    rssi_dbm: np.ndarray
    doppler_hz: np.ndarray

    def __len__(self) -> int:
        return len(self.time_s)


class LiveScene:
    """A scene whose reads are produced slice by slice along an external trajectory.

    Parameters
    ----------
    scene : Scene
        From :func:`tagorder.sim.scene_for`; must be a robot motion along +x.
    """

    def __init__(self, scene: Scene) -> None:
        if scene.motion not in ("continuous", "stop-and-go"):
            raise ValueError(f"the emulator drives a robot along a shelf; preset motion "
                             f"{scene.motion!r} is not supported")
        self.scene = scene
        seed = scene.seed
        self.layout = build_layout(scene, rng_for(seed, "layout"))
        shelf_xyz = self.layout.xyz_m[self.layout.shelf_tags]
        self.kin = build_kinematics(scene, shelf_xyz, rng_for(seed, "motion"))
        self.env = build_environment(scene, self.kin, shelf_xyz, rng_for(seed, "environment"))
        self.freq_hz, self.channel_number = scene.channels()
        n_ch, n_p, n_t = len(self.freq_hz), len(scene.antenna_ports), len(self.layout)
        rng_off = rng_for(seed, "offsets")
        self.tag_off = rng_off.uniform(0, TWO_PI, n_t) * scene.tag_offsets
        self.ant_off = rng_off.uniform(0, TWO_PI, n_p) * scene.antenna_phase_offsets
        self.ch_off = rng_off.uniform(0, TWO_PI, n_ch) * scene.channel_offsets
        tc = rng_off.normal(0.0, 1.0, (n_t, n_ch)) * scene.tag_channel_offset_std_rad
        tc += (rng_off.normal(0.0, 1.0, (n_t, n_ch))
               * (scene.shadow_phase_std_rad * self.layout.coupling)[:, None])
        self.tc_off = tc
        self._rng_hop = rng_for(seed, "hop")
        self._seq = np.zeros(0, dtype=np.int64)
        self._rng_inv = rng_for(seed, "inventory")
        self._rng_noise = rng_for(seed, "noise")
        self._rng_pi = rng_for(seed, "pi")
        self._rng_rssi = rng_for(seed, "rssi")
        self.read_prob = (1.0 - scene.read_miss_prob) * (
            1.0 - (1.0 - scene.shadow_read_factor) * self.layout.coupling)
        self.epc = np.asarray(self.layout.epc)
        self._reach_m = reach_x_m(scene, self.kin, self.env, self.layout.xyz_m, self.freq_hz)
        self.ports = np.asarray(scene.antenna_ports, dtype=np.int64)

    # ------------------------------------------------------------------ facts
    @property
    def path_length_m(self) -> float:
        """The scene's commanded path length (m)."""
        return float(self.kin.path_length_m)

    @property
    def speed_drift(self) -> float:
        """True / commanded speed − 1 of the scene (the floor's slip)."""
        return float(self.scene.speed_drift)

    def hop_table_hz(self) -> np.ndarray:
        """The channel plan the reader advertises, in the plan's order (Hz)."""
        return np.asarray(CHANNEL_PLANS[self.scene.channel_plan], dtype=np.float64)

    def truth(self) -> Truth:
        """The shelf tags' true positions and order (as :func:`tagorder.sim.run` writes
        them to truth.json)."""
        lay = self.layout
        shelf = lay.shelf_tags
        xyz = lay.xyz_m[shelf]
        order = np.lexsort((xyz[:, 0],))
        rank = np.empty(len(shelf), dtype=np.int64)
        rank[order] = np.arange(len(shelf))
        return Truth(epc=lay.epc[shelf], xyz_m=xyz.copy(), rank=rank,
                     misplaced=[str(e) for e in lay.epc[shelf][lay.misplaced[shelf]]])

    def catalog(self) -> Catalog:
        """The shelf's catalogue (as :func:`tagorder.sim.run` writes catalog.csv)."""
        lay = self.layout
        shelf = lay.shelf_tags
        cat = shelf[np.lexsort((lay.position[shelf], lay.level[shelf]))]
        return Catalog(epc=lay.epc[cat], shelf=lay.shelf[cat],
                       position=lay.position[cat].astype(np.int64), label=lay.label[cat])

    # ------------------------------------------------------------------ reads
    def _hops(self, n_dwell: int) -> np.ndarray:
        while len(self._seq) < n_dwell:
            more = hop_sequence(len(self.freq_hz), self.scene.channel_dwell_s,
                                64 * self.scene.channel_dwell_s * len(self.freq_hz),
                                self._rng_hop)
            self._seq = np.concatenate([self._seq, more])
        return self._seq

    def reads(self, t0_s: float, t1_s: float, track: MotionTrack,
              ports: np.ndarray | None = None) -> LiveReads:
        """Reads during ``[t0_s, t1_s)`` with the robot on ``track``.

        Parameters
        ----------
        t0_s, t1_s : float
            Emulated seconds since the reader started inventorying. Slices should be
            contiguous; ``t0_s`` is rounded down to a channel dwell boundary internally so
            that the hop sequence stays aligned.
        ports : ndarray of int, optional
            The antenna ports the ROSpec enables (default all).
        """
        sc = self.scene
        dwell = sc.channel_dwell_s
        empty = LiveReads(*(np.zeros(0, dtype=d) for d in
                            (float, np.int64, np.int64, np.int64, float, float, float)))
        if t1_s <= t0_s:
            return empty
        k0 = int(np.floor(t0_s / dwell + 1e-9))
        base = k0 * dwell
        seq = self._hops(int(np.ceil(t1_s / dwell)) + 4)[k0:]
        kin = _SliceKinematics(**{f: getattr(self.kin, f) for f in (
            "scene", "path_length_m", "offsets_true_m", "boresights", "origin_x_m", "_var",
            "_wobble_phase")}, duration_s=float(t1_s - base), track=track, t0_s=base)
        view = view_grid(sc, kin, self.env, self.layout.xyz_m, self.layout.coupling,
                         self.freq_hz, seq, reach_m=self._reach_m)
        t, tag, k = run_inventory(sc, view, kin.duration_s, self.read_prob, self._rng_inv)
        keep = t >= (t0_s - base)
        if ports is not None:
            keep &= np.isin(self.ports[k], ports)
        order = np.argsort(t[keep], kind="stable")
        t, tag, k = t[keep][order], tag[keep][order], k[keep][order]
        if len(t) == 0:
            return empty
        ch = channel_at(t, seq, dwell)
        phase, rssi, doppler, ok = self._signal(kin, t, tag, k, ch)
        return LiveReads(time_s=t[ok] + base, tag=tag[ok], port=self.ports[k[ok]],
                         channel=ch[ok], phase_rad=phase[ok], rssi_dbm=rssi[ok],
                         doppler_hz=doppler[ok])

    def _signal(self, kin: Kinematics, t: np.ndarray, tag: np.ndarray, k: np.ndarray,
                ch: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """Phase, RSSI and Doppler of reads: :func:`tagorder.sim.engine.run`'s model
        (its module docstring) with the same offsets, noise law, π flips, 12-bit phase
        quantisation and RSSI steps; Doppler from the radial velocity,
        ``f_D = -2 f v_r / c``, by a 1 ms finite difference. Returns also the mask of
        reads above the reader's sensitivity."""
        sc = self.scene
        f = self.freq_hz[ch]
        A, bore = kin.antenna_world(t, k)
        T = self.layout.xyz_m[tag]
        g, _, _ = one_way_channel(A, bore, T, f, t + kin.t0_s, self.env)
        gain = link_gain_db(sc)
        rssi_true = (sc.tx_power_dbm + 2 * gain + 40 * np.log10(np.abs(g) + 1e-30)
                     - sc.backscatter_loss_db - 2 * sc.shadow_loss_db * self.layout.coupling[tag])
        rssi = rssi_true + self._rng_rssi.normal(0.0, sc.rssi_noise_db, len(t))
        if sc.rssi_step_db > 0:
            rssi = np.round(rssi / sc.rssi_step_db) * sc.rssi_step_db
        sigma = np.minimum(sc.phase_noise_rad * 10 ** (
            np.maximum(sc.rssi_ref_dbm - rssi_true, 0.0) / 20), sc.phase_noise_max_rad)
        noise = self._rng_noise.normal(0.0, 1.0, len(t)) * sigma
        flip = (self._rng_pi.random(len(t)) < 0.5) & sc.pi_ambiguity
        chan_phase = np.mod(2 * np.angle(g), TWO_PI)
        phase = (chan_phase + self.tag_off[tag] + self.ant_off[k] + self.ch_off[ch]
                 + self.tc_off[tag, ch] + noise)
        phase = np.mod(phase + np.pi * flip, TWO_PI)
        if sc.phase_bits > 0:
            levels = 1 << sc.phase_bits
            phase = np.mod(np.round(phase / TWO_PI * levels), levels) * (TWO_PI / levels)
        phase[phase >= TWO_PI] = 0.0
        A2, _ = kin.antenna_world(t + 1e-3, k)
        v_r = (np.linalg.norm(T - A2, axis=1) - np.linalg.norm(T - A, axis=1)) / 1e-3
        doppler = -2.0 * f * v_r / 299_792_458.0
        return phase, rssi, doppler, rssi >= sc.reader_sensitivity_dbm
