"""The terrain tasks: seeded terrain, observation == collision geometry, terrain statistics, ends of episodes."""

from __future__ import annotations

import gymnasium as gym
import mujoco
import numpy as np
import pytest
from envtools import TERRAIN_IDS

from hatrl.envs.collision import TERRAIN_GROUP


def _ray_heights(u, xs: np.ndarray) -> np.ndarray:
    """Heights of the collision terrain (boxes, ground plane: group TERRAIN_GROUP), by vertical rays from 10 m
    up; the box slots are loaded around each query point first, as a step loads them around the torso."""
    groups = np.zeros(6, np.uint8)
    groups[TERRAIN_GROUP] = 1
    geom = np.zeros(1, np.int32)
    out = []
    for x in np.atleast_1d(xs):
        u.pool.sync(x)
        mujoco.mj_kinematics(u.model, u.data)
        dist = mujoco.mj_ray(u.model, u.data, np.array([x, 0.0, 10.0]), np.array([0.0, 0.0, -1.0]), groups, 1, -1,
                             geom)
        assert dist >= 0, f"ray at x={x} missed the terrain"
        out.append(10.0 - dist)
    return np.asarray(out)


def _away_from_faces(terrain, xs: np.ndarray, margin: float = 1e-3) -> np.ndarray:
    faces = terrain.px[1:][np.diff(terrain.px) == 0]
    return np.array([np.all(np.abs(faces - x) > margin) for x in xs], dtype=bool)


@pytest.mark.parametrize("env_id", TERRAIN_IDS)
def test_seeded_reset_reproduces_the_terrain(env_id: str) -> None:
    a, b = gym.make(env_id).unwrapped, gym.make(env_id).unwrapped
    a.reset(seed=7)
    b.reset(seed=8)
    assert not np.array_equal(a.terrain.pz, b.terrain.pz)
    b.reset(seed=7)
    for key, value in a.terrain.state().items():
        np.testing.assert_array_equal(value, b.terrain.state()[key])
    np.testing.assert_array_equal(a.model.hfield_data, b.model.hfield_data)
    model = a.model
    a.reset()
    assert not np.array_equal(a.terrain.pz, b.terrain.pz), "a new terrain at every reset"
    assert a.model is model, "no recompilation at reset"


@pytest.mark.parametrize("env_id", TERRAIN_IDS)
def test_terrain_ahead_observation_matches_the_collision_geometry(env_id: str) -> None:
    env = gym.make(env_id)
    env.reset(seed=3)
    u = env.unwrapped
    rng = np.random.default_rng(0)
    for x in [0.0, *rng.uniform(1.0, 40.0, 12)]:  # also far out, over the obstacles
        u.data.qpos[0] = x - u._x_off
        mujoco.mj_forward(u.model, u.data)
        obs = u._get_obs()
        tx, tz = u.torso_xz
        probes = tx + np.asarray(u._lookahead)
        keep = _away_from_faces(u.terrain, probes)  # exactly on a vertical face the height is two-valued
        np.testing.assert_allclose((obs["goal"][: probes.size] + tz)[keep], _ray_heights(u, probes[keep]),
                                   atol=1e-9)
        if _away_from_faces(u.terrain, [tx])[0]:
            assert obs["state"][0] == pytest.approx(tz - _ray_heights(u, tx)[0], abs=1e-9)


def _assert_loaded(pool, needed: np.ndarray, x: float) -> None:
    """Every box the window at ``x`` meets is in the window and loaded in a slot, but for those coplanar with an
    earlier plane of the window (mode "off": that plane collides for them)."""
    modes = pool.window_modes()
    assert set(needed.tolist()) <= set(modes), f"boxes {needed} not all in the window at x={x}"
    missing = [b for b in needed.tolist() if modes[b] != "off" and b not in pool._slot_box.tolist()]
    assert not missing, f"boxes {missing} not loaded at x={x}"


@pytest.mark.parametrize("env_id", TERRAIN_IDS)
def test_the_loaded_boxes_cover_the_window_and_the_robot_touches_only_the_surface(env_id: str) -> None:
    env = gym.make(env_id)
    env.reset(seed=5)
    u = env.unwrapped
    xmin, xmax = u.terrain.box_extents()
    for x in np.random.default_rng(1).uniform(-4.0, 60.0, 200):
        u.pool.sync(x)
        needed = np.flatnonzero((xmax > x - u.pool.behind) & (xmin < x + u.pool.ahead))
        _assert_loaded(u.pool, needed, x)
    # random rollout: every robot-terrain contact lies on the terrain surface (away from vertical faces)
    terrain_geoms = set(u.pool.geoms.tolist()) | {i for i in range(u.model.ngeom) if u.model.geom(i).name == "floor"}
    rng = np.random.default_rng(2)
    checked = 0
    for _ in range(300):
        _, _, term, trunc, _ = env.step(rng.uniform(-1, 1, 6))
        for c in u.data.contact[: u.data.ncon]:
            assert c.geom1 in terrain_geoms or c.geom2 in terrain_geoms, "the robot collides only with terrain"
            x, _, z = c.pos
            if _away_from_faces(u.terrain, [x], margin=0.1)[0]:
                # MuJoCo puts the contact midway through the penetration
                assert abs(z - u.terrain.height_at(x)) < abs(c.dist) + 0.01, (x, z, c.dist, u.terrain.height_at(x))
                checked += 1
        if term or trunc:
            env.reset()
    assert checked > 50


def test_walker_terrain_slopes_and_halfslope_cliffs_are_in_range() -> None:
    for env_id, has_cliffs in [("hatrl/WalkerTerrain-v0", False), ("hatrl/WalkerHalfSlope-v0", True)]:
        u = gym.make(env_id).unwrapped
        u.reset(seed=0)
        px, pz = u.terrain.px, u.terrain.pz
        dx, dz = np.diff(px), np.diff(pz)
        vertical = dx == 0
        slopes = dz[~vertical] / dx[~vertical]
        assert np.all(np.abs(slopes) <= np.tan(np.deg2rad(15.0)) + 1e-12)
        assert np.unique(np.round(slopes, 3)).size > 5
        assert px[1] == u._flat_start and pz[1] == 0.0
        if has_cliffs:
            drops = -dz[vertical]
            assert drops.size >= 5 and np.all((drops >= 0.1) & (drops <= 0.3)), "cliffs are drops in range"
        else:
            assert not vertical.any()
        assert np.abs(pz).max() <= 3.0


def test_walls_are_spaced_and_sized_as_configured() -> None:
    u = gym.make("hatrl/HalfCheetahWall-v0").unwrapped
    u.reset(seed=0)
    starts = u.wall_starts
    assert starts[0] >= 3.0 and np.all((np.diff(starts) >= 3.0) & (np.diff(starts) <= 5.0))
    assert starts[-1] > 200.0, "walls along the whole terrain"
    heights = u.terrain.height_at(starts + 0.15)  # mid-wall
    assert np.all((heights >= 0.15) & (heights <= 0.35))
    assert np.all(u.terrain.height_at(starts + 1.0) == 0.0), "ground between walls"


def test_wall_ramp_grows_the_same_walls_from_bumps_to_the_full_range() -> None:
    """A ramp scales each wall's drawn height by its near face's distance over the ramp: the same wall positions
    and, beyond the ramp, the same heights (the draws do not change); lower ones within it, in proportion."""
    ramp = 20.0
    plain = gym.make("hatrl/HalfCheetahWall-v0").unwrapped
    ramped = gym.make("hatrl/HalfCheetahWall-v0", wall_ramp=ramp).unwrapped
    plain.reset(seed=4)
    ramped.reset(seed=4)
    starts = plain.wall_starts
    np.testing.assert_array_equal(starts, ramped.wall_starts)
    h_plain, h_ramped = plain.terrain.height_at(starts + 0.15), ramped.terrain.height_at(starts + 0.15)
    within = starts < ramp
    assert within.sum() >= 3 and (~within).sum() > 40
    np.testing.assert_allclose(h_ramped[within], h_plain[within] * starts[within] / ramp, rtol=1e-12)
    np.testing.assert_array_equal(h_ramped[~within], h_plain[~within])
    assert h_ramped[0] <= 0.35 * 5.0 / ramp  # the first wall a bump (its face within 5 m: at most 9 cm)
    for bad in (-1.0, float("nan"), float("inf"), "20", True):
        with pytest.raises(ValueError, match="wall_ramp must be a finite length"):
            gym.make("hatrl/HalfCheetahWall-v0", wall_ramp=bad)


def test_terraces_are_flat_platforms_with_steps_in_range() -> None:
    u = gym.make("hatrl/HalfCheetahTerrace-v0").unwrapped
    u.reset(seed=0)
    dx, dz = np.diff(u.terrain.px), np.diff(u.terrain.pz)
    assert np.all(dz[dx > 0] == 0.0), "platforms are horizontal"
    steps = dz[dx == 0]
    assert steps.size > 50 and np.all((np.abs(steps) >= 0.1) & (np.abs(steps) <= 0.3))
    assert (steps > 0).any() and (steps < 0).any()
    assert 1.0 <= u.target_speed <= 3.0


def test_walker_forward_progress_is_rewarded_and_falling_terminates() -> None:
    env = gym.make("hatrl/WalkerTerrain-v0")
    env.reset(seed=0)
    u = env.unwrapped
    u.data.qvel[0] = 1.5
    _, _, terminated, _, info = env.step(np.zeros(6))
    assert info["reward_forward"] > 1.0 and info["reward_survive"] == 1.0 and not terminated
    u.data.qpos[2] = 1.4  # pitched over
    mujoco.mj_forward(u.model, u.data)
    _, _, terminated, _, info = env.step(np.zeros(6))
    assert terminated and info["reward_survive"] == 0.0
    # a zero-torque walker collapses and the episode ends long before the time limit
    env.reset(seed=1)
    ends = [env.step(np.zeros(6))[2] for _ in range(400)]
    assert any(ends)


@pytest.mark.parametrize("env_id", ["hatrl/HalfCheetahWall-v0", "hatrl/HalfCheetahTerrace-v0"])
def test_a_flipped_cheetah_terminates(env_id: str) -> None:
    env = gym.make(env_id)
    env.reset(seed=0)
    u = env.unwrapped
    u.data.qpos[2] = 2.0
    mujoco.mj_forward(u.model, u.data)
    _, _, terminated, _, info = env.step(np.zeros(6))
    assert terminated and info["reward_survive"] == 0.0


def test_terrace_speed_reward_peaks_at_the_target_speed() -> None:
    env = gym.make("hatrl/HalfCheetahTerrace-v0")
    obs, _ = env.reset(seed=2)
    u = env.unwrapped
    v_star = u.target_speed
    assert obs["goal"][-1] == v_star
    for v, expected in [(v_star, v_star), (0.0, 0.0), (2 * v_star, 0.0), (0.5 * v_star, 0.5 * v_star)]:
        assert u._reward_terms(v, np.zeros(6, np.float32), True)["reward_speed"] == pytest.approx(expected)


def test_running_off_the_far_end_truncates() -> None:
    env = gym.make("hatrl/HalfCheetahWall-v0", terrain_length=20.0)
    env.reset(seed=0)
    u = env.unwrapped
    u.data.qpos[0] = 16.5
    u.data.qpos[1] = 1.0  # above any wall
    mujoco.mj_forward(u.model, u.data)
    _, _, terminated, truncated, _ = env.step(np.zeros(6))
    assert truncated and not terminated


@pytest.mark.parametrize("env_id", TERRAIN_IDS)
def test_plane_slots_never_rise_above_the_window_surface_and_idle_slots_do_not_collide(env_id: str) -> None:
    """A slot in plane mode stands for its box's top face extended to infinity: exact only if that plane lies on or
    below the terrain everywhere in the window (checked on a dense grid); a slot in neither mode collides with
    nothing. Walls (a ground plane under the boxes) never use planes; the others do, somewhere."""
    u = gym.make(env_id).unwrapped
    u.reset(seed=11)
    m, pool = u.model, u.pool
    used = {"box": 0, "plane": 0, "off": 0}
    for x in np.random.default_rng(3).uniform(-3.0, 50.0, 150):
        pool.sync(x)
        grid = np.linspace(x - pool.behind, x + pool.ahead, 301)
        surface = u.terrain.height_at(grid)
        for slot, g in enumerate(pool.geoms):
            mode = pool._slot_mode[slot]
            used[mode] += 1
            b = pool.bodies[slot]
            if mode == "off":
                assert m.geom_contype[g] == m.geom_conaffinity[g] == m.body_contype[b] == m.body_conaffinity[b] == 0
                continue
            assert m.geom_contype[g] and m.body_contype[b] and m.geom_conaffinity[g] and m.body_conaffinity[b]
            if mode == "plane":
                assert m.geom_type[g] == mujoco.mjtGeom.mjGEOM_PLANE
                (px, _, pz), (w, _, qy, _) = m.body_pos[b], m.body_quat[b]
                slope = np.tan(-2.0 * np.arctan2(qy, w))  # the pitch about -y, as BoxPool._place writes it
                assert np.all(pz + slope * (grid - px) <= surface + 1e-7), f"plane above the surface near x={x}"
            else:
                assert m.geom_type[g] == mujoco.mjtGeom.mjGEOM_BOX
    assert used["box"] + used["plane"] > 0
    assert (used["plane"] == 0) == u.ground_plane, used


@pytest.mark.parametrize("name", ["WalkerTerrain", "WalkerHalfSlope", "HalfCheetahWall", "HalfCheetahTerrace"])
def test_obstacles_passed_counts_the_obstacles_behind_the_torso(name):
    import gymnasium as gym

    env = gym.make(f"hatrl/{name}-v0")
    _, info = env.reset(seed=4)
    u = env.unwrapped
    obstacles = u.terrain.obstacles
    assert len(obstacles) >= 5 and np.all(np.diff(obstacles) > 0) and info["obstacles_passed"] == 0
    for k in (0, 2):  # just short of obstacle k's end, then just past it
        for x, expect in ((obstacles[k] - 0.01, k), (obstacles[k] + 0.01, k + 1)):
            assert u.terrain.passed(x) == expect
    # the terrain's draws are unchanged by the new field: a reset with the same seed gives the same terrain
    state = u.terrain.state()
    env.reset(seed=4)
    for key, v in state.items():
        np.testing.assert_array_equal(u.terrain.state()[key], v)
    _, _, _, _, info = env.step(env.action_space.sample() * 0)
    assert info["obstacles_passed"] == u.terrain.passed(info["x_position"])
    env.close()


@pytest.mark.parametrize("kwargs", [
    {"slope_range_deg": (-10.0, 10.0), "plane_length_range": (1.5, 3.0)},  # half the window: 4 slots, not 3
    {"slope_range_deg": (-15.0, 15.0), "plane_length_range": (1.0, 1.5)},  # the shortest planes allowed
    {"slope_range_deg": (-15.0, 15.0), "plane_length_range": (1.0, 2.0), "drop_range": (0.1, 0.3)},  # cliffs
    {"slope_range_deg": (0.0, 0.0), "plane_length_range": (1.0, 1.5)},  # flat: coplanar pieces, one plane
])
def test_short_planes_get_the_slots_their_window_needs(kwargs: dict) -> None:
    """Every box a window meets is loaded, however short the planes: their tilted slabs reach past the planes'
    ends, which the slot count must allow for (planes of 1.5 m at +-10 degrees once raised a RuntimeError)."""
    env = gym.make("hatrl/WalkerTerrain-v0", **kwargs)
    u = env.unwrapped
    for seed in range(20):
        env.reset(seed=seed)
        xmin, xmax = u.terrain.box_extents()
        for x in np.random.default_rng(seed).uniform(-4.0, 55.0, 50):
            u.pool.sync(x)
            needed = np.flatnonzero((xmax > x - u.pool.behind) & (xmin < x + u.pool.ahead))
            _assert_loaded(u.pool, needed, x)
    env.close()


@pytest.mark.parametrize("env_id", TERRAIN_IDS)
def test_terrain_samples_from_the_ground_are_those_from_the_torso_plus_the_height(env_id: str) -> None:
    """``terrain_reference="ground"`` measures the terrain samples from the ground under the torso: the same
    information as the default (from the torso), shifted by the height above ground in ``state[0]``; on the flat
    start every sample is 0 instead of minus the height."""
    a = gym.make(env_id)
    b = gym.make(env_id, terrain_reference="ground")
    oa, _ = a.reset(seed=3)
    ob, _ = b.reset(seed=3)
    rng = np.random.default_rng(0)
    n = b.unwrapped._lookahead.size
    np.testing.assert_array_equal(oa["state"], ob["state"])
    for _ in range(40):
        np.testing.assert_allclose(ob["goal"][:n], oa["goal"][:n] + oa["state"][0], atol=1e-12)
        np.testing.assert_array_equal(ob["goal"][n:], oa["goal"][n:])  # task extras (e.g. the target speed)
        u = rng.uniform(-1, 1, a.action_space.shape)
        oa, *_ = a.step(u)
        ob, *_ = b.step(u)
    with pytest.raises(ValueError, match="terrain_reference must be one of"):
        gym.make(env_id, terrain_reference="feet")


def test_terrain_samples_from_the_ground_are_zero_on_flat_ground() -> None:
    env = gym.make("hatrl/WalkerTerrain-v0", slope_range_deg=(0.0, 0.0), terrain_reference="ground")
    obs, _ = env.reset(seed=0)
    assert obs["goal"].shape == (11,) and np.all(obs["goal"] == 0.0) and obs["state"][0] > 1.0


def test_slope_ramp_steepens_the_same_planes_from_flat_to_the_full_range() -> None:
    """A ramp scales each plane's drawn angle by its middle's distance past the flat start over the ramp: the
    same plane lengths and the same angles beyond the ramp (the draws do not change), gentler ones within it."""
    ramp = 10.0
    plain = gym.make("hatrl/WalkerTerrain-v0").unwrapped
    ramped = gym.make("hatrl/WalkerTerrain-v0", slope_ramp=ramp).unwrapped
    plain.reset(seed=3)
    ramped.reset(seed=3)
    a, b = plain.terrain, ramped.terrain
    np.testing.assert_array_equal(a.px, b.px)  # the same plane lengths (a ramp changes slopes only)
    start = plain._flat_start
    mids = 0.5 * (a.px[1:] + a.px[:-1])
    sa, sb = np.diff(a.pz) / np.diff(a.px), np.diff(b.pz) / np.diff(b.px)
    beyond, within = mids - start >= ramp, (mids > start) & (mids - start < ramp)
    assert beyond.sum() > 5 and within.sum() >= 2
    angle_a, angle_b = np.rad2deg(np.arctan(sa)), np.rad2deg(np.arctan(sb))
    np.testing.assert_allclose(angle_b[within], angle_a[within] * (mids[within] - start) / ramp, atol=1e-9)
    mirrored = np.sign(angle_b[beyond]) != np.sign(angle_a[beyond])  # a plane near the height limit flips
    np.testing.assert_allclose(np.abs(angle_b[beyond]), np.abs(angle_a[beyond]), atol=1e-9)
    assert not mirrored.all()
    assert np.all(sb[mids <= start] == 0.0)


@pytest.mark.parametrize("bad", [-1.0, float("nan"), float("inf"), "10", True])
def test_slope_ramp_must_be_a_length(bad) -> None:
    with pytest.raises(ValueError, match="slope_ramp must be a finite length"):
        gym.make("hatrl/WalkerTerrain-v0", slope_ramp=bad)


@pytest.mark.parametrize("x0", [0.0, 1.0, 2.0, 5.3])
def test_flat_walker_terrain_follows_walker2d_from_any_start(x0: float) -> None:
    """With every plane flat (slope_range_deg (0, 0)) the terrain is the stock floor in pieces: from the same state
    at any x, the same actions give Walker2d-v5's trajectory to rounding (the flat start and a flat plane once
    both collided as planes, two contacts per foot, which left the stock trajectory by 0.1 rad of pitch within
    70 steps from x >= 1 m)."""
    stock, ours = gym.make("Walker2d-v5").unwrapped, gym.make("hatrl/WalkerTerrain-v0",
                                                               slope_range_deg=(0.0, 0.0)).unwrapped
    actions = np.random.default_rng(0).uniform(-0.5, 0.5, size=(80, 6))
    paths = []
    for u in (stock, ours):
        u.reset(seed=0)
        qpos, qvel = u.init_qpos.copy(), u.init_qvel.copy()
        qpos[0] = x0
        if u is ours:
            u.pool.sync(x0)
        u.set_state(qpos, qvel)
        path = []
        for a in actions:
            *_, terminated, _, _ = u.step(a)
            path.append(u.data.qpos.copy())
            if terminated:
                break
        paths.append(np.array(path))
    assert len(paths[0]) == len(paths[1]) > 20
    np.testing.assert_allclose(paths[1], paths[0], atol=1e-9)
