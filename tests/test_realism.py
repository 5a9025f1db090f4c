"""Realism statistics (tagorder.bench.realism) and the matched room (tagorder.sim.room)."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest
from typer.testing import CliRunner

from tagorder import sim
from tagorder.bench.realism import curve_stats, pooled_stats, residual_curves
from tagorder.cli import app

SMALL = dict(n_tags=4, frequencies_hz=sim.presets.ADARF_CHANNELS_HZ[::2])
"""A small adarf-d2 scene: 4 tags (0.68 m of rail, 35 stops), 4 channels."""


@pytest.fixture(scope="module")
def free_sims():
    """No multipath at all: the residual at the true position is noise only."""
    return [sim.run(sim.scene_for("adarf-d2", s, environment="free", **SMALL))
            for s in range(2)]


def _with_phase(simulation, extra_rad: np.ndarray):
    """The bundle of ``simulation`` with ``extra_rad`` (per read) added to its phases."""
    b = simulation.bundle
    ph = np.mod(b.reads.phase_rad + extra_rad, 2 * np.pi)
    return replace(b, reads=replace(b.reads, phase_rad=ph))


def test_free_space_residual_is_noise_level(free_sims):
    st = pooled_stats([s.bundle for s in free_sims])
    # phase noise 0.015 rad (RSSI above the reference: no extra noise), 12-bit steps
    assert 0.008 < st.spread_rad < 0.03
    # location means of ~5+ reads: the residual is at most the noise, far below multipath
    assert st.residual_rad < 0.03
    assert st.step_rad < 0.03
    assert st.tags == 8


def test_injected_smooth_error_is_measured(free_sims):
    """A known error added to the reads is measured back: its rms, its step per 2 cm, and
    the correlations (same curve in reader position for all tags -> adjacent 1; a curve of
    the position relative to the tag -> shifted 1)."""
    s = free_sims[0]
    x = s.antenna_survey_m[:, 0]
    amp, period = 0.8, 0.5
    absolute = amp * np.sin(2 * np.pi * x / period)
    st = curve_stats(residual_curves(_with_phase(s, absolute)))
    # rms of a sine over ~1.4 periods (offset removed) ~ amp / sqrt(2)
    assert np.median(st["residual"]) == pytest.approx(amp / np.sqrt(2), rel=0.15)
    step = amp * 2 * np.pi * 0.02 / period / np.sqrt(2)
    assert np.median(st["step"]) == pytest.approx(step, rel=0.15)
    assert np.mean(st["corr_adjacent"]) > 0.95
    # relative to each tag: tag i's curve equals tag i+1's shifted by the spacing
    tag_x = s.layout.xyz_m[s.tag_index, 0]
    relative = amp * np.sin(2 * np.pi * (x - tag_x) / period)
    st2 = curve_stats(residual_curves(_with_phase(s, relative)))
    assert np.mean(st2["corr_shifted"]) > 0.95
    # two sines a phase 2 pi s / P apart correlate cos(2 pi s / P) (s = 8 cm)
    assert np.mean(st2["corr_adjacent"]) == pytest.approx(np.cos(2 * np.pi * 0.08 / period),
                                                           abs=0.1)


def test_matched_room_is_in_the_measured_band():
    """The matched room gives what the real recordings show (issue 9): a residual of
    0.6-1.0 rad rms at the true position that changes only ~0.1-0.25 rad per 2 cm, a tiny
    within-location spread, weakly correlated neighbours."""
    st = pooled_stats([sim.simulate("adarf-d2", seed=s) for s in range(3)])
    assert st.spread_rad < 0.03
    assert 0.6 < st.residual_rad < 1.0
    assert 0.10 < st.step_rad < 0.25
    assert st.step_rad < 0.35 * st.residual_rad  # smooth, not noise
    assert -0.2 < st.corr_adjacent < 0.6


def test_tag_pattern_alone_is_smooth_and_tag_specific():
    """No multipath, only each tag's own angle-dependent phase response: a smooth error
    of about its rms at the true position."""
    st = pooled_stats([sim.simulate("adarf-d2", seed=s, environment="free",
                                    tag_pattern_phase_rad=0.5, **SMALL) for s in range(2)])
    assert 0.2 < st.residual_rad < 0.6
    assert 0.05 < st.step_rad / st.residual_rad < 0.35


def test_matched_terms_are_off_elsewhere():
    """Only the matched room has shelf reflectors and tag patterns: the other rooms are
    unchanged."""
    for env in ("free", "low", "prevalent", "cluttered"):
        sc = sim.scene_for("mobitagbot-low", 0, environment=env)
        assert sc.shelf_reflectors_per_m == 0 and sc.tag_pattern_phase_rad == 0
    sc = sim.scene_for("adarf-d2", 0)
    assert sc.environment == "matched"
    assert sc.shelf_reflectors_per_m > 0 and sc.tag_pattern_phase_rad > 0


def test_no_truth_is_refused(free_sims):
    b = replace(free_sims[0].bundle, truth=None)
    with pytest.raises(ValueError, match="truth"):
        residual_curves(b)


def test_cli_writes_side_by_side(tmp_path, free_sims):
    from tagorder.io import write_bundle

    for i, s in enumerate(free_sims):
        write_bundle(s.bundle, tmp_path / "data" / "fake" / f"run{i}")
    r = CliRunner().invoke(app, ["bench", "realism", "--data", str(tmp_path / "data"),
                                 "--set", "fake", "--sim-seeds", "1", "--environment",
                                 "free", "--out", str(tmp_path / "out")])
    assert r.exit_code == 0, r.output
    md = (tmp_path / "out" / "realism.md").read_text()
    assert "real fake" in md and "sim free" in md and "residual rms" in md
    r = CliRunner().invoke(app, ["bench", "realism", "--data", str(tmp_path / "data"),
                                 "--set", "nope", "--out", str(tmp_path / "out")])
    assert r.exit_code == 2 and "nope" in r.output
