"""DR and UR: values against independent references, the bound's gradient, the alpha = beta = 0 case."""

from __future__ import annotations

import itertools
import math

import pytest
import torch
from torch.distributions import Normal, kl_divergence

from hatrl.algos.regularizers import (
    bounded_diversity,
    diversity_loss,
    hat_regularizer_loss,
    utilization_loss,
)
from hatrl.distributions import mean_pairwise_kl
from hatrl.errors import ConfigError


def torch_pairwise_kl_per_dim(mu: torch.Tensor, log_std: torch.Tensor) -> dict[tuple[int, int], torch.Tensor]:
    """``{(i, j): KL(pi_i‖pi_j) per dim [B, A]}`` for i != j, from ``torch.distributions``."""
    k = mu.shape[1]
    return {(i, j): kl_divergence(Normal(mu[:, i], log_std[:, i].exp()), Normal(mu[:, j], log_std[:, j].exp()))
            for i, j in itertools.product(range(k), repeat=2) if i != j}


def test_unbounded_dr_is_the_mean_pairwise_kl() -> None:
    torch.manual_seed(0)
    mu, log_std = torch.randn(6, 4, 3, dtype=torch.float64), 0.5 * torch.randn(6, 4, 3, dtype=torch.float64)
    ref = torch.stack([v.sum(-1) for v in torch_pairwise_kl_per_dim(mu, log_std).values()]).mean()
    loss, m = diversity_loss(mu, log_std, alpha=0.3, kl_max=None)
    assert loss.item() == pytest.approx(-0.3 * ref.item(), rel=1e-10)
    assert m["hat/dr"].item() == pytest.approx(ref.item(), rel=1e-10)
    assert m["hat/pairwise_kl"].item() == pytest.approx(ref.item(), rel=1e-10)


def test_bounded_dr_reflects_each_pair_and_dimension() -> None:
    torch.manual_seed(1)
    mu, log_std = 2.0 * torch.randn(5, 4, 3, dtype=torch.float64), 0.8 * torch.randn(5, 4, 3, dtype=torch.float64)
    kl_max = 1.5
    terms = torch_pairwise_kl_per_dim(mu, log_std)
    ref_dr = torch.stack([torch.where(v <= kl_max, v, 2 * kl_max - v).sum(-1) for v in terms.values()]).mean()
    ref_raw = torch.stack([v.sum(-1) for v in terms.values()]).mean()
    ref_frac = torch.stack([(v > kl_max).double() for v in terms.values()]).mean()
    assert 0.05 < ref_frac.item() < 0.95  # the case exercises both sides of the bound
    loss, m = diversity_loss(mu, log_std, alpha=0.1, kl_max=kl_max)
    assert m["hat/dr"].item() == pytest.approx(ref_dr.item(), rel=1e-10)
    assert m["hat/pairwise_kl"].item() == pytest.approx(ref_raw.item(), rel=1e-10)
    assert m["hat/dr_above_bound"].item() == pytest.approx(ref_frac.item(), rel=1e-10)
    assert loss.item() == pytest.approx(-0.1 * ref_dr.item(), rel=1e-10)
    assert m["hat/dr"] <= 3 * kl_max  # never more than the bound per pair, whatever the stds or means


def test_bound_pulls_back_past_it_and_is_the_exact_kl_below() -> None:
    # Far apart: every term is past the bound, so descending the loss is descending the raw KL.
    mu = (100.0 * torch.arange(4.0)).view(1, 4, 1).expand(3, 4, 2).clone().requires_grad_()
    log_std = torch.zeros(3, 4, 2, requires_grad=True)
    loss, m = diversity_loss(mu, log_std, alpha=0.5, kl_max=2.0)
    assert m["hat/dr_above_bound"].item() == 1.0
    g_loss = torch.autograd.grad(loss, [mu, log_std])
    g_kl = torch.autograd.grad(mean_pairwise_kl(mu, log_std).mean(), [mu, log_std])
    for a, b in zip(g_loss, g_kl, strict=True):
        assert b.abs().sum() > 0
        torch.testing.assert_close(a, 0.5 * b)
    # Close together: the bounded and the unbounded DR have the same gradient.
    torch.manual_seed(2)
    mu2 = (0.01 * torch.randn(3, 4, 2)).requires_grad_()
    ls2 = (0.01 * torch.randn(3, 4, 2)).requires_grad_()
    g_bounded = torch.autograd.grad(diversity_loss(mu2, ls2, alpha=1.0, kl_max=2.0)[0], [mu2, ls2])
    g_raw = torch.autograd.grad(diversity_loss(mu2, ls2, alpha=1.0, kl_max=None)[0], [mu2, ls2])
    for a, b in zip(g_bounded, g_raw, strict=True):
        torch.testing.assert_close(a, b)


@pytest.mark.parametrize("layout", ["contiguous", "primitive-major view"])
def test_fused_batch_dr_matches_autograd_on_the_reference(layout: str) -> None:
    """The training loss's DR (hand-written backward) against autograd through torch.distributions' KL."""
    torch.manual_seed(4)
    B, k, A = 6, 5, 3
    if layout == "contiguous":
        mu0, ls0 = 1.5 * torch.randn(B, k, A, dtype=torch.float64), 0.7 * torch.randn(B, k, A, dtype=torch.float64)
    else:  # what MCPPolicy passes: [B, k, A] views of [k, A, B] blocks of a [k, 2A, B] tensor
        out = torch.randn(k, 2 * A, B, dtype=torch.float64)
        mu0, ls0 = 1.5 * out[:, :A].permute(2, 0, 1), 0.7 * out[:, A:].permute(2, 0, 1)
    mu, log_std = mu0.detach().requires_grad_(), ls0.detach().requires_grad_()
    kl_max = 1.0
    loss, m = diversity_loss(mu, log_std, alpha=0.3, kl_max=kl_max)
    terms = torch_pairwise_kl_per_dim(mu, log_std)
    ref_dr = torch.stack([torch.where(v <= kl_max, v, 2 * kl_max - v).sum(-1) for v in terms.values()]).mean()
    frac = torch.stack([(v > kl_max).double() for v in terms.values()]).mean()
    assert 0.2 < frac.item() < 0.8
    assert loss.item() == pytest.approx(-0.3 * ref_dr.item(), rel=1e-10)
    assert m["hat/dr_above_bound"].item() == pytest.approx(frac.item(), rel=1e-10)
    grads = torch.autograd.grad(loss, [mu, log_std])
    ref = torch.autograd.grad(-0.3 * ref_dr, [mu, log_std])
    for g, r in zip(grads, ref, strict=True):
        torch.testing.assert_close(g, r, rtol=1e-10, atol=1e-12)
    per_state, _, _ = bounded_diversity(mu, log_std, kl_max)  # the per-state (autograd) path agrees
    assert per_state.mean().item() == pytest.approx(ref_dr.item(), rel=1e-10)


def test_utilization_by_hand() -> None:
    w = torch.tensor([[0.2, 0.9, 0.5], [0.5, 0.5, 0.5]])
    ents = []
    for row in w.tolist():
        z = [math.exp(x) for x in row]
        ents.append(-sum(x / sum(z) * math.log(x / sum(z)) for x in z))
    ref = sum(ents) / 2
    loss, m = utilization_loss(w, beta=0.2)
    assert m["hat/ur"].item() == pytest.approx(ref, rel=1e-6)
    assert loss.item() == pytest.approx(-0.2 * ref, rel=1e-6)
    ref_norm = sum(-sum(x / sum(r) * math.log(x / sum(r)) for x in r) for r in w.tolist()) / 2
    assert utilization_loss(w, beta=0.2, mode="normalized")[1]["hat/ur"].item() == pytest.approx(ref_norm, rel=1e-6)


def test_zero_coefficients_give_zero_loss_and_the_same_metrics() -> None:
    torch.manual_seed(3)
    mu = torch.randn(8, 4, 3, requires_grad=True)
    log_std = (0.3 * torch.randn(8, 4, 3)).requires_grad_()
    w = torch.rand(8, 4, requires_grad=True)
    loss0, m0 = hat_regularizer_loss(mu, log_std, w, alpha=0.0, beta=0.0)
    loss1, m1 = hat_regularizer_loss(mu, log_std, w, alpha=0.5, beta=0.5)
    assert loss0.item() == 0.0 and not loss0.requires_grad
    assert set(m0) == set(m1) >= {"hat/pairwise_kl", "hat/dr", "hat/ur", "hat/dr_above_bound"}
    for key in ("hat/pairwise_kl", "hat/dr", "hat/ur", "hat/dr_above_bound"):
        assert not m0[key].requires_grad and not m1[key].requires_grad
        assert m0[key].item() == pytest.approx(m1[key].item())
    assert loss1.item() == pytest.approx(-0.5 * (m1["hat/dr"] + m1["hat/ur"]).item(), rel=1e-6)


def test_dr_and_ur_pass_gradients() -> None:
    mu = torch.randn(4, 3, 2, requires_grad=True)
    log_std = torch.zeros(4, 3, 2, requires_grad=True)
    w = torch.rand(4, 3, requires_grad=True)
    diversity_loss(mu, log_std, alpha=1.0)[0].backward()
    utilization_loss(w, beta=1.0)[0].backward()
    assert mu.grad is not None and mu.grad.abs().sum() > 0 and w.grad is not None and w.grad.abs().sum() > 0


def test_single_primitive_has_no_pairs() -> None:
    dr, raw, frac = bounded_diversity(torch.randn(3, 1, 2), torch.zeros(3, 1, 2))
    assert torch.all(dr == 0) and torch.all(raw == 0) and torch.all(frac == 0)


@pytest.mark.parametrize("kw", [{"alpha": -1.0}, {"beta": -0.1}, {"kl_max": 0.0}, {"ur_mode": "max"}])
def test_invalid_coefficients_say_how_to_fix(kw: dict) -> None:
    with pytest.raises(ConfigError):
        hat_regularizer_loss(torch.zeros(2, 3, 1), torch.zeros(2, 3, 1), torch.rand(2, 3),
                             **{"alpha": 0.1, "beta": 0.1, **kw})


def test_the_coefficients_are_the_callers_and_the_settings_defaults_defined_once() -> None:
    """The pure losses take no HAT coefficient by default (the method chooses it: hatrl.methods.hat); the
    settings of the terms have one definition each, which the policy and the method read."""
    import inspect

    from hatrl.algos import regularizers as reg
    from hatrl.methods.hat import HAT_PRETRAIN_KWARGS
    from hatrl.policies.composite_config import CompositeConfig

    with pytest.raises(TypeError, match="alpha"):
        hat_regularizer_loss(torch.zeros(2, 3, 1), torch.zeros(2, 3, 1), torch.rand(2, 3), beta=0.1)
    params = inspect.signature(CompositeConfig).parameters
    for name, const in (("kl_max", reg.DEFAULT_KL_MAX), ("ur_mode", reg.DEFAULT_UR_MODE)):
        assert params[name].default == const == HAT_PRETRAIN_KWARGS[name], name
    assert params["alpha"].default == params["beta"].default == 0.0  # off: MCP's objective
    with pytest.raises(ConfigError, match="ur_mode"):
        reg.check_settings(**{**HAT_PRETRAIN_KWARGS, "ur_mode": "max"})


@pytest.mark.parametrize("kl_max", [2.0, 10.0])
def test_bounded_dr_of_a_large_batch_is_exact_to_float32_on_both_paths(kl_max: float) -> None:
    """The batch-mean DR is ``n_terms * kl_max`` minus a sum over ~10^6 terms: both paths accumulate it in float64,
    so its value (the logged hat/dr and the loss) matches a float64 reference to float32 precision at any bound."""
    from hatrl.algos.regularizers import _diversity
    from hatrl.kernels.losses import diversity_grads

    g = torch.Generator().manual_seed(0)
    B, k, A = 2048, 8, 8
    mu = 0.1 * torch.randn(B, k, A, generator=g)  # close primitives: every term below the bound, DR ~ 0.1
    log_std = -1.0 + 0.1 * torch.randn(B, k, A, generator=g)
    ref, _, _ = _diversity(mu.double(), log_std.double(), kl_max, per_state=False, raw_grad=True)
    got, _, _ = _diversity(mu, log_std, kl_max, per_state=False, raw_grad=False)  # the hand-written _BatchDR
    flat = lambda x: x.permute(1, 2, 0).reshape(k, A * B).numpy()  # noqa: E731
    dr_np = diversity_grads(flat(mu), flat(log_std), kl_max, B, grad=False)[0]
    assert got.dtype == torch.float32
    assert got.item() == pytest.approx(ref.item(), rel=2e-6)
    assert dr_np == pytest.approx(ref.item(), rel=2e-6)
