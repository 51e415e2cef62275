"""SPL and intervals on hand-computed cases."""

import math

import numpy as np
import pytest

from entl.eval.metrics import mean_ci, spl, spl_terms, wilson_interval


def test_spl_hand_computed():
    # success with p = 2l -> 0.5; success with p = l -> 1; failure -> 0; p < l counts as l -> 1
    assert spl_terms([1, 1, 0, 1], [4, 3, 5, 2], [8, 3, 5, 1.5]).tolist() == [0.5, 1.0, 0.0, 1.0]
    assert spl([1, 1, 0, 1], [4, 3, 5, 2], [8, 3, 5, 1.5]) == pytest.approx(0.625)


def test_spl_zero_length_success():
    assert spl([1], [0.0], [0.0]) == 1.0
    assert spl([1], [0.0], [0.5]) == 0.0  # on the goal at the start, but it walked: l / p = 0


def test_mean_ci_matches_t_interval():
    m, h = mean_ci([1.0, 2.0, 3.0])
    assert m == 2.0
    assert h == pytest.approx(4.302652729911275 * 1.0 / math.sqrt(3))
    assert math.isnan(mean_ci([1.0])[1])
    assert mean_ci(np.ones(10))[1] == 0.0


def test_wilson_interval_by_hand():
    z2 = 1.959964 ** 2
    # n/n successes: the low end is n / (n + z²), not 1 as the t-interval's ± 0 would say
    assert wilson_interval(20, 20) == pytest.approx((20 / (20 + z2), 1.0), abs=1e-5)
    assert wilson_interval(0, 20) == pytest.approx((0.0, z2 / (20 + z2)), abs=1e-5)
    # p = 1/2: centred, half-width z / (1 + z²/n) · sqrt(p(1-p)/n + z²/4n²)
    half = 1.959964 / (1 + z2 / 20) * math.sqrt(0.25 / 20 + z2 / (4 * 20 ** 2))
    assert wilson_interval(10, 20) == pytest.approx((0.5 - half, 0.5 + half), abs=1e-5)
    assert all(math.isnan(x) for x in wilson_interval(0, 0))
