"""What a reset costs (new terrain written in place) against an episode's steps, and the step cost against Gymnasium.

Table 1, per task: the median ``env.reset()`` (draw a terrain from ``np_random``, load it: box arrays for the
collision slots, the visual heightfield rewritten in place; reset the physics), its two terrain parts, and what
recompiling the model instead would cost (``MjSpec`` compile of the same model, as a per-reset XML route would
need), each as a share of one 1000-step episode's step time under random actions.

Table 2, per task: env step time under random actions (through ``gym.make``, wrappers included, resets excluded)
against its Gymnasium counterpart (Ant-v5, Walker2d-v5, HalfCheetah-v5), the two alternating every 100 steps in
one process; the bar is a ratio <= 1.25. Measured twice for the terrain tasks: from the reset state, and
"spread" with every episode moved to a random place along the terrain (random actions alone never get past the
flat start, where the collision is one plane; a walking policy spends its time over slopes, ledges, walls).

Times are this thread's CPU time (``time.thread_time_ns``), so other processes on a shared machine do not inflate
them; MuJoCo steps in the calling thread.

    python benchmarks/terrain_reset.py            # about a minute here
    python benchmarks/terrain_reset.py --quick    # a few seconds, noisier
"""

from __future__ import annotations

import argparse
import datetime as dt
import os
import platform
import statistics
import time
from pathlib import Path

import gymnasium as gym
import mujoco
import numpy as np

import hatrl
from hatrl.envs import TASKS
from hatrl.envs.collision import compile_planar_model
from hatrl.envs.planar import PlanarTerrainEnv

RESULTS = Path(__file__).resolve().parent / "results" / "terrain_reset.md"
COUNTERPART = {"ant": "Ant-v5", "walker": "Walker2d-v5", "cheetah": "HalfCheetah-v5"}
FINDINGS = "## Findings"
"""Everything from this heading on in the results file is kept when the script rewrites it."""


def _median_us(fn, reps: int) -> float:
    times = []
    for _ in range(reps):
        t0 = time.thread_time_ns()
        fn()
        times.append(time.thread_time_ns() - t0)
    return statistics.median(times) / 1e3


def _spread(env: gym.Env, rng: np.random.Generator) -> None:
    """Move a freshly reset robot to a uniformly drawn x along the terrain (standing on it there): the places a
    walking policy visits, where the obstacles are, instead of the flat start that random actions never leave."""
    u = env.unwrapped
    x = float(rng.uniform(0.0, 40.0))
    u.data.qpos[0] += x
    u.data.qpos[1] += 0.2  # dropped from a little above: no foot starts inside a slope or a step
    if isinstance(u, PlanarTerrainEnv):
        u.data.qpos[1] += float(u.terrain.height_at(u.torso_xz[0]))
    mujoco.mj_forward(u.model, u.data)


def paired_step_times(ours: str, theirs: str, n_steps: int, chunk: int = 100,
                      spread: bool = False) -> tuple[float, float, float]:
    """Step both envs under uniform random actions in alternating chunks of ``chunk`` steps (resets excluded),
    so load changes on a shared machine hit both alike; with ``spread``, every episode starts at a random place
    along the terrain (:func:`_spread`, the same x for both). Returns (ours µs/step, theirs µs/step, median of
    the per-chunk ratios)."""
    envs = [gym.make(ours), gym.make(theirs)]
    rng = np.random.default_rng(0)
    places = [np.random.default_rng(1), np.random.default_rng(1)]
    for env, place in zip(envs, places, strict=True):
        env.reset(seed=0)
        if spread:
            _spread(env, place)
    totals, ratios = [0, 0], []
    for c in range(n_steps // chunk):
        chunk_ns = [0, 0]
        for i in ((0, 1) if c % 2 == 0 else (1, 0)):
            env = envs[i]
            actions = rng.uniform(-1, 1, (chunk, *env.action_space.shape)).astype(np.float32)
            for a in actions:
                t0 = time.thread_time_ns()
                _, _, term, trunc, _ = env.step(a)
                chunk_ns[i] += time.thread_time_ns() - t0
                if term or trunc:
                    env.reset()
                    if spread:
                        _spread(env, places[i])
        totals = [t + n for t, n in zip(totals, chunk_ns, strict=True)]
        ratios.append(chunk_ns[0] / chunk_ns[1])
    for env in envs:
        env.close()
    n = (n_steps // chunk) * chunk
    return totals[0] / n / 1e3, totals[1] / n / 1e3, statistics.median(ratios)


def reset_costs(env_id: str, reps: int) -> dict[str, float]:
    env = gym.make(env_id)
    env.reset(seed=0)
    u = env.unwrapped
    out = {"reset": _median_us(env.reset, reps)}
    if isinstance(u, PlanarTerrainEnv):
        terrain = u._generate_terrain()
        out["generate"] = _median_us(u._generate_terrain, reps)
        out["write"] = _median_us(lambda: u._load_terrain(terrain), reps)
        out["recompile"] = _median_us(
            lambda: compile_planar_model(u.fullpath, n_slots=u.pool.n_slots, ground_plane=u.ground_plane,
                                         x_range=u._x_range, limit=u._limit, total_mass=u.total_mass),
            max(3, reps // 50))
        out["boxes"] = float(len(terrain.boxes))
    env.close()
    return out


def _cell(costs: dict[str, float], key: str, episode_us: float | None = None) -> str:
    if key not in costs:
        return "-"
    text = f"{costs[key]:.0f}"
    return text if episode_us is None else f"{text} ({100 * costs[key] / episode_us:.3f}%)"


def machine() -> str:
    from hatrl.runs import cpu_name

    cpu = cpu_name()
    load = os.getloadavg()[0] if hasattr(os, "getloadavg") else float("nan")
    return (f"{cpu}, {os.cpu_count()} cores (load average {load:.1f} at the start); Python "
            f"{platform.python_version()}, numpy {np.__version__}, mujoco {mujoco.__version__}, gymnasium "
            f"{gym.__version__}, hatrl {hatrl.__version__}; {dt.date.today().isoformat()}")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true", help="fewer repetitions (noisier)")
    args = parser.parse_args()
    reps, n_steps = (50, 1000) if args.quick else (400, 6000)
    header = machine()

    rows1, rows2 = [], []
    for task in TASKS.values():
        costs = reset_costs(task.id, reps)
        theirs = COUNTERPART[task.family]
        step_ours, step_theirs, ratio = paired_step_times(task.id, theirs, n_steps)
        spread = "-"
        if task.family != "ant":  # the ant's floor is flat everywhere: nothing to spread over
            spread = f"{paired_step_times(task.id, theirs, n_steps, spread=True)[2]:.2f}"
        episode = 1000 * step_ours
        rows1.append(f"| {task.name} | {_cell(costs, 'reset', episode)} | {_cell(costs, 'generate')} "
                     f"| {_cell(costs, 'write')} | {int(costs.get('boxes', 0)) or '-'} "
                     f"| {_cell(costs, 'recompile', episode)} | {episode / 1e3:.0f} |")
        rows2.append(f"| {task.name} | {step_ours:.1f} | {theirs} | {step_theirs:.1f} | {ratio:.2f} | {spread} |")

    text = "\n".join([
        "# Terrain reset cost and step cost",
        "",
        f"Machine: {header}.",
        f"`python benchmarks/terrain_reset.py{' --quick' if args.quick else ''}`: medians over {reps} resets; "
        f"step times over {n_steps} random-action steps per env, ours and theirs alternating every 100 steps; "
        "thread CPU time.",
        "",
        "## Reset (new terrain, loaded in place) vs one 1000-step episode",
        "",
        "Times in µs; in brackets, the share of one episode's step time. *recompile instead* is what compiling",
        "the model again would cost per reset (the route not taken).",
        "",
        "| task | reset | terrain draw | terrain load | boxes | recompile instead | episode (ms) |",
        "|---|---|---|---|---|---|---|",
        *rows1,
        "",
        "## Step cost vs the Gymnasium counterpart (random actions, resets excluded)",
        "",
        "*ratio*: episodes from the reset state (random actions never leave the flat start of the walker and",
        "terrace tasks); *ratio, spread*: every episode moved to a uniformly drawn x in [0, 40] m, over the",
        "obstacles, where a walking policy spends its time (the same x for the counterpart). Median over chunks.",
        "",
        "| task | ours (µs/step) | counterpart | theirs (µs/step) | ratio | ratio, spread |",
        "|---|---|---|---|---|---|",
        *rows2,
        "",
    ])
    print(text)
    RESULTS.parent.mkdir(parents=True, exist_ok=True)
    old = RESULTS.read_text() if RESULTS.exists() else ""
    if FINDINGS in old:  # hand-written findings survive a rerun
        text += "\n" + old[old.index(FINDINGS):]
    RESULTS.write_text(text)
    print(f"wrote {RESULTS}")


if __name__ == "__main__":
    main()
