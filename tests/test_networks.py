"""The numpy inference path of the MLP and of the flat Gaussian policy against their torch forward."""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest
import torch

from hatrl.policies.gaussian import GaussianPolicy
from hatrl.policies.networks import mlp


@pytest.mark.parametrize("activation", ["tanh", "relu", "elu"])
@pytest.mark.parametrize("out_dim", [3, None])
def test_forward_numpy_matches_forward(activation: str, out_dim: int | None) -> None:
    torch.manual_seed(0)
    net = mlp(7, (32, 16), out_dim, activation)
    x = torch.randn(5, 7) * 3
    ref = net(x).detach().numpy()
    x_before = x.numpy().copy()
    got = net.forward_numpy(x.numpy())
    assert got.dtype == np.float32 and got.shape == ref.shape
    np.testing.assert_allclose(got, ref, rtol=1e-5, atol=1e-6)
    np.testing.assert_array_equal(x.numpy(), x_before)  # the input is not written to


def test_forward_numpy_follows_in_place_updates_and_new_storage() -> None:
    torch.manual_seed(0)
    net = mlp(4, (8,), 2, "tanh")
    x = np.random.default_rng(0).standard_normal((3, 4)).astype(np.float32)
    before = net.forward_numpy(x).copy()
    with torch.no_grad():
        net.layers[0].weight.add_(0.5)  # in place (as Adam): the cached views see it
    np.testing.assert_allclose(net.forward_numpy(x), net(torch.from_numpy(x)).detach().numpy(), rtol=1e-5, atol=1e-6)
    assert not np.allclose(net.forward_numpy(x), before)
    net.layers[1].weight = torch.nn.Parameter(torch.zeros(2, 8))  # new storage: the views are rebuilt
    net.layers[1].bias = torch.nn.Parameter(torch.ones(2))
    np.testing.assert_array_equal(net.forward_numpy(x), np.ones((3, 2), np.float32))


def test_gaussian_act_without_grad_equals_the_torch_path() -> None:
    obs_space = gym.spaces.Dict({"state": gym.spaces.Box(-1, 1, (5,)), "goal": gym.spaces.Box(-1, 1, (2,))})
    pol = GaussianPolicy(obs_space, gym.spaces.Box(-1, 1, (3,)), log_std_init=-0.3)
    obs = {"state": torch.randn(4, 5), "goal": torch.randn(4, 2)}
    for det in (False, True):
        torch.manual_seed(1)
        ref = pol.act(obs, {}, deterministic=det)  # grad enabled: the torch path
        torch.manual_seed(1)
        with torch.no_grad():
            got = pol.act(obs, {}, deterministic=det)  # the numpy path, the same draws
            value = pol.value(obs, {})
        for a, b in ((got.actions, ref.actions), (got.log_prob, ref.log_prob), (got.value, ref.value),
                     (value, ref.value)):
            assert a.dtype == torch.float32 and a.shape == b.shape
            torch.testing.assert_close(a, b.detach(), rtol=1e-5, atol=1e-5)
        ev = pol.evaluate(obs, got.actions, {})  # what the update computes for the stored action
        torch.testing.assert_close(ev.log_prob.detach(), got.log_prob, rtol=1e-5, atol=1e-4)


@pytest.mark.parametrize("activation", ["tanh", "relu"])
@pytest.mark.parametrize("out_dim", [3, None])
def test_side_by_side_numpy_equals_each_mlp_and_follows_every_change(activation: str, out_dim: int | None) -> None:
    from hatrl.policies.networks import SideBySideNumpy

    torch.manual_seed(0)
    a, b = mlp(7, (32, 16), out_dim, activation), mlp(7, (8, 5), 1 if out_dim else None, activation)
    extra = torch.nn.Parameter(torch.randn(3))
    net = SideBySideNumpy([a, b], [extra], derive=lambda t: t[0] * 2)
    x = np.random.default_rng(0).standard_normal((4, 7)).astype(np.float32)

    def check() -> None:
        got = net(x)
        ref = np.concatenate([a(torch.from_numpy(x)).detach().numpy(), b(torch.from_numpy(x)).detach().numpy()], 1)
        assert got.dtype == np.float32 and got.shape == ref.shape
        np.testing.assert_allclose(got, ref, rtol=1e-5, atol=1e-6)
        np.testing.assert_array_equal(net.derived, extra.detach().numpy() * 2)

    check()
    with torch.no_grad():
        b.layers[1].weight.mul_(3.0)  # in place, as Adam: the version counter moves
        extra.add_(1.0)
    check()
    a.load_state_dict({k: torch.randn_like(v) for k, v in a.state_dict().items()})
    check()
    a.layers[0].weight = torch.nn.Parameter(torch.zeros(32, 7))  # a new Parameter
    check()
    # the engine's optimizer step (fused Adam does not move version counters; adam_step moves them)
    from hatrl.algos.kernels import adam_step

    params = [*a.parameters(), *b.parameters()]
    opt = torch.optim.Adam(params, lr=0.1, fused=True)
    for fast in (False, True):  # the first step initializes Adam's state through opt.step()
        (a(torch.from_numpy(x)).sum() + b(torch.from_numpy(x)).sum()).backward()
        adam_step(opt, params, fast=fast)
        check()
    with pytest.raises(ValueError, match="one depth"):
        SideBySideNumpy([a, mlp(7, (8,), 1, activation)])
