"""The MuJoCo side of the planar terrain tasks: collision boxes around the robot, a visual heightfield, and the
base env class of WalkerTerrain, WalkerHalfSlope, HalfCheetahWall and HalfCheetahTerrace.

Why boxes, and only a few. A heightfield collides through a convex-vs-prism test per cell under each geom: on this
machine (mujoco 4.0.1) the walker's and cheetah's physics cost 1.7-2.1x the stock plane's at 0.05 m cells, and 1.46x
with a contact-free field merely lying under the plane. A hundred boxes (one per wall or terrace) cost the broad
phase as much again. So the model holds ``n_slots`` geoms, each in its own static body, and before every step
:meth:`BoxPool.sync` loads into them the terrain boxes that overlap a window around the torso (wider than anything
the robot can reach within one step). Moving a static body and resizing its box needs ``body_pos``/``body_quat``,
``geom_size``, ``geom_aabb``, ``geom_rbound`` and the body's bounding-volume node, all set in place: no
recompilation, ever. The heightfield is drawn only (contype 0, in a body of its own): it shows the whole terrain.

Why planes where possible. MuJoCo's capsule-box test is dear: one walker step on a 7 m box costs ~1.5 µs more
collision time per physics evaluation than on the stock plane when the box's centre is a metre or more from the
robot (~0.4 µs when centred under it), and Walker2d's RK4 evaluates 16 times per env step. A box whose top-face
plane lies nowhere above the window's surface (a single box, the lower platforms of a terrace, the planes of a
valley) collides exactly as that infinite plane, which costs what the stock floor costs; the slot's geom type is
switched between box and plane in place (:meth:`BoxPool._modes` has the argument). Slots the window does not need
are parked with collisions off. Slot modes and contents are a pure function of the terrain and the torso's x (box
k always goes to slot k mod n_slots), so a restored snapshot collides exactly like the original.
"""
from __future__ import annotations

from bisect import bisect_right
from collections.abc import Sequence
from os import path

import mujoco
import numpy as np
from gymnasium.envs.mujoco.mujoco_env import MujocoEnv
from gymnasium.spaces import Box, Dict
from numpy.typing import NDArray

from hatrl.envs.terrain import Terrain

ASSETS = path.join(path.dirname(__file__), "assets")
OBS_LIMIT = 1000.0
"""Every observation entry is clipped to [-OBS_LIMIT, OBS_LIMIT], the bounds of the observation Boxes: far
beyond any physical value here (m, rad, m/s, rad/s), so it changes nothing but keeps a diverged simulation's
observation inside its (finite) space."""
TERRAIN_GROUP = 3
"""Geom group of the collision terrain (boxes, ground plane): hidden when rendering, selectable by rays."""
CONTACT_ATTRIBUTES = ("friction", "condim", "solref", "solimp", "margin", "gap", "contype", "conaffinity",
                      "priority", "solmix")
"""The geom attributes that decide how a terrain box collides, copied from the stock model's floor."""
_PARK = (0.0, -20.0, 0.1, 0.1, 0.0)  # an unused slot's box, below every terrain (|height| <= limit < 10)
_PLANE_AABB = (0.0, 0.0, -5e9, 1e10, 1e10, 5e9)  # what MuJoCo compiles for a plane: unbounded


def obs_box(n: int) -> Box:
    """The float64 ``Box(-OBS_LIMIT, OBS_LIMIT, (n,))`` of every hatrl observation part."""
    return Box(-OBS_LIMIT, OBS_LIMIT, shape=(n,), dtype=np.float64)


class ActionLimits:
    """What every hatrl task does with an action before simulating it: a NaN or infinite entry is a ValueError
    (MuJoCo would only warn, and the reward would turn NaN), a finite one outside the action Box is clipped to it
    (control cost included: MuJoCo clamps the control anyway, but a cost of a 1e9 action is -1e18).

    In-range actions (every one the engine sends: it clips them) are returned as they are, checked on a Python
    list against the tightest bounds (min, max, sum: ~1 us, against ~6 us for ``np.clip`` on every step)."""

    def __init__(self, space: Box) -> None:
        self.low, self.high = space.low, space.high
        self._lo, self._hi = float(space.low.max()), float(space.high.min())

    def __call__(self, action: NDArray) -> NDArray:
        a = np.asarray(action)
        if a.shape != self.low.shape or not a.size:  # MujocoEnv.do_simulation says what is wrong
            return a
        values = a.tolist()
        total = sum(values)  # NaN if any entry is (min and max may step over a NaN)
        if self._lo <= min(values) and max(values) <= self._hi and total == total:
            return a
        if not np.isfinite(a).all():
            raise ValueError(f"the action must be finite, got {a.tolist()!r} (a diverged policy or a NaN input)")
        return np.clip(a, self.low, self.high)


def compile_planar_model(
    xml_file: str,
    *,
    n_slots: int,
    ground_plane: bool,
    x_range: tuple[float, float],
    limit: float,
    resolution: float = 0.05,
    offscreen: tuple[int, int] = (480, 480),
    total_mass: float | None = None,
) -> tuple[mujoco.MjModel, mujoco.MjData]:
    """Compile ``xml_file`` (a stock model whose plane ``floor`` and hfield geom ``terrain_visual`` we own) with
    ``n_slots`` terrain boxes, the visual heightfield spanning ``x_range`` at ``resolution`` m over heights
    [-limit, limit], and the floor plane kept (hidden) only if ``ground_plane``. ``total_mass`` rescales the
    bodies as the deprecated compiler attribute ``settotalmass`` did."""
    spec = mujoco.MjSpec.from_file(xml_file)
    floor = spec.geom("floor")
    # the floor's contact parameters, as far as this MuJoCo has them: 4.1 dropped ``solmix`` (the weight that
    # mixes two geoms' solref/solimp), which every geom here leaves at its default, so nothing is lost with it
    contact = {k: getattr(floor, k) for k in CONTACT_ATTRIBUTES if hasattr(floor, k)}
    for i in range(n_slots):
        body = spec.worldbody.add_body(name=f"terrain_box{i}", pos=[0.0, 0.0, _PARK[1]])
        body.add_geom(name=f"terrain_box{i}", type=mujoco.mjtGeom.mjGEOM_BOX, size=[0.1, 0.5, 0.1], density=0.0,
                      group=TERRAIN_GROUP, rgba=[0.6, 0.5, 0.4, 1.0], **contact)
    if ground_plane:
        floor.group = TERRAIN_GROUP
        floor.size = [0.0, 0.0, 1.0]  # infinite for rays too (it always is for collisions)
    else:
        spec.delete(floor)
    lo, hi = x_range
    ncol = int(round((hi - lo) / resolution)) + 1
    half = (ncol - 1) * resolution / 2.0
    hfield = spec.hfield("terrain")
    hfield.ncol, hfield.nrow = ncol, 2
    hfield.size = [half, 0.5, 2.0 * limit, 1.0]
    hfield.userdata = [0.0] * (2 * ncol)
    # the drawn field goes into a static body of its own (after the robot's, keeping their ids): with contype 0
    # there the broad phase skips it whole, where as a geom of the world body it is pair-tested every step
    visual = spec.geom("terrain_visual")
    rgba = list(visual.rgba)
    spec.delete(visual)
    spec.worldbody.add_body(name="terrain_visual").add_geom(
        name="terrain_visual", type=mujoco.mjtGeom.mjGEOM_HFIELD, hfieldname="terrain", contype=0, conaffinity=0,
        density=0.0, rgba=rgba, pos=[lo + half, 0.0, -limit])
    # the stock models' statistics: rendering scales its clip planes and camera by the extent, which a long
    # terrain would otherwise blow up (the robot then vanishes behind the near plane)
    spec.stat.extent, spec.stat.center = 8.0, [0.0, 0.0, 0.0]
    model = spec.compile()
    data = mujoco.MjData(model)
    if total_mass is not None:
        mujoco.mj_setTotalmass(model, total_mass)
        mujoco.mj_setConst(model, data)
    model.vis.global_.offwidth = max(model.vis.global_.offwidth, offscreen[0])
    model.vis.global_.offheight = max(model.vis.global_.offheight, offscreen[1])
    return model, data


class BoxPool:
    """The model's terrain slots, loaded with the terrain boxes around a point (see the module docstring).

    Each slot is one geom in its own static body, in one of three modes: ``box`` (a terrain box), ``plane`` (the
    infinite plane through a terrain box's top face, where that is exact, see :meth:`_modes`) or ``off`` (parked
    below the terrain with collisions disabled). The modes are a pure function of the terrain and the window's
    box range, so a restored snapshot collides exactly like the original.
    """

    def __init__(self, model: mujoco.MjModel, window: tuple[float, float], planes: bool = True) -> None:
        self.model = model
        self.behind, self.ahead = window
        self.planes = planes
        """Whether a box may collide as its top face's plane: only where the boxes tile the whole surface (not
        over a ground plane, whose stretches between boxes the exactness test cannot see)."""
        n = sum(1 for i in range(model.nbody) if model.body(i).name.startswith("terrain_box"))
        self.bodies = np.array([model.body(f"terrain_box{i}").id for i in range(n)])
        self.geoms = np.array([model.geom(f"terrain_box{i}").id for i in range(n)])
        self.nodes = model.body_bvhadr[self.bodies]
        self._contact = (int(model.geom_contype[self.geoms[0]]), int(model.geom_conaffinity[self.geoms[0]])) \
            if n else (0, 0)
        self.boxes = np.zeros((0, 5))
        self._xmax_list: list[float] = []
        self._xmin_list: list[float] = []
        self._key: tuple[int, int] = (-1, -1)
        self._slot_box = np.full(n, -2)  # the box each slot holds (as a box or a plane), -1 when off
        self._slot_mode = ["?"] * n
        self._cache: dict[tuple[int, int], tuple[bool, ...]] = {}

    @property
    def n_slots(self) -> int:
        return int(self.bodies.size)

    def load(self, terrain: Terrain) -> None:
        """Take a new terrain; raise if some window would need more boxes than there are slots."""
        self.boxes = terrain.boxes
        xmin, xmax = terrain.box_extents()
        self._xmax_run = np.maximum.accumulate(xmax) if xmax.size else xmax
        self._xmax_list = self._xmax_run.tolist()  # bisect on a list beats np.searchsorted per call
        suffix_min = np.minimum.accumulate(xmin[::-1])[::-1] if xmin.size else xmin
        self._xmin_list = suffix_min.tolist()
        k = self.n_slots
        if xmin.size > k and np.any(suffix_min[k:] < self._xmax_run[:-k] + self.behind + self.ahead):
            raise RuntimeError(f"{k} terrain slots cannot cover a {self.behind + self.ahead} m window of "
                               "this terrain: its boxes are denser than the slot count assumes")
        # top faces: centre, slope and both end points, for the plane test
        cx, cz, hl, ht, pitch = self.boxes.T
        c, sn = np.cos(pitch), np.sin(pitch)
        tx, tz = cx - ht * sn, cz + ht * c
        self._line = np.stack([tx, tz, np.tan(pitch)], axis=1).tolist()
        self._ends = np.stack([tx - hl * c, tz - hl * sn, tx + hl * c, tz + hl * sn], axis=1).tolist()
        self._key, self._slot_box[:], self._slot_mode[:] = (-1, -1), -2, ["?"] * k
        self._cache = {}

    def sync(self, x: float) -> None:
        """Load the boxes overlapping [x - behind, x + ahead] (cheap when they are already loaded)."""
        first = bisect_right(self._xmax_list, x - self.behind)
        last = bisect_right(self._xmin_list, x + self.ahead, lo=first)
        key = (first, last)
        if key == self._key:
            return
        self._key = key
        modes = self._cache.get(key)
        if modes is None:
            modes = self._cache[key] = self._modes(first, last)
        k = self.n_slots
        for box in range(first, first + k):
            slot = box % k
            if box < last:
                mode = "plane" if modes[box - first] else "box"
                if self._slot_box[slot] != box or self._slot_mode[slot] != mode:
                    self._place(slot, self.boxes[box], mode)
                    self._slot_box[slot], self._slot_mode[slot] = box, mode
            elif self._slot_mode[slot] != "off":
                self._place(slot, _PARK, "off")
                self._slot_box[slot], self._slot_mode[slot] = -1, "off"

    def _modes(self, first: int, last: int) -> tuple[bool, ...]:
        """For each box in [first, last): may it collide as the plane through its top face?

        Exact where the plane never rises above the surface of the window: then the half-space below it lies
        inside the terrain's solid, and the union of these half-spaces and the remaining boxes is the solid
        again. Boxes [first, last) cover the window and tile the surface (``planes``), so it suffices that the
        plane lies below every end point of their top faces (the surface is linear in between; at a vertical
        face both its ends are end points). So: a single box, the lower platforms of a terrace, the planes of
        a valley; not a ridge, a ledge, a wall.
        """
        if not self.planes:
            return (False,) * (last - first)
        ends = self._ends[first:last]
        out = []
        for tx, tz, slope in self._line[first:last]:
            out.append(all(tz + slope * (x0 - tx) <= z0 + 1e-9 and tz + slope * (x1 - tx) <= z1 + 1e-9
                           for x0, z0, x1, z1 in ends))
        return tuple(out)

    def _place(self, slot: int, box: Sequence[float], mode: str) -> None:
        m = self.model
        cx, cz, hl, ht, pitch = box
        b, g, node = self.bodies[slot], self.geoms[slot], self.nodes[slot]
        m.body_quat[b] = (np.cos(pitch / 2), 0.0, -np.sin(pitch / 2), 0.0)  # about -y: +x tilts up to +z
        if mode == "plane":  # through the top face; infinite (also for rays), like the stock floor
            m.body_pos[b] = (cx - ht * np.sin(pitch), 0.0, cz + ht * np.cos(pitch))
            m.geom_type[g] = mujoco.mjtGeom.mjGEOM_PLANE
            m.geom_size[g] = (0.0, 0.0, 1.0)
            m.geom_aabb[g] = _PLANE_AABB
            m.geom_rbound[g] = 0.0
            m.bvh_aabb[node] = _PLANE_AABB
        else:
            m.body_pos[b] = (cx, 0.0, cz)
            size = (hl, 0.5, ht)
            m.geom_type[g] = mujoco.mjtGeom.mjGEOM_BOX
            m.geom_size[g] = size
            m.geom_aabb[g, :3] = 0.0
            m.geom_aabb[g, 3:] = size
            m.geom_rbound[g] = np.linalg.norm(size)
            m.bvh_aabb[node, :3] = 0.0
            m.bvh_aabb[node, 3:] = size
        contype, conaffinity = self._contact if mode != "off" else (0, 0)  # an off slot costs no collision test
        m.geom_contype[g] = m.body_contype[b] = contype
        m.geom_conaffinity[g] = m.body_conaffinity[b] = conaffinity


class VisualHeightfield:
    """The drawn-only heightfield: the terrain polyline sampled on its columns, rewritten in place per reset."""

    def __init__(self, model: mujoco.MjModel) -> None:
        self.model = model
        self.id = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_HFIELD, "terrain")
        geom = model.geom("terrain_visual").id
        nrow, ncol = int(model.hfield_nrow[self.id]), int(model.hfield_ncol[self.id])
        rx, _, self.elevation, _ = model.hfield_size[self.id]
        cx, _, self.z0 = model.geom_pos[geom]
        self.x = np.linspace(cx - rx, cx + rx, ncol)
        start = model.hfield_adr[self.id]
        self._data = model.hfield_data[start : start + nrow * ncol].reshape(nrow, ncol)

    def draw(self, terrain: Terrain) -> None:
        v = (terrain.height_at(self.x) - self.z0) / self.elevation
        self._data[:] = np.clip(v, 0.0, 1.0).astype(np.float32)[None, :]


class PlanarTerrainEnv(MujocoEnv):
    """Shared machinery of the planar (x-z) terrain tasks: terrain, observations, step, render, snapshots.

    ``state`` = [torso height above the terrain directly below it, qpos[2:] (pitch, joint angles),
    qvel (clipped to ±qvel_clip)]: the global x is dropped, and the global z is replaced by the height above
    ground, which is what a proprioceptive controller can use on any terrain.
    ``goal`` = [terrain height at x_torso + d, minus z_torso, for d in lookahead] + task extras.

    Subclasses set ``xml_file``, ``total_mass``, ``ground_plane`` and implement ``_generate_terrain``,
    ``_reward_terms`` and ``_healthy``; a task with per-episode variables beyond the terrain also implements
    ``_goal_extras`` / ``_task_state`` / ``_set_task_state``.
    """

    metadata = {"render_modes": ["human", "rgb_array", "depth_array", "rgbd_tuple"]}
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
        **kwargs,
    ) -> None:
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
        np.subtract(ground[1:], z, out=out[ns : ns + ng])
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
