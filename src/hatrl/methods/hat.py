"""HAT and MCP: the multiplicative composite policy (:class:`~hatrl.policies.mcp.MCPPolicy`) with its
pretraining and transfer schedules.

Pretraining (``hatrl train``) trains every group end to end:

* ``hat``: J_RL + alpha * DR + beta * UR (Tseng et al., AAAI 2021);
* ``mcp``: J_RL only (MCP's own pretraining, Peng et al. 2019).

Transfer (``hatrl transfer --from RUN``) keeps the source run's primitives and its state normalizer, builds a
fresh gating network phi and a fresh critic, and optimizes J_RL only:

* ``hat``: alternates — ``period`` updates train the gating (primitives frozen), then ``period`` updates train the
  primitives (gating frozen), and so on, starting with the gating;
* ``mcp``: the primitives stay frozen throughout; gating and critic train (the MCP baseline).

Choices the paper leaves open, and why:

* **What P counts**: PPO *updates* (one rollout of ``n_steps`` per env and its ``n_epochs`` of minibatch steps).
  A phase must see fresh on-policy data; switching groups inside one update's epochs would mix two objectives on
  one batch. Default ``period = 5``: 10 updates (20k env steps) per gating+primitives cycle, ~49 cycles in the
  paper's 1M transfer steps and ~7 at the quick scale; the paper reports HAT insensitive to P (Fig. 5), which
  the ``period`` experiment measures (quick scale, ant pair: P = 1, 5, 20 end at 958, 936, 916, within 4%:
  ``results/quick/report.md``).
* **The critic is re-initialized on transfer** (``keep_critic=False``): it predicts the source task's returns, of
  another reward and goal distribution; a stale critic gives confidently wrong advantages at the start, a fresh
  one (small, 64x64) fits within a few updates. ``keep_critic=True`` loads it instead: measured on the ant pair
  (``benchmarks/results/hat_transfer_ant.md``, 1 seed) 954 vs 951 with a fresh critic, no reason to change.
* **The critic trains in both phases**: it must follow the policy whichever group changes it; freezing it for a
  phase would make that phase's advantages stale.
* **The goal statistics of the observation normalizer restart** (``keep_goal_norm=False``): the goal distribution
  is exactly what the transfer changes (goals behind instead of in front), so the source's statistics would
  map the new goals far from 0, into the clip range (measured: keeping them, 927 vs 951, 1 seed; same file).
  The state statistics are kept
  (:func:`hatrl.train.init_transfer`): the primitives were trained on states normalized by them.
"""

from __future__ import annotations

from typing import Any

import gymnasium as gym

from hatrl.algos.regularizers import DEFAULT_KL_MAX, check_coefficients
from hatrl.algos.schedules import Alternating, Fixed, Schedule
from hatrl.errors import ConfigError
from hatrl.methods.registry import Method, register_method
from hatrl.policies.base import Policy
from hatrl.policies.mcp import MCPPolicy

# alpha and beta: see hatrl.algos.regularizers for the scale argument (alpha * DR <= 0.16 at the bound).
HAT_PRETRAIN_KWARGS = {"alpha": 0.01, "beta": 0.01, "kl_max": DEFAULT_KL_MAX, "ur_mode": "softmax",
                      "dr_std_grad": True}
HAT_TRANSFER_KWARGS = {"period": 5, "keep_critic": False, "keep_goal_norm": False}
MCP_TRANSFER_KWARGS = {"keep_critic": False, "keep_goal_norm": False}


def _mcp_policy(obs_space: gym.Space, act_space: gym.spaces.Box, policy_kwargs: dict[str, Any],
                method_kwargs: dict[str, Any]) -> Policy:
    reg = {k: method_kwargs[k] for k in ("alpha", "beta", "kl_max", "ur_mode", "dr_std_grad")
           if k in method_kwargs}
    clash = set(reg) & set(policy_kwargs)
    if clash:
        raise ConfigError(f"give {sorted(clash)} in --method-kwargs, not --policy-kwargs")
    if reg:  # pretraining: HAT's coefficients come from --method-kwargs, so their errors name it
        try:
            check_coefficients(reg.get("alpha", 0.0), reg.get("beta", 0.0), reg.get("kl_max"))
            if reg.get("ur_mode", "softmax") not in ("softmax", "normalized"):
                raise ConfigError(f"ur_mode must be 'softmax' or 'normalized', got {reg['ur_mode']!r}")
            if not isinstance(reg.get("dr_std_grad", True), bool):
                raise ConfigError(f"dr_std_grad must be true or false, got {reg['dr_std_grad']!r}")
        except ConfigError as e:
            raise ConfigError(f"bad --method-kwargs for the HAT policy: {e}") from None
    try:
        return MCPPolicy(obs_space, act_space, **policy_kwargs, **reg)  # transfer: reg is empty, alpha = beta = 0
    except TypeError as e:
        raise ConfigError(f"bad --policy-kwargs for the MCP/HAT policy: {e}") from e
    except ValueError as e:
        raise ConfigError(f"bad MCP/HAT settings: {e}") from e


def _init_from_primitives(policy: Policy, source: dict[str, Any], kwargs: dict[str, Any]) -> None:
    """Load the source's primitives (checked: state/action sizes, k, architecture, log-std bounds); the gating is
    the fresh one this policy was built with (re-initialized phi); the critic too unless ``keep_critic``."""
    assert isinstance(policy, MCPPolicy)
    policy.load_primitives(source)
    if kwargs.get("keep_critic"):
        critic = {k[len("critic."):]: v for k, v in source.items() if k.startswith("critic.")}
        mine = policy.critic.state_dict()
        if any(critic.get(k) is None or critic[k].shape != v.shape for k, v in mine.items()):
            raise ValueError("keep_critic: the source critic does not fit (the goal sizes differ); "
                             "drop keep_critic")
        policy.critic.load_state_dict(critic)


def _hat_transfer_schedule(kw: dict[str, Any]) -> Schedule:
    period = kw["period"]
    if not isinstance(period, int) or isinstance(period, bool) or period < 1:
        raise ValueError(f"period must be a positive integer number of PPO updates, got {period!r}")
    return Alternating(period=period, phases=(("gating", "critic"), ("primitives", "critic")),
                       names=("gating", "primitives"))


register_method(Method(
    name="hat",
    summary="HAT: MCP primitives pretrained with diversity (DR) and utilization (UR) regularizers; transfer "
            "alternates gating-only and primitives-only updates",
    make_policy=_mcp_policy,
    make_schedule=lambda kw: Schedule(),
    method_kwargs=HAT_PRETRAIN_KWARGS,
    transfer_kwargs=HAT_TRANSFER_KWARGS,
    transfer_schedule=_hat_transfer_schedule,
    transfer_init=_init_from_primitives,
    transfer_from=("hat", "mcp"),
))

register_method(Method(
    name="mcp",
    summary="MCP: the same composite policy pretrained on J_RL only; transfer trains a new gating over frozen "
            "primitives",
    make_policy=_mcp_policy,
    make_schedule=lambda kw: Schedule(),
    method_kwargs={},
    transfer_kwargs=MCP_TRANSFER_KWARGS,
    transfer_schedule=lambda kw: Fixed(("gating", "critic")),
    transfer_init=_init_from_primitives,
    transfer_from=("mcp", "hat"),
))
