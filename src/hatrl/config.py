"""Typed, frozen run configurations. Every field carries its documentation in ``metadata["help"]``,
which is also what ``hatrl train --help`` prints, so the docs and the CLI cannot drift apart.

Defaults are the SB3 / CleanRL MuJoCo PPO defaults (Schulman et al. 2017, and Andrychowicz et al. 2021,
"What Matters in On-Policy RL"), which are the natural starting point for the paper's tasks.
"""

from __future__ import annotations

import dataclasses
import json
import math
from dataclasses import dataclass, field
from typing import Any

from hatrl.errors import ConfigError


def doc_field(default: Any, help: str, **kw: Any) -> Any:
    """A dataclass field with ``default`` (a dict or list is copied per instance) and its documentation in
    ``metadata["help"]``."""
    if isinstance(default, dict | list):
        return field(default_factory=lambda d=default: type(d)(d), metadata={"help": help, **kw})
    return field(default=default, metadata={"help": help, **kw})


_f = doc_field  # the short name this module's fields use

KERNELS = ("numpy", "numpy-flat", "torch")
"""The values of :attr:`PPOConfig.kernels`, the engine's fast paths (what each is: :mod:`hatrl.kernels`)."""


@dataclass(frozen=True)
class PPOConfig:
    """PPO + GAE hyperparameters (one update = one rollout of ``n_steps`` per env, then ``n_epochs``)."""

    n_steps: int = _f(2048, "environment steps per env per update (rollout length)")
    n_epochs: int = _f(10, "passes over the rollout per update")
    minibatch_size: int = _f(64, "samples per gradient step")
    lr: float = _f(3e-4, "Adam learning rate")
    group_lr: dict = _f({}, "JSON dict of learning rates of the policy's named parameter groups, e.g. "
                            "'{\"gating\": 1e-3}' (groups: see the method's policy; HAT/MCP: primitives, gating, "
                            "critic); the groups not named use --lr. --anneal-lr scales every group alike")
    anneal_lr: bool = _f(False, "linearly anneal the learning rate to 0 over the run")
    gamma: float = _f(0.99, "discount factor")
    gae_lambda: float = _f(0.95, "GAE lambda")
    clip_coef: float = _f(0.2, "PPO surrogate clipping range")
    clip_vloss: bool = _f(False, "clip the value loss around the old values (SB3 default: off)")
    vf_coef: float = _f(0.5, "value-loss coefficient")
    ent_coef: float = _f(0.0, "entropy-bonus coefficient")
    max_grad_norm: float = _f(0.5, "global gradient-norm clip")
    norm_adv: bool = _f(True, "normalize advantages per minibatch")
    target_kl: float | None = _f(None, "stop the epochs of an update early when approx-KL exceeds this")
    adam_eps: float = _f(1e-5, "Adam epsilon (CleanRL/SB3 PPO use 1e-5)")
    norm_obs: bool = _f(True, "running mean/std normalization of observations (per Dict key)")
    norm_obs_keys: str = _f("all", "the keys of a Dict observation that --norm-obs normalizes, comma-separated "
                                   "(e.g. state), or all; the others reach the policy as the task gives them. For "
                                   "task information that is 0 most of the time (terrain ahead on a flat start), "
                                   "whose running std is then tiny and blows up the first obstacle to the clip")
    norm_reward: bool = _f(True, "scale rewards by the running std of the discounted return")
    freeze_obs_norm: bool = _f(True, "freeze the normalization statistics of the observation keys that a frozen "
                                     "parameter group reads, while it is frozen, so that it stays the same "
                                     "function of the raw state (false: every statistic adapts in every update, "
                                     "the behaviour before; for measuring what the freezing does)")
    clip_obs: float = _f(10.0, "clip normalized observations to [-clip_obs, clip_obs]")
    clip_reward: float = _f(10.0, "clip scaled rewards to [-clip_reward, clip_reward]")
    kernels: str = _f("numpy", "the engine's fast path (hatrl.kernels): numpy (numpy rollout inference and "
                               "closed-form numpy gradients for the flat and the composite policy: fastest), "
                               "numpy-flat (numpy rollout inference, the composite's gradient by autograd: for a "
                               "composite loss changed or studied in torch, which the hand-derived closed form "
                               "does not follow) or torch (torch and autograd only: the reference); the fast paths "
                               "change float32 rounding, not the distribution")

    def __post_init__(self) -> None:
        for f in dataclasses.fields(self):  # an inf or NaN passes the range tests below and poisons the update
            v = getattr(self, f.name)
            if isinstance(v, float) and not math.isfinite(v):
                raise ConfigError(f"--{f.name.replace('_', '-')} must be a finite number, got {v!r}")
        positive = ["n_steps", "n_epochs", "minibatch_size", "lr", "clip_coef", "max_grad_norm", "adam_eps",
                    "clip_obs", "clip_reward"]
        for name in positive:
            if not getattr(self, name) > 0:
                raise ConfigError(f"--{name.replace('_', '-')} must be > 0, got {getattr(self, name)!r}")
        for name in ["gamma", "gae_lambda"]:
            if not 0.0 <= getattr(self, name) <= 1.0:
                raise ConfigError(f"--{name.replace('_', '-')} must lie in [0, 1], got {getattr(self, name)!r}")
        for name in ["vf_coef", "ent_coef"]:
            if getattr(self, name) < 0:
                raise ConfigError(f"--{name.replace('_', '-')} must be >= 0, got {getattr(self, name)!r}")
        for name, v in self.group_lr.items():
            if not (isinstance(name, str) and name) or isinstance(v, bool) or not isinstance(v, int | float) \
                    or not (math.isfinite(v) and v > 0):
                raise ConfigError(f"--group-lr takes parameter-group names and learning rates > 0, e.g. "
                                  f"'{{\"gating\": 1e-3}}'; got {name!r}: {v!r}")
        if self.kernels not in KERNELS:
            raise ConfigError(f"--kernels must be one of {', '.join(KERNELS)}, got {self.kernels!r}")
        names = [k.strip() for k in self.norm_obs_keys.split(",")]
        if not all(names) or ("all" in names and len(names) > 1):
            raise ConfigError(f"--norm-obs-keys must be all or comma-separated observation keys (e.g. state), got "
                              f"{self.norm_obs_keys!r}")
        if self.target_kl is not None and self.target_kl <= 0:
            raise ConfigError(f"--target-kl must be > 0 (or omitted), got {self.target_kl!r}")

    def obs_norm_keys(self) -> frozenset[str] | None:
        """:attr:`norm_obs_keys` as a set of keys, None for all."""
        names = frozenset(k.strip() for k in self.norm_obs_keys.split(","))
        return None if names == {"all"} else names


MAX_N_ENVS = 1024
"""The most envs one run steps: far beyond what speeds a run on a CPU, far below what exhausts memory (100000
MuJoCo envs were an out-of-memory traceback)."""


@dataclass(frozen=True)
class TrainConfig:
    """One training run: a task, a method, a budget and the PPO settings."""

    task: str = _f("", "Gymnasium id of the task (any registered id, e.g. hatrl/AntContinuousGoal-v0)")
    method: str = _f("gaussian", "training method (see `hatrl methods`)")
    total_steps: int = _f(1_000_000, "total environment steps (summed over envs)")
    seed: int = _f(0, "random seed (python, numpy, torch, environments)")
    n_envs: int = _f(1, "parallel environments")
    vector: str = _f("sync", "vectorization: sync (one process) or async (one subprocess per env)")
    env_kwargs: dict = _f({}, "JSON dict of keyword arguments for gymnasium.make")
    policy_kwargs: dict = _f({}, "JSON dict of keyword arguments for the method's policy")
    method_kwargs: dict = _f({}, "JSON dict of keyword arguments for the method (e.g. alpha, beta, period)")
    preset: str | None = _f(None, "settings preset the unset values came from (hatrl presets; default: standard for "
                                  "the hatrl tasks, sb3-defaults for other ids; a transfer starts from its source "
                                  "run's PPO). A record: every value it gave is in this config, and an alias "
                                  "(standard) is recorded as the version it names (standard-v1)")
    checkpoint_every: int = _f(10, "write checkpoint.pt every this many updates (and at the end)")
    torch_threads: int = _f(1, "threads of torch's intra-op pool and of numpy's BLAS (1 is fastest for these small "
                               "networks, and several runs on a machine would contend for its cores)")
    tensorboard: bool = _f(True, "write TensorBoard events beside progress.csv")
    init_from: str | None = _f(None, "run directory whose checkpoint initializes the policy (transfer)")
    eval_every: int = _f(0, "every this many updates (and at the end), evaluate the deterministic policy on "
                            "fresh episodes into evals.jsonl: the skill curve (0: never). Training is unchanged")
    eval_episodes: int = _f(5, "episodes per periodic evaluation (--eval-every)")
    ppo: PPOConfig = field(default_factory=PPOConfig, metadata={"help": "PPO hyperparameters"})

    def __post_init__(self) -> None:
        if not self.task:
            raise ConfigError("--task is required, e.g. --task HalfCheetah-v5 (see `hatrl tasks`)")
        if self.total_steps <= 0:
            raise ConfigError(f"--steps must be > 0, got {self.total_steps}")
        if not 0 <= self.seed < 2**32:  # numpy's seed range
            raise ConfigError(f"--seed must lie in [0, 2**32), got {self.seed}")
        if not 1 <= self.n_envs <= MAX_N_ENVS:
            raise ConfigError(f"--n-envs must lie in [1, {MAX_N_ENVS}], got {self.n_envs} (each env holds a "
                              "simulator in memory, and one process steps them in turn: more only cost memory)")
        if self.vector not in ("sync", "async"):
            raise ConfigError(f"--vector must be 'sync' or 'async', got {self.vector!r}")
        if self.checkpoint_every <= 0:
            raise ConfigError(f"--checkpoint-every must be >= 1, got {self.checkpoint_every}")
        if self.eval_every < 0:
            raise ConfigError(f"--eval-every must be >= 0 (0: no periodic evaluation), got {self.eval_every}")
        if self.eval_episodes <= 0:
            raise ConfigError(f"--eval-episodes must be >= 1, got {self.eval_episodes}")
        if self.torch_threads <= 0:
            raise ConfigError(f"--torch-threads must be >= 1, got {self.torch_threads}")
        if self.ppo.minibatch_size > self.batch_size:
            raise ConfigError(
                f"--minibatch-size {self.ppo.minibatch_size} is larger than the rollout "
                f"(n_steps {self.ppo.n_steps} x n_envs {self.n_envs} = {self.batch_size}); "
                "lower --minibatch-size or raise --n-steps/--n-envs")
        if self.total_steps < self.batch_size:
            raise ConfigError(
                f"--steps {self.total_steps} is less than one rollout ({self.batch_size} = n_steps x n_envs); "
                "raise --steps or lower --n-steps")

    @property
    def batch_size(self) -> int:
        """Samples per update, ``n_steps * n_envs``."""
        return self.ppo.n_steps * self.n_envs

    @property
    def num_updates(self) -> int:
        """Updates in the run: ``total_steps // batch_size``."""
        return self.total_steps // self.batch_size

    def to_dict(self) -> dict[str, Any]:
        return dataclasses.asdict(self)

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> TrainConfig:
        d = dict(d)
        ppo_fields = {f.name for f in dataclasses.fields(PPOConfig)}
        ppo = d.pop("ppo", {}) or {}
        unknown = set(ppo) - ppo_fields
        if unknown:
            raise ConfigError(f"unknown PPO config keys {sorted(unknown)}")
        known = {f.name for f in dataclasses.fields(cls)}
        unknown = set(d) - known
        if unknown:
            raise ConfigError(f"unknown config keys {sorted(unknown)}")
        return cls(**d, ppo=PPOConfig(**ppo))


def config_diff(a: dict[str, Any], b: dict[str, Any], prefix: str = "") -> list[str]:
    """Human-readable list of differing keys between two nested config dicts (``preset`` left out: it says where
    the values came from, and two runs with equal values are the same run)."""
    out = []
    for k in sorted(set(a) | set(b)):
        if not prefix and k == "preset":  # where the values came from, not a value: runs compare by their values
            continue
        va, vb = a.get(k, "<missing>"), b.get(k, "<missing>")
        if isinstance(va, dict) and isinstance(vb, dict) and k == "ppo":
            out += config_diff(va, vb, prefix=f"{prefix}{k}.")
        elif json.dumps(va, sort_keys=True, default=str) != json.dumps(vb, sort_keys=True, default=str):
            out.append(f"{prefix}{k}: {va!r} (saved) != {vb!r} (given)")
    return out
