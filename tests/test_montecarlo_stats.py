"""The Wilson interval of a pass rate against closed forms and its defining properties."""

import math

import pytest

from fpcontrol.verify.montecarlo import wilson_interval


def test_all_pass_has_a_lower_bound_below_100():
    # closed form at k = n: lower = n / (n + z^2), upper = 1
    z = 1.959963984540054
    lo, hi = wilson_interval(100, 100)
    assert hi == 100.0
    assert lo == pytest.approx(100.0 * 100 / (100 + z * z), rel=1e-12)  # ≈ 96.30 %


def test_none_pass_and_symmetry():
    lo, hi = wilson_interval(0, 40)
    lo2, hi2 = wilson_interval(40, 40)
    assert lo == 0.0 and hi == pytest.approx(100.0 - lo2, rel=1e-12)  # k -> n - k mirrors


def test_textbook_value():
    # 81 of 263 (Wilson 1927 style example): 0.2553 .. 0.3662 at 95 %, by the formula by hand
    n, k, z = 263, 81, 1.959963984540054
    p = k / n
    c = (p + z * z / (2 * n)) / (1 + z * z / n)
    h = z / (1 + z * z / n) * math.sqrt(p * (1 - p) / n + z * z / (4 * n * n))
    lo, hi = wilson_interval(k, n)
    assert (lo, hi) == pytest.approx((100 * (c - h), 100 * (c + h)), rel=1e-12)
    assert 25.0 < lo < 26.0 and 36.0 < hi < 37.0


def test_no_trials_is_nan():
    assert all(math.isnan(v) for v in wilson_interval(0, 0))
