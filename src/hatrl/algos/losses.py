"""Pure loss functions: tensors in, ``(loss, metrics)`` out. Metrics are detached scalar tensors.

:func:`ppo_loss_grads` is :func:`ppo_loss` in numpy with its gradient in closed form, for policies that
backpropagate without autograd (:meth:`hatrl.policies.base.Policy.loss_grads_numpy`)."""

from __future__ import annotations

import numpy as np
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


def ppo_loss_grads(new_log_prob: np.ndarray, old_log_prob: np.ndarray, advantages: np.ndarray,
                   new_value: np.ndarray, old_value: np.ndarray, returns: np.ndarray, entropy: np.ndarray, *,
                   clip_coef: float, clip_vloss: bool, vf_coef: float, ent_coef: float, norm_adv: bool
                   ) -> tuple[float, dict[str, float], np.ndarray, np.ndarray, np.ndarray]:
    """:func:`ppo_loss` on float32 numpy ``[B]`` arrays, with its gradient: ``(loss, metrics, d_log_prob,
    d_entropy, d_value)``, the last three ``d loss / d input`` ``[B]``; metrics are floats under the same keys.

    The gradient is autograd's of :func:`ppo_loss`: ``clamp`` passes it at its bounds (``1 - clip <= r <= 1 +
    clip`` inclusive), and where the two terms of a ``max`` tie, which one it flows through does not matter
    (inside the clip range both terms and their gradients are equal; outside, a tie needs a zero advantage, or
    a zero value error, whose gradient is 0). Agrees with autograd to float32 rounding (tested). The
    advantages, old log-probs, old values and returns are data.
    """
    b = new_log_prob.shape[0]
    log_ratio = new_log_prob - old_log_prob
    ratio = np.exp(log_ratio)
    if norm_adv:
        advantages = (advantages - advantages.mean()) / (advantages.std() + np.float32(1e-8))
    lo, hi = np.float32(1.0 - clip_coef), np.float32(1.0 + clip_coef)
    pg1 = -advantages * ratio
    pg2 = -advantages * np.clip(ratio, lo, hi)
    policy_loss = float(np.maximum(pg1, pg2).mean())
    # The gradient reaches the ratio through pg1 where it is the larger term, else through pg2, whose clamp
    # passes it only inside its bounds.
    through = (pg1 > pg2) | ((ratio >= lo) & (ratio <= hi))
    d_log_prob = (-advantages * through * ratio) / np.float32(b)
    err = new_value - returns
    if clip_vloss:
        delta = new_value - old_value
        err_c = old_value + np.clip(delta, np.float32(-clip_coef), np.float32(clip_coef)) - returns
        e1, e2 = err * err, err_c * err_c
        value_loss = 0.5 * float(np.maximum(e1, e2).mean())
        first = e1 > e2
        v_inside = (delta >= -clip_coef) & (delta <= clip_coef)
        d_value = np.float32(vf_coef / b) * np.where(first, err, v_inside * err_c)
    else:
        value_loss = 0.5 * float((err * err).mean())
        d_value = np.float32(vf_coef / b) * err
    entropy_mean = float(entropy.mean())
    d_entropy = np.full(b, -ent_coef / b, np.float32)
    loss = policy_loss + vf_coef * value_loss - ent_coef * entropy_mean
    metrics = {
        "train/policy_loss": policy_loss,
        "train/value_loss": value_loss,
        "train/entropy": entropy_mean,
        "train/approx_kl": float(((ratio - 1.0) - log_ratio).mean()),
        "train/clip_fraction": float((np.abs(ratio - 1.0) > clip_coef).mean()),
    }
    return loss, metrics, d_log_prob.astype(np.float32, copy=False), d_entropy, d_value.astype(np.float32, copy=False)


def explained_variance(values: Tensor, returns: Tensor) -> float:
    """1 - Var[returns - values] / Var[returns]; nan when the returns are constant."""
    var = returns.var()
    return float("nan") if var == 0 else float(1 - (returns - values).var() / var)
