"""Physical invariants of the simulator: phase vs distance and frequency, noise, ALOHA,
odometry bias, multipath, pi ambiguity, beam, coupling."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest

from tagorder import C_M_S
from tagorder.model.geometry import antenna_positions, calibrated_poses, interpolate_poses
from tagorder.sim import run, scene_for
from tagorder.sim.propagation import one_way_channel

TWO_PI = 2 * np.pi
LSB = TWO_PI / 4096

CLEAN = dict(environment="free", phase_noise_rad=0.0, tag_offsets=False,
             antenna_phase_offsets=False, channel_offsets=False,
             tag_channel_offset_std_rad=0.0, shadowing=False, wobble_y_m=0.0,
             wobble_heading_rad=0.0, speed_drift=0.0, speed_variation=0.0,
             calibration_error_m=0.0)
"""No multipath, noise, offsets or wobble: phase = 4 pi f d / c mod 2pi exactly."""


def wrap(x: np.ndarray) -> np.ndarray:
    return np.angle(np.exp(1j * x))


def circ_std(x: np.ndarray) -> float:
    r = np.abs(np.mean(np.exp(1j * x)))
    return float(np.sqrt(-2 * np.log(r)))


@pytest.mark.parametrize(("preset", "kw"), [
    ("mobitagbot-low", {}),
    ("mobitagbot-low", {"motion": "stop-and-go"}),
    ("mobitagbot-low", {"speed_drift": 0.04}),   # calibrated: odometry x scale recovers it
    ("stpp-conveyor", {}),
    ("tagoram-linear", {}),
    ("tagoram-circular", {}),
])
def test_phase_is_round_trip_distance_in_the_bundle_frame(preset: str, kw: dict) -> None:
    """From the bundle alone (poses, calibration, antenna offsets, truth) the phase is
    4 pi f d / c: the survey frame, the belt frame and the rotating frame are right."""
    b = run(scene_for(preset, 2, **{**CLEAN, **kw})).bundle
    r = b.reads
    A = antenna_positions(b.poses, b.survey, r.time_s, r.antenna)
    pos = b.truth.position_of()
    T = np.array([pos[e] for e in r.epc])
    pred = 4 * np.pi * r.frequency_hz * np.linalg.norm(T - A, axis=1) / C_M_S
    assert np.max(np.abs(wrap(r.phase_rad - pred))) <= LSB


def test_phase_grows_with_distance() -> None:
    sim = run(scene_for("mobitagbot-low", 1, **CLEAN, n_tags=1, n_channels=1))
    r = sim.bundle.reads
    dphase = wrap(np.diff(r.phase_rad))
    dd = np.diff(sim.distance_m)
    big = np.abs(dd) > 1e-3
    expected = 4 * np.pi * r.frequency_hz[1:] * dd / C_M_S
    assert np.all(np.sign(dphase[big]) == np.sign(dd[big]))
    assert np.max(np.abs(dphase - expected)) < 2 * LSB


def test_channel_slope_with_known_offsets() -> None:
    """With every offset on but known (no multipath, no noise), phase minus offsets is
    4 pi f d / c; at a still pose, phase differences between channels (offsets removed)
    are 4 pi df d / c."""
    kw = dict(environment="free", phase_noise_rad=0.0, motion="still", shadowing=False,
              n_tags=3, spacing_min_m=0.05, spacing_max_m=0.05)
    sim = run(scene_for("mobitagbot-low", 4, **kw))
    r = sim.bundle.reads
    assert np.all(sim.tag_offset_rad != 0) and np.all(sim.channel_offset_rad != 0)
    resid = wrap(r.phase_rad - sim.offsets_rad() - 4 * np.pi * r.frequency_hz
                 * sim.distance_m / C_M_S)
    assert np.max(np.abs(resid)) <= LSB
    for tag in range(3):
        m = (sim.tag_index == tag) & (sim.port_index == 0)
        ch = sim.channel_index[m]
        corrected = r.phase_rad[m] - sim.offsets_rad()[m]
        lo, hi = ch == ch.min(), ch == ch.max()
        df = sim.freq_hz[ch.max()] - sim.freq_hz[ch.min()]
        d = sim.distance_m[m][0]
        measured = wrap(np.angle(np.mean(np.exp(1j * corrected[hi])))
                        - np.angle(np.mean(np.exp(1j * corrected[lo]))))
        assert abs(measured - 4 * np.pi * df * d / C_M_S) < 2 * LSB


def test_no_offset_is_zero_by_default() -> None:
    sc = scene_for("mobitagbot-low", 0)
    assert sc.tag_offsets and sc.antenna_phase_offsets and sc.channel_offsets
    assert sc.tag_channel_offset_std_rad > 0 and sc.phase_noise_rad > 0
    assert sc.phase_bits == 12 and not sc.pi_ambiguity


def test_thermal_noise_statistics_at_a_still_pose() -> None:
    sim = run(scene_for("mobitagbot-low", 5, environment="free", motion="still",
                        still_duration_s=20.0, n_tags=4, shadowing=False))
    r = sim.bundle.reads
    assert np.all(r.rssi_dbm > sim.scene.rssi_ref_dbm)  # strong signal: sigma = 0.1
    key = (sim.tag_index * 2 + sim.port_index) * 16 + sim.channel_index
    stds = [circ_std(r.phase_rad[key == k]) for k in np.unique(key)
            if np.sum(key == k) >= 20]
    assert len(stds) > 50
    assert abs(np.median(stds) - 0.1) < 0.012
    # the noise grows at low RSSI
    weak = run(scene_for("mobitagbot-low", 5, environment="free", motion="still",
                         still_duration_s=5.0, n_tags=4, shadowing=False,
                         rssi_ref_dbm=-30.0))
    assert np.std(weak.noise_rad) > 2 * np.std(sim.noise_rad)
    assert np.max(np.abs(weak.noise_rad)) < 6 * weak.scene.phase_noise_max_rad


def test_quantisation_of_phase_and_rssi() -> None:
    r = run(scene_for("mobitagbot-low", 0)).bundle.reads
    q = r.phase_rad / LSB
    assert np.allclose(q, np.round(q), atol=1e-6)
    assert np.allclose(r.rssi_dbm * 2, np.round(r.rssi_dbm * 2))


def test_pi_ambiguity_toggle() -> None:
    a = run(scene_for("mobitagbot-low", 6))
    b = run(scene_for("mobitagbot-low", 6, pi_ambiguity=True))
    assert not a.pi_flip.any()
    assert np.array_equal(a.bundle.reads.time_s, b.bundle.reads.time_s)
    diff = np.abs(wrap(b.bundle.reads.phase_rad - a.bundle.reads.phase_rad))
    flipped = diff > np.pi / 2
    assert np.all(np.abs(diff[flipped] - np.pi) <= LSB)
    assert np.all(diff[~flipped] <= LSB)
    assert 0.45 < flipped.mean() < 0.55
    assert np.array_equal(flipped, b.pi_flip)


def test_more_tags_fewer_reads_each() -> None:
    kw = dict(environment="free", motion="still", still_duration_s=10.0, shadowing=False,
              spacing_min_m=0.03, spacing_max_m=0.03)
    few = run(scene_for("mobitagbot-low", 1, n_tags=5, **kw))
    many = run(scene_for("mobitagbot-low", 1, n_tags=40, **kw))
    assert len(np.unique(many.tag_index)) == 40  # all in view
    per_few = few.reads_per_tag().mean()
    per_many = many.reads_per_tag().mean()
    assert per_few > 5 * per_many
    for sim in (few, many):  # the reader's total rate stays 300-600 reads/s
        rate = len(sim.bundle.reads) / sim.duration_s
        assert 250 < rate < 600, rate


def test_odometry_reports_commanded_motion_and_calibration_recovers_truth() -> None:
    drift = 0.04
    sim = run(scene_for("mobitagbot-low", 3, speed_drift=drift))
    b = sim.bundle
    r = b.reads
    odo_x = interpolate_poses(b.poses, r.time_s)[:, 0]
    true_x = sim.antenna_survey_m[:, 0]
    assert np.allclose(np.diff(b.poses.x_m) / np.diff(b.poses.time_s), 0.05)
    moving = odo_x > 0.2
    ratio = true_x[moving] / odo_x[moving]
    assert np.allclose(ratio, 1 + drift, atol=2e-4)
    cal = b.survey.speed_calibration
    # measured over 1 m with 2 mm error: scale within ~0.6% (3 sigma)
    assert cal is not None and abs(cal.scale - (1 + drift)) < 0.006
    cal_x = interpolate_poses(calibrated_poses(b.poses, b.survey), r.time_s)[:, 0]
    err = np.abs(cal_x - true_x)
    assert np.median(err) < 0.006 and err.max() < 0.015
    assert np.abs(odo_x - true_x).max() > 0.05  # uncorrected, the bias is centimetres
    nocal = run(scene_for("mobitagbot-low", 3, speed_drift=drift, calibration=False))
    assert nocal.bundle.survey.speed_calibration is None


def test_wobble_is_millimetres() -> None:
    sim = run(scene_for("mobitagbot-low", 3))
    y = sim.antenna_world_m[:, 1]
    assert 0.0005 < np.abs(y).max() < 0.005


def test_stop_and_go_reads_during_stops_and_moves() -> None:
    sim = run(scene_for("mobitagbot-low", 2, motion="stop-and-go", n_tags=5))
    b = sim.bundle
    x = interpolate_poses(b.poses, b.reads.time_s)[:, 0]
    x_later = interpolate_poses(b.poses, b.reads.time_s + 0.01)[:, 0]
    stopped = np.isclose(x, x_later)
    assert 0.3 < stopped.mean() < 0.95
    steps = np.unique(np.round(b.poses.x_m, 6))
    assert np.allclose(np.diff(steps)[:5], 0.02, atol=1e-9) or len(steps) > 10


def _rms_pair(seed: int) -> tuple[float, float, float, float]:
    low = run(scene_for("mobitagbot-low", seed))
    prev = run(scene_for("mobitagbot-prevalent", seed))
    return (low.multipath_phase_rms_rad(), prev.multipath_phase_rms_rad(),
            float(np.median(low.strongest_reflection)),
            float(np.median(prev.strongest_reflection)))


def test_prevalent_multipath_raises_phase_error_clearly() -> None:
    vals = np.array([_rms_pair(seed) for seed in range(3)])
    low, prev, s_low, s_prev = vals.T
    assert np.all(prev > 2.5 * low), vals
    assert np.all(low > 0.02)  # low is not free space
    assert np.all(s_low <= 0.15) and np.all((s_prev >= 0.2) & (s_prev <= 0.5)), vals


def test_multipath_switch_and_free_space() -> None:
    for kw in ({"multipath": False, "environment": "prevalent"}, {"environment": "free"}):
        sim = run(scene_for("mobitagbot-low", 0, **kw))
        assert sim.multipath_phase_rms_rad() < 1e-9
        assert np.all(sim.strongest_reflection == 0)


def test_dynamic_multipath_only_while_the_person_passes() -> None:
    sim = run(scene_for("mobitagbot-prevalent", 1, person_start_s=5.0))
    env = sim.environment
    t0, t1 = env.person_t_s
    assert t0 == 5.0 and t1 > t0
    still_env = replace(env, person_start_m=None)
    r = sim.bundle.reads
    args = (sim.antenna_world_m, sim.kinematics.antenna_world(
        r.time_s, sim.port_index)[1], sim.tag_world_m, r.frequency_hz, r.time_s)
    g_with, _, _ = one_way_channel(*args, env)
    g_without, _, _ = one_way_channel(*args, still_env)
    changed = np.abs(g_with - g_without) > 1e-12
    during = (r.time_s >= t0) & (r.time_s <= t1)
    assert changed[during].mean() > 0.99 and not changed[~during].any()


def test_beam_and_range_limit_which_tags_answer() -> None:
    # facing away from the shelf, only the -20 dB back lobe remains: out of range
    away = run(scene_for("mobitagbot-low", 0, environment="free",
                         antenna_boresights=((0.0, -1.0, 0.0), (0.0, -1.0, 0.0))))
    assert len(away.bundle.reads) == 0 or len(np.unique(away.tag_index)) < 3
    # a long shelf: a tag is read only while the antenna is within the beam of it
    sim = run(scene_for("mobitagbot-low", 0, n_tags=60, spacing_min_m=0.05,
                        spacing_max_m=0.05, environment="free"))
    dx = sim.antenna_world_m[:, 0] - sim.tag_world_m[:, 0]
    assert np.abs(dx).max() < 2.0
    assert np.abs(dx).max() > 0.5


def test_close_tags_shadow_each_other() -> None:
    kw = dict(environment="free", motion="still", still_duration_s=10.0, n_tags=10,
              spacing_min_m=0.006, spacing_max_m=0.008, tag_height_jitter_m=0.0,
              tag_y_jitter_m=0.0)
    on = run(scene_for("mobitagbot-low", 2, **kw))
    off = run(scene_for("mobitagbot-low", 2, shadowing=False, **kw))
    assert np.all(on.layout.coupling > 0.5) and np.all(off.layout.coupling == 0)
    assert on.reads_per_tag().sum() < 0.85 * off.reads_per_tag().sum()
    assert np.median(on.bundle.reads.rssi_dbm) < np.median(off.bundle.reads.rssi_dbm) - 2
