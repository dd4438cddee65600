"""GAE and returns against a hand-worked case with one truncated and one terminated episode."""

import numpy as np
import pytest
import torch

from hatrl.algos.gae import compute_gae
from hatrl.algos.ppo import PPO
from hatrl.algos.schedules import Schedule
from hatrl.policies.gaussian import GaussianPolicy
from hatrl.vec import make_vector_env
from tests.conftest import tiny_config


def test_gae_hand_worked_truncated_and_terminated():
    # t:        0    1 (truncated, V(final)=10)    2    3 (terminated)    4 (rollout ends, V(s_5)=3)
    rewards = np.array([1, 2, 3, 4, 5], np.float32)[:, None]
    values = np.array([0.5, 1, 1.5, 2, 2.5], np.float32)[:, None]
    next_values = np.array([1.0, 10.0, 2.0, 123.0, 3.0], np.float32)[:, None]  # 123: ignored (terminated)
    terminated = np.array([0, 0, 0, 1, 0], bool)[:, None]
    episode_end = np.array([0, 1, 0, 1, 0], bool)[:, None]
    adv, ret = compute_gae(rewards, values, next_values, terminated, episode_end, gamma=0.9, gae_lambda=0.5)
    # deltas: 1+.9*1-.5=1.4 | 2+.9*10-1=10 | 3+.9*2-1.5=3.3 | 4-2=2 | 5+.9*3-2.5=5.2
    # A_4=5.2; A_3=2 (end); A_2=3.3+.45*2=4.2; A_1=10 (end); A_0=1.4+.45*10=5.9
    np.testing.assert_allclose(adv[:, 0], [5.9, 10.0, 4.2, 2.0, 5.2], rtol=1e-6)
    np.testing.assert_allclose(ret[:, 0], [6.4, 11.0, 5.7, 4.0, 7.7], rtol=1e-6)


def test_gae_lambda_one_gives_discounted_returns():
    rng = np.random.default_rng(0)
    r = rng.normal(size=(6, 2)).astype(np.float32)
    v = rng.normal(size=(6, 2)).astype(np.float32)
    nv = np.concatenate([v[1:], np.zeros((1, 2), np.float32)])
    z = np.zeros((6, 2), bool)
    _, ret = compute_gae(r, v, nv, z, z, gamma=0.5, gae_lambda=1.0)
    expected = np.zeros(2)
    for t in range(5, -1, -1):
        expected = r[t] + 0.5 * expected
        np.testing.assert_allclose(ret[t], expected, rtol=1e-5)


class _ValueIsTime(GaussianPolicy):
    """V(s) = s[0] (the CounterEnv's step counter), to see exactly which state the engine bootstraps from."""

    def value(self, obs, state):
        return obs[:, 0].clone()

    def act(self, obs, state, deterministic=False):
        step = super().act(obs, state, deterministic)
        step.value = obs[:, 0].clone()
        return step


@pytest.mark.parametrize("terminate_at,expected_extra", [(None, 5.0), (5, 0.0)])
def test_engine_bootstraps_truncation_from_final_obs_not_termination(terminate_at, expected_extra):
    """gamma = lambda = 1, reward 1 per step, episodes of 5 steps: the return from step t is (5 - t) plus
    V(final obs) = 5 when truncated by the time limit, plus nothing when terminated."""
    cfg = tiny_config("hatrl_test/Counter-v0", env_kwargs={} if terminate_at is None else {"terminate_at": 5},
                      ppo=dict(n_steps=20, minibatch_size=20, gamma=1.0, gae_lambda=1.0, norm_obs=False,
                               norm_reward=False))
    envs = make_vector_env(cfg.task, 2, "sync", cfg.env_kwargs)
    policy = _ValueIsTime(envs.single_observation_space, envs.single_action_space)
    eng = PPO(cfg.ppo, policy, envs, Schedule(), num_updates=cfg.num_updates)
    eng.reset(0)
    batch = eng.collect()
    t = batch.obs[:, 0]
    torch.testing.assert_close(batch.returns, (5.0 - t) + expected_extra)
    envs.close()
