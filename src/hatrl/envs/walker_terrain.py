"""WalkerTerrain and WalkerHalfSlope: the 2-D walker over procedurally sloped planes (with cliffs)."""

from __future__ import annotations

import math
from collections.abc import Sequence

import mujoco
import numpy as np
from gymnasium import utils
from numpy.typing import NDArray

from hatrl.envs.planar import PlanarTerrainEnv
from hatrl.envs.terrain import LIP, SLAB_THICKNESS, Terrain, check_range, sloped_planes

WALKER_LOOKAHEAD: tuple[float, ...] = tuple(np.round(np.arange(0.0, 2.01, 0.2), 6))
"""Distances ahead of the torso (m) at which the terrain is observed: 11 points, 0 to 2 m."""

WINDOW = (1.5, 1.5)
"""Collision boxes are loaded for [x - 1.5, x + 1.5] around the torso: a stretched-out leg reaches ~1.3 m."""
DEFAULT_CAMERA_CONFIG = {"type": mujoco.mjtCamera.mjCAMERA_TRACKING, "trackbodyid": 1,
                         "distance": 6.0, "elevation": -25.0}
"""The camera follows the torso (Gymnasium's default camera stays where it starts)."""


class WalkerTerrainEnv(PlanarTerrainEnv, utils.EzPickle):
    r"""
    ## Description
    Gymnasium's Walker2d (a 2-D biped, 6 actuated hinges) walks forward (+x) over terrain made of planes
    whose slopes are drawn at every reset: after a flat start of `flat_start` metres, planes of length
    ~U(`plane_length_range`) and slope ~U(`slope_range_deg`) degrees. `hatrl/WalkerHalfSlope-v0` is the same
    class with `drop_range=(0.1, 0.3)`: every plane ends in a 0.25 m flat ledge and the ground drops from it
    by a vertical cliff of that height. The terrain is drawn at every reset from `self.np_random`, so
    `reset(seed=s)` reproduces it; it is solid as MuJoCo boxes (tilted slabs under the planes, columns under
    flats and ledges), of which the few around the walker are loaded into the model before each step, and
    drawn as a heightfield (`hatrl.envs.collision`). Built on Gymnasium's `walker2d_v5.xml`.

    ## Action Space
    `Box(-1, 1, (6,), float32)`: torques (gear 100) on thigh, leg, foot (right), thigh, leg, foot (left). An
    action outside the box is clipped to it (the control cost is that of the clipped action); a NaN or infinite
    entry raises a ValueError.

    ## Observation Space
    `Dict("state": Box(17,), "goal": Box(11,))`, float64, every entry clipped to ±`OBS_LIMIT` (1000).
    - `state` (17): [0] torso height above the terrain directly below it (m), [1] torso pitch (rad),
      [2:8] the six joint angles, [8:17] qvel (x, z velocity, pitch rate, six joint rates) clipped to ±10.
      No global position: x is dropped and z is taken relative to the ground.
    - `goal` (11): terrain height at x_torso + d minus the torso's height, for d in `lookahead`
      (default 0, 0.2, ..., 2.0 m): the terrain ahead, in the torso's vertical frame. Read from the
      surface of the very boxes MuJoCo collides with.

    ## Rewards
    reward = `reward_forward` + `reward_survive` + `reward_ctrl` (each in `info`):
    - `reward_forward` = `forward_reward_weight` * dx_torso/dt (horizontal velocity);
    - `reward_survive` = `healthy_reward` while healthy;
    - `reward_ctrl` = -`ctrl_cost_weight` * sum(action²).
    These are Walker2d-v5's terms and weights, so a flat-ground walker's scale carries over.

    `info` also holds `x_position`, `x_velocity`, `height_above_ground` and `obstacles_passed`: how many of
    the sloped planes (with their cliffs, on WalkerHalfSlope) end behind the torso, the task's skill measure.

    ## Starting State
    Walker2d-v5's standing pose at x=0 with U(±`reset_noise_scale`) noise on qpos and N(0, scale²) on qvel;
    the terrain is flat for x < `flat_start`.

    ## Episode End
    - Termination: the walker is unhealthy (`terminate_when_unhealthy`): the height above ground leaves
      `healthy_z_range` or the pitch leaves `healthy_angle_range` (it fell), or it walks backwards off the
      strip's start (5 m behind the origin).
    - Truncation: within max(lookahead) + 1 m of the strip's far end (`terrain_length` m, more than 1000
      steps at 7 m/s), and after 1000 steps (TimeLimit).

    ## Arguments
    - `slope_range_deg=(-15, 15)`: plane slopes (degrees). ±15° is steep for a 2-D biped (a flat-ground gait
      slides back uphill and topples downhill) yet walkable.
    - `plane_length_range=(2, 5)`: plane lengths (m), 2-5 strides, so the slope changes several times an
      episode. Shorter planes need more collision slots (slower steps); at least 1 m.
    - `drop_range=(0, 0)`: cliff heights between planes (m). WalkerHalfSlope uses `(0.1, 0.3)`, up to ~1/3
      of a leg: a step down that a careless gait falls over.
    - `flat_start=2.0`: flat ground before the first plane (m).
    - `slope_ramp=0`: a terrain curriculum within each episode (m; 0: none). With `slope_ramp` > 0 each plane's
      drawn slope angle is scaled by min(1, d / `slope_ramp`), d the distance of its middle past `flat_start`:
      the planes steepen from gentle (the first at 10-25% of its drawn angle with the default lengths and a 10 m
      ramp) to the full `slope_range_deg` over the first `slope_ramp` metres, as the
      courses of Heess et al. 2017 ("Emergence of Locomotion Behaviours in Rich Environments") get harder along
      their length, so a gait can form on gentle slopes before it meets steep ones. Off by default (the task as
      first defined; runs recorded without it keep their meaning); the `standard` scale sets 10 m
      (`hatrl.experiments.scales.WALKER_TASK_KWARGS`; why: `docs/decisions/calibrated-settings.md`).
    - `forward_reward_weight=1`, `healthy_reward=1`, `ctrl_cost_weight=1e-3`: see Rewards (Walker2d-v5's).
    - `terminate_when_unhealthy=True`, `healthy_z_range=(0.8, 2)`, `healthy_angle_range=(-1, 1)`: see Episode
      End (Walker2d-v5's, with the height taken above the ground).
    - `lookahead=(0, 0.2, ..., 2.0)`: distances of the terrain samples in `goal` (m).
    - `terrain_reference="torso"`: what the `goal` samples are measured from (`hatrl.envs.planar.TERRAIN_REFERENCES`):
      the torso's height (this observation), or `"ground"`, the terrain under the torso (all 0 on flat ground).
    - `terrain_length=60`, `height_limit=3`: terrain length ahead of x=0 and elevation bound (m);
      `height_limit` must exceed one plane's rise plus one drop.
    - `reset_noise_scale=5e-3`, `frame_skip=4`: see Starting State; dt = 0.008 s as Walker2d-v5.

    ## Version History
    * v0: first version (hatrl).
    """

    xml_file = "walker_terrain.xml"

    def __init__(
        self,
        slope_range_deg: tuple[float, float] = (-15.0, 15.0),
        plane_length_range: tuple[float, float] = (2.0, 5.0),
        drop_range: tuple[float, float] = (0.0, 0.0),
        flat_start: float = 2.0,
        slope_ramp: float = 0.0,
        forward_reward_weight: float = 1.0,
        healthy_reward: float = 1.0,
        ctrl_cost_weight: float = 1e-3,
        terminate_when_unhealthy: bool = True,
        healthy_z_range: tuple[float, float] = (0.8, 2.0),
        healthy_angle_range: tuple[float, float] = (-1.0, 1.0),
        lookahead: Sequence[float] = WALKER_LOOKAHEAD,
        terrain_length: float = 60.0,
        height_limit: float = 3.0,
        reset_noise_scale: float = 5e-3,
        frame_skip: int = 4,
        default_camera_config: dict = DEFAULT_CAMERA_CONFIG,
        **kwargs,
    ) -> None:
        utils.EzPickle.__init__(
            self, slope_range_deg, plane_length_range, drop_range, flat_start, slope_ramp, forward_reward_weight,
            healthy_reward, ctrl_cost_weight, terminate_when_unhealthy, healthy_z_range, healthy_angle_range,
            lookahead, terrain_length, height_limit, reset_noise_scale, frame_skip,
            default_camera_config, **kwargs,
        )
        check_range("slope_range_deg", slope_range_deg)
        if max(abs(s) for s in slope_range_deg) >= 60:
            raise ValueError(f"slope_range_deg={slope_range_deg!r}: keep |slope| < 60 degrees (e.g. (-15, 15))")
        check_range("plane_length_range", plane_length_range, low=1.0)
        check_range("drop_range", drop_range, low=0.0)
        check_range("healthy_z_range", healthy_z_range, allow_equal=False)
        check_range("healthy_angle_range", healthy_angle_range, allow_equal=False)
        if flat_start < 0:
            raise ValueError(f"flat_start must be >= 0 m, got {flat_start!r}")
        if isinstance(slope_ramp, bool) or not isinstance(slope_ramp, (int, float)) \
                or not (math.isfinite(slope_ramp) and slope_ramp >= 0):
            raise ValueError(f"slope_ramp must be a finite length >= 0 m (0: no ramp), got {slope_ramp!r}")
        if drop_range[1] > 0 and plane_length_range[0] < LIP + 0.5:
            raise ValueError(f"plane_length_range={plane_length_range!r}: with cliffs every plane ends in a "
                             f"{LIP} m ledge; make the shortest plane at least {LIP + 0.5} m")
        rise = np.tan(np.deg2rad(max(abs(s) for s in slope_range_deg))) * plane_length_range[1]
        if rise + drop_range[1] >= height_limit:
            raise ValueError(
                f"height_limit={height_limit!r} is too small for one plane ({rise:.2f} m rise) plus one drop "
                f"({drop_range[1]} m): raise it above {rise + drop_range[1]:.2f} or shorten/flatten the planes"
            )
        self._slope_range_deg = tuple(slope_range_deg)
        self._plane_length_range = tuple(plane_length_range)
        self._drop_range = tuple(drop_range)
        self._flat_start = flat_start
        self._slope_ramp = float(slope_ramp)
        self._forward_reward_weight = forward_reward_weight
        self._healthy_reward = healthy_reward
        self._ctrl_cost_weight = ctrl_cost_weight
        self._terminate_when_unhealthy = terminate_when_unhealthy
        self._healthy_z_range = healthy_z_range
        self._healthy_angle_range = healthy_angle_range
        # boxes per window: each plane (>= its min length) is a slab, plus a ledge column if it ends in a cliff. A
        # tilted slab reaches past its plane's ends by up to its thickness * sin(slope), so a window meets the
        # planes of the window widened by that on both sides, plus the partial one (planes of half the window at
        # 10 degrees need 4 slots, not 3)
        overhang = SLAB_THICKNESS * math.sin(math.radians(max(abs(s) for s in slope_range_deg)))
        units = math.ceil((sum(WINDOW) + 2 * overhang) / plane_length_range[0]) + 1
        PlanarTerrainEnv.__init__(
            self, frame_skip, lookahead=lookahead, terrain_length=terrain_length, height_limit=height_limit,
            n_slots=units * (2 if drop_range[1] > 0 else 1), window=WINDOW, reset_noise_scale=reset_noise_scale,
            qvel_clip=10.0, default_camera_config=default_camera_config, **kwargs,
        )

    def _generate_terrain(self) -> Terrain:
        return sloped_planes(
            self.np_random, x_start=self._x_range[0], x_end=self._x_range[1], flat_until=self._flat_start,
            length_range=self._plane_length_range, slope_range_deg=self._slope_range_deg,
            drop_range=self._drop_range, limit=self._limit, slope_ramp=self._slope_ramp,
        )

    def _healthy(self, height: float) -> bool:
        pitch = self._qpos[2]  # NaN anywhere reaches these and fails the comparisons: unhealthy
        return bool(self._healthy_z_range[0] < height < self._healthy_z_range[1]
                    and self._healthy_angle_range[0] < pitch < self._healthy_angle_range[1])

    def _reward_terms(self, x_velocity: float, action: NDArray[np.float32], healthy: bool) -> dict[str, float]:
        return {
            "reward_forward": self._forward_reward_weight * x_velocity,
            "reward_survive": self._healthy_reward * healthy,
            "reward_ctrl": -self._ctrl_cost_weight * float(np.dot(action, action)),
        }
