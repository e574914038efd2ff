"""Means, standard errors, Student-t quantiles and paired differences."""

from __future__ import annotations

import math

import pytest

from uas_sep_env.apps.experiments.stats import estimate, mean_over, paired_difference, student_t_quantile


@pytest.mark.parametrize(("df", "t"), [(1, 12.7062), (2, 4.3027), (3, 3.1824), (5, 2.5706), (10, 2.2281),
                                       (30, 2.0423), (99, 1.9842)])
def test_t_quantile_matches_tables(df: int, t: float) -> None:
    assert student_t_quantile(0.975, df) == pytest.approx(t, abs=2e-3)
    assert student_t_quantile(0.025, df) == pytest.approx(-t, abs=2e-3)


def test_estimate_skips_missing_values() -> None:
    e = estimate([1.0, 2.0, 3.0, None, float("nan")])
    assert (e.mean, e.n) == (2.0, 3)
    assert e.se == pytest.approx(1 / math.sqrt(3))
    assert estimate([]).n == 0 and math.isnan(estimate([5.0]).se)


def test_paired_difference_uses_common_episodes() -> None:
    a = {0: 1.0, 1: 3.0, 2: 2.0, 3: 9.0}
    b = {0: 0.0, 1: 1.0, 2: 1.0}
    d = paired_difference(a, b)
    assert d.n == 3 and d.mean == pytest.approx(4 / 3)
    assert d.mean_a == pytest.approx(2.0) and d.mean_b == pytest.approx(2 / 3)
    sd = math.sqrt(((1 - 4 / 3) ** 2 + (2 - 4 / 3) ** 2 + (1 - 4 / 3) ** 2) / 2)
    assert d.se == pytest.approx(sd / math.sqrt(3))
    half = student_t_quantile(0.975, 2) * d.se
    assert (d.low, d.high) == pytest.approx((d.mean - half, d.mean + half))
    assert paired_difference(a, {}).n == 0


def test_pairing_removes_shared_variance() -> None:
    traffic = {k: float(10 * (k % 5)) for k in range(40)}  # episode difficulty varies a lot
    a = {k: v + 1.0 for k, v in traffic.items()}
    d = paired_difference(a, traffic)
    assert d.mean == pytest.approx(1.0) and d.se == pytest.approx(0.0)
    assert mean_over([a, traffic])[3] == pytest.approx(30.5)


def test_paired_ratio_is_the_ratio_of_means_with_a_delta_method_interval() -> None:
    from uas_sep_env.apps.experiments.stats import paired_ratio

    exact = paired_ratio({0: 1.0, 1: 2.0, 2: 3.0, 9: 5.0}, {0: 2.0, 1: 4.0, 2: 6.0})  # a = b / 2 exactly
    assert exact.n == 3 and exact.ratio == 0.5 and exact.se == 0.0 and exact.low == exact.high == 0.5
    assert math.isnan(paired_ratio({0: 1.0}, {0: 0.0}).ratio)
    with pytest.raises(ValueError, match="level"):
        paired_ratio({0: 1.0}, {0: 1.0}, level=1.0)


def test_paired_ratio_intervals_cover_the_true_ratio_about_95_percent_of_the_time() -> None:
    """Poisson counts like NMACs (unfiltered mean 20, a filter keeping 3 %), 100 paired
    episodes: the delta-method interval covers 3 % in ~95 % of 2,000 replications, while
    the paired difference divided by the unfiltered mean is far too wide (it keeps all of the
    unfiltered variance)."""
    import numpy as np

    from uas_sep_env.apps.experiments.stats import paired_ratio

    rng = np.random.default_rng(7)
    covered = wide = 0
    for _ in range(2000):
        b = rng.poisson(20.0, 100).astype(float)
        a = rng.binomial(b.astype(int), 0.03).astype(float)
        r = paired_ratio(dict(enumerate(a)), dict(enumerate(b)))
        covered += r.low <= 0.03 <= r.high
        d = paired_difference(dict(enumerate(a)), dict(enumerate(b)))
        wide += (d.high - d.low) / d.mean_b > 2.0 * (r.high - r.low)
    assert 0.93 <= covered / 2000 <= 0.97
    assert wide / 2000 > 0.99
