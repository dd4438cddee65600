"""The base env class of the planar (x-z) terrain tasks: WalkerTerrain, WalkerHalfSlope, HalfCheetahWall and
HalfCheetahTerrace. Each task's file (:mod:`~hatrl.envs.walker_terrain`, :mod:`~hatrl.envs.cheetah_obstacles`)
sets its model, terrain, rewards and health; how the terrain collides is :mod:`hatrl.envs.collision`.
"""

from __future__ import annotations

from collections.abc import Sequence
from os import path

import mujoco
import numpy as np
from gymnasium.envs.mujoco.mujoco_env import MujocoEnv
from gymnasium.spaces import Dict
from numpy.typing import NDArray

from hatrl.envs.collision import BoxPool, VisualHeightfield, compile_planar_model
from hatrl.envs.common import ASSETS, OBS_LIMIT, ActionLimits, obs_box
from hatrl.envs.terrain import Terrain

TERRAIN_REFERENCES = ("torso", "ground")
"""What the terrain samples of ``goal`` are measured from. ``"torso"`` (every task's default, their v0
observation): the torso's height, so each sample is the terrain at x + d minus z_torso; on flat ground every sample
then equals minus the height above ground, which ``state[0]`` already holds, and a policy's first layer reads that
one quantity 12-17 times over. ``"ground"``: the terrain under the torso, so each sample is the terrain's rise from
there to x + d (all 0 on flat ground) and the height is in ``state[0]`` alone; the same information. The default
stays ``"torso"``: measured, the reference made no difference beyond the seed's (``benchmarks/results/calibration.md``,
the walker's terrain reference)."""


class PlanarTerrainEnv(MujocoEnv):
    """Shared machinery of the planar (x-z) terrain tasks: terrain, observations, step, render, snapshots.

    ``state`` = [torso height above the terrain directly below it, qpos[2:] (pitch, joint angles),
    qvel (clipped to ±qvel_clip)]: the global x is dropped, and the global z is replaced by the height above
    ground, which is what a proprioceptive controller can use on any terrain.
    ``goal`` = [terrain height at x_torso + d, minus z_torso, for d in lookahead] + task extras; with
    ``terrain_reference="ground"``, minus the terrain height under the torso instead (see :data:`TERRAIN_REFERENCES`).

    Subclasses set ``xml_file``, ``total_mass``, ``ground_plane`` and implement ``_generate_terrain``,
    ``_reward_terms`` and ``_healthy``; a task with per-episode variables beyond the terrain also implements
    ``_goal_extras`` / ``_task_state`` / ``_set_task_state``.
    """

    metadata = {"render_modes": ["human", "rgb_array", "depth_array", "rgbd_tuple"]}
    skill_key = "obstacles_passed"
    """The info entry that measures the task's skill at an episode's last step (slopes, cliffs, walls or terrace
    steps passed; training logs its mean as ``episode_skill_mean``)."""
    xml_file = ""
    total_mass: float | None = None
    ground_plane = False
    n_goal_extras = 0

    def __init__(
        self,
        frame_skip: int,
        *,
        lookahead: Sequence[float],
        terrain_length: float,
        height_limit: float,
        n_slots: int,
        window: tuple[float, float],
        reset_noise_scale: float,
        qvel_clip: float,
        default_camera_config: dict,
        terrain_behind: float = 5.0,
        terrain_reference: str = "torso",
        **kwargs,
    ) -> None:
        if terrain_reference not in TERRAIN_REFERENCES:
            raise ValueError(f"terrain_reference must be one of {TERRAIN_REFERENCES}, got {terrain_reference!r}")
        self._from_ground = terrain_reference == "ground"
        self._lookahead = np.asarray(lookahead, dtype=np.float64)
        if self._lookahead.ndim != 1 or self._lookahead.size == 0 or np.any(np.diff(self._lookahead) <= 0):
            raise ValueError(f"lookahead must be a non-empty increasing sequence of distances, got {lookahead!r}")
        for name, value in [("height_limit", height_limit), ("terrain_behind", terrain_behind)]:
            if not value > 0:
                raise ValueError(f"{name} must be > 0, got {value!r}")
        if not terrain_length > self._lookahead[-1] + 5.0:
            raise ValueError(f"terrain_length={terrain_length!r} must exceed max(lookahead) + 5 m")
        if reset_noise_scale < 0:
            raise ValueError(f"reset_noise_scale must be >= 0, got {reset_noise_scale!r}")
        self._x_range = (-float(terrain_behind), float(terrain_length))
        self._limit = float(height_limit)
        self._n_slots, self._window = int(n_slots), window
        self._reset_noise_scale = reset_noise_scale
        self._qvel_clip = qvel_clip
        MujocoEnv.__init__(self, path.join(ASSETS, self.xml_file), frame_skip, observation_space=None,
                           default_camera_config=default_camera_config, **kwargs)
        self.metadata = {**type(self).metadata, "render_fps": int(np.round(1.0 / self.dt))}
        self._action_limits = ActionLimits(self.action_space)
        self.pool = BoxPool(self.model, window, planes=not self.ground_plane)
        self.visual = VisualHeightfield(self.model)
        self.terrain = Terrain(np.array(self._x_range), np.zeros(2), np.zeros((0, 5)))
        torso = self.model.body("torso").id
        # world x, z of the torso = offset + qpos[0], qpos[1] (slide joints measured from their ref)
        self._x_off, self._z_off = (float(v) for v in self.model.body_pos[torso, [0, 2]] - self.model.qpos0[:2])
        self._probe = np.concatenate(([0.0], self._lookahead))  # where the terrain is read: under and ahead
        self._needs_upload = False  # the drawn terrain changed since the open viewer last received it
        self._n_state = self.model.nq - 1 + self.model.nv
        self._n_goal = self._lookahead.size + self.n_goal_extras
        self._qvel_start = self._n_state - self.model.nv  # state = [height, qpos[2:], qvel]
        self.observation_space = Dict({"state": obs_box(self._n_state), "goal": obs_box(self._n_goal)})

    def _initialize_simulation(self) -> tuple[mujoco.MjModel, mujoco.MjData]:
        return compile_planar_model(self.fullpath, n_slots=self._n_slots, ground_plane=self.ground_plane,
                                    x_range=self._x_range, limit=self._limit, offscreen=(self.width, self.height),
                                    total_mass=self.total_mass)

    # ---- hooks
    def _generate_terrain(self) -> Terrain:
        raise NotImplementedError

    def _reward_terms(self, x_velocity: float, action: NDArray[np.float32], healthy: bool) -> dict[str, float]:
        raise NotImplementedError

    def _healthy(self, height: float) -> bool:
        raise NotImplementedError

    def _goal_extras(self) -> list[float]:
        return []

    def _task_state(self) -> dict:
        return {}

    def _set_task_state(self, state: dict) -> None:
        pass

    # ---- geometry and observation
    # (qpos/qvel are read through properties, never cached as attributes: snapshot tools that copy an env's
    # array attributes would turn cached views of MjData into stale copies)
    @property
    def _qpos(self) -> NDArray[np.float64]:
        return self.data.qpos

    @property
    def _qvel(self) -> NDArray[np.float64]:
        return self.data.qvel

    @property
    def torso_xz(self) -> tuple[float, float]:
        """World (x, z) of the torso, from qpos (current after a step, unlike xpos)."""
        q = self.data.qpos
        return self._x_off + float(q[0]), self._z_off + float(q[1])

    @property
    def height_above_ground(self) -> float:
        x, z = self.torso_xz
        return z - float(self.terrain.height_at(x))

    @property
    def is_healthy(self) -> bool:
        return self._healthy(self.height_above_ground)

    def _observe(self, x: float, z: float) -> tuple[dict[str, NDArray[np.float64]], float]:
        """Observation and height above ground at torso (x, z).

        It runs after every step, where numpy calls are dear (caches cold after ``mj_step``; measured in place, a
        np.maximum + np.minimum clip of this 30-odd-entry buffer cost ~8 µs, a fifth of a HalfCheetah step). So:
        one buffer, the terrain subtraction written straight into it, and the clips tested on a Python list first
        and applied only where a value is out of range (clipping in-range values is the identity: same result).
        """
        ground = np.interp(self._probe + x, self.terrain.px, self.terrain.pz)  # [under the torso, ahead]
        ns, nv, ng = self._n_state, self._qvel_start, self._lookahead.size
        out = np.empty(ns + self._n_goal)
        out[0] = z - ground[0]
        out[1:nv] = self.data.qpos[2:]
        out[nv:ns] = self.data.qvel
        np.subtract(ground[1:], ground[0] if self._from_ground else z, out=out[ns : ns + ng])
        if self.n_goal_extras:
            out[ns + ng :] = self._goal_extras()
        values = out.tolist()
        if max(values) > OBS_LIMIT or min(values) < -OBS_LIMIT:  # a diverging simulation
            np.clip(out, -OBS_LIMIT, OBS_LIMIT, out=out)
            values = out.tolist()
        clip, qvel = self._qvel_clip, values[nv:ns]
        if clip < OBS_LIMIT and (max(qvel) > clip or min(qvel) < -clip):
            np.clip(out[nv:ns], -clip, clip, out=out[nv:ns])
        return {"state": out[:ns], "goal": out[ns:]}, values[0]

    def _get_obs(self) -> dict[str, NDArray[np.float64]]:
        return self._observe(*self.torso_xz)[0]

    # ---- gymnasium API
    def reset_model(self) -> dict[str, NDArray[np.float64]]:
        self._load_terrain(self._generate_terrain())
        noise = self._reset_noise_scale
        qpos = self.init_qpos + self.np_random.uniform(-noise, noise, size=self.model.nq)
        qvel = self.init_qvel + noise * self.np_random.standard_normal(self.model.nv)
        self.pool.sync(self._x_off + qpos[0])
        self.set_state(qpos, qvel)
        return self._get_obs()

    def _load_terrain(self, terrain: Terrain) -> None:
        self.terrain = terrain
        self.pool.load(terrain)
        self.visual.draw(terrain)
        self._needs_upload = True

    def _get_reset_info(self) -> dict:
        return {"x_position": self.torso_xz[0], "height_above_ground": self.height_above_ground,
                "obstacles_passed": self.terrain.passed(self.torso_xz[0])}

    def step(self, action: NDArray[np.float32]) -> tuple[dict, float, bool, bool, dict]:
        action = self._action_limits(action)
        x_before = self._x_off + float(self.data.qpos[0])
        self.pool.sync(x_before)  # a function of the state only: restored snapshots collide identically
        self.do_simulation(action, self.frame_skip)
        x, z = self.torso_xz
        x_velocity = (x - x_before) / self.dt
        obs, height = self._observe(x, z)
        healthy = self._healthy(height)
        terms = self._reward_terms(x_velocity, action, healthy)
        # leaving the strip backwards is a failure; running off its far end only ends the available
        # terrain (the task itself would go on), hence truncation there, so learners bootstrap
        terminated = (not healthy and self._terminate_when_unhealthy) or x < self._x_range[0] + 1.0
        truncated = x > self._x_range[1] - self._lookahead[-1] - 1.0
        info = {"x_position": x, "x_velocity": x_velocity, "height_above_ground": height,
                "obstacles_passed": self.terrain.passed(x), **terms}
        if self.render_mode == "human":
            self.render()
        return obs, float(sum(terms.values())), bool(terminated), bool(truncated), info

    def render(self):  # noqa: ANN201 - same return as MujocoEnv.render
        viewer = getattr(self.mujoco_renderer, "_viewers", {}).get(self.render_mode)
        if viewer is not None and self._needs_upload:
            viewer.make_context_current()
            mujoco.mjr_uploadHField(self.model, viewer.con, self.visual.id)
        self._needs_upload = False  # a viewer created now reads the current field
        return super().render()

    # ---- snapshot protocol (see hatrl.envs.__init__)
    def hatrl_get_state(self) -> dict:
        """Per-episode state beyond MuJoCo's physics state: the terrain, task variables, solver warm start."""
        return {"terrain": self.terrain.state(), "qacc_warmstart": self.data.qacc_warmstart.copy(),
                **self._task_state()}

    def hatrl_set_state(self, state: dict) -> None:
        """Restore :meth:`hatrl_get_state`'s output: terrain (collision boxes, drawing), task variables."""
        self._load_terrain(Terrain.from_state(state["terrain"]))
        self.data.qacc_warmstart[:] = state["qacc_warmstart"]
        self._set_task_state(state)
