"""``option-critic``: the option-critic baseline for continuous actions (PPOC), pretraining and transfer.

Pretraining (``hatrl train --method option-critic``) trains every group; transfer (``hatrl transfer --method
option-critic --from RUN``) starts every parameter from an ``option-critic`` run and trains them all on the new
task, the paper's protocol for this baseline (pretrain, then train everything on the target). The policy and its losses:
:mod:`hatrl.policies.option_critic`.
"""

from __future__ import annotations

from typing import Any

import gymnasium as gym

from hatrl.algos.schedules import Schedule
from hatrl.errors import ConfigError
from hatrl.methods.flat import load_every_parameter
from hatrl.methods.registry import Method, register_method
from hatrl.policies.base import Policy
from hatrl.policies.option_critic import OptionCriticPolicy

METHOD_KWARGS: dict[str, Any] = {
    "deliberation_cost": 0.01,  # DAC's termination regularizer
    "option_entropy": 0.01,  # DAC's entropy weight (on the policy over options)
    "termination_coef": 1.0,  # DeepRL sums the losses unweighted
}
"""``--method-kwargs`` of option-critic, for ``train`` and ``transfer`` alike (finetuning keeps optimizing the
same objective), and their defaults (documented in :class:`OptionCriticPolicy`). The structure (``n_options``,
default 4, ``hidden``, ...) is ``--policy-kwargs``, which ``hatrl transfer`` copies from the source run."""


def _policy(obs_space: gym.Space, act_space: gym.spaces.Box, policy_kwargs: dict[str, Any],
            method_kwargs: dict[str, Any]) -> Policy:
    try:
        return OptionCriticPolicy(obs_space, act_space, **policy_kwargs, **method_kwargs)
    except (TypeError, ValueError) as e:
        raise ConfigError(f"bad --policy-kwargs/--method-kwargs for option-critic: {e}") from e


register_method(Method(
    name="option-critic",
    summary="option-critic for continuous actions (PPOC: k Gaussian options, sigmoid terminations, "
            "deliberation cost); transfer trains every parameter from the source run",
    make_policy=_policy,
    make_schedule=lambda kw: Schedule(),
    method_kwargs=METHOD_KWARGS,
    transfer_kwargs=METHOD_KWARGS,
    transfer_schedule=lambda kw: Schedule(),
    transfer_init=load_every_parameter,
    transfer_from=("option-critic",),
))
