"""Roll out saved policies: deterministic evaluations, and the ant's torso xy (``env.unwrapped.data.qpos[:2]``).

Three kinds, all run as jobs of a sweep (plotting never trains, nor rolls out):

* :func:`evaluation` (comparison, transfer range, period): ``hatrl evaluate``'s deterministic episodes of a
  run's final policy, with the task's own measures (reward terms per episode, info at the end: the ant's
  ``goals_reached``), so the report can say what the returns are made of.

* :func:`goal_trajectories` (trajectories experiment, Fig. 3d): the policy of a run, deterministic (mean
  action), toward one fixed goal direction: the task's goal arc is narrowed to the single angle ``theta``, so
  the first goal is exactly there (5 m away); an episode ends when it is reached, at termination, or after
  ``max_steps``.
* :func:`random_weight_trajectories` (ablation, Fig. 7): the *primitives* of a pretrained MCP/HAT run under gating
  weights ``w ~ U(0, 1)^k`` held fixed for a whole rollout (the gating network is bypassed). Diverse primitives
  give trajectories that fan out; collapsed ones give one trajectory however ``w`` is drawn.

Results are JSON-ready dicts; ``spread`` (mean distance of the final torso positions from their centroid) turns
the fan-out into a number the report can put a confidence interval on.
"""

from __future__ import annotations

import dataclasses
from pathlib import Path
from typing import Any

import numpy as np
import torch

from hatrl import kernels
from hatrl.agent import load_agent
from hatrl.errors import ConfigError
from hatrl.runs import load_checkpoint, read_config
from hatrl.threads import limit_threads


class SavedPolicy:
    """A run's policy and frozen observation normalizer, acting on single (unbatched) observations."""

    def __init__(self, run_dir: str | Path) -> None:
        self.run_dir = Path(run_dir)
        self.cfg = read_config(self.run_dir)
        ckpt = load_checkpoint(self.run_dir)
        limit_threads(self.cfg.torch_threads)
        agent = load_agent(self.run_dir, cfg=self.cfg, checkpoint=ckpt)
        self.policy = agent.policy
        self.obs_norm = agent.obs_norm
        self.low, self.high = agent.act_low, agent.act_high
        self.env_steps = agent.env_steps

    def make_env(self, **env_kwargs: Any) -> Any:
        """The run's task (its env kwargs, updated by ``env_kwargs``), wrapped as in training."""
        from hatrl.vec import env_factory

        return env_factory(self.cfg.task, {**self.cfg.env_kwargs, **env_kwargs})()

    def tensor_obs(self, raw: Any) -> Any:
        """A single raw observation -> the normalized batch of one the policy reads."""
        batched = {k: np.asarray(v)[None] for k, v in raw.items()} if isinstance(raw, dict) else np.asarray(raw)[None]
        obs = self.obs_norm.normalize(batched)
        return {k: torch.from_numpy(v) for k, v in obs.items()} if isinstance(obs, dict) else torch.from_numpy(obs)


def evaluation(run_dir: str | Path, episodes: int = 5, seed: int = 0) -> dict[str, Any]:
    """:func:`hatrl.evaluation.evaluate_policy` of the run, deterministic; the run directory is not written to."""
    from hatrl.evaluation import evaluate_policy

    return evaluate_policy(run_dir, episodes=episodes, seed=seed, deterministic=True)


def _xy(env: Any) -> list[float]:
    return [float(v) for v in env.unwrapped.data.qpos[:2]]


def goal_trajectories(run_dir: str | Path, theta: float, episodes: int = 3, seed: int = 0,
                      max_steps: int = 1000) -> dict[str, Any]:
    """Torso xy paths of ``episodes`` deterministic episodes toward the goal in direction ``theta`` (rad)."""
    sp = SavedPolicy(run_dir)
    env = sp.make_env(goal_arc=(float(theta), float(theta)))
    out = []
    try:
        with torch.no_grad():
            for ep in range(episodes):
                raw, info = env.reset(seed=seed * 1000 + ep)
                goal = [float(v) for v in info["goal"]]
                state = sp.policy.initial_state(1)
                path, ret, reached, dmin = [_xy(env)], 0.0, False, float(info["distance_to_goal"])
                for _ in range(max_steps):
                    step = kernels.act(sp.policy, sp.tensor_obs(raw), state, deterministic=True)
                    state = step.state
                    a = np.clip(step.actions.numpy()[0], sp.low, sp.high)
                    raw, r, term, trunc, info = env.step(a)
                    path.append(_xy(env))
                    ret += float(r)
                    dmin = min(dmin, float(np.linalg.norm(np.asarray(goal) - np.asarray(path[-1]))))
                    if info.get("goals_reached", 0) > 0:
                        reached = True
                        break
                    if term or trunc:
                        break
                out.append({"xy": path, "goal": goal, "return": ret, "reached": reached, "min_distance": dmin,
                            "steps": len(path) - 1})
    finally:
        env.close()
    return {"env_steps_trained": sp.env_steps, "theta": theta, "episodes": out,
            "reached_fraction": float(np.mean([e["reached"] for e in out])),
            "min_distance_mean": float(np.mean([e["min_distance"] for e in out]))}


def random_weight_trajectories(run_dir: str | Path, samples: int = 8, steps: int = 200,
                               seed: int = 0) -> dict[str, Any]:
    """Torso xy of ``samples`` rollouts of ``steps`` steps, each under its own fixed ``w ~ U(0, 1)^k``."""
    from hatrl.distributions import composite_gaussian

    sp = SavedPolicy(run_dir)
    pol = sp.policy
    if not hasattr(pol, "primitive_params") or not hasattr(pol, "n_primitives"):
        raise ConfigError(f"{run_dir} is a {sp.cfg.method!r} run: random-weight rollouts need the primitives of "
                          "an MCP/HAT policy")
    rng = np.random.default_rng(seed)
    env = sp.make_env()
    out = []
    try:
        with torch.no_grad():
            for i in range(samples):
                w = torch.from_numpy(rng.uniform(0.0, 1.0, size=(1, pol.n_primitives)).astype(np.float32))
                raw, _ = env.reset(seed=seed * 1000 + i)
                path = [_xy(env)]
                for _ in range(steps):
                    obs = sp.tensor_obs(raw)
                    s = obs[pol.state_key] if isinstance(obs, dict) else obs
                    mu, log_std = pol.primitive_params(s.flatten(1))
                    mean, _ = composite_gaussian(mu, log_std, w, pol.composite_log_std_max)
                    raw, _, term, trunc, _ = env.step(np.clip(mean.numpy()[0], sp.low, sp.high))
                    path.append(_xy(env))
                    if term or trunc:
                        break
                out.append({"w": w[0].tolist(), "xy": path})
    finally:
        env.close()
    ends = np.array([np.subtract(p["xy"][-1], p["xy"][0]) for p in out])  # displacement of each rollout
    spread = float(np.mean(np.linalg.norm(ends - ends.mean(0), axis=1)))
    return {"env_steps_trained": sp.env_steps, "samples": out, "spread": spread,
            "config": dataclasses.asdict(sp.cfg)}
