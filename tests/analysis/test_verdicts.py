"""The claims' rule checked by simulation: on equal arms it calls a difference at most at its level, for 2-10
seeds, normal and skewed data; its power at the effects the committed results show; and the rule it replaced
(two percentile-bootstrap CIs that do not overlap) exceeds the level at 2 and 3 seeds.

Tolerances are the binomial standard error of a rate over ``REPS`` samples (3 SE; 4 for the power's 24
two-sided cells). Fixed seeds: deterministic.
The measured table: ``benchmarks/results/verdicts.md`` (``python benchmarks/verdicts.py``)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from hatrl.analysis.claims import LEVEL
from hatrl.analysis.difference import difference_ci, difference_p

ALPHA = 1 - LEVEL
REPS = 20_000


def draw(dist: str, rng: np.random.Generator, shape: tuple[int, ...]) -> np.ndarray:
    """Equal arms: both from this distribution. ``skewed``: lognormal(0, 1) (skewness 6.2); ``failures``: one
    seed in four fails, at 4 standard deviations below the others (HAT's seed 2 on the ant)."""
    if dist == "normal":
        return rng.normal(size=shape)
    if dist == "skewed":
        return rng.lognormal(0.0, 1.0, size=shape)
    if dist == "failures":
        return rng.normal(size=shape) - 4.0 * (rng.random(shape) < 0.25)
    raise ValueError(dist)


def new_rule(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """The report's verdict "holds" or "reversed" (the CI of the difference excludes 0), per sample."""
    return difference_p(a, b) < ALPHA


def old_rule(a: np.ndarray, b: np.ndarray, rng: np.random.Generator, n_boot: int = 2000) -> np.ndarray:
    """The replaced rule: each arm's 95% percentile-bootstrap CI of the mean (as ``stats.bootstrap_ci``), and a
    verdict when the two do not overlap."""
    def ci(x):
        idx = rng.integers(0, x.shape[1], size=(x.shape[0], n_boot, x.shape[1]))
        means = np.take_along_axis(x[:, None, :].repeat(n_boot, 1), idx, axis=2).mean(-1)
        return np.quantile(means, [ALPHA / 2, 1 - ALPHA / 2], axis=1)
    (la, ha), (lb, hb) = ci(a), ci(b)
    return (la > hb) | (ha < lb)


def tolerance(rate: float, reps: int) -> float:
    return 3 * math.sqrt(rate * (1 - rate) / reps)


@pytest.mark.parametrize("dist", ["normal", "skewed", "failures"])
def test_false_positive_rate_is_at_most_the_level_for_2_to_10_seeds(dist):
    rng = np.random.default_rng(1)
    for n in range(2, 11):
        a, b = draw(dist, rng, (REPS, n)), draw(dist, rng, (REPS, n))
        rate = new_rule(a, b).mean()
        assert rate <= ALPHA + tolerance(ALPHA, REPS), f"{dist}, n = {n}: {rate:.4f} > {ALPHA}"
        # and each wrong direction at most half of it (a verdict is one-sided: "holds" or "reversed")
        d = difference_ci(a[:2000], b[:2000])
        assert (d.lo > 0).mean() <= ALPHA / 2 + tolerance(ALPHA / 2, 2000)


def test_the_p_value_and_the_interval_give_the_same_verdicts():
    rng = np.random.default_rng(2)
    a, b = rng.normal(0.8, 1, size=(3000, 4)), rng.normal(0, 2, size=(3000, 5))
    d = difference_ci(a, b)
    assert np.array_equal((d.lo > 0) | (d.hi < 0), new_rule(a, b))


@pytest.mark.parametrize("n", [2, 3])
def test_the_replaced_overlap_rule_exceeds_the_level(n):
    rng = np.random.default_rng(3)
    reps = 2000
    a, b = rng.normal(size=(reps, n)), rng.normal(size=(reps, n))
    rate = old_rule(a, b, rng).mean()
    assert rate > ALPHA + tolerance(ALPHA, reps), f"n = {n}: {rate:.3f}"
    assert new_rule(a, b).mean() <= ALPHA + tolerance(ALPHA, reps)


WELCH_POWER = {0.5: [0.0556, 0.0781, 0.0966, 0.1156, 0.1321, 0.149, 0.163, 0.1818],
               1.0: [0.1176, 0.195, 0.2662, 0.332, 0.3954, 0.452, 0.5072, 0.5571],
               1.6: [0.2514, 0.4274, 0.5749, 0.6893, 0.7737, 0.8386, 0.8867, 0.9206]}
"""The power of Welch's test by an independent implementation: the rate of ``scipy.stats.ttest_ind(a, b,
equal_var=False).pvalue < 0.05`` over 200,000 normal samples per cell (scipy 1.17.1, seed 12345, computed once;
scipy is not a dependency), at standardized difference d and n = 3..10 seeds per arm. d = 0.5: HAT against MCP
and Scratch on the standard ant comparison (0.2-0.7); 1.0: HAT - Finetune in final return (1.1); 1.6: "HAT learns
faster than Finetune" (1.6), the largest effect there. The pooled t-test's power (noncentral t) is 0.325 at d 1.6
and n 3, against Welch's 0.251: at 3 seeds the unknown variances cost a quarter of the power."""


@pytest.mark.parametrize("d", sorted(WELCH_POWER))
def test_power_at_the_effects_the_results_show(d):
    rng = np.random.default_rng(4)
    for n, ref in zip(range(3, 11), WELCH_POWER[d], strict=True):
        power = new_rule(rng.normal(d, 1, size=(REPS, n)), rng.normal(0, 1, size=(REPS, n))).mean()
        tol = 4 * math.sqrt(ref * (1 - ref) * (1 / REPS + 1 / 200_000))  # 4 SE: 24 cells, two-sided
        assert abs(power - ref) <= tol, f"d = {d}, n = {n}: {power:.4f} vs scipy's {ref}"
