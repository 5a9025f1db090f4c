"""The joint refinement's pieces: least-squares combination, relocation tasks."""

import numpy as np

from tagorder.localize.grouped import order_confidence
from tagorder.localize.neighbours import joint_positions
from tagorder.model import TagEstimate


def test_joint_positions_take_relative_offsets_from_pairs_and_the_shift_from_the_prior():
    rng = np.random.default_rng(2)
    truth = np.cumsum(rng.uniform(0.01, 0.05, 30))
    x_abs = truth + rng.normal(0, 0.01, 30)  # noisy absolute estimates
    pairs = [(i, j, float(truth[j] - truth[i])) for i in range(30) for j in range(30)
             if 0 < abs(i - j) <= 2]
    x = joint_positions(x_abs, pairs)
    # exact relative offsets win over the weak prior: the differences are (nearly) the
    # truth's, far closer than the absolute estimates', and the mean is the estimates'
    np.testing.assert_allclose(np.diff(x), np.diff(truth), atol=2e-4)
    assert np.abs(np.diff(x_abs) - np.diff(truth)).max() > 0.01
    assert abs(x.mean() - x_abs.mean()) < 1e-6
    # the order of the pairs does not matter
    np.testing.assert_array_equal(joint_positions(x_abs, pairs[::-1]), x)
    # without pairs the estimates stand
    np.testing.assert_allclose(joint_positions(x_abs, []), x_abs, atol=1e-9)


def test_order_confidence_is_the_probability_of_both_gaps():
    from scipy.stats import norm

    ests = [TagEstimate(f"E{i}", x, 1.0, 0.5, order_key=x, confidence=0.0,
                        info={"sigma_x_m": s})
            for i, (x, s) in enumerate([(0.0, 0.01), (0.02, 0.01), (0.021, np.inf)])]
    order_confidence(ests)
    p01 = norm.cdf(0.02 / np.hypot(0.01, 0.01))
    assert ests[0].confidence == np.float64(p01)
    assert abs(ests[1].confidence - p01 * 0.5) < 1e-12  # unknown σ beside it: 0.5
    assert ests[2].confidence == 0.5
