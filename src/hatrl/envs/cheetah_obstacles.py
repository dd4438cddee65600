"""HalfCheetahWall and HalfCheetahTerrace: the halfcheetah over walls, and over terraces at a target speed."""

from __future__ import annotations

import math
from collections.abc import Sequence

import mujoco
import numpy as np
from gymnasium import utils
from numpy.typing import NDArray

from hatrl.envs.planar import PlanarTerrainEnv
from hatrl.envs.terrain import Terrain, check_range, terraces, walls

CHEETAH_LOOKAHEAD: tuple[float, ...] = tuple(np.round(np.arange(0.0, 3.01, 0.2), 6))
"""Distances ahead of the torso (m) at which the terrain is observed: 16 points, 0 to 3 m."""

WINDOW = (1.3, 2.2)
"""Collision boxes are loaded for [x - 1.3, x + 2.2] around the torso: the body reaches ~1.1 m either way and
runs up to ~0.75 m in one step at 15 m/s."""
DEFAULT_CAMERA_CONFIG = {"type": mujoco.mjtCamera.mjCAMERA_TRACKING, "trackbodyid": 1,
                         "distance": 8.0, "elevation": -25.0}
"""The camera follows the torso (Gymnasium's default camera stays where it starts)."""

_COMMON_DOC = """
    ## Action Space
    `Box(-1, 1, (6,), float32)`: torques on bthigh, bshin, bfoot, fthigh, fshin, ffoot (HalfCheetah-v5's). An
    action outside the box is clipped to it (the control cost is that of the clipped action); a NaN or infinite
    entry raises a ValueError.

    ## Starting State
    HalfCheetah-v5's pose at x=0 with U(±`reset_noise_scale`) noise on qpos and N(0, scale²) on qvel, on flat
    ground (the first obstacle is at least 3 m ahead).

    ## Episode End
    - Termination (`terminate_when_unhealthy`): the pitch leaves `healthy_pitch_range` (it flipped: stock
      HalfCheetah never terminates, but a cheetah thrown on its back by an obstacle cannot recover), or it
      runs backwards off the strip's start (5 m behind the origin).
    - Truncation: within max(lookahead) + 1 m of the strip's far end (`terrain_length` m), and after 1000
      steps (TimeLimit).
"""


class _CheetahTerrainEnv(PlanarTerrainEnv):
    """Shared HalfCheetah parts: model, observation layout, health, control cost."""

    xml_file = "cheetah_terrain.xml"
    total_mass = 14.0  # half_cheetah.xml's settotalmass

    def __init__(
        self,
        *,
        healthy_reward: float,
        ctrl_cost_weight: float,
        terminate_when_unhealthy: bool,
        healthy_pitch_range: tuple[float, float],
        lookahead: Sequence[float],
        terrain_length: float,
        height_limit: float,
        n_slots: int,
        reset_noise_scale: float,
        frame_skip: int,
        default_camera_config: dict,
        **kwargs,
    ) -> None:
        check_range("healthy_pitch_range", healthy_pitch_range, allow_equal=False)
        self._healthy_reward = healthy_reward
        self._ctrl_cost_weight = ctrl_cost_weight
        self._terminate_when_unhealthy = terminate_when_unhealthy
        self._healthy_pitch_range = healthy_pitch_range
        PlanarTerrainEnv.__init__(
            self, frame_skip, lookahead=lookahead, terrain_length=terrain_length, height_limit=height_limit,
            n_slots=n_slots, window=WINDOW, reset_noise_scale=reset_noise_scale, qvel_clip=np.inf,
            default_camera_config=default_camera_config, **kwargs,
        )

    def _healthy(self, height: float) -> bool:
        lo, hi = self._healthy_pitch_range  # NaN anywhere reaches the pitch and fails the comparison
        return bool(lo < self._qpos[2] < hi)

    def _common_terms(self, action: NDArray[np.float32], healthy: bool) -> dict[str, float]:
        return {
            "reward_survive": self._healthy_reward * healthy,
            "reward_ctrl": -self._ctrl_cost_weight * float(np.dot(action, action)),
        }


class HalfCheetahWallEnv(_CheetahTerrainEnv, utils.EzPickle):
    __doc__ = r"""
    ## Description
    Gymnasium's HalfCheetah (2-D, 6 actuated hinges) runs forward (+x) over flat ground crossed by walls: one
    every ~U(`wall_spacing_range`) metres, each `wall_thickness` thick and ~U(`wall_height_range`) high, drawn
    at every reset from `self.np_random` (`reset(seed=s)` reproduces them). It has to climb or jump over.
    The walls are MuJoCo boxes on the stock ground plane, loaded around the cheetah before each step and drawn
    as a heightfield (`hatrl.envs.collision`); exact vertical faces. Built on Gymnasium's `half_cheetah.xml`.
    """ + _COMMON_DOC + r"""
    ## Observation Space
    `Dict("state": Box(17,), "goal": Box(16,))`, float64, every entry clipped to ±`OBS_LIMIT` (1000).
    - `state` (17): [0] torso height above the terrain directly below it (m), [1] pitch (rad), [2:8] joint
      angles, [8:17] qvel (x, z velocity, pitch rate, joint rates). No global position.
    - `goal` (16): terrain height at x_torso + d minus the torso's height, for d in `lookahead` (default
      0, 0.2, ..., 3.0 m; at 0.2 m spacing every wall thicker than 0.2 m shows in at least one sample).

    ## Rewards
    reward = `reward_forward` + `reward_survive` + `reward_ctrl` (each in `info`):
    `reward_forward` = `forward_reward_weight` * dx/dt; `reward_survive` = `healthy_reward` while healthy
    (it offsets the control cost, so ending the episode by flipping is never the better deal);
    `reward_ctrl` = -`ctrl_cost_weight` * sum(action²) (HalfCheetah-v5's 0.1). `info` also holds
    `x_position`, `x_velocity`, `height_above_ground` and `obstacles_passed` (walls whose far face is behind
    the torso: the task's skill measure).

    ## Arguments
    - `wall_spacing_range=(3, 5)`: distance between walls (m), from the paper.
    - `wall_height_range=(0.15, 0.35)`: wall heights (m). The legs are ~0.5 m long: the low end is stepped
      over by a high gait, the high end needs a jump.
    - `wall_thickness=0.3`: wall thickness (m); must exceed the lookahead spacing so no wall hides between
      two samples.
    - `wall_ramp=0`: a terrain curriculum within each episode (m; 0: none). With `wall_ramp` > 0 each wall's
      drawn height is scaled by min(1, x / `wall_ramp`), x its near face: bumps at first, growing to the full
      `wall_height_range` over the first `wall_ramp` metres, as the walker's `slope_ramp` does for its slopes.
      The same draws either way (the spacing and every wall beyond the ramp are those drawn), and the low walls
      count in `obstacles_passed` as any wall: judge a policy trained with a ramp on the task without it
      (`hatrl evaluate RUN --task hatrl/HalfCheetahWall-v0`).
    - `forward_reward_weight=1`, `healthy_reward=0.5`, `ctrl_cost_weight=0.1`: see Rewards.
    - `terminate_when_unhealthy=True`, `healthy_pitch_range=(-1.2, 1.2)`: see Episode End. ±69°: a gallop's or
      a jump's pitch stays well inside, a random policy's flip (|pitch| ~3) does not.
    - `lookahead=(0, 0.2, ..., 3.0)`: distances of the terrain samples in `goal` (m).
    - `terrain_reference="torso"`: what the `goal` samples are measured from (`hatrl.envs.planar.TERRAIN_REFERENCES`):
      the torso's height (this observation), or `"ground"`, the terrain under the torso (all 0 on flat ground).
    - `terrain_length=250`, `height_limit=1`: terrain length ahead of x=0 (1000 steps at 5 m/s) and
      elevation bound (m).
    - `reset_noise_scale=0.1`, `frame_skip=5`: see Starting State; dt = 0.05 s as HalfCheetah-v5.

    ## Version History
    * v0: first version (hatrl).
    """

    ground_plane = True

    def __init__(
        self,
        wall_spacing_range: tuple[float, float] = (3.0, 5.0),
        wall_height_range: tuple[float, float] = (0.15, 0.35),
        wall_thickness: float = 0.3,
        forward_reward_weight: float = 1.0,
        healthy_reward: float = 0.5,
        ctrl_cost_weight: float = 0.1,
        terminate_when_unhealthy: bool = True,
        healthy_pitch_range: tuple[float, float] = (-1.2, 1.2),
        lookahead: Sequence[float] = CHEETAH_LOOKAHEAD,
        terrain_length: float = 250.0,
        height_limit: float = 1.0,
        reset_noise_scale: float = 0.1,
        frame_skip: int = 5,
        default_camera_config: dict = DEFAULT_CAMERA_CONFIG,
        wall_ramp: float = 0.0,
        **kwargs,
    ) -> None:
        utils.EzPickle.__init__(
            self, wall_spacing_range, wall_height_range, wall_thickness, forward_reward_weight, healthy_reward,
            ctrl_cost_weight, terminate_when_unhealthy, healthy_pitch_range, lookahead, terrain_length,
            height_limit, reset_noise_scale, frame_skip, default_camera_config, wall_ramp, **kwargs,
        )
        if isinstance(wall_ramp, bool) or not isinstance(wall_ramp, (int, float)) \
                or not (math.isfinite(wall_ramp) and wall_ramp >= 0):
            raise ValueError(f"wall_ramp must be a finite length >= 0 m (0: no ramp), got {wall_ramp!r}")
        self._wall_ramp = float(wall_ramp)
        check_range("wall_spacing_range", wall_spacing_range, low=wall_thickness + 0.5)
        check_range("wall_height_range", wall_height_range, low=0.0)
        if wall_height_range[1] >= height_limit:
            raise ValueError(f"wall_height_range={wall_height_range!r} must stay below height_limit="
                             f"{height_limit!r}: lower the walls or raise height_limit")
        spacing = float(np.max(np.diff(lookahead))) if len(lookahead) > 1 else 0.0
        if not wall_thickness > spacing:
            raise ValueError(f"wall_thickness={wall_thickness!r} must exceed the lookahead spacing ({spacing} m), "
                             "or a wall can hide between two samples")
        self._wall_spacing_range = tuple(wall_spacing_range)
        self._wall_height_range = tuple(wall_height_range)
        self._wall_thickness = wall_thickness
        self._forward_reward_weight = forward_reward_weight
        _CheetahTerrainEnv.__init__(
            self, healthy_reward=healthy_reward, ctrl_cost_weight=ctrl_cost_weight,
            terminate_when_unhealthy=terminate_when_unhealthy, healthy_pitch_range=healthy_pitch_range,
            lookahead=lookahead, terrain_length=terrain_length, height_limit=height_limit,
            # walls overlapping a window: starts within window + thickness of each other, >= min spacing apart
            n_slots=math.ceil((sum(WINDOW) + wall_thickness) / wall_spacing_range[0]),
            reset_noise_scale=reset_noise_scale, frame_skip=frame_skip,
            default_camera_config=default_camera_config, **kwargs,
        )

    @property
    def wall_starts(self) -> NDArray[np.float64]:
        """x of each wall's near face."""
        return self.terrain.boxes[:, 0] - self.terrain.boxes[:, 2]

    def _generate_terrain(self) -> Terrain:
        return walls(self.np_random, x_start=self._x_range[0], x_end=self._x_range[1],
                     spacing_range=self._wall_spacing_range, height_range=self._wall_height_range,
                     thickness=self._wall_thickness, height_ramp=self._wall_ramp)

    def _reward_terms(self, x_velocity: float, action: NDArray[np.float32], healthy: bool) -> dict[str, float]:
        return {"reward_forward": self._forward_reward_weight * x_velocity, **self._common_terms(action, healthy)}


class HalfCheetahTerraceEnv(_CheetahTerrainEnv, utils.EzPickle):
    __doc__ = r"""
    ## Description
    Gymnasium's HalfCheetah runs forward (+x) over terraces: horizontal platforms of length
    ~U(`platform_length_range`) whose levels differ by ~U(`step_height_range`) metres, up or down, at a target
    speed ~U(`target_speed_range`) drawn per episode. It has to jump or climb up, and step down without
    tumbling. Terrain and target speed come from `self.np_random` at every reset (`reset(seed=s)` reproduces
    them). Each platform is a MuJoCo box column (exact vertical steps), loaded around the cheetah before each
    step and drawn as a heightfield (`hatrl.envs.collision`).
    """ + _COMMON_DOC + r"""
    ## Observation Space
    `Dict("state": Box(17,), "goal": Box(17,))`, float64, every entry clipped to ±`OBS_LIMIT` (1000).
    - `state` (17): as HalfCheetahWall: height above the terrain below the torso, pitch, joint angles, qvel.
    - `goal` (17): [0:16] terrain height at x_torso + d minus the torso's height, for d in `lookahead`
      (default 0, 0.2, ..., 3.0 m); [16] the target speed (m/s).

    ## Rewards
    reward = `reward_speed` + `reward_survive` + `reward_ctrl` (each in `info`):
    `reward_speed` = `speed_reward_weight` * (v* - |dx/dt - v*|), a tent peaked at the target speed v*
    (equal to the forward velocity up to v*, falling beyond, so it keeps the gradient of a forward reward at
    low speed and penalises overspeed, which makes the landings on the terraces violent);
    `reward_survive` = `healthy_reward` while healthy; `reward_ctrl` = -`ctrl_cost_weight` * sum(action²).
    `info` also holds `x_position`, `x_velocity`, `height_above_ground` and `obstacles_passed` (terrace steps
    behind the torso).

    ## Arguments
    - `platform_length_range=(2, 4)`: platform lengths (m), 2-4 body lengths: several terraces an episode.
    - `step_height_range=(0.1, 0.3)`: level difference between platforms (m); the high end is ~0.6 of a leg,
      a climb or a jump.
    - `target_speed_range=(1, 3)`: target speed (m/s), drawn per episode: slow enough to climb, fast enough
      that it must keep moving. Pass `(v, v)` for a fixed target.
    - `flat_start=2.0`: flat ground before the first platform (m), plus one platform length.
    - `speed_reward_weight=1`, `healthy_reward=0.5`, `ctrl_cost_weight=0.1`: see Rewards.
    - `terminate_when_unhealthy=True`, `healthy_pitch_range=(-1.2, 1.2)`: see Episode End.
    - `lookahead=(0, 0.2, ..., 3.0)`: distances of the terrain samples in `goal` (m).
    - `terrain_reference="torso"`: what the `goal` samples are measured from (`hatrl.envs.planar.TERRAIN_REFERENCES`):
      the torso's height (this observation), or `"ground"`, the terrain under the torso (all 0 on flat ground).
    - `terrain_length=250`, `height_limit=1.5`: terrain length ahead of x=0 and elevation bound (m).
    - `reset_noise_scale=0.1`, `frame_skip=5`: see Starting State; dt = 0.05 s as HalfCheetah-v5.

    ## Version History
    * v0: first version (hatrl).
    """
    n_goal_extras = 1

    def __init__(
        self,
        platform_length_range: tuple[float, float] = (2.0, 4.0),
        step_height_range: tuple[float, float] = (0.1, 0.3),
        target_speed_range: tuple[float, float] = (1.0, 3.0),
        flat_start: float = 2.0,
        speed_reward_weight: float = 1.0,
        healthy_reward: float = 0.5,
        ctrl_cost_weight: float = 0.1,
        terminate_when_unhealthy: bool = True,
        healthy_pitch_range: tuple[float, float] = (-1.2, 1.2),
        lookahead: Sequence[float] = CHEETAH_LOOKAHEAD,
        terrain_length: float = 250.0,
        height_limit: float = 1.5,
        reset_noise_scale: float = 0.1,
        frame_skip: int = 5,
        default_camera_config: dict = DEFAULT_CAMERA_CONFIG,
        **kwargs,
    ) -> None:
        utils.EzPickle.__init__(
            self, platform_length_range, step_height_range, target_speed_range, flat_start, speed_reward_weight,
            healthy_reward, ctrl_cost_weight, terminate_when_unhealthy, healthy_pitch_range, lookahead,
            terrain_length, height_limit, reset_noise_scale, frame_skip,
            default_camera_config, **kwargs,
        )
        check_range("platform_length_range", platform_length_range, low=0.5)
        check_range("step_height_range", step_height_range, low=0.0)
        check_range("target_speed_range", target_speed_range, low=0.0)
        if flat_start < 0:
            raise ValueError(f"flat_start must be >= 0 m, got {flat_start!r}")
        if step_height_range[1] >= height_limit:
            raise ValueError(f"step_height_range={step_height_range!r} must stay below height_limit="
                             f"{height_limit!r}: lower the steps or raise height_limit")
        self._platform_length_range = tuple(platform_length_range)
        self._step_height_range = tuple(step_height_range)
        self._target_speed_range = tuple(target_speed_range)
        self._flat_start = flat_start
        self._speed_reward_weight = speed_reward_weight
        self.target_speed = float(np.mean(target_speed_range))
        _CheetahTerrainEnv.__init__(
            self, healthy_reward=healthy_reward, ctrl_cost_weight=ctrl_cost_weight,
            terminate_when_unhealthy=terminate_when_unhealthy, healthy_pitch_range=healthy_pitch_range,
            lookahead=lookahead, terrain_length=terrain_length, height_limit=height_limit,
            n_slots=math.ceil(sum(WINDOW) / platform_length_range[0]) + 1,
            reset_noise_scale=reset_noise_scale, frame_skip=frame_skip,
            default_camera_config=default_camera_config, **kwargs,
        )

    def _generate_terrain(self) -> Terrain:
        terrain = terraces(
            self.np_random, x_start=self._x_range[0], x_end=self._x_range[1], flat_until=self._flat_start,
            length_range=self._platform_length_range, step_range=self._step_height_range, limit=self._limit,
        )
        self.target_speed = float(self.np_random.uniform(*self._target_speed_range))
        return terrain

    def _goal_extras(self) -> list[float]:
        return [self.target_speed]

    def _task_state(self) -> dict:
        return {"target_speed": self.target_speed}

    def _set_task_state(self, state: dict) -> None:
        self.target_speed = float(state["target_speed"])

    def _reward_terms(self, x_velocity: float, action: NDArray[np.float32], healthy: bool) -> dict[str, float]:
        v_star = self.target_speed
        return {"reward_speed": self._speed_reward_weight * (v_star - abs(x_velocity - v_star)),
                **self._common_terms(action, healthy)}
