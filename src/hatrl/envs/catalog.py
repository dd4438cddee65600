"""What ``hatrl tasks`` shows: every task's description, spaces and keywords, and a snapshot picture of each.

The listing is read from the tasks themselves (the class docstring's Description section, the constructor's
signature, the registered keywords, the spaces of a constructed env), so it cannot drift from the code.
Snapshots render one frame after a seeded reset with ``render_mode="rgb_array"`` from a free camera framed on
the robot and what lies ahead of it (the ant's goal disc; the next metres of terrain, walls or terraces).
Headless rendering needs ``MUJOCO_GL=egl`` here; :func:`snapshot` sets it if unset, which only takes effect
before MuJoCo's rendering is first imported, so the CLI calls it first thing.
"""

from __future__ import annotations

import importlib
import inspect
import os
import re
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from hatrl.envs import TASKS, Task

# constructor parameters that are plumbing, not task keywords
_NOT_KEYWORDS = {"self", "kwargs", "default_camera_config"}


@dataclass(frozen=True)
class TaskInfo:
    """One task as ``hatrl tasks`` lists it."""

    task: Task
    description: str
    """The first sentence of the class docstring's Description section."""
    keywords: dict[str, Any]
    """Constructor keyword -> the value this task uses (class default, or the registered override)."""
    overrides: tuple[str, ...]
    """The keywords the registration sets (what makes this task differ from its class defaults)."""
    action_space: str
    state_size: int
    goal_size: int


def task_class(task: Task) -> type:
    module, name = task.entry_point.split(":")
    return getattr(importlib.import_module(module), name)


def describe(cls: type) -> str:
    """First sentence of the ``## Description`` section of ``cls``'s docstring (Markdown backticks dropped)."""
    doc = inspect.getdoc(cls) or ""
    match = re.search(r"## Description\s*\n(.*?)(?:\n\s*\n|\n##|$)", doc, re.S)
    text = " ".join((match.group(1) if match else doc).split())
    first = re.split(r"(?<=[a-z0-9)\]])\. (?=[A-Z`])", text, maxsplit=1)[0].rstrip(".")
    return first.replace("`", "") + "."


def keywords(cls: type, overrides: dict[str, Any]) -> dict[str, Any]:
    """The constructor's keywords with their defaults, the registered ``overrides`` applied."""
    out = {}
    for name, p in inspect.signature(cls.__init__).parameters.items():
        if name in _NOT_KEYWORDS or p.kind in (p.VAR_KEYWORD, p.VAR_POSITIONAL):
            continue
        out[name] = overrides.get(name, p.default)
    return out


def task_info(task: Task) -> TaskInfo:
    import gymnasium as gym

    cls = task_class(task)
    env = gym.make(task.id)
    try:
        space = env.observation_space
        state, goal = space["state"].shape[0], space["goal"].shape[0]
        act = env.action_space
        action = f"Box({act.low.min():g}, {act.high.max():g}, {act.shape}, {act.dtype})"
    finally:
        env.close()
    return TaskInfo(task, describe(cls), keywords(cls, task.kwargs), tuple(task.kwargs), action, state, goal)


def catalog(names: list[str] | None = None) -> list[TaskInfo]:
    """Every task (or those named, by name or id), in ``TASKS`` order."""
    return [task_info(t) for t in select(names)]


def select(names: list[str] | None) -> list[Task]:
    """Tasks by name (``AntArc1``) or id (``hatrl/AntArc1-v0``); all of them for ``None`` or ``[]``."""
    if not names:
        return list(TASKS.values())
    by_id = {t.id: t for t in TASKS.values()}
    out = []
    for n in names:
        task = TASKS.get(n) or by_id.get(n)
        if task is None:
            raise KeyError(f"unknown task {n!r}; known: {', '.join(TASKS)}")
        out.append(task)
    return out


def _fmt(value: Any) -> str:
    if isinstance(value, float):
        return f"{value:.4g}"
    if isinstance(value, tuple | list):
        inner = ", ".join(_fmt(v) for v in value)
        return f"({inner})" if len(value) != 1 else f"({inner},)"
    return repr(value)


def format_listing(infos: list[TaskInfo]) -> str:
    """The text ``hatrl tasks`` prints: per task its id, family and role, description, spaces, keywords."""
    blocks = []
    for info in infos:
        t = info.task
        kw = ", ".join(f"{k}={_fmt(v)}" + ("*" if k in info.overrides else "") for k, v in info.keywords.items())
        blocks.append("\n".join([
            f"{t.id}  ({t.family}, {t.role})",
            f"  {info.description}",
            f"  action: {info.action_space}",
            f"  observation: Dict(state: Box({info.state_size},), goal: Box({info.goal_size},)); flat=True: "
            f"Box({info.state_size + info.goal_size},)",
            f"  keywords: {kw}",
        ]))
    return "\n\n".join(blocks) + "\n\n(* set by the registration; any keyword can be passed with --env-kwargs)"


# ---------------------------------------------------------------- snapshots

def _camera(env: Any, family: str) -> dict[str, Any]:
    """A free camera framing the robot and what it faces, from the current state."""
    import mujoco

    u = env.unwrapped
    base = {"type": mujoco.mjtCamera.mjCAMERA_FREE}
    if family == "ant":  # from behind and above (+x, its initial heading, points up the image)
        pts = np.vstack([u.data.qpos[:2], arc_points(u)[:, :2]])
        lo, hi = pts.min(axis=0), pts.max(axis=0)
        extent = hi - lo
        return {**base, "lookat": np.array([*(lo + hi) / 2, 0.0]), "azimuth": 0.0, "elevation": -60.0,
                "distance": 2.0 + 1.3 * max(extent[0] / 0.95, extent[1] / 1.25, 3.0)}
    x, z = u.torso_xz  # planar tasks: from the side, the robot and the next metres of terrain
    ahead, distance = (3.0, 8.0) if family == "walker" else (3.5, 9.5)
    ground = float(u.terrain.height_at(x + ahead))
    return {**base, "lookat": np.array([x + ahead, 0.0, (z + ground) / 2]), "azimuth": 90.0,
            "elevation": -8.0, "distance": distance}


def arc_points(u: Any, n: int = 24) -> NDArray[np.float64]:
    """(n, 3) points on the ant's goal arc (where the next goal can be drawn), around the torso."""
    theta = np.linspace(*u.goal_arc, n)
    xy = u.data.qpos[:2] + u._goal_radius * np.stack([np.cos(theta), np.sin(theta)], axis=1)
    return np.hstack([xy, np.full((n, 1), 0.02)])


def snapshot(task: Task, path: str | Path, *, width: int = 480, height: int = 320, seed: int = 0,
             settle_steps: int = 10) -> Path:
    """Render ``task`` after ``reset(seed=seed)`` and ``settle_steps`` zero-action steps (the robot lands on its
    feet) into the PNG ``path``. The ant's goal arc is drawn as small pink spheres, its goal is the red disc."""
    os.environ.setdefault("MUJOCO_GL", "egl")
    import gymnasium as gym
    import mujoco
    from PIL import Image

    env = gym.make(task.id, render_mode="rgb_array", width=width, height=height)
    try:
        env.reset(seed=seed)
        for _ in range(settle_steps):
            env.step(np.zeros(env.action_space.shape, dtype=env.action_space.dtype))
        u = env.unwrapped
        renderer = u.mujoco_renderer
        renderer.default_cam_config = _camera(env, task.family)  # applied when the viewer is made, just below
        viewer = renderer._get_viewer(env.render_mode)
        if task.family == "ant":
            for p in arc_points(u):
                viewer.add_marker(type=mujoco.mjtGeom.mjGEOM_SPHERE, pos=p, size=np.full(3, 0.07),
                                  rgba=np.array([1.0, 0.55, 0.55, 0.8]))
        frame = env.render()
    finally:
        env.close()
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    Image.fromarray(np.asarray(frame, dtype=np.uint8)).save(path, optimize=True)
    return path


def snapshot_all(out_dir: str | Path, names: list[str] | None = None, **kwargs: Any) -> list[Path]:
    """One ``<Name>.png`` per task (or those named) in ``out_dir``."""
    return [snapshot(t, Path(out_dir) / f"{t.name}.png", **kwargs) for t in select(names)]
