"""The ant goal tasks: goals inside their arc, re-sampled on reach, progress rewarded, goal frames."""

from __future__ import annotations

import gymnasium as gym
import mujoco
import numpy as np
import pytest

from hatrl.envs import ANT_GOAL_ARCS


def _in_arc(theta: float, arc: tuple[float, float]) -> bool:
    lo, hi = arc
    return lo - 1e-9 <= lo + (theta - lo) % (2 * np.pi) <= hi + 1e-9


@pytest.mark.parametrize("name", list(ANT_GOAL_ARCS))
def test_goals_are_drawn_inside_their_arc(name: str) -> None:
    arc = ANT_GOAL_ARCS[name]
    env = gym.make(f"hatrl/{name}-v0")
    assert env.unwrapped.goal_arc == arc
    thetas = []
    for seed in range(40):
        obs, _ = env.reset(seed=seed)
        assert np.linalg.norm(obs["goal"]) == pytest.approx(5.0)
        thetas.append(np.arctan2(obs["goal"][1], obs["goal"][0]))
    assert all(_in_arc(t, arc) for t in thetas)
    # and they fill the arc, not a corner of it
    spread = np.ptp(np.unwrap(np.asarray(thetas) - arc[0]))
    assert spread > 0.7 * (arc[1] - arc[0])


def test_reaching_the_goal_pays_the_bonus_and_draws_the_next_goal() -> None:
    env = gym.make("hatrl/AntContinuousGoal-v0")
    env.reset(seed=0)
    u = env.unwrapped
    old_goal = u.goal.copy()
    u.data.qpos[:2] = old_goal  # place the torso at the goal
    mujoco.mj_forward(u.model, u.data)
    obs, reward, _, _, info = env.step(np.zeros(8))
    assert info["goal_reached"] and info["goals_reached"] == 1 and u.goals_reached == 1
    assert info["reward_reach"] == 10.0
    assert not np.allclose(u.goal, old_goal)
    new_delta = u.goal - u.data.qpos[:2]
    assert np.linalg.norm(new_delta) == pytest.approx(5.0, abs=0.05)  # drawn from the torso's new position
    assert _in_arc(np.arctan2(new_delta[1], new_delta[0]), ANT_GOAL_ARCS["AntContinuousGoal"])
    np.testing.assert_allclose(obs["goal"], new_delta)
    np.testing.assert_array_equal(u.model.site_pos[u._goal_site, :2], u.goal)  # the marker follows
    np.testing.assert_array_equal(u.data.site_xpos[u._goal_site, :2], u.goal)  # in the frame drawn now, too
    _, _, _, _, info = env.step(np.zeros(8))
    assert not info["goal_reached"] and info["reward_reach"] == 0.0


def test_progress_towards_the_goal_is_rewarded_and_away_penalised() -> None:
    env = gym.make("hatrl/AntContinuousGoal-v0")
    signs = []
    for direction in (+1.0, -1.0):
        env.reset(seed=0)
        u = env.unwrapped
        unit = (u.goal - u.data.qpos[:2]) / np.linalg.norm(u.goal - u.data.qpos[:2])
        u.data.qvel[:2] = direction * 2.0 * unit  # slide the torso towards / away from the goal
        _, _, _, _, info = env.step(np.zeros(8))
        signs.append(np.sign(info["reward_progress"]))
        assert info["reward_survive"] == 1.0 and info["reward_ctrl"] == 0.0
    assert signs == [1.0, -1.0]


def test_a_flipped_ant_terminates() -> None:
    env = gym.make("hatrl/AntContinuousGoal-v0")
    env.reset(seed=0)
    u = env.unwrapped
    u.data.qpos[3:7] = [0.0, 1.0, 0.0, 0.0]  # upside down (180 deg about x)
    u.data.qpos[2] = 0.5
    mujoco.mj_forward(u.model, u.data)
    _, _, terminated, _, info = env.step(np.zeros(8))
    assert terminated and info["reward_survive"] == 0.0


def test_heading_frame_rotates_the_goal_by_the_torso_yaw() -> None:
    world = gym.make("hatrl/AntContinuousGoal-v0").unwrapped
    heading = gym.make("hatrl/AntContinuousGoal-v0", goal_frame="heading").unwrapped
    for env in (world, heading):
        env.reset(seed=4)
        env.data.qpos[3:7] = [np.cos(np.pi / 4), 0.0, 0.0, np.sin(np.pi / 4)]  # yaw +90 deg
        mujoco.mj_forward(env.model, env.data)
    dx, dy = world._get_obs()["goal"]
    np.testing.assert_allclose(heading._get_obs()["goal"], [dy, -dx], atol=1e-12)


def test_the_goal_marker_is_where_the_goal_is_from_the_first_frame() -> None:
    """A renderer reads ``data.site_xpos``, which MuJoCo updates from ``model.site_pos`` only at the next step:
    every clip's first frame showed the marker at the previous episode's goal (or at the model's default)."""
    env = gym.make("hatrl/TransAntContinuousGoal-v0")
    u = env.unwrapped
    for seed in range(3):
        env.reset(seed=seed)
        np.testing.assert_array_equal(u.data.site_xpos[u._goal_site, :2], u.goal)
        np.testing.assert_allclose(u.data.site_xpos[u._goal_site], u.model.site_pos[u._goal_site])
        probe = mujoco.MjData(u.model)  # what MuJoCo itself computes for this state
        probe.qpos[:], probe.qvel[:] = u.data.qpos, u.data.qvel
        mujoco.mj_kinematics(u.model, probe)
        np.testing.assert_array_equal(probe.site_xpos, u.data.site_xpos)
