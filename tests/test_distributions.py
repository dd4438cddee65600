"""The composite Gaussian against the numerically normalized product of densities; KL and entropies by hand."""

from __future__ import annotations

import itertools
import math

import pytest
import torch
from torch.distributions import Normal, kl_divergence

from hatrl.distributions import (
    COMPOSITE_MAX_LOG_STD,
    composite_gaussian,
    composite_gaussian_log_w,
    diag_gaussian_kl,
    mean_pairwise_kl,
    normalized_entropy,
    softmax_entropy,
)

# Unequal sigmas are what separate the w/sigma^2 rule from the (wrong) w/sigma one.
MU_1D = [-1.0, 0.5, 2.0]
SIGMA_1D = [0.3, 1.0, 2.5]
WEIGHTS = [[0.3, 0.9, 0.05], [1.0, 1.0, 1.0], [0.01, 0.5, 0.99], [0.7, 0.2, 0.4]]


def grid_product_moments(mu: list[float], sigma: list[float], w: list[float], lo: float = -30.0,
                         hi: float = 30.0, n: int = 200_001) -> tuple[float, float, torch.Tensor, torch.Tensor]:
    """Mean, std, grid and normalized density of ``prod_i N(a; mu_i, sigma_i)^{w_i}`` on a 1-D grid (float64)."""
    a = torch.linspace(lo, hi, n, dtype=torch.float64)
    log_p = sum(wi * Normal(torch.tensor(m, dtype=torch.float64), torch.tensor(s, dtype=torch.float64)).log_prob(a)
                for m, s, wi in zip(mu, sigma, w, strict=True))
    p = torch.exp(log_p - log_p.max())
    p = p / torch.trapezoid(p, a)
    mean = torch.trapezoid(a * p, a)
    var = torch.trapezoid((a - mean) ** 2 * p, a)
    return float(mean), float(var.sqrt()), a, p


def ours(mu: list[float], sigma: list[float], w: list[float], **kw: object) -> tuple[torch.Tensor, torch.Tensor]:
    m = torch.tensor(mu, dtype=torch.float64).view(1, -1, 1)
    ls = torch.tensor(sigma, dtype=torch.float64).log().view(1, -1, 1)
    return composite_gaussian(m, ls, torch.tensor([w], dtype=torch.float64), **kw)


def w_over_sigma(mu: list[float], sigma: list[float], w: list[float]) -> tuple[float, float]:
    """The rule most public MCP re-implementations ship: weights w/sigma in place of w/sigma^2."""
    c = [wi / s for wi, s in zip(w, sigma, strict=True)]
    std = 1.0 / sum(c)
    return std * sum(ci * m for ci, m in zip(c, mu, strict=True)), std


@pytest.mark.parametrize("w", WEIGHTS)
def test_composite_matches_numerical_product_1d(w: list[float]) -> None:
    ref_mean, ref_std, a, p = grid_product_moments(MU_1D, SIGMA_1D, w)
    mean, log_std = ours(MU_1D, SIGMA_1D, w, max_log_std=None)
    assert mean.item() == pytest.approx(ref_mean, rel=1e-6, abs=1e-8)
    assert log_std.exp().item() == pytest.approx(ref_std, rel=1e-6)
    # Not only the moments: the whole density.
    dens = Normal(mean.squeeze(), log_std.exp().squeeze()).log_prob(a).exp()
    assert torch.max(torch.abs(dens - p)).item() < 1e-6 * p.max().item()
    # The default floor on the precision is invisible here (sum w/sigma^2 >> exp(-10)).
    mean_d, log_std_d = ours(MU_1D, SIGMA_1D, w)
    assert log_std_d.exp().item() == pytest.approx(ref_std, rel=1e-3)
    assert mean_d.item() == mean.item()


@pytest.mark.parametrize("w", WEIGHTS)
def test_w_over_sigma_rule_fails_the_same_check(w: list[float]) -> None:
    """The grid test must be able to fail: the w/sigma rule, on the same case, is far from the product."""
    ref_mean, ref_std, _, _ = grid_product_moments(MU_1D, SIGMA_1D, w)
    bad_mean, bad_std = w_over_sigma(MU_1D, SIGMA_1D, w)
    assert abs(bad_mean - ref_mean) > 1e-2 or abs(bad_std - ref_std) > 1e-2 * ref_std


def test_composite_matches_numerical_product_2d() -> None:
    mu = torch.tensor([[[-1.0, 0.5], [0.5, -2.0], [2.0, 1.0]]], dtype=torch.float64)  # [1, k=3, A=2]
    sigma = torch.tensor([[[0.4, 1.5], [1.0, 0.3], [2.0, 0.8]]], dtype=torch.float64)
    w = torch.tensor([[0.6, 0.2, 0.9]], dtype=torch.float64)
    n = 801
    x = torch.linspace(-12.0, 12.0, n, dtype=torch.float64)
    xx, yy = torch.meshgrid(x, x, indexing="ij")
    pts = torch.stack([xx, yy], -1)  # [n, n, 2]
    log_p = sum(w[0, i] * Normal(mu[0, i], sigma[0, i]).log_prob(pts).sum(-1) for i in range(3))
    p = torch.exp(log_p - log_p.max())
    cell = (x[1] - x[0]) ** 2
    p = p / (p.sum() * cell)
    ref_mean = (pts * p[..., None]).sum((0, 1)) * cell
    d = pts - ref_mean
    cov = torch.einsum("ija,ijb,ij->ab", d, d, p) * cell
    mean, log_std = composite_gaussian(mu, sigma.log(), w, max_log_std=None)
    torch.testing.assert_close(mean[0], ref_mean, rtol=1e-5, atol=1e-5)
    torch.testing.assert_close(log_std[0].exp() ** 2, torch.diagonal(cov), rtol=1e-4, atol=1e-6)
    assert abs(cov[0, 1].item()) < 1e-6  # the product of diagonal Gaussians stays diagonal


def test_one_hot_weight_reproduces_the_primitive() -> None:
    torch.manual_seed(0)
    mu, log_std = torch.randn(5, 4, 3), 0.5 * torch.randn(5, 4, 3)
    for i in range(4):
        w = torch.zeros(5, 4)
        w[:, i] = 1.0
        mean, ls = composite_gaussian(mu, log_std, w, max_log_std=None)
        torch.testing.assert_close(mean, mu[:, i])
        torch.testing.assert_close(ls, log_std[:, i])
        # With the default floor the std moves by < 0.1% (these primitives have std < e**1.5).
        mean, ls = composite_gaussian(mu, log_std, w)
        torch.testing.assert_close(mean, mu[:, i])
        assert torch.all((ls - log_std[:, i]).abs() < 1e-3)


@pytest.mark.parametrize("tiny", [1e-12, 0.0])
def test_all_tiny_weights_give_a_finite_valid_distribution(tiny: float) -> None:
    torch.manual_seed(1)
    mu = torch.randn(6, 8, 4, requires_grad=True)
    log_std = (0.5 * torch.randn(6, 8, 4)).requires_grad_()
    w = torch.full((6, 8), tiny, requires_grad=True)
    mean, ls = composite_gaussian(mu, log_std, w)
    assert torch.isfinite(mean).all() and torch.isfinite(ls).all()
    assert torch.all(ls <= COMPOSITE_MAX_LOG_STD + 1e-6)  # the floor caps the width
    # The mean is scale invariant in w, so it is the mean of the uniform composite.
    ref_mean, _ = composite_gaussian(mu, log_std, torch.ones(6, 8))
    torch.testing.assert_close(mean, ref_mean)
    a = mean + torch.randn_like(mean) * ls.exp()
    logp = Normal(mean, ls.exp()).log_prob(a).sum(-1)
    assert torch.isfinite(a).all() and torch.isfinite(logp).all()
    logp.sum().backward()
    for t in (mu, log_std, w):
        assert t.grad is not None and torch.isfinite(t.grad).all()


def test_log_weights_are_exact_where_sigmoid_underflows() -> None:
    mu, log_std = torch.randn(3, 4, 2), torch.zeros(3, 4, 2)
    logits = torch.tensor([[-200.0, -201.0, -250.0, -300.0]]).expand(3, 4)  # sigmoid == 0 in float32
    mean, ls = composite_gaussian_log_w(mu, log_std, torch.nn.functional.logsigmoid(logits))
    assert torch.isfinite(mean).all() and torch.isfinite(ls).all()
    # Relative weights e^0, e^-1, e^-50, e^-100: the first two primitives dominate the mean.
    p = torch.softmax(torch.tensor([0.0, -1.0, -50.0, -100.0]), 0)
    torch.testing.assert_close(mean, (p.view(1, 4, 1) * mu).sum(1))


def test_diag_kl_matches_torch() -> None:
    torch.manual_seed(2)
    m1, m2, s1, s2 = torch.randn(7, 3), torch.randn(7, 3), torch.randn(7, 3), torch.randn(7, 3)
    ref = kl_divergence(Normal(m1, s1.exp()), Normal(m2, s2.exp())).sum(-1)
    torch.testing.assert_close(diag_gaussian_kl(m1, s1, m2, s2), ref)


@pytest.mark.parametrize("k", [1, 2, 5])
def test_mean_pairwise_kl_matches_torch_loop(k: int) -> None:
    torch.manual_seed(3)
    mu, log_std = torch.randn(4, k, 3, dtype=torch.float64), 0.7 * torch.randn(4, k, 3, dtype=torch.float64)
    pairs = [(i, j) for i, j in itertools.product(range(k), repeat=2) if i != j]
    ref = torch.zeros(4, dtype=torch.float64)
    for i, j in pairs:
        ref += kl_divergence(Normal(mu[:, i], log_std[:, i].exp()), Normal(mu[:, j], log_std[:, j].exp())).sum(-1)
    ref = ref / max(len(pairs), 1)
    torch.testing.assert_close(mean_pairwise_kl(mu, log_std), ref)


def test_softmax_entropy_by_hand() -> None:
    w = [0.2, 0.9, 0.5]
    z = [math.exp(x) for x in w]
    p = [x / sum(z) for x in z]
    ref = -sum(q * math.log(q) for q in p)
    assert softmax_entropy(torch.tensor([w])).item() == pytest.approx(ref, rel=1e-6)
    assert softmax_entropy(torch.zeros(1, 8)).item() == pytest.approx(math.log(8), rel=1e-6)


def test_normalized_entropy_by_hand() -> None:
    w = [0.2, 0.9, 0.5, 0.0]
    p = [x / sum(w) for x in w]
    ref = -sum(q * math.log(q) for q in p if q > 0)
    assert normalized_entropy(torch.tensor([w])).item() == pytest.approx(ref, rel=1e-6)
    assert normalized_entropy(torch.zeros(1, 4)).item() == pytest.approx(math.log(4), rel=1e-6)
    assert normalized_entropy(torch.tensor([[0.0, 0.7, 0.0]])).item() == pytest.approx(0.0, abs=1e-7)


def test_normalized_entropy_has_a_finite_gradient_where_a_sigmoid_gate_underflows_to_zero() -> None:
    logits = torch.tensor([[-120.0, 0.3, 2.0, -1.0]], requires_grad=True)  # sigmoid(-120) == 0 in float32
    w = torch.sigmoid(logits)
    assert w[0, 0].item() == 0.0
    normalized_entropy(w).sum().backward()
    assert torch.isfinite(logits.grad).all(), logits.grad
    assert logits.grad[0, 0].item() == 0.0  # the closed gate's derivative is 0; the others' as without it
    live = logits.detach()[:, 1:].clone().requires_grad_(True)
    normalized_entropy(torch.sigmoid(live)).sum().backward()
    torch.testing.assert_close(logits.grad[:, 1:], live.grad)
