"""The default's long window widened by the short placement's white σ, and the baseline
test's white-σ floor (session 14; :data:`tagorder.localize.default.WINDOW_SIGMAS`).

On STPP's home ground at a third of the read rate (a cart at 1 m: ~10 short pairs a tag)
the short peak is often 10-50 cm off; a fixed window kept the long search about it.
Thresholds sit below what these seeds measure (20 scenes: 79.5 % exact, 59.0 % with the
fixed window, ``mobitagbot-mf`` 95.8 %), with margin.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from tagorder.localize import get_method
from tagorder.localize.default import LONG_WINDOW_M, WINDOW_SIGMAS, _about
from test_stpp_home import SPARSE_CART, _exact


def test_window_scale_follows_the_white_sigma() -> None:
    loc = get_method("default")
    assert loc.window_sigmas == WINDOW_SIGMAS
    assert loc.window_scale(0.001) == 1.0
    assert loc.window_scale(0.2) == pytest.approx(WINDOW_SIGMAS * 0.2 / LONG_WINDOW_M[0])
    assert loc.window_scale(math.inf) == 1.0 and loc.window_scale(math.nan) == 1.0
    assert get_method("default", window_sigmas=0).window_scale(0.5) == 1.0
    for bad in (-1.0, math.nan, math.inf, True, "3"):
        with pytest.raises(ValueError, match="window_sigmas"):
            get_method("default", window_sigmas=bad)


def test_about_widens_x_and_depth_only() -> None:
    region = np.array([[0.0, 3.0], [0.5, 1.5], [0.0, 1.0]])
    near = np.array([1.5, 1.0, 0.5])
    one = _about(region, near)
    four = _about(region, near, 4.0)
    assert one[0] == pytest.approx([1.4, 1.6]) and four[0] == pytest.approx([1.1, 1.9])
    assert one[1] == pytest.approx([0.8, 1.2]) and four[1] == pytest.approx([0.5, 1.5])
    assert four[2] == pytest.approx([0.4, 0.6]) and one[2] == pytest.approx([0.4, 0.6])


def test_sparse_cart_orders_better_with_the_widened_window() -> None:
    """20 scenes of STPP's sparse cart (3 s): the widened window orders at least 0.65 of
    the tags exactly and at least 0.1 more than the fixed one (measured 0.795 / 0.590):
    the check fails for the fixed window."""
    acc = _exact("stpp-home", range(20), {"default": ("default", {}),
                                          "fixed": ("default", {"window_sigmas": 0})},
                 **SPARSE_CART)
    assert acc["default"] >= 0.65, acc
    assert acc["default"] - acc["fixed"] >= 0.1, acc
