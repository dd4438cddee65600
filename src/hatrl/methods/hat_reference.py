"""HAT in one file: the pretraining objective and the transfer, top to bottom, as the paper states them.

Read this to follow the method. It is plain torch on one minibatch, written to be read, not to be fast: the
engine runs the same computation batched with every other method (:mod:`hatrl.algos.ppo` over
:class:`~hatrl.policies.mcp.MCPPolicy`, :mod:`hatrl.distributions`, :mod:`hatrl.algos.losses`,
:mod:`hatrl.algos.regularizers`, :mod:`hatrl.algos.schedules`) and its numpy fast path computes the loss's
gradient in closed form (:mod:`hatrl.kernels.composite`). ``tests/test_hat_reference.py`` checks that the engine's
loss, both of its gradients and its transfer schedule equal what this file computes, on the committed ant
pretraining with the standard preset's settings.

Shapes: ``B`` states, ``k`` primitives, ``A`` action dimensions; ``s`` the state, ``g`` the task information
(the goal). What the paper leaves open and this library chose (the gates rescaled to a fixed sum, the floor on
the composite's precision, DR reflected at a bound) is written where it happens, with the library's reason a
link away.

1. **The policy** (:func:`primitives`, :func:`gates`, :func:`compose`): k Gaussian primitives that see only the
   state, a gating function that also sees the goal, composed by MCP's multiplicative rule.
2. **Pre-training** (:func:`pretraining_loss`): PPO's ``J_RL`` plus ``alpha * DR + beta * UR``, maximized
   (the engine minimizes the negative).
3. **Transfer** (:func:`start_transfer`, :func:`transfer_trains`): keep the primitives, re-initialize the gating,
   then alternate gating-only and primitives-only training, on ``J_RL`` alone.
"""

from __future__ import annotations

import math
from collections.abc import Mapping

import torch
from torch import Tensor

from hatrl.policies.mcp import MCPPolicy

# ---------------------------------------------------------------------------------------------- 1. the policy


def primitives(policy: MCPPolicy, s: Tensor) -> tuple[Tensor, Tensor]:
    """Every primitive's Gaussian ``pi_i(a | s)``: means and log-stds ``[B, k, A]``. They read the state only,
    never the goal: what they learn on the source task is a skill of the body, reusable under another task."""
    mu, log_std = policy.primitive_params(s)  # the shared trunk, k heads; log-std squashed into its bounds
    return mu, log_std


def gates(policy: MCPPolicy, s: Tensor, g: Tensor | None) -> Tensor:
    """The combination function ``C_phi(s, g) -> w in (0, 1)^k`` ``[B, k]``: one sigmoid gate per primitive."""
    return torch.sigmoid(policy.gating_logits(s, g))


def compose(policy: MCPPolicy, mu: Tensor, log_std: Tensor, w: Tensor) -> tuple[Tensor, Tensor]:
    """MCP's multiplicative rule ``pi(a | s, g) ∝ prod_i pi_i(a | s) ** w_i``: for Gaussians, per dimension,

        precision = sum_i w_i / sigma_i^2,        mean = (sum_i w_i mu_i / sigma_i^2) / precision.

    Returns the composite's ``(mean, log_std)`` ``[B, A]``. Two choices of this library sit on top of the rule
    (both :class:`~hatrl.policies.mcp.MCPPolicy` options, the standard preset's values, reasons in their
    docstrings): with ``gating_normalized`` the gates are rescaled to the fixed sum ``k * gating_init_weight``
    before composing (so the gating steers by *relative* weights and cannot sharpen the composite by raising
    every gate), and the precision is floored at ``exp(-2 composite_log_std_max)`` (the composite's std never
    exceeds ``exp(composite_log_std_max)``, whatever the gates)."""
    if policy.gating_normalized:
        w = w / w.sum(-1, keepdim=True) * (policy.n_primitives * policy.gating_init_weight)
    inv_var = torch.exp(-2.0 * log_std)  # 1 / sigma_i^2, [B, k, A]
    weighted = w.unsqueeze(-1) * inv_var  # w_i / sigma_i^2
    precision = weighted.sum(1)  # [B, A]
    mean = (weighted * mu).sum(1) / precision
    if policy.composite_log_std_max is not None:
        precision = precision + math.exp(-2.0 * policy.composite_log_std_max)
    return mean, -0.5 * torch.log(precision)


def gaussian_log_prob(mean: Tensor, log_std: Tensor, a: Tensor) -> Tensor:
    """``log N(a; mean, diag(std^2))`` ``[B]``."""
    z = (a - mean) * torch.exp(-log_std)
    return -(0.5 * z * z + log_std + 0.5 * math.log(2.0 * math.pi)).sum(-1)


def gaussian_entropy(log_std: Tensor) -> Tensor:
    """The entropy of ``N(mean, diag(std^2))`` ``[B]``."""
    return (log_std + 0.5 * (1.0 + math.log(2.0 * math.pi))).sum(-1)


# --------------------------------------------------------------------------------------------- 2. pre-training


def j_rl(new_log_prob: Tensor, old_log_prob: Tensor, advantages: Tensor, new_value: Tensor, returns: Tensor,
         entropy: Tensor, *, clip_coef: float, vf_coef: float, ent_coef: float, norm_adv: bool) -> Tensor:
    """PPO's objective on a minibatch, as a loss to minimize (Schulman et al. 2017): the clipped surrogate of
    the probability ratio, the critic's squared error, the entropy bonus. ``J_RL`` is its negative."""
    if norm_adv:
        advantages = (advantages - advantages.mean()) / (advantages.std(unbiased=False) + 1e-8)
    ratio = torch.exp(new_log_prob - old_log_prob)
    surrogate = torch.min(ratio * advantages, torch.clamp(ratio, 1.0 - clip_coef, 1.0 + clip_coef) * advantages)
    value_loss = 0.5 * (new_value - returns).pow(2).mean()
    return -surrogate.mean() + vf_coef * value_loss - ent_coef * entropy.mean()


def diversity(mu: Tensor, log_std: Tensor, kl_max: float | None) -> Tensor:
    """DR: the mean over ordered pairs ``i != j`` and the batch's states of ``KL(pi_i ‖ pi_j)``, summed over the
    action dimensions. KL is unbounded (collapsing stds or far-apart means raise it forever), so each pair's
    per-dimension KL counts as ``kl_max - |KL - kl_max|``: itself up to the bound, a penalty past it (the reasons,
    and the bounds tried: :mod:`hatrl.algos.regularizers`). ``kl_max=None``: the plain KL."""
    k = mu.shape[1]
    m_i, m_j = mu.unsqueeze(2), mu.unsqueeze(1)  # [B, k, 1, A], [B, 1, k, A]
    l_i, l_j = log_std.unsqueeze(2), log_std.unsqueeze(1)
    kl = l_j - l_i + (torch.exp(2 * l_i) + (m_i - m_j) ** 2) / (2 * torch.exp(2 * l_j)) - 0.5  # [B, k, k, A]
    if kl_max is not None:
        kl = kl_max - torch.abs(kl - kl_max)
    off_diagonal = ~torch.eye(k, dtype=torch.bool)
    return kl.sum(-1)[:, off_diagonal].mean()


def utilization(w: Tensor) -> Tensor:
    """UR: the entropy of ``softmax(w)`` over the primitives, averaged over the batch (the paper's definition;
    large when the gating uses its primitives evenly)."""
    p = torch.softmax(w, dim=-1)
    return -(p * torch.log(p)).sum(-1).mean()


def pretraining_loss(policy: MCPPolicy, obs: Mapping[str, Tensor], actions: Tensor, old_log_prob: Tensor,
                     advantages: Tensor, returns: Tensor, *, alpha: float, beta: float, kl_max: float | None,
                     clip_coef: float, vf_coef: float, ent_coef: float, norm_adv: bool) -> tuple[Tensor, dict]:
    """HAT's pre-training objective on one minibatch, end to end, as the loss the optimizer minimizes:

        loss = -(J_RL + alpha * DR + beta * UR)

    ``obs``: ``{"state": [B, S], "goal": [B, G]}`` as the rollout normalized them; ``actions``, the log-probs
    they were drawn with, their advantages and returns from the rollout (GAE). Returns the loss and its terms."""
    s, g = obs[policy.state_key], obs.get(policy.goal_key)
    mu, log_std = primitives(policy, s)
    w = gates(policy, s, g)
    mean, composite_log_std = compose(policy, mu, log_std, w)
    value = policy.critic(s if g is None else torch.cat([s, g], dim=-1)).squeeze(-1)
    rl = j_rl(gaussian_log_prob(mean, composite_log_std, actions), old_log_prob, advantages, value, returns,
              gaussian_entropy(composite_log_std), clip_coef=clip_coef, vf_coef=vf_coef, ent_coef=ent_coef,
              norm_adv=norm_adv)
    dr, ur = diversity(mu, log_std, kl_max), utilization(w)
    loss = rl - alpha * dr - beta * ur
    return loss, {"rl_loss": rl.detach(), "dr": dr.detach(), "ur": ur.detach()}


# ------------------------------------------------------------------------------------------------ 3. transfer


def start_transfer(policy: MCPPolicy, source: Mapping[str, Tensor], *, keep_critic: bool = False) -> None:
    """The transfer's start: ``policy`` is a composite freshly built for the target task, so its gating ``phi``
    is the re-initialized one the paper prescribes; it takes the source's primitives (and with ``keep_critic``
    the source's critic, the standard preset's choice: :mod:`hatrl.methods.hat`). ``source``: the pretraining's
    policy ``state_dict``."""
    policy.load_primitives(source)
    if keep_critic:
        policy.critic.load_state_dict({k[len("critic."):]: v for k, v in source.items() if k.startswith("critic.")})


def transfer_trains(update: int, step: int, *, period: int, unit: str = "update",
                    steps_per_update: int = 1) -> tuple[str, ...]:
    """The groups HAT's transfer trains at minibatch step ``step`` of PPO update ``update`` (its loss:
    :func:`j_rl` alone, ``alpha = beta = 0``): ``period`` units train the gating with the primitives frozen,
    then ``period`` units the primitives with the gating frozen, and so on, starting with the gating. The unit
    is a PPO update (``"update"``, the library's default) or a minibatch gradient step (``"step"``, the paper's
    wording; the count runs on across updates). The critic trains throughout: it must follow whichever half
    changes the policy."""
    count = update if unit == "update" else update * steps_per_update + step
    return ("gating", "critic") if (count // period) % 2 == 0 else ("primitives", "critic")

