"""``tagorder bench transplant``: real reads, phases rebuilt from the residual at the truth."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest
from typer.testing import CliRunner

from tagorder import sim
from tagorder.bench.transplant import MODES, transplant_bundle
from tagorder.cli import app

SMALL = dict(n_tags=4, frequencies_hz=sim.presets.ADARF_CHANNELS_HZ[::2])


@pytest.fixture(scope="module")
def bundles():
    return {env: sim.run(sim.scene_for("adarf-d2", 0, environment=env, **SMALL)).bundle
            for env in ("free", "matched")}


def _row_spread(a, b) -> float:
    """Largest circular spread, over (tag, antenna, channel) rows, of the phase
    difference of two bundles with the same reads (rad)."""
    r = a.reads
    key = r.epc_index * 10_000 + r.antenna * 100 + np.unique(
        r.frequency_hz, return_inverse=True)[1]
    d = np.exp(1j * (b.reads.phase_rad - r.phase_rad))
    worst = 0.0
    for k in np.unique(key):
        z = d[key == k]
        worst = max(worst, float(np.sqrt(-2 * np.log(abs(z.mean())))))
    return worst


def test_same_rebuilds_the_recording_up_to_a_row_offset(bundles):
    """In a room with no multipath the residual is noise, so ``same`` gives the recording's
    phases back, up to one constant per (tag, row): the geometry, rows and locations are
    put together right."""
    b = bundles["free"]
    assert _row_spread(b, transplant_bundle(b, "same", noise_rad=0.0)) < 0.05


def test_transforms_change_the_error_as_documented(bundles):
    b = bundles["matched"]
    same = transplant_bundle(b, "same", noise_rad=0.0)
    assert _row_spread(b, same) < 0.1  # the matched room's residual is put back
    neg = transplant_bundle(b, "negated", noise_rad=0.0)
    none = transplant_bundle(b, "none", noise_rad=0.0)
    # same - none = R, neg - none = -R: their sum is a constant per row
    mix = replace(none, reads=replace(none.reads, phase_rad=np.mod(
        same.reads.phase_rad + neg.reads.phase_rad - none.reads.phase_rad, 2 * np.pi)))
    assert _row_spread(none, mix) < 1e-6
    assert _row_spread(b, none) > 0.3  # the matched room's error is real and removed
    for mode in MODES:
        t = transplant_bundle(b, mode)
        assert len(t.reads) == len(b.reads) and np.isfinite(t.reads.phase_rad).all()
    with pytest.raises(ValueError, match="unknown transplant mode 'x'"):
        transplant_bundle(b, "x")


def test_cli_writes_the_table(tmp_path, bundles):
    from tagorder.io import write_bundle

    write_bundle(bundles["matched"], tmp_path / "data" / "fake" / "run0")
    r = CliRunner().invoke(app, ["bench", "transplant", "--data", str(tmp_path / "data"),
                                 "--set", "fake", "--method", "default", "--mode", "none",
                                 "--mode", "same", "--workers", "1",
                                 "--out", str(tmp_path / "out")])
    assert r.exit_code == 0, r.output
    md = (tmp_path / "out" / "transplant.md").read_text()
    assert "| recording |" in md and "| none |" in md and "| same |" in md
    import json

    rep = json.loads((tmp_path / "out" / "transplant.json").read_text())
    assert rep["sets"]["fake"]["exact"]["none"]["default"] == 1.0
