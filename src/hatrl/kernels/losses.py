"""The losses in numpy with their gradients in closed form: PPO's (:func:`hatrl.algos.losses.ppo_loss`) and HAT's
regularizers (:mod:`hatrl.algos.regularizers`), for the policies' closed-form backward passes
(:mod:`hatrl.kernels`). Each agrees with autograd of its torch twin to float32 rounding
(``tests/test_fast_paths.py``); the torch functions are the definitions, these the fast path.
"""

from __future__ import annotations

import numpy as np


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


def diversity_grads(m: np.ndarray, l: np.ndarray, kl_max: float | None, B: int, *,  # noqa: E741
                    grad: bool = True) -> tuple[float, float, float, np.ndarray | None, np.ndarray | None]:
    """The batch-mean bounded DR of :func:`hatrl.algos.regularizers.diversity_loss` and its gradient.

    ``m``, ``l``: primitive means and log-stds ``[k, N]`` (``N = A * B`` columns, any order); ``kl_max=None``: the
    unbounded KL; ``k >= 2``. Returns ``(dr, raw, above, d dr / d m [k, N], d dr / d l [k, N])``, the gradients None
    without ``grad``; see :class:`hatrl.algos.regularizers._BatchDR` for
    the formulas (the same ones). The pairwise ``[k, k, N]`` tensors are the cost: ten passes over them."""
    k, n_cols = m.shape
    ii = np.arange(k)
    # sum over i != j (and the columns), accumulated in float64: the bounded DR is n_terms * kl_max minus such a sum,
    # and at bound 10 over 10^5-10^6 terms a float32 sum's rounding (~0.1) would be most of DR's batch mean
    off = lambda x: float(x.sum(dtype=np.float64) - x[ii, ii].sum(dtype=np.float64))  # noqa: E731
    v, u = np.exp(2.0 * l), np.exp(-2.0 * l)
    d = m[:, None] - m[None]  # [k, k, N]: m_i - m_j
    q = d * d
    q += v[:, None]
    q *= (0.5 * u)[None]  # (v_i + d_ij^2) / (2 v_j)
    kl = q + (l[None] - (l + 0.5)[:, None])
    n_terms = k * (k - 1) * n_cols
    norm = k * (k - 1) * B
    raw = off(kl)
    if kl_max is None:
        s = np.ones_like(kl)
        dr, above = raw, 0.0
    else:
        t = np.float32(kl_max) - kl
        s = np.sign(t)  # d (kl_max - |kl_max - KL|) / d KL
        t *= s  # |t|
        dr = n_terms * kl_max - off(t)
        above = 0.5 - 0.5 * off(s) / n_terms  # (a term exactly at the bound counts one half)
    if not grad:
        return dr / norm, raw / norm, above, None, None
    s[ii, ii] = 0.0
    c = np.float32(1.0 / norm)
    r = s * d
    g_m = (np.einsum("ijn,jn->in", r, u) - u * r.sum(0)) * c
    g_l = (v * np.einsum("ijn,jn->in", s, u) - s.sum(1) + s.sum(0) - 2.0 * np.einsum("ijn,ijn->jn", s, q)) * c
    return dr / norm, raw / norm, above, g_m, g_l


def utilization_grads(w: np.ndarray, mode: str, *, grad: bool = True) -> tuple[float, np.ndarray | None]:
    """UR of :func:`hatrl.algos.regularizers.utilization_loss` (the batch mean of the entropy of ``softmax(w)``,
    or of ``w / sum w`` with ``mode="normalized"``) and d UR / d w ``[B, k]`` (None without ``grad``), from
    weights ``w [B, k]``."""
    b, k = w.shape
    if mode == "softmax":
        z = w - w.max(-1, keepdims=True)
        logp = z - np.log(np.exp(z).sum(-1, keepdims=True))
        p = np.exp(logp)
        h = -(p * logp).sum(-1)
        if not grad:
            return float(h.mean()), None
        d_h = -p * (logp + h[:, None])  # d H / d w_j = -p_j (log p_j + H)
    else:
        total = w.sum(-1, keepdims=True)
        live = total > 0
        p = np.where(live, w / np.maximum(total, np.finfo(np.float32).tiny), np.float32(1.0 / k))
        logp = np.log(np.maximum(p, np.finfo(np.float32).tiny))
        h = -(p * logp).sum(-1)
        if not grad:
            return float(h.mean()), None
        d_h = np.where(live, (-logp - h[:, None]) / np.maximum(total, np.finfo(np.float32).tiny), 0.0)
    return float(h.mean()), (d_h / np.float32(b)).astype(np.float32)
