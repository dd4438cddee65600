"""What the option-critic and MLSH kernels share (:mod:`hatrl.kernels.option_critic`, :mod:`hatrl.kernels.mlsh`):
a categorical choice drawn as the torch policies draw it, the chosen Gaussian's action and its log-density's
gradient, and PPO's clipped surrogate on a high-level decision's log-probability with its gradient.

Each equals its torch twin (:func:`hatrl.policies.option_critic.sample_categorical`,
:func:`hatrl.policies.networks.diag_gaussian_log_prob`, :func:`hatrl.algos.option_losses.masked_ppo_surrogate`)
to float32 rounding, drawing the same numbers from torch's generator (``tests/test_option_kernels.py``).
"""

from __future__ import annotations

import numpy as np
import torch
from torch import Tensor

from hatrl.policies.networks import LOG_2PI


def log_softmax(z: np.ndarray) -> np.ndarray:
    """``log_softmax`` over the last axis."""
    z = z - z.max(-1, keepdims=True)
    return z - np.log(np.exp(z).sum(-1, keepdims=True))


def choose(log_pi: np.ndarray, u: np.ndarray) -> np.ndarray:
    """``sample_categorical``'s inverse CDF: row ``b``'s choice under ``exp(log_pi[b])`` for its uniform ``u[b]``
    (``[B, K], [B] -> [B]`` int64)."""
    cdf = np.exp(log_pi).cumsum(-1)
    return np.minimum((cdf <= u[:, None] * cdf[:, -1:]).sum(-1), log_pi.shape[-1] - 1).astype(np.int64)


class Draws:
    """Kept buffers that draw from torch's generator what a torch policy draws: ``torch.rand(B)`` (``rand`` is
    ``uniform_`` on a fresh tensor) and ``torch.randn_like(mean)``, without allocating a tensor per step."""

    def __init__(self) -> None:
        self._bufs: dict[tuple, Tensor] = {}

    def _buf(self, name: str, shape: tuple[int, ...]) -> Tensor:
        buf = self._bufs.get((name, shape))
        if buf is None:
            buf = self._bufs[name, shape] = torch.empty(shape)
        return buf

    def uniform(self, n: int, slot: int = 0) -> np.ndarray:
        """``[n]`` uniforms (``slot``: a buffer of its own per draw of a step, so one draw does not overwrite
        another's numbers)."""
        return self._buf(f"u{slot}", (n,)).uniform_().numpy()

    def gaussian(self, mean: np.ndarray, log_std: np.ndarray, deterministic: bool) -> tuple[np.ndarray, np.ndarray]:
        """``(actions, log_prob)`` of ``N(mean, exp(log_std)^2)`` (``[B, A]`` each; the mean when
        ``deterministic``), the noise drawn as ``torch.randn_like(mean)``."""
        const = log_std.sum(-1) + np.float32(0.5 * LOG_2PI * log_std.shape[-1])
        if deterministic:
            return mean, -const
        eps = self._buf("n", mean.shape).normal_().numpy()
        return mean + eps * np.exp(log_std), np.float32(-0.5) * (eps * eps).sum(-1) - const


def gaussian_terms(actions: np.ndarray, mean: np.ndarray, log_std: np.ndarray
                   ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """``(log_prob, entropy, z, inv_std)`` of ``actions`` under per-row diagonal Gaussians, ``z = (a - mean) /
    std``: what :func:`gaussian_grads` needs."""
    inv_std = np.exp(-log_std)
    z = (actions - mean) * inv_std
    log_prob = -(0.5 * (z * z) + log_std).sum(-1) - np.float32(0.5 * LOG_2PI * log_std.shape[-1])
    entropy = (log_std + np.float32(0.5 * (1.0 + LOG_2PI))).sum(-1)
    return log_prob, entropy, z, inv_std


def gaussian_grads(d_lp: np.ndarray, d_ent: np.ndarray, z: np.ndarray, inv_std: np.ndarray, member: np.ndarray,
                   k: int) -> tuple[np.ndarray, np.ndarray]:
    """``(d mean [B, A], d log_std [k, A])`` from ``d_lp``, ``d_ent`` ``[B]``: d log N / d mean = z / std,
    d log N / d log_std = z^2 - 1, d entropy / d log_std = 1, each row's into its ``member``'s log-std row."""
    d_mean = ((d_lp[:, None] * z) * inv_std).astype(np.float32, copy=False)
    d_ls = (d_lp[:, None] * (z * z - 1.0) + d_ent[:, None]).astype(np.float32, copy=False)
    onehot = (member[:, None] == np.arange(k)).astype(np.float32)
    return d_mean, onehot.T @ d_ls


def clipped_surrogate(new_log_prob: np.ndarray, old_log_prob: np.ndarray, advantages: np.ndarray,
                      weights: np.ndarray, clip_coef: float) -> tuple[float, np.ndarray, dict[str, float]]:
    """PPO's clipped surrogate ``sum_b w_b max(-A r, -A clip(r)) / max(sum w, 1)`` over masked rows (``weights``
    0/1), its gradient d / d new_log_prob ``[B]`` (through the ratio where it is the larger term or the clamp passes
    it, as :func:`~hatrl.kernels.losses.ppo_loss_grads`), and ``approx_kl`` and ``clip_fraction`` over the rows."""
    n = np.float32(max(float(weights.sum()), 1.0))
    log_ratio = new_log_prob - old_log_prob
    ratio = np.exp(log_ratio)
    lo, hi = np.float32(1.0 - clip_coef), np.float32(1.0 + clip_coef)
    pg1, pg2 = -advantages * ratio, -advantages * np.clip(ratio, lo, hi)
    loss = float((np.maximum(pg1, pg2) * weights).sum() / n)
    through = (pg1 > pg2) | ((ratio >= lo) & (ratio <= hi))
    grad = ((-advantages * through * ratio) * weights / n).astype(np.float32, copy=False)
    metrics = {"approx_kl": float((((ratio - 1.0) - log_ratio) * weights).sum() / n),
               "clip_fraction": float(((np.abs(ratio - 1.0) > clip_coef) * weights).sum() / n)}
    return loss, grad, metrics


def categorical_grads(d_log_prob: np.ndarray, log_pi: np.ndarray, chosen: np.ndarray, d_entropy: float
                      ) -> np.ndarray:
    """d / d logits ``[B, K]`` of ``sum_b d_log_prob[b] log_pi[b, chosen[b]] + d_entropy sum_b H_b``: d log pi(c)
    / d logits = onehot(c) - pi, d H / d logits = -pi (log pi + H)."""
    pi = np.exp(log_pi)
    h = -(pi * log_pi).sum(-1)
    d_logits = -d_log_prob[:, None] * pi
    d_logits[np.arange(log_pi.shape[0]), chosen] += d_log_prob
    d_logits -= np.float32(d_entropy) * pi * (log_pi + h[:, None])
    return d_logits.astype(np.float32, copy=False)
