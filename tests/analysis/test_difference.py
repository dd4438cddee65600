"""The difference tests and rliable's view against closed forms, hand computations and reference values."""

from __future__ import annotations

import math

import numpy as np
import pytest

from hatrl.analysis.difference import (
    betainc,
    difference_ci,
    iqm_ci,
    poi_ci,
    probability_of_improvement,
    seeds_needed,
    t_ppf,
    t_sf,
)
from hatrl.errors import ConfigError

# scipy 1.17.1's stats.t.ppf(0.975, df): an independent implementation (checked once; scipy is not a dependency)
T975 = {1: 12.706204736174694, 2: 4.302652729749462, 3: 3.1824463052837078, 4: 2.7764451051977934,
        5: 2.5705818356363146, 9: 2.262157162798205, 1.5: 6.016663104427929, 2.7: 3.3921483831737507}


def test_t_distribution_against_closed_forms_and_references():
    t = np.linspace(-30, 30, 121)
    # df = 1 is Cauchy, df = 2 has a closed form: P(T > t) = 1/2 - t / (2 sqrt(2 + t^2))
    assert np.allclose(t_sf(t, 1), 0.5 - np.arctan(t) / np.pi, atol=1e-13)
    assert np.allclose(t_sf(t, 2), 0.5 - t / (2 * np.sqrt(2 + t * t)), atol=1e-13)
    # a large df approaches the normal: P(Z > 1.959963985) = 0.025
    assert t_sf(1.959963984540054, 1e7) == pytest.approx(0.025, abs=1e-7)
    for df, q in T975.items():
        assert t_ppf(0.975, df) == pytest.approx(q, rel=1e-10)
        assert t_ppf(0.025, df) == pytest.approx(-q, rel=1e-10)
    assert float(t_ppf(0.5, 3.0)) == pytest.approx(0.0, abs=1e-12)
    # I_x(a, 1) = x^a and I_x(1, b) = 1 - (1 - x)^b
    x = np.linspace(0, 1, 11)
    assert np.allclose(betainc(2.5, 1.0, x), x ** 2.5) and np.allclose(betainc(1.0, 3.0, x), 1 - (1 - x) ** 3)


def test_welch_and_paired_intervals_by_hand():
    # a = (1, 2, 3), b = (0, 0, 3): means 2 and 1, variances 1 and 3, se^2 = 1/3 + 1 = 4/3,
    # df = (4/3)^2 / ((1/3)^2 / 2 + 1 / 2) = (16/9) / (5/9) = 3.2
    ci = difference_ci([1, 2, 3], [0, 0, 3])
    half = float(t_ppf(0.975, 3.2)) * math.sqrt(4 / 3)
    assert float(ci.diff) == 1.0 and float(ci.df) == pytest.approx(3.2)
    assert (float(ci.lo), float(ci.hi)) == pytest.approx((1 - half, 1 + half)) and not ci.paired
    # paired: differences (1, 2, 0): mean 1, sd 1, se 1/sqrt(3), df 2
    ci = difference_ci([1, 2, 3], [0, 0, 3], paired=True)
    assert float(ci.df) == 2 and float(ci.hi) == pytest.approx(1 + T975[2] / math.sqrt(3))
    # equal variances and sizes: Welch's statistic is the pooled one, with df = 2n - 2
    ci = difference_ci([1.0, 2.0, 3.0, 4.0], [0.0, 1.0, 2.0, 3.0])
    assert float(ci.df) == pytest.approx(6.0) and float(ci.hi - ci.diff) == pytest.approx(
        T975_6 * math.sqrt(2 * (5 / 3) / 4))
    # no spread at all: the point
    ci = difference_ci([2.0, 2.0, 2.0], [1.0, 1.0, 1.0])
    assert (float(ci.lo), float(ci.hi)) == (1.0, 1.0)
    # batched over leading axes, the same as one at a time
    rng = np.random.default_rng(0)
    a, b = rng.normal(size=(7, 4)), rng.normal(size=(7, 5))
    batch = difference_ci(a, b)
    assert np.allclose(batch.lo, [float(difference_ci(a[i], b[i]).lo) for i in range(7)])


T975_6 = 2.4469118511449786  # scipy.stats.t.ppf(0.975, 6)


def test_welch_against_scipy_reference():
    # scipy.stats.ttest_ind(a, b, equal_var=False).confidence_interval(0.95) and ttest_rel(a, b5) on these values
    a = [0.0615871417685366, 0.49137837688047153, 0.8686595555394742, -0.17423122428996252, 1.244595997385773]
    b = [1.0973407478396868, 2.6755954447327976, 3.0217684389686386, 4.700440499286826]
    ci = difference_ci(a, b)
    assert (float(ci.lo), float(ci.hi)) == pytest.approx((-4.6107330984111305, -0.14004352808912657), rel=1e-9)


def test_bad_inputs_are_one_clear_error():
    with pytest.raises(ConfigError, match="at least 2 values"):
        difference_ci([1.0], [1.0, 2.0])
    with pytest.raises(ConfigError, match="NaN"):
        difference_ci([1.0, float("nan")], [1.0, 2.0])
    with pytest.raises(ConfigError, match="one value of each arm per seed"):
        difference_ci([1.0, 2.0, 3.0], [1.0, 2.0], paired=True)
    with pytest.raises(ConfigError, match="level"):
        difference_ci([1.0, 2.0], [1.0, 2.0], level=1.5)
    with pytest.raises(ConfigError, match="0 < q < 1"):
        t_ppf(1.0, 3)
    with pytest.raises(ConfigError, match="shape"):
        iqm_ci([])
    with pytest.raises(ConfigError, match="same tasks"):
        probability_of_improvement(np.ones((3, 2)), np.ones((3, 1)))


def test_probability_of_improvement_and_iqm_by_hand():
    # x = (1, 2, 3), y = (2, 2): pairs x > y: 3 > 2 twice; ties: 2 = 2 twice; of 6 pairs: (2 + 0.5 * 2) / 6 = 0.5
    assert probability_of_improvement([1, 2, 3], [2, 2]) == pytest.approx(0.5)
    assert probability_of_improvement([5, 6], [1, 2, 3]) == 1.0
    # two tasks: task 0 all above (1), task 1 all below (0): the mean over tasks, 0.5
    assert probability_of_improvement([[2, 0], [3, 0]], [[1, 1], [1, 1]]) == 0.5
    # values rliable 1.2.0 gave on these scores (50k reps; its bootstrap draws differ from ours, its point
    # estimates must not): HAT's and Finetune's goals on the standard ant comparison
    hat, ft = [13.7, 17.9, 3.4, 11.9], [11.7, 16.4, 16.5, 18.0]
    assert probability_of_improvement(hat, ft) == pytest.approx(0.3125)
    p, lo, hi = poi_ci(hat, ft)
    assert (lo, hi) == pytest.approx((0.0, 0.75), abs=0.07) and lo <= p <= hi
    m, lo, hi = iqm_ci(hat)
    assert m == pytest.approx(12.8) and (lo, hi) == pytest.approx((3.4, 17.9), abs=1e-9)  # (13.7 + 11.9) / 2
    # stratified: each task's runs are resampled within the task, so a task of constant scores stays constant
    m, lo, hi = iqm_ci(np.array([[1.0, 5.0], [1.0, 5.0], [1.0, 5.0], [1.0, 5.0]]))
    assert m == lo == hi == 3.0


def test_seeds_needed_matches_the_power_of_the_t_test():
    # a standardized difference of 2 (sd 1 both arms): the pooled t-test's power (noncentral t, scipy.stats.nct)
    # is 0.791 at 5 seeds per arm and 0.876 at 6; Welch's is at most the pooled one's, so 6
    assert seeds_needed(2.0, 1.0, 1.0) == 6
    assert seeds_needed(0.0, 1.0, 1.0) is None
    assert seeds_needed(0.1, 1.0, 1.0) is None  # more than 10
    assert seeds_needed(10.0, 1.0, 1.0) == 3
    # paired, differences of mean 2 and sd 1: power 0.755 at 4 seeds, 0.909 at 5 (noncentral t, df n - 1)
    assert seeds_needed(2.0, 0.0, 0.0, paired=True, sd_diff=1.0) == 5
