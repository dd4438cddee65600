"""HAT's pretraining regularizers as pure losses: ``(tensors) -> (loss, metrics)``.

HAT (Tseng et al., AAAI 2021) pretrains the MCP composite (Peng et al. 2019, https://arxiv.org/abs/1905.09808)
with the objective ``J_RL + alpha * DR + beta * UR``, both terms maximized:

* **DR** (diversity): the mean over ordered primitive pairs ``i != j`` of ``KL(pi_i(.|s) ‖ pi_j(.|s))``,
  averaged over the batch states, so that the primitives learn distinct behaviours;
* **UR** (utilization): the entropy of ``softmax(w)`` of the gating weights, averaged over the batch, so that
  the gating does not collapse onto a few primitives.

The engine *minimizes*, so the loss returned here is ``-alpha * DR_bounded - beta * UR``.

**Bounding DR.** KL is unbounded above (collapsing stds or far-apart means raise it forever), so each term
``KL_a(pi_i‖pi_j)`` (per state, ordered pair ``i != j`` and action dimension ``a``) is **reflected at**
``kl_max``: it counts as ``kl_max - |KL - kl_max|``, itself up to the bound and a penalty beyond it, before
summing over dimensions and averaging over pairs and states. DR never exceeds ``kl_max * A`` per pair; below the
bound every gradient is the exact KL's, through the primitives' means and stds alike. Why a reflection and not a
clip or a squash, why per pair and dimension, why through the stds too, and the measurements behind each default
below: ``docs/decisions/hat-regularizers.md``.

Settings. ``alpha`` and ``beta`` have no default here: they are the method's choice (:mod:`hatrl.methods.hat`;
MCP's pretraining is ``alpha = beta = 0``). The settings of the terms themselves are defined once, here:
:data:`DEFAULT_KL_MAX` (10 nats per action dimension) and :data:`DEFAULT_UR_MODE` (``"softmax"``, the paper's
definition; ``"normalized"``, the entropy of ``w / sum w``, is the stronger alternative).
"""

from __future__ import annotations

import math
from typing import Literal

import torch
from torch import Tensor

from hatrl.distributions import (
    normalized_entropy,
    off_diagonal_sum,
    pairwise_kl_primitive_major,
    softmax_entropy,
)
from hatrl.errors import ConfigError

URMode = Literal["softmax", "normalized"]
DEFAULT_KL_MAX = 10.0
"""Nats, per primitive pair and action dimension: where DR is reflected (see the module docstring)."""
DEFAULT_UR_MODE: URMode = "softmax"
"""UR as the entropy of ``softmax(w)``, the paper's definition (see the module docstring)."""


def check_coefficients(alpha: float, beta: float, kl_max: float | None) -> None:
    """Raise a :class:`~hatrl.errors.ConfigError` that says how to fix an invalid coefficient (each a finite
    number: a string, an infinity or NaN would only surface as a non-finite loss)."""
    if not _finite_number(alpha) or not alpha >= 0:
        raise ConfigError(f"alpha (the DR coefficient) must be a number >= 0, got {alpha!r}; use 0 to turn DR off")
    if not _finite_number(beta) or not beta >= 0:
        raise ConfigError(f"beta (the UR coefficient) must be a number >= 0, got {beta!r}; use 0 to turn UR off")
    if kl_max is not None and (not _finite_number(kl_max) or not kl_max > 0):
        raise ConfigError(f"kl_max must be a number > 0 nats (or None for the unbounded KL), got {kl_max!r}")


def check_settings(*, alpha: float, beta: float, kl_max: float | None, ur_mode: str) -> None:
    """:func:`check_coefficients`, and ``ur_mode``: a ConfigError that says what is allowed."""
    check_coefficients(alpha, beta, kl_max)
    _check_ur_mode(ur_mode)


def _check_ur_mode(mode: object) -> None:
    if mode not in ("softmax", "normalized"):
        raise ConfigError(f"ur_mode must be 'softmax' or 'normalized', got {mode!r}")


def _finite_number(v: object) -> bool:
    return isinstance(v, int | float) and not isinstance(v, bool) and math.isfinite(v)


def bounded_diversity(mu: Tensor, log_std: Tensor, kl_max: float | None = DEFAULT_KL_MAX
                      ) -> tuple[Tensor, Tensor, Tensor]:
    """Bounded DR per state, the unbounded DR and the fraction of terms past the bound.

    Args:
        mu: primitive means ``[B, k, A]``.
        log_std: primitive log-stds ``[B, k, A]``.
        kl_max: where each pair's per-dimension KL is reflected (nats); ``None`` is the unbounded KL (for
            measurements only: it lets DR run away).

    Returns:
        ``(dr [B], raw [B], above [B])``: ``dr = mean_{i != j} sum_a (kl_max - |KL_a(pi_i‖pi_j) - kl_max|)``,
        ``raw`` the same with the plain KL (:func:`hatrl.distributions.mean_pairwise_kl`), and the fraction of
        the ``(i != j, a)`` terms past the bound (0 where ``kl_max`` is ``None``).
    """
    return _diversity(mu, log_std, kl_max, per_state=True)


def _diversity(mu: Tensor, log_std: Tensor, kl_max: float | None, per_state: bool,
               raw_grad: bool = True) -> tuple[Tensor, Tensor, Tensor]:
    """:func:`bounded_diversity`, per state ``[B]`` or (``per_state=False``) averaged over the batch ``[]``.

    The batch average with a bound (the training loss) runs in :class:`_BatchDR`, with a hand-written backward;
    the other cases through autograd. ``raw_grad=False`` computes ``raw`` (then a metric only) without building
    its graph.
    """
    B, k, A = mu.shape
    if k < 2:
        zero = mu.new_zeros(B if per_state else ())
        return zero, zero, zero
    if not per_state and kl_max is not None and not raw_grad:
        # [k, A * B] (a view for MCPPolicy's primitive-major tensors; a copy otherwise).
        flat = lambda x: x.permute(1, 2, 0).reshape(k, A * B)  # noqa: E731
        return _BatchDR.apply(flat(mu), flat(log_std), float(kl_max), B)
    n = k * (k - 1) * (1 if per_state else B)

    def pair_mean(x: Tensor) -> Tensor:  # mean over i != j (and over states unless per_state), summed over a
        return (off_diagonal_sum(x) if per_state else x.sum() - x.diagonal(0, 0, 1).sum()) / n

    kl = pairwise_kl_primitive_major(mu.transpose(0, 1), log_std.transpose(0, 1))  # [k, k, B, A]
    with torch.set_grad_enabled(torch.is_grad_enabled() and (raw_grad or kl_max is None)):
        raw = pair_mean(kl)
    if kl_max is None:
        return raw, raw, kl.new_zeros(B if per_state else ())
    # Reflected, not clipped: past the bound the gradient points back (see the module docstring for why).
    # kl_max - |KL - kl_max| = min(KL, 2 kl_max - KL): two operations on the pairwise tensor instead of three.
    dr = pair_mean(torch.minimum(kl, 2.0 * kl_max - kl))
    with torch.no_grad():
        # Fraction past the bound as (1 + mean sign(KL - kl_max)) / 2: a float sign is several times cheaper here
        # than a bool comparison and its conversion (a term exactly at the bound counts one half).
        above = 0.5 + 0.5 * pair_mean(torch.sign(kl - kl_max)) / A
    return dr, raw, above


class _BatchDR(torch.autograd.Function):
    """The batch-mean reflected DR with a hand-written backward, and its two metrics, in one pass.

    ``forward(m [k, N], l [k, N], kl_max, B) -> (dr, raw, above)`` (scalars; ``N = A * B`` (action dim, state)
    columns, any order): ``dr`` = the sum over ``i != j`` and the ``N`` columns of
    ``kl_max - |KL_ij - kl_max|``, divided by ``k (k - 1) B``; ``raw`` the same with the plain KL; ``above`` the
    fraction of terms past the bound. Only ``dr`` is differentiable.

    Why by hand: through autograd, DR's backward (every broadcast in the pairwise KL reduced back, op by op) cost
    ~3x its forward and as much as the rest of the composite policy's training step together. With
    ``t_ij = kl_max - KL_ij`` and ``s_ij = sign(t_ij)`` (the derivative of the reflected term in ``KL_ij``;
    zeroed on the diagonal), ``d_ij = m_i - m_j``, ``v = exp(2 l)``, ``u = exp(-2 l)`` and
    ``q_ij = (v_i + d_ij^2) u_j / 2`` (so ``KL_ij = q_ij + l_j - l_i - 1/2``):

        dDR/dm_i ∝ sum_j s_ij d_ij u_j - u_i sum_j s_ji d_ji
        dDR/dl_i ∝ v_i sum_j s_ij u_j - sum_j s_ij + sum_j s_ji - 2 sum_j s_ji q_ji

    ``tests/test_regularizers.py`` checks values and gradients against autograd on the plain formula.
    """

    @staticmethod
    def forward(ctx, m: Tensor, l: Tensor, kl_max: float, B: int) -> tuple[Tensor, Tensor, Tensor]:  # noqa: E741
        k = m.shape[0]
        v, u_half = torch.exp(2.0 * l), 0.5 * torch.exp(-2.0 * l)
        d = m.unsqueeze(1) - m.unsqueeze(0)  # [k, k, N]
        q = torch.addcmul(v.unsqueeze(1), d, d).mul_(u_half.unsqueeze(0))
        kl = (q + l.unsqueeze(0)).sub_((l + 0.5).unsqueeze(1))
        # sum over i != j and the columns, accumulated in float64: dr below is n_terms * kl_max minus such a sum, and
        # at bound 10 over 10^5-10^6 terms a float32 sum's rounding (~0.1) would be most of DR's batch mean
        off = lambda x: x.sum(dtype=torch.float64) - x.diagonal(0, 0, 1).sum(dtype=torch.float64)  # noqa: E731
        n_terms = k * (k - 1) * m.shape[1]
        raw = off(kl)
        t = kl.neg_().add_(kl_max)  # kl_max - KL, in place: KL itself is no longer needed
        s = torch.sign(t)
        dr = n_terms * kl_max - off(t.abs_())
        above = 0.5 - 0.5 * off(s) / n_terms  # (a term exactly at the bound counts one half)
        s.diagonal(0, 0, 1).zero_()
        ctx.save_for_backward(s, d, q, v, u_half)
        ctx.norm = k * (k - 1) * B
        dr, raw, above = (dr / ctx.norm).to(m.dtype), (raw / ctx.norm).to(m.dtype), above.to(m.dtype)
        ctx.mark_non_differentiable(raw, above)
        return dr, raw, above

    @staticmethod
    def backward(ctx, g_dr: Tensor, _g_raw: Tensor, _g_above: Tensor) -> tuple[Tensor, Tensor, None, None]:
        s, d, q, v, u_half = ctx.saved_tensors
        u = 2.0 * u_half
        c = g_dr / ctx.norm
        r = s * d
        g_m = (r * u.unsqueeze(0)).sum(1) - u * r.sum(0)
        if not ctx.needs_input_grad[1]:  # log-stds that need no gradient (held constant by the caller)
            return g_m * c, None, None, None
        g_l = v * (s * u.unsqueeze(0)).sum(1) - s.sum(1) + s.sum(0) - 2.0 * (s * q).sum(0)
        return g_m * c, g_l * c, None, None


def diversity_loss(mu: Tensor, log_std: Tensor, *, alpha: float, kl_max: float | None = DEFAULT_KL_MAX
                   ) -> tuple[Tensor, dict[str, Tensor]]:
    """``-alpha * DR_bounded`` (scalar) and detached metrics; see the module docstring for the bound.

    ``mu``, ``log_std``: ``[B, k, A]``. With ``alpha == 0`` the loss is a constant 0 (no graph is built) and
    the metrics are still computed, so MCP pretraining logs the same diagnostics.

    Metrics: ``hat/pairwise_kl`` (unbounded mean pairwise KL), ``hat/dr`` (bounded), ``hat/dr_above_bound``
    (fraction of per-dimension terms past ``kl_max``), ``hat/dr_loss``.
    """
    check_coefficients(alpha, 0.0, kl_max)
    with torch.set_grad_enabled(torch.is_grad_enabled() and alpha > 0):
        dr, raw, above = _diversity(mu, log_std, kl_max, per_state=False, raw_grad=False)
    loss = -alpha * dr if alpha > 0 else mu.new_zeros(())
    return loss, {"hat/pairwise_kl": raw.detach(), "hat/dr": dr.detach(),
                  "hat/dr_above_bound": above, "hat/dr_loss": loss.detach()}


def utilization_loss(w: Tensor, *, beta: float, mode: URMode = DEFAULT_UR_MODE
                     ) -> tuple[Tensor, dict[str, Tensor]]:
    """``-beta * UR`` (scalar) and detached metrics.

    Args:
        w: gating weights ``[B, k]`` (sigmoid outputs in ``(0, 1)``).
        beta: UR coefficient (0: constant zero loss, metrics still computed).
        mode: ``"softmax"`` (UR = entropy of ``softmax(w)``, the paper's definition) or ``"normalized"``
            (entropy of ``w / sum w``).

    Metrics: ``hat/ur`` (UR), ``hat/ur_loss``.
    """
    check_coefficients(0.0, beta, None)
    _check_ur_mode(mode)
    entropy = softmax_entropy if mode == "softmax" else normalized_entropy
    with torch.set_grad_enabled(torch.is_grad_enabled() and beta > 0):
        ur = entropy(w).mean()
    loss = -beta * ur if beta > 0 else w.new_zeros(())
    return loss, {"hat/ur": ur.detach(), "hat/ur_loss": loss.detach()}


def hat_regularizer_loss(mu: Tensor, log_std: Tensor, w: Tensor, *, alpha: float, beta: float,
                         kl_max: float | None = DEFAULT_KL_MAX, ur_mode: URMode = DEFAULT_UR_MODE
                         ) -> tuple[Tensor, dict[str, Tensor]]:
    """HAT's pretraining term ``-alpha * DR_bounded - beta * UR`` (scalar) and the metrics of both.

    ``mu``, ``log_std``: primitives ``[B, k, A]``; ``w``: gating weights ``[B, k]``. ``alpha = beta = 0``
    (MCP's own pretraining) returns a constant zero loss with the same metrics.
    """
    dr_loss, dr_metrics = diversity_loss(mu, log_std, alpha=alpha, kl_max=kl_max)
    ur_loss, ur_metrics = utilization_loss(w, beta=beta, mode=ur_mode)
    return dr_loss + ur_loss, {**dr_metrics, **ur_metrics}
