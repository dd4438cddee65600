"""Running statistics against numpy on the same data."""

import numpy as np

from hatrl.normalization import ObsNormalizer, RewardScaler, RunningMeanStd


def test_running_mean_std_matches_numpy_across_batches():
    rng = np.random.default_rng(1)
    data = rng.normal(3.0, 2.0, size=(1000, 4))
    rms = RunningMeanStd((4,), epsilon=0.0 + 1e-12)
    for chunk in np.array_split(data, [1, 7, 100, 101, 560]):
        rms.update(chunk)
    np.testing.assert_allclose(rms.mean, data.mean(0), rtol=1e-9)
    np.testing.assert_allclose(rms.var, data.var(0), rtol=1e-7)


def test_obs_normalizer_dict_per_key_and_clipped():
    rng = np.random.default_rng(2)
    norm = ObsNormalizer({"state": (3,), "goal": (2,)}, clip=2.0)
    s, g = rng.normal(5, 3, size=(500, 3)), rng.normal(-1, 0.1, size=(500, 2))
    norm.update({"state": s, "goal": g})
    out = norm.normalize({"state": s, "goal": g})
    assert out["state"].dtype == np.float32
    np.testing.assert_allclose(out["state"].mean(0), 0, atol=0.05)
    np.testing.assert_allclose(out["goal"].std(0), 1, atol=0.05)
    assert np.abs(out["state"]).max() <= 2.0
    big = norm.normalize({"state": s + 1e6, "goal": g})
    assert np.all(big["state"] == 2.0)
    norm.reset_keys(["goal"])
    np.testing.assert_allclose(norm.stats["goal"].mean, 0)
    assert norm.stats["state"].count > 1


def test_reward_scaler_uses_discounted_return_std_and_resets_at_episode_end():
    gamma = 0.9
    sc = RewardScaler(1, gamma, clip=100.0)
    rewards = [1.0, 2.0, 3.0, 4.0]
    ends = [False, True, False, False]
    rets, ret = [], 0.0
    for r, e in zip(rewards, ends, strict=True):
        ret = ret * gamma + r
        rets.append(ret)
        out = sc(np.array([r]), np.array([e]))
        if e:
            ret = 0.0
    # The scaler's statistics cover exactly the returns seen (plus a 1e-4 prior at mean 0, var 1).
    np.testing.assert_allclose(sc.stats.mean, np.mean(rets), rtol=1e-3)
    np.testing.assert_allclose(out, 4.0 / np.sqrt(np.var(rets) + 1e-8), rtol=1e-3)
    assert sc.returns[0] == 4.0 + gamma * 3.0  # restarted after the episode end at step 1


def test_obs_normalizer_leaves_the_keys_it_does_not_normalize_as_they_are():
    """``keys``: the other keys reach the policy as given (float32, not clipped) and their statistics never move;
    the normalized ones are exactly as with every key normalized."""
    import pytest

    rng = np.random.default_rng(3)
    s, g = rng.normal(5, 3, size=(200, 3)), rng.normal(0, 40, size=(200, 2))
    every = ObsNormalizer({"state": (3,), "goal": (2,)}, clip=2.0)
    some = ObsNormalizer({"state": (3,), "goal": (2,)}, clip=2.0, keys=frozenset({"state"}))
    for norm in (every, some):
        norm.update({"state": s, "goal": g})
    out, ref = some.normalize({"state": s, "goal": g}), every.normalize({"state": s, "goal": g})
    np.testing.assert_array_equal(out["state"], ref["state"])
    assert out["goal"].dtype == np.float32 and np.abs(out["goal"]).max() > 2.0  # not clipped
    np.testing.assert_array_equal(out["goal"], g.astype(np.float32))
    np.testing.assert_array_equal(some.stats["goal"].mean, 0.0)
    assert some.stats["goal"].count < 1 and some.stats["state"].count > 1
    with pytest.raises(ValueError, match="'terrain'.*'goal', 'state'"):
        ObsNormalizer({"state": (3,), "goal": (2,)}, keys=frozenset({"terrain"}))
    with pytest.raises(ValueError, match="Box"):
        ObsNormalizer((3,), keys=frozenset({"state"}))


def test_running_mean_std_one_by_one_is_the_general_formula_to_the_last_bit():
    # The batch-of-one path drops a multiplication by 1 and an addition of 0 from Chan et al.'s formula; a run's
    # normalizer statistics (and so its resume) must not move by a bit.
    def general(mean, var, count, x):
        batch_mean, batch_var, batch_count = x.mean(axis=0), x.var(axis=0), x.shape[0]
        delta = batch_mean - mean
        total = count + batch_count
        m2 = var * count + batch_var * batch_count + delta**2 * count * batch_count / total
        return mean + delta * batch_count / total, m2 / total, total

    rng = np.random.default_rng(3)
    rms = RunningMeanStd((5,))
    mean, var, count = rms.mean.copy(), rms.var.copy(), rms.count
    for x in rng.standard_normal((300, 1, 5)) * rng.uniform(0.1, 50, 5) + 7:
        rms.update(x)
        mean, var, count = general(mean, var, count, x)
        np.testing.assert_array_equal(rms.mean, mean)
        np.testing.assert_array_equal(rms.var, var)
        assert rms.count == count
