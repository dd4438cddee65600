"""The composite (multiplicative) Gaussian of MCP/HAT and the closed-form quantities its regularizers need.

Pure functions on tensors, no parameters. Shapes: ``B`` states, ``k`` primitives, ``A`` action dims.

**Layout.** Arguments are ``[B, k, A]`` as documented, but every reduction over ``k`` and every pairwise tensor is
computed primitive-major (``[k, B, A]``, pairs ``[k, k, B, A]``), where the innermost contiguous run is ``B * A``
long instead of ``A``: broadcasting and reducing over ``k`` then vectorize (on this CPU a pairwise op on
``[64, 8, 8, 8]`` costs several times less this way). :class:`~hatrl.policies.mcp.MCPPolicy` computes its
primitives primitive-major and passes ``[B, k, A]`` *views* (``x.transpose(0, 1)``), so no copy is made; any other
``[B, k, A]`` tensor gives the same values, a little slower.

**The multiplicative rule** (MCP, Peng et al. 2019, https://arxiv.org/abs/1905.09808): the composite
is the normalized product ``pi(a|s,g) ∝ prod_i pi_i(a|s)^{w_i(s,g)}``. For diagonal Gaussian primitives this
is again a diagonal Gaussian with, per action dimension,

    precision = sum_i w_i / sigma_i**2,        mean = (sum_i w_i mu_i / sigma_i**2) / precision.

The weights multiply the *precisions* (``w/sigma**2``). Many public MCP re-implementations weight by
``w/sigma``, which is not the product of the densities; ``tests/test_distributions.py`` checks the rule
against the numerically normalized product on a grid and shows that ``w/sigma`` fails it.

**Tiny weights.** MCP's weights are sigmoids in (0, 1) and are *not* normalized (their sum says how sharp the
composite is), so we keep them unnormalized. Two things then go wrong in a naive implementation when every
``w_i`` is tiny: ``0/0`` in the mean, and a composite std that grows like ``1/sqrt(sum w)`` without limit (a
sample of ``1e19`` poisons every later log-prob). We therefore

1. compute in log space: ``log precision_i = log w_i - 2 log sigma_i``; the mean is a ``softmax`` over these
   (exactly the rule above, which is invariant to scaling all ``w`` together, so it stays well defined as
   ``w -> 0``: it tends to the precision-weighted mean of the primitives), and ``log precision`` is a
   ``logsumexp``. ``w = 0`` is clamped to the smallest normal float, so its log is finite;
2. put a smooth floor under the precision, ``precision + exp(-2 max_log_std)`` (a ``logaddexp``), which caps
   the composite std at ``exp(max_log_std)`` and leaves it untouched whenever the primitives' precision
   dominates. With the default ``max_log_std = 5`` (std 148, far wider than any action box here) the floor
   changes the variance by ``< 0.1%`` while ``sum_i w_i/sigma_i**2 >= 0.045`` (e.g. one primitive of the
   widest std ``e**1`` at weight ``1/3``): it acts only when nearly every gate has closed.

The floor is applied to the variance only; the mean is the exact rule (a floor there would be a zero-mean
prior that drags the mean to 0 as the gates close, an arbitrary bias). Callers that hold the gating logits
should use :func:`composite_gaussian_log_w` with ``log w = logsigmoid(logits)``, which is exact even where
``w`` underflows.
"""

from __future__ import annotations

import math

import torch
from torch import Tensor

#: Default cap on the composite log-std (see the module docstring): std <= e**5 ~ 148.
COMPOSITE_MAX_LOG_STD = 5.0


def composite_gaussian_log_w(mu: Tensor, log_std: Tensor, log_w: Tensor,
                             max_log_std: float | None = COMPOSITE_MAX_LOG_STD) -> tuple[Tensor, Tensor]:
    """The multiplicative composite of diagonal Gaussians, from log-weights.

    Args:
        mu: primitive means ``[B, k, A]``.
        log_std: primitive log-stds ``[B, k, A]``.
        log_w: log gating weights ``[B, k]`` (finite; e.g. ``logsigmoid(logits)``).
        max_log_std: cap on the composite log-std via a precision floor ``exp(-2 max_log_std)``
            (``None``: the pure rule, no floor).

    Returns:
        ``(mean [B, A], log_std [B, A])`` of the composite Gaussian.
    """
    # log(w_i / sigma_i^2), [k, B, A] (primitive-major, see the module docstring); everything below is a
    # softmax/logsumexp over k, stable for any scale.
    log_prec = torch.sub(log_w.t().unsqueeze(-1), log_std.transpose(0, 1), alpha=2.0)
    mean = (torch.softmax(log_prec, dim=0) * mu.transpose(0, 1)).sum(0)
    log_precision = torch.logsumexp(log_prec, dim=0)
    if max_log_std is not None:
        log_precision = torch.logaddexp(log_precision, _scalar(-2.0 * max_log_std, log_precision))
    return mean, -0.5 * log_precision


_SCALARS: dict[tuple[float, torch.dtype, torch.device], Tensor] = {}


def _scalar(value: float, like: Tensor) -> Tensor:
    """A cached 0-dim constant tensor (building one costs as much as the op it feeds, once per env step)."""
    key = (value, like.dtype, like.device)
    if key not in _SCALARS:
        _SCALARS[key] = torch.tensor(value, dtype=like.dtype, device=like.device)
    return _SCALARS[key]


def composite_gaussian(mu: Tensor, log_std: Tensor, w: Tensor,
                       max_log_std: float | None = COMPOSITE_MAX_LOG_STD) -> tuple[Tensor, Tensor]:
    """The multiplicative composite of diagonal Gaussians, from weights ``w [B, k]`` in ``[0, inf)``.

    Same as :func:`composite_gaussian_log_w` with ``log w``; ``w = 0`` is clamped to the smallest normal float
    so its log (and the gradient through it) stays finite.

    Returns:
        ``(mean [B, A], log_std [B, A])``.
    """
    tiny = torch.finfo(w.dtype).tiny
    return composite_gaussian_log_w(mu, log_std, w.clamp_min(tiny).log(), max_log_std)


def diag_gaussian_kl_per_dim(mu_p: Tensor, log_std_p: Tensor, mu_q: Tensor, log_std_q: Tensor) -> Tensor:
    """KL(p‖q) of diagonal Gaussians per action dimension, ``[..., A] -> [..., A]`` (broadcasting).

    ``log(s_q/s_p) + (s_p^2 + (m_p - m_q)^2) / (2 s_q^2) - 1/2``, written with log-stds so equal stds give an
    exact 0 (``exp(0) = 1``).
    """
    var_ratio = torch.exp(2.0 * (log_std_p - log_std_q))
    mahalanobis = ((mu_p - mu_q) * torch.exp(-log_std_q)).pow(2)
    return (log_std_q - log_std_p) + 0.5 * (var_ratio + mahalanobis - 1.0)


def diag_gaussian_kl(mu_p: Tensor, log_std_p: Tensor, mu_q: Tensor, log_std_q: Tensor) -> Tensor:
    """KL(p‖q) of diagonal Gaussians, summed over the last (action) dim: ``[..., A] -> [...]``."""
    return diag_gaussian_kl_per_dim(mu_p, log_std_p, mu_q, log_std_q).sum(-1)


def pairwise_kl_per_dim(mu: Tensor, log_std: Tensor) -> Tensor:
    """KL(pi_i‖pi_j) for every ordered pair, per action dim: ``[B, k, A] -> [B, k(i), k(j), A]``.

    A view of :func:`pairwise_kl_primitive_major`'s ``[k, k, B, A]``; see there.
    """
    return pairwise_kl_primitive_major(mu.transpose(0, 1), log_std.transpose(0, 1)).permute(2, 0, 1, 3)


def pairwise_kl_primitive_major(mu: Tensor, log_std: Tensor) -> Tensor:
    """KL(pi_i‖pi_j) per action dim from primitive-major ``[k, B, A]`` tensors: ``-> [k(i), k(j), B, A]``.

    Computed as ``(s_i^2 + (m_i - m_j)^2) / (2 s_j^2) - (l_i + 1/2 - l_j)`` (``l = log s``): the per-primitive
    factors are formed on ``[k, B, A]`` and only five operations touch the pairwise tensor (the elementwise form
    takes twelve; DR runs on every minibatch). The diagonal ``i == j`` is 0 up to rounding (``~1e-7`` in
    float32); :func:`off_diagonal_sum` removes it exactly.
    """
    d = mu.unsqueeze(1) - mu.unsqueeze(0)  # m_i - m_j
    q = torch.addcmul(torch.exp(2.0 * log_std).unsqueeze(1), d, d)  # s_i^2 + (m_i - m_j)^2
    q = q * (0.5 * torch.exp(-2.0 * log_std)).unsqueeze(0)  # ... / (2 s_j^2)
    return q - ((log_std + 0.5).unsqueeze(1) - log_std.unsqueeze(0))


def off_diagonal_sum(x: Tensor) -> Tensor:
    """Sum over ``i != j`` of a primitive-major pairwise tensor ``[k, k, B, ...] -> [B]``.

    The full sum minus the diagonal's: cheaper than masking, and exact in value and gradient (the diagonal's
    gradient cancels to exactly 0).
    """
    dims = (0, 1, *range(3, x.dim()))
    return x.sum(dims) - x.diagonal(0, 0, 1).sum(tuple(d for d in range(x.dim() - 1) if d != 0))


def off_diagonal_mean(x: Tensor) -> Tensor:
    """Mean over ``i != j`` of a pairwise tensor ``[B, k, k] -> [B]`` (0 when ``k == 1``: no pairs)."""
    k = x.shape[-1]
    if k < 2:
        return x.new_zeros(x.shape[:-2])
    return off_diagonal_sum(x.permute(1, 2, 0)) / (k * (k - 1))


def mean_pairwise_kl(mu: Tensor, log_std: Tensor) -> Tensor:
    """Mean over ordered pairs ``i != j`` of KL(pi_i‖pi_j), summed over action dims: ``[B, k, A] -> [B]``.

    HAT's (unbounded) diversity measure DR; :mod:`hatrl.algos.regularizers` bounds it for training.
    """
    k = mu.shape[-2]
    if k < 2:
        return mu.new_zeros(mu.shape[0])
    kl = pairwise_kl_primitive_major(mu.transpose(0, 1), log_std.transpose(0, 1))
    return off_diagonal_sum(kl) / (k * (k - 1))


def softmax_entropy(w: Tensor) -> Tensor:
    """Entropy (nats) of ``softmax(w)`` over the last dim, ``[B, k] -> [B]``: HAT's utilization measure UR.

    Note: for sigmoid weights ``w in (0, 1)`` the softmax is never far from uniform, so this lies in
    ``[log(k) - delta, log(k)]`` with ``delta < 0.13`` for ``k = 8``; see :func:`normalized_entropy`.
    """
    logp = torch.log_softmax(w, dim=-1)
    return -(logp.exp() * logp).sum(-1)


def normalized_entropy(w: Tensor) -> Tensor:
    """Entropy (nats) of ``w / sum(w)`` over the last dim, ``[B, k] -> [B]``, spanning ``[0, log k]``.

    ``w`` must be non-negative; an all-zero row counts as uniform (entropy ``log k``).
    """
    k = w.shape[-1]
    total = w.sum(-1, keepdim=True)
    p = torch.where(total > 0, w / total.clamp_min(torch.finfo(w.dtype).tiny), torch.full_like(w, 1.0 / k))
    # p log p -> 0 as p -> 0. The log reads p floored at the smallest normal float, so that a weight that is
    # exactly 0 (a sigmoid gate whose logit is below about -88 in float32) has a finite gradient, not
    # xlogy's log(0) = -inf, which its sigmoid's zero derivative then turned into NaN (as the numpy kernel).
    return -(p * torch.log(p.clamp_min(torch.finfo(w.dtype).tiny))).sum(-1)


def max_entropy(k: int) -> float:
    """The largest value either entropy above can take for ``k`` primitives: ``log k``."""
    return math.log(k)
