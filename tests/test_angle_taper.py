"""The default method's angle taper (``tagorder.localize.default``, module docstring item 8):
weights divided by 1 + g·u² about a first placement, the short pairs searched again."""

from __future__ import annotations

import numpy as np
import pytest


def _tag(seed: int = 3, **overrides):
    from tagorder.model.geometry import resolve_antenna_positions
    from tagorder.sim import simulate

    b = simulate("mobitagbot-prevalent", seed=seed, environment="matched", **overrides)
    reads = resolve_antenna_positions(b.reads, b.poses, b.survey)
    tags = list(reads.by_tag())
    return b, tags[len(tags) // 2]


def test_angle_taper_option_is_checked():
    from tagorder.localize.default import ANGLE_TAPER, DefaultLocalizer

    assert DefaultLocalizer().angle_taper == ANGLE_TAPER > 0
    assert DefaultLocalizer(angle_taper=0).angle_taper == 0.0
    for bad in (-0.1, float("nan"), float("inf"), True, "0.5", None):
        with pytest.raises(ValueError, match="angle_taper"):
            DefaultLocalizer(angle_taper=bad)


def test_weights_are_divided_by_one_plus_g_u_squared_about_the_first_peak():
    from tagorder.localize.default import DefaultLocalizer

    _, tag = _tag()
    m = DefaultLocalizer(angle_taper=2.0)
    va = m.virtual_antennas(tag)
    near = np.array([float(np.median(va.xyz_m[:, 0])), 1.0, 0.3])
    w0, w = m.weights(va), m.weights(va, near)
    d = va.xyz_m - near
    u = d[:, 0] / np.linalg.norm(d, axis=1)
    np.testing.assert_allclose(w, w0 / (1 + 2.0 * u ** 2))
    assert w.min() < 0.8 * w0[np.argmin(w)]  # the aperture's ends are tapered
    # no first placement, or g = 0: the untapered weights
    np.testing.assert_array_equal(DefaultLocalizer(angle_taper=0).weights(va, near), w0)
    np.testing.assert_array_equal(m.weights(va), w0)


def test_the_taper_searches_again_and_zero_is_the_single_search():
    """g = 0 places the tag with one search of the untapered problem; g > 0 searches the
    tapered problem again about that peak, which moves it (a few mm, not a lobe)."""
    from tagorder.localize.default import DefaultLocalizer

    b, tag = _tag()
    from tagorder.pipeline.sources import MemorySource

    ctx = MemorySource(b).context()
    plain = DefaultLocalizer(angle_taper=0, baseline="short")
    va, prob, region = plain._prepare(tag, ctx)
    first = plain._placement(prob, va, region, plain.gaps_m)
    e0 = plain._locate_tag(tag, ctx)
    assert (e0.x_m, e0.y_m, e0.z_m) == (first["x_m"], first["y_m"], first["z_m"])
    e1 = DefaultLocalizer(baseline="short")._locate_tag(tag, ctx)
    assert e1.x_m != e0.x_m
    assert abs(e1.x_m - e0.x_m) < 0.03
