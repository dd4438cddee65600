"""Statistics against hand computations and known cases; claim logic."""

from __future__ import annotations

import itertools
import math

import numpy as np
import pytest

from hatrl.analysis.claims import HOLDS, INCONCLUSIVE, NO_DATA, REVERSED, Arm, greater, insensitive
from hatrl.analysis.curves import aligned_curves, ema
from hatrl.analysis.stats import Summary, bootstrap_ci, bootstrap_ci_curves, iqm
from hatrl.errors import ConfigError


def test_iqm_by_hand():
    assert iqm([1, 2, 3, 4, 5, 6, 7, 8]) == pytest.approx((3 + 4 + 5 + 6) / 4)  # cut 2 from each end
    assert iqm([100, 1, 2, 3, 4, 5, 6, 7, 8, -50]) == pytest.approx((2 + 3 + 4 + 5 + 6 + 7) / 6)  # n=10: cut 2
    assert iqm([3, 1, 2]) == pytest.approx(2.0)  # n < 4: nothing cut
    assert iqm([1, 2, 3, 1000]) == pytest.approx((2 + 3) / 2)
    assert math.isnan(iqm([]))


def test_bootstrap_ci_known_cases():
    assert bootstrap_ci([4.0]) == (4.0, 4.0)
    assert bootstrap_ci([2.0, 2.0, 2.0]) == (2.0, 2.0)
    assert all(math.isnan(v) for v in bootstrap_ci([]))
    # x = (0, 1): the bootstrap mean is 0, 1/2, 1 with probabilities 1/4, 1/2, 1/4: the 95% interval is [0, 1]
    assert bootstrap_ci([0.0, 1.0]) == (0.0, 1.0)
    # large normal sample: the percentile bootstrap CI of the mean approaches mean ± 1.96 s / sqrt(n)
    x = np.random.default_rng(1).normal(10.0, 2.0, size=400)
    lo, hi = bootstrap_ci(x, n_boot=20_000)
    half = 1.96 * x.std(ddof=1) / np.sqrt(x.size)
    assert lo == pytest.approx(x.mean() - half, abs=0.03) and hi == pytest.approx(x.mean() + half, abs=0.03)
    assert bootstrap_ci(x) == bootstrap_ci(x)  # seeded: a report is reproducible
    lo_i, hi_i = bootstrap_ci(x, stat="iqm")
    assert lo_i < iqm(x) < hi_i


def test_curve_ci_and_summary():
    y = np.array([[0.0, 1.0], [2.0, 1.0]])
    lo, hi = bootstrap_ci_curves(y)
    assert lo[0] == 0.0 and hi[0] == 2.0 and lo[1] == hi[1] == 1.0
    s = Summary.of([1.0, 2.0, 3.0, float("nan")])
    assert s.n == 3 and s.mean == 2.0 and s.iqm == 2.0 and s.ci_lo >= 1.0 and s.ci_hi <= 3.0


def test_ema_and_aligned_curves():
    assert np.allclose(ema(np.array([np.nan, 1.0, 3.0]), 0.5), [np.nan, 1.0, 2.0], equal_nan=True)
    grid, y = aligned_curves([(np.array([1, 2, 3, 4.0]), np.array([np.nan, 1, 1, 1.0])),
                              (np.array([1, 2, 3.0]), np.array([2, 2, 2.0]))], smoothing=1.0, n_points=3)
    assert np.allclose(grid, [2, 2.5, 3]) and np.allclose(y, [[1, 1, 1], [2, 2, 2]])


_ARMS = itertools.count()


def A(values, name="A", pretrain=None) -> Arm:
    """An arm of one value per seed 0, 1, ...; each seed its own pretraining unless ``pretrain`` says."""
    v, arm_id = dict(enumerate(values)), next(_ARMS)
    return Arm.of(name, v, pretrain if pretrain is not None else {k: f"pre/{arm_id}/{k}" for k in v})


def test_greater_holds_inconclusive_reversed_and_no_data():
    hi, lo = A([10, 11, 12], "HAT"), A([1, 2, 3], "MCP")
    v = greater(hi, lo)
    # by hand: difference 9, se sqrt(1/3 + 1/3), Welch df 4 (equal variances and sizes), t_{0.975, 4} = 2.7764
    half = 2.7764451051977934 * math.sqrt(2 / 3)
    assert v.status == HOLDS and v.evidence == (f"HAT − MCP = 9.0 [{9 - half:.1f}, {9 + half:.1f}] "
                                                "(Welch, n = 3, 3, df 4.0)")
    assert "IQM HAT 11.0 [10.0, 12.0], MCP 2.0 [1.0, 3.0]; P(HAT > MCP) = 1.00 [1.00, 1.00]" == v.view
    assert greater(lo, hi).status == REVERSED
    v = greater(A([1, 5, 9]), A([2, 4, 8]))
    assert v.status == INCONCLUSIVE and v.seeds == "more than 10"
    # lower is better (distances): a smaller a "holds"
    assert greater(lo, hi, higher_is_better=False).status == HOLDS
    with pytest.raises(ConfigError, match="not run"):
        greater(None, lo)


def test_no_verdict_below_three_seeds_or_from_a_shared_pretraining():
    v = greater(A([10, 11], "HAT"), A([1, 2, 3], "MCP"))
    assert v.status == NO_DATA and "HAT: 2 seeds (a verdict needs >= 3)" in v.evidence
    assert greater(A([], "HAT"), A([1, 2, 3])).status == NO_DATA
    # the demo's case: every seed of an arm from one pretraining, far apart or not: no verdict, and it says why
    one = {0: "pre/hat/0", 1: "pre/hat/0", 2: "pre/hat/0"}
    v = greater(A([100, 101, 102], "HAT", pretrain=one), A([1, 2, 3], "MCP"))
    assert v.status == NO_DATA and "HAT: 3 seeds from one pretraining, the spread of its transfer alone" in v.evidence
    assert v.view.startswith("IQM HAT")  # rliable's view is still shown, as a description
    # seeds without a pretraining (Scratch) are each their own
    assert greater(A([10, 11, 12], pretrain={}), A([1, 2, 3], pretrain={})).status == HOLDS


def test_arms_whose_seeds_share_their_pretrainings_are_paired():
    # MCP near and far from one pretraining per seed: a common seed effect hides the difference from Welch
    pre = {k: f"pre/mcp/{k}" for k in range(3)}
    near, far = A([10, 20, 30], "near", pre), A([9, 19, 29.5], "far", pre)
    v = greater(near, far)
    # by hand: differences (1, 1, 0.5), mean 5/6, sd sqrt(1/12), se 1/6, t_{0.975, 2} = 4.3027: [0.12, 1.55]
    assert v.status == HOLDS and "paired t, 3 seeds sharing their pretrainings" in v.evidence
    assert "= 0.8 [0.1, 1.6]" in v.evidence
    assert greater(A([10, 20, 30], "near"), A([9, 19, 29.5], "far")).status == INCONCLUSIVE  # unpaired: Welch


def test_seeds_needed_for_an_inconclusive_claim():
    # difference 2, sd 1 each (Welch CI [-0.27, 4.27] at 3 seeds): 6 seeds per arm (test_difference.py, by the
    # noncentral t)
    v = greater(A([3.0, 4.0, 5.0]), A([1.0, 2.0, 3.0]))
    assert v.status == INCONCLUSIVE and v.seeds == "6 per arm"


def test_insensitive_to_p():
    pre = {k: f"pre/hat/{k}" for k in range(3)}
    flat = {1.0: A([10, 10.5, 9.5], pretrain=pre), 5.0: A([10, 10.6, 9.6], pretrain=pre),
            20.0: A([10.1, 10.4, 9.4], pretrain=pre)}
    v = insensitive(flat)
    assert v.status == HOLDS and "Bonferroni over 3 pairs" in v.evidence and "98.3% CIs" in v.evidence
    sensitive = {1.0: A([10, 10.5, 9.5]), 5.0: A([2, 3, 2.5])}
    v = insensitive(sensitive)
    assert v.status == REVERSED and "P=1 − P=5" in v.evidence
    noisy = {1.0: A([10, 0, 20]), 5.0: A([0, 1, 20])}  # means 10 vs 7, CIs far wider than the ±2 margin
    assert insensitive(noisy).status == INCONCLUSIVE
    assert insensitive({1.0: A([1, 2, 3])}).status == NO_DATA
    assert insensitive({1.0: A([1, 2]), 5.0: A([1, 2, 3])}).status == NO_DATA


def test_steps_tick_labels_are_short():
    from hatrl.analysis.figures import steps_label

    assert [steps_label(x) for x in (0, 512, 25_000, 200_000, 1_500_000, 5_000_000)] == \
        ["0", "512", "25k", "200k", "1.5M", "5M"]


def test_reached_budget_reads_config_and_progress(tmp_path):
    import json

    from hatrl.analysis.curves import reached_budget

    run = tmp_path / "run"
    assert not reached_budget(run)  # missing
    run.mkdir()
    cfg = {"config": {"total_steps": 1000, "n_envs": 1, "ppo": {"n_steps": 256}}}  # 1000 // 256 = 3 updates
    (run / "config.json").write_text(json.dumps(cfg))
    (run / "progress.csv").write_text("update,env_steps\n")
    assert not reached_budget(run)  # header only
    (run / "progress.csv").write_text("update,env_steps\n1,256\n2,512\n")
    assert not reached_budget(run)  # one update short
    (run / "progress.csv").write_text("update,env_steps\n1,256\n2,512\n3,768\n")
    assert reached_budget(run)  # the engine's last update: total_steps // batch
