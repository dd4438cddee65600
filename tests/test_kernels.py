"""The optimizer kernels' private-torch fast paths against their public fallbacks (hatrl.kernels.optim)."""

from __future__ import annotations

import pytest
import torch

from hatrl.kernels import optim as kernels
from hatrl.kernels.optim import PRIVATE, adam_step, bump_versions, clip_grad_norm, fast_adam_ok
from hatrl.runs import load_checkpoint
from hatrl.train import train
from tests.conftest import tiny_config


@pytest.fixture
def public_only(monkeypatch):
    """This torch without the private functions hatrl's fast paths call."""
    for name in PRIVATE:
        monkeypatch.setitem(PRIVATE, name, None)


def _grads(seed: int, scale: float) -> list[torch.nn.Parameter]:
    g = torch.Generator().manual_seed(seed)
    ps = [torch.nn.Parameter(torch.zeros(s)) for s in ((5, 3), (3,), (7,))]
    for q in ps:
        q.grad = scale * torch.randn(q.shape, generator=g)
    return ps


@pytest.mark.parametrize("scale", [1e-3, 10.0])  # below and above the clip
def test_clip_grad_norm_fallback_equals_fast_path_and_torch(monkeypatch, scale):
    fast, ref = _grads(0, scale), _grads(0, scale)
    n_fast = clip_grad_norm(fast, 0.5)
    torch_norm = float(torch.nn.utils.clip_grad_norm_(ref, 0.5))
    for name in ("foreach_norm", "foreach_mul_"):
        monkeypatch.setitem(PRIVATE, name, None)
    slow = _grads(0, scale)
    n_slow = clip_grad_norm(slow, 0.5)
    assert n_fast == pytest.approx(torch_norm, rel=1e-6) and n_slow == pytest.approx(n_fast, rel=1e-6)
    for a, b, c in zip(fast, slow, ref, strict=True):
        torch.testing.assert_close(a.grad, b.grad, rtol=1e-6, atol=0)
        torch.testing.assert_close(a.grad, c.grad, rtol=1e-5, atol=0)


def test_bump_versions_fallback_moves_counters_and_keeps_every_bit(public_only):
    q = torch.nn.Parameter(torch.tensor([-0.0, float("nan"), 1.5, -3e-38]))
    before, v0 = q.detach().clone(), q._version
    bump_versions([q])
    assert q._version > v0
    assert torch.equal(torch.signbit(q.detach()), torch.signbit(before))
    assert torch.equal(q.detach().nan_to_num(7.0), before.nan_to_num(7.0))


def test_adam_without_private_kernels_is_opt_step(public_only):
    ps = _grads(1, 1.0)
    opt = torch.optim.Adam(ps, lr=1e-2, fused=True)
    assert not fast_adam_ok(opt)  # no fused kernel to call directly: opt.step() runs
    ref = _grads(1, 1.0)
    o_ref = torch.optim.Adam(ref, lr=1e-2, fused=True)
    for _ in range(3):
        v = [q._version for q in ps]
        adam_step(opt, ps, fast=fast_adam_ok(opt))
        o_ref.step()
        assert all(q._version > v0 for q, v0 in zip(ps, v, strict=True))
    for a, b in zip(ps, ref, strict=True):
        assert torch.equal(a, b)


def test_fast_adam_ok_without_hook_attributes(monkeypatch):
    opt = torch.optim.Adam(_grads(2, 1.0), lr=1e-2, fused=True)
    assert fast_adam_ok(opt)
    monkeypatch.setattr(kernels, "_hooks", lambda o: None)  # a torch that keeps its hooks elsewhere
    assert not fast_adam_ok(opt)


@pytest.mark.parametrize("method", ["gaussian", "hat"])
def test_training_on_public_torch_only_equals_the_fast_paths(tmp_path, monkeypatch, method):
    """A whole (short) run, flat (numpy gradients) and HAT (autograd), with and without the private kernels: the
    same parameters, so a torch that drops one changes hatrl's speed, not its results."""
    task = "InvertedPendulum-v5" if method == "gaussian" else "hatrl/AntContinuousGoal-v0"
    cfg = tiny_config(task, method=method, total_steps=64 * 3, ppo={"max_grad_norm": 0.05})  # clip active
    fast = load_checkpoint(train(cfg, tmp_path / "fast", progress=False))["engine"]["policy"]
    for name in PRIVATE:
        monkeypatch.setitem(PRIVATE, name, None)
    slow = load_checkpoint(train(cfg, tmp_path / "slow", progress=False))["engine"]["policy"]
    assert fast.keys() == slow.keys()
    for k in fast:
        torch.testing.assert_close(fast[k], slow[k], rtol=1e-5, atol=1e-7, msg=k)
