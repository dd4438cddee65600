"""Flat Gaussian methods: ``gaussian`` (PPO from scratch: the Scratch baseline) and ``finetune`` (its transfer,
every parameter trained: with a ``gaussian`` pretraining, the paper's Finetune baseline)."""

from __future__ import annotations

from typing import Any

import gymnasium as gym

from hatrl.algos.schedules import Schedule
from hatrl.errors import ConfigError
from hatrl.methods.registry import Method, register_method
from hatrl.policies.base import Policy
from hatrl.policies.gaussian import GaussianPolicy


def _gaussian_policy(obs_space: gym.Space, act_space: gym.spaces.Box, policy_kwargs: dict[str, Any],
                     method_kwargs: dict[str, Any]) -> Policy:
    try:
        return GaussianPolicy(obs_space, act_space, **policy_kwargs)
    except (TypeError, ValueError) as e:
        raise ConfigError(f"bad --policy-kwargs for the gaussian policy: {e}") from e


def load_every_parameter(policy: Policy, source: dict[str, Any], kwargs: dict[str, Any]) -> None:
    """Every parameter starts from the source run (the transfer of ``finetune`` and ``option-critic``).

    Where only the size of the task information differs (e.g. the terrace's goal carries the target speed, the walls'
    does not), the first layer of each network keeps the source's columns for the ``state`` and starts the goal's
    columns fresh (as built, seeded): the goal means something else in the new task anyway. Any other shape
    difference is an error.
    """
    mine = policy.state_dict()
    merged = dict(source)
    for k, v in mine.items():
        if k not in source:
            raise ValueError(f"the source run has no parameter {k}")
        if source[k].shape == v.shape:
            continue
        # The input axis of a first layer: [out, in] for nn.Linear, [k, in, out] for a batched (per-option) one.
        axes = [i for i, (a, b) in enumerate(zip(source[k].shape, v.shape, strict=False)) if a != b]
        first_layer = (k.endswith(("layers.0.weight", "weights.0")) and source[k].dim() == v.dim()
                       and len(axes) == 1)
        dims = getattr(policy, "obs_dims", None)
        if not (first_layer and dims and "state" in dims):
            raise ValueError(f"parameter {k} has shape {tuple(source[k].shape)} in the source run, {tuple(v.shape)} "
                             "here: the tasks' observation or action sizes differ")
        ax = axes[0]
        extra = source[k].shape[ax] - v.shape[ax]  # how many more goal columns the source has
        src_dims = {key: d + (extra if key != "state" else 0) for key, d in dims.items()}
        if sum(1 for key in dims if key != "state") != 1 or min(src_dims.values()) <= 0:
            raise ValueError(f"parameter {k}: cannot map the source's {source[k].shape[ax]} inputs onto "
                             f"{v.shape[ax]}")
        w = v.clone()
        t_off = s_off = 0
        for key in policy.obs_keys:
            if key == "state":
                w.narrow(ax, t_off, dims[key]).copy_(source[k].narrow(ax, s_off, src_dims[key]))
            t_off, s_off = t_off + dims[key], s_off + src_dims[key]
        merged[k] = w
    policy.load_state_dict(merged)


register_method(Method(
    name="gaussian",
    summary="flat Gaussian MLP policy trained with PPO from scratch (the Scratch baseline)",
    make_policy=_gaussian_policy,
    make_schedule=lambda kw: Schedule(),
))

register_method(Method(
    name="finetune",
    summary="transfer: the flat Gaussian policy of a `gaussian` run, every parameter trained on the new task",
    make_policy=_gaussian_policy,
    make_schedule=lambda kw: Schedule(),
    transfer_schedule=lambda kw: Schedule(),
    transfer_init=load_every_parameter,
    transfer_from=("gaussian", "finetune"),
    from_scratch=False,
))
