"""HAT's pretraining regularizers as pure losses: ``(tensors) -> (loss, metrics)``.

HAT (Tseng et al., AAAI 2021) pretrains the MCP composite (Peng et al. 2019, https://arxiv.org/abs/1905.09808)
with the objective ``J_RL + alpha * DR + beta * UR``, both terms maximized:

* **DR** (diversity): the mean over ordered primitive pairs ``i != j`` of ``KL(pi_i(.|s) ‖ pi_j(.|s))``,
  averaged over the batch states, so that the primitives learn distinct behaviours;
* **UR** (utilization): the entropy of ``softmax(w)`` of the gating weights, averaged over the batch, so that
  the gating does not collapse onto a few primitives.

The engine *minimizes*, so the loss returned here is ``-alpha * DR_bounded - beta * UR``.

**Bounding DR.** KL is unbounded above: the optimizer can raise it forever by collapsing the stds (KL grows
like ``1/sigma_q**2``) or by pushing the means apart without limit (like ``(mu_p - mu_q)**2``), and neither is
a useful behaviour. Each term ``KL_a(pi_i‖pi_j)`` (per state, ordered pair ``i != j`` and action dimension
``a``) is therefore **reflected at** ``kl_max``: it counts as ``kl_max - |KL - kl_max|``, i.e. as itself up to
the bound and as a penalty beyond it, before summing over dimensions and averaging over pairs and states. The
bound is an *attractor*, not a plateau; DR can never exceed ``kl_max * A`` per pair.

Why not a plain clip ``min(KL, kl_max)`` or a squash ``kl_max * tanh(KL / kl_max)``: both were tried and both
run away under Adam (``benchmarks/dr_stability.py``, ``benchmarks/results/dr_stability.md``). A squash only
shrinks the gradient, and Adam divides the gradient by its running magnitude, so a small but consistently
signed push still takes full-size steps. A clip has no gradient past the bound, but the primitives share their
weights across states, pairs and dimensions: the terms still below the bound (pairs whose means cross at some
state) keep pushing the shared weights, Adam's momentum overshoots, and nothing pulls the terms already past
the bound back, so the raw KL still climbs to ``1e5`` with means far outside the action box and stds pinned at
their lower bound. With the reflection, terms past the bound push back and the raw KL settles at the bound.
Per *pair* and per *dimension* (not on the mean) so that one pair or one dimension flying apart cannot pay for
the others staying together; below the bound every gradient is the exact KL's.

Settings. ``alpha`` and ``beta`` have no default here: they are the method's choice (HAT's values and why:
:mod:`hatrl.methods.hat`; MCP's pretraining is ``alpha = beta = 0``). The settings of the terms themselves are
defined once, here:

* :data:`DEFAULT_KL_MAX` ``= 10.0`` nats per action dimension (2.0 before 2026-12-18). The first choice, 2: two
  equal-std Gaussians whose means are 2 std apart have a per-dimension KL of 2 (``(2 sigma)^2 / (2 sigma^2)``),
  clearly distinct behaviours whose means stay inside the ``[-1, 1]`` action box at the stds PPO reaches on MuJoCo.
  (The paper's supplementary, which would hold its value, is not public.) **Measured too tight**
  (``benchmarks/results/calibration.md``, findings item 11): with the calibrated PPO and rescaled gates, HAT's
  composite at bound 2 reached 0-0.6 goals on AntContinuousGoal and 2.6 walls on HalfCheetahWall at 1M steps. The
  bound is an attractor in units of the primitives' stds, which PPO keeps shrinking: 2 nats hold every pair's
  means ~2 std apart in every dimension and state, and the composite's weighted mean averages such a lattice
  out (rms action 0.04 while two of its primitives walk alone). At bound 10 (~4.5 std, about as far apart as the
  primitives settle without DR, still inside the box) the same composite reaches 6.6 and 5.4 goals at 1M and
  14.0 and 12.6 at 1.5M (the flat policy: 9.7 at 1M, 12.2 at 1.5M), and 8.2, 0.6 and 0.0 walls on the cheetah
  (one seed of three takes off; bound 2: 2.6). Runs made before the change recorded only the kwargs given and
  keep 2.0 when resumed (:attr:`hatrl.methods.registry.Method.legacy_kwargs`).
* :data:`DEFAULT_UR_MODE` ``= "softmax"``: UR is the entropy of ``softmax(w)``, the paper's definition. The
  ``softmax`` of weights in ``(0, 1)`` keeps UR within ``0.13`` nats of ``log k``
  (:func:`hatrl.distributions.softmax_entropy`), so its gradient is weak; ``"normalized"`` (entropy of
  ``w / sum w``, range ``[0, log k]``) is offered as a stronger alternative.
* :data:`DEFAULT_DR_STD_GRAD` ``= True``: DR's gradient reaches the means and the stds, as the KL's does;
  ``False`` makes diversity be bought by distinct means only. **Measured, and kept** (``calibration.md``, findings
  item 22; HAT at bound 10, 1M steps, the calibrated PPO): means only reached 9.2, 12.2 and 0.0 goals on
  AntContinuousGoal (mean 7.1, 73% of the flat policy's 9.7) against the exact gradient's 6.6, 5.4 and
  6.8; on HalfCheetahWall 0.4 walls (seed 0; exact 8.2) and on WalkerTerrain 0.4 slopes (seed 0; exact 1.0).
  Better on two ant seeds, worse on every other seed measured: not a robust gain, so the paper's plain KL stays.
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
DEFAULT_DR_STD_GRAD = True
"""DR's gradient reaches the primitives' stds too, as the KL's does (see the module docstring)."""


def check_coefficients(alpha: float, beta: float, kl_max: float | None) -> None:
    """Raise a :class:`~hatrl.errors.ConfigError` that says how to fix an invalid coefficient (each a finite
    number: a string, an infinity or NaN would only surface as a non-finite loss)."""
    if not _finite_number(alpha) or not alpha >= 0:
        raise ConfigError(f"alpha (the DR coefficient) must be a number >= 0, got {alpha!r}; use 0 to turn DR off")
    if not _finite_number(beta) or not beta >= 0:
        raise ConfigError(f"beta (the UR coefficient) must be a number >= 0, got {beta!r}; use 0 to turn UR off")
    if kl_max is not None and (not _finite_number(kl_max) or not kl_max > 0):
        raise ConfigError(f"kl_max must be a number > 0 nats (or None for the unbounded KL), got {kl_max!r}")


def check_settings(*, alpha: float, beta: float, kl_max: float | None, ur_mode: str, dr_std_grad: bool) -> None:
    """:func:`check_coefficients`, and ``ur_mode`` and ``dr_std_grad``: a ConfigError that says what is allowed."""
    check_coefficients(alpha, beta, kl_max)
    _check_ur_mode(ur_mode)
    _check_std_grad(dr_std_grad)


def _check_ur_mode(mode: object) -> None:
    if mode not in ("softmax", "normalized"):
        raise ConfigError(f"ur_mode must be 'softmax' or 'normalized', got {mode!r}")


def _check_std_grad(std_grad: object) -> None:
    if not isinstance(std_grad, bool):
        raise ConfigError(f"dr_std_grad must be true or false, got {std_grad!r}")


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
        if not ctx.needs_input_grad[1]:  # DR through the means only (``std_grad=False``)
            return g_m * c, None, None, None
        g_l = v * (s * u.unsqueeze(0)).sum(1) - s.sum(1) + s.sum(0) - 2.0 * (s * q).sum(0)
        return g_m * c, g_l * c, None, None


def diversity_loss(mu: Tensor, log_std: Tensor, *, alpha: float, kl_max: float | None = DEFAULT_KL_MAX,
                   std_grad: bool = DEFAULT_DR_STD_GRAD) -> tuple[Tensor, dict[str, Tensor]]:
    """``-alpha * DR_bounded`` (scalar) and detached metrics; see the module docstring for the bound.

    ``mu``, ``log_std``: ``[B, k, A]``. With ``alpha == 0`` the loss is a constant 0 (no graph is built) and
    the metrics are still computed, so MCP pretraining logs the same diagnostics. ``std_grad=False``: DR's
    gradient reaches the means only (the stds count in the KL's value as constants), so that diversity is
    bought by distinct means and never by distinct stds (see the module docstring).

    Metrics: ``hat/pairwise_kl`` (unbounded mean pairwise KL), ``hat/dr`` (bounded), ``hat/dr_above_bound``
    (fraction of per-dimension terms past ``kl_max``), ``hat/dr_loss``.
    """
    check_coefficients(alpha, 0.0, kl_max)
    _check_std_grad(std_grad)
    if not std_grad:
        log_std = log_std.detach()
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
                         kl_max: float | None = DEFAULT_KL_MAX, ur_mode: URMode = DEFAULT_UR_MODE,
                         dr_std_grad: bool = DEFAULT_DR_STD_GRAD) -> tuple[Tensor, dict[str, Tensor]]:
    """HAT's pretraining term ``-alpha * DR_bounded - beta * UR`` (scalar) and the metrics of both.

    ``mu``, ``log_std``: primitives ``[B, k, A]``; ``w``: gating weights ``[B, k]``. ``alpha = beta = 0``
    (MCP's own pretraining) returns a constant zero loss with the same metrics. ``dr_std_grad``: see
    :func:`diversity_loss`'s ``std_grad``.
    """
    dr_loss, dr_metrics = diversity_loss(mu, log_std, alpha=alpha, kl_max=kl_max, std_grad=dr_std_grad)
    ur_loss, ur_metrics = utilization_loss(w, beta=beta, mode=ur_mode)
    return dr_loss + ur_loss, {**dr_metrics, **ur_metrics}
