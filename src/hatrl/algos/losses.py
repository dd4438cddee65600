"""Pure loss functions: tensors in, ``(loss, metrics)`` out. Metrics are detached scalar tensors.

:func:`hatrl.kernels.losses.ppo_loss_grads` is :func:`ppo_loss` in numpy with its gradient in closed form."""

from __future__ import annotations

import torch
from torch import Tensor


def ppo_loss(new_log_prob: Tensor, old_log_prob: Tensor, advantages: Tensor, new_value: Tensor,
             old_value: Tensor, returns: Tensor, entropy: Tensor, *, clip_coef: float, clip_vloss: bool,
             vf_coef: float, ent_coef: float, norm_adv: bool) -> tuple[Tensor, dict[str, Tensor]]:
    """The clipped-surrogate PPO loss (Schulman et al. 2017, arXiv:1707.06347) over a minibatch ``[B]``.

    loss = -E[min(r A, clip(r, 1-eps, 1+eps) A)] + vf_coef * value_loss - ent_coef * E[entropy].
    The value loss is 0.5 * squared error, optionally clipped around ``old_value`` (PPO2 style).
    ``approx_kl`` is the low-variance estimator E[(r - 1) - log r] (http://joschu.net/blog/kl-approx.html).
    """
    log_ratio = new_log_prob - old_log_prob
    ratio = log_ratio.exp()
    if norm_adv:
        # An all-equal minibatch (std 0) must not divide by 0: the epsilon keeps it finite.
        advantages = (advantages - advantages.mean()) / (advantages.std(unbiased=False) + 1e-8)
    pg1 = -advantages * ratio
    pg2 = -advantages * torch.clamp(ratio, 1.0 - clip_coef, 1.0 + clip_coef)
    policy_loss = torch.max(pg1, pg2).mean()
    if clip_vloss:
        v_clipped = old_value + torch.clamp(new_value - old_value, -clip_coef, clip_coef)
        value_loss = 0.5 * torch.max((new_value - returns).pow(2), (v_clipped - returns).pow(2)).mean()
    else:
        value_loss = 0.5 * (new_value - returns).pow(2).mean()
    entropy_mean = entropy.mean()
    loss = policy_loss + vf_coef * value_loss - ent_coef * entropy_mean
    r, lr = ratio.detach(), log_ratio.detach()  # detach() is cheaper than a no_grad context at this size
    metrics = {
        "train/policy_loss": policy_loss.detach(),
        "train/value_loss": value_loss.detach(),
        "train/entropy": entropy_mean.detach(),
        "train/approx_kl": ((r - 1) - lr).mean(),
        "train/clip_fraction": ((r - 1.0).abs() > clip_coef).float().mean(),
    }
    return loss, metrics


def explained_variance(values: Tensor, returns: Tensor) -> float:
    """1 - Var[returns - values] / Var[returns]; nan when the returns are constant."""
    var = returns.var()
    return float("nan") if var == 0 else float(1 - (returns - values).var() / var)
