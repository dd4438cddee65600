"""AntContinuousGoal and its arcs: the ant walks to goal after goal, each drawn in a direction arc."""

from __future__ import annotations

from os import path
from typing import Literal

import mujoco
import numpy as np
from gymnasium import utils
from gymnasium.envs.mujoco.mujoco_env import MujocoEnv
from gymnasium.spaces import Dict
from numpy.typing import NDArray

from hatrl.envs.common import ASSETS, OBS_LIMIT, ActionLimits, obs_box
from hatrl.envs.terrain import check_range

DEFAULT_CAMERA_CONFIG = {"type": mujoco.mjtCamera.mjCAMERA_TRACKING, "trackbodyid": 1,
                         "distance": 12.0, "elevation": -50.0}
"""The camera follows the torso (Gymnasium's default camera stays where it starts)."""


class AntGoalEnv(MujocoEnv, utils.EzPickle):
    r"""
    ## Description
    Gymnasium's Ant (4 legs, 8 actuated hinges) walks to a goal `goal_radius` metres from its torso in
    direction θ ~ U(`goal_arc`), θ measured from +x (the ant's initial heading), counter-clockwise. Once the
    torso is within `reach_radius` of the goal it earns `reach_reward`, the next goal is drawn the same way
    from the torso's current position, and the episode goes on. The arc is what the tasks differ in:
    `hatrl/AntContinuousGoal-v0` uses [-π/2, π/2], `hatrl/TransAntContinuousGoal-v0` [5π/6, 7π/6] (behind),
    and the transfer-range arcs `hatrl/AntArcPretrain-v0`, `hatrl/AntArc1-v0` ... `AntArc4-v0` those of
    `hatrl.envs.ANT_GOAL_ARCS`. Goals come from `self.np_random`, so `reset(seed=s)` reproduces them. A red
    disc (a visual-only site) marks the current goal. Built on Gymnasium's `ant.xml`.

    ## Action Space
    `Box(-1, 1, (8,), float32)`: torques (gear 150) on the hips and ankles, in Ant-v5's order. An action outside
    the box is clipped to it (the control cost is that of the clipped action); a NaN or infinite entry raises a
    ValueError.

    ## Observation Space
    `Dict("state": Box(27,), "goal": Box(2,))`, float64, every entry clipped to ±`OBS_LIMIT` (1000).
    - `state` (27): qpos[2:] (torso z, torso orientation quaternion w, x, y, z, eight joint angles) and qvel
      (torso linear velocity in the world frame, angular velocity in the torso frame, eight joint rates).
      No global x, y.
    - `goal` (2): (goal - torso) x, y displacement in metres. With `goal_frame="world"` (default) in the
      world frame: the arcs are world directions and `state` carries the torso's full orientation, so state
      and goal together are complete, and a goal behind the *initial* heading stays behind however the ant
      has turned (the transfer gap the paper measures). `goal_frame="heading"` rotates it by the torso's
      yaw instead (x along the torso's heading, z up), which makes every arc look alike after one turn.

    ## Rewards
    reward = `reward_progress` + `reward_reach` + `reward_survive` + `reward_ctrl` + `reward_contact` (each
    in `info`):
    - `reward_progress` = `progress_reward_weight` * (d_before - d_after) / dt, the speed towards the current
      goal (d: torso-goal distance), Ant-v5's forward reward turned towards the goal;
    - `reward_reach` = `reach_reward` on the step the goal is reached;
    - `reward_survive` = `healthy_reward` while healthy;
    - `reward_ctrl` = -`ctrl_cost_weight` * sum(action²); `reward_contact` = -`contact_cost_weight` *
      sum(clip(cfrc_ext, `contact_force_range`)²) (Ant-v5's terms and weights).

    ## Starting State
    Ant-v5's: the standing pose at the origin with U(±`reset_noise_scale`) noise on qpos and
    N(0, scale²) on qvel; the first goal is drawn from the torso's position after that noise.

    ## Episode End
    - Termination (`terminate_when_unhealthy`): the torso z leaves `healthy_z_range` (Ant-v5's), or the ant
      flips: the torso's up axis has a world-z component below `healthy_min_up` (it cannot right itself).
    - Truncation: after 1000 steps (TimeLimit). Goals never end the episode.

    ## Arguments
    - `goal_arc=(-π/2, π/2)`: goal direction range (rad, lo <= hi, hi - lo <= 2π).
    - `goal_radius=5.0`: distance of each new goal (m), from the paper.
    - `reach_radius=0.5`: torso-goal distance that counts as reached (m). About the ant's own reach, so it
      must steer onto the goal, not pass it by.
    - `goal_frame="world"`: frame of `goal`, see Observation Space.
    - `progress_reward_weight=1.0`, `reach_reward=10.0`: see Rewards. The bonus is 10% of a goal's progress
      reward (5 m / dt = 100): a reward for finishing, not a lottery that drowns the dense signal.
    - `healthy_reward=1.0`, `ctrl_cost_weight=0.5`, `contact_cost_weight=5e-4`, `contact_force_range=(-1, 1)`:
      see Rewards; Ant-v5's values, known to be learnable with PPO.
    - `terminate_when_unhealthy=True`, `healthy_z_range=(0.2, 1.0)`, `healthy_min_up=0.0`: see Episode End.
    - `reset_noise_scale=0.1`, `frame_skip=5`: see Starting State; dt = 0.05 s as Ant-v5.

    ## Version History
    * v0: first version (hatrl).
    """

    metadata = {"render_modes": ["human", "rgb_array", "depth_array", "rgbd_tuple"]}
    skill_key = "goals_reached"
    """The info entry that measures the task's skill at an episode's last step (training logs its mean as
    ``episode_skill_mean``)."""

    def __init__(
        self,
        goal_arc: tuple[float, float] = (-np.pi / 2, np.pi / 2),
        goal_radius: float = 5.0,
        reach_radius: float = 0.5,
        goal_frame: Literal["world", "heading"] = "world",
        progress_reward_weight: float = 1.0,
        reach_reward: float = 10.0,
        healthy_reward: float = 1.0,
        ctrl_cost_weight: float = 0.5,
        contact_cost_weight: float = 5e-4,
        contact_force_range: tuple[float, float] = (-1.0, 1.0),
        terminate_when_unhealthy: bool = True,
        healthy_z_range: tuple[float, float] = (0.2, 1.0),
        healthy_min_up: float = 0.0,
        reset_noise_scale: float = 0.1,
        frame_skip: int = 5,
        default_camera_config: dict = DEFAULT_CAMERA_CONFIG,
        **kwargs,
    ) -> None:
        utils.EzPickle.__init__(
            self, goal_arc, goal_radius, reach_radius, goal_frame, progress_reward_weight, reach_reward,
            healthy_reward, ctrl_cost_weight, contact_cost_weight, contact_force_range, terminate_when_unhealthy,
            healthy_z_range, healthy_min_up, reset_noise_scale, frame_skip, default_camera_config, **kwargs,
        )
        check_range("goal_arc", goal_arc)
        if goal_arc[1] - goal_arc[0] > 2 * np.pi + 1e-12:
            raise ValueError(f"goal_arc={goal_arc!r} is wider than a full turn: keep hi - lo <= 2*pi")
        if not goal_radius > 0:
            raise ValueError(f"goal_radius must be > 0 m (distance of each new goal), got {goal_radius!r}")
        if not 0 < reach_radius < goal_radius:
            raise ValueError(f"reach_radius must lie in (0, goal_radius={goal_radius!r}), got {reach_radius!r}")
        if goal_frame not in ("world", "heading"):
            raise ValueError(f"goal_frame must be 'world' or 'heading', got {goal_frame!r}")
        check_range("healthy_z_range", healthy_z_range, allow_equal=False)
        check_range("contact_force_range", contact_force_range)
        if reset_noise_scale < 0:
            raise ValueError(f"reset_noise_scale must be >= 0, got {reset_noise_scale!r}")
        self.goal_arc = (float(goal_arc[0]), float(goal_arc[1]))
        self._goal_radius = goal_radius
        self._reach_radius = reach_radius
        self._goal_frame = goal_frame
        self._progress_reward_weight = progress_reward_weight
        self._reach_reward = reach_reward
        self._healthy_reward = healthy_reward
        self._ctrl_cost_weight = ctrl_cost_weight
        self._contact_cost_weight = contact_cost_weight
        self._contact_force_range = contact_force_range
        self._terminate_when_unhealthy = terminate_when_unhealthy
        self._healthy_z_range = healthy_z_range
        self._healthy_min_up = healthy_min_up
        self._reset_noise_scale = reset_noise_scale
        self.goal = np.array([goal_radius, 0.0])
        self.goals_reached = 0

        MujocoEnv.__init__(self, path.join(ASSETS, "ant_goal.xml"), frame_skip, observation_space=None,
                           default_camera_config=default_camera_config, **kwargs)
        self.metadata = {**type(self).metadata, "render_fps": int(np.round(1.0 / self.dt))}
        self._goal_site = mujoco.mj_name2id(self.model, mujoco.mjtObj.mjOBJ_SITE, "goal")
        self._action_limits = ActionLimits(self.action_space)
        self.observation_space = Dict({
            "state": obs_box(self.model.nq - 2 + self.model.nv),
            "goal": obs_box(2),
        })

    # ---- task
    @property
    def torso_xy(self) -> NDArray[np.float64]:
        return self.data.qpos[:2].copy()

    def _draw_goal(self) -> None:
        theta = self.np_random.uniform(*self.goal_arc)
        self._set_goal(self.torso_xy + self._goal_radius * np.array([np.cos(theta), np.sin(theta)]))

    def _set_goal(self, goal: NDArray[np.float64]) -> None:
        self.goal = np.asarray(goal, dtype=np.float64).copy()
        self.model.site_pos[self._goal_site, :2] = self.goal
        # and where a renderer reads it: MuJoCo computes data.site_xpos from model.site_pos only in its next
        # mj_forward/mj_step, so the frame right after a reset (or a goal reached) showed the old goal's marker.
        # The site hangs from the world body, unrotated: its world position is its model position.
        self.data.site_xpos[self._goal_site, :2] = self.goal

    @property
    def is_healthy(self) -> bool:
        q = self.data.qpos
        up = 1.0 - 2.0 * (q[4] ** 2 + q[5] ** 2)  # world z of the torso's z axis, from quaternion (w,x,y,z)
        lo, hi = self._healthy_z_range
        return bool(np.isfinite(self.state_vector()).all() and lo <= q[2] <= hi and up >= self._healthy_min_up)

    def _get_obs(self) -> dict[str, NDArray[np.float64]]:
        q = self.data.qpos
        delta = self.goal - q[:2]
        if self._goal_frame == "heading":
            w, x, y, z = q[3:7]
            yaw = np.arctan2(2 * (w * z + x * y), 1 - 2 * (y * y + z * z))
            c, s = np.cos(yaw), np.sin(yaw)
            delta = np.array([c * delta[0] + s * delta[1], -s * delta[0] + c * delta[1]])
        state = np.concatenate((q[2:], self.data.qvel))
        return {"state": np.clip(state, -OBS_LIMIT, OBS_LIMIT), "goal": np.clip(delta, -OBS_LIMIT, OBS_LIMIT)}

    # ---- gymnasium API
    def reset_model(self) -> dict[str, NDArray[np.float64]]:
        noise = self._reset_noise_scale
        qpos = self.init_qpos + self.np_random.uniform(-noise, noise, size=self.model.nq)
        qvel = self.init_qvel + noise * self.np_random.standard_normal(self.model.nv)
        self.set_state(qpos, qvel)
        self.goals_reached = 0
        self._draw_goal()
        return self._get_obs()

    def _get_reset_info(self) -> dict:
        return {"x_position": float(self.data.qpos[0]), "y_position": float(self.data.qpos[1]),
                "goal": self.goal.copy(), "distance_to_goal": float(np.linalg.norm(self.goal - self.torso_xy)),
                "goals_reached": 0}

    def step(self, action: NDArray[np.float32]) -> tuple[dict, float, bool, bool, dict]:
        action = self._action_limits(action)
        d_before = float(np.linalg.norm(self.goal - self.torso_xy))
        self.do_simulation(action, self.frame_skip)
        d_after = float(np.linalg.norm(self.goal - self.torso_xy))
        reached = d_after <= self._reach_radius
        contact = np.clip(self.data.cfrc_ext, *self._contact_force_range)
        healthy = self.is_healthy  # once: moving the goal below does not move the ant
        terms = {
            "reward_progress": self._progress_reward_weight * (d_before - d_after) / self.dt,
            "reward_reach": self._reach_reward * reached,
            "reward_survive": self._healthy_reward * healthy,
            "reward_ctrl": -self._ctrl_cost_weight * float(np.sum(np.square(action))),
            "reward_contact": -self._contact_cost_weight * float(np.sum(np.square(contact))),
        }
        reward = float(sum(terms.values()))
        if reached:
            self.goals_reached += 1
            self._draw_goal()
        terminated = bool(self._terminate_when_unhealthy and not healthy)
        info = {"x_position": float(self.data.qpos[0]), "y_position": float(self.data.qpos[1]),
                "goal": self.goal.copy(), "distance_to_goal": float(np.linalg.norm(self.goal - self.torso_xy)),
                "goal_reached": reached, "goals_reached": self.goals_reached, **terms}
        if self.render_mode == "human":
            self.render()
        return self._get_obs(), reward, terminated, False, info

    # ---- snapshot protocol (see hatrl.envs.__init__)
    def hatrl_get_state(self) -> dict:
        """Per-episode state beyond MuJoCo's physics state: goal, goal counter, solver warm start."""
        return {"goal": self.goal.copy(), "goals_reached": int(self.goals_reached),
                "qacc_warmstart": self.data.qacc_warmstart.copy()}

    def hatrl_set_state(self, state: dict) -> None:
        """Restore :meth:`hatrl_get_state`'s output (moves the goal marker too)."""
        self._set_goal(state["goal"])
        self.goals_reached = int(state["goals_reached"])
        self.data.qacc_warmstart[:] = state["qacc_warmstart"]
