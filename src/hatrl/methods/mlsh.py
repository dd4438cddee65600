"""``mlsh``: Meta Learning Shared Hierarchies (Frans et al., ICLR 2018, https://arxiv.org/abs/1710.09767).

**Pretraining** (``hatrl train --method mlsh``) follows MLSH's outer loop (openai/mlsh ``master.py``): for each
*task sample*, the master is reset, trained alone for ``warmup_updates`` (sub-policies frozen), then master and
sub-policies train jointly for ``joint_updates``. MLSH samples a new task (goal) per outer iteration because
its master does not see the goal. Our pretraining tasks are one task with a random goal per episode and a
master that observes the goal, so no task needs resampling; a *task sample* here is a block of
``warmup_updates + joint_updates`` updates on the same task distribution. The periodic master reset is kept
because it is MLSH's meta-learning objective: the sub-policies are shaped to be useful to a *freshly
initialized* master that learns quickly, which is exactly the transfer condition. Defaults are MLSH's Ant
settings (README: ``--warmup_time 20 --train_time 30``, with ~2000-step rollouts like our 2048); with other
rollout sizes, :func:`hatrl.experiments.scales.mlsh_schedule` gives the updates that keep a master's lifetime in
env steps (the ``standard`` scale's 512-step updates: 80 + 120).

**Transfer** (``hatrl transfer --method mlsh --from RUN``): the sub-policies (and the low-level critic, which
has nothing left to evaluate) are loaded and frozen; a re-initialized master and its critic train.

The policy and its losses: :mod:`hatrl.policies.mlsh`.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import gymnasium as gym

from hatrl.algos.schedules import Fixed, Schedule
from hatrl.errors import ConfigError
from hatrl.methods.registry import Method, register_method
from hatrl.policies.base import Policy
from hatrl.policies.mlsh import MLSHPolicy

METHOD_KWARGS: dict[str, Any] = {
    "warmup_updates": 20,  # MLSH's --warmup_time for its Ant tasks
    "joint_updates": 30,  # MLSH's --train_time
    "master_entropy": 0.01,
    "macro_gamma": None,  # None: gamma ** macro_duration
    "macro_lambda": None,  # None: the engine's gae_lambda
}
"""``hatrl train --method mlsh --method-kwargs`` and their defaults (the master's are documented in
:class:`MLSHPolicy`). The structure (``n_subpolicies`` 4, ``macro_duration`` 10, ``hidden``, ...) is
``--policy-kwargs``, which ``hatrl transfer`` copies from the source run: the sub-policies were trained for
that period."""

TRANSFER_KWARGS: dict[str, Any] = {"master_entropy": 0.01, "macro_gamma": None, "macro_lambda": None}
"""``hatrl transfer --method mlsh --method-kwargs``: the new master's settings."""

_SCHEDULE_KWARGS = ("warmup_updates", "joint_updates")


@dataclass(frozen=True)
class MLSHSchedule(Schedule):
    """MLSH pretraining: blocks of ``warmup + joint`` updates, one block per task sample. Each block after the
    first starts with a fresh master (reset before the block's first rollout, so that rollout is collected by it),
    which then trains alone (with the low-level critic, which must follow the new master) for ``warmup``
    updates; then everything trains for ``joint`` updates.
    """

    warmup: int = 20
    joint: int = 30

    def __post_init__(self) -> None:
        if self.warmup < 0 or self.joint < 1:
            raise ValueError(f"warmup_updates must be >= 0 and joint_updates >= 1, got {self.warmup} and "
                             f"{self.joint}")

    @property
    def block(self) -> int:
        return self.warmup + self.joint

    def _pos(self, update: int) -> int:
        return update % self.block

    def trainable(self, update: int, groups: list[str]) -> set[str]:
        if self._pos(update) < self.warmup:
            return {"master", "critic"}
        return {"master", "subpolicies", "critic"}

    def reset_groups(self, update: int) -> set[str]:
        return {"master"} if update > 0 and self._pos(update) == 0 else set()

    def phase(self, update: int) -> str:
        return "warmup" if self._pos(update) < self.warmup else "joint"


def _policy(obs_space: gym.Space, act_space: gym.spaces.Box, policy_kwargs: dict[str, Any],
            method_kwargs: dict[str, Any]) -> Policy:
    kw = {k: v for k, v in method_kwargs.items() if k not in _SCHEDULE_KWARGS}
    try:
        return MLSHPolicy(obs_space, act_space, **policy_kwargs, **kw)
    except (TypeError, ValueError) as e:
        raise ConfigError(f"bad --policy-kwargs/--method-kwargs for mlsh: {e}") from e


def load_subpolicies(policy: Policy, source: dict[str, Any], kwargs: dict[str, Any]) -> None:
    """Transfer: sub-policies (and the low-level critic where its shape matches) from the source run; the
    master keeps the fresh initialization ``build`` gave it."""
    assert isinstance(policy, MLSHPolicy)
    mine = policy.state_dict()
    keep = {k: v for k, v in source.items() if k.startswith(("sub_means.", "sub_log_std"))}
    if not keep:
        raise ValueError("the source run has no MLSH sub-policies")
    for k, v in keep.items():
        if k not in mine or mine[k].shape != v.shape:
            raise ValueError(f"sub-policy parameter {k} has shape {tuple(v.shape)} in the source run, "
                             f"{tuple(mine[k].shape) if k in mine else 'none'} here (n_subpolicies or the state "
                             "size differ)")
    critic = {k: v for k, v in source.items() if k.startswith("critic.")}
    if all(k in mine and mine[k].shape == v.shape for k, v in critic.items()):
        keep.update(critic)  # frozen in transfer anyway; loaded so that its diagnostics stay meaningful
    policy.load_state_dict(keep, strict=False)


register_method(Method(
    name="mlsh",
    summary="MLSH: a master picks one of k Gaussian sub-policies every N steps; pretraining resets the master "
            "per task sample (warmup, then joint); transfer freezes the sub-policies",
    make_policy=_policy,
    make_schedule=lambda kw: MLSHSchedule(kw["warmup_updates"], kw["joint_updates"]),
    method_kwargs=METHOD_KWARGS,
    transfer_kwargs=TRANSFER_KWARGS,
    transfer_schedule=lambda kw: Fixed(("master",)),
    transfer_init=load_subpolicies,
    transfer_from=("mlsh",),
))
