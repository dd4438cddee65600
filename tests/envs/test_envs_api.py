"""Gymnasium API conformance of every hatrl task: check_env, spaces as documented, rewards, determinism."""

from __future__ import annotations

import math
import re
import warnings

import gymnasium as gym
import mujoco
import numpy as np
import pytest
from envtools import ALL_IDS, ANT_IDS, TERRAIN_IDS
from gymnasium.utils.env_checker import check_env

from hatrl.envs import ANT_GOAL_ARCS, MAX_EPISODE_STEPS, FlattenStateGoal, make, register_envs

# (state, goal) sizes, as the class docstrings state them
SIZES = {
    **{i: (27, 2) for i in ANT_IDS},
    "hatrl/WalkerTerrain-v0": (17, 11),
    "hatrl/WalkerHalfSlope-v0": (17, 11),
    "hatrl/HalfCheetahWall-v0": (17, 16),
    "hatrl/HalfCheetahTerrace-v0": (17, 17),
}


def test_every_task_is_registered_once_and_idempotently() -> None:
    assert sorted(SIZES) == sorted(ALL_IDS)
    assert {f"hatrl/{n}-v0" for n in ANT_GOAL_ARCS} <= set(ALL_IDS)
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        register_envs()
    for env_id in ALL_IDS:
        assert gym.spec(env_id).max_episode_steps == MAX_EPISODE_STEPS == 1000


@pytest.mark.parametrize("env_id", ALL_IDS)
def test_check_env_passes_without_warnings(env_id: str) -> None:
    env = gym.make(env_id)
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        check_env(env.unwrapped, skip_render_check=True)
    env.close()


@pytest.mark.parametrize("env_id", ALL_IDS)
def test_spaces_match_the_docstring(env_id: str) -> None:
    env = gym.make(env_id)
    n_state, n_goal = SIZES[env_id]
    assert env.observation_space["state"].shape == (n_state,)
    assert env.observation_space["goal"].shape == (n_goal,)
    doc = type(env.unwrapped).__doc__
    assert f'`Dict("state": Box({n_state},), "goal": Box({n_goal},))`' in doc
    for section in ("Description", "Action Space", "Observation Space", "Rewards", "Starting State",
                    "Episode End", "Arguments", "Version History"):
        assert f"## {section}" in doc, section
    obs, _ = env.reset(seed=0)
    assert obs["state"].shape == (n_state,) and obs["goal"].shape == (n_goal,)
    assert env.action_space.shape == ((8,) if env_id in ANT_IDS else (6,))


@pytest.mark.parametrize("env_id", ALL_IDS)
def test_reward_is_the_sum_of_its_documented_terms(env_id: str) -> None:
    env = gym.make(env_id)
    env.reset(seed=1)
    doc = type(env.unwrapped).__doc__
    rng = np.random.default_rng(0)
    for _ in range(60):
        _, reward, term, trunc, info = env.step(rng.uniform(-1, 1, env.action_space.shape))
        terms = {k: v for k, v in info.items() if k.startswith("reward_")}
        assert len(terms) >= 3
        assert all(f"`{k}`" in doc for k in terms), "every reward term is documented"
        assert reward == pytest.approx(math.fsum(terms.values()), rel=1e-12, abs=1e-12)
        if term or trunc:
            env.reset()


@pytest.mark.parametrize("env_id", ALL_IDS)
def test_seeded_reset_and_step_are_deterministic(env_id: str) -> None:
    actions = np.random.default_rng(0).uniform(-1, 1, (40, 8 if env_id in ANT_IDS else 6))
    runs = []
    for _ in range(2):
        env = gym.make(env_id)
        obs, _ = env.reset(seed=123)
        steps = [env.step(a)[:2] for a in actions]
        runs.append((obs, steps))
    (o1, s1), (o2, s2) = runs
    assert all(np.array_equal(o1[k], o2[k]) for k in o1)
    for (a, r), (b, q) in zip(s1, s2, strict=True):
        assert r == q and all(np.array_equal(a[k], b[k]) for k in a)


@pytest.mark.parametrize("env_id", ANT_IDS[:1] + TERRAIN_IDS)
def test_state_carries_no_global_xy(env_id: str) -> None:
    """Moving the torso in x (and y for the ant) over flat ground leaves `state` unchanged."""
    env = gym.make(env_id)
    env.reset(seed=0)
    u = env.unwrapped
    for _ in range(5):
        env.step(np.zeros(env.action_space.shape))
    before = u._get_obs()["state"]
    u.data.qpos[0] += 0.7  # terrain tasks: flat ground for x < 2 m
    if env_id in ANT_IDS:
        u.data.qpos[1] -= 3.1
    mujoco.mj_forward(u.model, u.data)
    np.testing.assert_array_equal(u._get_obs()["state"], before)


def test_flat_variant_concatenates_state_then_goal() -> None:
    env = make("hatrl/HalfCheetahTerrace-v0", flat=True)
    assert isinstance(env, FlattenStateGoal)
    assert env.observation_space.shape == (17 + 17,)
    obs, _ = env.reset(seed=0)
    u = env.unwrapped
    np.testing.assert_array_equal(obs[env.goal_slice][-1], u.target_speed)
    assert env.observation_space.contains(obs)
    dict_obs = gym.make("hatrl/HalfCheetahTerrace-v0").reset(seed=0)[0]
    np.testing.assert_array_equal(obs, np.concatenate((dict_obs["state"], dict_obs["goal"])))


BAD_KWARGS = [
    ("hatrl/AntContinuousGoal-v0", {"goal_arc": (1.0, -1.0)}, "inverted"),
    ("hatrl/AntContinuousGoal-v0", {"goal_arc": (0.0, 7.0)}, "full turn"),
    ("hatrl/AntContinuousGoal-v0", {"goal_radius": -1.0}, "goal_radius must be > 0"),
    ("hatrl/AntContinuousGoal-v0", {"reach_radius": 6.0}, "reach_radius must lie in"),
    ("hatrl/AntContinuousGoal-v0", {"goal_frame": "torso"}, "'world' or 'heading'"),
    ("hatrl/WalkerTerrain-v0", {"slope_range_deg": (10.0, -10.0)}, "inverted"),
    ("hatrl/WalkerTerrain-v0", {"plane_length_range": (-1.0, 2.0)}, "lower end"),
    ("hatrl/WalkerHalfSlope-v0", {"drop_range": (-0.2, 0.1)}, "lower end"),
    ("hatrl/WalkerTerrain-v0", {"height_limit": 0.5}, "raise it above"),
    ("hatrl/HalfCheetahWall-v0", {"wall_spacing_range": (-3.0, 5.0)}, "lower end"),
    ("hatrl/HalfCheetahWall-v0", {"wall_height_range": (0.4, 0.2)}, "inverted"),
    ("hatrl/HalfCheetahWall-v0", {"wall_thickness": 0.1}, "hide between two samples"),
    ("hatrl/HalfCheetahTerrace-v0", {"step_height_range": (0.3, 0.1)}, "inverted"),
    ("hatrl/HalfCheetahTerrace-v0", {"target_speed_range": (-1.0, 2.0)}, "lower end"),
    ("hatrl/HalfCheetahTerrace-v0", {"lookahead": (1.0, 0.5)}, "increasing"),
]


@pytest.mark.parametrize(("env_id", "kwargs", "message"), BAD_KWARGS)
def test_bad_keywords_raise_a_clear_error(env_id: str, kwargs: dict, message: str) -> None:
    with pytest.raises(ValueError, match=re.escape(message)):
        gym.make(env_id, **kwargs)


@pytest.mark.parametrize("env_id", [ALL_IDS[0], "hatrl/WalkerHalfSlope-v0", "hatrl/HalfCheetahWall-v0"])
def test_rgb_array_rendering_follows_the_terrain(env_id: str) -> None:
    env = gym.make(env_id, render_mode="rgb_array", width=96, height=96)
    env.reset(seed=0)
    frame = env.render()
    assert frame.shape == (96, 96, 3) and frame.dtype == np.uint8 and frame.std() > 5
    env.reset(seed=1)  # a new terrain is re-uploaded to the open context
    assert env.render().shape == (96, 96, 3)
    env.close()


@pytest.mark.parametrize("env_id", ALL_IDS)
def test_non_finite_actions_are_an_error_and_out_of_range_ones_are_clipped(env_id: str) -> None:
    """NaN/inf: a ValueError, not a MuJoCo warning and a NaN reward; a finite action outside the Box steps (and
    costs) exactly as the clipped action, as the Action Space sections say."""
    envs = [gym.make(env_id) for _ in range(2)]
    for env in envs:
        env.reset(seed=3)
    n = envs[0].action_space.shape[0]
    for bad in (np.nan, np.inf, -np.inf):
        a = np.zeros(n, np.float32)
        a[n // 2] = bad
        with pytest.raises(ValueError, match="finite"):
            envs[0].step(a)
    big = np.linspace(-1e9, 1e9, n).astype(np.float32)
    obs_big, r_big, *_, info_big = envs[0].step(big)
    obs_clip, r_clip, *_, info_clip = envs[1].step(np.clip(big, -1.0, 1.0))
    assert math.isfinite(r_big) and r_big == r_clip
    assert all(np.array_equal(obs_big[k], obs_clip[k]) for k in obs_big)
    assert {k: v for k, v in info_big.items() if k.startswith("reward_")} == \
        {k: v for k, v in info_clip.items() if k.startswith("reward_")}
