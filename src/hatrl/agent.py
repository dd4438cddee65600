"""A run's policy, built and loaded to act: what evaluations, videos and rollouts run, without the training engine.

:func:`make_policy` builds a method's policy for a run's config and spaces, seeded as in training (what
:func:`hatrl.train.build` gives the engine); :func:`load_agent` builds it for a run directory and loads its last
checkpoint's parameters and frozen observation normalizer into an :class:`Agent`. An :class:`Agent` has the
attributes :func:`hatrl.evaluation.run_episodes` reads of the engine (``policy``, ``obs_norm``, ``kernels``,
``act_low``, ``act_high``), so an evaluation acts as the engine's rollouts do.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np
import torch

from hatrl.algos.ppo import obs_normalizer
from hatrl.config import TrainConfig
from hatrl.errors import ConfigError
from hatrl.kernels import PolicyKernels, kernels_for
from hatrl.methods import get_method
from hatrl.normalization import ObsNormalizer
from hatrl.policies.base import Policy
from hatrl.runs import load_checkpoint, read_config
from hatrl.vec import make_vector_env


def make_policy(cfg: TrainConfig, observation_space: gym.Space, action_space: gym.Space) -> Policy:
    """``cfg.method``'s policy (its transfer variant when ``cfg.init_from`` is set) for these spaces, its initial
    parameters drawn after ``torch.manual_seed(cfg.seed)``. A policy too large for memory raises a
    :class:`ConfigError` that names the fix."""
    transfer = cfg.init_from is not None
    method = get_method(cfg.method, transfer=transfer)
    method_kwargs = method.resolve_kwargs(cfg.method_kwargs, transfer)
    torch.manual_seed(cfg.seed)  # the policy's initial parameters follow the seed too
    try:
        return method.make_policy(observation_space, action_space, dict(cfg.policy_kwargs), method_kwargs)
    except (MemoryError, RuntimeError) as e:  # torch's CPU allocator raises a RuntimeError
        if not isinstance(e, MemoryError) and "allocate memory" not in str(e):
            raise
        raise ConfigError(f"the {cfg.method} policy's networks do not fit in memory ({str(e).splitlines()[0]}"
                          "); give smaller layer sizes in --policy-kwargs") from None


class Agent:
    """A run's policy acting: in eval mode, with its frozen observation normalizer, its fast-path kernels
    (:func:`hatrl.kernels.kernels_for` at the run's ``ppo.kernels``, as its training rollouts) and the action
    bounds its actions are clipped to (``[A]`` each)."""

    def __init__(self, cfg: TrainConfig, policy: Policy, obs_norm: ObsNormalizer, action_space: gym.Space,
                 env_steps: int = 0) -> None:
        self.cfg = cfg
        """The run's config (as the caller gave it: another task, render kwargs)."""
        self.kernels: PolicyKernels | None = kernels_for(policy, cfg.ppo.kernels)
        self.policy = policy.eval()
        self.obs_norm = obs_norm
        self.act_low = action_space.low.astype(np.float32)
        self.act_high = action_space.high.astype(np.float32)
        self.env_steps = env_steps
        """Env steps the checkpoint's policy was trained for."""


def load_agent(run_dir: str | Path, envs: Any = None, *, cfg: TrainConfig | None = None,
               checkpoint: dict[str, Any] | None = None) -> Agent:
    """The :class:`Agent` of run ``run_dir``: its policy built as in training (:func:`make_policy`) and its last
    checkpoint's parameters and observation normalizer loaded.

    ``envs``: the vector env it is to act on, whose single spaces it is built for; None: a one-env vector env of
    the run's task, made for its spaces and closed here. ``cfg``: the run's config as the caller changed it
    (another ``task`` or ``env_kwargs``; default the run's own, ``config.json``); ``checkpoint``: the run's
    checkpoint when the caller has read it (default: read here). Spaces other than the checkpoint's raise a
    :class:`ConfigError` (the policy cannot act there)."""
    run_dir = Path(run_dir)
    cfg = cfg if cfg is not None else read_config(run_dir)
    ckpt = checkpoint if checkpoint is not None else load_checkpoint(run_dir)
    own = envs is None
    if own:
        envs = make_vector_env(cfg.task, 1, "sync", cfg.env_kwargs)
    try:
        obs_space, act_space = envs.single_observation_space, envs.single_action_space
        policy = make_policy(cfg, obs_space, act_space)
        obs_norm = obs_normalizer(cfg.ppo, obs_space)
    finally:
        if own:
            envs.close()
    if ckpt["observation_space"] != obs_space or ckpt["action_space"] != act_space:
        raise ConfigError(f"{cfg.task} has other observation or action spaces than the run's task: its policy "
                          "cannot act there (evaluate on a task of the same robot and observations)")
    st = ckpt["engine"]
    agent = Agent(cfg, policy, obs_norm, act_space, env_steps=int(st["counters"]["env_steps"]))
    agent.policy.load_state_dict(st["policy"])
    agent.obs_norm.load_state_dict(st["obs_norm"])
    return agent
